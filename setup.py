"""ament_python / pip set-up for mocap_nodes.

`colcon build` on a full ROS 2 install uses the data_files below (ament index marker,
package.xml, launch/, config/, msg/); `pip install -e .` in a venv uses the same file.
"""
import glob
import os

from setuptools import find_packages, setup

PACKAGE = "mocap_nodes"

# console script name -> module:function. One node = one file = one executable; each goes
# through mocap_nodes.nodes.child, which runs the node module's main() and ends quietly on a
# Ctrl-C that arrives while the module is still importing.
NODE_SCRIPTS = {
    "keypoint_node": "mocap_nodes.nodes.child:keypoint_node",
    "contact_node": "mocap_nodes.nodes.child:contact_node",
    "physics_node": "mocap_nodes.nodes.child:physics_node",
    "scene_contact_node": "mocap_nodes.nodes.child:scene_contact_node",
    "mass_cue_node": "mocap_nodes.nodes.child:mass_cue_node",
}
TOOL_SCRIPTS = {
    "mocap-body": "mocap_nodes.tools.body_cli:main",
    "mocap-demo": "mocap_nodes.tools.demo:main",
    "mocap-fetch-models": "mocap_nodes.tools.fetch_models:main",
    "mocap-play": "mocap_nodes.tools.play:main",
    "mocap-bringup": "mocap_nodes.tools.bringup:cli_main",
    "mocap-process": "mocap_nodes.tools.process:main",
    "mocap-video2bag": "mocap_nodes.tools.video2bag:main",
}


def _existing(scripts):
    """Only register entry points whose module exists (nodes land issue by issue)."""
    out = []
    for name, target in scripts.items():
        module = target.split(":")[0]
        if os.path.exists(module.replace(".", os.sep) + ".py"):
            out.append(f"{name} = {target}")
    return out


def _files(pattern):
    return [f for f in glob.glob(pattern) if os.path.isfile(f)]


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", _files("launch/*")),
        (f"share/{PACKAGE}/config", _files("config/*")),
        (f"share/{PACKAGE}/msg", _files("msg/*")),
    ],
    package_data={PACKAGE: ["data/*"]},
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="mocap_nodes maintainers",
    maintainer_email="mocap-nodes@example.org",
    description="Physically plausible monocular human motion capture as ROS 2 nodes",
    license="Apache-2.0",
    entry_points={"console_scripts": _existing(NODE_SCRIPTS) + _existing(TOOL_SCRIPTS)},
)
