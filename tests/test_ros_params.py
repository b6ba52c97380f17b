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
