"""Benchmark runner: `python -m bench.run NAME` (or `all`).

Each benchmark is a module ``bench/<NAME>.py`` with ``run() -> dict``. The runner writes the
dict to ``bench/results/<NAME>.json`` (git-ignored: results are produced, not committed),
prints it (stdout) and its means and scalars as tables (stderr). Layout shared by every benchmark: ``scenarios.<scenario>.<method>.<key>``,
``mean.<method>.<key>``, plain top-level keys for scalars; ``null`` where a figure could not
be computed.
"""
from __future__ import annotations

import importlib
import json
import math
import os
import sys
import time

BENCHMARKS = ("scenarios", "keypoints", "fit_speed", "physics", "contacts", "e2e", "scene", "mass")
#: longer studies behind a benchmark's figures: by name only, not in "all"
STUDIES = ("physics_draws", "bones", "grf_exact", "physics_speed", "camera_rates", "feet_out_of_view")
RESULTS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def _clean(obj):
    """Replace NaN/inf by None (JSON null) recursively: never a made-up value."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        try:
            obj = obj.item()
        except (ValueError, AttributeError):
            obj = obj.tolist()
            return _clean(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _cell(v) -> str:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return "-" if v is None else str(v)
    return f"{v:.4g}"


def format_table(result: dict) -> str:
    """The result as text tables: ``mean`` with one row per key and one column per method,
    then the top-level scalars (the JSON holds everything, per scenario too)."""
    lines = []
    mean = result.get("mean")
    if isinstance(mean, dict) and mean and all(isinstance(v, dict) for v in mean.values()):
        methods = list(mean)
        keys = sorted({k for v in mean.values() for k, x in v.items() if not isinstance(x, (dict, list))})
        rows = [["mean"] + methods] + [[k] + [_cell(mean[m].get(k)) for m in methods] for k in keys]
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows] + [""]
    scalars = {k: v for k, v in sorted(result.items()) if not isinstance(v, (dict, list))}
    if scalars:
        w = max(len(k) for k in scalars)
        lines += [f"{k.ljust(w)}  {_cell(v)}" for k, v in scalars.items()]
    return "\n".join(lines)


def run_one(name: str) -> dict:
    try:
        module = importlib.import_module(f"bench.{name}")
    except ModuleNotFoundError as exc:
        if exc.name == f"bench.{name}":
            raise SystemExit(f"bench: no benchmark named {name!r} yet (expected bench/{name}.py)")
        raise
    t0 = time.perf_counter()
    result = _clean(module.run())
    result.setdefault("bench_wall_s", round(time.perf_counter() - t0, 2))
    os.makedirs(RESULTS_DIR, exist_ok=True)
    path = os.path.join(RESULTS_DIR, f"{name}.json")
    with open(path, "w", encoding="utf-8") as f:
        json.dump(result, f, indent=2, sort_keys=True)
    print(json.dumps(result, indent=2, sort_keys=True))
    print(format_table(result), file=sys.stderr)  # stdout stays the JSON
    print(f"bench: wrote {path}", file=sys.stderr)
    return result


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print(f"usage: python -m bench.run NAME|all   (NAME in {', '.join(BENCHMARKS + STUDIES)}; "
              f"all = {', '.join(BENCHMARKS)})", file=sys.stderr)
        return 2
    names = BENCHMARKS if argv[0] == "all" else (argv[0],)
    missing = []
    for n in names:
        if argv[0] == "all" and not os.path.exists(os.path.join(os.path.dirname(__file__), f"{n}.py")):
            missing.append(n)
            continue
        run_one(n)
    if missing:
        print(f"bench: not yet implemented: {', '.join(missing)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
