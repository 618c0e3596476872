"""Entry of a node process: the node executables (``keypoint_node``, ..., what ``ros2 run``
and the launch file start: :data:`NODE_MODULES`) and what :class:`mocap_nodes.bringup.
NodeProcess` starts, ``python -m mocap_nodes.nodes.child <node module> --ros-args ...``.

The graph stops its processes with SIGINT. One that arrives while the node module is still
importing (numpy, scipy, onnxruntime: a second or two) ends the process quietly with exit
code 130, instead of a ``KeyboardInterrupt`` traceback in the middle of the import; once the
module is imported the usual handling applies (:func:`mocap_nodes.nodes.base.run_node`).
"""
from __future__ import annotations

import importlib
import signal
import sys


_interrupted = False


def _quiet_exit(signum, frame) -> None:  # noqa: ARG001 - signal handler signature
    global _interrupted
    _interrupted = True
    raise SystemExit(130)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        print("usage: python -m mocap_nodes.nodes.child <node module> [--ros-args ...]", file=sys.stderr)
        return 2
    previous = signal.signal(signal.SIGINT, _quiet_exit)
    try:
        module = importlib.import_module(argv[0])
    except BaseException:
        if _interrupted:  # the SystemExit may surface as an ImportError of a C extension
            return 130
        raise
    signal.signal(signal.SIGINT, previous)
    return int(module.main(argv[1:]) or 0)


#: node executable (console script, setup.py) -> the node module it runs
NODE_MODULES = {name: f"mocap_nodes.nodes.{name}" for name in
                ("keypoint_node", "contact_node", "physics_node", "scene_contact_node", "mass_cue_node")}


def _node_entry(name: str):
    def entry() -> int:
        return main([NODE_MODULES[name]] + sys.argv[1:])
    entry.__name__ = entry.__qualname__ = name
    entry.__doc__ = f"The ``{name}`` executable: :func:`main` on {NODE_MODULES[name]}."
    return entry


keypoint_node = _node_entry("keypoint_node")
contact_node = _node_entry("contact_node")
physics_node = _node_entry("physics_node")
scene_contact_node = _node_entry("scene_contact_node")
mass_cue_node = _node_entry("mass_cue_node")


if __name__ == "__main__":
    raise SystemExit(main())
