"""K lockstep lanes on one batched simulator, served over Zenoh in ROS 2's dialect (no rclpy, no DDS).

One round trip per step caps a single lane; K independent lanes keep the link busy. Lane k is episode k of
one ``CrowdSim`` (B = K) and speaks exactly what sim_node speaks behind the bridge, in the namespace
``/lane<k>`` (``snce_nav.zenoh.wire.lane_namespace``): ``crowd/state`` and ``episode/status`` out (with
rmw_zenoh's attachment), ``cmd_vel`` in, ``crowd/reset`` as a queryable, and liveliness tokens for a node
``sim_node`` and each endpoint, so a stock rmw_zenoh peer lists the lanes like any ROS graph.

Each lane is driven by its own ``snce_nav.ros.lockstep.LockstepProtocol`` (start-up, reset handshake,
re-publish, abort): this module is only its transport. Commands wait in Zenoh's channels and reset queries
in a queue (``snce_nav.zenoh.endpoints.Inbox``); one thread (``LaneServer.run``) takes them, decodes, drives
the protocols, steps the simulator and puts what the lanes publish back to back, so nothing here needs a
lock. The replies that arrived together are delivered as one round, and every lane whose reply steps its
episode steps in one batched ``CrowdSim.step`` (``LaneServer.deliver``); lanes without a step in that round
are held (marked done for the call), which leaves their state untouched.

With a ``policy`` (placement a), the policy runs here: every state a lane publishes is answered by the
policy, batched over the lanes waiting at that moment, and the far side only resets and observes. Without
one (placement b), replies come on each lane's ``cmd_vel`` key from whoever runs the policy.

Bad input never stops a lane: a payload that does not decode as exactly its type, a sample or reset request
without rmw_zenoh's attachment, a non-finite command, a reset request that does not parse are dropped and
counted (``figures()``, also served as JSON on ``wire.stats_key``).

One evaluation per lane at a time (``snce_nav.zenoh.ownership``): the first client to reset a lane owns it,
another client's reset gets an error reply naming the owner, and only the owner's commands step the lane
(the others are dropped and counted as foreign); a lane is free again once its owner's liveliness tokens
are gone or after ``owner_timeout`` seconds without a reset or command from it.
"""
from __future__ import annotations

import json
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import zenoh

from snce_nav.data.conventions import twists_to_actions
from snce_nav.policies.base import Policy
from snce_nav.ros import names
from snce_nav.ros.cdr import encode_crowd_state
from snce_nav.ros.convert import state_from_sim
from snce_nav.ros.episodes import StatusData
from snce_nav.ros.errors import MalformedMessageError
from snce_nav.ros.lockstep import LockstepProtocol
from snce_nav.ros.policy_guard import clamp_speed
from snce_nav.sim.config import SEED_OFFSETS, Phase, SimConfig
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.sim.episode import Outcome
from snce_nav.sim.errors import SimError
from snce_nav.sim.rules import discounted_return
from snce_nav.zenoh import dialect as dl
from snce_nav.zenoh.endpoints import Dropped, Inbox, Publisher
from snce_nav.zenoh.errors import MalformedPayloadError
from snce_nav.zenoh.ownership import Graph, Ownership
from snce_nav.zenoh.wire import (LANE_NODE, LANE_QOS, RESET_TYPE, STATE_TYPE, STATUS_TYPE, TWIST_TYPE, LaneKeys,
                                 ResetResponse, decode_reset_request, decode_twist, encode_episode_status,
                                 encode_reset_response, lane_namespace, stats_key)

NODE_NAME = LANE_NODE


@dataclass
class _LaneState:
    """What the transport keeps per lane besides its protocol."""

    index: int
    keys: LaneKeys
    pub_state: Publisher
    pub_status: Publisher
    protocol: LockstepProtocol | None = None
    episode_id: int = -1
    phase: str = "test"
    clock_ns: int = 0  # sim time of the current state
    rewards: list = field(default_factory=list)
    min_separation: float = math.inf
    next_case: dict = field(default_factory=lambda: {ph.value: 0 for ph in Phase})
    unanswered: int = 0  # placement a: published copies the local policy still owes a reply
    clamped: int = 0


class LaneServer:
    """K lanes of lockstep episodes on one Zenoh session (see the module docstring).

    ``run(stop)`` serves until ``stop`` is set; ``close()`` undeclares everything (the session stays open).
    """

    def __init__(self, session: zenoh.Session, config: SimConfig, lanes: int, *, policy: Policy | None = None,
                 dialect: dl.Dialect | str = dl.Dialect.RMW_ZENOH, domain_id: int = 0, phase: str = "test",
                 reply_timeout: float = 0.5, abort_after: float = 10.0, owner_timeout: float = 30.0,
                 log: Callable[[str], None] = print) -> None:
        if lanes < 1:
            raise ValueError(f"--lanes must be >= 1, got {lanes}")
        self.session, self.config, self.policy, self.log = session, config, policy, log
        self.domain_id, self.phase = int(domain_id), Phase(phase).value
        self.inbox = Inbox()
        self.dropped = Dropped()
        self.dialect = dl.Dialect(dialect)
        self.graph = Graph()
        self.owners = Ownership(lanes, self.graph, owner_timeout)
        self.sim = CrowdSim(config)
        self.sim.reset([SEED_OFFSETS[Phase(self.phase)]] * lanes)  # loads the ORCA kernels before any timing
        self.sim.step(np.zeros((lanes, 2)))
        self.sim.done[:] = True  # no lane runs until it is reset
        self.dt_ns = round(config.dt * 1e9)
        self.actions = np.zeros((lanes, 2))
        self._round: deque = deque()  # replies of the round being delivered (``deliver``)
        self._outbox: list[tuple[Publisher, bytes]] = []  # samples to put together (``_flush``)
        self._joined: dict[int, np.ndarray] = {}  # lanes waiting in ``_advance`` for the shared step
        self._outcomes: dict[int, Outcome | None] = {}  # their outcomes, once stepped
        if policy is not None:
            policy.reset(config, lanes)
        zid = str(session.zid())
        self._declared: list[Any] = []
        self.lanes: list[_LaneState] = []
        for k in range(lanes):
            ns = lane_namespace(k, lanes)
            keys = LaneKeys.make(dialect, ns, self.domain_id)
            tokens = self._token_keys(zid, k, ns)
            lane = _LaneState(k, keys, Publisher(session, keys.state, dl.entity_gid(tokens[names.CROWD_STATE])),
                              Publisher(session, keys.status, dl.entity_gid(tokens[names.EPISODE_STATUS])),
                              phase=self.phase)
            lane.protocol = LockstepProtocol(
                clock=time.monotonic, start=lambda ph, seed, ln=lane: self._start(ln, ph, seed),
                publish=lambda ln=lane: self._publish_state(ln), advance=lambda a, ln=lane: self._advance(ln, a),
                end=lambda outcome, ln=lane: self._end(ln, outcome),
                ready=(lambda: True) if policy is not None else lane.pub_state.matching,
                warn=lambda text, ln=lane: self._warn(ln, text),
                reply_timeout=reply_timeout, abort_after=abort_after)
            if policy is None:
                self.inbox.subscribe(session, keys.cmd_vel, "cmd", k)
            # complete, as rmw_zenoh's service servers: its clients query with target ALL_COMPLETE
            self._declared.append(session.declare_queryable(
                keys.reset, lambda query, k=k: self.inbox.events.put(("reset", k, query)), complete=True))
            self._declared += [session.liveliness().declare_token(key) for key in tokens.values()]
            self.lanes.append(lane)
        self._declared.append(session.liveliness().declare_subscriber(  # the graph: whose gid is whose
            f"{dl.ADMIN_SPACE}/{self.domain_id}/**", lambda s: self.inbox.events.put(("token", -1, s)), history=True))
        self._declared.append(session.declare_queryable(stats_key(self.domain_id), self._on_stats))
        self._warned: dict[int, float] = {}

    def _token_keys(self, zid: str, k: int, ns: str) -> dict[str, str]:
        """Liveliness token keys of the lane's node ("") and its endpoints (by name), as rmw_zenoh declares them,
        with the node name and QoS every serve advertises (``wire.LANE_NODE``, ``wire.LANE_QOS``)."""
        node = {"domain_id": self.domain_id, "zid": zid, "node_id": k, "node_name": NODE_NAME,
                "namespace": ns or "/"}
        endpoints = [(dl.publisher_token, names.CROWD_STATE, STATE_TYPE),
                     (dl.publisher_token, names.EPISODE_STATUS, STATUS_TYPE),
                     (dl.service_token, names.RESET_SERVICE, RESET_TYPE)]
        if self.policy is None:
            endpoints.append((dl.subscription_token, names.CMD_VEL, TWIST_TYPE))
        keys = {"": dl.node_token(**node)}
        for i, (make, name, ros_type) in enumerate(endpoints):
            keys[name] = make(**node, entity_id=1000 * (k + 1) + i, name=name, ros_type=ros_type, qos=LANE_QOS[name])
        return keys

    # ------------------------------------------------------------------------------ the loop
    def run(self, stop: threading.Event, turn: float = 0.02) -> None:
        """Serve until ``stop`` is set: queued events, the local policy, the protocols' timers."""
        next_poll = 0.0
        while not stop.is_set():
            commands: list[tuple[_LaneState, bytes]] = []
            for kind, k, payload in self.inbox.wait(turn if self._idle() else 0.0):
                if kind == "cmd":
                    commands.append((self.lanes[k], payload))
                elif kind == "token":
                    self._on_token(payload)
                else:  # a reset comes after the commands that came before it
                    self.deliver(self._decode_cmds(commands))
                    commands = []
                    self._on_reset(self.lanes[k], payload)
            self.deliver(self._decode_cmds(commands))
            if self.policy is not None:
                self._answer_locally()
            now = time.monotonic()
            if now >= next_poll:
                next_poll = now + turn
                for lane in self.lanes:
                    lane.protocol.poll()
                if self.owners.expire():
                    self.log(f"the lanes' owner sent nothing for {self.owners.timeout:g} s; the lanes are free")
            self._flush()

    def _on_token(self, sample: zenoh.Sample) -> None:
        """A liveliness change: the graph learns it; a client session whose last token went frees its lanes."""
        gone = self.graph.on_sample(sample)
        if gone is not None:
            if self.owners.release(gone):
                self.log(f"the lanes' owner {gone} left; the lanes are free")

    def _flush(self) -> None:
        """Put what the lanes published, back to back: Zenoh sends a burst of puts as one batch, for a
        fraction of what a lone put costs (each wakes Zenoh's sending thread)."""
        outbox, self._outbox = self._outbox, []
        for publisher, payload in outbox:
            publisher.put(payload)

    def _idle(self) -> bool:
        return self.policy is None or not any(lane.unanswered for lane in self.lanes)

    def _decode_cmds(self, commands: list[tuple[_LaneState, tuple]]) -> list[tuple[_LaneState, np.ndarray]]:
        """cmd_vel samples as the actions they command (clamped to v_pref), converted together; the unusable
        ones (no valid attachment, not exactly a Twist) are dropped and counted, those of anyone but the lane's
        owner dropped and counted as foreign (``owners``)."""
        lanes, twists = [], []
        for lane, (payload, attachment) in commands:
            try:
                gid = self._source_gid(attachment)
                twist = decode_twist(payload)
            except (MalformedMessageError, MalformedPayloadError) as err:
                self.dropped.add(lane.keys.cmd_vel, err)
                continue
            if not self.owners.accepts(lane.index, gid):
                continue
            twists.append(twist)
            lanes.append(lane)
        if not lanes:
            return []
        twist = np.stack(twists)
        actions = twists_to_actions(twist[:, [0, 1, 5]], self.config.kinematics, self.config.dt)
        finite = np.isfinite(twist).all(axis=1) & np.isfinite(actions).all(axis=1)
        replies = []
        for lane, row, action, ok in zip(lanes, twist, actions, finite):
            if ok:
                replies.append((lane, self._clamp(lane, action)))
            else:
                self.dropped.add(lane.keys.cmd_vel, MalformedMessageError(f"non-finite command {row.tolist()}"))
        return replies

    def _clamp(self, lane: _LaneState, action: np.ndarray) -> np.ndarray:
        action, clamped = clamp_speed(action, float(self.sim.robot_v_pref[lane.index]), self.config.kinematics)
        lane.clamped += int(clamped)
        return action

    def _answer_locally(self) -> None:
        """Placement a: the policy answers every published copy, batched over the lanes that wait for one."""
        while True:
            waiting = [lane.index for lane in self.lanes if lane.unanswered]
            if not waiting:
                return
            actions = np.asarray(self.policy.act(self.sim.observe().select(np.array(waiting))), dtype=np.float64)
            replies = []
            for k, action in zip(waiting, actions):
                lane = self.lanes[k]
                lane.unanswered -= 1
                if not np.isfinite(action).all():
                    raise SimError(f"policy '{getattr(self.policy, 'name', '?')}' returned {action.tolist()} "
                                   f"on lane {k} (seed {int(self.sim.seeds[k])})")
                replies.append((lane, self._clamp(lane, action)))
            self.deliver(replies)

    # ------------------------------------------------------------------------------ one step for many lanes
    def deliver(self, replies: list[tuple[_LaneState, np.ndarray]]) -> None:
        """Give each reply to its lane's protocol; the lanes whose reply steps their episode step together.

        A protocol asks for its step (``advance``) from inside ``on_reply`` and needs the outcome before it
        returns. So ``_advance`` first delivers the remaining replies of the round (other lanes' protocols,
        each called at most once per round), and the innermost one steps every lane that asked, in one
        batched step; the outer ones then find their outcome ready. A lane with two replies gets the second
        in the next round.
        """
        while replies:
            this_round, later, seen = [], [], set()
            for lane, action in replies:
                (later if lane.index in seen else this_round).append((lane, action))
                seen.add(lane.index)
            self._round.extend(this_round)
            self._deliver_round()
            replies = later
        self._flush()

    def _deliver_round(self) -> None:
        while self._round:
            lane, action = self._round.popleft()
            lane.protocol.on_reply(action)

    def _advance(self, lane: _LaneState, action: np.ndarray) -> Outcome | None:
        self._joined[lane.index] = action
        self._deliver_round()  # the other lanes' replies may join this step
        if lane.index not in self._outcomes:
            self._step_joined()
        return self._outcomes.pop(lane.index)

    def _step_joined(self) -> None:
        """One batched step of every lane that asked for one; the other running lanes are held (marked done)."""
        sim = self.sim
        joined = np.zeros(len(self.lanes), dtype=bool)
        joined[list(self._joined)] = True
        self.actions[:] = 0.0
        for k, action in self._joined.items():
            self.actions[k] = action
        held = ~sim.done & ~joined
        sim.done[held] = True
        try:
            _, info = sim.step(self.actions)
        except SimError as err:
            sim.done[held] = False
            self._step_alone(err)
            return
        sim.done[held] = False
        for k in self._joined:
            lane = self.lanes[k]
            lane.rewards.append(float(info.reward[k]))
            lane.min_separation = min(lane.min_separation, float(info.d_min[k]))
            lane.clock_ns += self.dt_ns
            self._outcomes[k] = Outcome(int(info.outcome[k]))
        self._joined.clear()

    def _step_alone(self, err: SimError) -> None:
        """The batched step was refused: step the lanes one at a time so only the guilty ones fail."""
        joined, self._joined = dict(self._joined), {}
        if len(joined) == 1:
            k = next(iter(joined))
            lane = self.lanes[k]
            self.log(f"lane {k} episode {lane.episode_id} (seed {int(self.sim.seeds[k])}): {err}")
            self.sim.done[k] = True
            self._outcomes[k] = None
            return
        for k, action in joined.items():
            self._joined = {k: action}
            self._step_joined()  # refused again: only this lane's episode ends

    def _on_reset(self, lane: _LaneState, query: zenoh.Query) -> None:
        """The reset service: the reply says which episode and seed will run; the protocol starts it.

        The query is dropped once answered: Zenoh ends it for the querier only then."""
        try:
            self._answer_reset(lane, query)
        finally:
            query.drop()

    def _source_gid(self, attachment: bytes | None) -> bytes:
        """The gid of an attachment (required in the rmw_zenoh dialect; ros2dds peers send none)."""
        if attachment is None and self.dialect is dl.Dialect.ROS2DDS:
            return bytes(dl.GID_SIZE)
        return dl.required_attachment(attachment).source_gid

    def _answer_reset(self, lane: _LaneState, query: zenoh.Query) -> None:
        raw = query.attachment.to_bytes() if query.attachment is not None else None
        try:
            gid = self._source_gid(raw)
            phase, seed = decode_reset_request(query.payload.to_bytes() if query.payload is not None else b"")
            phase = Phase(phase or lane.phase).value
        except (MalformedMessageError, MalformedPayloadError, ValueError) as err:
            self.dropped.add(lane.keys.reset, err)
            query.reply_err(f"{lane.keys.reset}: {err}")
            return
        refusal = self.owners.claim(lane.index, gid)
        if refusal is not None:
            query.reply_err(f"{refusal} ({lane.keys.reset})")
            return
        if seed < 0:
            seed = SEED_OFFSETS[Phase(phase)] + lane.next_case[phase]
            lane.next_case[phase] += 1
        response = ResetResponse(True, "", lane.episode_id + 1, seed)
        attachment = None
        if raw is not None:  # rmw_zenoh's clients match replies by their sequence number and gid
            asked = dl.Attachment.decode(raw)
            attachment = dl.Attachment(asked.sequence_number, time.time_ns(), asked.source_gid).encode()
        query.reply(lane.keys.reset, encode_reset_response(response), attachment=attachment)
        lane.protocol.request_reset(phase, seed)

    # ------------------------------------------------------------------------------ protocol callbacks
    def _start(self, lane: _LaneState, phase: str, seed: int) -> None:
        k = lane.index
        self.sim.reset_episodes([k], [seed])
        if lane.episode_id >= 0:
            lane.clock_ns += self.dt_ns
        lane.episode_id += 1
        lane.phase = phase
        lane.rewards, lane.min_separation = [], math.inf
        self._publish_status(lane, Outcome.RUNNING)

    def _publish_state(self, lane: _LaneState) -> None:
        state = state_from_sim(self.sim, lane.index, episode_id=lane.episode_id, stamp_ns=lane.clock_ns)
        self._outbox.append((lane.pub_state, encode_crowd_state(state)))
        if self.policy is not None:
            lane.unanswered += 1

    def _end(self, lane: _LaneState, outcome: Outcome) -> None:
        if outcome is Outcome.ABORTED:
            self.sim.done[lane.index] = True
            self.log(f"lane {lane.index} episode {lane.episode_id} (seed {int(self.sim.seeds[lane.index])}) "
                     f"aborted after {int(self.sim.steps[lane.index])} steps: no reply on {lane.keys.cmd_vel}")
        self._publish_status(lane, outcome)

    def _publish_status(self, lane: _LaneState, outcome: Outcome) -> None:
        k = lane.index
        status = StatusData(episode_id=lane.episode_id, seed=int(self.sim.seeds[k]), phase=lane.phase, outcome=outcome,
                            time=float(self.sim.time[k]),
                            discounted_return=discounted_return(np.array(lane.rewards), self.config.gamma,
                                                                self.config.dt, float(self.sim.robot_v_pref[k])),
                            min_separation=lane.min_separation, steps=int(self.sim.steps[k]))
        self._outbox.append((lane.pub_status, encode_episode_status(status, lane.clock_ns)))

    def _warn(self, lane: _LaneState, text: str) -> None:
        now = time.monotonic()
        if now - self._warned.get(lane.index, -math.inf) >= 1.0:  # once a second per lane
            self._warned[lane.index] = now
            self.log(f"lane {lane.index} episode {lane.episode_id} (seed {int(self.sim.seeds[lane.index])}): {text}")

    # ------------------------------------------------------------------------------ figures
    def figures(self) -> dict:
        lanes = [{**lane.protocol.figures(), "episodes": lane.episode_id + 1, "clamped": lane.clamped}
                 for lane in self.lanes]
        return {"lanes": len(self.lanes), "placement": "a" if self.policy is not None else "b",
                "steps": sum(f["steps"] for f in lanes), "dropped": self.dropped.to_dict(), "per_lane": lanes,
                "ownership": self.owners.figures()}

    def _on_stats(self, query: zenoh.Query) -> None:
        try:
            query.reply(stats_key(self.domain_id), json.dumps(self.figures()).encode())
        finally:
            query.drop()

    def close(self) -> None:
        self.inbox.close()
        for item in reversed(self._declared):
            item.undeclare()
        for lane in self.lanes:
            lane.pub_state.undeclare()
            lane.pub_status.undeclare()
        self._declared.clear()
