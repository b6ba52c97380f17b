"""``snce-nav``: the project's one command line (evaluate, collect, bench, train-*, ...)."""
from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path
from typing import Sequence

from snce_nav.sim.config import Phase, SimConfig, phase_seeds

DEFAULT_POLICY = "orca"
# Subcommands that live with their algorithm (learn/*.py), each module exposing register(subparsers).
# They import torch, so they are imported only when asked for (or for the full --help).
PLUGIN_COMMANDS = {"train-sarl": "snce_nav.learn.sarl_rl", "train-bc": "snce_nav.learn.bc",
                   "reproduce": "snce_nav.learn.reproduce", "eval-checkpoints": "snce_nav.learn.eval_runs"}


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    """Simulator options shared by every command that runs episodes."""
    g = p.add_argument_group("simulator")
    g.add_argument("--human-num", type=int, default=SimConfig.human_num, help="number of humans")
    g.add_argument("--scenario", default=SimConfig.scenario.value, help="circle_crossing | square_crossing")
    g.add_argument("--robot-visible", action="store_true", help="humans react to the robot")
    g.add_argument("--kinematics", default=SimConfig.kinematics.value, help="holonomic | unicycle")
    g.add_argument("--randomize-attributes", action="store_true",
                   help="humans' v_pref ~ U[0.5, 1.5] and radius ~ U[0.3, 0.5]")
    g.add_argument("--sim-config", type=Path, default=None,
                   help="YAML/JSON file of SimConfig fields (command-line options above override it)")


def sim_config_from_args(args: argparse.Namespace) -> SimConfig:
    fields: dict = {}
    if args.sim_config is not None:
        text = args.sim_config.read_text()
        if args.sim_config.suffix in (".yaml", ".yml"):
            import yaml
            fields.update(yaml.safe_load(text) or {})
        else:
            fields.update(json.loads(text))
    fields.update(human_num=args.human_num, scenario=args.scenario, kinematics=args.kinematics)
    if args.robot_visible:
        fields["robot_visible"] = True
    if args.randomize_attributes:
        fields["randomize_attributes"] = True
    return SimConfig.from_dict(fields)


def add_episode_arguments(p: argparse.ArgumentParser, episodes: int, phase: str) -> None:
    p.add_argument("--policy", default=DEFAULT_POLICY, help="policy name (see `snce-nav policies`)")
    p.add_argument("--checkpoint", type=Path, default=None, help="checkpoint (state_dict) for the policy")
    p.add_argument("--episodes", type=int, default=episodes, help="number of episodes (cases)")
    p.add_argument("--phase", default=phase, choices=[x.value for x in Phase], help="case set")
    p.add_argument("--seed-offset", type=int, default=None,
                   help="first case seed (default: CrowdNav's offset of the phase: val 0, test 1000, train 2000)")
    p.add_argument("--batch-size", type=int, default=500, help="episodes simulated at once")
    add_sim_arguments(p)


# ---------------------------------------------------------------------------------------- evaluate
def cmd_evaluate(args: argparse.Namespace) -> int:
    from snce_nav.eval.metrics import summarize
    from snce_nav.eval.report import format_table, write_json
    from snce_nav.eval.runner import run_episodes
    from snce_nav.policies.registry import make_policy

    if args.backend not in ("inproc", "ros"):
        print(f"error: backend '{args.backend}' is not available yet (only 'inproc' and 'ros'); "
              "the Zenoh backend comes with the Zenoh bridge", file=sys.stderr)
        return 2
    config = sim_config_from_args(args)
    seeds = phase_seeds(args.phase, args.episodes, args.seed_offset)
    ros_figures = None
    if args.backend == "ros":  # sim_node and policy_node as processes, episodes through the reset service
        from snce_nav.ros.evaluate import evaluate_ros

        records, ros_stats = evaluate_ros(args.policy, config, seeds, phase=args.phase, checkpoint=args.checkpoint,
                                          attach=args.ros_attach, progress=not args.no_progress,
                                          record=args.record)
        ros_figures = ros_stats.to_dict()
        print(f"ros: {ros_figures['env_steps_per_s']:.0f} env-steps/s in lockstep; policy decision latency "
              f"p50 {ros_figures['policy_node'].get('latency_p50_ms') or float('nan'):.3f} ms, "
              f"p99 {ros_figures['policy_node'].get('latency_p99_ms') or float('nan'):.3f} ms")
    else:
        policy = make_policy(args.policy, args.checkpoint)
        records = run_episodes(policy, config, seeds, batch_size=args.batch_size, phase=args.phase,
                               progress=not args.no_progress)
        if args.record is not None:
            from snce_nav.data import write_episodes

            write_episodes(args.record, records, {"generator": "snce-nav evaluate", "policy": args.policy,
                                                  "phase": args.phase, "sim_config": config.to_dict()},
                           kinematics=config.kinematics.value)
    summary = summarize(records, discomfort_dist=config.discomfort_dist)
    summary_meta = {"policy": args.policy, "phase": args.phase, "seeds": [seeds[0], seeds[-1]] if seeds else [],
                    "backend": args.backend, "sim_config": config.to_dict()}
    if ros_figures is not None:
        summary_meta["ros"] = ros_figures
    title = f"{args.policy} on {len(records)} {args.phase} cases (seeds {seeds[0]}-{seeds[-1]})"
    print(format_table(summary, title=title))
    if args.json is not None:
        write_json({**summary_meta, **summary}, args.json)
        print(f"wrote {args.json}")
    if args.record is not None:
        print(f"recorded {len(records)} episodes to {args.record}")
    if args.plot is not None:
        from snce_nav.eval.plot import plot_episodes
        plot_episodes(records, args.plot, title=title)
        print(f"wrote {args.plot}")
    return 0


# ---------------------------------------------------------------------------------------- collect
def cmd_collect(args: argparse.Namespace) -> int:
    from snce_nav.data.collect import collect

    config = sim_config_from_args(args)
    out = collect(policy_name=args.policy, checkpoint=args.checkpoint, config=config, episodes=args.episodes,
                  phase=args.phase, seed_offset=args.seed_offset, noise=args.noise, noise_seed=args.noise_seed,
                  out_dir=args.out, batch_size=args.batch_size, progress=not args.no_progress)
    print(json.dumps(out, indent=2))
    return 0


# ---------------------------------------------------------------------------------------- bench
def cmd_bench(args: argparse.Namespace) -> int:
    from snce_nav.eval.bench import format_bench, run_bench, write_bench

    result = run_bench(repeats=args.repeats)
    print(format_bench(result))
    if args.json is not None:
        write_bench(result, args.json)
        print(f"wrote {args.json}")
    return 0


def cmd_policies(args: argparse.Namespace) -> int:
    from snce_nav.policies.registry import available_policies

    print("\n".join(available_policies()))
    return 0


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="snce-nav", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("evaluate", help="closed-loop evaluation on CrowdNav's cases, printed as a table")
    add_episode_arguments(p, episodes=500, phase="test")
    p.add_argument("--backend", default="inproc", choices=["inproc", "ros", "zenoh"], help="where episodes run")
    p.add_argument("--json", type=Path, default=None, help="write the metrics (DESIGN.md contract) here")
    p.add_argument("--plot", type=Path, default=None, help="draw some episodes' trajectories to this PNG")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--ros-attach", action="store_true",
                   help="ros backend: use the sim_node/policy_node already running in this ROS environment")
    p.add_argument("--record", type=Path, default=None,
                   help="also record the episodes to this rosbag2 directory (ros: recorder_node; inproc: the writer)")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("collect", help="record demonstration episodes to a rosbag2 (MCAP) bag")
    add_episode_arguments(p, episodes=100, phase="train")
    p.add_argument("--noise", type=float, default=0.0,
                   help="executed action = policy action + U(-noise, noise) per axis; the clean one is the label")
    p.add_argument("--noise-seed", type=int, default=0, help="seed of the exploration noise")
    p.add_argument("--out", type=Path, required=True, help="bag directory to create")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("bench", help="simulator and evaluation throughput")
    p.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    p.add_argument("--repeats", type=int, default=3, help="runs per figure (median reported)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("policies", help="list the policy names")
    p.set_defaults(func=cmd_policies)

    words = list(sys.argv[1:] if argv is None else argv)
    requested = next((w for w in words if not w.startswith("-")), None)
    for name, module in PLUGIN_COMMANDS.items():
        if requested not in (None, name):
            sub.add_parser(name, help=f"(see `snce-nav {name} --help`)")
            continue
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:  # an algorithm not written yet must not break the rest
            if exc.name is None or not module.startswith(exc.name):
                raise
            continue
        mod.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:  # bad input: one clear line, no traceback
        print(f"snce-nav {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
