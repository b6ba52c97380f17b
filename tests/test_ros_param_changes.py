"""Parameters set at runtime from another process (SetParameters, as `ros2 param set` calls it): what a node
reads once is read-only and refused with the reason; policy_node's policy and checkpoint are checked and
applied by its next configure."""
from __future__ import annotations

import pytest

pytest.importorskip("snce_nav_msgs")
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.parameter import Parameter, parameter_value_to_python  # noqa: E402

from ros_support import ros_graph  # noqa: E402
from snce_nav.ros.errors import GraphError  # noqa: E402


class Parameters:
    """The probe's SetParameters / GetParameters clients of one node."""

    def __init__(self, probe, node: str) -> None:
        self.probe, self.node = probe, node
        self.set_client = probe.node.create_client(SetParameters, f"/{node}/set_parameters")
        self.get_client = probe.node.create_client(GetParameters, f"/{node}/get_parameters")
        probe.spin_until(lambda: self.set_client.service_is_ready() and self.get_client.service_is_ready(), 60,
                         f"{node}'s parameter services")

    def call(self, client, request, what: str):
        """The response, asking again every 5 s (both calls are idempotent): a client can see the server before
        the server has matched the client's response reader, and that first response is lost."""
        for attempt in range(6):
            future = client.call_async(request)
            try:
                self.probe.spin_until(future.done, 5, what)
                return future.result()
            except GraphError:
                client.remove_pending_request(future)
        raise GraphError(f"no response to {what} in 30 s")

    def set(self, name: str, value):
        request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        return self.call(self.set_client, request, f"set {self.node}.{name}").results[0]

    def get(self, name: str):
        return parameter_value_to_python(self.call(self.get_client, GetParameters.Request(names=[name]),
                                                   f"get {name}").values[0])


def test_runtime_changes_are_refused_with_a_reason_or_applied(tmp_path):
    with ros_graph(tmp_path) as (graph, probe):
        sim = graph.start("sim_node", {"auto_reset": False})
        policy = graph.start("policy_node", {"policy": "orca"})
        sim_params, policy_params = Parameters(probe, "sim_node"), Parameters(probe, "policy_node")
        # accepted and ignored before: human_num -5, dt nan
        for name, value in (("human_num", -5), ("dt", float("nan")), ("mode", "realtime"), ("human_num", 7)):
            result = sim_params.set(name, value)
            assert not result.successful, (name, value)
            assert result.reason.startswith(f"parameter '{name}' is read-only: sim_node reads it once"), result.reason
        assert sim_params.get("human_num") == 5 and sim_params.get("mode") == "lockstep"
        assert not policy_params.set("max_speed", 3.0).successful

        # policy: accepted and ignored while the node was active (cleanup -> configure still loaded the old one)
        result = policy_params.set("policy", "orca-crowdnav")
        assert not result.successful and "cannot change while policy 'orca' is loaded" in result.reason
        change = probe.node.create_client(ChangeState, "/policy_node/change_state")
        probe.spin_until(change.service_is_ready, 30, "policy_node's change_state")
        assert policy_params.get("policy") == "orca"  # (a round trip on the same node: its services answer)
        probe.spin_for(0.5)  # the server matches this client's response reader too

        def transition(tid: int) -> bool:
            return probe.call(change, ChangeState.Request(transition=Transition(id=tid)), 60, "change_state").success

        assert transition(Transition.TRANSITION_DEACTIVATE) and transition(Transition.TRANSITION_CLEANUP)
        result = policy_params.set("policy", "nope")
        assert not result.successful and "parameter 'policy': unknown policy 'nope'" in result.reason
        result = policy_params.set("checkpoint", str(tmp_path / "missing.pt"))
        assert not result.successful and f"parameter 'checkpoint': file {tmp_path / 'missing.pt'} does not exist" \
            in result.reason
        result = policy_params.set("policy", 3)
        assert not result.successful and "parameter 'policy': expected str" in result.reason
        assert policy_params.set("policy", "orca-crowdnav").successful
        assert policy_params.get("policy") == "orca-crowdnav"
        assert transition(Transition.TRANSITION_CONFIGURE)
        assert policy.alive() and sim.alive()
    log = policy.log_text()
    assert "configured: policy 'orca-crowdnav'" in log, log[-3000:]
