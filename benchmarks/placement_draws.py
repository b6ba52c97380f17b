"""How many draws does placing one human take? The bound on the placement loops, checked against the cases.

CrowdNav's case generator redraws a human's start (and, in square crossing, its goal) until it keeps its
distance to everyone placed before; ``snce_nav.sim.scenarios`` stops after ``MAX_PLACEMENT_DRAWS`` draws and
raises ``ScenarioError``. This counts the draws of every placement loop over the cases of each crowd size
and scenario and prints the largest count, so the bound can be seen to sit far above any case CrowdNav
places (the bound changes no such case) and the crowd sizes that do not fit can be seen to stop.

    python benchmarks/placement_draws.py                    # seeds 0-1999, 5-20 humans, both scenarios
    python benchmarks/placement_draws.py --seeds 500 --humans 5 10 24
"""
from __future__ import annotations

import argparse
import time

from snce_nav.sim import scenarios
from snce_nav.sim.config import Scenario, SimConfig
from snce_nav.sim.errors import ScenarioError


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=2000, help="cases per crowd size (seeds 0..N-1)")
    parser.add_argument("--humans", type=int, nargs="+", default=[5, 10, 15, 20])
    args = parser.parse_args()
    counts: list[int] = []
    original = scenarios.placement_draws

    def counting(config, seed, human):
        n = 0
        for n in original(config, seed, human):
            counts.append(n + 1)
            yield n
    scenarios.placement_draws = counting
    print(f"bound: {scenarios.MAX_PLACEMENT_DRAWS} draws per human")
    for scenario in Scenario:
        for humans in args.humans:
            config = SimConfig(human_num=humans, scenario=scenario)
            worst, failed, start = 0, 0, time.perf_counter()
            for seed in range(args.seeds):
                counts.clear()
                try:
                    scenarios.generate_scenario(config, seed)
                except ScenarioError:
                    failed += 1
                worst = max(worst, max(counts, default=0))
            print(f"{scenario.value:16s} {humans:3d} humans: most draws for one human {worst:6d}; "
                  f"{failed} of {args.seeds} cases refused; {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
