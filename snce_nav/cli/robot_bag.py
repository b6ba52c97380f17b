"""``snce-nav bag convert-robot BAG OUT``: a bag of a robot's own topics (odom, people, goal_pose, cmd_vel)
-> a demonstration bag that ``train-bc``, ``train-rainbow-offline`` and ``export-minari`` read
(``snce_nav.data.robot_topics``)."""
from __future__ import annotations

import argparse
from pathlib import Path

from snce_nav.flags import add_sim_arguments, sim_config_from_args


def add_convert_robot(subcommands: argparse._SubParsersAction) -> None:
    p = subcommands.add_parser(
        "convert-robot", help="turn a bag of a robot's odom, people, goal_pose and cmd_vel into a demonstration bag",
        description="Episodes are cut at goal changes and where the goal is reached; people velocities are "
                    "estimated as policy_node estimates them; each step's label is the body-frame cmd_vel in "
                    "effect, in the simulator's convention. The robot's and people's sizes, v_pref, dt, "
                    "kinematics and time_limit come from --sim-config / the simulator flags (SimConfig's "
                    "defaults otherwise) and are recorded as the bag's sim_config. Everything skipped is counted.")
    p.add_argument("bag", type=Path, help="the robot's bag (directory or .mcap file)")
    p.add_argument("out", type=Path, help="the demonstration bag to create (a new directory)")
    for role, topic in (("odom", "/odom"), ("people", "/people"), ("goal", "/goal_pose"), ("cmd-vel", "/cmd_vel")):
        p.add_argument(f"--{role}-topic", default=topic, help=f"default {topic}")
    p.add_argument("--cmd-timeout", type=float, default=0.5,
                   help="s: a cmd_vel older than this at a step labels it zero (the base stopped); default 0.5")
    p.add_argument("--max-gap", type=float, default=0.0,
                   help="s between two steps (or to the step's people) beyond which an episode is skipped as "
                        "having a gap (0: 1.5 dt)")
    add_sim_arguments(p)
    p.set_defaults(func=cmd_convert_robot)


def cmd_convert_robot(args: argparse.Namespace) -> int:
    from snce_nav.data.robot_topics import convert_robot_bag

    if args.cmd_timeout <= 0 or args.max_gap < 0:
        raise ValueError("--cmd-timeout must be > 0 and --max-gap >= 0")
    topics = {"odom": args.odom_topic, "people": args.people_topic, "goal": args.goal_topic,
              "cmd_vel": args.cmd_vel_topic}
    result = convert_robot_bag(args.bag, args.out, sim_config_from_args(args), topics=topics,
                               cmd_timeout=args.cmd_timeout, max_gap=args.max_gap or None)
    print(f"snce-nav bag convert-robot: {result.summary()}; wrote {args.out}")
    return 0
