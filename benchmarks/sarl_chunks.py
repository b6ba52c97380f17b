"""How many candidate states the SARL lookahead gives its value network per call, at B = 500.

The lookahead scores 81 candidate next states per episode: 40,500 states, 202,500 human rows at B = 500. Each
layer's activations of a chunk of 16,384 states are some 50 MB (out of every cache); of 1,024 states, 3 MB.
For each chunk size this times ``SarlPolicy.action_values`` on the first observation of the 500 test cases
(median of --repeats, torch at --threads) and compares the values with the first chunk size's: a matrix
product's rows are summed by kernels that depend on where a row falls in its chunk, so the values differ in
float32's last digits (the largest difference is printed) and the decisions (the best action per episode)
must not change. Exits 1 if a decision changes.

    python benchmarks/sarl_chunks.py --json docs/results/sarl-chunks.json
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from snce_nav.policies import sarl  # noqa: E402
from snce_nav.sim.config import SimConfig, phase_seeds  # noqa: E402
from snce_nav.sim.crowd_sim import CrowdSim  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--chunks", type=int, nargs="+", default=[16384, 4096, 2048, 1024, 512, 256])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    config = SimConfig()
    obs = CrowdSim(config).reset(phase_seeds("test", 500))
    policy = sarl.load_sarl()
    policy.reset(config, obs.batch_size)
    chosen = sarl._LOOKAHEAD_CHUNK
    rows, same = [], True
    for threads in args.threads:
        torch.set_num_threads(threads)
        reference = None
        for chunk in args.chunks:
            sarl._LOOKAHEAD_CHUNK = chunk
            values, _ = policy.action_values(obs)
            times = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                policy.action_values(obs)
                times.append(time.perf_counter() - t0)
            reference = values if reference is None else reference
            changed = int((values.argmax(1) != reference.argmax(1)).sum())
            same &= changed == 0
            rows.append({"threads": threads, "chunk_states": chunk, "ms": round(statistics.median(times) * 1e3, 1),
                         "largest_value_difference": float(np.abs(values - reference).max()),
                         "decisions_changed": changed})
            print(f"threads {threads} chunk {chunk:>6}: {rows[-1]['ms']:8.1f} ms per lookahead of 500 episodes; "
                  f"values within {rows[-1]['largest_value_difference']:.1e} of the first chunk size's, "
                  f"{changed} decisions changed", flush=True)
    sarl._LOOKAHEAD_CHUNK = chosen
    if args.json is not None:
        args.json.write_text(json.dumps({"command": f"python benchmarks/sarl_chunks.py --json {args.json}",
                                         "chosen_chunk_states": chosen, "cpus": os.cpu_count(),
                                         "load_average": [round(x, 2) for x in os.getloadavg()], "chunks": rows},
                                        indent=1) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
