"""Crowd bags: EpisodeRecords -> rosbag2 (v9, MCAP, CDR) -> arrays, checked with our reader and with mcap's."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from ruamel.yaml import YAML

from snce_nav.data import BagReadError, BagWriteError, BagWriter, read_bag, read_metadata, write_episodes
from snce_nav.data import messages
from snce_nav.data.conventions import Kinematics, actions_to_twists, twists_to_actions
from snce_nav.sim.episode import EpisodeRecord, Outcome

TOL = 1e-12
META = {"generator": "test_bags", "policy": "orca", "seeds": [11, 12, 13], "config": {"humans": 5, "dt": 0.25}}


def make_record(
    seed: int,
    steps: int,
    humans: int,
    *,
    labels: bool = True,
    outcome: Outcome = Outcome.SUCCESS,
    dt: float = 0.25,
    phase: str = "train",
) -> EpisodeRecord:
    """A synthetic episode with random but finite values in every array."""
    rng = np.random.default_rng(seed)
    return EpisodeRecord(
        seed=seed,
        outcome=outcome,
        time=steps * dt,
        ret=float(rng.normal()),
        rewards=rng.normal(size=steps),
        d_min=rng.uniform(0.05, 2.0, size=steps),
        robot_path=rng.normal(size=(steps + 1, 2)),
        human_paths=rng.normal(size=(steps + 1, humans, 2)),
        human_goals=rng.normal(size=(humans, 2)),
        robot_goal=np.array([0.0, 4.0]),
        robot_radius=0.3,
        human_radius=rng.uniform(0.2, 0.4, size=humans),
        dt=dt,
        v_pref=1.0,
        robot_vel=rng.normal(size=(steps + 1, 2)),
        robot_theta=rng.uniform(-np.pi, np.pi, size=steps + 1),
        human_vel=rng.normal(size=(steps + 1, humans, 2)),
        actions=rng.normal(size=(steps, 2)),
        labels=rng.normal(size=(steps, 2)) if labels else None,
        phase=phase,
    )


@pytest.fixture()
def records() -> list[EpisodeRecord]:
    return [
        make_record(11, 12, 5),
        make_record(12, 7, 3, labels=False, outcome=Outcome.COLLISION, phase="test"),
        make_record(13, 20, 0, outcome=Outcome.TIMEOUT),
    ]


@pytest.fixture()
def bag(tmp_path: Path, records: list[EpisodeRecord]) -> Path:
    return write_episodes(tmp_path / "demo", records, META)


def assert_matches(episode, record: EpisodeRecord, kinematics: str = "holonomic") -> None:
    assert episode.seed == record.seed
    assert episode.phase == record.phase
    assert episode.outcome is record.outcome
    assert episode.steps == len(record.actions)
    for ours, theirs in [
        (episode.robot_path, record.robot_path),
        (episode.robot_vel, record.robot_vel),
        (episode.robot_theta, record.robot_theta),
        (episode.robot_goal, record.robot_goal),
        (episode.human_paths, record.human_paths),
        (episode.human_vel, record.human_vel),
        (episode.human_radius, record.human_radius),
        (episode.human_goals, record.human_goals),
        (episode.actions, record.actions),
    ]:
        assert ours.shape == np.shape(theirs)
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=TOL)
    if record.labels is None:  # no /expert/cmd_vel: the executed command is the label (snce_nav.data.labels)
        np.testing.assert_array_equal(episode.labels, episode.actions)
    else:
        np.testing.assert_allclose(episode.labels, record.labels, rtol=0, atol=TOL)
    for ours, theirs in [
        (episode.time, record.time),
        (episode.ret, record.ret),
        (episode.min_separation, record.min_separation),
        (episode.dt, record.dt),
        (episode.robot_radius, record.robot_radius),
        (episode.v_pref, record.v_pref),
    ]:
        assert abs(ours - theirs) <= TOL


def decoded_messages(mcap_file: Path) -> list[tuple[str, str, int, object]]:
    """(topic, schema name, log_time, decoded message) read by the mcap library, independent of ours."""
    with mcap_file.open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        return [(c.topic, s.name, m.log_time, d) for s, c, m, d in reader.iter_decoded_messages()]


def embedded_schemas(mcap_file: Path) -> dict[str, str]:
    with mcap_file.open("rb") as handle:
        summary = make_reader(handle).get_summary()
    assert summary is not None
    return {s.name: s.data.decode() for s in summary.schemas.values()}


def test_round_trip_restores_every_array(bag: Path, records: list[EpisodeRecord]) -> None:
    episodes = read_bag(bag)
    assert [e.episode_id for e in episodes] == [0, 1, 2]
    for episode, record in zip(episodes, records, strict=True):
        assert_matches(episode, record)


def test_unicycle_rotation_is_stored_as_angular_velocity(tmp_path: Path) -> None:
    record = make_record(21, 9, 2, dt=0.1)
    bag = write_episodes(tmp_path / "uni", [record], META, kinematics=Kinematics.UNICYCLE)
    cmds = [d for topic, _, _, d in decoded_messages(bag / "uni.mcap") if topic == "/cmd_vel"]
    np.testing.assert_allclose([c.linear.x for c in cmds], record.actions[:, 0], rtol=0, atol=TOL)
    np.testing.assert_allclose([c.linear.y for c in cmds], 0.0, rtol=0, atol=0)
    np.testing.assert_allclose([c.angular.z for c in cmds], record.actions[:, 1] / 0.1, rtol=1e-12)
    (episode,) = read_bag(bag)
    assert_matches(episode, record, kinematics="unicycle")
    assert read_metadata(bag)["bag"]["kinematics"] == "unicycle"


def test_independent_mcap_reader_sees_topics_schemas_and_values(bag: Path, records: list[EpisodeRecord]) -> None:
    msgs = decoded_messages(bag / "demo.mcap")
    by_topic: dict[str, list] = {}
    for topic, schema, _, decoded in msgs:
        by_topic.setdefault(topic, []).append((schema, decoded))
    steps = [len(r.actions) for r in records]
    assert {t: len(v) for t, v in by_topic.items()} == {
        "/crowd/state": sum(steps) + len(records),
        "/cmd_vel": sum(steps),
        "/expert/cmd_vel": sum(n for n, r in zip(steps, records) if r.labels is not None),
        "/episode/status": len(records),
    }
    assert {t: {s for s, _ in v} for t, v in by_topic.items()} == {
        "/crowd/state": {"snce_nav_msgs/msg/CrowdState"},
        "/cmd_vel": {"geometry_msgs/msg/Twist"},
        "/expert/cmd_vel": {"geometry_msgs/msg/Twist"},
        "/episode/status": {"snce_nav_msgs/msg/EpisodeStatus"},
    }
    first = records[0]
    state = by_topic["/crowd/state"][3][1]  # episode 0, step 3
    assert (state.header.frame_id, state.step, state.seed, len(state.humans)) == ("map", 3, first.seed, 5)
    assert (state.robot.position.x, state.robot.position.y) == tuple(first.robot_path[3])
    assert (state.humans[4].goal.x, state.humans[4].goal.y) == tuple(first.human_goals[4])
    assert state.humans[4].id == 5 and state.robot.id == 0
    cmd = by_topic["/cmd_vel"][3][1]
    assert (cmd.linear.x, cmd.linear.y, cmd.angular.z) == (*first.actions[3], 0.0)
    status = by_topic["/episode/status"][1][1]
    assert (status.outcome, status.seed, status.steps, status.phase) == (2, 12, 7, "test")
    assert status.discounted_return == records[1].ret
    assert "uint8 COLLISION=2" in embedded_schemas(bag / "demo.mcap")["snce_nav_msgs/msg/EpisodeStatus"]


def test_stamps_are_sim_time_and_increase_across_episodes(bag: Path, records: list[EpisodeRecord]) -> None:
    states = [(t, d) for topic, _, t, d in decoded_messages(bag / "demo.mcap") if topic == "/crowd/state"]
    log_times = [t for t, _ in states]
    stamps = [d.header.stamp.sec * 10**9 + d.header.stamp.nanosec for _, d in states]
    assert stamps == log_times
    assert np.all(np.diff(stamps) == 250_000_000)  # episode k+1 starts one dt after episode k ends
    assert [e.start_time_ns for e in read_bag(bag)] == [0, 13 * 250_000_000, 21 * 250_000_000]


def test_metadata_yaml_declares_version_9_mcap_cdr(bag: Path) -> None:
    info = YAML(typ="safe").load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert {t["topic_metadata"]["serialization_format"] for t in info["topics_with_message_count"]} == {"cdr"}
    stored = json.loads(info["custom_data"]["snce_nav"])
    assert {k: stored[k] for k in META} == META
    assert stored["bag"]["episode_seeds"] == [11, 12, 13]
    assert read_metadata(bag) == stored


def test_truncated_bag_raises_naming_the_file(bag: Path) -> None:
    mcap_file = bag / "demo.mcap"
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagReadError, match="truncated") as err:
        read_bag(bag)
    assert str(bag) in str(err.value)


def test_truncated_bag_with_allow_partial_returns_leading_complete_episodes(
    bag: Path, records: list[EpisodeRecord]
) -> None:
    mcap_file = bag / "demo.mcap"
    data = mcap_file.read_bytes()
    (bag / "metadata.yaml").unlink()  # what a killed recorder leaves
    mcap_file.write_bytes(data[: int(len(data) * 0.6)])
    episodes = read_bag(bag, allow_partial=True)
    assert 1 <= len(episodes) < len(records)
    for episode, record in zip(episodes, records):
        assert_matches(episode, record)


def test_bag_without_metadata_yaml_is_read_from_the_mcap(bag: Path, records: list[EpisodeRecord]) -> None:
    (bag / "metadata.yaml").unlink()
    episodes = read_bag(bag)
    assert len(episodes) == len(records)
    assert_matches(episodes[2], records[2])
    assert read_metadata(bag)["policy"] == "orca"  # from the sidecar
    assert len(read_bag(bag / "demo.mcap")) == len(records)  # a bare .mcap path works too


def test_finished_episodes_survive_a_writer_that_is_killed(tmp_path: Path, records: list[EpisodeRecord]) -> None:
    with BagWriter(tmp_path / "live", META) as writer:
        writer.write_record(records[0])
        writer.write_record(records[1])
        snapshot = shutil.copytree(tmp_path / "live", tmp_path / "snapshot")  # as if SIGKILLed here
        writer.write_record(records[2])
    with pytest.raises(BagReadError, match="snapshot"):
        read_bag(snapshot)
    episodes = read_bag(snapshot, allow_partial=True)
    assert len(episodes) == 2
    assert_matches(episodes[1], records[1])
    assert read_metadata(snapshot)["generator"] == "test_bags"
    assert len(read_bag(tmp_path / "live")) == 3


def write_foreign_bag(path: Path, topic: str) -> Path:
    store = get_typestore(Stores.ROS2_KILTED)
    String = store.types["std_msgs/msg/String"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection(topic, "std_msgs/msg/String", typestore=store)
        for i in range(3):
            writer.write(conn, i, store.serialize_cdr(String(data=f"hello {i}"), "std_msgs/msg/String"))
    return path


@pytest.mark.parametrize("drop_metadata_yaml", [False, True])
def test_foreign_bag_raises_naming_the_file(tmp_path: Path, drop_metadata_yaml: bool) -> None:
    bag = write_foreign_bag(tmp_path / "chatter", "/chatter")
    if drop_metadata_yaml:
        (bag / "metadata.yaml").unlink()
    with pytest.raises(BagReadError, match="no /crowd/state topic") as err:
        read_bag(bag)
    assert str(bag) in str(err.value)


def test_wrong_type_on_crowd_state_topic_raises_naming_topic_and_type(tmp_path: Path) -> None:
    bag = write_foreign_bag(tmp_path / "impostor", "/crowd/state")
    with pytest.raises(BagReadError, match="/crowd/state.*std_msgs/msg/String") as err:
        read_bag(bag)
    assert str(bag) in str(err.value)


def test_nan_action_is_refused_naming_the_seed_and_nothing_is_written(
    tmp_path: Path, records: list[EpisodeRecord]
) -> None:
    bad = make_record(4242, 5, 2)
    bad.actions[3, 1] = np.nan
    with pytest.raises(BagWriteError, match=r"seed=4242.*'actions'.*\(3, 1\)"):
        write_episodes(tmp_path / "bad", [records[0], bad], META)
    assert not (tmp_path / "bad").exists()


def test_streaming_writer_refuses_bad_episode_and_keeps_the_good_ones(
    tmp_path: Path, records: list[EpisodeRecord]
) -> None:
    bad = make_record(77, 5, 2)
    bad.human_vel[2, 1, 0] = np.inf
    with pytest.raises(BagWriteError, match="seed=77.*'human_vel'"):
        with BagWriter(tmp_path / "mixed", META) as writer:
            writer.write_record(records[0])
            writer.write_record(bad)
    episodes = read_bag(tmp_path / "mixed")
    assert [e.seed for e in episodes] == [records[0].seed]


def test_inconsistent_shapes_are_refused_naming_the_field(tmp_path: Path) -> None:
    bad = make_record(5, 6, 3)
    bad.robot_path = bad.robot_path[:-1]
    with pytest.raises(BagWriteError, match="seed=5.*'robot_path'.*shape"):
        write_episodes(tmp_path / "short", [bad], META)


def test_existing_bag_is_not_overwritten(bag: Path, records: list[EpisodeRecord]) -> None:
    with pytest.raises(BagWriteError, match="exists"):
        write_episodes(bag, records, META)
    assert len(read_bag(bag)) == len(records)


def test_missing_velocities_are_derived_from_positions(tmp_path: Path) -> None:
    record = make_record(8, 4, 2)
    record.robot_vel, record.human_vel, record.robot_theta = None, None, None
    (episode,) = read_bag(write_episodes(tmp_path / "novel", [record], META))
    np.testing.assert_allclose(episode.robot_vel[1:], np.diff(record.robot_path, axis=0) / record.dt, atol=TOL)
    np.testing.assert_array_equal(episode.robot_vel[0], [0.0, 0.0])
    np.testing.assert_array_equal(episode.robot_theta, np.zeros(5))


def test_interface_definitions_register_messages_constants_and_service() -> None:
    store = messages.typestore()
    Status = store.types[messages.EPISODE_STATUS]
    assert (Status.RUNNING, Status.SUCCESS, Status.COLLISION, Status.TIMEOUT) == (0, 1, 2, 3)
    request = store.types[messages.RESET_EPISODE_REQUEST](phase="test", seed=-1)
    decoded = store.deserialize_cdr(store.serialize_cdr(request, messages.RESET_EPISODE_REQUEST),
                                    messages.RESET_EPISODE_REQUEST)
    assert (decoded.phase, decoded.seed) == ("test", -1)
    response_fields = list(store.types[messages.RESET_EPISODE_RESPONSE].__dataclass_fields__)
    assert response_fields[:4] == ["success", "message", "episode_id", "seed"]
    crowd_fields = list(store.types[messages.CROWD_STATE].__dataclass_fields__)
    assert crowd_fields[:6] == ["header", "episode_id", "step", "seed", "robot", "humans"]
    assert messages.find_interface_dir("msg").name == "msg"


finite = st.floats(-50, 50, allow_nan=False)


@given(
    actions=st.lists(st.tuples(finite, finite), min_size=1, max_size=8),
    kinematics=st.sampled_from(list(Kinematics)),
    dt=st.sampled_from([0.1, 0.25, 1 / 3]),
)
def test_twist_conversion_inverts_exactly_enough(actions, kinematics, dt) -> None:
    array = np.array(actions, dtype=np.float64)
    back = twists_to_actions(actions_to_twists(array, kinematics, dt), kinematics, dt)
    np.testing.assert_allclose(back, array, rtol=1e-14, atol=1e-14)


def test_interface_text_is_found_in_the_package_before_the_source_tree(tmp_path: Path, monkeypatch) -> None:
    site = tmp_path / "site"  # stands in for both a wheel install and a source checkout
    shipped, checkout = site / "snce_nav" / "data" / "msg", site / "msg_defs" / "msg"
    source = Path(messages.__file__).resolve().parents[2] / "msg_defs" / "msg"
    shutil.copytree(source, shipped)
    shutil.copytree(source, checkout)
    monkeypatch.setattr(messages, "__file__", str(shipped.parent / "messages.py"))
    assert messages.find_interface_dir("msg") == shipped
    shutil.rmtree(shipped)
    assert messages.find_interface_dir("msg") == checkout
    shutil.rmtree(checkout)
    with pytest.raises(messages.MessageDefinitionError, match="searched"):
        messages.find_interface_dir("msg")


def test_metadata_names_the_ros_distro_of_the_environment_or_the_rclpy_wheels(tmp_path: Path, records, monkeypatch) -> None:
    from importlib.metadata import PackageNotFoundError, version

    from snce_nav.data.distro import RCLPY_DISTROS, ros_distro

    monkeypatch.delenv("ROS_DISTRO", raising=False)
    try:
        expected = RCLPY_DISTROS[int(version("ros-rclpy").split(".")[0])]  # the wheels the project installs
    except PackageNotFoundError:
        expected = "kilted"  # the distribution of the embedded message definitions
    assert ros_distro() == expected
    write_episodes(tmp_path / "wheels", records[:1])
    info = YAML(typ="safe").load((tmp_path / "wheels" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["ros_distro"] == expected
    monkeypatch.setenv("ROS_DISTRO", "jazzy")  # what a sourced ROS 2 install sets
    write_episodes(tmp_path / "sourced", records[:1])
    info = YAML(typ="safe").load((tmp_path / "sourced" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["ros_distro"] == "jazzy"
    with (tmp_path / "sourced" / "sourced.mcap").open("rb") as f:  # the MCAP file's copy says the same
        meta = make_reader(f).get_summary()
    with (tmp_path / "sourced" / "sourced.mcap").open("rb") as f:
        records_meta = {r.name: r.metadata for r in make_reader(f).iter_metadata()}
    assert meta is not None and "ros_distro: jazzy" in records_meta["rosbag2"]["serialized_metadata"]
