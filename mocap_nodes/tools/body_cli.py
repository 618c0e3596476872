"""`mocap-body`: print the human body model summary and write its URDF / MJCF.

    mocap-body --height 1.80 --mass 82 --id abcde --urdf out/human.urdf --mjcf out/human.xml
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from ..core.body_model import build_body
from ..core.errors import MocapError
from ..core.ids import ID_LENGTH, is_valid_id
from .cli import ToolParser


def main(argv: list[str] | None = None) -> int:
    ap = ToolParser(prog="mocap-body", description=__doc__.splitlines()[0])
    ap.add_argument("--height", type=float, default=1.70, help="stature [m] (default 1.70)")
    ap.add_argument("--mass", type=float, default=70.0, help="body mass [kg] (default 70)")
    ap.add_argument("--id", default="human",
                    help="person id whose name suffix the links / joints get: 5 lowercase letters, as the nodes' "
                         "/humans/bodies/<id>/ (default human: a generic model)")
    ap.add_argument("--urdf", help="write the URDF to this path")
    ap.add_argument("--mjcf", help="write the MuJoCo MJCF to this path")
    ap.add_argument("--landmarks", action="store_true", help="also print the BlazePose landmark map")
    args = ap.parse_args(argv)
    outputs = [(opt, path) for opt, path in (("--urdf", args.urdf), ("--mjcf", args.mjcf)) if path]
    try:
        if args.id != "human" and not is_valid_id(args.id):
            raise MocapError(f"--id {args.id!r}: expected a person id of {ID_LENGTH} lowercase letters a-z, as the "
                             "nodes publish under /humans/bodies/<id>/ (or the default human)")
        body = build_body(args.height, args.mass, args.id)
        for opt, path in outputs:  # before writing anything
            if os.path.isdir(path):
                raise MocapError(f"{opt} {path}: is a directory; expected a file path")
        if len(outputs) == 2 and os.path.abspath(args.urdf) == os.path.abspath(args.mjcf):
            raise MocapError(f"--urdf and --mjcf name the same file {args.urdf}; the second would replace the first")
    except MocapError as exc:
        print(f"mocap-body: error: {exc}", file=sys.stderr)
        return 2
    print(body.summary())
    if args.landmarks:
        print("  BlazePose landmark -> model frame, offset [m]")
        for idx, name, _, link, off in body.landmark_table():
            print(f"  {idx:2d} {name:<18} {link:<22} ({off[0]:+.3f}, {off[1]:+.3f}, {off[2]:+.3f})")
    texts = {"--urdf": body.urdf, "--mjcf": body.mjcf}
    for opt, path in outputs:
        parent = os.path.dirname(os.path.abspath(path))
        blocker = next((p for p in (parent, *map(str, Path(parent).parents)) if os.path.exists(p)), None)
        if blocker is not None and not os.path.isdir(blocker):
            print(f"mocap-body: error: {opt}: cannot write {path}: {blocker} is a file, not a folder", file=sys.stderr)
            return 2
        try:
            os.makedirs(parent, exist_ok=True)
            with open(path, "w", encoding="utf-8") as f:
                f.write(texts[opt]())
        except OSError as exc:
            print(f"mocap-body: error: {opt}: cannot write {path}: {exc.strerror or exc}", file=sys.stderr)
            return 2
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
