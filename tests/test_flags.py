"""Command-line flags from dataclasses (snce_nav/flags.py): the subcommands keep their flags and defaults."""
import argparse
from dataclasses import dataclass
from pathlib import Path

import pytest

from snce_nav.cli.main import build_parser
from snce_nav.flags import add_flags, flag, flag_values
from snce_nav.policies.sarl import DEFAULT_CHECKPOINT
from snce_nav.sim.config import Scenario, SimConfig


def flags_of(command: str) -> dict[tuple[str, ...], object]:
    """{option strings: default} of every option of a subcommand (positionals and -h left out)."""
    parser = build_parser([command])
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    return {tuple(a.option_strings): a.default for a in sub._actions
            if a.option_strings and not isinstance(a, argparse._HelpAction)}


OLD_TRAIN_BC_DEFAULTS = {
    "data": Path("data/demos"), "method": "social", "demos": 5000, "successful_only": True, "encoder": "sarl",
    "horizon": "1-4", "weight": 0.1, "temperature": 0.1, "across_horizons": True, "epochs": 200, "lr": 0.001,
    "lr_schedule": "cosine", "batch_size": 128, "checkpoint_every": 5, "seed": 0, "out": Path("runs/bc"),
    "eval_last": 10, "eval_episodes": 500, "eval_phase": "test", "threads": 1, "fused": True, "progress": True,
}


def test_train_bc_keeps_its_flags_and_defaults():
    """train-bc's flags are "given only" (a --preset fills what is not given); with neither, a run is what it
    always was: every old flag still exists and resolves to its old default."""
    from snce_nav.learn.bc_config import BCArgs
    from snce_nav.learn.presets import resolve

    flags = flags_of("train-bc")
    assert flags.pop(("--preset",)) is None
    assert set(flags.values()) == {argparse.SUPPRESS}
    for name in OLD_TRAIN_BC_DEFAULTS:
        dashed = "--" + name.replace("_", "-")
        assert any(dashed in option for option in flags), dashed
    ns = build_parser(["train-bc"]).parse_args(["train-bc"])
    args = resolve(ns.preset, flag_values(BCArgs, ns))
    assert {name: getattr(args, name) for name in OLD_TRAIN_BC_DEFAULTS} == OLD_TRAIN_BC_DEFAULTS
    given = build_parser(["train-bc"]).parse_args(["train-bc", "--preset", "official", "--seed", "7"])
    assert resolve(given.preset, flag_values(BCArgs, given)).seed == 7


def test_train_sarl_keeps_its_flags_and_defaults():
    assert flags_of("train-sarl") == {
        ("--checkpoint",): str(DEFAULT_CHECKPOINT), ("--plot",): None, ("--seed",): 0, ("--threads",): 1,
        ("--il-episodes",): 3000, ("--il-epochs",): 50, ("--il-lr",): 0.01, ("--orca-safety-space",): 0.15,
        ("--il-checkpoint",): None, ("--save-il",): None, ("--rl-episodes",): 10000, ("--rl-lr",): 0.001,
        ("--optimizer",): "sgd", ("--momentum",): 0.9,
        ("--update",): "autograd",  # added with the fused update; the default is the shipped expert's
        ("--batch-size",): 100, ("--batches-per-episode",): 20,
        ("--targets",): "sample", ("--capacity",): 100000, ("--epsilon-start",): 0.5, ("--epsilon-end",): 0.1,
        ("--epsilon-decay-episodes",): 4000, ("--target-update-episodes",): 50, ("--val-every",): 1000,
        ("--val-episodes",): 100, ("--test-episodes",): 500, ("--parallel-envs",): 50, ("--lookahead",): "oracle",
        ("--quick",): False, ("--no-progress",): False,
        ("--kinematics",): "holonomic",  # added with sarl-unicycle; every earlier flag and default kept
    }


def test_reproduce_keeps_its_flags_and_defaults_and_gains_the_index():
    flags = flags_of("reproduce")
    old = {
        ("--data",): "data/demos/sarl_train_10k", ("--runs",): "runs/reproduce", ("--results",): "docs/results",
        ("--index",): "docs/results", ("--epochs",): 200, ("--weight",): 0.1,
        ("--temperature",): 0.1, ("--methods",): None, ("--demos",): None, ("--lr-schedule",): None,
        ("--encoder",): None, ("--jobs",): 2, ("--ship",): False,
    }
    assert {k: flags[k] for k in old} == old
    assert flags[("--seeds",)] == [0, 1, 2, 3, 4]  # at least five seeds per row
    assert flags[("--preset",)] is None
    ns = build_parser(["reproduce"]).parse_args(["reproduce", "bc-table", "--seeds", "3", "4", "--methods",
                                                 "vanilla", "social", "--demos", "3500", "--encoder", "absolute"])
    assert (ns.seeds, ns.methods, ns.demos, ns.encoder) == ([3, 4], ["vanilla", "social"], 3500, "absolute")
    with pytest.raises(SystemExit):
        build_parser(["reproduce"]).parse_args(["reproduce", "bc-table", "--lr-schedule", "step"])


@dataclass
class Example:
    path: Path = flag(Path("out"), "where it goes")
    count: int = flag(3, "how many")
    on: bool = flag(True, "switched on unless --no-on")
    off: bool = flag(False, "switched off unless --off")
    name: str | None = flag(None, "a name")
    sizes: list[float] = flag(default_factory=lambda: [0.5, 1.0], help="sizes")
    kind: Scenario = flag(Scenario.CIRCLE_CROSSING, "an enum's values are the choices")


def test_a_dataclass_becomes_flags_with_its_defaults_types_and_help():
    parser = argparse.ArgumentParser()
    assert add_flags(parser, Example) == ["path", "count", "on", "off", "name", "sizes", "kind"]
    assert Example(**flag_values(Example, parser.parse_args([]))) == Example(kind="circle_crossing")
    ns = parser.parse_args(["--path", "a/b", "--count", "7", "--no-on", "--off", "--name", "x", "--sizes", "2", "3",
                            "--kind", "square_crossing"])
    assert flag_values(Example, ns) == {"path": Path("a/b"), "count": 7, "on": False, "off": True, "name": "x",
                                        "sizes": [2.0, 3.0], "kind": "square_crossing"}
    text = " ".join(parser.format_help().split())
    assert "how many (default: 3)" in text and "switched on unless --no-on (default: on)" in text
    assert "sizes (default: 0.5 1.0)" in text and "{circle_crossing,square_crossing}" in text
    with pytest.raises(SystemExit):
        parser.parse_args(["--kind", "triangle"])


def test_simulator_settings_as_flags():
    # every field of SimConfig has a flag whose default is the field's: no flag given, the default config
    parser = argparse.ArgumentParser()
    add_flags(parser, SimConfig)
    assert SimConfig(**flag_values(SimConfig, parser.parse_args([]))) == SimConfig()
    # a few of them, in a group, with help for fields that carry none
    parser = argparse.ArgumentParser()
    group = parser.add_argument_group("simulator")
    names = ("human_num", "scenario", "robot_visible")
    add_flags(group, SimConfig, only=names, helps={"human_num": "number of humans"})
    ns = parser.parse_args(["--human-num", "3", "--scenario", "square_crossing", "--robot-visible"])
    config = SimConfig(**flag_values(SimConfig, ns, only=names))
    assert (config.human_num, config.scenario, config.robot_visible) == (3, Scenario.SQUARE_CROSSING, True)
    assert "number of humans (default: 5)" in " ".join(parser.format_help().split())
    with pytest.raises(ValueError, match="no field 'humans'"):
        add_flags(argparse.ArgumentParser(), SimConfig, only=("humans",))


def test_with_given_only_the_flags_not_given_leave_a_file_s_settings_alone():
    parser = argparse.ArgumentParser()
    names = ("human_num", "scenario", "robot_visible", "randomize_attributes")
    add_flags(parser, SimConfig, only=names, given_only=True)
    from_file = {"human_num": 8, "randomize_attributes": True}
    assert flag_values(SimConfig, parser.parse_args([]), only=names) == {}
    given = flag_values(SimConfig, parser.parse_args(["--scenario", "square_crossing", "--robot-visible"]), only=names)
    config = SimConfig.from_dict({**from_file, **given})
    assert (config.human_num, config.scenario, config.robot_visible, config.randomize_attributes) == (
        8, Scenario.SQUARE_CROSSING, True, True)
    assert "(default: 5)" in parser.format_help()
    parser = argparse.ArgumentParser()
    add_flags(parser, Example, only=("on",), given_only=True)
    assert flag_values(Example, parser.parse_args([]), only=("on",)) == {}
    assert flag_values(Example, parser.parse_args(["--no-on"]), only=("on",)) == {"on": False}
