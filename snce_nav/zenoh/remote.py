"""``snce-nav evaluate --backend zenoh``: closed-loop episodes against a simulator on another machine.

The far side is ``snce-nav serve`` (a lanes server, or sim_node behind the bridge) reached over one Zenoh
session; without an endpoint the evaluator starts its own serve on a free loopback port, as the ros
backend starts its own graph. No rclpy here, and none needed: the client decodes with the CDR codecs.
One thread takes what came (``snce_nav.zenoh.endpoints.Inbox``: states and statuses from Zenoh's channels,
query replies and liveliness from callbacks) and does everything else.

Two placements of the policy:

- (a) next to the simulator (``serve --policy``): the client drives resets through each lane's reset
  service and observes ``crowd/state`` and ``episode/status``;
- (b) ``remote_policy``: the client runs the policy (batched over the lanes whose state waits for an
  answer) and publishes ``cmd_vel``; every state received is answered once, as policy_node does.

Either way each episode is rebuilt from the streams by ``snce_nav.ros.episodes.EpisodeAssembler``, so the
records (and ``summarize``'s JSON) equal the in-process ones for the same seeds.

The client is an rmw_zenoh node (``client_link.ClientIdentity``: tokens, rmw_zenoh's gids, attachments on
its reset queries) and takes states and statuses only from the serve's publishers (``client_link.SampleCheck``).
A serve runs one evaluation per lane set (``snce_nav.zenoh.ownership``): a reset refused because another
client owns the lanes ends the run with one line naming the owner. At the end the serve's figures are
compared with what this client sent (``contamination``): results that may have been changed by someone else
end the run with ``ZenohEvaluationError`` too. Every such error carries the finished records and the seeds
not evaluated, as does SIGINT or SIGTERM during the run, so the caller keeps what finished.

Robustness. A payload that does not decode is dropped and counted (``ZenohRunStats.dropped``). A lane
that hears nothing for ``stall_timeout`` seconds, or whose far side's ``crowd/state`` publisher leaves
(its liveliness token goes), gives its episode up: the seed is run again once the far side answers a
reset (a restarted serve, a reconnected session: Zenoh's client reconnects by itself) and is reported in
``affected_seeds``. When nothing at all is heard for ``give_up_after`` seconds the run stops with one line
naming the endpoint and every seed not evaluated (``ZenohEvaluationError``).
"""
from __future__ import annotations

import signal
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import zenoh

from snce_nav.data.conventions import actions_to_twists
from snce_nav.ros import names
from snce_nav.ros.cdr import CrowdStateData, encode_twist
from snce_nav.ros.convert import human_next_velocities, observation_from_state
from snce_nav.ros.episodes import EpisodeAssembler
from snce_nav.ros.errors import EpisodeAssemblyError, MalformedMessageError
from snce_nav.sim.config import SimConfig
from snce_nav.sim.crowd_sim import CrowdObservation
from snce_nav.sim.episode import EpisodeRecord, Outcome
from snce_nav.zenoh import dialect as dl
from snce_nav.zenoh.client_link import (ClientIdentity, SampleCheck, far_side_figures, file_endpoints, open_client,
                                        seed_ranges, wait_until_serving)
from snce_nav.zenoh.endpoints import Dropped, Inbox, Publisher
from snce_nav.zenoh.errors import MalformedPayloadError, ZenohLayerError
from snce_nav.zenoh.ownership import OWNED
from snce_nav.zenoh.wire import (LaneKeys, decode_crowd_state, decode_episode_status, decode_reset_response,
                                 encode_reset_request, lane_namespace)

__all__ = ["ZenohEvaluationError", "ZenohRunStats", "evaluate_zenoh", "far_side_figures", "open_client",
           "seed_ranges", "wait_until_serving"]


class ZenohEvaluationError(ZenohLayerError):
    """The run did not finish cleanly (the far side stopped answering, a lane was another client's, the run was
    interrupted, or its results may be contaminated); ``records`` holds the episodes finished, ``unevaluated``
    the seeds not, ``stats`` the run's figures so far."""

    def __init__(self, message: str, records: list[EpisodeRecord], unevaluated: list[int],
                 stats: "ZenohRunStats | None" = None) -> None:
        super().__init__(message)
        self.records, self.unevaluated, self.stats = records, unevaluated, stats


class _Interrupted(Exception):
    """SIGTERM during a run (SIGINT raises KeyboardInterrupt)."""


@dataclass
class ZenohRunStats:
    """What the zenoh backend measured besides the episodes."""

    endpoint: str
    lanes: int
    placement: str  # "a" (policy next to the simulator) or "b" (remote policy)
    started_serve: bool
    env_steps: int = 0
    wall_s: float = 0.0
    startup_s: float = 0.0
    dropped: Dropped = field(default_factory=Dropped)  # payloads or attachments that do not decode
    foreign: Dropped = field(default_factory=Dropped)  # well-formed samples from someone other than the serve
    out_of_sequence: Dropped = field(default_factory=Dropped)  # the serve's gid out of its sequence
    contaminated: list = field(default_factory=list)  # why the records may not be what the simulator ran
    stale_messages: int = 0  # messages of an episode the client was not running (a restart's leftovers)
    affected_seeds: list = field(default_factory=list)  # episodes given up and run again
    aborted_seeds: list = field(default_factory=list)  # episodes the simulator ended ABORTED
    far_side: dict = field(default_factory=dict)  # the serve's own figures (stats queryable), at the end

    @property
    def env_steps_per_s(self) -> float:
        return self.env_steps / self.wall_s if self.wall_s > 0 else 0.0

    def to_dict(self) -> dict:
        return {"endpoint": self.endpoint, "lanes": self.lanes, "placement": self.placement,
                "started_serve": self.started_serve, "env_steps": self.env_steps, "wall_s": round(self.wall_s, 3),
                "env_steps_per_s": round(self.env_steps_per_s, 1), "startup_s": round(self.startup_s, 3),
                "dropped": self.dropped.to_dict(), "foreign": self.foreign.to_dict(),
                "out_of_sequence": self.out_of_sequence.to_dict(), "contaminated": self.contaminated,
                "stale_messages": self.stale_messages,
                "affected_seeds": self.affected_seeds, "aborted_seeds": self.aborted_seeds,
                "far_side": self.far_side}


@dataclass
class _Lane:
    index: int
    keys: LaneKeys
    cmd: Publisher | None
    seed: int | None = None  # the seed this lane runs (None: idle)
    episode_id: int | None = None  # its episode id on the far side, once the reset was answered
    assembler: EpisodeAssembler | None = None
    last_heard: float = 0.0
    retry_at: float = 0.0  # an idle lane whose reset failed tries again from then on
    resetting: int | None = None  # the reset query in flight (its number), and its seed
    reset_seed: int = -1
    early: list = field(default_factory=list)  # messages that came before the reset's answer
    pending: deque = field(default_factory=deque)  # placement b: states still to answer, oldest first
    names: dict = field(default_factory=dict)  # "state"/"status" -> the topic's fully qualified name
    claimed: bool = False  # a reset was sent: the lane's states are this client's to answer from then on
    sent: int = 0  # placement b: commands put


def _stack(observations: list[CrowdObservation]) -> CrowdObservation:
    """B = 1 observations as one batch (a single one as it is)."""
    if len(observations) == 1:
        return observations[0]
    fields = observations[0].__dict__
    return CrowdObservation(**{f: None if fields[f] is None else np.concatenate([o.__dict__[f] for o in observations])
                               for f in fields})


class _Client:
    """The evaluation loop over one session (see the module docstring)."""

    def __init__(self, session: zenoh.Session, config: SimConfig, lanes: int, policy, *, endpoint: str,
                 phase: str, dialect: dl.Dialect | str, domain_id: int, stall_timeout: float, give_up_after: float,
                 query_timeout: float, stats: ZenohRunStats) -> None:
        self.session, self.config, self.policy, self.endpoint, self.phase = session, config, policy, endpoint, phase
        self.stall_timeout, self.give_up_after, self.query_timeout = stall_timeout, give_up_after, query_timeout
        self.stats = stats
        self.inbox = Inbox()
        self.lanes: list[_Lane] = []
        self._declared = []
        self.by_state_name: dict[str, int] = {}
        self.todo: deque = deque()  # seeds not started yet (and seeds to run again), next first
        self.done: dict[int, EpisodeRecord] = {}
        self.queries = 0
        rmw = dl.Dialect(dialect) is dl.Dialect.RMW_ZENOH
        namespaces = [lane_namespace(k, lanes) for k in range(lanes)]
        self.identity = ClientIdentity(session, domain_id, namespaces, policy is not None)
        self.check = SampleCheck(session, domain_id, verify=rmw)
        stats.foreign, stats.out_of_sequence = self.check.foreign, self.check.out_of_sequence
        for k, ns in enumerate(namespaces):
            keys = LaneKeys.make(dialect, ns, domain_id)
            lane = _Lane(k, keys, Publisher(session, keys.cmd_vel, self.identity.cmd_gid[k])
                         if policy is not None else None)
            self.inbox.subscribe(session, keys.state, "state", k)
            self.inbox.subscribe(session, keys.status, "status", k)
            self.by_state_name[dl.fully_qualified_name(names.CROWD_STATE, keys.namespace)] = k
            lane.names = {"state": dl.fully_qualified_name(names.CROWD_STATE, ns),
                          "status": dl.fully_qualified_name(names.EPISODE_STATUS, ns)}
            self.lanes.append(lane)
        self._declared.append(session.liveliness().declare_subscriber(
            f"{dl.ADMIN_SPACE}/{int(domain_id)}/**", lambda s: self.inbox.events.put(("token", -1, s)),
            history=True))
        if policy is not None:
            policy.reset(config, lanes)

    def close(self) -> None:
        """Undeclare everything; the tokens last (their going frees this client's lanes on the serve)."""
        self.inbox.close()
        for item in reversed(self._declared):
            item.undeclare()
        for lane in self.lanes:
            if lane.cmd is not None:
                lane.cmd.undeclare()
        self.identity.undeclare()

    # ------------------------------------------------------------------------------ the loop
    def run(self, seeds: Sequence[int], on_episode: Callable[[int, EpisodeRecord], None] | None,
            bar) -> list[EpisodeRecord]:
        self.todo = deque(int(s) for s in seeds)
        done = self.done
        self.heard = time.monotonic()
        for lane in self.lanes:
            lane.last_heard = self.heard
        while len(done) < len(seeds):
            now = time.monotonic()
            for lane in self.lanes:
                if lane.seed is None and lane.resetting is None and self.todo and now >= lane.retry_at:
                    self._reset(lane, self.todo.popleft())
            for event in self.inbox.wait(0.01):
                for rec in self._handle(event):
                    done[rec.seed] = rec
                    if rec.outcome is Outcome.ABORTED:
                        self.stats.aborted_seeds.append(rec.seed)
                    if on_episode is not None:
                        on_episode(len(done) - 1, rec)
                    if bar is not None:
                        bar.update(1)
            if self.policy is not None:
                self._answer()
            self._check_stalls(done, seeds)
        return [done[int(s)] for s in seeds]

    def _reset(self, lane: _Lane, seed: int) -> None:
        """Ask lane's far side for an episode of ``seed``. The answer comes as an event: a reply, then the
        query's end (a blocking get would hold up Zenoh's delivery of the samples queued meanwhile)."""
        self.queries += 1
        token, k = self.queries, lane.index
        lane.pending.clear()
        lane.early.clear()
        lane.resetting, lane.reset_seed, lane.claimed = token, seed, True
        handler = zenoh.handlers.Callback(lambda reply: self.inbox.events.put(("reply", k, (token, reply))),
                                          lambda: self.inbox.events.put(("reply_done", k, token)),
                                          indirect=False)  # in order: the replies, then the end
        self.session.get(lane.keys.reset, handler, payload=encode_reset_request(self.phase, seed),
                         attachment=self.identity.query_attachment(k), timeout=self.query_timeout)

    def _on_reply(self, lane: _Lane, token: int, reply: zenoh.Reply) -> list[EpisodeRecord]:
        if token != lane.resetting:
            return []
        if reply.ok is None:
            why = reply.err.payload.to_bytes().decode(errors="replace") if reply.err is not None else ""
            if why.startswith(OWNED):  # another client's evaluation runs there: never share its lanes
                raise ZenohLayerError(f"{self.endpoint} refused this client ({self.identity.zid}): {why}")
            return []
        try:
            response = decode_reset_response(reply.ok.payload.to_bytes())
        except MalformedMessageError as err:
            self.stats.dropped.add(lane.keys.reset, err)
            return []
        if not response.success:
            raise ZenohLayerError(f"{lane.keys.reset}: the simulator refused a reset to seed {lane.reset_seed}: "
                                  f"{response.message}")
        lane.resetting = None
        lane.seed, lane.episode_id = lane.reset_seed, int(response.episode_id)
        lane.assembler = EpisodeAssembler(self.config)
        lane.last_heard = self.heard = time.monotonic()
        early, lane.early = lane.early, []
        return [rec for kind, message in early for rec in self._assemble(lane, kind, message)]

    def _handle(self, event: tuple) -> list[EpisodeRecord]:
        kind, k, payload = event
        if kind == "token":
            self._on_token(payload)
            return []
        lane = self.lanes[k]
        if kind == "reply":
            return self._on_reply(lane, *payload)
        if kind == "reply_done":
            if payload == lane.resetting:  # the query ended unanswered (a restart under way): try again soon
                lane.resetting = None
                self.todo.appendleft(lane.reset_seed)
                lane.retry_at = time.monotonic() + 0.2
            return []
        key = lane.keys.state if kind == "state" else lane.keys.status
        data, attachment = payload
        try:
            if not self.check.accept(key, lane.names[kind], attachment):
                return []  # not the serve's: dropped and counted (``check``)
            message = decode_crowd_state(data) if kind == "state" else decode_episode_status(data)
        except (MalformedMessageError, MalformedPayloadError) as err:
            self.stats.dropped.add(key, err)
            return []
        self.heard = time.monotonic()
        if kind == "state" and lane.cmd is not None and lane.claimed:
            lane.pending.append(message)  # every copy is answered, whichever episode of ours it belongs to
        if lane.resetting is not None:
            lane.early.append((kind, message))
            return []
        return self._assemble(lane, kind, message)

    def _assemble(self, lane: _Lane, kind: str, message) -> list[EpisodeRecord]:
        if lane.seed is None or int(message.episode_id) != lane.episode_id or int(message.seed) != lane.seed:
            self.stats.stale_messages += 1
            return []
        lane.last_heard = time.monotonic()
        try:
            records = lane.assembler.add_state(message) if kind == "state" else lane.assembler.add_status(message)
        except EpisodeAssemblyError as err:
            self.stats.dropped.add(lane.keys.state if kind == "state" else lane.keys.status, err)
            return []
        if records:
            lane.seed = lane.episode_id = None
        return records

    def _on_token(self, sample: zenoh.Sample) -> None:
        """The graph learns the change; the far side's crowd/state publisher of a lane went away: that lane's
        episode is lost."""
        self.check.graph.on_sample(sample)
        if sample.kind != zenoh.SampleKind.DELETE:
            return
        token = dl.parse_token(str(sample.key_expr))
        if token is None or token.get("kind") != dl.EntityKind.PUBLISHER:
            return
        k = self.by_state_name.get(token.get("name", ""))
        if k is not None and self.lanes[k].seed is not None:
            self.lanes[k].last_heard = -float("inf")  # given up on the next check

    def _answer(self) -> None:
        """Placement b: the policy answers the oldest unanswered state of every lane, batched."""
        while True:
            batch = [(lane, lane.pending.popleft()) for lane in self.lanes if lane.pending]
            if not batch:
                return
            actions = np.asarray(self.policy.act(_stack([self._observation(s) for _, s in batch])), dtype=np.float64)
            twists = actions_to_twists(actions, self.config.kinematics, self.config.dt)
            for (lane, _), (lx, ly, az) in zip(batch, twists):
                lane.cmd.put(encode_twist(lx, ly, az))
                lane.sent += 1

    def _observation(self, state: CrowdStateData) -> CrowdObservation:
        obs = observation_from_state(state, self.config.dt)
        if getattr(self.policy, "privileged", False):
            obs.human_next_vel = human_next_velocities(self.config, state)
        return obs

    def _check_stalls(self, done: dict, seeds: Sequence[int]) -> None:
        now = time.monotonic()
        for lane in self.lanes:
            if lane.seed is not None and now - lane.last_heard > self.stall_timeout:
                seed = lane.seed
                self.stats.affected_seeds.append(seed)
                print(f"note: lane {lane.index} lost seed {seed} (nothing heard for {self.stall_timeout:g}s, or its "
                      "simulator went away); it runs again when the far side answers", flush=True)
                lane.seed = lane.episode_id = None
                lane.pending.clear()
                self.todo.appendleft(seed)
        if now - self.heard > self.give_up_after:
            unevaluated = [int(s) for s in seeds if int(s) not in done]
            raise ZenohEvaluationError(
                f"no answer from {self.endpoint} for {self.give_up_after:g}s; {len(unevaluated)} seeds not "
                f"evaluated: {seed_ranges(unevaluated)}", [done[int(s)] for s in seeds if int(s) in done], unevaluated)


def evaluate_zenoh(
    policy: str,
    config: SimConfig,
    seeds: Sequence[int],
    *,
    phase: str = "test",
    checkpoint: Path | str | None = None,
    connect: str | None = None,
    remote_policy: bool = False,
    lanes: int = 1,
    sim: str | None = None,
    dialect: dl.Dialect | str = dl.Dialect.RMW_ZENOH,
    domain_id: int = 0,
    zenoh_config: Path | None = None,
    startup_timeout: float = 60.0,
    stall_timeout: float = 10.0,
    give_up_after: float = 30.0,
    query_timeout: float = 5.0,
    progress: bool = False,
    log_dir: Path | None = None,
    on_episode: Callable[[int, EpisodeRecord], None] | None = None,
) -> tuple[list[EpisodeRecord], ZenohRunStats]:
    """Run one episode per seed through Zenoh; records in seed order and the run's figures.

    ``connect``: the serve's endpoint (``tcp/HOST:PORT``); None: the ``zenoh_config`` file's connect endpoints
    (a JSON5 client config with TLS and user/password), and without those it starts ``snce-nav serve`` here on
    a free loopback port (``sim``: its --sim, default by lane count) and stops it at the end. ``remote_policy``:
    placement b (this process runs ``policy``); else the serve started here runs it (placement a) — an
    attached serve must have been started with ``--policy`` for placement a, without it for b.
    """
    from snce_nav.zenoh.serve_process import ServeProcess

    seeds = [int(s) for s in seeds]
    if lanes < 1:
        raise ValueError(f"--lanes must be >= 1, got {lanes}")
    if len(set(seeds)) != len(seeds):
        raise ValueError("the zenoh backend runs each seed once: the seeds repeat")
    t_start = time.monotonic()
    server: ServeProcess | None = None
    session = client = None
    try:
        endpoint = connect
        if connect is None and file_endpoints(zenoh_config):  # the --zenoh-config file names the serve
            connect = ", ".join(file_endpoints(zenoh_config))
        elif connect is None:
            server = ServeProcess.start(config, lanes=lanes, sim=sim, phase=phase, dialect=dialect, domain_id=domain_id,
                                        policy=None if remote_policy else policy, checkpoint=checkpoint,
                                        log_dir=log_dir)
            connect = endpoint = server.endpoint
        alive = server.problem if server is not None else (lambda: None)
        # a serve started here may take a while (imports, kernels); one named by the user is there or not
        session = open_client(endpoint, startup_timeout if server is not None else min(startup_timeout, 10.0),
                              zenoh_config, alive)
        wait_until_serving(session, domain_id, startup_timeout, connect, alive)
        stats = ZenohRunStats(endpoint=connect, lanes=lanes, placement="b" if remote_policy else "a",
                              started_serve=server is not None)
        local = None
        if remote_policy:
            from snce_nav.policies.registry import make_policy

            local = make_policy(policy, checkpoint)
        client = _Client(session, config, lanes, local, endpoint=connect, phase=phase, dialect=dialect,
                         domain_id=domain_id, stall_timeout=stall_timeout, give_up_after=give_up_after,
                         query_timeout=query_timeout, stats=stats)
        stats.startup_s = time.monotonic() - t_start
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=len(seeds), unit="ep", desc=f"{policy} {phase} (zenoh)")
        t0 = time.monotonic()
        previous = _catch_sigterm()
        try:
            records = client.run(seeds, on_episode, bar)
        except ZenohEvaluationError as err:
            err.stats = stats
            raise
        except (ZenohLayerError, KeyboardInterrupt, _Interrupted) as err:
            why = str(err) if isinstance(err, ZenohLayerError) else \
                f"interrupted ({'SIGTERM' if isinstance(err, _Interrupted) else 'SIGINT'})"
            finished = [client.done[s] for s in seeds if s in client.done]
            raise ZenohEvaluationError(why, finished, [s for s in seeds if s not in client.done], stats) from None
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
            if bar is not None:
                bar.close()
        stats.wall_s = time.monotonic() - t0
        stats.env_steps = sum(r.steps for r in records)
        sent = [lane.sent for lane in client.lanes]
        client.close()  # no subscriber callbacks left while this thread waits for the figures
        client = None
        stats.far_side = far_side_figures(session, domain_id, query_timeout)
        stats.contaminated = contamination(stats, sent, str(session.zid()))
        if stats.contaminated:
            raise ZenohEvaluationError(f"the results may be contaminated: {'; '.join(stats.contaminated)}", records,
                                       [], stats)
        return records, stats
    finally:
        if client is not None:
            client.close()
        if session is not None:
            session.close()
        if server is not None:
            server.stop()


def _catch_sigterm():
    """SIGTERM raises ``_Interrupted`` in the main thread during the run (so the finished episodes are kept);
    the handler it replaced, or None off the main thread."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None

    def interrupted(*_):
        raise _Interrupted()

    return signal.signal(signal.SIGTERM, interrupted)


def contamination(stats: ZenohRunStats, sent: list[int], zid: str) -> list[str]:
    """Why the records may not be what the simulator ran for this client (empty: they are): samples that
    claimed the serve's gid out of its sequence, or a serve that credited this client with more commands on a
    lane than it sent (someone else's commands under this client's name stepped its episodes)."""
    reasons = []
    if stats.out_of_sequence.total:
        reasons.append(f"{stats.out_of_sequence.total} samples claimed the serve's gid out of its sequence "
                       f"({stats.out_of_sequence.last})")
    credited = stats.far_side.get("ownership", {}).get("clients", {}).get(zid, {}).get("commands", [])
    for k, (got, put) in enumerate(zip(credited, sent)):
        if got > put:
            reasons.append(f"the serve took {got} commands from this client on lane {k}, which sent {put}")
    return reasons
