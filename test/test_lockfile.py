"""requirements.lock stays installable from PyPI: exact pins, no duplicate names, and none of
the inner ROS package names that the ros-* wheels register as extra distributions (those are
not on PyPI: a `pip freeze` copied into the lock file would break every fresh set-up)."""
from __future__ import annotations

import os
import re

LOCK = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "requirements.lock")


def _entries():
    out = []
    for line in open(LOCK, encoding="utf-8"):
        line = line.split("#", 1)[0].strip()
        if line:
            out.append(line)
    return out


def test_exact_pins_and_unique_names():
    names = []
    for e in _entries():
        assert re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*==[A-Za-z0-9.+!-]+", e), e
        names.append(e.split("==")[0].lower().replace("_", "-"))
    assert len(names) == len(set(names)), "duplicate names in requirements.lock"
    for required in ("ros-jazzy-rclpy", "ros-jazzy-rmw-fastrtps-cpp", "pin", "casadi", "onnxruntime",
                     "opencv-contrib-python-headless", "numpy", "transforms3d", "rosbags", "mujoco", "pytest"):
        assert required in names, required


def test_no_inner_ros_distribution_names():
    names = {e.split("==")[0].lower().replace("_", "-") for e in _entries()}
    phantom = sorted(n for n in names if not n.startswith("ros-") and f"ros-{n}" in names)
    assert not phantom, f"not on PyPI (inner names of ros-* wheels): {phantom}"


def test_package_xml_names_every_ros_package_the_code_imports():
    # a colcon / rosdep install reads package.xml only: each ROS package imported by the
    # package or its launch file must be an exec_depend there
    import ast
    import xml.etree.ElementTree as ET
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    deps = {e.text.strip() for e in ET.parse(os.path.join(root, "package.xml")).getroot().iter("exec_depend")}
    ros_like = re.compile(r"rclpy|rcl_interfaces|builtin_interfaces|ament_index_python|launch(_ros)?|tf2_ros|\w+_msgs")
    imported = set()
    for folder in ("mocap_nodes", "launch"):
        for dirpath, _, files in os.walk(os.path.join(root, folder)):
            for name in files:
                if name.endswith(".py"):
                    tree = ast.parse(open(os.path.join(dirpath, name), encoding="utf-8").read())
                    for node in ast.walk(tree):
                        if isinstance(node, ast.Import):
                            imported |= {a.name.split(".")[0] for a in node.names}
                        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                            imported.add(node.module.split(".")[0])
    needed = {m for m in imported if ros_like.fullmatch(m)}
    assert "rclpy" in needed and "sensor_msgs" in needed
    assert needed <= deps, f"imported but not in package.xml: {sorted(needed - deps)}"
    assert "python3-scipy" in deps and "python3-numpy" in deps
