"""Scenario generation, draw for draw as CrowdNav's CrowdSim.generate_*_human.

CrowdNav seeds numpy's global legacy generator with the case seed and then draws. A legacy
``RandomState(seed)`` yields the same stream without touching global state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from snce_nav.sim.config import Scenario, SimConfig
from snce_nav.sim.errors import ScenarioError

# Draws allowed for one human's start (or goal) before the case is refused with ScenarioError. CrowdNav's
# generator redraws forever, so a crowd that does not fit its circle hangs it. Measured with
# benchmarks/placement_draws.py (300 seeds each): on the radius-4 circle the most draws one human needed were
# 10 at 5 humans (the default), 59 at 10 and 485 at 15, all far below the bound, so those cases are unchanged;
# at 20 humans 1 case in 300 needs more and is refused, at 25 most are (about 6 s per refused case).
MAX_PLACEMENT_DRAWS = 1_000_000


@dataclass
class EpisodeInit:
    """Initial condition of one episode. Shapes: (N, 2) for positions, (N,) for attributes."""

    seed: int
    robot_start: np.ndarray  # (2,)
    robot_goal: np.ndarray  # (2,)
    robot_theta: float
    human_start: np.ndarray  # (N, 2)
    human_goal: np.ndarray  # (N, 2)
    human_radius: np.ndarray  # (N,)
    human_v_pref: np.ndarray  # (N,)


def _norm(x: float, y: float) -> float:
    return math.sqrt(x * x + y * y)


class _UniformStream:
    """The case's stream of U[0, 1) draws, read in blocks (same values as one call at a time), as Python floats."""

    def __init__(self, seed: int, rs: np.random.RandomState, block: int = 64) -> None:
        rs.seed(int(seed))  # re-seeding one generator is ~100x cheaper than constructing one
        self._rs, self._block = rs, block
        self._buf = rs.random_sample(block).tolist()
        self._i = 0

    def take(self, n: int) -> list[float]:
        if self._i + n > len(self._buf):
            self._buf = self._buf[self._i:] + self._rs.random_sample(self._block + n).tolist()
            self._i = 0
        out = self._buf[self._i:self._i + n]
        self._i += n
        return out


_RS = np.random.RandomState()


def placement_draws(config: SimConfig, seed: int, human: int):
    """The draw counter of one placement loop: yields until the loop breaks, raises past the bound."""
    yield from range(MAX_PLACEMENT_DRAWS)
    size = (f"circle_radius={config.circle_radius}" if config.scenario is Scenario.CIRCLE_CROSSING
            else f"square_width={config.square_width}")
    raise ScenarioError(f"cannot place human {human + 1} of human_num={config.human_num} in scenario "
                        f"{config.scenario.value} ({size}, case seed {seed}) after {MAX_PLACEMENT_DRAWS} draws: "
                        "the crowd does not fit; use fewer humans or a larger circle/square")


def generate_scenario(config: SimConfig, seed: int) -> EpisodeInit:
    """Robot at (0, -R) heading pi/2 towards (0, R); humans placed as the reference places them."""
    stream = _UniformStream(seed, _RS)
    R = config.circle_radius
    # placed agents: (px, py, gx, gy, radius); the robot first
    placed: list[tuple[float, float, float, float, float]] = [(0.0, -R, 0.0, R, config.robot_radius)]
    starts, goals, radii, v_prefs = [], [], [], []
    for _ in range(config.human_num):
        radius, v_pref = config.human_radius, config.human_v_pref
        if config.randomize_attributes:  # Agent.sample_random_attributes: uniform = low + (high-low)*U
            v_pref = 0.5 + (1.5 - 0.5) * float(stream.take(1)[0])
            radius = 0.3 + (0.5 - 0.3) * float(stream.take(1)[0])
        if config.scenario is Scenario.CIRCLE_CROSSING:
            for _draw in placement_draws(config, seed, len(starts)):
                u = stream.take(3)
                angle = float(u[0]) * np.pi * 2
                px_noise = (float(u[1]) - 0.5) * v_pref
                py_noise = (float(u[2]) - 0.5) * v_pref
                px = float(R * np.cos(angle) + px_noise)
                py = float(R * np.sin(angle) + py_noise)
                collide = False
                for apx, apy, agx, agy, ar in placed:
                    min_dist = radius + ar + config.discomfort_dist
                    dx, dy, ex, ey = px - apx, py - apy, px - agx, py - agy  # _norm, inlined
                    if math.sqrt(dx * dx + dy * dy) < min_dist or math.sqrt(ex * ex + ey * ey) < min_dist:
                        collide = True
                        break
                if not collide:
                    break
            gx, gy = -px, -py
        else:
            sign = -1 if stream.take(1)[0] > 0.5 else 1
            W = config.square_width
            for _draw in placement_draws(config, seed, len(starts)):
                u = stream.take(2)
                px = float(u[0]) * W * 0.5 * sign
                py = (float(u[1]) - 0.5) * W
                if all(_norm(px - a[0], py - a[1]) >= radius + a[4] + config.discomfort_dist for a in placed):
                    break
            for _draw in placement_draws(config, seed, len(starts)):
                u = stream.take(2)
                gx = float(u[0]) * W * 0.5 * -sign
                gy = (float(u[1]) - 0.5) * W
                if all(_norm(gx - a[2], gy - a[3]) >= radius + a[4] + config.discomfort_dist for a in placed):
                    break
        placed.append((px, py, gx, gy, float(radius)))
        starts.append((px, py))
        goals.append((gx, gy))
        radii.append(radius)
        v_prefs.append(v_pref)
    n = config.human_num
    return EpisodeInit(
        seed=int(seed),
        robot_start=np.array([0.0, -R]),
        robot_goal=np.array([0.0, R]),
        robot_theta=np.pi / 2,
        human_start=np.array(starts, dtype=np.float64).reshape(n, 2),
        human_goal=np.array(goals, dtype=np.float64).reshape(n, 2),
        human_radius=np.array(radii, dtype=np.float64).reshape(n),
        human_v_pref=np.array(v_prefs, dtype=np.float64).reshape(n),
    )


def start_arrays(config: SimConfig, seeds) -> tuple[tuple, np.ndarray]:
    """The start states of the cases ``seeds`` as CrowdSim.reset sets them: (step_kernels.orca_rollout's state
    arguments: robot_pos, robot_goal (E, 2), robot_radius, robot_v_pref (E,), human_pos, human_goal (E, N, 2),
    human_radius, human_v_pref (E, N), human_mask (E, N)), and the robot's headings (E,). The humans are placed
    by the compiled loop of scenario_kernel where it is compiled, else (and for a case needing more draws than
    it reads) by generate_scenario: the same values."""
    seeds = [int(s) for s in seeds]
    E, N, R = len(seeds), config.human_num, float(config.circle_radius)
    robot_pos, robot_goal = np.tile([0.0, -R], (E, 1)), np.tile([0.0, R], (E, 1))
    theta = np.full(E, np.pi / 2)
    human_pos, human_goal = np.zeros((E, N, 2)), np.zeros((E, N, 2))
    human_radius, human_v_pref = np.zeros((E, N)), np.zeros((E, N))
    left = range(E)
    if E and N:
        from snce_nav.sim import scenario_kernel

        K = 16 + 36 * N  # draws read per case (one human never needs more than the placement bound)
        if scenario_kernel.KERNEL != "python" and K <= MAX_PLACEMENT_DRAWS:
            draws = np.empty((E, K))
            for e, seed in enumerate(seeds):
                _RS.seed(seed)
                draws[e] = _RS.random_sample(K)
            circle = config.scenario is Scenario.CIRCLE_CROSSING
            angle = draws * np.pi * 2 if circle else np.empty((0, 0))
            cfg = np.array([1.0 if circle else 0.0, R, config.square_width, config.human_radius, config.human_v_pref,
                            1.0 if config.randomize_attributes else 0.0, config.robot_radius, config.discomfort_dist],
                           dtype=np.float64)
            done, human_pos, human_goal, human_radius, human_v_pref = scenario_kernel.place(
                draws, np.cos(angle), np.sin(angle), cfg, N)
            left = np.flatnonzero(~done)
    for e in left:
        sc = generate_scenario(config, seeds[e])
        robot_pos[e], robot_goal[e], theta[e] = sc.robot_start, sc.robot_goal, sc.robot_theta
        human_pos[e], human_goal[e] = sc.human_start, sc.human_goal
        human_radius[e], human_v_pref[e] = sc.human_radius, sc.human_v_pref
    return (robot_pos, robot_goal, np.full(E, float(config.robot_radius)), np.full(E, float(config.robot_v_pref)),
            human_pos, human_goal, human_radius, human_v_pref, np.ones((E, N), dtype=bool)), theta
