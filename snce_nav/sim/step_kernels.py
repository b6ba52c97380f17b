"""The simulator's step and the ORCA robot's whole episode as compiled loops (no numpy call per step).

``CrowdSim.step`` (holonomic robot) runs ``_sim_step_kernel``: for every running episode the swept-segment
collision check, goal and timeout checks and reward of rules.step_outcome, the integration of CrowdSim.step,
then the humans' ORCA velocities for the coming step (orca.crowd_agent, the crowd kernel's own solver), all in
one call. ``_orca_rollout_kernel`` plays whole episodes with the ORCA robot (OrcaPolicy's problem: the humans
then the robot, every radius padded by the policy's safety space) and records every state, as
eval.rollout.run_batch records them. The arithmetic is that of the numpy path, operation by operation in
float64 (no fast-math, no fused multiply-add), so the episodes are the same to the bit: tests/test_step_kernels.py
compares both paths on the 500 test cases.

Like orca.py's kernels they are compiled ahead of time into the kernel cache's extension module
(kernel_build, orca_aot.EXPORTS) or, without it, by numba's JIT; the plain Python of this file is never run
for speed (KERNEL == "python": the callers keep the numpy path).
"""
from __future__ import annotations

import functools
import math

import numpy as np

from snce_nav.sim import orca, orca_aot
from snce_nav.sim.config import Reward, SimConfig

_KERNELS: dict = {}
# helpers numba inlines into their callers (a call passing some twenty arrays costs more than its body; the
# same arithmetic either way)
_INLINE = {"_scratch", "_humans_next", "_advance", "_finite_state", "_robot_orca"}

# cfg vector layout (config_vector)
_DT, _TIMEOUT_AT, _DISCOMFORT, _DISCOMFORT_FACTOR, _SUCCESS, _COLLISION, _SAFETY, _ALPHA, _DENSE, _VISIBLE = range(10)

# status codes of the kernels
OK, BAD_INPUT, BAD_ORCA, TOO_LONG = 0, 1, 2, 3


def _kernel(func):
    _KERNELS[func.__name__] = func
    return func


@functools.lru_cache(maxsize=32)
def config_vector(config: SimConfig) -> np.ndarray:
    """The config's scalars the step kernels read, as one float64 vector (shared: never written)."""
    v = np.array([config.dt, config.time_limit - 1, config.discomfort_dist, config.discomfort_penalty_factor,
                  config.success_reward, config.collision_penalty, config.human_safety_space, config.dense_alpha,
                  1.0 if config.reward is Reward.DENSE else 0.0, 1.0 if config.robot_visible else 0.0])
    return v


@functools.lru_cache(maxsize=32)
def orca_scalars(params) -> tuple:
    """(range_sq, max_neighbors, 1 / time_horizon, 1 / time_step) as orca.crowd_orca_velocities passes them."""
    return (np.float32(params.neighbor_dist) * np.float32(params.neighbor_dist), int(params.max_neighbors),
            np.float32(1.0) / np.float32(params.time_horizon), np.float32(1.0) / np.float32(params.time_step))


@_kernel
def _scratch(M):
    """The ORCA solver's scratch for problems of up to M agents (once per kernel call, not per solve)."""
    return (np.empty((M, 2), dtype=np.float32), np.empty((M, 2), dtype=np.float32), np.empty(M, dtype=np.float32),
            np.empty(M, dtype=np.bool_), np.empty((4, M), dtype=np.float32), np.empty(M, dtype=np.float32),
            np.empty(M, dtype=np.int64), np.empty(2, dtype=np.float32))


@_kernel
def _humans_next(e, robot_pos, robot_vel, robot_goal, robot_radius, human_pos, human_vel, human_goal, human_radius,
                 human_v_pref, human_mask, cfg, range_sq, max_nb, inv_th, inv_ts, opos, ovel, orad, ovalid, scratch,
                 nb_d, nb_i, res, nv):
    """The humans' ORCA velocities of episode e for the coming step into nv (N, 2), as crowd_sim.human_velocities
    and orca's crowd kernel compute them (each present human sees the other humans in index order, then the
    robot when visible); False when one is not finite."""
    N = human_pos.shape[1]
    safety = cfg[6]
    finite = True
    for n in range(N):
        if not human_mask[e, n]:
            nv[n, 0] = 0.0
            nv[n, 1] = 0.0
            continue
        m = orca.gather_neighbours(opos, ovel, orad, ovalid, human_pos, human_vel, human_radius, human_mask, e, n,
                                   safety)
        if cfg[9] != 0.0:
            orca.put_neighbour(opos, ovel, orad, ovalid, m, robot_pos[e, 0], robot_pos[e, 1], robot_vel[e, 0],
                               robot_vel[e, 1], robot_radius[e] + 0.01 + safety, True)
            m += 1
        gx, gy = orca.towards_goal(human_pos[e, n, 0], human_pos[e, n, 1], human_goal[e, n, 0], human_goal[e, n, 1])
        orca.solve_agent(np.float32(human_pos[e, n, 0]), np.float32(human_pos[e, n, 1]),
                         np.float32(human_vel[e, n, 0]), np.float32(human_vel[e, n, 1]),
                         np.float32(human_radius[e, n] + 0.01 + safety), np.float32(human_v_pref[e, n]),
                         np.float32(gx), np.float32(gy), opos, ovel, orad, ovalid, m, range_sq, max_nb, inv_th, inv_ts,
                         scratch, nb_d, nb_i, res)
        nv[n, 0] = res[0]
        nv[n, 1] = res[1]
        if not (np.isfinite(nv[n, 0]) and np.isfinite(nv[n, 1])):
            finite = False
    return finite


@_kernel
def _advance(e, vx, vy, robot_pos, robot_vel, robot_goal, robot_radius, human_pos, human_vel, human_radius,
             human_mask, human_next_vel, time, steps, outcome, cfg):
    """One step of episode e with the world velocity (vx, vy): rules.step_outcome's d_min, outcome and reward,
    then CrowdSim.step's update of the robot, the humans (their next velocities) and the clock. Returns
    (reward, d_min, outcome)."""
    dt = cfg[0]
    rpx = robot_pos[e, 0]
    rpy = robot_pos[e, 1]
    rr = robot_radius[e]
    N = human_pos.shape[1]
    d_min = np.inf
    for n in range(N):  # rules.swept_distance, then minus the radii
        if not human_mask[e, n]:
            continue
        x1 = human_pos[e, n, 0] - rpx
        y1 = human_pos[e, n, 1] - rpy
        ex = x1 + (human_vel[e, n, 0] - vx) * dt
        ey = y1 + (human_vel[e, n, 1] - vy) * dt
        px = ex - x1
        py = ey - y1
        seg_sq = px * px + py * py
        if seg_sq == 0:
            u = 0.0
        else:
            u = ((0.0 - x1) * px + (0.0 - y1) * py) / seg_sq
            u = min(max(u, 0.0), 1.0)
        x = x1 + u * px
        y = y1 + u * py
        dist = np.sqrt(x * x + y * y) - human_radius[e, n] - rr
        if dist < d_min:
            d_min = dist
    endx = rpx + vx * dt
    endy = rpy + vy * dt
    tgx = endx - robot_goal[e, 0]
    tgy = endy - robot_goal[e, 1]
    if time[e] >= cfg[1]:
        code = 3
    elif d_min < 0:
        code = 2
    elif np.sqrt(tgx * tgx + tgy * tgy) < rr:
        code = 1
    else:
        code = 0
    if cfg[8] != 0.0:  # rules.dense_reward
        progress = math.hypot(robot_goal[e, 0] - rpx, robot_goal[e, 1] - rpy) - math.hypot(tgx, tgy)
        if code == 3:
            event = 0.0
        elif code == 2:
            event = -1.0
        elif code == 1:
            event = 1.0
        elif d_min < 0.1:
            event = 10.0 * d_min - 1.0
        else:
            event = 0.0
        reward = cfg[7] * progress + event
    elif code == 3:  # rules.crowdnav_reward
        reward = 0.0
    elif code == 2:
        reward = cfg[5]
    elif code == 1:
        reward = cfg[4]
    elif d_min < cfg[2]:
        reward = (d_min - cfg[2]) * cfg[3] * dt
    else:
        reward = 0.0
    robot_pos[e, 0] = endx
    robot_pos[e, 1] = endy
    robot_vel[e, 0] = vx
    robot_vel[e, 1] = vy
    for n in range(N):
        human_pos[e, n, 0] = human_pos[e, n, 0] + human_next_vel[e, n, 0] * dt
        human_pos[e, n, 1] = human_pos[e, n, 1] + human_next_vel[e, n, 1] * dt
        human_vel[e, n, 0] = human_next_vel[e, n, 0]
        human_vel[e, n, 1] = human_next_vel[e, n, 1]
    time[e] += dt
    steps[e] += 1
    outcome[e] = code
    return reward, d_min, code


@_kernel
def _finite_state(e, robot_pos, robot_vel, human_pos, human_vel, human_next_vel):
    """CrowdSim._check_state for episode e."""
    if not (np.isfinite(robot_pos[e, 0]) and np.isfinite(robot_pos[e, 1]) and np.isfinite(robot_vel[e, 0])
            and np.isfinite(robot_vel[e, 1])):
        return False
    for n in range(human_pos.shape[1]):
        for k in range(2):
            if not (np.isfinite(human_pos[e, n, k]) and np.isfinite(human_vel[e, n, k])
                    and np.isfinite(human_next_vel[e, n, k])):
                return False
    return True


@_kernel
def _sim_step_kernel(actions, robot_pos, robot_vel, robot_theta, robot_goal, robot_radius, robot_v_pref, human_pos,
                     human_vel, human_goal, human_radius, human_v_pref, human_mask, human_next_vel, time, steps, done,
                     outcome, cfg, range_sq, max_nb, inv_th, inv_ts, reward, d_min, bad, flat):
    """CrowdSim.step (holonomic) of B episodes in place. Returns BAD_INPUT, having changed nothing, when a
    running episode has a non-finite action or state (the caller's numpy path then raises its error), BAD_ORCA
    when a human's new ORCA velocity is not finite (those episodes flagged in ``bad``, their velocities not
    written), else OK. Episodes already done get reward 0 and d_min inf. ``flat`` (B, 9 + 5 N), unless it has no
    columns, receives every episode's observation after the step in gym_env.flatten_observation's layout."""
    B, N = human_radius.shape
    for e in range(B):
        if done[e]:
            continue
        if not (np.isfinite(actions[e, 0]) and np.isfinite(actions[e, 1])):
            return 1
        if not _finite_state(e, robot_pos, robot_vel, human_pos, human_vel, human_next_vel):
            return 1
    M = N + 1
    opos, ovel, orad, ovalid, scratch, nb_d, nb_i, res = _scratch(M)
    nv = np.empty((max(N, 1), 2))
    status = 0
    for e in range(B):
        bad[e] = False
        if done[e]:
            reward[e] = 0.0
            d_min[e] = np.inf
            continue
        r, dm, code = _advance(e, actions[e, 0], actions[e, 1], robot_pos, robot_vel, robot_goal, robot_radius,
                               human_pos, human_vel, human_radius, human_mask, human_next_vel, time, steps, outcome,
                               cfg)
        reward[e] = r
        d_min[e] = dm
        done[e] = code != 0
        if done[e] or N == 0:
            continue
        if _humans_next(e, robot_pos, robot_vel, robot_goal, robot_radius, human_pos, human_vel, human_goal,
                        human_radius, human_v_pref, human_mask, cfg, range_sq, max_nb, inv_th, inv_ts, opos, ovel,
                        orad, ovalid, scratch, nb_d, nb_i, res, nv):
            for n in range(N):
                human_next_vel[e, n, 0] = nv[n, 0]
                human_next_vel[e, n, 1] = nv[n, 1]
        else:
            bad[e] = True
            status = 2
    if flat.shape[1] > 0:
        _flatten(robot_pos, robot_vel, robot_theta, robot_goal, robot_radius, robot_v_pref, human_pos, human_vel,
                 human_radius, flat)
    return status


@_kernel
def _flatten(robot_pos, robot_vel, robot_theta, robot_goal, robot_radius, robot_v_pref, human_pos, human_vel,
             human_radius, flat):
    """Every episode's observation as gym_env.flatten_observation lays it out: the robot [px, py, vx, vy, r, gx,
    gy, v_pref, theta], then each human [px, py, vx, vy, r]."""
    B, N = human_radius.shape
    for e in range(B):
        flat[e, 0] = robot_pos[e, 0]
        flat[e, 1] = robot_pos[e, 1]
        flat[e, 2] = robot_vel[e, 0]
        flat[e, 3] = robot_vel[e, 1]
        flat[e, 4] = robot_radius[e]
        flat[e, 5] = robot_goal[e, 0]
        flat[e, 6] = robot_goal[e, 1]
        flat[e, 7] = robot_v_pref[e]
        flat[e, 8] = robot_theta[e]
        for n in range(N):
            flat[e, 9 + 5 * n] = human_pos[e, n, 0]
            flat[e, 10 + 5 * n] = human_pos[e, n, 1]
            flat[e, 11 + 5 * n] = human_vel[e, n, 0]
            flat[e, 12 + 5 * n] = human_vel[e, n, 1]
            flat[e, 13 + 5 * n] = human_radius[e, n]


@_kernel
def _robot_orca(e, robot_pos, robot_vel, robot_goal, robot_radius, robot_v_pref, human_pos, human_vel, human_radius,
                human_mask, safety, range_sq, max_nb, inv_th, inv_ts, opos, ovel, orad, ovalid, scratch, nb_d, nb_i,
                res):
    """OrcaPolicy's velocity for episode e into res: the robot (last, after the humans in index order) solves its
    ORCA problem with every radius padded by ``safety``."""
    N = orca.gather_neighbours(opos, ovel, orad, ovalid, human_pos, human_vel, human_radius, human_mask, e, -1,
                               safety)
    gx, gy = orca.towards_goal(robot_pos[e, 0], robot_pos[e, 1], robot_goal[e, 0], robot_goal[e, 1])
    orca.solve_agent(np.float32(robot_pos[e, 0]), np.float32(robot_pos[e, 1]), np.float32(robot_vel[e, 0]),
                     np.float32(robot_vel[e, 1]), np.float32(robot_radius[e] + 0.01 + safety),
                     np.float32(robot_v_pref[e]), np.float32(gx), np.float32(gy), opos, ovel, orad, ovalid, N,
                     range_sq, max_nb, inv_th, inv_ts, scratch, nb_d, nb_i, res)


@_kernel
def _robot_orca_kernel(robot_pos, robot_vel, robot_goal, robot_radius, robot_v_pref, human_pos, human_vel,
                       human_radius, human_mask, active, safety, range_sq, max_nb, inv_th, inv_ts, out):
    """OrcaPolicy.act of B episodes: out (B, 2), 0 where the episode is not active."""
    B, N = human_radius.shape
    M = N + 1
    opos, ovel, orad, ovalid, scratch, nb_d, nb_i, res = _scratch(M)
    for e in range(B):
        if not active[e]:
            out[e, 0] = 0.0
            out[e, 1] = 0.0
            continue
        _robot_orca(e, robot_pos, robot_vel, robot_goal, robot_radius, robot_v_pref, human_pos, human_vel,
                    human_radius, human_mask, safety, range_sq, max_nb, inv_th, inv_ts, opos, ovel, orad, ovalid,
                    scratch, nb_d, nb_i, res)
        out[e, 0] = res[0]
        out[e, 1] = res[1]


@_kernel
def _orca_rollout_kernel(robot_pos, robot_goal, robot_radius, robot_v_pref, human_pos, human_goal, human_radius,
                         human_v_pref, human_mask, cfg, range_sq, max_nb, inv_th, inv_ts, safety, r_range_sq, r_max_nb,
                         r_inv_th, r_inv_ts, path_robot_pos, path_robot_vel, path_human_pos, path_human_vel, actions,
                         rewards, d_min, steps, outcome, time):
    """Whole episodes of the ORCA robot (``safety``, r_*: its ORCA parameters), each from its start state
    (robot_pos, human_pos: changed in place to the final state; velocities start at 0), run until done, every
    state recorded: path_* (E, T + 1, ...), actions (E, T, 2), rewards and d_min (E, T), as run_batch records
    them. Returns OK, BAD_INPUT (a non-finite action), BAD_ORCA (a non-finite human velocity) or TOO_LONG (still
    running after T steps); on anything but OK the caller runs the numpy path, which raises the error."""
    E, N = human_radius.shape
    T = actions.shape[1]
    M = N + 1
    robot_vel = np.zeros((E, 2))
    human_vel = np.zeros((E, N, 2))
    human_next_vel = np.zeros((E, N, 2))
    opos, ovel, orad, ovalid, scratch, nb_d, nb_i, res = _scratch(M)
    nv = np.empty((max(N, 1), 2))
    for e in range(E):
        time[e] = 0.0
        steps[e] = 0
        outcome[e] = 0
        if N > 0:
            if not _humans_next(e, robot_pos, robot_vel, robot_goal, robot_radius, human_pos, human_vel, human_goal,
                                human_radius, human_v_pref, human_mask, cfg, range_sq, max_nb, inv_th, inv_ts, opos,
                                ovel, orad, ovalid, scratch, nb_d, nb_i, res, nv):
                return 2
            for n in range(N):
                human_next_vel[e, n, 0] = nv[n, 0]
                human_next_vel[e, n, 1] = nv[n, 1]
        k = 0
        while True:
            for j in range(2):
                path_robot_pos[e, k, j] = robot_pos[e, j]
                path_robot_vel[e, k, j] = robot_vel[e, j]
                for n in range(N):
                    path_human_pos[e, k, n, j] = human_pos[e, n, j]
                    path_human_vel[e, k, n, j] = human_vel[e, n, j]
            if outcome[e] != 0:
                break
            if k >= T:
                return 3
            _robot_orca(e, robot_pos, robot_vel, robot_goal, robot_radius, robot_v_pref, human_pos, human_vel,
                        human_radius, human_mask, safety, r_range_sq, r_max_nb, r_inv_th, r_inv_ts, opos, ovel, orad,
                        ovalid, scratch, nb_d, nb_i, res)
            vx = np.float64(res[0])
            vy = np.float64(res[1])
            if not (np.isfinite(vx) and np.isfinite(vy)):
                return 1
            actions[e, k, 0] = vx
            actions[e, k, 1] = vy
            r, dm, code = _advance(e, vx, vy, robot_pos, robot_vel, robot_goal, robot_radius, human_pos, human_vel,
                                   human_radius, human_mask, human_next_vel, time, steps, outcome, cfg)
            rewards[e, k] = r
            d_min[e, k] = dm
            if code == 0 and N > 0:
                if not _humans_next(e, robot_pos, robot_vel, robot_goal, robot_radius, human_pos, human_vel,
                                    human_goal, human_radius, human_v_pref, human_mask, cfg, range_sq, max_nb, inv_th,
                                    inv_ts, opos, ovel, orad, ovalid, scratch, nb_d, nb_i, res, nv):
                    return 2
                for n in range(N):
                    human_next_vel[e, n, 0] = nv[n, 0]
                    human_next_vel[e, n, 1] = nv[n, 1]
            k += 1
    return 0


KERNEL = "python"  # "aot", "jit" or "python" (no numba: the callers keep their numpy paths)
_JIT: dict = {}


def use_jit(cache: bool = True) -> None:
    """numba's JIT for these kernels (and orca.py's, whose crowd_agent they call)."""
    global KERNEL
    orca.use_jit(cache)
    if orca.KERNEL == "python":  # pragma: no cover - numba is a pinned dependency
        globals().update(_KERNELS)
        KERNEL = "python"
        return
    if cache not in _JIT:
        from numba import njit

        _JIT[cache] = {name: njit(cache=cache, error_model="numpy",
                                  inline="always" if name in _INLINE else "never")(func)
                       for name, func in _KERNELS.items()}
    globals().update(_JIT[cache])
    KERNEL = "jit"


def use_aot(module) -> None:
    """The ahead-of-time compiled kernels of ``module`` (orca_aot's extension module)."""
    global KERNEL, _sim_step_kernel, _robot_orca_kernel, _orca_rollout_kernel
    _sim_step_kernel, _robot_orca_kernel = module.sim_step_kernel, module.robot_orca_kernel
    _orca_rollout_kernel = module.orca_rollout_kernel
    KERNEL = "aot"


def active_kernels() -> dict:
    """The exported kernels this process runs now, by their name in the extension module."""
    return {"sim_step_kernel": _sim_step_kernel, "robot_orca_kernel": _robot_orca_kernel,
            "orca_rollout_kernel": _orca_rollout_kernel}


_aot_module = orca_aot.load()
if _aot_module is not None:
    use_aot(_aot_module)
else:
    use_jit()


def compiled() -> bool:
    """Whether the kernels are compiled (ahead of time or by numba); the callers use them only then."""
    return KERNEL != "python"


def sim_step(sim, actions: np.ndarray, reward: np.ndarray, d_min: np.ndarray, bad: np.ndarray,
             flat: np.ndarray | None = None) -> int:
    """CrowdSim.step's work for a holonomic robot in one call, on ``sim``'s arrays in place (status code);
    ``flat`` (B, 9 + 5 N): also every episode's flat observation after the step."""
    range_sq, max_nb, inv_th, inv_ts = orca_scalars(sim.orca_params)
    if flat is None:
        flat = np.empty((sim.batch_size, 0))
    return int(_sim_step_kernel(actions, sim.robot_pos, sim.robot_vel, sim.robot_theta, sim.robot_goal,
                                sim.robot_radius, sim.robot_v_pref, sim.human_pos, sim.human_vel, sim.human_goal,
                                sim.human_radius, sim.human_v_pref, sim.human_mask, sim.human_next_vel, sim.time,
                                sim.steps, sim.done, sim.outcome, config_vector(sim.config), range_sq, max_nb, inv_th,
                                inv_ts, reward, d_min, bad, flat))



def robot_orca_velocities(robot_pos, robot_vel, robot_goal, robot_radius, robot_v_pref, human_pos, human_vel,
                          human_radius, human_mask, active, safety: float, params) -> np.ndarray:
    """OrcaPolicy.act's velocities (B, 2) in one call; inactive episodes get 0."""
    f8 = np.float64
    out = np.empty((len(robot_radius), 2))
    _robot_orca_kernel(np.ascontiguousarray(robot_pos, f8), np.ascontiguousarray(robot_vel, f8),
                       np.ascontiguousarray(robot_goal, f8), np.ascontiguousarray(robot_radius, f8),
                       np.ascontiguousarray(robot_v_pref, f8), np.ascontiguousarray(human_pos, f8),
                       np.ascontiguousarray(human_vel, f8), np.ascontiguousarray(human_radius, f8),
                       np.ascontiguousarray(human_mask, np.bool_), np.ascontiguousarray(active, np.bool_),
                       float(safety), *orca_scalars(params), out)
    return out


def orca_rollout(config: SimConfig, human_params, robot_params, safety: float, robot_pos, robot_goal, robot_radius,
                 robot_v_pref, human_pos, human_goal, human_radius, human_v_pref, human_mask) -> dict | None:
    """Whole episodes of the ORCA robot from their start states (E episodes, N humans; the arrays are taken as
    they are: C-contiguous float64, bool mask). Every state as run_batch records it: robot_pos, robot_vel
    (E, T + 1, 2), human_pos, human_vel (E, T + 1, N, 2), actions (E, T, 2), rewards, d_min (E, T); steps,
    outcome (E,) int; time (E,). None when an episode needs the numpy path's error (non-finite action or
    velocity, still running after max_steps)."""
    E, N = human_radius.shape
    T = config.max_steps
    out = {"robot_pos": np.empty((E, T + 1, 2)), "robot_vel": np.empty((E, T + 1, 2)),
           "human_pos": np.empty((E, T + 1, N, 2)), "human_vel": np.empty((E, T + 1, N, 2)),
           "actions": np.empty((E, T, 2)), "rewards": np.empty((E, T)), "d_min": np.empty((E, T)),
           "steps": np.empty(E, np.int64), "outcome": np.empty(E, np.int64), "time": np.empty(E)}
    status = _orca_rollout_kernel(
        robot_pos, robot_goal, robot_radius, robot_v_pref, human_pos, human_goal, human_radius, human_v_pref,
        human_mask, config_vector(config), *orca_scalars(human_params), float(safety), *orca_scalars(robot_params),
        out["robot_pos"], out["robot_vel"], out["human_pos"], out["human_vel"], out["actions"], out["rewards"],
        out["d_min"], out["steps"], out["outcome"], out["time"])
    return out if status == OK else None
