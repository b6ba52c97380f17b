"""Remote evaluation over Zenoh on loopback: env-steps/s per lane count and placement, and bc-snce's 500 cases.

    .venv/bin/python benchmarks/zenoh_lanes.py                 # the table below, then bc-snce on 500 cases
    .venv/bin/python benchmarks/zenoh_lanes.py --profile b 8   # where the time goes, both processes

Each row starts ``snce-nav serve`` on a free 127.0.0.1 port (as ``evaluate --backend zenoh`` does without
--connect) and evaluates ``--episodes`` test cases of orca through it: ``batched`` is one batched simulator
behind the lanes, ``ros`` is sim_node (+ policy_node) behind the zenoh_bridge. Placement a: the policy runs
in the serve; b: in this process, which sends cmd_vel. Every row also checks that the episodes equal the
in-process ones (``equal``). Prints one JSON object per row, then the bc-snce run (its configuration named),
and exits 1 if any row's episodes differ.

``--profile PLACEMENT LANES`` runs both ends under cProfile and prints, per end, the seconds spent in Zenoh
puts, waiting for the other end, CDR coding, the simulator's steps, the policy and the rest.
"""
from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROWS = [("batched", 1, "a"), ("batched", 1, "b"), ("batched", 8, "a"), ("batched", 8, "b"), ("ros", 1, "a"),
        ("ros", 1, "b")]


def run_row(policy: str, episodes: int, sim: str, lanes: int, placement: str, wrap: tuple[str, ...] = ()) -> dict:
    from snce_nav.eval.rollout import run_episodes
    from snce_nav.policies.registry import make_policy
    from snce_nav.sim.config import SimConfig, phase_seeds
    from snce_nav.zenoh.remote import evaluate_zenoh
    from snce_nav.zenoh.serve_process import ServeProcess

    config = SimConfig()
    seeds = phase_seeds("test", episodes)
    t0 = time.perf_counter()
    serve = ServeProcess.start(config, lanes=lanes, sim=sim, policy=policy if placement == "a" else None,
                               wrap=wrap)
    try:
        records, stats = evaluate_zenoh(policy, config, seeds, connect=serve.endpoint, lanes=lanes,
                                        remote_policy=placement == "b")
    finally:
        serve.stop(grace=30.0)
    total = time.perf_counter() - t0
    ref = run_episodes(make_policy(policy), config, seeds)
    exact = policy.startswith("orca")
    equal = sum(a.outcome == b.outcome and a.steps == b.steps
                and (not exact or (a.ret == b.ret and np.array_equal(a.robot_path, b.robot_path)))
                for a, b in zip(records, ref))
    figures = stats.to_dict()
    return {"policy": policy, "sim": sim, "lanes": lanes, "placement": placement, "episodes": episodes,
            "env_steps": figures["env_steps"], "env_steps_per_s": figures["env_steps_per_s"],
            "episodes_wall_s": figures["wall_s"], "with_startup_s": round(total, 2),
            "equal": f"{equal}/{episodes}" + ("" if exact else " (outcome and steps; torch rounds by batch size)"),
            "dropped": figures["dropped"]["total"], "affected_seeds": figures["affected_seeds"]}


GROUPS = {  # (what, how a profile entry is recognised), cumulative time of the first match
    "zenoh put": lambda f, name: name == "<method 'put' of 'builtins.Publisher' objects>",
    "waiting for the other end": lambda f, name: f.endswith("zenoh/endpoints.py") and name == "wait",
    "cdr coding": lambda f, name: (f.endswith("ros/cdr.py") and "code_" in name)
    or (f.endswith("zenoh/wire.py") and "code_" in name),
    "simulator step": lambda f, name: f.endswith("sim/crowd_sim.py") and name == "step",
    "policy": lambda f, name: name == "act" and "policies" in f,
}


def profile_groups(stats: pstats.Stats) -> dict:
    out = {group: 0.0 for group in GROUPS}
    for (file, _, name), (_, _, tottime, cumtime, _) in stats.stats.items():
        for group, match in GROUPS.items():
            if match(file, name):
                out[group] += tottime if group == "zenoh put" else cumtime
    return {k: round(v, 3) for k, v in out.items()}


def profile(placement: str, lanes: int, episodes: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        serve_prof = Path(tmp) / "serve.prof"
        client = cProfile.Profile()
        client.enable()
        row = run_row("orca", episodes, "batched", lanes, placement, wrap=("-m", "cProfile", "-o", str(serve_prof)))
        client.disable()
        ends = {"client": pstats.Stats(client), "serve": pstats.Stats(str(serve_prof))}
        return {**row, "profile_s": {end: {"total": round(s.total_tt, 3), **profile_groups(s)}
                                     for end, s in ends.items()}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=100, help="orca test cases per row")
    p.add_argument("--bc-episodes", type=int, default=500, help="bc-snce test cases (0: skip)")
    p.add_argument("--bc-lanes", type=int, default=8)
    p.add_argument("--bc-placement", default="a", choices=("a", "b"))
    p.add_argument("--profile", nargs=2, metavar=("PLACEMENT", "LANES"), default=None)
    args = p.parse_args(argv)
    if args.profile is not None:
        print(json.dumps(profile(args.profile[0], int(args.profile[1]), args.episodes)), flush=True)
        return 0
    differ = False
    for sim, lanes, placement in ROWS:
        row = run_row("orca", args.episodes, sim, lanes, placement)
        differ |= not row["equal"].startswith(f"{args.episodes}/")
        print(json.dumps(row), flush=True)
    if args.bc_episodes:
        row = run_row("bc-snce", args.bc_episodes, "batched", args.bc_lanes, args.bc_placement)
        differ |= not row["equal"].startswith(f"{args.bc_episodes}/")
        print(json.dumps(row), flush=True)
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
