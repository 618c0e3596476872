"""Where the converted keypoint models live and how they are checked before use.

The BlazePose models are fetched and converted by ``make models``
(``python -m mocap_nodes.tools.fetch_models``) into the model cache directory:
``$MOCAP_MODELS_DIR`` if set, else ``<repo>/models`` for a source checkout, else
``~/.cache/mocap_nodes/models``. ``manifest.json`` there records, per file, its source
(npm package and version, original file name and sha256) and the sha256 of the ONNX file.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from ..errors import ModelNotFoundError

FETCH_COMMAND = "make models  (or: python -m mocap_nodes.tools.fetch_models)"
MANIFEST_NAME = "manifest.json"

NPM_PACKAGE = "@mediapipe/pose"
NPM_VERSION = "0.5.1675469404"
# sha1 ("shasum") and sha512 ("integrity") of the npm tarball of that version, as the npm
# registry reports them; checked after download so a tampered tarball is refused.
NPM_SHASUM = "8f81e64c6561b2357a021a134b54de0204bafc72"
NPM_INTEGRITY = ("sha512-DFZsNWTsSphRIZppnUCuunzBiHP2FdJXR9ehc7mMi4KG+oPaOH0Em3d6kr7Py+TSyTXC1"
                 "doH88KcF28k2sBxsQ==")

# ONNX file name -> (file inside the npm package, sha256 of that source file)
BLAZEPOSE_SOURCES: dict[str, tuple[str, str]] = {
    "pose_detection.onnx": ("pose_solution_packed_assets.data",
                            "a63c614bef30d35947f13be361820b1e4e3bec9cfeebf4d11216a18373108e85"),
    "pose_landmark_lite.onnx": ("pose_landmark_lite.tflite",
                                "f17bfbecadb61c3be1baa8b8d851cc6619c870a87167b32848ad20db306b9d61"),
    "pose_landmark_full.onnx": ("pose_landmark_full.tflite",
                                "e9a5c5cb17f736fafd4c2ec1da3b3d331d6edbe8a0d32395855aeb2cdfd64b9f"),
    "pose_landmark_heavy.onnx": ("pose_landmark_heavy.tflite",
                                 "59e42d71bcd44cbdbabc419f0ff76686595fd265419566bd4009ef703ea8e1fe"),
}
LANDMARK_MODELS = {"lite": "pose_landmark_lite.onnx", "full": "pose_landmark_full.onnx",
                   "heavy": "pose_landmark_heavy.onnx"}
DETECTOR_MODEL = "pose_detection.onnx"


def models_dir() -> Path:
    """The model cache directory (not created here)."""
    env = os.environ.get("MOCAP_MODELS_DIR")
    if env:
        return Path(env).expanduser()
    repo = Path(__file__).resolve().parents[3]
    if (repo / "setup.py").is_file() and (repo / "mocap_nodes").is_dir():
        return repo / "models"
    return Path.home() / ".cache" / "mocap_nodes" / "models"


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_manifest(directory: Path | None = None) -> dict:
    d = Path(directory) if directory is not None else models_dir()
    p = d / MANIFEST_NAME
    if not p.is_file():
        raise ModelNotFoundError(f"no model manifest at {p}; fetch the models with: {FETCH_COMMAND}")
    try:
        man = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise ModelNotFoundError(f"model manifest {p} is unreadable ({exc}); "
                                 f"re-fetch with: {FETCH_COMMAND}") from exc
    files = man.get("files") if isinstance(man, dict) else None
    if not (isinstance(files, dict) and all(isinstance(e, dict) for e in files.values())
            and isinstance(man.get("source", {}), dict)):
        raise ModelNotFoundError(f"model manifest {p} is not a manifest of this package (expected an object "
                                 f"with a 'files' object of entries); re-fetch with: {FETCH_COMMAND}")
    return man


def verified_model_path(name: str, directory: Path | None = None) -> Path:
    """Path of the cached model ``name`` after checking it against the manifest's sha256.

    Raises :class:`ModelNotFoundError` naming the fetch command when the file is missing,
    not in the manifest, or its checksum does not match (corrupt / partially written).
    """
    d = Path(directory) if directory is not None else models_dir()
    manifest = read_manifest(d)
    entry = manifest.get("files", {}).get(name)
    path = d / name
    if entry is None:
        raise ModelNotFoundError(f"model {name} is not in {d / MANIFEST_NAME}; "
                                 f"fetch the models with: {FETCH_COMMAND}")
    if not path.is_file():
        raise ModelNotFoundError(f"model file {path} is missing; fetch it with: {FETCH_COMMAND}")
    if sha256_file(path) != entry.get("sha256"):
        raise ModelNotFoundError(f"model file {path} is corrupt (sha256 differs from the "
                                 f"manifest); re-fetch it with: {FETCH_COMMAND}")
    return path


def check_model_file(path: str | os.PathLike) -> Path:
    """For user-supplied model paths: exists and is a readable, non-empty file."""
    p = Path(path).expanduser()
    if not p.is_file() or p.stat().st_size == 0:
        raise ModelNotFoundError(f"model file {p} does not exist or is empty (for the built-in "
                                 f"BlazePose models run: {FETCH_COMMAND})")
    return p
