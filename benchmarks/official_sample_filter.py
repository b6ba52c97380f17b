"""How many demonstration samples would the official code's filter keep otherwise than ours?

The official imitation code stores every step of every demonstration with its discounted value
(``crowd_nav/utils/explorer.py`` ``update_memory``: v_i = sum over t >= i of gamma^((t - i) dt v_pref) r_t)
and trains on the samples with v_i > 0 (``crowd_nav/utils/dataset.py``, ``vmin = 0``). A bag stores no
rewards, so ``--preset official`` keeps the samples of the successful episodes instead. This runs the
demonstration collection again in process (the same policy, seeds, exploration noise and batches as
``snce-nav collect --policy sarl --episodes 10000 --noise 0.2 --phase train``, so the same episodes as
that bag on the same machine), computes every step's value from the simulator's rewards, and counts
where the two filters differ, over all demonstrations and within the official split's training samples.

    python benchmarks/official_sample_filter.py                  # the 10,000 demonstrations (15 min, 2 cores)
    python benchmarks/official_sample_filter.py --episodes 1000

It prints the counts, with no threshold of its own: the figures say how close the two filters are.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from snce_nav.eval.rollout import iter_episodes
from snce_nav.learn.demos import official_split
from snce_nav.rl.sarl import discounted_returns
from snce_nav.policies.registry import make_policy
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.sim.episode import Outcome

def step_values(rewards: np.ndarray, gamma: float, dt: float, v_pref: float) -> np.ndarray:
    """Each step's discounted value of the rewards from that step on, as the official update_memory."""
    return discounted_returns(rewards, gamma ** (dt * v_pref))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10000)
    ap.add_argument("--noise", type=float, default=0.2)
    ap.add_argument("--noise-seed", type=int, default=0)
    ap.add_argument("--holdout-fraction", type=float, default=0.3)
    ap.add_argument("--sample-fraction", type=float, default=0.5)
    args = ap.parse_args()

    config = SimConfig()  # its gamma, 0.9, is the official policy.config's rl gamma (CrowdNav's)
    t0 = time.perf_counter()
    official = []  # per sample, in collection order: kept by the value filter
    ours = []  # kept by the success filter
    outcomes = {o.label: 0 for o in (Outcome.SUCCESS, Outcome.COLLISION, Outcome.TIMEOUT)}
    for record in iter_episodes(make_policy("sarl"), config, phase_seeds("train", args.episodes), noise=args.noise,
                                noise_seed=args.noise_seed, phase="train"):
        values = step_values(np.asarray(record.rewards, dtype=float), config.gamma, record.dt, record.v_pref)
        official.append(values > 0)
        ours.append(np.full(len(values), record.outcome == Outcome.SUCCESS))
        outcomes[record.outcome.label] += 1
    official_kept, ours_kept = np.concatenate(official), np.concatenate(ours)
    wall = time.perf_counter() - t0

    print(f"{args.episodes} demonstrations (noise {args.noise}, noise seed {args.noise_seed}) in {wall:.0f} s: "
          + ", ".join(f"{k} {v}" for k, v in outcomes.items()))
    print(f"steps: {len(official_kept)}; kept by value > 0 (official): {int(official_kept.sum())}; "
          f"kept as a successful episode's (the preset): {int(ours_kept.sum())}")
    print(f"  successful episodes' samples of value <= 0 (official drops, the preset keeps): "
          f"{int((ours_kept & ~official_kept).sum())}")
    print(f"  other episodes' samples of value > 0 (official keeps, the preset drops): "
          f"{int((official_kept & ~ours_kept).sum())}")
    # the official split over each filter's samples: its training set is the first n of the kept ones
    train = {}
    for name, kept in (("official", official_kept), ("preset", ours_kept)):
        n = official_split(int(kept.sum()), args.holdout_fraction, args.sample_fraction)
        train[name] = set(np.flatnonzero(kept)[:n].tolist())
        print(f"{name} filter: trains on {n} samples (steps 0..{max(train[name])} of the collection)")
    print(f"training samples in one split and not the other: {len(train['preset'] - train['official'])} only in "
          f"the preset's, {len(train['official'] - train['preset'])} only in the official's")


if __name__ == "__main__":
    main()
