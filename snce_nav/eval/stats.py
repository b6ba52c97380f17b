"""95 % intervals for the imitation study: a bootstrap over training seeds and evaluation cases.

A configuration's figure (collision rate, reward) is a mean over S training seeds, the K evaluated
checkpoints of each, and C cases (the 500 test or validation cases); its uncertainty comes from the
seeds (another seed trains another model) and from the cases (other cases, other outcomes). One
bootstrap replicate draws S seeds with replacement, then C cases with replacement, and takes the mean
over the drawn seeds, all their checkpoints and the drawn cases; the 2.5 and 97.5 percentiles of the
replicates are the interval (the percentile bootstrap). The checkpoints are the protocol's fixed choice,
not a sample, so they are averaged, never resampled.

Two configurations evaluated on the same cases are compared *paired*: every replicate draws one set of
seed indices and one set of case indices and applies them to both, so that what the cases share (a
hard case is hard for every policy) cancels in the difference. ``paired=False`` draws them
independently, for comparison: the unpaired interval of a difference is wider whenever the cases are
positively correlated across methods (``tests/test_stats.py``).

With few seeds (5), the seed part of the bootstrap under-covers somewhat (the resampled spread of 5
values is on average 4/5 of their variance); the intervals are the honest spread of what was measured,
not a guarantee.

The RL studies' intervals over seeds are here too: ``mean_interval`` (Student-t) and ``welch_interval``
(a difference of two means).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from snce_nav.errors import SnceNavError

REPLICATES = 2000
LEVEL = 0.95
SEED = 0  # of the bootstrap's own generator: the same data give the same interval


class StatsError(SnceNavError):
    """Data an interval cannot be computed from (no values, ragged or unpaired shapes)."""


@dataclass(frozen=True)
class Interval:
    mean: float
    lo: float
    hi: float

    def excludes_zero(self) -> bool:
        return self.lo > 0.0 or self.hi < 0.0

    def format(self, scale: float = 1.0, digits: int = 2) -> str:
        """``mean [lo, hi]`` (``scale`` 100 for percentages)."""
        return (f"{self.mean * scale:.{digits}f} [{self.lo * scale:.{digits}f}, "
                f"{self.hi * scale:.{digits}f}]")

    def to_dict(self) -> dict:
        return {"mean": self.mean, "lo": self.lo, "hi": self.hi}


def per_seed_case(values) -> np.ndarray:
    """(S, K, C) values (seeds x checkpoints x cases) -> (S, C), the mean over each seed's checkpoints."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 3 or 0 in arr.shape:
        raise StatsError(f"expected values of shape (seeds, checkpoints, cases), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise StatsError("the values hold NaN or infinity")
    return arr.mean(axis=1)


def _weights(rng: np.random.Generator, n: int, replicates: int) -> np.ndarray:
    """(replicates, n) how often each of n units is drawn in each replicate (n draws with replacement)."""
    idx = rng.integers(0, n, size=(replicates, n)) + n * np.arange(replicates)[:, None]
    return np.bincount(idx.ravel(), minlength=replicates * n).reshape(replicates, n).astype(np.float64)


def _replicates(m: np.ndarray, ws: np.ndarray, wc: np.ndarray) -> np.ndarray:
    """The replicate means sum_s sum_c ws[b, s] m[s, c] wc[b, c] / (S C), for every replicate b."""
    S, C = m.shape
    return ((ws @ m) * wc).sum(axis=1) / (S * C)


def _interval(mean: float, reps: np.ndarray, level: float) -> Interval:
    tail = (1.0 - level) / 2 * 100
    lo, hi = np.percentile(reps, [tail, 100 - tail])
    return Interval(float(mean), float(lo), float(hi))


def bootstrap_interval(values, replicates: int = REPLICATES, level: float = LEVEL, seed: int = SEED) -> Interval:
    """The mean of (S, K, C) ``values`` and its bootstrap interval over seeds and cases."""
    m = per_seed_case(values)
    rng = np.random.default_rng(seed)
    S, C = m.shape
    reps = _replicates(m, _weights(rng, S, replicates), _weights(rng, C, replicates))
    return _interval(m.mean(), reps, level)


def paired_difference(a, b, replicates: int = REPLICATES, level: float = LEVEL, seed: int = SEED,
                      paired: bool = True) -> Interval:
    """mean(a) - mean(b) and its interval; a and b (S, K, C) on the same C cases (same order) and the same
    number of seeds. ``paired``: one draw of seeds and cases for both (see the module's docstring)."""
    ma, mb = per_seed_case(a), per_seed_case(b)
    if ma.shape[1] != mb.shape[1]:
        raise StatsError(f"a difference needs the same cases: {ma.shape[1]} cases against {mb.shape[1]}")
    if paired and ma.shape[0] != mb.shape[0]:
        raise StatsError(f"a paired difference needs as many seeds on both sides: {ma.shape[0]} against "
                         f"{mb.shape[0]}")
    rng = np.random.default_rng(seed)
    ws = _weights(rng, ma.shape[0], replicates)
    wc = _weights(rng, ma.shape[1], replicates)
    if paired:
        reps = _replicates(ma, ws, wc) - _replicates(mb, ws, wc)
    else:
        reps = _replicates(ma, ws, wc) - _replicates(mb, _weights(rng, mb.shape[0], replicates),
                                                     _weights(rng, mb.shape[1], replicates))
    return _interval(ma.mean() - mb.mean(), reps, level)


def _counts(num, den) -> tuple[np.ndarray, np.ndarray]:
    """(S, C) numerator and denominator counts, checked: same shape, finite, a positive denominator."""
    n, d = np.asarray(num, dtype=np.float64), np.asarray(den, dtype=np.float64)
    if n.ndim != 2 or n.shape != d.shape or 0 in n.shape:
        raise StatsError(f"expected numerators and denominators of one shape (seeds, cases), got {n.shape} and "
                         f"{d.shape}")
    if not (np.isfinite(n).all() and np.isfinite(d).all()) or d.sum() <= 0:
        raise StatsError("the counts hold NaN or infinity, or their denominators sum to zero")
    return n, d


def _ratio_replicates(n: np.ndarray, d: np.ndarray, ws: np.ndarray, wc: np.ndarray) -> np.ndarray:
    """The replicate ratios of the drawn sums of n and d (``_replicates``' weights; its 1 / (S C) cancels)."""
    return _replicates(n, ws, wc) / _replicates(d, ws, wc)


def ratio_interval(num, den, replicates: int = REPLICATES, level: float = LEVEL, seed: int = SEED) -> Interval:
    """sum(num) / sum(den) of (S, C) counts per seed and case, and its bootstrap interval over seeds and cases.

    A share pooled over units of unequal size (the states of episodes of unequal length, say) is a ratio of
    sums, not a mean of per-case shares; each replicate draws seeds and cases as ``bootstrap_interval``
    does and takes the ratio of the drawn sums."""
    n, d = _counts(num, den)
    rng = np.random.default_rng(seed)
    ws, wc = _weights(rng, n.shape[0], replicates), _weights(rng, n.shape[1], replicates)
    return _interval(n.sum() / d.sum(), _ratio_replicates(n, d, ws, wc), level)


def paired_ratio_difference(a_num, a_den, b_num, b_den, replicates: int = REPLICATES, level: float = LEVEL,
                            seed: int = SEED) -> Interval:
    """ratio(a) - ratio(b) (see ``ratio_interval``) and its paired interval: a and b on the same cases and as
    many seeds, one draw of seeds and cases for both."""
    an, ad = _counts(a_num, a_den)
    bn, bd = _counts(b_num, b_den)
    if an.shape != bn.shape:
        raise StatsError(f"a paired difference needs the same seeds x cases on both sides: {an.shape} against "
                         f"{bn.shape}")
    rng = np.random.default_rng(seed)
    ws, wc = _weights(rng, an.shape[0], replicates), _weights(rng, an.shape[1], replicates)
    reps = _ratio_replicates(an, ad, ws, wc) - _ratio_replicates(bn, bd, ws, wc)
    return _interval(an.sum() / ad.sum() - bn.sum() / bd.sum(), reps, level)


def case_values(runs: Sequence[dict], metric: str) -> np.ndarray:
    """(S, K, C) values of ``metric`` ("collision", "success", "timeout" or "reward") from the ``cases``
    of train-bc run.json files (one per seed; ``protocol.evaluate_checkpoints`` with ``cases=True``)."""
    out = []
    for run in runs:
        cases = run.get("cases")
        if cases is None:
            raise StatsError(f"{run.get('args', {}).get('out', 'a run')}: its evaluation has no per-case results "
                             "(a run.json of an older train-bc)")
        if metric == "reward":
            out.append(cases["reward"])
        elif metric in ("collision", "success", "timeout"):
            code = metric[0].upper()
            out.append([[1.0 if o == code else 0.0 for o in row] for row in cases["outcome"]])
        else:
            raise StatsError(f"no per-case metric {metric!r}: collision, success, timeout or reward")
    shapes = {np.shape(v) for v in out}
    if len(shapes) != 1:
        raise StatsError(f"the runs were evaluated on different numbers of checkpoints or cases: {sorted(shapes)}")
    seeds = [tuple(r["cases"]["seeds"]) for r in runs]
    if len(set(seeds)) != 1:
        raise StatsError("the runs were evaluated on different cases")
    return np.asarray(out, dtype=np.float64)


# ---------------------------------------------------------------------------------------- over seeds
def student_t_quantile(p: float, df: int) -> float:
    """The p-quantile (p > 0.5) of Student's t with ``df`` degrees of freedom, by bisection on its CDF
    (Simpson's rule on the density; exact to ~1e-9 for the levels used here)."""
    log_c = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)

    def cdf(x: float) -> float:
        n = 2000
        xs = np.linspace(0.0, x, n + 1)
        f = np.exp(log_c - (df + 1) / 2 * np.log1p(xs * xs / df))
        return 0.5 + (x / n / 3) * (f[0] + f[-1] + 4 * f[1:-1:2].sum() + 2 * f[2:-1:2].sum())

    lo, hi = 0.0, 1000.0
    for _ in range(100):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if cdf(mid) < p else (lo, mid)
    return (lo + hi) / 2


def mean_interval(values: np.ndarray, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Mean over the first axis (seeds) and the half-width of its Student-t interval (0 for one seed)."""
    values = np.asarray(values, dtype=float)
    n = values.shape[0]
    mean = values.mean(0)
    if n < 2:
        return mean, np.zeros_like(mean)
    half = student_t_quantile(0.5 + level / 2, n - 1) * values.std(0, ddof=1) / math.sqrt(n)
    return mean, half


def welch_interval(a: np.ndarray, b: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """Difference of means a - b and its Welch interval (Welch-Satterthwaite degrees of freedom)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    diff = float(a.mean() - b.mean())
    if va + vb == 0:
        return diff, diff, diff
    df = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
    half = student_t_quantile(0.5 + level / 2, max(1, int(round(df)))) * math.sqrt(va + vb)
    return diff, diff - half, diff + half


__all__ = ["mean_interval", "student_t_quantile", "welch_interval", "LEVEL", "REPLICATES", "Interval", "StatsError", "bootstrap_interval", "case_values",
           "paired_difference", "paired_ratio_difference", "per_seed_case", "ratio_interval"]
