"""ROS parameters: the shipped YAML equals the code's defaults, values convert and validate; the core stays ROS-free."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from snce_nav.ros.params import (POLICY_NODE_DEFAULTS, RECORDER_NODE_DEFAULTS, SIM_FIELDS, SIM_NODE_DEFAULTS,
                                 read_params_file, sim_config_from_values, sim_config_to_values, write_params_file)
from snce_nav.sim.config import SimConfig
from snce_nav.sim.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
YAML = REPO / "config" / "snce_nav.yaml"


def test_shipped_yaml_holds_exactly_the_code_defaults():
    sections = read_params_file(YAML)
    assert sections["/**"] == SIM_FIELDS
    assert sim_config_from_values(sections["/**"]) == SimConfig()
    own = {k: v for k, v in sections["/**/policy_node"].items() if k != "use_sim_time"}
    assert sections["/**/sim_node"] == SIM_NODE_DEFAULTS
    assert own == POLICY_NODE_DEFAULTS
    assert {k: v for k, v in sections["/**/recorder_node"].items() if k != "use_sim_time"} == RECORDER_NODE_DEFAULTS
    for name, values in sections.items():  # same types as the defaults (ROS parameters are typed)
        for key, value in values.items():
            default = {**SIM_FIELDS, **SIM_NODE_DEFAULTS, **POLICY_NODE_DEFAULTS, **RECORDER_NODE_DEFAULTS}.get(key)
            if default is not None:
                assert type(value) is type(default), f"{name}: {key}"


def test_sim_config_round_trips_through_parameter_values(tmp_path):
    config = SimConfig(human_num=10, scenario="square_crossing", kinematics="unicycle", robot_visible=True)
    path = write_params_file(tmp_path / "p.yaml", {"sim_node": sim_config_to_values(config)})
    assert sim_config_from_values(read_params_file(path)["sim_node"]) == config


def test_integer_for_a_float_parameter_is_accepted_wrong_types_and_values_are_not():
    assert sim_config_from_values({"dt": 1, "time_limit": 30}).dt == 1.0
    with pytest.raises(ValueError, match="'human_num'"):
        sim_config_from_values({"human_num": 2.5})
    with pytest.raises(ValueError, match="'robot_visible'"):
        sim_config_from_values({"robot_visible": "yes"})
    with pytest.raises(ConfigError):
        sim_config_from_values({"dt": -0.1})


def test_the_core_never_imports_rclpy():
    code = ("import sys, pkgutil, importlib, snce_nav\n"
            "for m in pkgutil.walk_packages(snce_nav.__path__, 'snce_nav.'):\n"
            "    if not m.name.startswith('snce_nav.ros'):\n"
            "        importlib.import_module(m.name)\n"
            "bad = sorted(n for n in sys.modules if n.split('.')[0] in ('rclpy', 'snce_nav_msgs', 'rosidl_runtime_py'))\n"
            "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, timeout=120)


def test_launch_file_starts_the_installed_executables_with_the_shipped_parameters():
    import ast

    tree = ast.parse((REPO / "launch" / "snce_nav.launch.py").read_text())
    executables = {kw.value.value for node in ast.walk(tree) if isinstance(node, ast.Call)
                   for kw in node.keywords if kw.arg == "executable"}
    assert executables == {"sim_node", "policy_node", "recorder_node"}
    setup = (REPO / "setup.py").read_text()
    for exe in executables:
        assert f'"{exe} = ' in setup  # a console script, installed to lib/snce_nav by colcon
    assert '"config", "snce_nav.yaml"' in (REPO / "launch" / "snce_nav.launch.py").read_text()


# ---------------------------------------------------------------------------- precedence, ranges, unknown names
def test_precedence_rules_resolve_files_in_order_the_node_section_over_wildcard_and_p_last(tmp_path):
    from snce_nav.ros.params import resolve_overrides

    # what launch_ros writes for a Node's dict parameters: a /** section, passed after the user's file
    launch = write_params_file(tmp_path / "launch.yaml", {"/**": {"episodes": 7, "mode": "realtime"}})
    own = write_params_file(tmp_path / "own.yaml", {"/**": {"episodes": 1}, "sim_node": {"episodes": 2}})
    argv = ["sim_node", "--ros-args", "--params-file", str(YAML), "--params-file", str(launch),
            "-p", "min_subscribers:=4", "-r", "__node:=x", "-p", "base_frame:=odom"]
    r = resolve_overrides(argv, "/sim_node")
    assert (r.values["episodes"], r.values["mode"], r.values["min_subscribers"]) == (7, "realtime", 4)
    assert r.values["base_frame"] == "odom" and r.values["dt"] == 0.25
    assert r.where["episodes"] == f"{launch} [/**]" and r.where["min_subscribers"] == "-p min_subscribers:=4"
    # -p beats a file given after it; within one file the node's own section beats /**
    r = resolve_overrides(["n", "--ros-args", "-p", "episodes:=9", "--params-file", str(own)], "/sim_node")
    assert r.values["episodes"] == 9
    assert resolve_overrides(["n", "--ros-args", "--params-file", str(own)], "/sim_node").values["episodes"] == 2
    assert resolve_overrides(["n", "--ros-args", "--params-file", str(own)], "/other").values["episodes"] == 1
    assert resolve_overrides(["n", "--ros-args", "--params-file", str(YAML)], "/ns/policy_node").values[
        "use_sim_time"] is True
    assert "mode" not in resolve_overrides(["n", "--ros-args", "--params-file", str(YAML)], "/policy_node").values


def test_out_of_range_values_and_broken_files_raise_one_clear_error(tmp_path):
    from snce_nav.ros.errors import ParameterError
    from snce_nav.ros.params import check_value, resolve_overrides

    for name, value in (("episodes", -5), ("seed_offset", -100), ("human_num", 0), ("latency_log_period", 0.0),
                        ("mode", "fast"), ("stale_after", float("nan")), ("qos_depth", 0)):
        with pytest.raises(ParameterError, match=f"'{name}'"):
            check_value(name, value)
    assert check_value("seed_offset", -1) == -1 and check_value("stale_after", -1.0) == -1.0
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters: [1, 2\n")
    with pytest.raises(ParameterError, match="bad.yaml: not valid YAML"):
        resolve_overrides(["n", "--ros-args", "--params-file", str(bad)], "/sim_node")
    with pytest.raises(ParameterError, match="missing.yaml"):
        resolve_overrides(["n", "--ros-args", "--params-file", str(tmp_path / "missing.yaml")], "/sim_node")


def _start(graph, executable, files=(), params=None, name=None):
    """A node process with real ``-p`` arguments (NodeGraph.start writes a file instead)."""
    from snce_nav.ros.processes import NodeProcess, node_command

    name = name or executable
    proc = NodeProcess(name, node_command(executable, files, params=params), graph.env, graph.log_dir / f"{name}.log")
    graph.processes[name] = proc
    return proc


def _get_parameters(probe, node: str, names: list[str]) -> dict:
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python

    client = probe.node.create_client(GetParameters, f"/{node}/get_parameters")
    probe.spin_until(client.service_is_ready, 60, f"{node}'s parameter service")
    response = probe.call(client, GetParameters.Request(names=names), 10, f"{node}'s parameters")
    return {n: parameter_value_to_python(v) for n, v in zip(names, response.values)}


def test_every_way_of_setting_a_parameter_takes_effect_in_the_running_nodes(tmp_path):
    # With the shipped YAML loaded, rcl dropped -p episodes/min_subscribers/bag and a later /** file's values
    pytest.importorskip("snce_nav_msgs")
    from ros_support import ros_graph

    launch = write_params_file(tmp_path / "launch_policy.yaml",  # as launch_ros writes {"policy": ...}
                               {"/**": {"policy": "orca", "stale_after": 0.3, "max_speed": 7.0}})
    bag = tmp_path / "bag_from_p"
    with ros_graph(tmp_path) as (graph, probe):
        sim = _start(graph, "sim_node", [YAML], {"episodes": 3, "min_subscribers": 5, "human_num": 4})
        policy = _start(graph, "policy_node", [YAML, launch], {"max_speed": 9.0, "use_sim_time": False})
        recorder = _start(graph, "recorder_node", [YAML], {"bag": str(bag), "human_num": 4})
        got = _get_parameters(probe, "sim_node", ["episodes", "min_subscribers", "human_num", "mode"])
        assert got == {"episodes": 3, "min_subscribers": 5, "human_num": 4, "mode": "lockstep"}, sim.log_text()
        got = _get_parameters(probe, "policy_node", ["policy", "stale_after", "max_speed", "use_sim_time",
                                                     "latency_log_period"])
        assert got == {"policy": "orca", "stale_after": 0.3, "max_speed": 9.0, "use_sim_time": False,
                       "latency_log_period": 10.0}, policy.log_text()
        assert _get_parameters(probe, "recorder_node", ["bag"]) == {"bag": str(bag)}
        assert bag.is_dir(), recorder.log_text()


def test_launch_file_arguments_are_parameters_the_nodes_declare():
    # launch_ros turns each Node's dict into a /** file after params_file; every key must be the node's own
    import ast

    from snce_nav.ros.params import BUILTIN_PARAMETERS

    declared = {"sim_node": {**SIM_FIELDS, **SIM_NODE_DEFAULTS}, "policy_node": {**SIM_FIELDS, **POLICY_NODE_DEFAULTS},
                "recorder_node": {**SIM_FIELDS, **RECORDER_NODE_DEFAULTS}}
    tree = ast.parse((REPO / "launch" / "snce_nav.launch.py").read_text())
    seen = set()
    for call in (n for n in ast.walk(tree) if isinstance(n, ast.Call)):
        kw = {k.arg: k.value for k in call.keywords}
        if "executable" not in kw or "parameters" not in kw:
            continue
        exe = kw["executable"].value
        for item in kw["parameters"].elts:
            if isinstance(item, ast.Dict):
                keys = {k.value for k in item.keys}
                assert keys <= set(declared[exe]) | BUILTIN_PARAMETERS, (exe, keys - set(declared[exe]))
                seen |= {(exe, k) for k in keys}
    assert ("sim_node", "episodes") in seen and ("recorder_node", "bag") in seen and ("policy_node", "policy") in seen


BAD_ARGUMENTS = [
    ("policy_node", {"human_nun": 3}, "unknown parameter 'human_nun'"),
    ("policy_node", {"mode": "lockstep"}, "'mode' for policy_node (set by -p mode:=lockstep); it is a parameter of "
                                          "sim_node, not of policy_node"),
    ("recorder_node", {"human_num": 0}, "'human_num': 0 must be >= 1"),
    ("sim_node", {"episodes": -5}, "'episodes': -5 must be >= 0"),
    ("sim_node", {"seed_offset": -100}, "'seed_offset': -100 must be >= -1"),
    ("policy_node", {"latency_log_period": 0.0}, "'latency_log_period': 0.0 must be > 0"),
    ("policy_node", {"policy": "nope"}, "unknown policy 'nope'"),
    ("sim_node", {"episodes": "many"}, "'episodes': expected int"),
    # a crowd that cannot be placed on the circle: refused after the bounded placement, never a hang
    ("sim_node", {"human_num": 40}, "cannot place human 26 of human_num=40"),
    ("sim_node", {"interface": "both"}, "'interface': 'both' must be one of crowd_state, standard"),
    ("sim_node", {"people_dropout": 1.0}, "'people_dropout': 1.0 must be in [0, 1)"),
    ("policy_node", {"people_velocity_alpha": 0.0}, "'people_velocity_alpha': 0.0 must be in (0, 1]"),
    # sizes that would exhaust memory: numpy's MemoryError traceback, or "configure failed" and nothing else
    ("sim_node", {"human_num": 10**12}, "'human_num': 1000000000000 must be >= 1 and <= 1000"),
    ("policy_node", {"human_num": 10**12}, "'human_num': 1000000000000 must be >= 1 and <= 1000"),
    ("sim_node", {"state_qos_depth": 10**12}, "'state_qos_depth': 1000000000000 must be >= 1 and <= 100000"),
    # a missing checkpoint was reported against parameter 'policy'
    ("policy_node", {"checkpoint": "/nonexistent/bc.pt"}, "parameter 'checkpoint': file /nonexistent/bc.pt does "
                                                          "not exist"),
]


def test_bad_parameters_give_one_log_line_and_exit_2_for_every_node(tmp_path):
    from snce_nav.ros.processes import graph_environment, node_command, random_domain_id

    typo = write_params_file(tmp_path / "typo.yaml", {"/**": {"human_nun": 3}})
    garbage = tmp_path / "garbage.pt"
    garbage.write_text("not a state_dict\n")
    cases = BAD_ARGUMENTS + [("sim_node", None, "unknown parameter 'human_nun'"),
                             ("policy_node", {"checkpoint": str(garbage)},  # torch's multi-line error: one line
                              f"parameter 'checkpoint': policy 'bc-snce' could not load {garbage}")]
    env = graph_environment(random_domain_id())
    procs = []
    for exe, params, _ in cases:
        files = [YAML] if params is not None else [YAML, typo]
        procs.append(subprocess.Popen(node_command(exe, files, params=params), env=env, stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True))
    for (exe, params, expected), proc in zip(cases, procs):
        try:
            out, _ = proc.communicate(timeout=120)
        finally:
            proc.kill()
        assert proc.returncode == 2, (exe, params, out)
        assert expected in out and "Traceback" not in out, (exe, params, out)
        lines = [line for line in out.splitlines() if line.strip()]
        assert lines[-1].startswith(f"[FATAL] [{exe}]"), (exe, params, out)
        if exe != "sim_node" or params is not None:  # (sim_node checks names once it is made: after its info line)
            assert len(lines) == 1, (exe, params, out)
