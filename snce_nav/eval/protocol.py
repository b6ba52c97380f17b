"""The paper's evaluation protocol for imitation checkpoints, in one place.

Each checkpoint of a run is evaluated on the cases of a phase (the 500 test cases, or the validation
cases when choosing hyper-parameters), on the simulator settings its demonstrations were recorded
with; a run's figure is the mean ± std of every metric over its checkpoints, and runs (training seeds)
are pooled by taking the mean ± std over all their checkpoints together.

Used by ``snce-nav train-bc`` (its last checkpoints), ``snce-nav reproduce`` (pooling the seeds of a
configuration) and ``snce-nav eval-checkpoints`` (any window of epochs).
"""
from __future__ import annotations

import statistics
from pathlib import Path
from typing import Iterable, Sequence

from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.sim.episode import Outcome

EPISODES = 500  # cases per checkpoint: the paper's 500 test cases (and as many val cases for the sweeps)
PHASE = "test"
METRICS = ("reward", "nav_time", "collision", "success", "timeout")
# the name of each metric in a `summarize()` result
_SUMMARY_KEYS = {"reward": "reward_mean", "nav_time": "nav_time", "collision": "collision_rate",
                 "success": "success_rate", "timeout": "timeout_rate"}
# one letter per case in a run.json's ``cases``
OUTCOME_CODES = {Outcome.SUCCESS: "S", Outcome.COLLISION: "C", Outcome.TIMEOUT: "T", Outcome.ABORTED: "A",
                 Outcome.RUNNING: "R"}


def mean_std(values: Iterable[float | None]) -> tuple[float | None, float | None]:
    """The protocol's mean and population standard deviation (ddof 0) of ``values``.

    None values (a checkpoint's nav time when none of its episodes succeeded) are left out. With
    nothing left both are None: the spread of no values is as undefined as their mean. One value has
    std 0.0. Both are correctly rounded (``statistics.fmean`` / ``pstdev``), so they do not depend on
    the order or grouping of the additions.
    """
    vals = [v for v in values if v is not None]
    if not vals:
        return None, None
    return statistics.fmean(vals), statistics.pstdev(vals)


def evaluate_checkpoints(paths: Sequence[Path], config: SimConfig, episodes: int = EPISODES,
                         phase: str = PHASE, cases: bool = False) -> dict:
    """Each imitation checkpoint on the first ``episodes`` cases of ``phase`` under ``config`` (the
    simulator settings of the training bag); every metric's mean and std over the checkpoints.

    Returns {"checkpoints": [{"checkpoint": name, "reward", "nav_time", "collision", "success",
    "timeout"}, ...], "episodes", "phase", "<metric>_mean", "<metric>_std" for each metric}. With ``cases``
    also every case of every checkpoint under the key ``cases``: {"seeds": [...], "outcome": ["SSC...", ...]
    (one letter per case, ``OUTCOME_CODES``), "reward": [[return per case], ...]}, one entry per checkpoint,
    so that the intervals of ``snce_nav.eval.stats`` can resample the cases (paired across methods by their
    seed); train-bc writes it to run.json beside the protocol's ``evaluation``.
    """
    from snce_nav.eval.metrics import summarize
    from snce_nav.eval.rollout import run_episodes
    from snce_nav.policies.bc_policy import ImitationPolicy, load_imitation_network

    seeds = phase_seeds(phase, episodes)
    per, outcomes, rewards = [], [], []
    for p in paths:
        records = run_episodes(ImitationPolicy(load_imitation_network(p)), config, seeds, phase=phase)
        s = summarize(records)
        per.append({"checkpoint": Path(p).name, **{key: s[_SUMMARY_KEYS[key]] for key in METRICS}})
        if cases:
            outcomes.append("".join(OUTCOME_CODES[r.outcome] for r in records))
            rewards.append([round(float(r.ret), 6) for r in records])
    out = {"checkpoints": per, "episodes": episodes, "phase": phase}
    if cases:
        out["cases"] = {"seeds": [int(x) for x in seeds], "outcome": outcomes, "reward": rewards}
    for key in METRICS:
        out[f"{key}_mean"], out[f"{key}_std"] = mean_std(c[key] for c in per)
    return out


def pool(evaluations: Sequence[dict]) -> dict:
    """Several runs' ``evaluate_checkpoints`` results as one: each metric's mean and std (keys ``<metric>``
    and ``<metric>_std``) over all their checkpoints together, and the number of checkpoints."""
    checkpoints = [c for e in evaluations for c in e["checkpoints"]]
    out: dict = {"checkpoints": len(checkpoints)}
    for key in METRICS:
        out[key], out[f"{key}_std"] = mean_std(c[key] for c in checkpoints)
    return out


__all__ = ["EPISODES", "METRICS", "OUTCOME_CODES", "PHASE", "evaluate_checkpoints", "mean_std", "pool"]
