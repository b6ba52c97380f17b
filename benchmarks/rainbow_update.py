"""Speed of one Rainbow update (batch 128, one torch thread): milliseconds per update for vanilla and
Social-NCE, and the dueling head's forward + backward over all 81 actions against the taken action's
row only (`RainbowNetwork.head` vs `head_at`, which the update uses).

The replay holds the transitions of a few hundred free-exploration episodes of the shipped `rainbow`
agent (collected into a temporary bag first, as `train-rainbow-offline` reads them).

    python benchmarks/rainbow_update.py                  # 300 episodes, best of 3 x 40 updates
    python benchmarks/rainbow_update.py --episodes 100 --updates 20

Run it on a quiet machine: another busy process on the 2 cores changes the figures.
"""
from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from snce_nav.jobs.collect import collect
from snce_nav.policies.rainbow_net import RainbowNetwork
from snce_nav.policies.sarl import NUM_ACTIONS
from snce_nav.rl.offline import bag_transitions
from snce_nav.rl.run import RainbowArgs, Run, train_config, update_step
from snce_nav.sim.config import SimConfig


def best_ms(fn, repeats: int, count: int) -> float:
    """The fastest of ``repeats`` timings of ``count`` calls, in ms per call."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(count):
            fn()
        best = min(best, (time.perf_counter() - t0) / count * 1000)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=300, help="exploration episodes in the replay")
    parser.add_argument("--updates", type=int, default=40, help="updates per timing")
    parser.add_argument("--repeats", type=int, default=3, help="timings; the fastest is printed")
    ns = parser.parse_args()
    torch.set_num_threads(1)
    base = RainbowArgs()
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "explore"
        collect(policy_name="rainbow-explore", config=train_config(SimConfig()), episodes=ns.episodes, out_dir=bag,
                progress=False)
        transitions, config, _ = bag_transitions([bag], base.n_step, tuple(range(1, base.horizons + 1)), 1.0,
                                                 np.random.default_rng(0))
        for snce in ("none", "social"):
            args = dataclasses.replace(base, snce=snce, out=Path(tmp) / snce, capacity=len(transitions["action"]),
                                       progress=False)
            run = Run(args, config)
            run.replay.add(transitions)
            for _ in range(5):  # warm-up (the key kernel's compilation, allocator)
                update_step(run, args, 0.0)
            ms = best_ms(lambda: update_step(run, args, 0.0), ns.repeats, ns.updates)
            print(f"update, --snce {snce}: {ms:.1f} ms ({len(transitions['action'])} transitions in the replay)")
    net = RainbowNetwork()
    net.reset_noise(torch.Generator().manual_seed(0))
    h = torch.randn(base.batch_size, net.config.feature_dim, requires_grad=True)
    action = torch.randint(NUM_ACTIONS, (base.batch_size,))
    rows = torch.arange(base.batch_size)
    full = best_ms(lambda: net.head(h)[rows, action].sum().backward(), ns.repeats, ns.updates)
    taken = best_ms(lambda: net.head_at(h, action).sum().backward(), ns.repeats, ns.updates)
    print(f"dueling head, forward + backward, batch {base.batch_size}: all 81 actions {full:.1f} ms, "
          f"the taken action's row {taken:.1f} ms")


if __name__ == "__main__":
    main()
