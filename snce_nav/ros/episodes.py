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
from typing import Any

import numpy as np

from snce_nav.data.conventions import outcome_from_status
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


class EpisodeAssembler:
    """Collects states and statuses; ``add_*`` return the EpisodeRecords they complete (often none).

    Live messages arrive out of order, so several episodes (``PendingEpisode``, states by step) can be
    open at once; one is built as soon as its final status and all its states are in.

    ``keep`` bounds how many unfinished episodes are kept: an episode that is ``keep`` episode ids behind
    the newest and still incomplete lost messages (or began before the subscriber joined) and is dropped,
    counted in ``dropped`` with the reason in ``problems``.
    """

    def __init__(self, config: SimConfig, *, keep: int = 4) -> None:
        self.config = config
        self.keep = int(keep)
        self.pending: dict[int, PendingEpisode] = {}
        self.dropped = 0
        self.duplicates = 0
        self.problems: list[str] = []
        self.newest = -1

    # -------------------------------------------------------------------------------- input
    def add_state(self, state: CrowdStateData) -> list[EpisodeRecord]:
        ep = self._episode(int(state.episode_id), int(state.seed))
        if ep is None:
            return []
        step = int(state.step)
        if step in ep.states:
            self.duplicates += 1
            return []
        ep.states[step] = state
        return self._try_finish(ep)

    def add_status(self, status: StatusData | Any) -> list[EpisodeRecord]:
        """A StatusData, or an EpisodeStatus message (converted with ``StatusData.from_message``)."""
        if not isinstance(status, StatusData):
            try:
                status = StatusData.from_message(status)
            except ValueError as err:
                raise EpisodeAssemblyError(f"episode {status.episode_id} (seed {status.seed}): {err}") from None
        if not status.outcome.final:
            return []  # RUNNING: announces a new episode, nothing to finish
        ep = self._episode(int(status.episode_id), int(status.seed))
        if ep is None:
            return []
        ep.status = status
        return self._try_finish(ep)

    def flush(self) -> None:
        """Drop every unfinished episode (end of recording), counting them."""
        for ep in list(self.pending.values()):
            self._drop(ep, "unfinished when the stream ended")

    # -------------------------------------------------------------------------------- internals
    def _episode(self, episode_id: int, seed: int) -> PendingEpisode | None:
        ep = self.pending.get(episode_id)
        if ep is None:
            if episode_id <= self.newest - self.keep:
                return None  # a late message of an episode already given up
            ep = self.pending[episode_id] = PendingEpisode(episode_id, seed)
            self.newest = max(self.newest, episode_id)
            for old in [e for e in self.pending.values() if e.episode_id <= self.newest - self.keep]:
                self._drop(old, "incomplete (messages lost, or recording began mid-episode)")
        elif ep.seed != seed:
            raise EpisodeAssemblyError(f"episode {episode_id}: seed {seed} in one message, {ep.seed} in another")
        return ep

    def _drop(self, ep: PendingEpisode, why: str) -> None:
        self.pending.pop(ep.episode_id, None)
        self.dropped += 1
        have = sorted(ep.states)
        self.problems.append(f"episode {ep.episode_id} (seed {ep.seed}): {why}; had {len(have)} states"
                             + ("" if ep.status is None else f" of {int(ep.status.steps) + 1}"))

    def _try_finish(self, ep: PendingEpisode) -> list[EpisodeRecord]:
        if not ep.complete():
            return []
        del self.pending[ep.episode_id]
        return [self.build(ep.states, ep.status)]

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

