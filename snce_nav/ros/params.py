"""ROS parameters of the nodes: the SimConfig fields (same names, same defaults) plus each node's own settings.

Every node that needs the simulator's settings (sim_node, policy_node, recorder_node) declares all SimConfig
fields, so one parameters file with a ``/**:`` section configures the whole graph consistently
(``config/snce_nav.yaml``). Parameters are declared with dynamic typing and converted here, so ``dt: 1`` in a
YAML file is accepted for a float field; SimConfig then validates the values.
"""
from __future__ import annotations

import dataclasses
from enum import Enum
from pathlib import Path
from typing import Any, Mapping

from snce_nav.sim.config import SimConfig


def _field_default(f: dataclasses.Field) -> Any:
    value = f.default
    return value.value if isinstance(value, Enum) else value


SIM_FIELDS: dict[str, Any] = {f.name: _field_default(f) for f in dataclasses.fields(SimConfig)}


def _coerce(name: str, value: Any, default: Any) -> Any:
    """Convert a parameter value to the type of its default (int -> float allowed), else raise ValueError."""
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif isinstance(default, str):
        if isinstance(value, str):
            return value
    raise ValueError(f"parameter '{name}': expected {type(default).__name__}, got {value!r}")


def sim_config_from_values(values: Mapping[str, Any]) -> SimConfig:
    """SimConfig from parameter values (missing fields keep their defaults)."""
    fields = {name: _coerce(name, values[name], default) for name, default in SIM_FIELDS.items() if name in values}
    return SimConfig.from_dict(fields)


def sim_config_to_values(config: SimConfig) -> dict[str, Any]:
    """Parameter values of a SimConfig (enums as their strings)."""
    return config.to_dict()


def declare_parameters(node: Any, defaults: Mapping[str, Any]) -> dict[str, Any]:
    """Declare ``defaults`` on an rclpy node (dynamic typing) and return their values, type-checked."""
    from rcl_interfaces.msg import ParameterDescriptor

    out = {}
    for name, default in defaults.items():
        descriptor = ParameterDescriptor(dynamic_typing=True)
        value = node.declare_parameter(name, default, descriptor).value
        out[name] = _coerce(name, value, default)
    return out


def declare_sim_config(node: Any) -> SimConfig:
    """Declare every SimConfig field as a parameter of ``node`` and build the config from their values."""
    return sim_config_from_values(declare_parameters(node, SIM_FIELDS))


def write_params_file(path: Path | str, sections: Mapping[str, Mapping[str, Any]]) -> Path:
    """A ROS 2 parameters file: {node name or "/**": {param: value}} -> YAML with ros__parameters."""
    import yaml

    path = Path(path)
    doc = {node: {"ros__parameters": dict(values)} for node, values in sections.items()}
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return path


def read_params_file(path: Path | str) -> dict[str, dict[str, Any]]:
    """{node name or "/**": {param: value}} from a ROS 2 parameters file."""
    import yaml

    doc = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or {}
    return {node: dict((body or {}).get("ros__parameters", {})) for node, body in doc.items()}


# Each node's own parameters with their defaults (config/snce_nav.yaml repeats them; a test keeps them equal).
SIM_NODE_DEFAULTS: dict[str, Any] = {
    "mode": "lockstep",  # lockstep: one dt per command for the current state | realtime: a 1/dt wall-clock timer
    "phase": "test",  # case set of auto-reset and of reset requests with seed -1
    "seed_offset": -1,  # first case seed; -1: CrowdNav's offset of the phase (val 0, test 1000, train 2000)
    "auto_reset": True,  # start the next case by itself (at start-up and after each episode)
    "episodes": 0,  # with auto_reset: stop after this many episodes (0: no limit)
    "enable_stamped_cmd_vel": False,  # cmd_vel is geometry_msgs/TwistStamped (Nav2's parameter name)
    "cmd_timeout": 0.5,  # s (realtime): a command older than this is stale and the robot gets zero velocity
    "reply_timeout": 0.5,  # s (lockstep): how long a reset waits for the reply to the last state
    "wait_for_policy": True,  # lockstep: publish the first state only once a cmd_vel publisher is matched
    "min_subscribers": 1,  # start an episode only once crowd/state has this many subscriptions (e.g. + recorder)
    "publish_odom": True,  # nav_msgs/Odometry on odom and geometry_msgs/PoseStamped on goal_pose
    "publish_clock": True,  # rosgraph_msgs/Clock on /clock (the graph's sim time)
    "base_frame": "base_link",
    "state_qos_depth": 1000,  # KEEP_LAST depth of crowd/state (reliable): 1 s of history at 1 kHz
}
POLICY_NODE_DEFAULTS: dict[str, Any] = {
    "policy": "bc-snce",  # a name of snce_nav.policies.registry (default: the shipped Social-NCE policy)
    "checkpoint": "",  # state_dict file for learned policies ("" = the policy's default)
    "enable_stamped_cmd_vel": False,
    "stale_after": 0.0,  # s; an older state gets zero velocity (0: 2 * dt; < 0: never stale)
    "latency_log_period": 10.0,  # s of wall time between decision-latency log lines
    "stats_file": "",  # write decision-latency figures as JSON here at shutdown ("" = don't)
}
RECORDER_NODE_DEFAULTS: dict[str, Any] = {
    "bag": "",  # bag directory to create ("" = bags/crowd_<date>_<time>)
    "state_topic": "crowd/state",
    "status_topic": "episode/status",
    "qos_depth": 10000,  # KEEP_LAST depth of the reliable subscriptions
    "policy": "",  # written into the bag's metadata (what drove the robot)
}
