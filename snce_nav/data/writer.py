"""Write EpisodeRecords as one rosbag2 bag (version 9, MCAP storage, CDR, schemas embedded).

Per episode of T steps the bag holds, stamped with simulation time:

- `/crowd/state` (snce_nav_msgs/msg/CrowdState): T+1 messages, step t = the state before action t,
  stamped start + t*dt; the last (step = T) is the final state.
- `/cmd_vel` (geometry_msgs/msg/Twist): T messages, action t stamped with state t (see `conventions`).
- `/expert/cmd_vel` (Twist): the clean expert label of step t, only for records with labels.
- `/episode/status` (snce_nav_msgs/msg/EpisodeStatus): one message with the outcome, stamped with the
  final state.

Episode k+1 starts one dt after the final state of episode k, so stamps grow across the bag; each message's
log time is its stamp. A live recording (recorder_node) passes each episode's `MessageTimes` instead: the
states keep the simulator's own stamps, each message is logged when it was received (the commands with
their state, the status with the final state, so every reader sees an episode's messages in order), the
episode keeps the simulator's episode id, and `write_serialized` adds messages as received (/clock, the
RUNNING statuses). Each episode
is sealed in its own MCAP chunk and flushed, so a writer killed mid-run leaves every finished episode
readable (`read_bag(..., allow_partial=True)`). The MCAP file carries every CRC the format has (each chunk's
records, the data section, the summary), so the reader detects damaged bytes instead of decoding them; metadata.yaml is rosbags' (rosbag2 v9), with each topic's offered QoS
(`conventions.TOPIC_QOS`) and `ros_distro` naming the ROS 2 distribution (`distro.ros_distro`). Bag-level metadata (generator, policy, seeds, config) is
stored as JSON in metadata.yaml's custom_data["snce_nav"] and in a sidecar `snce_nav_meta.json` that is
written when the bag opens.
"""
from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, is_dataclass
from enum import Enum
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError

from snce_nav.data import messages as m
from snce_nav.data.conventions import (
    CUSTOM_DATA_KEY,
    FRAME_ID,
    SIDECAR_NAME,
    TOPIC_CMD_VEL,
    TOPIC_CROWD_STATE,
    TOPIC_EPISODE_STATUS,
    TOPIC_EXPERT_CMD_VEL,
    TOPIC_QOS,
    Kinematics,
    actions_to_twists,
    outcome_to_status,
)
from snce_nav.data.distro import set_ros_distro
from snce_nav.data.errors import BagWriteError
from snce_nav.data.mcap_file import McapStorage
from snce_nav.sim.episode import EpisodeRecord, Outcome

BAG_FORMAT = "snce_nav_crowd/1"
ROSBAG2_VERSION = 9
_INT64 = (-(2**63), 2**63 - 1)


# rmw's infinite duration (INT64_MAX ns), as rosbag2 writes the default deadline, lifespan and lease
_INFINITE = QosTime(sec=9223372036, nsec=854775807)


def offered_qos(topic: str) -> list[Qos]:
    """The offered QoS profiles of `topic` (one: the graph's publisher, see conventions.TOPIC_QOS)."""
    plain = TOPIC_QOS[topic]
    return [Qos(
        history=QosHistory[str(plain["history"]).upper()],
        depth=int(plain["depth"]),
        reliability=QosReliability[str(plain["reliability"]).upper()],
        durability=QosDurability[str(plain["durability"]).upper()],
        deadline=_INFINITE,
        lifespan=_INFINITE,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INFINITE,
        avoid_ros_namespace_conventions=False,
    )]


class RosbagWriter(Writer):
    """rosbags' rosbag2 writer (metadata.yaml, connections, counts) over the CRC-writing MCAP storage."""

    STORAGE_PLUGINS = {StoragePlugin.MCAP: McapStorage}  # type: ignore[dict-item]

    def write_message(self, connection: Any, log_time: int, publish_time: int, sequence: int, data: bytes) -> None:
        """Like ``write``, keeping the message's publish time and sequence (``snce_nav.data.repair``)."""
        assert isinstance(self.storage, McapStorage)
        self.storage.write_message(connection.id, log_time, publish_time, sequence, data)
        self.counts[connection.id] += 1
        self.min_timestamp, self.max_timestamp = min(log_time, self.min_timestamp), max(log_time, self.max_timestamp)

    def close(self) -> None:
        super().close()  # the MCAP file's copy of the metadata is fixed by McapStorage.close
        self.metapath.write_text(set_ros_distro(self.metapath.read_text(encoding="utf-8")), encoding="utf-8")


@dataclass(frozen=True)
class MessageTimes:
    """How a live graph stamped and delivered one episode's messages (ns), for `BagWriter.write_record`.

    ``stamps``: the T+1 states' header stamps (the simulator's clock, one dt apart); ``received``: when each
    state was received (the log times); ``status_stamp``: the final status's header stamp.
    """

    stamps: Sequence[int]
    received: Sequence[int]
    status_stamp: int


def validate_record(record: EpisodeRecord) -> None:
    """Raise BagWriteError (naming the episode seed and field) unless `record` can be stored faithfully."""
    where = f"episode seed={record.seed}"

    def fail(text: str) -> None:
        raise BagWriteError(f"{where}: {text}")

    if not isinstance(record.seed, (int, np.integer)) or not _INT64[0] <= int(record.seed) <= _INT64[1]:
        fail(f"field 'seed' must be an int64, got {record.seed!r}")
    try:
        final = Outcome.parse(record.outcome).final
    except ValueError:
        final = False
    if not final:
        finals = ", ".join(o.label for o in Outcome if o.final)
        fail(f"field 'outcome' must be a final outcome ({finals}), got {record.outcome!r}")
    if record.actions is None:
        fail("field 'actions' is None; a bag stores the executed commands")
    steps = len(record.actions)
    if steps < 1:
        fail("field 'actions' is empty; an episode needs at least one step")
    humans = np.shape(record.human_paths)[1] if np.ndim(record.human_paths) == 3 else -1
    if humans < 0:
        fail(f"field 'human_paths' must be (T+1, N, 2), got shape {np.shape(record.human_paths)}")
    expected: dict[str, tuple[int, ...]] = {
        "actions": (steps, 2),
        "robot_path": (steps + 1, 2),
        "human_paths": (steps + 1, humans, 2),
        "human_goals": (humans, 2),
        "human_radius": (humans,),
        "robot_goal": (2,),
        "robot_vel": (steps + 1, 2),
        "robot_theta": (steps + 1,),
        "human_vel": (steps + 1, humans, 2),
        "labels": (steps, 2),
    }
    for name, shape in expected.items():
        value = getattr(record, name)
        if value is None:
            continue
        if np.shape(value) != shape:
            fail(f"field {name!r} must have shape {shape}, got {np.shape(value)}")
        array = np.asarray(value, dtype=np.float64)
        if not np.all(np.isfinite(array)):
            bad = np.argwhere(~np.isfinite(array))[0]
            fail(f"field {name!r} holds a non-finite value at index {tuple(int(i) for i in bad)}")
    for name in ("robot_radius", "v_pref", "dt", "time", "ret"):
        if not np.isfinite(float(getattr(record, name))):
            fail(f"field {name!r} is not finite: {getattr(record, name)!r}")
    if float(record.dt) <= 0:
        fail(f"field 'dt' must be positive, got {record.dt!r}")
    if round(float(record.dt) * 1e9) < 1:
        fail(f"field 'dt' is below one nanosecond: {record.dt!r}")
    if not np.isfinite(np.asarray(record.extra.get("human_v_pref", 0.0), dtype=np.float64)).all():
        fail("field extra['human_v_pref'] is not finite")
    if np.isnan(record.min_separation):
        fail("field 'd_min' holds NaN")


def _live_times(record: EpisodeRecord, times: MessageTimes, steps: int, dt_ns: int) -> tuple[list[int], list[int]]:
    """The header stamps and log times of a live episode's T+1 states (log times made non-decreasing)."""
    where = f"episode seed={record.seed}"
    stamps, received = [int(x) for x in times.stamps], [int(x) for x in times.received]
    if len(stamps) != steps + 1 or len(received) != steps + 1:
        raise BagWriteError(f"{where}: {len(stamps)} stamps and {len(received)} receive times for {steps + 1} states")
    gaps = {b - a for a, b in zip(stamps, stamps[1:])}
    if gaps and gaps != {dt_ns}:
        raise BagWriteError(f"{where}: the states' stamps are not {dt_ns} ns (dt) apart: gaps {sorted(gaps)[:3]}")
    for t in range(1, len(received)):
        received[t] = max(received[t], received[t - 1])
    return stamps, received


def _velocities(pos: np.ndarray, vel: np.ndarray | None, dt: float) -> np.ndarray:
    """vel if given, else the velocity that produced each position (0 at the start): (T+1, ..., 2)."""
    if vel is not None:
        return np.asarray(vel, dtype=np.float64)
    derived = np.zeros_like(pos, dtype=np.float64)
    derived[1:] = np.diff(pos, axis=0) / dt
    return derived


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, Path):
        return str(value)
    if is_dataclass(value) and not isinstance(value, type):
        return asdict(value)
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def _dump_json(data: Mapping[str, Any], where: str, indent: int | None = None) -> str:
    try:
        return json.dumps(data, default=_jsonable, sort_keys=True, indent=indent)
    except (TypeError, ValueError) as err:
        raise BagWriteError(f"{where}: metadata is not JSON serializable: {err}") from err


class BagWriter:
    """Stream EpisodeRecords into one bag as episodes finish; use as a context manager.

    `path` is the bag directory and must not exist. `metadata` is any JSON-serializable mapping
    (generator, policy, seeds, config); the key "bag" is reserved for facts the writer adds
    (format, kinematics, frame, episode count and seeds, how many episodes have expert labels). A writer of
    demonstrations says whether exploration noise was injected with a top-level ``"noise"`` (0: none;
    ``snce_nav.data.labels``).
    """

    def __init__(
        self,
        path: Path | str,
        metadata: Mapping[str, Any] | None = None,
        *,
        kinematics: Kinematics | str = Kinematics.HOLONOMIC,
        start_time_ns: int = 0,
    ) -> None:
        self.path = Path(path)
        self.kinematics = Kinematics(kinematics)
        self.metadata = dict(metadata or {})
        if "bag" in self.metadata:
            raise BagWriteError(f"{self.path}: metadata key 'bag' is reserved for the writer")
        _dump_json(self.metadata, str(self.path))  # fail before anything touches the disk
        self.episode_seeds: list[int] = []
        self.labelled = 0  # episodes written with /expert/cmd_vel labels
        self._clock_ns = int(start_time_ns)
        self._store = m.typestore()
        self._writer: Writer | None = None
        self._connections: dict[str, Any] = {}

    # -- lifecycle -------------------------------------------------------------------------------
    def open(self) -> None:
        """Create the bag directory, its topics and the metadata sidecar."""
        if self.path.exists():
            raise BagWriteError(f"{self.path}: exists already, not overwriting")
        writer = RosbagWriter(self.path, version=ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP)
        try:
            writer.open()
        except (WriterError, OSError) as err:
            raise BagWriteError(f"{self.path}: cannot create bag: {err}") from err
        self._writer = writer
        self._connect(TOPIC_CROWD_STATE, m.CROWD_STATE)
        self._connect(TOPIC_CMD_VEL, m.TWIST)
        self._connect(TOPIC_EPISODE_STATUS, m.EPISODE_STATUS)
        self._write_sidecar()

    def close(self) -> Path:
        """Finish the bag (MCAP summary, metadata.yaml) and return its directory."""
        if self._writer is None:
            raise BagWriteError(f"{self.path}: bag is not open")
        writer, self._writer = self._writer, None
        text = self._write_sidecar()
        try:
            writer.set_custom_data(CUSTOM_DATA_KEY, text)
            writer.close()
        except (WriterError, OSError) as err:
            raise BagWriteError(f"{self.path}: cannot finish bag: {err}") from err
        return self.path

    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        # Close even on error: every episode written so far is complete and worth keeping.
        if self._writer is not None:
            self.close()

    # -- writing ---------------------------------------------------------------------------------
    def write_record(self, record: EpisodeRecord, times: MessageTimes | None = None) -> int:
        """Validate and append one finished episode; returns its episode_id.

        Without `times` the episode is stamped on the writer's clock and numbered in the bag's order; with
        them (a live recording) it keeps the simulator's stamps and episode id, logged as received.
        """
        if self._writer is None:
            raise BagWriteError(f"{self.path}: bag is not open")
        validate_record(record)
        episode_id = len(self.episode_seeds)
        dt_ns = round(float(record.dt) * 1e9)
        # Twist rates use the dt the stamps carry, so a reader recovers the actions exactly.
        dt = dt_ns / 1e9
        start_ns = self._clock_ns
        steps = len(record.actions)
        stamps = [start_ns + t * dt_ns for t in range(steps + 1)]
        logs = stamps
        if times is not None:
            stamps, logs = _live_times(record, times, steps, dt_ns)
            episode_id = int(record.episode_id if record.episode_id is not None else episode_id)
        types = self._store.types
        if record.labels is not None and TOPIC_EXPERT_CMD_VEL not in self._connections:
            self._connect(TOPIC_EXPERT_CMD_VEL, m.TWIST)

        robot_pos = np.asarray(record.robot_path, dtype=np.float64)
        human_pos = np.asarray(record.human_paths, dtype=np.float64)
        robot_vel = _velocities(robot_pos, record.robot_vel, float(record.dt)).tolist()
        human_vel = _velocities(human_pos, record.human_vel, float(record.dt)).tolist()
        theta = np.zeros(steps + 1) if record.robot_theta is None else np.asarray(record.robot_theta)
        theta_list = theta.astype(np.float64).tolist()
        robot_goal = types["geometry_msgs/msg/Point"](*map(float, record.robot_goal), 0.0)
        human_goals = [types["geometry_msgs/msg/Point"](float(x), float(y), 0.0) for x, y in record.human_goals]
        human_radius = np.asarray(record.human_radius, dtype=np.float64).tolist()
        # one v_pref per human (a scalar applies to all)
        human_v_pref = np.broadcast_to(np.asarray(record.extra.get("human_v_pref", 0.0), dtype=np.float64),
                                       (len(human_radius),)).tolist()
        robot_pos_list, human_pos_list = robot_pos.tolist(), human_pos.tolist()
        twists = actions_to_twists(record.actions, self.kinematics, dt).tolist()
        labels = None if record.labels is None else actions_to_twists(record.labels, self.kinematics, dt).tolist()

        Point, Vector3 = types["geometry_msgs/msg/Point"], types["geometry_msgs/msg/Vector3"]
        Agent = types[m.AGENT_STATE]
        for t in range(steps + 1):
            stamp, log = stamps[t], logs[t]
            robot = Agent(
                id=0,
                position=Point(*robot_pos_list[t], 0.0),
                velocity=Vector3(*robot_vel[t], 0.0),
                radius=float(record.robot_radius),
                v_pref=float(record.v_pref),
                theta=theta_list[t],
                goal=robot_goal,
            )
            humans = [
                Agent(
                    id=i + 1,
                    position=Point(*human_pos_list[t][i], 0.0),
                    velocity=Vector3(*human_vel[t][i], 0.0),
                    radius=human_radius[i],
                    v_pref=human_v_pref[i],
                    theta=0.0,
                    goal=human_goals[i],
                )
                for i in range(len(human_radius))
            ]
            state = types[m.CROWD_STATE](
                header=self._header(stamp),
                episode_id=episode_id,
                step=t,
                seed=int(record.seed),
                robot=robot,
                humans=humans,
            )
            self._write(TOPIC_CROWD_STATE, m.CROWD_STATE, state, log)
            if t < steps:
                self._write(TOPIC_CMD_VEL, m.TWIST, self._twist(twists[t]), log)
                if labels is not None:
                    self._write(TOPIC_EXPERT_CMD_VEL, m.TWIST, self._twist(labels[t]), log)

        final_ns = stamps[-1] if times is None else int(times.status_stamp)
        Status = types[m.EPISODE_STATUS]
        status = Status(
            header=self._header(final_ns),
            episode_id=episode_id,
            seed=int(record.seed),
            phase=str(record.phase),
            outcome=outcome_to_status(record.outcome, Status),
            time=float(record.time),
            discounted_return=float(record.ret),
            min_separation=float(record.min_separation),
            steps=steps,
        )
        self._write(TOPIC_EPISODE_STATUS, m.EPISODE_STATUS, status, logs[-1])
        self._seal_chunk()
        self._clock_ns = max(self._clock_ns, stamps[-1] + dt_ns)
        self.episode_seeds.append(int(record.seed))
        self.labelled += labels is not None
        return episode_id

    def write_serialized(self, topic: str, msgtype: str, data: bytes, log_ns: int) -> None:
        """Append one message as received (its CDR bytes, logged at `log_ns`): /clock, a RUNNING status.

        It goes into the chunk of the next episode written (or closed), so a crash can lose it."""
        if self._writer is None:
            raise BagWriteError(f"{self.path}: bag is not open")
        if topic not in self._connections:
            self._connect(topic, msgtype)
        try:
            self._writer.write(self._connections[topic], int(log_ns), data)
        except (WriterError, OSError) as err:
            raise BagWriteError(f"{self.path}: topic {topic}: cannot write message: {err}") from err

    def flush(self) -> None:
        """Seal what is pending (the schemas and channels right after `open`) as a chunk, on disk now."""
        self._seal_chunk()

    # -- helpers ---------------------------------------------------------------------------------
    def _connect(self, topic: str, msgtype: str) -> None:
        assert self._writer is not None
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self._store,
                                                               offered_qos_profiles=offered_qos(topic))

    def _write(self, topic: str, msgtype: str, msg: object, stamp_ns: int) -> None:
        assert self._writer is not None
        try:
            self._writer.write(self._connections[topic], stamp_ns, self._store.serialize_cdr(msg, msgtype))
        except (WriterError, OSError) as err:
            raise BagWriteError(f"{self.path}: topic {topic}: cannot write message: {err}") from err

    def _header(self, stamp_ns: int) -> object:
        types = self._store.types
        sec, nanosec = divmod(stamp_ns, 10**9)
        return types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=FRAME_ID
        )

    def _twist(self, twist: list[float]) -> object:
        Vector3 = self._store.types["geometry_msgs/msg/Vector3"]
        return self._store.types[m.TWIST](
            linear=Vector3(twist[0], twist[1], 0.0), angular=Vector3(0.0, 0.0, twist[2])
        )

    def _seal_chunk(self) -> None:
        """End the episode's MCAP chunk and flush it, so the finished episode survives a crash."""
        storage = self._writer.storage if self._writer is not None else None
        if isinstance(storage, McapStorage):
            try:
                storage.seal()
            except OSError as err:
                raise BagWriteError(f"{self.path}: cannot write episode chunk: {err}") from err

    def _bag_facts(self) -> dict[str, Any]:
        return {
            "format": BAG_FORMAT,
            "kinematics": self.kinematics.value,
            "frame_id": FRAME_ID,
            "episodes": len(self.episode_seeds),
            "episode_seeds": list(self.episode_seeds),
            "expert_labels": self.labelled,
        }

    def _write_sidecar(self) -> str:
        """Write the sidecar JSON; returns the compact form for metadata.yaml's custom_data."""
        data = {**self.metadata, "bag": self._bag_facts()}
        try:
            (self.path / SIDECAR_NAME).write_text(_dump_json(data, str(self.path), 1) + "\n", encoding="utf-8")
        except OSError as err:
            raise BagWriteError(f"{self.path / SIDECAR_NAME}: cannot write metadata: {err}") from err
        return _dump_json(data, str(self.path))


def write_episodes(
    out_dir: Path | str,
    records: Iterable[EpisodeRecord],
    metadata: Mapping[str, Any] | None = None,
    *,
    kinematics: Kinematics | str = Kinematics.HOLONOMIC,
) -> Path:
    """Write `records` as one bag at directory `out_dir` (must not exist); returns the bag directory.

    Every record is validated first, so bad input raises BagWriteError before anything is written.
    """
    records = list(records)
    for record in records:
        validate_record(record)
    with BagWriter(out_dir, metadata, kinematics=kinematics) as writer:
        for record in records:
            writer.write_record(record)
    return Path(out_dir)
