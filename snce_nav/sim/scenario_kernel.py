"""The humans' placement of scenarios.generate_scenario as one compiled loop over many cases.

generate_scenario places the humans draw by draw in Python (about 40 us a case, the largest cost of a compiled
episode after ORCA). Here each case's first K uniform draws come from numpy's legacy generator seeded with the
case seed, exactly as generate_scenario reads them, and the circle's cos and sin of every draw's angle from numpy
(vectorised over the draws: the same values as its scalar calls); the compiled loop then takes the draws in
generate_scenario's order and makes its comparisons, operation by operation. A case that needs more than K draws
is left to generate_scenario (status False). tests/test_step_kernels.py compares both on thousands of cases.
Compiled ahead of time with the ORCA kernels (orca_aot.EXPORTS) or by numba's JIT, like step_kernels.py.
"""
from __future__ import annotations

import numpy as np

from snce_nav.sim import orca, orca_aot

_KERNELS: dict = {}


def _kernel(func):
    _KERNELS[func.__name__] = func
    return func


@_kernel
def _place_kernel(draws, cos, sin, cfg, done, start, goal, radius, v_pref):
    """Cases e = 0.. of draws (E, K) (cos, sin: of draws * pi * 2; empty for the square) with cfg [circle (1/0),
    circle_radius, square_width, human_radius, human_v_pref, randomize (1/0), robot_radius, discomfort_dist]:
    start, goal (E, N, 2), radius, v_pref (E, N) as generate_scenario places them; done[e] False where the
    case needs more than K draws (its outputs are then incomplete)."""
    E, K = draws.shape
    N = radius.shape[1]
    R, W, dd = cfg[1], cfg[2], cfg[7]
    placed = np.empty((N + 1, 5))  # px, py, gx, gy, radius; the robot first
    for e in range(E):
        placed[0, 0] = 0.0
        placed[0, 1] = -R
        placed[0, 2] = 0.0
        placed[0, 3] = R
        placed[0, 4] = cfg[6]
        k = 0
        ok = True
        for h in range(N):
            r, vp = cfg[3], cfg[4]
            if cfg[5] != 0.0:
                if k + 2 > K:
                    ok = False
                    break
                vp = 0.5 + (1.5 - 0.5) * draws[e, k]
                r = 0.3 + (0.5 - 0.3) * draws[e, k + 1]
                k += 2
            if cfg[0] != 0.0:
                while True:
                    if k + 3 > K:
                        ok = False
                        break
                    px = R * cos[e, k] + (draws[e, k + 1] - 0.5) * vp
                    py = R * sin[e, k] + (draws[e, k + 2] - 0.5) * vp
                    k += 3
                    collide = False
                    for a in range(h + 1):
                        min_dist = r + placed[a, 4] + dd
                        dx, dy = px - placed[a, 0], py - placed[a, 1]
                        ex, ey = px - placed[a, 2], py - placed[a, 3]
                        if np.sqrt(dx * dx + dy * dy) < min_dist or np.sqrt(ex * ex + ey * ey) < min_dist:
                            collide = True
                            break
                    if not collide:
                        break
                if not ok:
                    break
                gx, gy = -px, -py
            else:
                if k + 1 > K:
                    ok = False
                    break
                sign = -1 if draws[e, k] > 0.5 else 1
                k += 1
                for part in range(2):  # the start, then the goal
                    while True:
                        if k + 2 > K:
                            ok = False
                            break
                        x = draws[e, k] * W * 0.5 * (sign if part == 0 else -sign)
                        y = (draws[e, k + 1] - 0.5) * W
                        k += 2
                        free = True
                        for a in range(h + 1):
                            dx, dy = x - placed[a, 2 * part], y - placed[a, 2 * part + 1]
                            if not (np.sqrt(dx * dx + dy * dy) >= r + placed[a, 4] + dd):
                                free = False
                                break
                        if free:
                            break
                    if not ok:
                        break
                    if part == 0:
                        px, py = x, y
                    else:
                        gx, gy = x, y
                if not ok:
                    break
            placed[h + 1, 0] = px
            placed[h + 1, 1] = py
            placed[h + 1, 2] = gx
            placed[h + 1, 3] = gy
            placed[h + 1, 4] = r
            start[e, h, 0] = px
            start[e, h, 1] = py
            goal[e, h, 0] = gx
            goal[e, h, 1] = gy
            radius[e, h] = r
            v_pref[e, h] = vp
        done[e] = ok


KERNEL = "python"


def use_jit(cache: bool = True) -> None:
    global KERNEL, _place_kernel
    orca.use_jit(cache)
    if orca.KERNEL == "python":  # pragma: no cover - numba is a pinned dependency
        KERNEL = "python"
        return
    from numba import njit

    _place_kernel = njit(cache=cache, error_model="numpy")(_KERNELS["_place_kernel"])
    KERNEL = "jit"


def use_aot(module) -> None:
    global KERNEL, _place_kernel
    _place_kernel = module.place_kernel
    KERNEL = "aot"


def active_kernel():
    return _place_kernel


_aot_module = orca_aot.load()
if _aot_module is not None:
    use_aot(_aot_module)
else:
    use_jit()


def place(draws: np.ndarray, cos: np.ndarray, sin: np.ndarray, cfg: np.ndarray, N: int):
    """(done (E,), start, goal (E, N, 2), radius, v_pref (E, N)) of _place_kernel."""
    E = draws.shape[0]
    out = (np.empty(E, dtype=bool), np.zeros((E, N, 2)), np.zeros((E, N, 2)), np.zeros((E, N)), np.zeros((E, N)))
    _place_kernel(draws, cos, sin, cfg, *out)
    return out
