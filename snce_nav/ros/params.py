"""ROS parameters of the nodes: the SimConfig fields (same names, same defaults) plus each node's own settings.

Every node that needs the simulator's settings (sim_node, policy_node, recorder_node) declares all SimConfig
fields, so one parameters file with a ``/**:`` section configures the whole graph consistently
(``config/snce_nav.yaml``). Parameters are declared with dynamic typing and converted here, so ``dt: 1`` in a
YAML file is accepted for a float field; SimConfig then validates the values.
"""
from __future__ import annotations

import dataclasses
import math
import re
import sys
from enum import Enum
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from snce_nav.ros.errors import ParameterError
from snce_nav.sim.config import MAX_HUMAN_NUM, SimConfig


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
    raise ParameterError(f"parameter '{name}': expected {type(default).__name__}, got {value!r}")


def sim_config_from_values(values: Mapping[str, Any]) -> SimConfig:
    """SimConfig from parameter values (missing fields keep their defaults)."""
    fields = {name: _coerce(name, values[name], default) for name, default in SIM_FIELDS.items() if name in values}
    return SimConfig.from_dict(fields)


def sim_config_to_values(config: SimConfig) -> dict[str, Any]:
    """Parameter values of a SimConfig (enums as their strings)."""
    return config.to_dict()


def checked(name: str, value: Any, default: Any) -> Any:
    """``value`` converted to the type of ``default`` and range-checked, else ParameterError naming ``name``."""
    return check_value(name, _coerce(name, value, default))


def declare_parameters(node: Any, defaults: Mapping[str, Any], mutable: Sequence[str] = ()) -> dict[str, Any]:
    """Declare ``defaults`` on an rclpy node (dynamic typing) and return their values, type-checked and
    range-checked (``RANGES``); the values follow this module's precedence rules, not rcl's.

    Every parameter not named in ``mutable`` is read-only: the node reads it once, at start-up, so a change
    at runtime (SetParameters, ``ros2 param set``) is refused with the reason (``explain_read_only``) instead
    of reported as a success and ignored. A ``mutable`` one needs the node's own on-set callback, which checks
    and applies it."""
    from rcl_interfaces.msg import ParameterDescriptor

    resolved = node_overrides(node)
    explain_read_only(node)
    out = {}
    for name, default in defaults.items():
        how = "checked and applied by the node when set at runtime" if name in mutable else \
            f"read-only: {node.get_name()} reads it at start-up; restart it with -p {name}:=VALUE"
        descriptor = ParameterDescriptor(dynamic_typing=True, read_only=name not in mutable, description=how)
        value = resolved.values.get(name, default)
        if value is None:  # an empty YAML value: keep the default
            value = default
        try:
            value = node.declare_parameter(name, value, descriptor, ignore_override=True).value
            out[name] = check_value(name, _coerce(name, value, default))
        except ParameterError as err:
            where = resolved.where.get(name)
            raise ParameterError(f"{err} (set by {where})" if where else str(err)) from None
    return out


def explain_read_only(node: Any) -> None:
    """Make the node's refusal of a read-only parameter (rclpy: "Trying to set a read-only parameter: x.") say
    why and what to do instead; both parameter services go through ``set_parameters_atomically``."""
    if getattr(node, "_snce_explains_read_only", False):
        return
    node._snce_explains_read_only = True
    original = node.set_parameters_atomically

    def set_parameters_atomically(parameter_list):
        result = original(parameter_list)
        if not result.successful and result.reason.startswith("Trying to set a read-only parameter"):
            frozen = [q.name for q in parameter_list if node.has_parameter(q.name)
                      and node.describe_parameter(q.name).read_only]
            if frozen:
                result.reason = (f"parameter '{frozen[0]}' is read-only: {node.get_name()} reads it once, at "
                                 f"start-up; restart the node with -p {frozen[0]}:=VALUE to change it")
        return result

    node.set_parameters_atomically = set_parameters_atomically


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
    "reply_timeout": 0.5,  # s (lockstep): an unanswered state is published again after this; a reset waits
    # this long for the reply to the last state
    "abort_after": 10.0,  # s (lockstep): no step for this long ends the episode ABORTED (<= 0: never)
    "wait_for_policy": True,  # lockstep: the first state goes out once the cmd_vel publisher's node has a
    # matched crowd/state subscription (odom, people and goal_pose with interface standard)
    "min_subscribers": 1,  # start an episode only once crowd/state (plus odom with interface standard) has this
    # many subscriptions (e.g. + recorder)
    "publish_odom": True,  # nav_msgs/Odometry on odom and geometry_msgs/PoseStamped on goal_pose
    "publish_clock": True,  # rosgraph_msgs/Clock on /clock (the graph's sim time)
    "base_frame": "base_link",
    "state_qos_depth": 1000,  # KEEP_LAST depth of crowd/state (reliable): 1 s of history at 1 kHz
    "markers_rate": 10.0,  # Hz of wall time: visualization_msgs/MarkerArray on crowd/markers (0: none)
    # the robot-facing topics (snce_nav.ros.standard): standard also publishes people (PoseArray) and reads
    # body-frame (REP-103) commands; crowd_state reads world-frame commands (the simulator's actions)
    "interface": "crowd_state",  # crowd_state | standard
    "global_frame": "odom",  # frame of odom's pose, goal_pose and people (REP-105)
    "people_noise": 0.0,  # m: std of Gaussian noise on each published person position (standard)
    "people_range": 0.0,  # m: people farther than this from the robot are not published (0: no limit)
    "people_dropout": 0.0,  # probability that a person is left out of one people message
    "people_seed": 0,  # seed of the noise and dropout draws
}
POLICY_NODE_DEFAULTS: dict[str, Any] = {
    "policy": "bc-snce",  # a name of snce_nav.policies.registry (default: the shipped Social-NCE policy)
    "checkpoint": "",  # state_dict file for learned policies ("" = the policy's default)
    "enable_stamped_cmd_vel": False,
    "stale_after": 0.0,  # s; a state this much older than the newest sim time seen gets zero velocity, and
    # this much wall time without a fresh state sends one zero command (0: 2 * dt; < 0: neither)
    "latency_log_period": 10.0,  # s of wall time between decision-latency log lines
    "stats_file": "",  # write decision-latency figures as JSON here at shutdown ("" = don't)
    "autostart": True,  # configure and activate at start-up (lifecycle node; false: wait for change_state)
    "max_speed": 20.0,  # m/s: a state with a faster robot or human is refused (zero velocity)
    "max_v_pref": 10.0,  # m/s: a state with a larger robot or human v_pref is refused
    "max_position": 1000.0,  # m: a state with a position or goal coordinate beyond +-this is refused
    "max_radius": 10.0,  # m: a state with a larger robot or human radius is refused
    # the standard robot interface (interface: standard; docs/ros.md, "Run it on your robot")
    "interface": "crowd_state",  # crowd_state (snce_nav_msgs/CrowdState from sim_node) | standard
    "global_frame": "odom",  # frame of odom's pose, goal_pose, plan and people; others are refused
    "base_frame": "base_link",  # frame_id of the TwistStamped commands (the body frame)
    "control_rate": 10.0,  # Hz of wall time between commands (0: one command per odom message, lockstep)
    "people_type": "pose_array",  # pose_array (geometry_msgs/PoseArray) | people (people_msgs/People)
    "person_radius": 0.3,  # m, every person's radius (CrowdNav's)
    "people_velocity_alpha": 1.0,  # PoseArray velocity filter: weight of the newest displacement (1: none)
    "people_gate": 1.0,  # m: a detection farther than this from every track starts a new one
    "plan_lookahead": 2.0,  # m along plan (nav_msgs/Path) to the goal given to the policy
    "goal_tolerance": 0.3,  # m: within this of the goal the command is zero
    "input_timeout": 0.5,  # s of wall time: older odom or people (or none yet) give a zero command
    "max_linear_speed": 0.0,  # m/s (0: the robot's v_pref)
    "max_angular_speed": 0.0,  # rad/s (0: rotation_limit / dt for a unicycle, 0 rad/s for a holonomic robot)
    "max_linear_accel": 0.0,  # m/s^2 (0: no limit)
    "max_angular_accel": 0.0,  # rad/s^2 (0: no limit)
    # exploration noise (DART-style, as `snce-nav collect --noise`; snce_nav.sim.noise), crowd_state interface:
    # the executed command on cmd_vel, the clean one on expert/cmd_vel
    "action_noise": 0.0,  # U(-x, x) added per action axis (0: none, and no expert/cmd_vel)
    "noise_seed": 0,  # each episode's noise stream is seeded with (noise_seed, case seed)
}
RECORDER_NODE_DEFAULTS: dict[str, Any] = {
    "bag": "",  # bag directory to create ("" = bags/crowd_<date>_<time>)
    "state_topic": "crowd/state",
    "status_topic": "episode/status",
    "qos_depth": 10000,  # KEEP_LAST depth of the reliable subscriptions
    "policy": "",  # written into the bag's metadata (what drove the robot)
    "action_noise": 0.0,  # the policy's exploration noise, written into the bag's metadata (as policy_node's)
    "noise_seed": 0,
}


# ---------------------------------------------------------------------------- ranges and unknown names
def _at_least(lo: float) -> tuple[Callable[[Any], bool], str]:
    return (lambda v: v >= lo), f"must be >= {lo:g}"


def _above(lo: float) -> tuple[Callable[[Any], bool], str]:
    return (lambda v: v > lo), f"must be > {lo:g}"


def _between(lo: float, hi: float, why: str) -> tuple[Callable[[Any], bool], str]:
    return (lambda v: lo <= v <= hi), f"must be >= {lo:g} and <= {hi:g} ({why})"


# Upper limits of the values that size memory: beyond them a node would try to allocate more than a machine has
# (a crowd/state message holds every human, MAX_HUMAN_NUM of SimConfig, and each publisher keeps
# state_qos_depth of them).
MAX_QOS_DEPTH = 100_000


def _one_of(*choices: str) -> tuple[Callable[[Any], bool], str]:
    return (lambda v: v in choices), "must be one of " + ", ".join(choices)


# Checks beyond the type, by parameter name (SimConfig checks its own fields; these are the ones it lets pass
# or that belong to the nodes). Every float parameter must also be finite.
RANGES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "human_num": _between(1, MAX_HUMAN_NUM, "the simulator and every message hold each human"),
    "mode": _one_of("lockstep", "realtime"),
    "phase": _one_of("train", "val", "test"),
    "seed_offset": _at_least(-1),
    "episodes": _at_least(0),
    "cmd_timeout": _above(0),
    "reply_timeout": _above(0),
    "min_subscribers": _at_least(0),
    "markers_rate": _at_least(0),
    "state_qos_depth": _between(1, MAX_QOS_DEPTH, "messages kept in memory by the publisher"),
    "latency_log_period": _above(0),
    "max_speed": _above(0),
    "max_v_pref": _above(0),
    "max_position": _above(0),
    "max_radius": _above(0),
    "qos_depth": _between(1, MAX_QOS_DEPTH, "messages kept in memory by each subscription"),
    "interface": _one_of("crowd_state", "standard"),
    "people_noise": _at_least(0),
    "people_range": _at_least(0),
    "people_dropout": ((lambda v: 0 <= v < 1), "must be in [0, 1)"),
    "control_rate": _at_least(0),
    "people_type": _one_of("pose_array", "people"),
    "person_radius": _above(0),
    "people_velocity_alpha": ((lambda v: 0 < v <= 1), "must be in (0, 1]"),
    "people_gate": _above(0),
    "plan_lookahead": _above(0),
    "goal_tolerance": _at_least(0),
    "input_timeout": _above(0),
    "max_linear_speed": _at_least(0),
    "max_angular_speed": _at_least(0),
    "max_linear_accel": _at_least(0),
    "max_angular_accel": _at_least(0),
    "action_noise": _at_least(0),
    "noise_seed": _at_least(0),
}


def check_value(name: str, value: Any) -> Any:
    """``value`` if it is in range for parameter ``name``, else ParameterError naming both."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ParameterError(f"parameter '{name}': {value!r} is not a finite number")
    check = RANGES.get(name)
    if check is not None and not check[0](value):
        raise ParameterError(f"parameter '{name}': {value!r} {check[1]}")
    return value


# Parameters every rclpy node declares itself.
BUILTIN_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


def graph_parameters() -> frozenset[str]:
    """Every parameter some node of the graph declares: what a ``/**`` section may hold."""
    return frozenset(SIM_FIELDS) | frozenset(SIM_NODE_DEFAULTS) | frozenset(POLICY_NODE_DEFAULTS) \
        | frozenset(RECORDER_NODE_DEFAULTS) | BUILTIN_PARAMETERS


# ---------------------------------------------------------------------------- precedence
# ROS arguments that take a value (other than the two read here), so their values are skipped.
_ROS_FLAGS_WITH_VALUE = {"-r", "--remap", "--log-level", "--log-config-file", "-e", "--enclave",
                         "--log-file-name"}


@dataclasses.dataclass
class Resolved:
    """Parameter values for one node, with where each was set and which names must be the node's own."""

    values: dict[str, Any] = dataclasses.field(default_factory=dict)
    where: dict[str, str] = dataclasses.field(default_factory=dict)
    own: set[str] = dataclasses.field(default_factory=set)  # from -p or a section naming the node
    shared: set[str] = dataclasses.field(default_factory=set)  # from a /** section only


def ros_arguments(argv: Sequence[str]) -> list[tuple[str, str]]:
    """The ``--params-file`` and ``-p`` arguments of ``argv``'s ``--ros-args`` parts, in order, as
    ("file", path) and ("param", "name:=value")."""
    out: list[tuple[str, str]] = []
    in_ros, i = False, 0
    argv = list(argv)
    while i < len(argv):
        arg = argv[i]
        if arg == "--ros-args":
            in_ros = True
        elif arg == "--":
            in_ros = False
        elif in_ros and arg == "--params-file" and i + 1 < len(argv):
            out.append(("file", argv[i + 1]))
            i += 1
        elif in_ros and arg in ("-p", "--param") and i + 1 < len(argv):
            out.append(("param", argv[i + 1]))
            i += 1
        elif in_ros and arg in _ROS_FLAGS_WITH_VALUE:
            i += 1
        i += 1
    return out


def _pattern_regex(pattern: str) -> re.Pattern:
    """rcl's node-name patterns: ``*`` one name token (or part of one), ``**`` any number of them."""
    if not pattern.startswith("/"):
        pattern = "/" + pattern
    out = ""
    for token in pattern.strip("/").split("/"):
        if token == "**":
            out += "(/[^/]+)*"
        else:
            out += "/" + re.escape(token).replace(r"\*", "[^/]*")
    return re.compile(out + "$")


def section_matches(pattern: str, fqn: str) -> bool:
    return bool(_pattern_regex(pattern).match(fqn))


def _specificity(pattern: str) -> int:
    """0: ``/**`` (every node), 1: a pattern with wildcards, 2: a node's exact name."""
    p = pattern.strip("/")
    if p in ("**", "*"):
        return 0
    return 1 if "*" in p else 2


def _flatten(values: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _load_sections(path: str) -> dict[str, dict[str, Any]]:
    import yaml

    try:
        doc = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or {}
    except OSError as err:
        raise ParameterError(f"parameters file {path}: {err.strerror or err}") from None
    except yaml.YAMLError as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ParameterError(f"parameters file {path}: not valid YAML ({first})") from None
    if not isinstance(doc, Mapping):
        raise ParameterError(f"parameters file {path}: expected node-name sections at the top level")
    sections = {}
    for node, body in doc.items():
        params = body.get("ros__parameters") if isinstance(body, Mapping) else None
        if not isinstance(params, Mapping):
            raise ParameterError(f"parameters file {path}: section {node!r} has no ros__parameters mapping")
        sections[str(node)] = _flatten(params)
    return sections


def resolve_overrides(argv: Sequence[str], fqn: str) -> Resolved:
    """The parameter values the arguments ``argv`` give the node ``fqn`` (e.g. "/policy_node"), by the
    module's precedence rules: files in order, the node's own section over ``/**`` within a file, -p last."""
    import yaml

    out = Resolved()
    params: list[str] = []
    for kind, text in ros_arguments(argv):
        if kind == "param":
            params.append(text)
            continue
        matching = [(pattern, values) for pattern, values in _load_sections(text).items()
                    if section_matches(pattern, fqn)]
        for pattern, values in sorted(matching, key=lambda pv: _specificity(pv[0])):  # stable: file order
            for name, value in values.items():
                out.values[name] = value
                out.where[name] = f"{text} [{pattern}]"
                (out.own if _specificity(pattern) else out.shared).add(name)
    for text in params:
        name, sep, value = text.partition(":=")
        if not sep or not name:
            raise ParameterError(f"-p {text}: expected name:=value")
        try:
            out.values[name] = yaml.safe_load(value) if value.strip() else ""
        except yaml.YAMLError:
            out.values[name] = value
        out.where[name] = f"-p {text}"
        out.own.add(name)
    out.shared -= out.own
    return out


# The arguments of this process's rclpy.init (set by snce_nav.ros.spin.run_node; sys.argv otherwise).
_process_arguments: list[str] | None = None


def use_arguments(argv: Sequence[str] | None) -> None:
    """Record the arguments rclpy was initialised with, which ``declare_parameters`` resolves."""
    global _process_arguments
    _process_arguments = None if argv is None else list(argv)


def node_overrides(node: Any) -> Resolved:
    """The node's resolved parameter values (computed once per node; also corrects ``use_sim_time``, which
    rclpy declares with rcl's precedence before any of the node's code runs)."""
    resolved = getattr(node, "_snce_resolved", None)
    if resolved is None:
        argv = sys.argv if _process_arguments is None else _process_arguments
        resolved = resolve_overrides(argv, node.get_fully_qualified_name())
        node._snce_resolved = resolved
        if "use_sim_time" in resolved.values:
            from rclpy.parameter import Parameter

            value = resolved.values["use_sim_time"]
            if not isinstance(value, bool):
                raise ParameterError(f"parameter 'use_sim_time': expected bool, got {value!r} "
                                     f"(set by {resolved.where['use_sim_time']})")
            if node.get_parameter("use_sim_time").value != value:
                node.set_parameters([Parameter("use_sim_time", value=value)])
    return resolved


NODE_DEFAULTS = {"sim_node": SIM_NODE_DEFAULTS, "policy_node": POLICY_NODE_DEFAULTS,
                 "recorder_node": RECORDER_NODE_DEFAULTS}


def check_unknown(node: Any) -> None:
    """ParameterError if the arguments set a parameter ``node`` never declared (a typo such as human_nun):
    names from -p or a section naming the node must be the node's own, names in ``/**`` some graph node's."""
    resolved = node_overrides(node)
    declared = set(node._parameters) | BUILTIN_PARAMETERS
    graph = graph_parameters()
    for name in sorted(resolved.own | resolved.shared):
        if name.startswith("qos_overrides."):
            continue
        known = declared if name in resolved.own else declared | graph
        if name not in known:
            owners = [n for n, defaults in NODE_DEFAULTS.items() if name in defaults]
            if owners:  # a real parameter, of another node: say whose, not "did you mean" the same name
                hint = f"; it is a parameter of {' and '.join(owners)}, not of {node.get_name()}"
            else:
                close = _close_names(name, declared)
                hint = f"; did you mean {close}?" if close else ""
            raise ParameterError(f"unknown parameter '{name}' for {node.get_name()} "
                                 f"(set by {resolved.where[name]}){hint}")


def _close_names(name: str, names: set[str]) -> str:
    import difflib

    return " or ".join(f"'{n}'" for n in difflib.get_close_matches(name, sorted(names), n=2))
