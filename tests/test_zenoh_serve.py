"""`snce-nav serve` as a process: the ROS graph behind the bridge (sim_node, policy_node, zenoh_bridge on a
private domain, one lane and two namespaced lanes) evaluated remotely and stopped with every child by
SIGTERM or SIGINT; the batched lanes stopping cleanly; a listen endpoint beyond loopback refused; the
EpisodeStatus and ResetEpisode codecs against rclpy's serializer."""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from snce_nav.eval.rollout import run_episodes
from snce_nav.policies.registry import make_policy
from snce_nav.ros.episodes import StatusData
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.sim.episode import Outcome
from snce_nav.zenoh.wire import (ResetResponse, decode_episode_status, decode_reset_request,
                                 decode_reset_response, encode_episode_status, encode_reset_request,
                                 encode_reset_response)
from snce_nav.zenoh.remote import evaluate_zenoh
from snce_nav.zenoh.serve_process import ServeProcess
from test_zenoh_bridge import sdk_messages  # noqa: F401  (the .msg files zenoh-ros2-sdk reads)

CONFIG = SimConfig()


def children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(entry.name))
            except (OSError, IndexError, ValueError):
                continue
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.parametrize("lanes, policy, sig", [(1, "orca", signal.SIGTERM), (2, None, signal.SIGINT)])
def test_serve_ros_is_evaluated_remotely_and_stops_every_child(lanes, policy, sig):
    pytest.importorskip("rclpy")
    seeds = phase_seeds("test", 4)
    serve = ServeProcess.start(CONFIG, lanes=lanes, sim="ros", policy=policy)
    try:
        records, stats = evaluate_zenoh("orca", CONFIG, seeds, connect=serve.endpoint, lanes=lanes,
                                        remote_policy=policy is None)
        nodes = children(serve.process.pid)
        serve.process.send(sig)
        code = serve.process.stop(grace=20.0, sig=None)
    finally:
        serve.stop()
    reference = run_episodes(make_policy("orca"), CONFIG, seeds)
    for got, ref in zip(records, reference):
        assert (got.seed, got.outcome, got.time, got.ret) == (ref.seed, ref.outcome, ref.time, ref.ret)
        np.testing.assert_array_equal(got.robot_path, ref.robot_path)
    assert len(nodes) == lanes * (2 if policy else 1) + 1, serve.log_text()  # sim_node(s), policy_node(s), bridge
    assert code == 0, serve.log_text()
    deadline = time.monotonic() + 5
    while any(alive(p) for p in nodes) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [p for p in nodes if alive(p)]
    assert stats.to_dict()["far_side"]["forwarded"]  # the bridge's own figures came back


def test_serve_batched_stops_cleanly_on_sigint_with_its_figures():
    serve = ServeProcess.start(CONFIG, lanes=3, sim="batched", policy="orca")
    try:
        evaluate_zenoh("orca", CONFIG, phase_seeds("test", 3), connect=serve.endpoint, lanes=3)
        serve.process.send(signal.SIGINT)
        code = serve.process.stop(grace=20.0, sig=None)
    finally:
        serve.stop()
    assert code == 0
    log = serve.log_text()
    assert "serving 3 lane(s) of the batched simulator" in log and '"lanes": 3' in log.split("figures:")[1]


def test_serve_refuses_a_listen_endpoint_beyond_loopback_in_one_line():
    run = subprocess.run([sys.executable, "-m", "snce_nav.cli.main", "serve", "--sim", "batched", "--listen",
                          "tcp/0.0.0.0:7447"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert run.stderr.count("\n") == 1 and "beyond loopback" in run.stderr and "0.0.0.0" in run.stderr


def test_status_and_reset_codecs_agree_with_rclpy():
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message, serialize_message
    from snce_nav_msgs.msg import EpisodeStatus
    from snce_nav_msgs.srv import ResetEpisode

    for outcome in Outcome:  # the message's constants are Outcome's values
        assert getattr(EpisodeStatus, outcome.name) == int(outcome)
    status = StatusData(episode_id=7, seed=1042, phase="val", outcome=Outcome.TIMEOUT, time=25.0,
                        discounted_return=-0.125, min_separation=float("inf"), steps=100)
    msg = deserialize_message(encode_episode_status(status, 3 * 10**9 + 250, "map"), EpisodeStatus)
    assert (msg.episode_id, msg.seed, msg.phase, msg.outcome, msg.time, msg.discounted_return, msg.steps) == \
        (7, 1042, "val", EpisodeStatus.TIMEOUT, 25.0, -0.125, 100)
    assert msg.min_separation == float("inf") and (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 250)
    assert decode_episode_status(serialize_message(msg)) == status
    request = ResetEpisode.Request(phase="train", seed=-1)
    assert decode_reset_request(serialize_message(request)) == ("train", -1)
    assert deserialize_message(encode_reset_request("test", 1003), ResetEpisode.Request).seed == 1003
    response = ResetResponse(False, "unknown phase 'x'", 12, 2001)
    back = deserialize_message(encode_reset_response(response), ResetEpisode.Response)
    assert (back.success, back.message, back.episode_id, back.seed) == (False, "unknown phase 'x'", 12, 2001)
    assert decode_reset_response(serialize_message(back)) == response
    with pytest.raises(Exception, match="EpisodeStatus"):
        decode_episode_status(serialize_message(msg)[:30])


def test_a_lane_of_the_batched_serve_is_driven_by_zenoh_ros2_sdk(sdk_messages):
    """zenoh-ros2-sdk (an rmw_zenoh-dialect client nobody here wrote) resets /lane1 through its service,
    decodes its crowd/state and drives it with Twists on /lane1/cmd_vel: the lanes speak the bridge's dialect."""
    pytest.importorskip("zenoh_ros2_sdk")
    import zenoh_ros2_sdk.message_registry as registry
    from zenoh_ros2_sdk import ROS2Publisher, ROS2ServiceClient, ROS2Subscriber

    from snce_nav.zenoh.remote import open_client, wait_until_serving

    serve = ServeProcess.start(CONFIG, lanes=2, sim="batched")
    states: list = []
    try:
        session = open_client(serve.endpoint, 60.0)
        wait_until_serving(session, 0, 60.0, serve.endpoint)
        session.close()
        registry._registry = registry.MessageRegistry(str(sdk_messages))
        port = int(serve.endpoint.rsplit(":", 1)[1])
        common = dict(domain_id=0, router_ip="127.0.0.1", router_port=port)
        pub = ROS2Publisher("/lane1/cmd_vel", "geometry_msgs/msg/Twist", **common)
        vector3 = pub.session_mgr.store.types["geometry_msgs/msg/Vector3"]

        def on_state(msg) -> None:
            states.append((msg.seed, msg.step, msg.robot.velocity.x, msg.robot.velocity.y))
            pub.publish(linear=vector3(x=0.3, y=0.0, z=0.0), angular=vector3(x=0.0, y=0.0, z=0.0))

        sub = ROS2Subscriber("/lane1/crowd/state", "snce_nav_msgs/msg/CrowdState", on_state, **common)
        client = ROS2ServiceClient("/lane1/crowd/reset", "snce_nav_msgs/srv/ResetEpisode", timeout=10.0, **common)
        try:
            time.sleep(0.5)  # the subscription reaches the router before the episode starts
            response = client.call(phase="test", seed=1234)
            deadline = time.monotonic() + 30
            while len(states) < 10 and time.monotonic() < deadline:
                time.sleep(0.05)
        finally:
            for endpoint in (client, sub, pub):
                endpoint.close()
    finally:
        serve.stop()
    assert response is not None and response.success and response.seed == 1234 and response.episode_id == 0
    rows = np.array(states[:10])
    assert len(rows) == 10 and (rows[:, 0] == 1234).all(), serve.log_text()
    assert list(rows[:, 1]) == list(range(10))  # each Twist stepped the lane once
    np.testing.assert_allclose(rows[1:, 2:], np.tile([0.3, 0.0], (9, 1)), atol=1e-12)


@pytest.mark.parametrize("sim", ["batched", "ros"])
def test_serve_listens_where_its_zenoh_config_says_when_no_listen_is_given(tmp_path, sim):
    """`serve --zenoh-config FILE` without --listen: the file's listen endpoint (here a plain tcp one on a
    free port; a tls/ one in practice) is where it serves; the --listen default no longer replaces it."""
    import subprocess
    import sys

    from snce_nav.zenoh.session import free_loopback_port

    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    conf = tmp_path / "zenoh.json5"
    conf.write_text('{ listen: { endpoints: ["%s"] } }' % endpoint)
    proc = subprocess.Popen([sys.executable, "-m", "snce_nav.cli.main", "serve", "--zenoh-config", str(conf),
                             "--sim", sim], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        line = ""
        deadline = time.monotonic() + 60
        while "serving" not in line and time.monotonic() < deadline:
            line = proc.stdout.readline()
        assert f"the listen endpoints of {conf}" in line
        records, _ = evaluate_zenoh("orca", CONFIG, [1000, 1001], connect=endpoint, remote_policy=True)
        assert [r.seed for r in records] == [1000, 1001]
    finally:
        proc.send_signal(2)
        proc.wait(timeout=30)
