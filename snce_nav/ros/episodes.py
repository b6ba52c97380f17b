"""Rebuild EpisodeRecords from the live crowd-state and episode-status streams (recorder and ROS evaluation).

Messages of different topics can arrive out of order at a subscriber (a state can overtake the command
that caused it, a final status can overtake the final state), so nothing here relies on the order between
topics. Each step's action is the one the simulator executed, read off the next state (holonomic: the
robot's new velocity *is* the command, bit for bit; unicycle: see ``convert.executed_action``). Per-step
rewards and distances are recomputed with the simulator's own rules (``snce_nav.sim.rules``) and checked
against the episode status the simulator published, so a record equals the in-process one for the same
seed and actions.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Hashable, Sequence

import numpy as np

from snce_nav.data.conventions import outcome_from_status, twists_to_actions
from snce_nav.data.episodes import PendingEpisode
from snce_nav.ros.cdr import CrowdStateData
from snce_nav.ros.convert import episode_time, executed_action
from snce_nav.ros.errors import EpisodeAssemblyError
from snce_nav.sim import rules
from snce_nav.sim.config import Kinematics, SimConfig
from snce_nav.sim.episode import EpisodeRecord, Outcome
from snce_nav.sim.rules import discounted_return
RETURN_TOLERANCE = 1e-9


@dataclass
class StatusData:
    """The fields of snce_nav_msgs/msg/EpisodeStatus the assembler uses (any object with them works).

    ``outcome`` is an ``Outcome``; ``from_message`` converts a message's constant by name.
    """

    episode_id: int
    seed: int
    phase: str
    outcome: Outcome
    time: float
    discounted_return: float
    min_separation: float
    steps: int

    def __post_init__(self) -> None:
        self.outcome = Outcome.parse(self.outcome)

    @classmethod
    def from_message(cls, msg: Any) -> "StatusData":
        """The fields of an EpisodeStatus message (rclpy's or rosbags'), its outcome constant converted by name."""
        return cls(episode_id=int(msg.episode_id), seed=int(msg.seed), phase=str(msg.phase),
                   outcome=outcome_from_status(msg.outcome, type(msg)), time=float(msg.time),
                   discounted_return=float(msg.discounted_return), min_separation=float(msg.min_separation),
                   steps=int(msg.steps))


# rmw implementations on DDS, whose gids begin with the participant's 12-byte GUID prefix
DDS_RMW_PREFIXES = ("rmw_fastrtps", "rmw_cyclonedds", "rmw_connextdds", "rmw_gurumdds")


def publisher_session(info: Any) -> Hashable:
    """The simulator session of a received message (rclpy's MessageInfo): the publisher's DDS participant.

    On DDS that is the gid's first 12 bytes (the GUID prefix): one per process and new when it restarts,
    shared by all the publishers of the process (crowd/state and episode/status alike). With another rmw
    it is the whole gid (one publisher). None without message info (then all messages are one session).
    """
    gid = (info or {}).get("publisher_gid") if isinstance(info, dict) else None
    if not gid or not gid.get("data"):
        return None
    data = bytes(gid["data"])
    return data[:12] if str(gid.get("implementation_identifier", "")).startswith(DDS_RMW_PREFIXES) else data


Key = tuple[Hashable, int]  # (simulator session, episode id)
DISCARD_REASONS = {
    "duplicate": "a second copy of a state already in",
    "late": "arrived after its episode had been given up as incomplete",
    "after_written": "arrived after its episode was complete",
    "incomplete": "belonged to an episode given up as incomplete (messages lost, or it began before the "
                  "subscriber joined, or its simulator stopped)",
    "rejected": "belonged to an episode that contradicts the simulator's rules or settings (the error says how)",
}


class EpisodeAssembler:
    """Collects states and statuses; ``add_*`` return the EpisodeRecords they complete (often none).

    Live messages arrive out of order, so several episodes (``PendingEpisode``, states by step) can be
    open at once; one is built as soon as its final status and all its states are in.

    Episodes are keyed by (``session``, episode id): a simulator that restarts counts its episodes from 0
    again, so the caller passes each message's simulator session (any hashable, e.g. the publishing
    participant; None when there is only ever one simulator) and episodes of different sessions never mix.

    ``keep`` bounds how many unfinished episodes are kept: an episode that is ``keep`` episode ids behind
    the newest of its session, or that got no message while ``keep`` episodes of other sessions began (its
    simulator stopped), is still incomplete: it lost messages (or began before the subscriber joined) and
    is dropped, counted in ``dropped`` with the reason in ``problems``. No message is ever discarded
    without being counted: ``discarded`` holds the count per reason (``DISCARD_REASONS``) and
    ``discarded_by_topic`` the same messages per kind ("state", "status").
    """

    def __init__(self, config: SimConfig, *, keep: int = 4) -> None:
        self.config = config
        self.keep = int(keep)
        self.pending: dict[Key, PendingEpisode] = {}
        self.dropped = 0
        self.problems: list[str] = []
        self.discarded = {reason: 0 for reason in DISCARD_REASONS}
        self.discarded_by_topic = {"state": 0, "status": 0}
        self.sessions: dict[Hashable, int] = {}  # session -> its number, in order of appearance
        self.newest: dict[Hashable, int] = {}  # session -> its newest episode id
        self.written: dict[Hashable, set[int]] = {}  # session -> ids of its recent complete episodes
        self._opened = 0  # episodes begun so far (all sessions)
        self._touched: dict[Key, int] = {}  # key -> self._opened when its last message came

    @property
    def duplicates(self) -> int:
        return self.discarded["duplicate"]

    # -------------------------------------------------------------------------------- input
    def add_state(self, state: CrowdStateData, session: Hashable = None) -> list[EpisodeRecord]:
        ep = self._episode(session, int(state.episode_id), int(state.seed), "state")
        if ep is None:
            return []
        step = int(state.step)
        if step in ep.states:
            self._discard("duplicate", "state")
            return []
        ep.states[step] = state
        return self._try_finish(session, ep)

    def add_status(self, status: StatusData | Any, session: Hashable = None) -> list[EpisodeRecord]:
        """A StatusData, or an EpisodeStatus message (converted with ``StatusData.from_message``)."""
        if not isinstance(status, StatusData):
            try:
                status = StatusData.from_message(status)
            except ValueError as err:
                self._discard("rejected", "status")
                raise EpisodeAssemblyError(f"episode {status.episode_id} (seed {status.seed}): {err}") from None
        if not status.outcome.final:
            return []  # RUNNING: announces a new episode, nothing to finish
        ep = self._episode(session, int(status.episode_id), int(status.seed), "status")
        if ep is None:
            return []
        if ep.status is not None:
            self._discard("duplicate", "status")
            return []
        ep.status = status
        return self._try_finish(session, ep)

    def flush(self) -> None:
        """Drop every unfinished episode (end of recording), counting them."""
        for key, ep in list(self.pending.items()):
            self._drop(key, ep, "unfinished when the stream ended")

    def describe(self, session: Hashable, episode_id: int, seed: int) -> str:
        """'episode 3 (seed 1003)', with the simulator session's number once a second session appeared."""
        where = f"episode {episode_id} (seed {seed})"
        number = self.sessions.get(session, 0)
        return where + (f" of simulator session {number}" if len(self.sessions) > 1 else "")

    # -------------------------------------------------------------------------------- internals
    def _discard(self, reason: str, kind: str, count: int = 1) -> None:
        self.discarded[reason] += count
        self.discarded_by_topic[kind] += count

    def _episode(self, session: Hashable, episode_id: int, seed: int, kind: str) -> PendingEpisode | None:
        key = (session, episode_id)
        self.sessions.setdefault(session, len(self.sessions))
        ep = self.pending.get(key)
        if ep is None:
            newest = self.newest.get(session, -1)
            if episode_id in self.written.get(session, ()):
                self._discard("after_written", kind)
                return None
            if episode_id <= newest - self.keep:
                self._discard("late", kind)  # a late message of an episode already given up
                return None
            ep = self.pending[key] = PendingEpisode(episode_id, seed)
            self._opened += 1
            self.newest[session] = newest = max(newest, episode_id)
            for old_key, old in list(self.pending.items()):
                if old_key[0] == session and old.episode_id <= newest - self.keep:
                    self._drop(old_key, old, "incomplete (messages lost, or recording began mid-episode)")
                elif old_key[0] != session and self._opened - self._touched.get(old_key, 0) > self.keep:
                    self._drop(old_key, old, f"incomplete: no message for it while {self.keep} episodes of "
                                             "another simulator session began (its simulator stopped?)")
        elif ep.seed != seed:
            self._discard("rejected", kind)
            raise EpisodeAssemblyError(f"{self.describe(session, episode_id, ep.seed)}: seed {seed} in one "
                                       f"message, {ep.seed} in another")
        self._touched[key] = self._opened
        return ep

    def _drop(self, key: Key, ep: PendingEpisode, why: str) -> None:
        self.pending.pop(key, None)
        self._touched.pop(key, None)
        self.dropped += 1
        self._discard("incomplete", "state", len(ep.states))
        if ep.status is not None:
            self._discard("incomplete", "status")
        have = sorted(ep.states)
        self.problems.append(f"{self.describe(key[0], ep.episode_id, ep.seed)}: {why}; had {len(have)} states"
                             + ("" if ep.status is None else f" of {int(ep.status.steps) + 1}"))
        del self.problems[:-100]  # the most recent reasons; the counts above are complete

    def _try_finish(self, session: Hashable, ep: PendingEpisode) -> list[EpisodeRecord]:
        if not ep.complete():
            return []
        key = (session, ep.episode_id)
        del self.pending[key]
        self._touched.pop(key, None)
        written = self.written.setdefault(session, set())
        written.add(ep.episode_id)
        newest = self.newest.get(session, ep.episode_id)
        for old in [i for i in written if i <= newest - 2 * self.keep]:  # those are "late" from now on
            written.discard(old)
        try:
            return [self.build(ep.states, ep.status)]
        except EpisodeAssemblyError:
            self._discard("rejected", "state", len(ep.states))
            self._discard("rejected", "status")
            raise

    def build(self, states: dict[int, CrowdStateData], status: Any) -> EpisodeRecord:
        """The EpisodeRecord of states 0..T and the final status."""
        c = self.config
        T = int(status.steps)
        where = f"episode {status.episode_id} (seed {status.seed})"
        aborted = status.outcome is Outcome.ABORTED  # the graph gave up: the simulator never ended it
        if T < (0 if aborted else 1):
            raise EpisodeAssemblyError(f"{where}: final status after {T} steps")
        seq = [states[t] for t in range(T + 1)]
        n = len(seq[0].humans)
        if any(len(s.humans) != n for s in seq):
            raise EpisodeAssemblyError(f"{where}: field 'humans' changed length during the episode")
        holonomic = c.kinematics is Kinematics.HOLONOMIC
        robot_pos = np.stack([s.robot_pos for s in seq])  # (T+1, 2)
        robot_vel = np.stack([s.robot_vel for s in seq])
        robot_theta = np.array([s.robot_theta for s in seq])
        human_pos = np.stack([s.human_pos for s in seq]).reshape(T + 1, n, 2)
        human_vel = np.stack([s.human_vel for s in seq]).reshape(T + 1, n, 2)
        first = seq[0]
        actions = np.stack([executed_action(seq[t], seq[t + 1], holonomic) for t in range(T)]) if T \
            else np.zeros((0, 2))  # (T, 2)
        radius = first.robot_radius
        time = np.array([episode_time(t, c.dt) for t in range(T)])
        if T:
            reward, outcome, d_min = rules.step_outcome(
                c, time, robot_pos[:-1], np.broadcast_to(first.robot_goal, (T, 2)), robot_theta[:-1],
                np.full(T, radius), actions, human_pos[:-1], human_vel[:-1],
                np.broadcast_to(first.human_radius, (T, n)))
        else:
            reward, outcome, d_min = (), (), ()
        reward, outcome, d_min = np.asarray(reward, float), np.asarray(outcome, int), np.asarray(d_min, float)
        final = status.outcome
        expected_last = Outcome.RUNNING if aborted else final
        if (T and int(outcome[-1]) != expected_last) or np.any(outcome[:-1] != Outcome.RUNNING):
            ended = np.flatnonzero(outcome != Outcome.RUNNING).tolist()
            raise EpisodeAssemblyError(
                f"{where}: the simulator reported {final.label} after {T} steps, the "
                f"recorded states end the episode at step(s) {ended[:5]} (config differs from the simulator's?)")
        ret = discounted_return(reward, c.gamma, c.dt, first.robot_v_pref)
        if not math.isclose(ret, float(status.discounted_return), rel_tol=0, abs_tol=RETURN_TOLERANCE):
            raise EpisodeAssemblyError(f"{where}: return {ret!r} from the states, {status.discounted_return!r} "
                                       "reported by the simulator (config differs from the simulator's?)")
        return EpisodeRecord(
            seed=int(status.seed), outcome=final, time=float(status.time), ret=ret, rewards=reward,
            d_min=d_min, robot_path=robot_pos, human_paths=human_pos, human_goals=first.human_goal.copy(), robot_goal=first.robot_goal.copy(), robot_radius=radius,
            human_radius=first.human_radius.copy(), dt=c.dt, v_pref=first.robot_v_pref, robot_vel=robot_vel,
            robot_theta=robot_theta, human_vel=human_vel, actions=actions, labels=None, phase=str(status.phase),
            episode_id=int(status.episode_id), extra={"human_v_pref": first.human_v_pref.copy()})



class ExpertLabels:
    """The clean commands of a noisy policy (expert/cmd_vel, TwistStamped): rows (linear.x, linear.y,
    angular.z) by the stamp of the state each answers, until the episode of those states takes them.

    Commands and states come on different topics, so an episode can be complete before its last label is
    in: ``state(stamps)`` says whether an episode whose states carry ``stamps`` has all its labels
    ("ready"), can have no more ("short": a label for a later state came, and one publisher's messages
    arrive in order, or it waited ``wait`` seconds), or may still get them ("waiting"). At most ``keep``
    rows are kept (the oldest go first), so a label no episode takes cannot pile up.
    """

    def __init__(self, wait: float = 2.0, keep: int = 100_000) -> None:
        self.wait, self.keep = float(wait), int(keep)
        self.rows: dict[int, list[float]] = {}
        self.newest: int | None = None
        self.received = 0

    def add(self, stamp_ns: int, twist: Sequence[float]) -> None:
        """One expert/cmd_vel message: its stamp and its (6,) Twist fields."""
        self.received += 1
        self.rows.pop(int(stamp_ns), None)
        self.rows[int(stamp_ns)] = [float(twist[0]), float(twist[1]), float(twist[5])]
        self.newest = int(stamp_ns) if self.newest is None else max(self.newest, int(stamp_ns))
        while len(self.rows) > self.keep:
            del self.rows[next(iter(self.rows))]

    def state(self, stamps: Sequence[int], waited: float) -> str:
        if all(int(s) in self.rows for s in stamps):
            return "ready"
        if (self.newest is not None and stamps and self.newest > int(stamps[-1])) or waited >= self.wait:
            return "short"
        return "waiting"

    def take(self, stamps: Sequence[int], kinematics: Kinematics, dt: float) -> np.ndarray | None:
        """The (T, 2) actions labelling the states stamped ``stamps`` (removed), or None when one is missing."""
        rows = [self.rows.pop(int(s), None) for s in stamps]
        if any(r is None for r in rows):
            return None
        return twists_to_actions(np.array(rows, dtype=np.float64).reshape(len(rows), 3), kinematics, dt)
