"""Fetch, convert, verify and cache the BlazePose keypoint models (``make models``).

1. ``npm pack @mediapipe/pose@<pinned>`` from the npm registry (tarball checked against the
   pinned shasum), extract ``pose_landmark_{lite,full,heavy}.tflite`` and
   ``pose_solution_packed_assets.data`` (which is ``pose_detection.tflite``);
2. convert each to ONNX with :mod:`mocap_nodes.core.keypoints.tflite_onnx`;
3. verify each conversion against the LiteRT reference interpreter (``ai-edge-litert``) on a
   real photograph (``skimage.data.astronaut()``): landmark/box coordinates must agree to
   < 0.05 px and presence/scores (after the sigmoid) to < 1e-3;
4. write the ONNX files and ``manifest.json`` (source version, source sha256, ONNX sha256,
   measured differences) into the model cache (see :func:`models_dir`).

Idempotent: when the manifest matches this code's pins and every cached file's sha256
matches, it only re-hashes the files and exits (well under 2 s).
Exit status 0 on success, 1 with a one-line reason on failure.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.special import expit

from mocap_nodes.core.keypoints import models as M

MANIFEST_FORMAT = 1
LANDMARK_TOL_PX = 0.05
PRESENCE_TOL = 1e-3


def _log(msg: str) -> None:
    print(f"fetch_models: {msg}", flush=True)


def cache_is_valid(directory: Path) -> bool:
    try:
        man = M.read_manifest(directory)
    except M.ModelNotFoundError:  # missing, unreadable or not a manifest
        return False
    if man.get("format") != MANIFEST_FORMAT or man.get("source", {}).get("version") != M.NPM_VERSION:
        return False
    files = man.get("files", {})
    for name, (_, src_sha) in M.BLAZEPOSE_SOURCES.items():
        e = files.get(name)
        if e is None or e.get("source_sha256") != src_sha:
            return False
        p = directory / name
        if not p.is_file() or M.sha256_file(p) != e.get("sha256"):
            return False
    return True


def npm_fetch(dest: Path) -> Path:
    """Download the pinned npm tarball into ``dest`` and return the extracted package dir."""
    npm = shutil.which("npm")
    if npm is None:
        raise RuntimeError("npm is not installed (needed once to fetch @mediapipe/pose from the "
                           "npm registry); install Node.js/npm and re-run")
    spec = f"{M.NPM_PACKAGE}@{M.NPM_VERSION}"
    _log(f"npm pack {spec}")
    out = subprocess.run([npm, "pack", spec, "--json", "--pack-destination", str(dest)],
                         capture_output=True, text=True, timeout=600, cwd=dest)
    if out.returncode != 0:
        raise RuntimeError(f"npm pack {spec} failed: {out.stderr.strip()[-400:]}")
    info = json.loads(out.stdout)[0]
    tgz = dest / info["filename"]
    sha1 = hashlib.sha1(tgz.read_bytes()).hexdigest()
    if sha1 != M.NPM_SHASUM:
        raise RuntimeError(f"npm tarball {tgz.name} has sha1 {sha1}, expected {M.NPM_SHASUM}")
    with tarfile.open(tgz) as tf:
        wanted = {f"package/{src}" for src, _ in M.BLAZEPOSE_SOURCES.values()}
        members = [m for m in tf.getmembers() if m.name in wanted and m.isfile()]
        try:
            tf.extractall(dest, members=members, filter="data")
        except TypeError:  # Python < 3.11.4 has no extraction filters; members are vetted above
            tf.extractall(dest, members=members)
    return dest / "package"


def _astronaut() -> np.ndarray:
    from skimage import data
    return data.astronaut()  # 512x512 RGB uint8, a real photograph of a person


def _litert_run(tfl: bytes, x: np.ndarray) -> dict:
    from ai_edge_litert.interpreter import Interpreter
    it = Interpreter(model_content=tfl, num_threads=1)
    it.allocate_tensors()
    it.set_tensor(it.get_input_details()[0]["index"], x)
    it.invoke()
    return {d["name"]: it.get_tensor(d["index"]).copy() for d in it.get_output_details()}


def _onnx_run(onnx_bytes: bytes, x: np.ndarray) -> dict:
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(onnx_bytes, so, providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    return dict(zip(names, sess.run(None, {sess.get_inputs()[0].name: x})))


def verify(name: str, tfl: bytes, onnx_bytes: bytes) -> dict:
    """Compare ONNX against LiteRT on the astronaut photo; raise unless within tolerance."""
    import cv2
    img = _astronaut()
    if name == M.DETECTOR_MODEL:
        x = (cv2.resize(img, (224, 224), interpolation=cv2.INTER_AREA).astype(np.float32) / 127.5 - 1.0)[None]
        ref, got = _litert_run(tfl, x), _onnx_run(onnx_bytes, x)
        coord = float(np.abs(ref["Identity"] - got["Identity"]).max())       # [px of 224 input]
        score = float(np.abs(expit(ref["Identity_1"]) - expit(got["Identity_1"])).max())
        res = {"max_abs_coord_px": coord, "max_abs_score": score,
               "max_ref_score": float(expit(ref["Identity_1"]).max())}
        ok = coord < LANDMARK_TOL_PX and score < PRESENCE_TOL
    else:
        x = (cv2.resize(img, (256, 256), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0)[None]
        ref, got = _litert_run(tfl, x), _onnx_run(onnx_bytes, x)
        lr, lg = ref["Identity"].reshape(39, 5), got["Identity"].reshape(39, 5)
        coord = float(np.abs(lr[:, :2] - lg[:, :2]).max())                   # [px of 256 crop]
        vis = float(np.abs(expit(lr[:, 3:]) - expit(lg[:, 3:])).max())
        presence = float(np.abs(ref["Identity_1"] - got["Identity_1"]).max())
        world = float(np.abs(ref["Identity_4"] - got["Identity_4"]).max())  # [m]
        res = {"max_abs_landmark_px": coord, "max_abs_presence": presence,
               "max_abs_visibility": vis, "max_abs_world_m": world,
               "ref_presence": float(ref["Identity_1"].ravel()[0])}
        ok = coord < LANDMARK_TOL_PX and presence < PRESENCE_TOL and vis < PRESENCE_TOL
    if not ok:
        raise RuntimeError(f"conversion of {name} does not match LiteRT on the astronaut photo: {res}")
    return res


def build(directory: Path, package_dir: Path | None = None) -> dict:
    from mocap_nodes.core.keypoints.tflite_onnx import convert_tflite_bytes
    directory.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="mocap_models_") as tmp:
        pkg = Path(package_dir) if package_dir else npm_fetch(Path(tmp))
        files = {}
        for name, (src, src_sha) in M.BLAZEPOSE_SOURCES.items():
            tfl = (pkg / src).read_bytes()
            sha = hashlib.sha256(tfl).hexdigest()
            if sha != src_sha:
                raise RuntimeError(f"{src} in {M.NPM_PACKAGE}@{M.NPM_VERSION} has sha256 {sha}, "
                                   f"expected {src_sha}")
            t0 = time.perf_counter()
            onnx_bytes = convert_tflite_bytes(tfl).SerializeToString()
            check = verify(name, tfl, onnx_bytes)
            tmp_out = directory / (name + ".part")
            tmp_out.write_bytes(onnx_bytes)
            os.replace(tmp_out, directory / name)
            files[name] = {"source_file": src, "source_sha256": src_sha,
                           "sha256": hashlib.sha256(onnx_bytes).hexdigest(),
                           "bytes": len(onnx_bytes), "verification_vs_litert": check}
            _log(f"{name}: converted + verified in {time.perf_counter() - t0:.1f} s {check}")
    manifest = {
        "format": MANIFEST_FORMAT,
        "source": {"registry": "npm", "package": M.NPM_PACKAGE, "version": M.NPM_VERSION,
                   "tarball_shasum": M.NPM_SHASUM, "integrity": M.NPM_INTEGRITY,
                   "license": "Apache-2.0", "copyright": "Google LLC (MediaPipe BlazePose GHUM)"},
        "converter": "mocap_nodes.core.keypoints.tflite_onnx",
        "verification": {"image": "skimage.data.astronaut()", "reference": "ai-edge-litert",
                         "landmark_tol_px": LANDMARK_TOL_PX, "presence_tol": PRESENCE_TOL},
        "files": files,
    }
    tmp_man = directory / (M.MANIFEST_NAME + ".part")
    tmp_man.write_text(json.dumps(manifest, indent=2) + "\n")
    os.replace(tmp_man, directory / M.MANIFEST_NAME)
    return manifest


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", default=None, help="model cache directory (default: $MOCAP_MODELS_DIR, else <repo>/models in a source checkout, else ~/.cache/mocap_nodes/models)")
    ap.add_argument("--force", action="store_true", help="re-fetch and re-convert even if the cache is valid")
    ap.add_argument("--package-dir", default=None, help="use an already extracted npm package directory")
    args = ap.parse_args(argv)
    directory = Path(args.dir) if args.dir else M.models_dir()
    if not args.force and cache_is_valid(directory):
        _log(f"cache valid: {directory} ({M.NPM_PACKAGE}@{M.NPM_VERSION}, sha256 checked)")
        return 0
    try:
        t0 = time.perf_counter()
        build(directory, args.package_dir)
        _log(f"models written to {directory} in {time.perf_counter() - t0:.1f} s")
    except Exception as exc:  # noqa: BLE001 - a tool: one clear line, non-zero exit
        print(f"fetch_models: FAILED: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
