"""``snce-nav``: the project's one command line (evaluate, collect, bench, train-*, ...)."""
from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path
from typing import Sequence

from snce_nav.errors import SnceNavError
from snce_nav.flags import add_sim_arguments, sim_config_from_args
from snce_nav.jobs.evaluate import BACKENDS
from snce_nav.jobs.sweep import add_ray_argument
from snce_nav.sim.config import Phase

DEFAULT_POLICY = "orca"
# What a user's mistake raises (a bad file, field, name, or a graph that does not answer): printed as one line
# (the message names the file, field or node) with exit status 2. ValueError: the checkpoint and argument
# checks of the learning modules; OSError: a file the command could not open or write.
USER_ERRORS = (SnceNavError, ValueError, OSError)
# Subcommands that live with their algorithm (learn/*.py), each module exposing register(subparsers).
# They import torch, so they are imported only when asked for (or for the full --help).
PLUGIN_COMMANDS = {"train-sarl": "snce_nav.rl.sarl", "train-bc": "snce_nav.learn.bc", "train-dagger": "snce_nav.learn.dagger",
                   "reproduce": "snce_nav.studies.cli", "eval-checkpoints": "snce_nav.studies.eval_checkpoints",
                   "train-rainbow": "snce_nav.rl.train", "serve": "snce_nav.cli.serve",
                   "export-minari": "snce_nav.rl.minari_export", "train-rainbow-offline": "snce_nav.rl.offline",
                   "bag": "snce_nav.cli.bag", "ship": "snce_nav.studies.ship"}


def add_episode_arguments(p: argparse.ArgumentParser, episodes: int, phase: str) -> None:
    p.add_argument("--policy", default=DEFAULT_POLICY, help="policy name (see `snce-nav policies`)")
    p.add_argument("--checkpoint", type=Path, default=None, help="checkpoint (state_dict) for the policy")
    p.add_argument("--episodes", type=int, default=episodes, help="number of episodes (cases)")
    p.add_argument("--phase", default=phase, choices=[x.value for x in Phase], help="case set")
    p.add_argument("--seed-offset", type=int, default=None,
                   help="first case seed (default: CrowdNav's offset of the phase: val 0, test 1000, train 2000)")
    p.add_argument("--batch-size", type=int, default=500, help="episodes simulated at once")
    add_sim_arguments(p)


# ---------------------------------------------------------------------------------------- jobs
def backend_from_args(args: argparse.Namespace):
    """The evaluation backend that --backend names, with its own flags."""
    from snce_nav.jobs.evaluate import InProcess, RosBackend, ZenohBackend

    if args.backend != "ros" and args.interface != "crowd_state":
        raise ValueError("--interface standard goes with --backend ros (the ROS graph's nodes)")
    if args.backend != "zenoh" and (args.zenoh_config is not None or args.domain_id != 0):
        raise ValueError("--zenoh-config and --domain-id go with --backend zenoh")
    if args.backend == "ros":
        sensor = {"people_noise": args.people_noise, "people_range": args.people_range,
                  "people_dropout": args.people_dropout}
        if args.interface != "standard" and any(sensor.values()):
            raise ValueError("--people-noise/--people-range/--people-dropout need --interface standard")
        if args.noise and args.interface != "crowd_state":
            raise ValueError("--noise goes with --interface crowd_state (noise on the simulator's actions)")
        return RosBackend(attach=args.ros_attach, interface=args.interface,
                          sensor=sensor if args.interface == "standard" else None, noise=args.noise,
                          noise_seed=args.noise_seed)
    if args.noise or args.noise_seed:
        raise ValueError("--noise/--noise-seed go with --backend ros (in process: snce-nav collect --noise)")
    if args.backend == "zenoh":
        return ZenohBackend(connect=args.connect, remote_policy=args.remote_policy, lanes=args.lanes,
                            zenoh_config=args.zenoh_config, domain_id=args.domain_id)
    return InProcess(batch_size=args.batch_size)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from snce_nav.jobs.evaluate import evaluate

    evaluate(policy=args.policy, config=sim_config_from_args(args), episodes=args.episodes, phase=args.phase,
             seed_offset=args.seed_offset, checkpoint=args.checkpoint, backend=backend_from_args(args),
             progress=not args.no_progress, record=args.record, json_path=args.json, plot_path=args.plot)
    return 0


def cmd_collect(args: argparse.Namespace) -> int:
    from snce_nav.jobs.collect import collect, collect_shard, collect_sharded

    if args.shard is not None:
        print(json.dumps(collect_shard(args.out, args.shard), indent=2))
        return 0
    settings = dict(policy_name=args.policy, checkpoint=args.checkpoint, config=sim_config_from_args(args),
                    episodes=args.episodes, phase=args.phase, seed_offset=args.seed_offset, noise=args.noise,
                    noise_seed=args.noise_seed, noise_stream=args.noise_stream, out_dir=args.out,
                    batch_size=args.batch_size,
                    progress=not args.no_progress)
    if args.shards is not None or args.ray is not None:
        out = collect_sharded(shards=args.shards or 1, parallel=args.jobs, ray=args.ray, **settings)
    else:
        out = collect(**settings)
    print(json.dumps(out, indent=2))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from snce_nav.jobs.bench import format_bench, run_bench, write_bench

    result = run_bench(repeats=args.repeats, process_runs=args.process_runs)
    print(format_bench(result))
    if args.json is not None:
        write_bench(result, args.json)
        print(f"wrote {args.json}")
    return 0


def cmd_build_kernels(args: argparse.Namespace) -> int:
    from snce_nav.sim.kernel_build import build_kernels

    return build_kernels(force=args.force, optional=args.optional)


def cmd_policies(args: argparse.Namespace) -> int:
    from snce_nav.policies.registry import available_policies

    print("\n".join(available_policies()))
    return 0


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="snce-nav", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("evaluate", help="closed-loop evaluation on CrowdNav's cases, printed as a table")
    add_episode_arguments(p, episodes=500, phase="test")
    p.add_argument("--backend", default="inproc", choices=BACKENDS, help="where episodes run")
    p.add_argument("--json", type=Path, default=None,
                   help="write the metrics here (the summary and every episode: seed, outcome, time, return, ...)")
    p.add_argument("--plot", type=Path, default=None, help="draw some episodes' trajectories to this PNG")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--ros-attach", action="store_true",
                   help="ros backend: use the sim_node/policy_node already running in this ROS environment")
    p.add_argument("--interface", default="crowd_state", choices=["crowd_state", "standard"],
                   help="ros backend: what policy_node reads: sim_node's CrowdState, or the standard robot topics "
                        "(odom, goal_pose, people; body-frame cmd_vel)")
    p.add_argument("--people-noise", type=float, default=0.0,
                   help="ros backend, standard interface: std (m) of the noise on the people positions published")
    p.add_argument("--people-range", type=float, default=0.0,
                   help="ros backend, standard interface: people beyond this distance (m) are not seen (0: all)")
    p.add_argument("--people-dropout", type=float, default=0.0,
                   help="ros backend, standard interface: probability a person is missing from a people message")
    p.add_argument("--connect", default=None, metavar="ENDPOINT",
                   help="zenoh backend: the `snce-nav serve` to use, e.g. tcp/HOST:7447 (default: start one here)")
    p.add_argument("--remote-policy", action="store_true",
                   help="zenoh backend: run the policy here and send cmd_vel (default: next to the simulator)")
    p.add_argument("--lanes", type=int, default=1, help="zenoh backend: episodes run at once (serve's lanes)")
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                   help="zenoh backend: JSON5 Zenoh client config (TLS, user/password; its connect endpoints "
                        "when --connect is not given)")
    p.add_argument("--domain-id", type=int, default=0,
                   help="zenoh backend: the ROS domain id of the rmw_zenoh keys (the serve's --domain-id)")
    p.add_argument("--record", type=Path, default=None,
                   help="also record the episodes to this rosbag2 directory (ros: recorder_node; inproc: the writer)")
    p.add_argument("--noise", type=float, default=0.0,
                   help="ros backend: policy_node's action_noise: executed command = policy's + U(-noise, noise) "
                        "per axis, the clean one on expert/cmd_vel (recorded as the label), as collect --noise --noise-stream episode")
    p.add_argument("--noise-seed", type=int, default=0, help="ros backend: policy_node's noise_seed")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("collect", help="record demonstration episodes to a rosbag2 (MCAP) bag")
    add_episode_arguments(p, episodes=100, phase="train")
    p.add_argument("--noise", type=float, default=0.0,
                   help="executed action = policy action + U(-noise, noise) per axis; the clean one is the label")
    p.add_argument("--noise-seed", type=int, default=0, help="seed of the exploration noise")
    p.add_argument("--noise-stream", default="batch", choices=["batch", "episode"],
                   help="how the noise is drawn: batch (one stream per batch of --batch-size episodes, unclipped; the "
                        "shipped datasets') or episode (each episode's own, speed limited to v_pref: what policy_node's "
                        "action_noise draws in the ROS graph)")
    p.add_argument("--out", type=Path, required=True, help="bag directory to create")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--shards", type=int, default=None,
                   help="N bags OUT/shard_000 ... (plan: OUT/shards.json), collected as N runs of the sweep runner")
    p.add_argument("--jobs", type=int, default=2, help="with --shards: shards collected at a time here")
    p.add_argument("--shard", type=int, default=None, help="collect only this shard of OUT/shards.json (what each "
                                                           "run of --shards does; the settings are the plan's)")
    add_ray_argument(p, "the shards")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("bench", help="simulator and evaluation throughput")
    p.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    p.add_argument("--repeats", type=int, default=3, help="runs per in-process figure (median reported)")
    p.add_argument("--process-runs", type=int, default=5,
                   help="whole-process runs of `snce-nav evaluate --policy orca` timed (median reported; 0: skip)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("build-kernels",
                       help="compile the ORCA kernels ahead of time into the kernel cache (faster start-up)")
    p.add_argument("--force", action="store_true", help="build again even if the cache has the current kernels")
    p.add_argument("--optional", action="store_true",
                   help="a failed build (no C compiler) is not an error: one line, exit 0, numba's JIT is used")
    p.set_defaults(func=cmd_build_kernels)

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
    except USER_ERRORS as exc:  # bad input: one clear line, no traceback
        print(f"snce-nav {args.command}: error: {' '.join(str(exc).split()) or type(exc).__name__}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
