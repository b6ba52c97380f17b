"""``snce-nav bag``: tools for rosbag2 bags (MCAP), one subcommand each.

- ``snce-nav bag reindex BAG``: rewrite a crashed bag (no MCAP summary/footer, no metadata.yaml) from its
  readable records, with summary and metadata.yaml, so that every reader opens it; the original files are
  kept as ``*.orig`` (``snce_nav.data.repair``). Like ``ros2 bag reindex``, for a bag directory.
- ``snce-nav bag info BAG``: what the bag holds as a dataset, in the style of ``ros2 bag info``: storage,
  files and SHA-256 checksums, topics with types and counts, episodes, outcomes, steps, labels and
  exploration noise, the simulator configuration (``snce_nav.data.info``; ``--json`` for the dict).

Each subcommand is one ``add_<name>(subcommands)`` below; ``register`` adds the group to ``snce-nav``.
"""
from __future__ import annotations

import argparse
from pathlib import Path


def add_reindex(subcommands: argparse._SubParsersAction) -> None:
    p = subcommands.add_parser("reindex", help="rewrite a crashed bag whole (summary, footer, metadata.yaml) from its "
                                               "readable records; the originals are kept as *.orig")
    p.add_argument("bag", type=Path, help="the bag directory")
    p.set_defaults(func=cmd_reindex)


def cmd_reindex(args: argparse.Namespace) -> int:
    from snce_nav.data.repair import reindex_bag

    result = reindex_bag(args.bag)
    print(f"snce-nav bag reindex: {result.summary()}")
    return 0


def add_info(subcommands: argparse._SubParsersAction) -> None:
    p = subcommands.add_parser("info", help="what a bag holds as a dataset: episodes, outcomes, steps, labels and "
                                            "noise, topics and counts, simulator configuration, checksums")
    p.add_argument("bag", type=Path, help="the bag directory (or .mcap file)")
    p.add_argument("--json", action="store_true", help="print it as JSON")
    p.set_defaults(func=cmd_info)


def cmd_info(args: argparse.Namespace) -> int:
    import json

    from snce_nav.data.info import bag_info, format_info

    info = bag_info(args.bag)
    print(json.dumps(info, indent=1) if args.json else format_info(info))
    return 0


from snce_nav.cli.robot_bag import add_convert_robot  # noqa: E402

SUBCOMMANDS = (add_convert_robot, add_info, add_reindex)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("bag", help="rosbag2 bag tools (reindex a crashed recording)",
                              description=__doc__.split("\n\nEach subcommand")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    subcommands = p.add_subparsers(dest="bag_command", metavar="SUBCOMMAND", required=True)
    for add in SUBCOMMANDS:
        add(subcommands)
