"""Batch-first CrowdSim: B episodes of a robot crossing ORCA-driven humans, stepped together.

Semantics follow CrowdNav's CrowdSim (docs/simulator.md states them): same scenarios for the same seed,
same step order, swept-segment collision check, goal check, termination order and reward.
Finished episodes stay frozen (masked) until they are reset.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from snce_nav.sim import rules, step_kernels
from snce_nav.sim.config import Kinematics, SimConfig
from snce_nav.sim.episode import Outcome
from snce_nav.sim.errors import ActionError, SimError
from snce_nav.sim.orca import OrcaParams, crowd_orca_velocities
from snce_nav.sim.scenarios import start_arrays


@dataclass
class CrowdObservation:
    """What a policy sees at one step, for B episodes with N humans (copies, safe to keep).

    ``human_next_vel`` is privileged: the velocities the humans will take in the coming step
    (exact, because they depend only on the current state). CrowdNav's SARL uses it through
    ``env.onestep_lookahead``; deployable policies must not.
    """

    robot_pos: np.ndarray  # (B, 2) world frame, m
    robot_vel: np.ndarray  # (B, 2) m/s
    robot_theta: np.ndarray  # (B,) rad
    robot_goal: np.ndarray  # (B, 2)
    robot_radius: np.ndarray  # (B,)
    robot_v_pref: np.ndarray  # (B,)
    human_pos: np.ndarray  # (B, N, 2)
    human_vel: np.ndarray  # (B, N, 2)
    human_radius: np.ndarray  # (B, N)
    human_mask: np.ndarray  # (B, N) bool: human present
    time: np.ndarray  # (B,) s, before the coming step
    active: np.ndarray  # (B,) bool: episode still running
    human_next_vel: np.ndarray | None = None  # (B, N, 2) privileged

    @property
    def batch_size(self) -> int:
        return int(self.robot_pos.shape[0])

    def select(self, idx: np.ndarray) -> "CrowdObservation":
        """The observation of a subset of episodes."""
        return CrowdObservation(**{k: (None if v is None else v[idx]) for k, v in self.__dict__.items()})


@dataclass
class StepInfo:
    """Result of one batched step. Episodes that were already done get reward 0 and keep their outcome."""

    reward: np.ndarray  # (B,)
    done: np.ndarray  # (B,) bool, after this step
    outcome: np.ndarray  # (B,) int: Outcome codes
    d_min: np.ndarray  # (B,) closest body distance during the step (inf when not stepped)
    stepped: np.ndarray  # (B,) bool: the episode was running before this step


def human_velocities(
    config: SimConfig,
    human_pos: np.ndarray,
    human_vel: np.ndarray,
    human_goal: np.ndarray,
    human_radius: np.ndarray,
    human_v_pref: np.ndarray,
    human_mask: np.ndarray,
    robot_pos: np.ndarray,
    robot_vel: np.ndarray,
    robot_goal: np.ndarray,
    robot_radius: np.ndarray,
    robot_v_pref: np.ndarray,
    params: OrcaParams | None = None,
) -> np.ndarray:
    """Every human's ORCA velocity for the coming step, from the current state of E episodes.

    Each present human solves its own problem against the other present humans, in index order, plus
    the robot (last) when ``config.robot_visible``. human_*: (E, N, 2) or (E, N); robot_*: (E, 2) or (E,).
    Returns (E, N, 2). This is step 1 of CrowdSim.step; anything that must predict the humans exactly
    (the ROS policy node serving a privileged policy) calls it too.
    """
    E, N = np.shape(human_radius)
    if params is None:
        params = OrcaParams(config.orca_neighbor_dist, config.orca_max_neighbors, config.orca_time_horizon,
                            config.orca_time_horizon_obst, config.dt)
    pos, vel, goal, radius, valid, vmax = human_pos, human_vel, human_goal, human_radius, human_mask, human_v_pref
    solve = valid
    if config.robot_visible:  # the robot is one more agent, last in the humans' observation
        pos = np.concatenate([pos, robot_pos[:, None]], axis=1)
        vel = np.concatenate([vel, robot_vel[:, None]], axis=1)
        goal = np.concatenate([goal, robot_goal[:, None]], axis=1)
        radius = np.concatenate([radius, robot_radius[:, None]], axis=1)
        valid = np.concatenate([valid, np.ones((E, 1), dtype=bool)], axis=1)
        solve = np.concatenate([solve, np.zeros((E, 1), dtype=bool)], axis=1)
        vmax = np.concatenate([vmax, robot_v_pref[:, None]], axis=1)
    safety = np.full(radius.shape, config.human_safety_space)
    return crowd_orca_velocities(pos, vel, goal, radius, valid, solve, vmax, safety, params)[:, :N]


class CrowdSim:
    """B CrowdSim episodes at once. ``reset(seeds)`` starts them; ``step(actions)`` advances them.

    ``compiled``: a holonomic robot's step runs as one compiled call (step_kernels: the same episodes to the bit);
    False, or a unicycle robot, or no compiled kernels: the numpy step below."""

    def __init__(self, config: SimConfig | None = None, compiled: bool = True) -> None:
        self.config = config or SimConfig()
        c = self.config
        self.orca_params = OrcaParams(c.orca_neighbor_dist, c.orca_max_neighbors, c.orca_time_horizon,
                                      c.orca_time_horizon_obst, c.dt)
        self.holonomic = c.kinematics is Kinematics.HOLONOMIC
        self.compiled = bool(compiled) and self.holonomic and step_kernels.compiled()
        self.batch_size = 0

    # ------------------------------------------------------------------ reset
    def reset(self, seeds: Sequence[int]) -> CrowdObservation:
        """Start len(seeds) episodes, each generated from its case seed."""
        seeds = np.asarray(seeds, dtype=np.int64).reshape(-1)
        B, N = len(seeds), self.config.human_num
        self.batch_size = B
        self.seeds = seeds.copy()
        self.robot_pos = np.zeros((B, 2))
        self.robot_vel = np.zeros((B, 2))
        self.robot_theta = np.zeros(B)
        self.robot_goal = np.zeros((B, 2))
        self.robot_radius = np.full(B, float(self.config.robot_radius))
        self.robot_v_pref = np.full(B, float(self.config.robot_v_pref))
        self.human_pos = np.zeros((B, N, 2))
        self.human_vel = np.zeros((B, N, 2))
        self.human_goal = np.zeros((B, N, 2))
        self.human_radius = np.zeros((B, N))
        self.human_v_pref = np.zeros((B, N))
        self.human_mask = np.ones((B, N), dtype=bool)
        self.human_starts = np.zeros((B, N, 2))
        self.time = np.zeros(B)
        self.steps = np.zeros(B, dtype=np.int64)
        self.done = np.zeros(B, dtype=bool)
        self.outcome = np.zeros(B, dtype=np.int64)
        self.human_next_vel = np.zeros((B, N, 2))
        self.reset_episodes(np.arange(B), seeds)
        return self.observe()

    def reset_episodes(self, idx: Sequence[int] | np.ndarray, seeds: Sequence[int] | np.ndarray) -> None:
        """Restart the episodes at batch indices ``idx`` with new case seeds (auto-reset for training)."""
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        seeds = np.asarray(seeds, dtype=np.int64).reshape(-1)
        if len(idx) != len(seeds):
            raise ValueError(f"reset_episodes: {len(idx)} indices but {len(seeds)} seeds")
        (robot_pos, robot_goal, _, _, human_pos, human_goal, human_radius, human_v_pref, _), theta = start_arrays(
            self.config, seeds)  # generate_scenario's cases, placed together
        self.seeds[idx] = seeds
        self.robot_pos[idx] = robot_pos
        self.robot_goal[idx] = robot_goal
        self.robot_theta[idx] = theta
        self.human_pos[idx] = human_pos
        self.human_starts[idx] = human_pos
        self.human_goal[idx] = human_goal
        self.human_radius[idx] = human_radius
        self.human_v_pref[idx] = human_v_pref
        self.robot_vel[idx] = 0.0
        self.human_vel[idx] = 0.0
        self.time[idx] = 0.0
        self.steps[idx] = 0
        self.done[idx] = False
        self.outcome[idx] = Outcome.RUNNING
        self._update_human_next_vel(idx)

    # ------------------------------------------------------------------ humans
    def _update_human_next_vel(self, idx: np.ndarray) -> None:
        """Humans' ORCA velocities for the coming step (simultaneous update from the current state)."""
        if len(idx) == 0 or self.config.human_num == 0:
            return
        if len(idx) == self.batch_size:
            idx = slice(None)
        new = human_velocities(self.config, self.human_pos[idx], self.human_vel[idx], self.human_goal[idx],
                               self.human_radius[idx], self.human_v_pref[idx], self.human_mask[idx],
                               self.robot_pos[idx], self.robot_vel[idx], self.robot_goal[idx],
                               self.robot_radius[idx], self.robot_v_pref[idx], self.orca_params)
        if not np.isfinite(new).all():
            self._orca_error(np.arange(self.batch_size)[idx][~np.isfinite(new).all(axis=(1, 2))])
        self.human_next_vel[idx] = new

    def _orca_error(self, bad: np.ndarray):
        raise SimError(f"ORCA gave a non-finite human velocity in episode(s) at batch index {bad.tolist()[:10]} "
                       f"(seeds {self.seeds[bad].tolist()[:10]})")

    # ------------------------------------------------------------------ step
    def step(self, actions: np.ndarray) -> tuple[CrowdObservation, StepInfo]:
        """Advance every running episode by one dt with its action.

        actions: (B, 2). Holonomic: world-frame (vx, vy). Unicycle: (v, rotation).
        Actions of finished episodes are ignored (they may be NaN).
        """
        c = self.config
        B = self.batch_size
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (B, 2):
            raise ActionError(f"actions must have shape ({B}, 2), got {actions.shape}")
        run = ~self.done
        if self.compiled:
            reward, d_min = np.empty(B), np.empty(B)
            if self._compiled_step(actions, reward, d_min, None):
                return self.observe(), StepInfo(reward=reward, done=self.done.copy(), outcome=self.outcome.copy(),
                                                d_min=d_min, stepped=run)
            # a non-finite action or state: nothing changed; the numpy step below raises the error
        bad = run & ~np.isfinite(actions).all(axis=1)
        if bad.any():
            where = np.flatnonzero(bad)
            raise ActionError(
                f"non-finite action for episode(s) at batch index {where.tolist()[:10]} "
                f"(seeds {self.seeds[where].tolist()[:10]}): {actions[where[0]].tolist()}")
        # a slice (a view, no copies) when every episode runs, else the running indices
        idx = slice(None) if run.all() else np.flatnonzero(run)
        self._check_state(run)
        reward = np.zeros(B)
        d_min = np.full(B, np.inf)
        stepped = run.copy()
        if run.any():
            a = actions[idx]
            r, outcome, dm = rules.step_outcome(
                c, self.time[idx], self.robot_pos[idx], self.robot_goal[idx], self.robot_theta[idx],
                self.robot_radius[idx], a, self.human_pos[idx], self.human_vel[idx], self.human_radius[idx],
                self.human_mask[idx])
            reward[idx] = r
            d_min[idx] = dm
            # update: robot with its action, humans with their ORCA velocities, then the clock
            # position from the unwrapped heading theta + r, velocity from the wrapped one (Agent.step)
            vel = rules.robot_velocity(a, self.robot_theta[idx], self.holonomic)
            self.robot_pos[idx] = self.robot_pos[idx] + vel * c.dt
            if self.holonomic:
                self.robot_vel[idx] = vel
            else:
                th = (self.robot_theta[idx] + a[:, 1]) % (2 * np.pi)
                self.robot_theta[idx] = th
                self.robot_vel[idx] = np.stack([a[:, 0] * np.cos(th), a[:, 0] * np.sin(th)], axis=1)
            nv = self.human_next_vel[idx]
            self.human_pos[idx] = self.human_pos[idx] + nv * c.dt
            self.human_vel[idx] = nv
            self.time[idx] += c.dt
            self.steps[idx] += 1
            self.outcome[idx] = outcome
            self.done[idx] = outcome != Outcome.RUNNING
            self._update_human_next_vel(np.flatnonzero(~self.done))
        info = StepInfo(reward=reward, done=self.done.copy(), outcome=self.outcome.copy(), d_min=d_min,
                        stepped=stepped)
        return self.observe(), info

    def _compiled_step(self, actions: np.ndarray, reward: np.ndarray, d_min: np.ndarray, flat) -> bool:
        """The compiled step (step_kernels.sim_step); False, having changed nothing, where the numpy step must
        raise an error."""
        bad = np.empty(self.batch_size, dtype=bool)
        try:
            status = step_kernels.sim_step(self, np.ascontiguousarray(actions), reward, d_min, bad, flat)
        except TypeError:  # a state array replaced from outside by one of another type: the numpy step
            return False
        if status == step_kernels.BAD_ORCA:
            self._orca_error(np.flatnonzero(bad))
        return status == step_kernels.OK

    def step_arrays(self, actions: np.ndarray, reward: np.ndarray, d_min: np.ndarray, flat: np.ndarray) -> None:
        """``step`` without building its observation and info: reward and d_min (B,) and every episode's flat
        observation after the step (B, 9 + 5 N; gym_env.flatten_observation's layout) are written into the
        given float64 arrays; done, outcome and the state are the simulator's own. The gymnasium environments'
        step; the same episodes as ``step``, and the same errors."""
        actions = np.asarray(actions, dtype=np.float64)
        if self.compiled and actions.shape == (self.batch_size, 2) and self._compiled_step(actions, reward, d_min,
                                                                                            flat):
            return
        _, info = self.step(actions)
        reward[:], d_min[:] = info.reward, info.d_min
        flat[:] = self.flat_observations(np.arange(self.batch_size))

    def flat_observations(self, idx: np.ndarray) -> np.ndarray:
        """(len(idx), 9 + 5 N): the episodes' observations as gym_env.flatten_observation lays them out (the
        robot [px, py, vx, vy, r, gx, gy, v_pref, theta], then each human [px, py, vx, vy, r])."""
        robot = np.concatenate([self.robot_pos[idx], self.robot_vel[idx], self.robot_radius[idx, None],
                                self.robot_goal[idx], self.robot_v_pref[idx, None], self.robot_theta[idx, None]],
                               axis=1)
        humans = np.concatenate([self.human_pos[idx], self.human_vel[idx], self.human_radius[idx][..., None]], axis=2)
        return np.concatenate([robot, humans.reshape(len(robot), -1)], axis=1)

    def _check_state(self, run: np.ndarray) -> None:
        """A non-finite state (set from outside, or a broken solver) is an error, never propagated."""
        ok = (np.isfinite(self.robot_pos).all(axis=1) & np.isfinite(self.robot_vel).all(axis=1)
              & np.isfinite(self.human_pos).all(axis=(1, 2)) & np.isfinite(self.human_vel).all(axis=(1, 2))
              & np.isfinite(self.human_next_vel).all(axis=(1, 2)))
        bad = np.flatnonzero(run & ~ok)
        if len(bad):
            raise SimError(f"non-finite simulator state in episode(s) at batch index {bad.tolist()[:10]} "
                           f"(seeds {self.seeds[bad].tolist()[:10]})")

    # ------------------------------------------------------------------ observe
    def observe(self) -> CrowdObservation:
        return CrowdObservation(
            robot_pos=self.robot_pos.copy(), robot_vel=self.robot_vel.copy(), robot_theta=self.robot_theta.copy(),
            robot_goal=self.robot_goal.copy(), robot_radius=self.robot_radius.copy(),
            robot_v_pref=self.robot_v_pref.copy(), human_pos=self.human_pos.copy(),
            human_vel=self.human_vel.copy(), human_radius=self.human_radius.copy(),
            human_mask=self.human_mask.copy(), time=self.time.copy(), active=~self.done,
            human_next_vel=self.human_next_vel.copy())
