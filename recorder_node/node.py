"""recorder_node: live crowd episodes -> one rosbag2 bag (MCAP), through the fast collector's BagWriter.

It subscribes crowd/state, episode/status (reliable, deep KEEP_LAST queues) and /clock, rebuilds every
finished episode (``snce_nav.ros.episodes``: the executed command of each step is read off the next state)
and appends it with ``snce_nav.data.BagWriter``, so a recorded bag has the layout of ``snce-nav collect``'s
and trains the same way. Each episode is its own MCAP chunk, flushed when written.

What the bag holds, as the graph produced it: the states with the simulator's own stamps and episode ids,
each logged when it was received (its rebuilt /cmd_vel with it; the final status with the final state, so
every reader sees an episode's messages in order); every episode status (RUNNING ones as received, the
final one with its episode); every /clock message as received.

Labels: when a policy injects exploration noise (policy_node's ``action_noise``), it publishes the clean
command on expert/cmd_vel (TwistStamped, stamped with the state it answers); the recorder subscribes it and
writes each episode's labels on /expert/cmd_vel, so the bag is the one ``snce-nav collect --noise`` writes.
Once expert/cmd_vel has a publisher or a message came, an episode is written only with a label for every
step: it waits for late labels (until a label of a later state came, or 2 s) and is otherwise discarded,
counted as ``unlabelled``. The metadata's ``noise`` / ``noise_seed`` are the recorder's ``action_noise`` /
``noise_seed`` parameters (set them as policy_node's; a ``/**`` section of the parameters file sets both);
when labels come while ``action_noise`` is 0 the recorder warns and writes ``noise`` as unknown (null).

Episodes are keyed by (simulator session, episode id), the session being the publisher's DDS participant
(``episodes.publisher_session``): a restarted sim_node counts its episodes from 0 again and is recorded
as a new session, never mixed with the old one. No message is discarded without being counted: the
closing line gives, per topic, what was received, written and discarded (by reason), the incomplete
episodes and the messages lost in transit (gaps in the publishers' sequence numbers); each discarded
episode is also logged as a warning when it is given up.

Shutdown: SIGINT and SIGTERM close the bag (MCAP summary + metadata.yaml). After SIGKILL the directory
holds the MCAP file without its summary and no metadata.yaml; every episode written before the kill is a
complete chunk, ``snce_nav.data.read_bag(path, allow_partial=True)`` reads them, and ``snce-nav bag
reindex`` makes the bag whole again for every reader (docs/ros.md). Episodes still incomplete at shutdown
are not written (they are counted).
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Hashable

from rclpy.node import Node
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from geometry_msgs.msg import TwistStamped
from snce_nav_msgs.msg import CrowdState, EpisodeStatus

from snce_nav.data import messages as m
from snce_nav.data.conventions import TOPIC_CLOCK, TOPIC_EPISODE_STATUS
from snce_nav.data.errors import BagWriteError
from snce_nav.data.writer import BagWriter, MessageTimes
from snce_nav.ros import cdr, names, qos
from snce_nav.ros.episodes import EpisodeAssembler, ExpertLabels, publisher_session
from snce_nav.ros.errors import EpisodeAssemblyError, MalformedMessageError
from snce_nav.ros.params import RECORDER_NODE_DEFAULTS, check_unknown, declare_parameters, declare_sim_config
from snce_nav.ros.policy_params import EXPERT_CMD_VEL
from snce_nav.ros.spin import node_main
from snce_nav.sim.noise import NOISE_STREAMS

CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
TOPICS = ("state", "status", "clock", "expert")


def _received_ns(info: Any) -> int:
    """When the message was received (rmw's timestamp, system clock), else now."""
    stamp = info.get("received_timestamp") if isinstance(info, dict) else None
    return int(stamp) if stamp else time.time_ns()


class RecorderNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("recorder_node", **kwargs)
        self.config = declare_sim_config(self)
        p = declare_parameters(self, RECORDER_NODE_DEFAULTS)
        self.p = p
        check_unknown(self)  # a typo is one line and exit 2, before the bag is created
        bag = p["bag"] or time.strftime("bags/crowd_%Y%m%d_%H%M%S")
        self.bag = Path(bag)
        if self.bag.exists():
            raise BagWriteError(f"parameter 'bag': {self.bag} exists already and a bag is never overwritten; "
                                "set bag:= to a new directory, or remove or rename that one")
        self.bag.parent.mkdir(parents=True, exist_ok=True)
        metadata = {"generator": "recorder_node", "policy": p["policy"] or None,
                    "topics": {"state": p["state_topic"], "status": p["status_topic"], "clock": names.CLOCK,
                               "expert": EXPERT_CMD_VEL},
                    "noise": p["action_noise"], "noise_seed": p["noise_seed"],
                    # policy_node draws each episode's own stream (snce_nav.sim.noise)
                    **({"noise_stream": NOISE_STREAMS["episode"]} if p["action_noise"] > 0 else {}),
                    "sim_config": self.config.to_dict()}
        self.writer = BagWriter(self.bag, metadata, kinematics=self.config.kinematics.value)
        self.writer.open()
        self.writer.flush()  # schemas and channels on disk now: a bag killed before its first episode still reads
        self.assembler = EpisodeAssembler(self.config)
        self.received = dict.fromkeys(TOPICS, 0)
        self.written = dict.fromkeys(TOPICS, 0)
        self.malformed = {"state": 0, "status": 0, "expert": 0}  # did not decode, or could not be written
        self.labels = ExpertLabels()
        self.queue: list[tuple[Any, MessageTimes, float]] = []  # complete episodes, in order, waiting for labels
        self.unlabelled = 0  # episodes discarded for want of a label
        self.lost = dict.fromkeys(TOPICS, 0)  # gaps in the publishers' sequence numbers
        self._last_seq: dict[tuple[str, bytes], int] = {}
        self.times: dict[tuple[Hashable, int], dict[Any, Any]] = {}  # key -> {step: (stamp, received), "status": stamp}
        self.state_sessions: dict[Hashable, None] = {}
        self._dropped_seen = 0
        depth = qos.reliable(p["qos_depth"])
        state_sub = self.create_subscription(CrowdState, p["state_topic"], self.on_state, depth, raw=True)
        self.create_subscription(EpisodeStatus, p["status_topic"], self.on_status, depth)
        clock_sub = self.create_subscription(Clock, names.CLOCK, self.on_clock, depth, raw=True)
        expert_sub = self.create_subscription(TwistStamped, EXPERT_CMD_VEL, self.on_expert, depth, raw=True)
        self.create_timer(0.25, self._drain)
        self.hot_subscriptions = [state_sub, clock_sub, expert_sub] + [
            s for s in self.subscriptions if s.topic_name == names.CLOCK and s is not clock_sub]
        self.get_logger().info(f"recording {p['state_topic']}, {p['status_topic']} and {names.CLOCK} to {self.bag}")

    # -------------------------------------------------------------------------------- callbacks
    def on_state(self, data: bytes, info: Any) -> None:
        self._arrived("state", info)
        received, session = _received_ns(info), publisher_session(info)
        try:
            state = cdr.decode_crowd_state(data)
        except MalformedMessageError as err:
            self.malformed["state"] += 1
            self.get_logger().warning(f"{self.p['state_topic']}: {err}", throttle_duration_sec=1.0)
            return
        self.state_sessions.setdefault(session, None)
        key = (session, int(state.episode_id))
        self.times.setdefault(key, {}).setdefault(int(state.step), (int(state.stamp_ns), received))
        try:
            records = self.assembler.add_state(state, session)
        except EpisodeAssemblyError as err:
            records = []
            self.get_logger().warning(f"{self.p['state_topic']}: {err}", throttle_duration_sec=1.0)
        self._finish(session, key, records)

    def on_status(self, msg: EpisodeStatus, info: Any) -> None:
        self._arrived("status", info)
        received, session = _received_ns(info), self._status_session(publisher_session(info))
        if msg.outcome == EpisodeStatus.RUNNING:  # announces an episode: recorded as received
            self._write_serialized(TOPIC_EPISODE_STATUS, m.EPISODE_STATUS, serialize_message(msg), received, "status")
            return
        key = (session, int(msg.episode_id))
        self.times.setdefault(key, {}).setdefault("status", msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
        try:
            records = self.assembler.add_status(msg, session)
        except EpisodeAssemblyError as err:  # counted by the assembler
            records = []
            self.get_logger().warning(f"{self.p['status_topic']}: {err}", throttle_duration_sec=1.0)
        self._finish(session, key, records)

    def on_expert(self, data: bytes, info: Any) -> None:
        self._arrived("expert", info)
        try:
            stamp_ns, _, twist = cdr.decode_twist_stamped(data)
        except MalformedMessageError as err:
            self.malformed["expert"] += 1
            self.get_logger().warning(f"{EXPERT_CMD_VEL}: {err}", throttle_duration_sec=1.0)
            return
        if self.labels.received == 0 and self.p["action_noise"] == 0:
            self.writer.metadata["noise"] = None
            self.get_logger().warning(f"{EXPERT_CMD_VEL}: labels are coming but this recorder's action_noise is 0; "
                                      "the bag's metadata says the noise is unknown (set action_noise as "
                                      "policy_node's)")
        self.labels.add(stamp_ns, twist)
        self._drain()

    def on_clock(self, data: bytes, info: Any) -> None:
        self._arrived("clock", info)
        self._write_serialized(TOPIC_CLOCK, CLOCK_TYPE, data, _received_ns(info), "clock")

    # -------------------------------------------------------------------------------- internals
    def _arrived(self, topic: str, info: Any) -> None:
        """Count the message and the messages its publisher sent before it that never came (sequence gap)."""
        self.received[topic] += 1
        if not isinstance(info, dict):
            return
        seq, gid = info.get("publication_sequence_number"), (info.get("publisher_gid") or {}).get("data")
        if not seq or gid is None:
            return
        last = self._last_seq.get((topic, bytes(gid)))
        if last is not None and seq > last + 1:
            self.lost[topic] += seq - last - 1
            self.get_logger().warning(f"{topic}: {seq - last - 1} message(s) lost in transit "
                                      f"(publisher sequence {last} -> {seq})", throttle_duration_sec=1.0)
        if last is None or seq > last:
            self._last_seq[(topic, bytes(gid))] = seq

    def _status_session(self, session: Hashable) -> Hashable:
        """A status's session: its participant's, which its states share on DDS; with a non-DDS rmw (a gid
        per publisher) the session of the newest states."""
        if session in self.state_sessions or not self.state_sessions or isinstance(session, bytes) and \
                len(session) == 12:
            return session
        return next(reversed(self.state_sessions))

    def _write_serialized(self, topic: str, msgtype: str, data: bytes, received: int, kind: str) -> None:
        try:
            self.writer.write_serialized(topic, msgtype, bytes(data), received)
        except BagWriteError as err:
            self.malformed[kind] = self.malformed.get(kind, 0) + 1
            self.get_logger().error(str(err), throttle_duration_sec=1.0)
            return
        self.written[kind] += 1

    def _finish(self, session: Hashable, key: tuple[Hashable, int], records: list) -> None:
        for record in records:
            done = (session, int(record.episode_id))
            times = self.times.pop(done, {})
            steps = record.steps
            try:
                message_times = MessageTimes(stamps=[times[t][0] for t in range(steps + 1)],
                                             received=[times[t][1] for t in range(steps + 1)],
                                             status_stamp=times["status"])
            except KeyError as err:
                self._not_written(session, record, f"no receive time for {err}")
                continue
            self.queue.append((record, message_times, time.monotonic()))
        self._drain(session)
        if key not in self.assembler.pending:
            self.times.pop(key, None)  # complete, given up, or a late message: nothing more to keep
        if self.assembler.dropped != self._dropped_seen:
            for problem in self.assembler.problems[-(self.assembler.dropped - self._dropped_seen):]:
                self.get_logger().warning(f"not written: {problem}")
            self._dropped_seen = self.assembler.dropped
            for stale in [k for k in self.times if k not in self.assembler.pending]:
                del self.times[stale]

    def _drain(self, session: Hashable = None, final: bool = False) -> None:
        """Write the queued episodes, in order, as their labels allow (all of them without a noisy policy)."""
        if not self.queue:
            return
        expecting = self.labels.received > 0 or self.count_publishers(EXPERT_CMD_VEL) > 0
        while self.queue:
            record, times, queued = self.queue[0]
            steps = record.steps
            if expecting:
                stamps = list(times.stamps[:steps])
                ready = self.labels.state(stamps, time.monotonic() - queued)
                if ready == "waiting" and not final:
                    return
                record.labels = self.labels.take(stamps, self.config.kinematics, self.config.dt)
                if record.labels is None:
                    self.queue.pop(0)
                    self.unlabelled += 1
                    self._not_written(session, record, f"{EXPERT_CMD_VEL} has no label for some of its {steps} "
                                                       "steps (lost, or the policy stopped publishing them)")
                    continue
            self.queue.pop(0)
            try:
                self.writer.write_record(record, times)
            except BagWriteError as err:
                self._not_written(session, record, str(err))
                continue
            self.written["state"] += steps + 1
            self.written["status"] += 1
            self.written["expert"] += steps if record.labels is not None else 0

    def _not_written(self, session: Hashable, record: Any, why: str) -> None:
        self.malformed["state"] += record.steps + 1
        self.malformed["status"] += 1
        self.get_logger().error(f"{self.assembler.describe(session, record.episode_id, record.seed)} not written: "
                                f"{why}")

    def figures(self) -> dict:
        """Per topic: received = written + discarded (+ still pending before close); the reasons; the gaps."""
        a = self.assembler
        discarded = {k: a.discarded_by_topic.get(k, 0) + self.malformed.get(k, 0) for k in TOPICS}
        reasons = {k: v for k, v in {**a.discarded, "malformed": sum(self.malformed.values())}.items() if v}
        return {"bag": str(self.bag), "episodes_written": len(self.writer.episode_seeds),
                "sessions": len(a.sessions), "received": dict(self.received), "written": dict(self.written),
                "discarded": discarded, "discarded_by_reason": reasons, "lost_in_transit": dict(self.lost),
                "incomplete": a.dropped + len(a.pending), "rejected": a.discarded["rejected"] + sum(self.malformed.values()),
                "duplicates": a.duplicates, "labelled_episodes": self.writer.labelled,
                "unlabelled_episodes": self.unlabelled}

    def close(self) -> None:
        self.assembler.flush()
        self._finish(None, (None, -1), [])  # logs the episodes flush gave up
        self._drain(final=True)
        self.writer.close()
        figures = self.figures()
        self.get_logger().info("closed " + json.dumps(figures))
        lost = sum(figures["discarded"].values()) + sum(figures["lost_in_transit"].values())
        if lost:
            self.get_logger().warning(f"{lost} message(s) not in the bag: discarded {figures['discarded']} "
                                      f"({figures['discarded_by_reason']}), lost in transit "
                                      f"{figures['lost_in_transit']}")


main = node_main(RecorderNode)


if __name__ == "__main__":
    main()
