"""Teleoperated demonstrations: sim_node in realtime mode with the standard interface, driven by a scripted person
publishing body-frame Twist on cmd_vel (as teleop_twist_keyboard would), recorder_node on; the bag trains a policy
with train-bc, and the checkpoint drives the robot in policy_node (``-p checkpoint:=``) and in process."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("snce_nav_msgs")
from snce_nav_msgs.msg import EpisodeStatus  # noqa: E402

from ros_support import ros_graph  # noqa: E402
from snce_nav.data import read_bag, read_metadata  # noqa: E402
from teleop_support import SIM, run_teleop  # noqa: E402

CLI = [sys.executable, "-m", "snce_nav.cli.main"]


def snce_nav(*args, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=timeout)


def test_a_teleoperated_bag_trains_a_policy_that_policy_node_loads(tmp_path):
    teleop = run_teleop(tmp_path, episodes=2, robot_topics=False)
    # nobody drives yet: the robot holds still at its start
    assert len(teleop.still) >= 8 and set(teleop.still) == {(0.0, -SIM["circle_radius"])}
    episodes = read_bag(teleop.recorder_bag)
    assert [ep.steps for ep in episodes] == [s.steps for s in teleop.statuses]
    assert all(ep.outcome.label == "success" for ep in episodes), [ep.outcome for ep in episodes]
    # the person let go for 1 s halfway through episode 0: the robot stood still (cmd_timeout 0.5 s), one line said so
    speed = np.hypot(*episodes[0].robot_vel.T)
    moving = np.flatnonzero(speed > 0)
    halted = np.flatnonzero(speed[moving[0]:] == 0)
    assert len(halted) >= 3, speed
    assert "the robot holds still until the next one" in teleop.sim_log
    assert "is stale" not in teleop.sim_log

    # training from the recorder's bag, which holds only the executed /cmd_vel (no /expert/cmd_vel): the labels are
    # the executed commands (its metadata says no noise was injected)
    run = tmp_path / "run"
    train = snce_nav("train-bc", "--data", teleop.recorder_bag, "--demos", 2, "--epochs", 2, "--eval-last", 0,
                     "--no-progress", "--out", run)
    assert train.returncode == 0, train.stderr
    checkpoint = run / "epoch_0002.pt"
    (tmp_path / "sim.yaml").write_text("".join(f"{k}: {v}\n" for k, v in SIM.items()))
    evaluate = snce_nav("evaluate", "--policy", "bc-snce", "--checkpoint", checkpoint, "--episodes", 2,
                        "--sim-config", tmp_path / "sim.yaml")
    assert evaluate.returncode == 0, evaluate.stderr

    # policy_node loads it with -p checkpoint:= and drives sim_node (lockstep, standard interface) through an episode
    statuses: list = []
    with ros_graph(tmp_path / "graph") as (graph, probe):
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        probe.node.create_subscription(EpisodeStatus, "episode/status",
                                       lambda m: m.outcome != EpisodeStatus.RUNNING and statuses.append(m), latched)
        procs = [graph.start("policy_node", {**SIM, "policy": "bc-snce", "checkpoint": str(checkpoint),
                                             "interface": "standard", "control_rate": 0.0}),
                 graph.start("sim_node", {**SIM, "interface": "standard", "episodes": 1, "markers_rate": 0.0,
                                          "reply_timeout": 5.0, "abort_after": 60.0})]
        probe.spin_until(lambda: statuses, 60, "an episode driven by the trained checkpoint", processes=procs)
        assert statuses[0].outcome != EpisodeStatus.ABORTED and statuses[0].steps > 0
        assert "configured: policy 'bc-snce'" in procs[0].log_text() and "ERROR" not in procs[0].log_text()


def test_a_teleoperated_unicycle_bag_trains(tmp_path):
    """A diff-drive robot driven by a person (linear.x forward, angular.z turn): the recorder's bag holds the
    sim's unicycle commands as labels, and train-bc takes it."""
    teleop = run_teleop(tmp_path, episodes=1, robot_topics=False, unicycle=True)
    episodes = read_bag(teleop.recorder_bag)
    assert [ep.steps for ep in episodes] == [s.steps for s in teleop.statuses] and episodes[0].steps > 0
    assert episodes[0].outcome.label == "success", episodes[0].outcome
    assert np.array_equal(episodes[0].labels, episodes[0].actions)
    assert episodes[0].actions[:, 0].max() > 0  # forward speeds (the start faces the goal: no turn is needed)
    assert read_metadata(teleop.recorder_bag)["sim_config"]["kinematics"] == "unicycle"
    train = snce_nav("train-bc", "--data", teleop.recorder_bag, "--demos", 1, "--epochs", 1, "--eval-last", 0,
                     "--no-progress", "--out", tmp_path / "run")
    assert train.returncode == 0, train.stderr
    assert (tmp_path / "run" / "epoch_0001.pt").is_file()
