"""``python -m bench.sim [--out DIR] [--seed N] [--jobs J] [--force] [scenario ...]``

Generates every scenario (or the named ones) for every subject into ``DIR`` (default
``bench/data/scenarios``; cached by generator version and arguments; ``lift_and_hold_<m>kg``
names with any object mass are accepted too) and prints, per run,
duration, simulation wall time, mean root assist [% BW] and consistency; then the total
wall time.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

# one BLAS thread per worker: the per-step linear algebra is small, threads only contend
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")


def _run(args):
    scenario, subject, seed, out_dir, force = args
    from bench.sim import generate_to_file, load
    from bench.sim.engine import output_path
    t0 = time.perf_counter()
    path = output_path(scenario, subject, seed, out_dir)
    if force and os.path.exists(path):
        os.remove(path)
    path = generate_to_file(scenario, subject, seed, out_dir=out_dir)
    rec = load(path)
    return (scenario, subject, float(rec["t_s"][-1]) if len(rec["t_s"]) else 0.0,
            float(rec["sim_wall_s"]), time.perf_counter() - t0, float(rec["root_residual_bw_pct"]),
            bool(rec["consistent"]), str(rec["notes"]))


def main(argv: list[str] | None = None) -> int:
    from bench.sim import SCENARIOS, SUBJECTS
    ap = argparse.ArgumentParser(prog="python -m bench.sim", description=__doc__.splitlines()[2])
    ap.add_argument("scenarios", nargs="*", help=f"subset of {', '.join(SCENARIOS)}")
    ap.add_argument("--out", default="bench/data/scenarios")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--force", action="store_true", help="regenerate even when cached")
    a = ap.parse_args(argv)
    names = a.scenarios or list(SCENARIOS)
    from bench.sim.engine import _lift_mass
    bad = [n for n in names if n not in SCENARIOS and _lift_mass(n) is None]
    if bad:
        ap.error(f"unknown scenario(s) {bad}; expected some of {SCENARIOS} or lift_and_hold_<m>kg")
    jobs = [(n, s, a.seed, a.out, a.force) for n in names for s in SUBJECTS]
    t0 = time.perf_counter()
    print(f"{'scenario':<22} {'subject':<7} {'dur[s]':>6} {'sim[s]':>7} {'wall[s]':>7} {'assist[%BW]':>11} consistent")
    with ProcessPoolExecutor(max_workers=max(1, a.jobs)) as ex:
        for sc, sub, dur, sim_wall, wall, assist, ok, notes in ex.map(_run, jobs):
            print(f"{sc:<22} {sub:<7} {dur:6.2f} {sim_wall:7.1f} {wall:7.1f} {assist:11.3f} {ok}"
                  + ("" if ok else f"   ({notes})"), flush=True)
    print(f"total wall time {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
