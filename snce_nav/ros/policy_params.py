"""policy_node's ``policy`` and ``checkpoint``: checked at start-up, at each configure and when set at runtime.

They are the two parameters a managed node can apply later: set while the node is unconfigured they are
checked here and used by the next ``configure``; while a policy is loaded (inactive or active) a change would
not apply, so it is refused with the steps that make it apply (cleanup, set, configure).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from snce_nav.ros.errors import ParameterError
from snce_nav.ros.params import POLICY_NODE_DEFAULTS, checked

RUNTIME = ("policy", "checkpoint")  # the parameters policy_node applies at its next configure


def check_policy_choice(policy: str, checkpoint: str) -> None:
    """ParameterError naming the parameter when ``policy`` is no known policy or ``checkpoint`` (if set) is no
    readable file; what the file holds is checked when it loads."""
    from snce_nav.policies.registry import available_policies

    known = available_policies()
    if policy not in known:
        raise ParameterError(f"parameter 'policy': unknown policy '{policy}'; available: {', '.join(known)}")
    if checkpoint:
        path = Path(checkpoint)
        if not path.exists():
            raise ParameterError(f"parameter 'checkpoint': file {checkpoint} does not exist")
        if not path.is_file():
            raise ParameterError(f"parameter 'checkpoint': {checkpoint} is not a file")


def runtime_change(name: str, value: Any, current: Mapping[str, Any], loaded: str | None,
                   node_name: str = "policy_node") -> Any:
    """The checked value of ``policy`` or ``checkpoint`` set at runtime, or ParameterError with the reason.

    ``current``: the node's values; ``loaded``: the policy the node has loaded (None: unconfigured).
    """
    if loaded is not None:
        raise ParameterError(
            f"parameter '{name}' cannot change while policy '{loaded}' is loaded: {node_name} applies it at its "
            f"next configure; run `ros2 lifecycle set /{node_name} cleanup`, set '{name}', then configure")
    value = checked(name, value, POLICY_NODE_DEFAULTS[name])
    choice = {**{k: current[k] for k in RUNTIME}, name: value}
    check_policy_choice(choice["policy"], choice["checkpoint"])
    return value


def load_error(err: BaseException, policy: str, checkpoint: str) -> str:
    """One line for a policy that failed to load: the parameter to blame, the file, the error's first line."""
    text = str(err).strip().splitlines()[0] if str(err).strip() else ""
    what = f"{type(err).__name__}: {text}" if text else type(err).__name__
    if checkpoint:
        return f"parameter 'checkpoint': policy '{policy}' could not load {checkpoint} ({what})"
    return f"parameter 'policy': policy '{policy}' could not be made ({what})"


EXPERT_CMD_VEL = "expert/cmd_vel"  # geometry_msgs/msg/TwistStamped: the clean command when action_noise > 0


def check_noise(values: Mapping[str, Any]) -> float:
    """The exploration noise policy_node injects (``action_noise``; 0: none), or ParameterError: the noise is
    the crowd_state interface's (world-frame actions, as ``snce-nav collect --noise``)."""
    noise = float(values["action_noise"])
    if noise > 0 and values["interface"] != "crowd_state":
        raise ParameterError(f"parameter 'action_noise': {noise:g} needs interface crowd_state (the noise is added "
                             f"to the simulator's world-frame actions); interface is '{values['interface']}'")
    return noise
