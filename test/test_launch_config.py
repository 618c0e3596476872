"""launch_config: launch arguments -> node specs, and the launch file only names what exists."""
from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest
import yaml

from mocap_nodes import launch_config as lc
from mocap_nodes.core.errors import ParameterError

REPO = Path(__file__).resolve().parents[1]


def _setup_dict(name: str) -> dict:
    """A dict literal assigned at module level in setup.py (without running setup())."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == name for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError(f"{name} not in setup.py")


def test_every_node_and_override_exists():
    from mocap_nodes.nodes import child
    scripts = _setup_dict("NODE_SCRIPTS")
    args = lc.parse_launch_args({})
    overrides = lc.node_overrides(args)
    assert set(overrides) <= set(lc.NODES)
    for name, info in lc.NODES.items():
        assert scripts[name] == f"mocap_nodes.nodes.child:{name}"  # executable == console script
        assert child.NODE_MODULES[name] == info.module and callable(getattr(child, name))
        if not info.available:
            continue
        mod = importlib.import_module(info.module)
        assert hasattr(mod, info.class_name) and hasattr(mod, "main")
        assert (REPO / "config" / info.config_file).is_file()
        unknown = set(overrides.get(name, {})) - set(mod.PARAMETERS)
        assert not unknown, f"{name}: launch overrides name undeclared parameters {unknown}"
    for name, src, dst in [(n, s, d) for n, rs in lc.node_remappings(args).items() for s, d in rs]:
        assert name in lc.NODES and src and dst.startswith("/")


def test_launch_file_declares_exactly_the_arguments():
    text = (REPO / "launch" / "mocap.launch.py").read_text()
    tree = ast.parse(text)  # valid Python
    fn = [n.name for n in tree.body if isinstance(n, ast.FunctionDef)]
    assert "generate_launch_description" in fn
    assert "lc.LAUNCH_ARGUMENTS" in text and "lc.node_specs" in text and "lc.robot_state_publisher_spec" in text
    # names used as LaunchConfiguration must all be declared arguments (they come from the table)
    assert "LaunchConfiguration(k)" in text
    assert "additional_env=dict(s.environment)" in text  # the Fast DDS profile reaches the nodes
    assert "ParameterValue(v, value_type=str)" in text   # strings (URDF, topics) are not YAML-parsed


def test_fastdds_profile_environment(tmp_path):
    """fastdds_profile: auto = the package's profile unless the environment names one (the
    user's wins), none = nothing, a path = that file; every spec carries it."""
    var = lc.FASTDDS_PROFILE_ENV[0]
    shipped = (lc.REPO_CONFIG_DIR / lc.FASTDDS_PROFILE_FILE).resolve()
    import xml.etree.ElementTree as ET
    root = ET.parse(shipped).getroot()  # well-formed, a large shared-memory segment
    sizes = [int(e.text) for e in root.iter() if e.tag.endswith("segment_size")]
    assert sizes and min(sizes) >= 8 * 1024 * 1024
    auto = lc.parse_launch_args({})
    assert auto.fastdds_profile == "auto"
    assert lc.node_environment(auto, environ={}) == {var: str(shipped)}
    for v in lc.FASTDDS_PROFILE_ENV:
        assert lc.node_environment(auto, environ={v: "/their/profile.xml"}) == {}
    assert lc.node_environment(lc.parse_launch_args({"fastdds_profile": "none"}), environ={}) == {}
    mine = tmp_path / "mine.xml"
    mine.write_text("<profiles/>")
    own = lc.parse_launch_args({"fastdds_profile": str(mine)})
    assert lc.node_environment(own, environ={var: "/x.xml"}) == {var: str(mine.resolve())}
    assert lc.node_environment(auto, share_dir=str(tmp_path), environ={}) == {}  # not installed there
    with pytest.raises(ParameterError, match="fastdds_profile"):
        lc.parse_launch_args({"fastdds_profile": str(tmp_path / "missing.xml")})
    specs = lc.node_specs(own, include_unavailable=True)
    assert specs and all(s.environment == {var: str(mine.resolve())} for s in specs)


def test_defaults_and_specs():
    args = lc.parse_launch_args({})
    assert args == lc.LaunchArgs()
    specs = lc.node_specs(args, include_unavailable=True)
    assert [s.name for s in specs] == list(lc.NODES)
    kp = specs[0]
    assert kp.remappings == [("image", "/camera/image_raw"), ("camera_info", "/camera/camera_info")]
    assert kp.parameters == {"max_people": 1, "image_transport": "raw", "use_sim_time": False}
    phys = [s for s in specs if s.name == "physics_node"][0]
    assert phys.parameters["subject_height_m"] == 1.70 and phys.parameters["subject_mass_kg"] == 70.0
    assert all(Path(f).name == lc.NODES[s.name].config_file for s in specs for f in s.parameter_files)
    assert "queue_size" not in phys.parameters                  # a live camera: the config's 3
    assert lc.load_node_parameters(phys)["queue_size"] == 3


def test_replay_queues_instead_of_dropping():
    """replay:=true gives the keypoint, physics and scene-contact nodes a long queue (over the
    configs); no other node changes."""
    live = {s.name: s for s in lc.node_specs(lc.parse_launch_args({}), include_unavailable=True)}
    specs = {s.name: s for s in lc.node_specs(lc.parse_launch_args({"replay": "true"}), include_unavailable=True)}
    assert lc.load_node_parameters(specs["physics_node"])["queue_size"] == lc.REPLAY_QUEUE_SIZE > 3
    assert lc.load_node_parameters(live["scene_contact_node"])["queue_size"] == 1     # live: the newest frame
    assert lc.load_node_parameters(specs["scene_contact_node"])["queue_size"] == lc.REPLAY_QUEUE_SIZE
    assert lc.load_node_parameters(live["keypoint_node"])["queue_size"] == 1          # live: the newest image
    assert lc.load_node_parameters(specs["keypoint_node"])["queue_size"] == lc.REPLAY_QUEUE_SIZE
    for name in specs:
        if name not in ("keypoint_node", "physics_node", "scene_contact_node"):
            assert specs[name].parameters == live[name].parameters
    with pytest.raises(ParameterError, match="replay: expected true or false"):
        lc.parse_launch_args({"replay": "sometimes"})


def test_arguments_map_to_parameters(tmp_path):
    user = tmp_path / "user.yaml"
    user.write_text(yaml.safe_dump({"contact_node": {"ros__parameters": {"estimator": "geometric",
                                                                          "max_gap_s": 0.5}},
                                    "/**": {"ros__parameters": {"diagnostics_period": 2.0}}}))
    args = lc.parse_launch_args({"image": "/cam/img", "camera_info": "/cam/info", "compressed": "true",
                                 "config": str(user), "height_m": "1.85", "mass_kg": "90",
                                 "max_people": "3", "use_sim_time": "True",
                                 "nodes": "keypoint_node,contact_node"})
    specs = {s.name: s for s in lc.node_specs(args)}
    assert set(specs) == {"keypoint_node", "contact_node"}
    kp = specs["keypoint_node"]
    assert ("image/compressed", "/cam/img/compressed") in kp.remappings
    assert kp.parameters["image_transport"] == "compressed" and kp.parameters["max_people"] == 3
    merged = lc.load_node_parameters(specs["contact_node"])
    assert merged["estimator"] == "geometric" and merged["max_gap_s"] == 0.5       # user file wins
    assert merged["diagnostics_period"] == 2.0                                     # wildcard section
    assert merged["camera_info_topic"] == "/cam/info" and merged["use_sim_time"] is True  # overrides last
    assert merged["num_threads"] == 1                                              # package default kept


def test_robot_state_publisher_spec():
    assert lc.robot_state_publisher_spec(lc.parse_launch_args({})) is None
    spec = lc.robot_state_publisher_spec(lc.parse_launch_args({"rsp_person_id": "abcde", "height_m": "1.6"}))
    assert spec.package == "robot_state_publisher"
    assert ("joint_states", "/humans/bodies/abcde/joint_states") in spec.remappings
    assert "l_knee_flexion_abcde" in spec.parameters["robot_description"]
    # the physics node sends that node the URDF of the person's rebuilt bodies; not without it
    args = lc.parse_launch_args({"rsp_person_id": "abcde"})
    template = lc.node_overrides(args)["physics_node"]["robot_state_publisher_node"]
    assert template.replace("{id}", "abcde") == spec.name
    assert "robot_state_publisher_node" not in lc.node_overrides(lc.parse_launch_args({}))["physics_node"]


@pytest.mark.parametrize("values, match", [
    ({"height_m": "tall"}, "height_m: expected a number"),
    ({"height_m": "5"}, "height_m: expected a value in"),
    ({"mass_kg": "nan"}, "mass_kg"),
    ({"max_people": "0"}, "max_people"),
    ({"max_people": "1.5"}, "expected an integer"),
    ({"compressed": "maybe"}, "expected true or false"),
    ({"image": ""}, "expected a topic name"),
    ({"image": "/bad-topic"}, "image: expected a topic name, got '/bad-topic'"),
    ({"image": "/9cam"}, "image: expected a topic name.*must not start with a number"),
    ({"image": "/camera/"}, "image: expected a topic name"),
    ({"image": "a//b"}, "image: expected a topic name"),
    ({"image": "{node}/img"}, "image: expected a topic name"),
    ({"camera_info": "/cam/ci!"}, "camera_info: expected a topic name, got '/cam/ci!'"),
    ({"camera_info": "/bad topic"}, "camera_info: expected a topic name"),
    ({"config": "/no/such.yaml"}, "existing YAML"),
    ({"nodes": "keypoint_node,nope"}, "unknown"),
    ({"rsp_person_id": "ABC"}, "5 lowercase letters"),
    ({"imagee": "/x"}, "unknown launch arguments"),
    ({"ground_mode": "gps"}, "ground_mode: expected one of"),
    ({"world_frame": "/odom"}, "world_frame: expected a TF frame id"),
    ({"world_frame": "my odom"}, "world_frame: expected a TF frame id"),
])
def test_bad_arguments(values, match):
    with pytest.raises(ParameterError, match=match):
        lc.parse_launch_args(values)


def test_ground_mode_and_world_frame_reach_their_nodes():
    # a robot's moving camera: ros2 launch ... ground_mode:=tf world_frame:=odom
    args = lc.parse_launch_args({"ground_mode": "tf", "world_frame": "odom"})
    ov = lc.node_overrides(args)
    assert ov["physics_node"]["ground_mode"] == "tf"
    assert all(ov[n]["world_frame"] == "odom" for n in ("contact_node", "physics_node", "scene_contact_node", "mass_cue_node"))
    # the scene-contact and mass nodes follow the moving camera from TF too
    assert all(ov[n]["camera_pose_source"] == "tf" for n in ("contact_node", "scene_contact_node", "mass_cue_node"))
    fixed = lc.node_overrides(lc.parse_launch_args({"ground_mode": "auto"}))
    assert all("camera_pose_source" not in o for o in fixed.values())
    default = lc.node_overrides(lc.parse_launch_args({}))       # empty: the configs decide
    assert all("world_frame" not in o and "ground_mode" not in o and "camera_pose_source" not in o
               for o in default.values())


def test_bad_parameter_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("- a list\n- not a mapping\n")
    spec = lc.NodeSpec(name="contact_node", executable="contact_node", parameter_files=[str(bad)])
    with pytest.raises(ParameterError, match="keyed by node name"):
        lc.load_node_parameters(spec)
    (tmp_path / "broken.yaml").write_text("a: [1, 2\n")
    spec.parameter_files = [str(tmp_path / "broken.yaml")]
    with pytest.raises(ParameterError, match="cannot read"):
        lc.load_node_parameters(spec)


def test_field_summaries_from_dataclass_docstrings():
    """Each stage parameter's yaml comment is the first sentence of its docstring entry: a
    shared head names both fields, continuation lines join, the next sentence is cut, a field
    the docstring does not document is left out (the caller falls back to its name)."""
    import dataclasses

    from mocap_nodes.nodes.params import field_summaries

    @dataclasses.dataclass
    class P:
        """Parameters.

        Gains:
          kp / kd = 10 / 2 [1/s^2, 1/s]: the PD gains
            of all joints. 2026-12-20, measured: long story.
          alpha: mentions beta_gain here. Second sentence.
        Other:
          gamma_s = 0.5 [s]: a time constant (the thesis' value).
        """
        kp: float = 10.0
        kd: float = 2.0
        alpha: float = 1.0
        beta_gain: float = 0.0
        gamma_s: float = 0.5
        undocumented: int = 3

    s = field_summaries(P)
    assert s["kp"] == s["kd"] == "kp / kd = 10 / 2 [1/s^2, 1/s]: the PD gains of all joints"
    assert s["alpha"] == "alpha: mentions beta_gain here"
    assert s["beta_gain"] == s["alpha"]          # mentioned in another entry, not a head
    assert s["gamma_s"] == "gamma_s = 0.5 [s]: a time constant (the thesis' value)"
    assert "undocumented" not in s
    assert field_summaries(type("NoDoc", (), {"__doc__": None, "__dataclass_fields__": {}})) == {}
    long = field_summaries(P, max_chars=20)["kp"]
    assert len(long) <= 20 and long.endswith("...") and long.startswith("kp / kd = 10")


def test_physics_yaml_comments_document_every_stage_parameter():
    """Every fit.* / physics.* key of the physics node has a docstring summary, not just its name."""
    from mocap_nodes.nodes import physics_node as pn
    stage = {k: d for k, (_, d) in pn.PARAMETERS.items() if k.startswith(("fit.", "physics."))}
    assert len(stage) > 50
    bare = [k for k, d in stage.items() if d.startswith(("FitParams.", "PhysicsParams."))]
    assert not bare, f"stage parameters without a docstring entry: {bare}"


@pytest.mark.parametrize("topic", ["/camera/image_raw", "camera/image", "image", "~/image", "/_a/b_2"])
def test_valid_topic_names_are_accepted(topic):
    """Relative and private names are legal ROS names too (the node resolves them)."""
    assert lc.topic_name_error(topic) == ""
    assert lc.parse_launch_args({"image": topic, "camera_info": topic}).image == topic


def test_topic_name_rules_without_rclpy(monkeypatch):
    """Where rclpy does not import, the same rules apply (the fallback pattern)."""
    import builtins
    real_import = builtins.__import__

    def no_rclpy(name, *args, **kw):
        if name.startswith("rclpy"):
            raise ImportError(name)
        return real_import(name, *args, **kw)
    monkeypatch.setattr(builtins, "__import__", no_rclpy)
    for good in ("/camera/image_raw", "camera/image", "~/image", "~"):
        assert lc.topic_name_error(good) == "", good
    for bad in ("/bad-topic", "/9cam", "/cam/ci!", "/a/", "a//b", "/", "/bad topic", "{node}"):
        assert lc.topic_name_error(bad), bad


def test_parameter_sources(tmp_path):
    """load_node_parameters says where each value came from (for error messages)."""
    user = tmp_path / "user.yaml"
    user.write_text("contact_node:\n  ros__parameters:\n    max_gap_s: 0.5\n")
    spec = lc.node_specs(lc.parse_launch_args({"nodes": "contact_node", "config": str(user)}))[0]
    sources: dict = {}
    lc.load_node_parameters(spec, sources=sources)
    assert sources["max_gap_s"] == str(user)
    assert sources["camera_info_topic"] == "launch arguments"
    assert sources["num_threads"].endswith("contact.yaml")
    (tmp_path / "list.yaml").write_text("contact_node:\n  ros__parameters: [1, 2]\n")
    spec.parameter_files = [str(tmp_path / "list.yaml")]
    with pytest.raises(ParameterError, match="must be a mapping"):
        lc.load_node_parameters(spec)


def test_config_file_problems_are_warned(tmp_path):
    # a section for no node of the package, one without ros__parameters, and a parameter a
    # launch argument sets anyway: each named, with what to do instead
    cfg = tmp_path / "user.yaml"
    cfg.write_text("phyiscs_node:\n  ros__parameters:\n    queue_size: 5\n"
                   "contact_node:\n  threshold: 0.4\n"
                   "physics_node:\n  ros__parameters:\n    subject_height_m: 1.55\n    physics.kp_joint: 900.0\n")
    warnings = lc.config_warnings(lc.parse_launch_args({"config": str(cfg)}))
    assert len(warnings) == 3, warnings
    assert "'phyiscs_node' is not one of this package's nodes" in warnings[0]
    assert "'contact_node' has no ros__parameters" in warnings[1]
    assert "physics_node.subject_height_m is set by the launch argument height_m" in warnings[2]
    assert lc.config_warnings(lc.parse_launch_args({})) == []
    # a key beside ros__parameters (indented one level too little) is named
    cfg.write_text("contact_node:\n  ros__parameters:\n    min_confidence: 0.4\n  contact_threshold: 0.6\n")
    warnings = lc.config_warnings(lc.parse_launch_args({"config": str(cfg)}))
    assert warnings == [f"config {cfg}: contact_node: contact_threshold beside ros__parameters (not inside it) "
                        "is not used"], warnings
    # use_sim_time in the file: the launch argument (default false) sets it on every node
    cfg.write_text("/**:\n  ros__parameters:\n    use_sim_time: true\n")
    warnings = lc.config_warnings(lc.parse_launch_args({"config": str(cfg)}))
    assert len(warnings) == len(lc.NODES) and all("use_sim_time is set by the launch argument use_sim_time"
                                                   in w for w in warnings), warnings
    # ... the same value as the argument's: nothing is lost, nothing to warn
    cfg.write_text("/**:\n  ros__parameters:\n    use_sim_time: false\n"
                   "physics_node:\n  ros__parameters:\n    subject_mass_kg: 70\n")
    assert lc.config_warnings(lc.parse_launch_args({"config": str(cfg)})) == []
    assert len(lc.config_warnings(lc.parse_launch_args({"config": str(cfg), "use_sim_time": "true"}))) == len(lc.NODES)
    # a typo in the /** section (each node takes only its own names from it): warned with the
    # closest names; a name some node declares is not
    cfg.write_text("/**:\n  ros__parameters:\n    camera_heigth_m: 1.5\n    camera_pitch_rad: 0.1\n")
    warnings = lc.config_warnings(lc.parse_launch_args({"config": str(cfg)}))
    assert len(warnings) == 1 and "/**.camera_heigth_m is a parameter of no node" in warnings[0], warnings
    assert "did you mean camera_height_m" in warnings[0]
    # nested names (ROS's dotted parameters) and rclpy's own are names too: not warned
    cfg.write_text("/**:\n  ros__parameters:\n    physics:\n      kp_joint: 900.0\n"
                   "    start_type_description_service: false\n"
                   "    qos_overrides:\n      /clock:\n        subscription:\n          depth: 5\n")
    assert lc.config_warnings(lc.parse_launch_args({"config": str(cfg)})) == []


def test_readme_parameter_tables_equal_the_declared_parameters():
    # every parameter in the README; generated from the PARAMETERS tables
    from mocap_nodes.nodes.params import package_parameter_tables, readme_with_parameters, render_markdown
    text = (lc.REPO_CONFIG_DIR.parent / "README.md").read_text()
    assert readme_with_parameters(text) == text, \
        "README parameter tables are stale: python -m mocap_nodes.nodes.params --readme README.md"
    tables = package_parameter_tables()
    assert [t[0] for t in tables] == list(lc.NODES)
    for name, _, params in tables:
        for p in params:
            assert f"| `{p}` |" in text, (name, p)
    md = render_markdown([("n", "n.yaml", {"a": ("x|y", "a <b> | c")})])
    assert '| `a` | `"x\\|y"` | a &lt;b&gt; \\| c |' in md
    md = render_markdown([("n", "n.yaml", {"a": (1, ":class:`~a.b.Cls` and ``<x>`` <y>")})])
    assert "| `a` | `1` | `Cls` and `<x>` &lt;y&gt; |" in md, md
    assert ":class:" not in text and "``" not in text.split("parameters:begin")[1].split("parameters:end")[0]


def test_params_tool_errors_are_one_line(tmp_path, capsys):
    from mocap_nodes.nodes.params import main
    out = tmp_path / "contact.yaml"
    assert main(["mocap_nodes.nodes.contact_node", str(out)]) == 0
    assert out.read_text() == (lc.REPO_CONFIG_DIR / "contact.yaml").read_text()
    no_markers = tmp_path / "README.md"
    no_markers.write_text("# nothing generated here\n")
    for argv, want in ((["mocap_nodes.nodes.nope", str(out)], "ModuleNotFoundError"),
                       (["mocap_nodes.core.scene", str(out)], "NODE_NAME"),
                       (["--readme", str(tmp_path / "missing.md")], "FileNotFoundError"),
                       (["--readme", str(no_markers)], "no <!-- parameters:begin"), (["--help"], "usage:"), ([], "usage:")):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert want in err and err.count("\n") == 1, (argv, err)
    assert no_markers.read_text() == "# nothing generated here\n"


@pytest.mark.parametrize("delay_s, codes", [(0.3, (130,)), (0.7, (0, 130))])
def test_a_node_executable_stopped_while_importing_exits_quietly(delay_s, codes):
    """Ctrl-C (SIGINT) while the node executable is still importing its module (numpy,
    pinocchio, casadi: about a second) ends it with 130 and no KeyboardInterrupt traceback
    (before 2026-12-21 the console scripts imported the module directly and printed one)."""
    import os
    import signal
    import subprocess
    import sys
    import time
    exe = Path(sys.executable).parent / "physics_node"
    if not exe.is_file():
        pytest.skip("the package's console scripts are not installed in this environment")
    proc = subprocess.Popen([str(exe)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ))
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    # at 0.3 s it is importing (130); at 0.7 s it may be up already (its own clean Ctrl-C: 0)
    assert proc.returncode in codes, (proc.returncode, err[-2000:])
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-2000:]


def test_a_running_node_stopped_by_quick_sigints_exits_quietly():
    """SIGINTs in quick succession (a terminal's Ctrl-C reaching the launcher's process
    group, then the launcher's own stop signal) stop a running node once and quietly: exit
    0 or 130, no traceback (a second one landing in the clean-up printed one in about 1 of 7
    group Ctrl-Cs before 2026-12-21; this burst does not hit that window reliably, it guards
    the handler that closes it: a first version of it let rclpy's shutdown hand SIGINT back
    to the default action, and the burst then killed the node, -2)."""
    import os
    import signal
    import subprocess
    import sys
    import time
    exe = Path(sys.executable).parent / "contact_node"
    if not exe.is_file():
        pytest.skip("the package's console scripts are not installed in this environment")
    for _ in range(3):
        proc = subprocess.Popen([str(exe)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=dict(os.environ))
        time.sleep(5.0)  # imported, configured, spinning
        for _ in range(40):  # a burst over ~20 ms: some land in the stop's clean-up
            proc.send_signal(signal.SIGINT)
            time.sleep(0.0005)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode in (0, 130), (proc.returncode, err[-2000:])
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-2000:]
