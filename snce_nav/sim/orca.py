"""Batched ORCA (optimal reciprocal collision avoidance), bit-compatible with the RVO2 library.

CrowdNav's humans (and its ORCA robot) solve one small ORCA problem per agent per step through
RVO2, which computes in single precision. To give the same trajectories we mirror RVO2's
arithmetic operation by operation in float32 (same evaluation order, division as multiplication by
a reciprocal where RVO2 does that) and keep its neighbour selection (closest ``max_neighbors``
within ``neighbor_dist``, sorted by squared distance). Division by zero follows IEEE rules as in
C++ (two agents at exactly the same place with the same velocity give NaN, as in RVO2); the
simulator checks for that and raises instead of propagating it. The problems of a batch are independent,
so one compiled loop runs them all.

Problem layout, for P problems with K agents slots each (slot 0 is the agent solving):
    pos (P, K, 2), vel (P, K, 2), radius (P, K), valid (P, K) -> new velocity of slot 0 (P, 2)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from snce_nav.sim import orca_aot

F32 = np.float32
_ZERO = np.float32(0.0)
_HALF = np.float32(0.5)
_ONE = np.float32(1.0)
_EPS = np.float32(0.00001)  # RVO_EPSILON


# The compiled functions, by name, as written here (plain Python). They are compiled either ahead of time
# (orca_aot: an extension module in the user's kernel cache, loaded without importing numba) or by numba's JIT
# when the process first calls them (use_jit). Both compile this same code with numba, error_model="numpy".
_KERNELS: dict = {}


def _kernel(func):
    _KERNELS[func.__name__] = func
    return func


@dataclass(frozen=True)
class OrcaParams:
    """RVO2 agent parameters as CrowdNav sets them (crowd_nav/policy/orca.py defaults)."""

    neighbor_dist: float = 10.0
    max_neighbors: int = 10
    time_horizon: float = 5.0
    time_horizon_obst: float = 5.0  # no static obstacles in CrowdSim; kept for completeness
    time_step: float = 0.25  # RVO2 uses it only when two agents already overlap


@_kernel
def _lp1(lpx, lpy, ldx, ldy, line_no, radius, optx, opty, direction_opt, res):
    """RVO2 linearProgram1: optimum on line ``line_no`` subject to earlier lines. res: (2,) in/out."""
    dot = lpx[line_no] * ldx[line_no] + lpy[line_no] * ldy[line_no]
    disc = dot * dot + radius * radius - (lpx[line_no] * lpx[line_no] + lpy[line_no] * lpy[line_no])
    if disc < _ZERO:
        return False
    sq = np.sqrt(disc)
    t_left = -dot - sq
    t_right = -dot + sq
    for i in range(line_no):
        denom = ldx[line_no] * ldy[i] - ldy[line_no] * ldx[i]
        numer = ldx[i] * (lpy[line_no] - lpy[i]) - ldy[i] * (lpx[line_no] - lpx[i])
        if np.abs(denom) <= _EPS:
            if numer < _ZERO:
                return False
            continue
        t = numer / denom
        if denom >= _ZERO:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return False
    if direction_opt:
        if optx * ldx[line_no] + opty * ldy[line_no] > _ZERO:
            res[0] = lpx[line_no] + t_right * ldx[line_no]
            res[1] = lpy[line_no] + t_right * ldy[line_no]
        else:
            res[0] = lpx[line_no] + t_left * ldx[line_no]
            res[1] = lpy[line_no] + t_left * ldy[line_no]
    else:
        t = ldx[line_no] * (optx - lpx[line_no]) + ldy[line_no] * (opty - lpy[line_no])
        if t < t_left:
            res[0] = lpx[line_no] + t_left * ldx[line_no]
            res[1] = lpy[line_no] + t_left * ldy[line_no]
        elif t > t_right:
            res[0] = lpx[line_no] + t_right * ldx[line_no]
            res[1] = lpy[line_no] + t_right * ldy[line_no]
        else:
            res[0] = lpx[line_no] + t * ldx[line_no]
            res[1] = lpy[line_no] + t * ldy[line_no]
    return True


@_kernel
def _lp2(lpx, lpy, ldx, ldy, n, radius, optx, opty, direction_opt, res):
    """RVO2 linearProgram2 over the first ``n`` lines; returns the index of the failing line or n."""
    if direction_opt:
        res[0] = optx * radius
        res[1] = opty * radius
    elif optx * optx + opty * opty > radius * radius:
        inv = _ONE / np.sqrt(optx * optx + opty * opty)
        res[0] = (optx * inv) * radius
        res[1] = (opty * inv) * radius
    else:
        res[0] = optx
        res[1] = opty
    for i in range(n):
        if ldx[i] * (lpy[i] - res[1]) - ldy[i] * (lpx[i] - res[0]) > _ZERO:
            tmp0 = res[0]  # scalars, not a scratch array: no allocation per call
            tmp1 = res[1]
            if not _lp1(lpx, lpy, ldx, ldy, i, radius, optx, opty, direction_opt, res):
                res[0] = tmp0
                res[1] = tmp1
                return i
    return n


@_kernel
def _lp3(lpx, lpy, ldx, ldy, n, begin, radius, res):
    """RVO2 linearProgram3 (no obstacle lines): least-penetration velocity when LP2 is infeasible."""
    distance = _ZERO
    ppx = np.empty(n, dtype=np.float32)
    ppy = np.empty(n, dtype=np.float32)
    pdx = np.empty(n, dtype=np.float32)
    pdy = np.empty(n, dtype=np.float32)
    tmp = np.empty(2, dtype=np.float32)
    for i in range(begin, n):
        if ldx[i] * (lpy[i] - res[1]) - ldy[i] * (lpx[i] - res[0]) > distance:
            m = 0
            for j in range(i):
                determinant = ldx[i] * ldy[j] - ldy[i] * ldx[j]
                if np.abs(determinant) <= _EPS:
                    if ldx[i] * ldx[j] + ldy[i] * ldy[j] > _ZERO:
                        continue
                    ppx[m] = _HALF * (lpx[i] + lpx[j])
                    ppy[m] = _HALF * (lpy[i] + lpy[j])
                else:
                    s = (ldx[j] * (lpy[i] - lpy[j]) - ldy[j] * (lpx[i] - lpx[j])) / determinant
                    ppx[m] = lpx[i] + s * ldx[i]
                    ppy[m] = lpy[i] + s * ldy[i]
                vx = ldx[j] - ldx[i]
                vy = ldy[j] - ldy[i]
                inv = _ONE / np.sqrt(vx * vx + vy * vy)
                pdx[m] = vx * inv
                pdy[m] = vy * inv
                m += 1
            tmp[0] = res[0]
            tmp[1] = res[1]
            if _lp2(ppx, ppy, pdx, pdy, m, radius, -ldy[i], ldx[i], True, res) < m:
                res[0] = tmp[0]
                res[1] = tmp[1]
            distance = ldx[i] * (lpy[i] - res[1]) - ldy[i] * (lpx[i] - res[0])


@_kernel
def solve_agent(sx, sy, svx, svy, sr, vmax, prefx, prefy, opos, ovel, orad, ovalid, n_other,
           range_sq, max_neighbors, inv_th, inv_ts, scratch, nb_d, nb_i, res):
    """One agent's new velocity (Agent::computeNeighbors + computeNewVelocity). Result in res. The crowd kernels
    here and the simulator's step kernels (step_kernels.py) call it."""
    lpx, lpy, ldx, ldy = scratch[0], scratch[1], scratch[2], scratch[3]
    # Neighbours: RVO2's insertAgentNeighbor (strict <, keeps the max_neighbors closest, sorted).
    count = 0
    r_sq = range_sq
    for k in range(n_other):
        if not ovalid[k]:
            continue
        ddx = sx - opos[k, 0]
        ddy = sy - opos[k, 1]
        dist_sq = ddx * ddx + ddy * ddy
        if dist_sq < r_sq:
            if count < max_neighbors:
                count += 1
            i = count - 1
            while i != 0 and dist_sq < nb_d[i - 1]:
                nb_d[i] = nb_d[i - 1]
                nb_i[i] = nb_i[i - 1]
                i -= 1
            nb_d[i] = dist_sq
            nb_i[i] = k
            if count == max_neighbors:
                r_sq = nb_d[count - 1]
    # ORCA half-planes, one per neighbour (agent part of computeNewVelocity).
    for n in range(count):
        k = nb_i[n]
        rpx = opos[k, 0] - sx
        rpy = opos[k, 1] - sy
        rvx = svx - ovel[k, 0]
        rvy = svy - ovel[k, 1]
        dist_sq = rpx * rpx + rpy * rpy
        cr = sr + orad[k]
        cr_sq = cr * cr
        if dist_sq > cr_sq:
            wx = rvx - inv_th * rpx
            wy = rvy - inv_th * rpy
            w_len_sq = wx * wx + wy * wy
            dot = wx * rpx + wy * rpy
            if dot < _ZERO and dot * dot > cr_sq * w_len_sq:  # project on the cut-off circle
                w_len = np.sqrt(w_len_sq)
                inv = _ONE / w_len
                ux = wx * inv
                uy = wy * inv
                dx = uy
                dy = -ux
                s = cr * inv_th - w_len
                ux_ = s * ux
                uy_ = s * uy
            else:  # project on the left or right leg
                leg = np.sqrt(dist_sq - cr_sq)
                inv = _ONE / dist_sq
                if rpx * wy - rpy * wx > _ZERO:
                    dx = (rpx * leg - rpy * cr) * inv
                    dy = (rpx * cr + rpy * leg) * inv
                else:
                    dx = -(rpx * leg + rpy * cr) * inv
                    dy = -((-rpx) * cr + rpy * leg) * inv
                d2 = rvx * dx + rvy * dy
                ux_ = d2 * dx - rvx
                uy_ = d2 * dy - rvy
        else:  # already overlapping: cut-off circle of one time step
            wx = rvx - inv_ts * rpx
            wy = rvy - inv_ts * rpy
            w_len = np.sqrt(wx * wx + wy * wy)
            inv = _ONE / w_len
            ux = wx * inv
            uy = wy * inv
            dx = uy
            dy = -ux
            s = cr * inv_ts - w_len
            ux_ = s * ux
            uy_ = s * uy
        lpx[n] = svx + _HALF * ux_
        lpy[n] = svy + _HALF * uy_
        ldx[n] = dx
        ldy[n] = dy
    fail = _lp2(lpx, lpy, ldx, ldy, count, vmax, prefx, prefy, False, res)
    if fail < count:
        _lp3(lpx, lpy, ldx, ldy, count, fail, vmax, res)


@_kernel
def gather_neighbours(opos, ovel, orad, ovalid, pos, vel, radius, valid, e, skip, pad):
    """Agents 0.. of episode e (all but ``skip``, in index order) into an ORCA problem's neighbour arrays from
    slot 0 on, in the solver's float32, every radius padded by 0.01 + ``pad``; the next free slot."""
    m = 0
    for j in range(pos.shape[1]):
        if j == skip:
            continue
        put_neighbour(opos, ovel, orad, ovalid, m, pos[e, j, 0], pos[e, j, 1], vel[e, j, 0], vel[e, j, 1],
                      radius[e, j] + 0.01 + pad, valid[e, j])
        m += 1
    return m


@_kernel
def put_neighbour(opos, ovel, orad, ovalid, m, px, py, vx, vy, padded_radius, present):
    """One neighbour into slot m of an ORCA problem's arrays, in the solver's float32."""
    opos[m, 0] = np.float32(px)
    opos[m, 1] = np.float32(py)
    ovel[m, 0] = np.float32(vx)
    ovel[m, 1] = np.float32(vy)
    orad[m] = np.float32(padded_radius)
    ovalid[m] = present


@_kernel
def towards_goal(px, py, gx, gy):
    """The preferred velocity from (px, py) towards the goal (gx, gy), clipped to unit length, in double as the
    reference computes it."""
    dx = gx - px
    dy = gy - py
    speed = np.sqrt(dx * dx + dy * dy)
    if speed > 1.0:
        return dx / speed, dy / speed
    return dx, dy


@_kernel
def _orca_kernel(pos, vel, radius, valid, max_speed, pref, range_sq, max_neighbors, inv_th, inv_ts, out):
    P, K = radius.shape
    scratch = np.empty((4, K), dtype=np.float32)
    nb_d = np.empty(K, dtype=np.float32)
    nb_i = np.empty(K, dtype=np.int64)
    res = np.empty(2, dtype=np.float32)
    for p in range(P):
        solve_agent(pos[p, 0, 0], pos[p, 0, 1], vel[p, 0, 0], vel[p, 0, 1], radius[p, 0], max_speed[p],
               pref[p, 0], pref[p, 1], pos[p, 1:], vel[p, 1:], radius[p, 1:], valid[p, 1:], K - 1,
               range_sq, max_neighbors, inv_th, inv_ts, scratch, nb_d, nb_i, res)
        out[p, 0] = res[0]
        out[p, 1] = res[1]


@_kernel
def _crowd_kernel(pos, vel, goal, radius, valid, solve, max_speed, safety, range_sq, max_neighbors,
                  inv_th, inv_ts, out):
    """All agents of E episodes at once. pos, vel, goal: (E, M, 2) float64; radius, valid, solve,
    max_speed, safety: (E, M). Agent i of an episode sees every other valid agent in index order,
    each radius as r + 0.01 + safety[i] in double, rounded to float32 as RVO2's bindings do.
    """
    E, M = radius.shape
    opos = np.empty((M, 2), dtype=np.float32)
    ovel = np.empty((M, 2), dtype=np.float32)
    orad = np.empty(M, dtype=np.float32)
    ovalid = np.empty(M, dtype=np.bool_)
    scratch = np.empty((4, M), dtype=np.float32)
    nb_d = np.empty(M, dtype=np.float32)
    nb_i = np.empty(M, dtype=np.int64)
    res = np.empty(2, dtype=np.float32)
    for e in range(E):
        for i in range(M):
            if not solve[e, i]:
                continue
            m = gather_neighbours(opos, ovel, orad, ovalid, pos, vel, radius, valid, e, i, safety[e, i])
            gx, gy = towards_goal(pos[e, i, 0], pos[e, i, 1], goal[e, i, 0], goal[e, i, 1])
            solve_agent(np.float32(pos[e, i, 0]), np.float32(pos[e, i, 1]), np.float32(vel[e, i, 0]),
                        np.float32(vel[e, i, 1]), np.float32(radius[e, i] + 0.01 + safety[e, i]),
                        np.float32(max_speed[e, i]), np.float32(gx), np.float32(gy), opos, ovel, orad, ovalid, m,
                        range_sq, max_neighbors, inv_th, inv_ts, scratch, nb_d, nb_i, res)
            out[e, i, 0] = res[0]
            out[e, i, 1] = res[1]


KERNEL = "python"  # which kernels this process runs: "aot", "jit" (numba) or "python" (no numba)
_JIT: dict = {}


def use_jit(cache: bool = True) -> None:
    """Run numba's JIT-compiled kernels (compiled at their first call, or loaded from numba's cache); without
    numba the same code runs as (slow) Python. Module globals: the kernels call one another by name."""
    global KERNEL
    if cache not in _JIT:
        try:
            from numba import njit
        except ImportError:  # pragma: no cover - numba is a pinned dependency
            _JIT[cache] = dict(_KERNELS)
        else:
            _JIT[cache] = {name: njit(cache=cache, error_model="numpy")(func) for name, func in _KERNELS.items()}
    globals().update(_JIT[cache])
    KERNEL = "python" if _JIT[cache]["_crowd_kernel"] is _KERNELS["_crowd_kernel"] else "jit"


def active_kernels() -> tuple:
    """(crowd kernel, single-agent kernel) this process runs now: what the ahead-of-time build compiles and
    checks against."""
    return _crowd_kernel, _orca_kernel


def use_aot(module) -> None:
    """Run the ahead-of-time compiled kernels of ``module`` (an extension module orca_aot built)."""
    global KERNEL, _orca_kernel, _crowd_kernel
    _orca_kernel, _crowd_kernel = module.orca_kernel, module.crowd_kernel
    KERNEL = "aot"


_aot_module = orca_aot.load()
if _aot_module is not None:
    use_aot(_aot_module)
else:
    use_jit()


def orca_velocities(
    pos: np.ndarray,
    vel: np.ndarray,
    radius: np.ndarray,
    valid: np.ndarray,
    max_speed: np.ndarray,
    pref_vel: np.ndarray,
    params: OrcaParams = OrcaParams(),
) -> np.ndarray:
    """New velocity of slot 0 of each problem, as RVO2 computes it.

    pos, vel: (P, K, 2); radius, valid: (P, K); max_speed: (P,); pref_vel: (P, 2).
    Inputs are rounded to float32 as RVO2's Python bindings do; the result is returned as float64
    (exactly the float32 values). The agents in slots 1.. have preferred velocity irrelevant here:
    RVO2 only uses the solving agent's own preferred velocity.
    """
    pos32 = np.ascontiguousarray(pos, dtype=np.float32)
    P = pos32.shape[0]
    out = np.empty((P, 2), dtype=np.float32)
    if P == 0:
        return out.astype(np.float64)
    _orca_kernel(
        pos32,
        np.ascontiguousarray(vel, dtype=np.float32),
        np.ascontiguousarray(radius, dtype=np.float32),
        np.ascontiguousarray(valid, dtype=np.bool_),
        np.ascontiguousarray(max_speed, dtype=np.float32),
        np.ascontiguousarray(pref_vel, dtype=np.float32),
        np.float32(params.neighbor_dist) * np.float32(params.neighbor_dist),
        int(params.max_neighbors),
        _ONE / np.float32(params.time_horizon),
        _ONE / np.float32(params.time_step),
        out,
    )
    return out.astype(np.float64)


def crowd_orca_velocities(
    pos: np.ndarray,
    vel: np.ndarray,
    goal: np.ndarray,
    radius: np.ndarray,
    valid: np.ndarray,
    solve: np.ndarray,
    max_speed: np.ndarray,
    safety: np.ndarray,
    params: OrcaParams = OrcaParams(),
) -> np.ndarray:
    """New velocities of the agents marked ``solve``, each solving its own ORCA problem.

    Agent i of an episode sees every other valid agent of that episode in index order (CrowdNav's
    observation order) with radius r + 0.01 + safety[i] (CrowdNav's padding); its preferred velocity
    points to its goal, clipped to unit length. pos, vel, goal: (E, M, 2); radius, valid, solve,
    max_speed, safety: (E, M).
    Returns (E, M, 2) float64; entries not solved are 0.
    """
    E, M = np.shape(radius)
    out = np.zeros((E, M, 2), dtype=np.float64)
    if E == 0 or M == 0:
        return out
    _crowd_kernel(
        np.ascontiguousarray(pos, dtype=np.float64), np.ascontiguousarray(vel, dtype=np.float64),
        np.ascontiguousarray(goal, dtype=np.float64), np.ascontiguousarray(radius, dtype=np.float64),
        np.ascontiguousarray(valid, dtype=np.bool_), np.ascontiguousarray(solve, dtype=np.bool_),
        np.ascontiguousarray(max_speed, dtype=np.float64), np.ascontiguousarray(safety, dtype=np.float64),
        np.float32(params.neighbor_dist) * np.float32(params.neighbor_dist), int(params.max_neighbors),
        _ONE / np.float32(params.time_horizon), _ONE / np.float32(params.time_step), out)
    return out


def preferred_velocity(pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """CrowdNav's ORCA preferred velocity: towards the goal, clipped to unit length (not v_pref).

    pos, goal: (..., 2) -> (..., 2). Left as is when the goal is closer than 1 m.
    """
    v = goal - pos
    speed = np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1])
    # Division (not multiplication by 1/speed) as the reference computes it, to the last bit.
    return np.where((speed > 1.0)[..., None], v / np.where(speed > 1.0, speed, 1.0)[..., None], v)
