"""Robot-topic demonstrations: a bag of only odom, people, goal_pose and cmd_vel (recorded through the graph from a
teleoperated sim_node with interface standard by a generic recorder that knows nothing of snce_nav's messages)
becomes a demonstration bag (``snce-nav bag convert-robot``) whose episodes are sim_node's, and trains; bags that
cannot serve (another robot's topics, no goal, a truncated file, gaps in the stamps) are one line each."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("snce_nav_msgs")
from mcap.reader import make_reader  # noqa: E402
from mcap.writer import Writer  # noqa: E402

from snce_nav.data import read_bag, read_metadata  # noqa: E402
from snce_nav.sim.config import SimConfig  # noqa: E402
from teleop_support import SIM, run_teleop  # noqa: E402

CLI = [sys.executable, "-m", "snce_nav.cli.main"]


def snce_nav(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("robot_topics")
    result = run_teleop(tmp, episodes=2)
    (tmp / "sim.yaml").write_text("".join(f"{k}: {v}\n" for k, v in SIM.items()))
    return tmp, result


def rewrite(src, dst, keep=lambda topic, log_time: True) -> None:
    """A copy of the MCAP file ``src`` with only the messages ``keep`` accepts."""
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        writer = Writer(out)
        writer.start(profile="ros2", library="test")
        schemas, channels = {}, {}
        for schema, channel, msg in reader.iter_messages():
            if not keep(channel.topic, msg.log_time):
                continue
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas[schema.id])
            writer.add_message(channels[channel.id], log_time=msg.log_time, data=msg.data,
                               publish_time=msg.publish_time)
        writer.finish()


def test_a_robots_topics_become_the_episodes_sim_node_ran_and_train(run):
    tmp, teleop = run
    assert [s.steps for s in teleop.statuses] and all(s.outcome for s in teleop.statuses)
    out = snce_nav("bag", "convert-robot", teleop.robot_bag, tmp / "converted", "--sim-config", tmp / "sim.yaml")
    assert out.returncode == 0, out.stderr
    assert "2 episode(s)" in out.stdout and "skipped: nothing" in out.stdout, out.stdout
    converted = read_bag(tmp / "converted")
    meta = read_metadata(tmp / "converted")
    assert meta["noise"] == 0 and SimConfig.from_dict(meta["sim_config"]).dt == SIM["dt"]
    # the episodes sim_node ran: count, lengths, outcomes, goals
    assert [ep.steps for ep in converted] == [s.steps for s in teleop.statuses]
    assert [int(ep.outcome) for ep in converted] == [int(s.outcome) for s in teleop.statuses]
    for ep in converted:
        np.testing.assert_allclose(ep.robot_goal, (0.0, SIM["circle_radius"]))
    # the same states as the simulator's ground truth (recorder_node's bag of crowd/state), people velocities as
    # the tracker estimates them, and labels equal to the commands the simulator executed (nearly every step:
    # cmd_vel carries no stamp, so a command racing a step may be taken one step off)
    truth = read_bag(teleop.recorder_bag)
    for ep, ref in zip(converted, truth):
        np.testing.assert_array_equal(ep.robot_path, ref.robot_path)
        np.testing.assert_array_equal(ep.human_paths, ref.human_paths)
        np.testing.assert_allclose(ep.human_vel, ref.human_vel, atol=1e-9)
        np.testing.assert_allclose(ep.robot_theta, ref.robot_theta, atol=1e-12)
        same = np.all(np.abs(ep.actions - ref.actions) < 1e-9, axis=1)
        assert same.mean() >= 0.9, same
    train = snce_nav("train-bc", "--data", tmp / "converted", "--demos", 2, "--epochs", 2, "--eval-last", 0,
                     "--no-progress", "--out", tmp / "run")
    assert train.returncode == 0, train.stderr
    assert (tmp / "run" / "epoch_0002.pt").is_file()


def one_line_error(out: subprocess.CompletedProcess, *words: str) -> None:
    assert out.returncode == 2, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
    for word in words:
        assert word in lines[0], lines[0]


def test_bags_that_cannot_serve_are_named_in_one_line(run, tmp_path):
    tmp, teleop = run
    bag = teleop.robot_bag
    convert = lambda src, name: snce_nav("bag", "convert-robot", src, tmp_path / name,  # noqa: E731
                                         "--sim-config", tmp / "sim.yaml")
    # another robot: none of the topics
    rewrite(bag, tmp_path / "other.mcap", keep=lambda topic, t: topic == "/cmd_vel")
    one_line_error(convert(tmp_path / "other.mcap", "a"), "other.mcap", "no /odom topic", "/cmd_vel")
    # no goal
    rewrite(bag, tmp_path / "nogoal.mcap", keep=lambda topic, t: topic != "/goal_pose")
    one_line_error(convert(tmp_path / "nogoal.mcap", "b"), "nogoal.mcap", "/goal_pose", "--goal-topic")
    # a truncated file
    data = bag.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    one_line_error(convert(tmp_path / "cut.mcap", "c"), "cut.mcap", "truncated")
    assert not (tmp_path / "c").exists()
    # gaps in the stamps: odom lost for a second in the middle of the first episode -> that episode is skipped,
    # counted, and the rest converted
    with open(bag, "rb") as f:
        logs = sorted(m.log_time for _, c, m in make_reader(f).iter_messages() if c.topic == "/odom")
    start = logs[len(logs) // 8]
    rewrite(bag, tmp_path / "gap.mcap", keep=lambda topic, t: topic != "/odom" or not start <= t < start + 10**9)
    out = convert(tmp_path / "gap.mcap", "d")
    assert out.returncode == 0, out.stderr
    assert "1 episode(s)" in out.stdout and "1 episode(s) with a gap in the stamps" in out.stdout, out.stdout
    assert len(read_bag(tmp_path / "d")) == 1
