"""What a decision at B = 1 costs at the least on this machine, against what it takes now.

For the SARL lookahead (81 actions x N humans through the value network), the Rainbow agent and the imitation
network: the multiply-adds of one decision, counted from the shipped weights' shapes and the rows each layer
sees; the machine's matrix-product rate, measured on the SARL pass's largest product (81 N x 150 by 150 x 100)
with torch's default threads and with one; the time of one framework call on a tiny tensor; and the measured
decision (``policy.act``) and network pass, p50 over ``--repeats`` calls on one observation of a test case.

The floors printed are lower bounds, not predictions: ``arithmetic`` = 2 x multiply-adds / the measured product
rate (every layer as fast as the largest product, no other work); ``calls`` = the network pass's framework calls
x the time of one call on a tiny tensor (no arithmetic); ``floor`` = their sum, as the calls run one after the
other. A decision target below ``floor`` cannot be met without changing the arithmetic (fewer or cheaper
operations) or leaving the framework.

    python benchmarks/decision_floor.py [--json FILE]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from snce_nav.policies import single  # noqa: E402
from snce_nav.policies.registry import make_policy  # noqa: E402
from snce_nav.sim.config import SimConfig  # noqa: E402
from snce_nav.sim.crowd_sim import CrowdSim  # noqa: E402

ACTIONS = 81


def p50_ms(fn, repeats: int) -> float:
    for _ in range(max(10, repeats // 10)):
        fn()
    waits = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        waits.append(time.perf_counter() - t0)
    return float(np.percentile(waits, 50)) * 1e3


def shapes(policy) -> dict[str, tuple[int, int]]:
    """(out, in) of every linear layer of the policy's network (noisy layers: their means)."""
    return {name[:-len(".weight")]: tuple(t.shape) for name, t in single.Weights(policy.model).tensors.items()
            if name.endswith(".weight")}


def multiply_adds(layers: dict[str, tuple[int, int]], rows_of, humans: int) -> int:
    """Multiply-adds of one pass; the first attention layer's second half (the mean embedding, the same for every
    human) runs once per group of humans, as the one-observation path computes it."""
    total = 0
    for name, (out, inp) in layers.items():
        rows = rows_of(name)
        if name.endswith("attention.0"):
            total += out * (inp // 2) * (rows + rows // humans)
        else:
            total += out * inp * rows
    return total


def observation(config: SimConfig, policy):
    sim = CrowdSim(config)
    policy.reset(config, 1)
    obs = sim.reset([1000])
    for _ in range(5):
        obs, _ = sim.step(policy.act(obs))
    return obs


def product_rate(rows: int, repeats: int) -> float:
    """GFLOP/s of a (rows x 150) @ (150 x 100) float32 product, p50."""
    a, w = torch.randn(rows, 150), torch.randn(100, 150)
    with torch.inference_mode():
        ms = p50_ms(lambda: F.linear(a, w), repeats)
    return 2 * rows * 150 * 100 / (ms * 1e-3) / 1e9


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2000)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    config = SimConfig()
    humans = config.human_num
    threads = torch.get_num_threads()
    rate = {threads: product_rate(ACTIONS * humans, args.repeats)}
    torch.set_num_threads(1)
    rate[1] = product_rate(ACTIONS * humans, args.repeats)
    torch.set_num_threads(threads)
    tiny = torch.randn(1, 4)
    with torch.inference_mode():
        call_ms = p50_ms(lambda: torch.relu(tiny), args.repeats)
    best_rate = max(rate.values())

    out = {"torch_threads": threads, "product_gflops": {str(k): round(v, 1) for k, v in rate.items()},
           "tiny_call_ms": round(call_ms, 5), "load_average": [round(x, 2) for x in os.getloadavg()], "policies": {}}
    # rows each layer sees in one decision: per (action, human), per action, per human, or once
    per_row = {
        "sarl": lambda n: ACTIONS * (1 if n.startswith("mlp3") else humans),
        "rainbow-snce": lambda n: humans if n.startswith("interaction") else 1,
        "bc-snce": lambda n: humans if n.split(".")[1] in ("mlp1", "attention_e", "attention_out", "mlp2") else 1,
    }
    for name, rows_of in per_row.items():
        policy = make_policy(name)
        obs = observation(config, policy)
        layers = shapes(policy)
        macs = multiply_adds(layers, rows_of, humans)
        decision = p50_ms(lambda: policy.act(obs), args.repeats if name != "sarl" else args.repeats // 4)
        calls = _calls_per_pass(name, policy, obs)
        arithmetic = 2 * macs / (best_rate * 1e9) * 1e3
        out["policies"][name] = {"multiply_adds": macs, "decision_p50_ms": round(decision, 4),
                                 "framework_calls_per_pass": calls,
                                 "floor_arithmetic_ms": round(arithmetic, 4),
                                 "floor_calls_ms": round(calls * call_ms, 4),
                                 "floor_ms": round(arithmetic + calls * call_ms, 4)}
    print(f"torch threads {threads}; matrix product {rate[threads]:.0f} GFLOP/s ({rate[1]:.0f} on one thread); "
          f"one tiny call {call_ms * 1e3:.1f} us; load {out['load_average']}")
    for name, row in out["policies"].items():
        print(f"{name:13s} {row['multiply_adds'] / 1e6:7.2f} M multiply-adds  decision p50 {row['decision_p50_ms']:.3f} ms"
              f"  floors: arithmetic {row['floor_arithmetic_ms']:.3f} ms, {row['framework_calls_per_pass']} calls "
              f"{row['floor_calls_ms']:.3f} ms; floor {row['floor_ms']:.3f} ms")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


def _calls_per_pass(name: str, policy, obs) -> int:
    """Calls into compiled code (torch's and numpy's functions and methods) in one decision (SARL: its lookahead's
    value pass and the states it is built from), counted with ``sys.setprofile``."""
    count = 0

    def hook(frame, event, arg):
        nonlocal count
        count += event == "c_call"

    run = (lambda: policy.action_values(obs)) if name == "sarl" else (lambda: policy.act(obs))
    sys.setprofile(hook)
    try:
        run()
    finally:
        sys.setprofile(None)
    return count


if __name__ == "__main__":
    sys.exit(main())
