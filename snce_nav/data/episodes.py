"""Episodes being assembled from their messages: one `PendingEpisode` per episode, and the assembler of a bag.

A bag's messages come in recording order, so `BagAssembler` takes them as they come: an episode is the run
of `/crowd/state` messages from step 0 to the `/episode/status` with a final outcome; `/cmd_vel` (and
`/expert/cmd_vel`) messages received after state t and before state t+1 are action t, exactly one per step.
A command after the final state is ignored. Live streams arrive out of order and are buffered by
``snce_nav.ros.episodes``, which keeps its episodes in the same `PendingEpisode`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from snce_nav.data import messages as m
from snce_nav.data.conventions import (
    TOPIC_CMD_VEL,
    TOPIC_CROWD_STATE,
    TOPIC_EPISODE_STATUS,
    TOPIC_EXPERT_CMD_VEL,
    Kinematics,
    outcome_from_status,
    twists_to_actions,
)
from snce_nav.data.errors import BagReadError
from snce_nav.sim.episode import EpisodeRecord, Outcome


@dataclass
class PendingEpisode:
    """An episode being assembled: its states by step, the commands of each step, its final status."""

    episode_id: int
    seed: int
    states: dict[int, Any] = field(default_factory=dict)
    status: Any = None
    twists: dict[int, list[float]] = field(default_factory=dict)  # step -> /cmd_vel row (linear x, y, angular z)
    labels: dict[int, list[float]] = field(default_factory=dict)  # step -> /expert/cmd_vel row

    def complete(self) -> bool:
        """Whether the final status and every state from step 0 to its last step are in."""
        if self.status is None or len(self.states) < int(self.status.steps) + 1:
            return False
        return all(t in self.states for t in range(int(self.status.steps) + 1))


def _twist_row(msg: Any) -> list[float]:
    twist = getattr(msg, "twist", msg)  # TwistStamped or Twist
    return [twist.linear.x, twist.linear.y, twist.angular.z]


class BagAssembler:
    """EpisodeRecords from a bag's messages in recording order (``on_*`` per message, `episodes` so far)."""

    def __init__(self, where: str, kinematics: Kinematics) -> None:
        self.where = where
        self.kinematics = kinematics
        self.status_type = m.typestore().types[m.EPISODE_STATUS]
        self.pending: PendingEpisode | None = None
        self.episodes: list[EpisodeRecord] = []

    def fail(self, topic: str, text: str) -> BagReadError:
        return BagReadError(f"{self.where}: topic {topic}: {text}")

    def on_state(self, msg: Any) -> None:
        cur = self.pending
        if msg.step == 0:
            if cur is not None:
                self.episodes.append(self.finish(cur))
            cur = self.pending = PendingEpisode(int(msg.episode_id), int(msg.seed))
        elif cur is None:
            return  # recording began mid-episode: skip to the next reset
        elif msg.episode_id != cur.episode_id or msg.step != len(cur.states):
            raise self.fail(
                TOPIC_CROWD_STATE,
                f"episode {cur.episode_id} (seed {cur.seed}) expected step {len(cur.states)}, "
                f"got episode {msg.episode_id} step {msg.step}",
            )
        if cur.states and len(msg.humans) != len(cur.states[0].humans):
            raise self.fail(TOPIC_CROWD_STATE, f"seed {cur.seed} step {msg.step}: field 'humans' changed length")
        cur.states[len(cur.states)] = msg

    def on_twist(self, topic: str, msg: Any) -> None:
        cur = self.pending
        if cur is None:
            return
        target = cur.twists if topic == TOPIC_CMD_VEL else cur.labels
        step = len(cur.states) - 1
        if step in target:
            raise self.fail(topic, f"seed {cur.seed}: two commands for step {step}")
        target[step] = _twist_row(msg)

    def on_status(self, msg: Any) -> None:
        try:
            outcome = outcome_from_status(msg.outcome, self.status_type)
        except ValueError as err:
            raise self.fail(TOPIC_EPISODE_STATUS, f"seed {msg.seed}: field 'outcome': {err}") from None
        if not outcome.final:
            return  # RUNNING: progress report, not an episode end
        cur = self.pending
        if cur is None or msg.episode_id != cur.episode_id or msg.seed != cur.seed:
            raise self.fail(TOPIC_EPISODE_STATUS, f"status of episode {msg.episode_id} (seed {msg.seed}) has no states")
        if msg.steps != len(cur.states) - 1:
            raise self.fail(
                TOPIC_EPISODE_STATUS,
                f"seed {cur.seed}: field 'steps' = {msg.steps} but {len(cur.states)} states were recorded",
            )
        cur.status = msg
        self.episodes.append(self.finish(cur))
        self.pending = None

    def finish(self, cur: PendingEpisode) -> EpisodeRecord:
        """The EpisodeRecord of `cur`: outcome RUNNING (return NaN) while it has no final status."""
        seq = [cur.states[t] for t in range(len(cur.states))]
        stamps = [int(s.header.stamp.sec) * 10**9 + int(s.header.stamp.nanosec) for s in seq]
        steps = len(seq) - 1
        missing = [t for t in range(steps) if t not in cur.twists]
        if missing:
            raise self.fail(TOPIC_CMD_VEL, f"seed {cur.seed}: no command for steps {missing[:5]}")
        dt_ns = (stamps[-1] - stamps[0]) / steps if steps else math.nan
        dt = dt_ns / 1e9
        twists = np.array([cur.twists[t] for t in range(steps)], dtype=np.float64).reshape(steps, 3)
        labels = None
        if cur.labels:
            absent = [t for t in range(steps) if t not in cur.labels]
            if absent:
                raise self.fail(TOPIC_EXPERT_CMD_VEL, f"seed {cur.seed}: no label for steps {absent[:5]}")
            rows = np.array([cur.labels[t] for t in range(steps)], dtype=np.float64).reshape(steps, 3)
            labels = twists_to_actions(rows, self.kinematics, dt)
        first = seq[0]
        n = len(first.humans)
        robot = np.array([[s.robot.position.x, s.robot.position.y, s.robot.velocity.x, s.robot.velocity.y,
                           s.robot.theta] for s in seq], dtype=np.float64)
        humans = np.array([[[h.position.x, h.position.y, h.velocity.x, h.velocity.y] for h in s.humans]
                           for s in seq], dtype=np.float64).reshape(steps + 1, n, 4)
        status = cur.status
        if status is None:
            outcome, phase, time, ret, min_sep = Outcome.RUNNING, "", steps * dt if steps else 0.0, math.nan, math.nan
        else:
            outcome, phase = outcome_from_status(status.outcome, self.status_type), str(status.phase)
            time, ret, min_sep = float(status.time), float(status.discounted_return), float(status.min_separation)
        return EpisodeRecord(
            seed=cur.seed,
            outcome=outcome,
            time=time,
            ret=ret,
            robot_path=robot[:, 0:2].copy(),
            human_paths=humans[..., 0:2].copy(),
            human_goals=np.array([[h.goal.x, h.goal.y] for h in first.humans], dtype=np.float64).reshape(n, 2),
            robot_goal=np.array([first.robot.goal.x, first.robot.goal.y]),
            robot_radius=float(first.robot.radius),
            human_radius=np.array([h.radius for h in first.humans], dtype=np.float64),
            dt=dt,
            v_pref=float(first.robot.v_pref),
            robot_vel=robot[:, 2:4].copy(),
            robot_theta=robot[:, 4].copy(),
            human_vel=humans[..., 2:4].copy(),
            actions=twists_to_actions(twists, self.kinematics, dt),
            labels=labels,
            phase=phase,
            min_separation=min_sep,
            episode_id=cur.episode_id,
            start_time_ns=stamps[0],
            extra={"human_v_pref": np.array([h.v_pref for h in first.humans], dtype=np.float64)},
        )


