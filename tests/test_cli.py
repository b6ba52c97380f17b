"""The command line: evaluate's JSON contract, collect's bags, clear errors on bad input."""
import dataclasses
import enum
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from snce_nav.cli.main import build_parser, main
from snce_nav.flags import sim_config_from_args
from snce_nav.data import read_bag, read_metadata


def test_evaluate_prints_the_table_and_writes_the_json_contract(tmp_path, capsys):
    out = tmp_path / "orca.json"
    png = tmp_path / "orca.png"
    assert main(["evaluate", "--policy", "orca", "--episodes", "20", "--json", str(out), "--plot", str(png),
                 "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "success" in printed and "collision" in printed
    d = json.loads(out.read_text())
    for key in ("episodes", "success_rate", "collision_rate", "timeout_rate", "nav_time", "reward_mean",
                "reward_std", "per_episode"):
        assert key in d
    assert d["episodes"] == 20
    assert d["success_rate"] + d["collision_rate"] + d["timeout_rate"] == pytest.approx(1.0)
    ep = d["per_episode"][0]
    assert {"seed", "outcome", "time", "return", "min_separation", "human_starts", "human_goals"} <= set(ep)
    assert [e["seed"] for e in d["per_episode"]] == list(range(1000, 1020))
    assert len(ep["human_starts"]) == 5
    assert png.stat().st_size > 10_000


def test_evaluate_seed_offset_and_phase(tmp_path):
    out = tmp_path / "val.json"
    assert main(["evaluate", "--episodes", "3", "--phase", "val", "--seed-offset", "40", "--json", str(out),
                 "--no-progress"]) == 0
    assert [e["seed"] for e in json.loads(out.read_text())["per_episode"]] == [40, 41, 42]


def test_collect_with_noise_records_labels_and_noisy_rollouts_still_reach_the_goal(tmp_path, capsys):
    bag = tmp_path / "demo"
    assert main(["collect", "--policy", "orca", "--episodes", "30", "--noise", "0.2", "--out", str(bag),
                 "--no-progress"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["outcomes"]["success"] > 15  # the reference's noisy goal check never succeeds
    episodes = read_bag(bag)
    assert [e.seed for e in episodes] == list(range(2000, 2030))
    e = episodes[0]
    assert e.labels is not None and e.labels.shape == e.actions.shape
    noise = e.actions - e.labels
    assert (abs(noise) <= 0.2 + 1e-12).all() and abs(noise).max() > 0.05
    meta = read_metadata(bag)
    assert meta["policy"] == "orca" and meta["noise"] == 0.2 and meta["sim_config"]["human_num"] == 5
    # an independent reader sees the same bag
    with open(next(bag.glob("*.mcap")), "rb") as f:
        topics = {}
        for _, channel, _, _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
    steps = sum(ep.steps for ep in episodes)
    assert topics["/cmd_vel"] == steps and topics["/expert/cmd_vel"] == steps
    assert topics["/crowd/state"] == steps + len(episodes) and topics["/episode/status"] == len(episodes)


@pytest.mark.parametrize("argv,needle", [
    (["evaluate", "--policy", "nope", "--episodes", "1"], "unknown policy 'nope'"),
    (["evaluate", "--episodes", "1", "--human-num", "-2"], "human_num"),
    (["evaluate", "--episodes", "1", "--human-num", "1000000000000"], "'human_num' = 1000000000000: must be <= 1000"),
    (["evaluate", "--episodes", "1", "--scenario", "corridor"], "scenario"),
])
def test_bad_input_gives_one_clear_error_line(argv, needle):
    proc = subprocess.run([sys.executable, "-m", "snce_nav.cli.main", *argv], capture_output=True, text=True)
    assert proc.returncode == 2
    assert needle in proc.stderr and "Traceback" not in proc.stderr


def test_evaluate_can_record_its_episodes_to_a_bag(tmp_path):
    bag = tmp_path / "eval_bag"
    assert main(["evaluate", "--episodes", "4", "--record", str(bag), "--no-progress"]) == 0
    episodes = read_bag(bag)
    assert [e.seed for e in episodes] == [1000, 1001, 1002, 1003]
    assert read_metadata(bag)["generator"] == "snce-nav evaluate"


def _non_default_sim_fields() -> dict:
    """Every SimConfig field with a valid value different from its default."""
    from snce_nav.sim.config import SimConfig

    values = {}
    for f in dataclasses.fields(SimConfig):
        default = f.default
        if isinstance(default, enum.Enum):
            values[f.name] = next(m.value for m in type(default) if m is not default)
        elif isinstance(default, bool):
            values[f.name] = not default
        elif isinstance(default, int):
            values[f.name] = default + 3
        else:
            values[f.name] = default * 0.5 if default else 0.125
    return values


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_sim_config_file_sets_every_field_and_explicit_flags_override_it(tmp_path, suffix):
    from snce_nav.sim.config import SimConfig

    fields = _non_default_sim_fields()
    expected = SimConfig.from_dict(fields)
    assert all(getattr(expected, k) != getattr(SimConfig(), k) for k in fields)
    path = tmp_path / f"sim{suffix}"
    path.write_text(yaml.safe_dump(fields) if suffix == ".yaml" else json.dumps(fields))

    args = build_parser(["evaluate"]).parse_args(["evaluate", "--sim-config", str(path)])
    assert sim_config_from_args(args) == expected

    flags = ["--human-num", "2", "--scenario", "circle_crossing", "--kinematics", "holonomic", "--no-robot-visible",
             "--no-randomize-attributes"]
    args = build_parser(["evaluate"]).parse_args(["evaluate", "--sim-config", str(path), *flags])
    assert sim_config_from_args(args) == dataclasses.replace(
        expected, human_num=2, scenario="circle_crossing", kinematics="holonomic", robot_visible=False,
        randomize_attributes=False)
    # without a file the flags set the same fields over SimConfig's defaults
    args = build_parser(["evaluate"]).parse_args(["evaluate", "--human-num", "7", "--robot-visible"])
    assert sim_config_from_args(args) == SimConfig(human_num=7, robot_visible=True)


def test_evaluate_runs_the_sim_config_files_crowd(tmp_path):
    path = tmp_path / "sim.yaml"
    path.write_text("human_num: 10\nscenario: square_crossing\n")
    out = tmp_path / "e.json"
    assert main(["evaluate", "--episodes", "2", "--sim-config", str(path), "--json", str(out), "--no-progress"]) == 0
    d = json.loads(out.read_text())
    assert d["sim_config"]["human_num"] == 10 and d["sim_config"]["scenario"] == "square_crossing"
    assert [len(e["human_starts"]) for e in d["per_episode"]] == [10, 10]
    assert main(["evaluate", "--episodes", "1", "--sim-config", str(path), "--human-num", "3", "--json", str(out),
                 "--no-progress"]) == 0
    d = json.loads(out.read_text())
    assert d["sim_config"]["human_num"] == 3 and d["sim_config"]["scenario"] == "square_crossing"
    assert len(d["per_episode"][0]["human_starts"]) == 3


def _run_cli(argv, cwd):
    return subprocess.run([sys.executable, "-m", "snce_nav.cli.main", *argv], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def _bad_inputs(tmp: Path) -> list[tuple[list[str], str]]:
    """(argv, what its one error line must name): one case per kind of user mistake and error class."""
    (tmp / "bad.yaml").write_text("human_num: [1\n")
    (tmp / "list.json").write_text("[1, 2]")
    (tmp / "field.yaml").write_text("human_num: 5\nhuman_speed: 2.0\n")
    (tmp / "value.json").write_text('{"gamma": 3.0}')
    (tmp / "not_a_bag").mkdir()
    (tmp / "not_a_bag" / "junk.mcap").write_bytes(b"not mcap")
    (tmp / "broken.pt").write_bytes(b"not a checkpoint")
    (tmp / "file").write_text("a file, not a directory")
    episodes = ["--episodes", "1", "--no-progress"]
    return [
        (["evaluate", *episodes, "--sim-config", str(tmp / "missing.yaml")], f"--sim-config {tmp / 'missing.yaml'}"),
        (["evaluate", *episodes, "--sim-config", str(tmp / "bad.yaml")], f"--sim-config {tmp / 'bad.yaml'}"),
        (["evaluate", *episodes, "--sim-config", str(tmp / "list.json")], f"--sim-config {tmp / 'list.json'}"),
        (["evaluate", *episodes, "--sim-config", str(tmp / "field.yaml")], "human_speed"),  # ConfigError (SimError)
        (["evaluate", *episodes, "--sim-config", str(tmp / "value.json")], "gamma"),
        (["evaluate", *episodes, "--kinematics", "legs"], "kinematics"),
        (["evaluate", *episodes, "--episodes", "0"], "--episodes"),
        (["evaluate", *episodes, "--policy", "bc", "--checkpoint", str(tmp / "broken.pt")], str(tmp / "broken.pt")),
        (["collect", *episodes, "--out", str(tmp / "file" / "bag")], str(tmp / "file" / "bag")),  # BagWriteError
        (["collect", *episodes, "--out", str(tmp / "not_a_bag")], str(tmp / "not_a_bag")),  # exists already
        (["train-bc", "--data", str(tmp / "nonexistent"), "--out", str(tmp / "run")], str(tmp / "nonexistent")),
        (["train-bc", "--data", str(tmp / "not_a_bag"), "--out", str(tmp / "run")], str(tmp / "not_a_bag")),
    ]


def test_user_mistakes_give_one_line_naming_the_file_or_field_and_a_nonzero_exit(tmp_path):
    for argv, needle in _bad_inputs(tmp_path):
        proc = _run_cli(argv, tmp_path)
        out = proc.stdout + proc.stderr
        assert proc.returncode != 0, (argv, out)
        assert "Traceback" not in out, (argv, out)
        errors = [line for line in proc.stderr.splitlines() if "error:" in line]
        assert len(errors) == 1 and needle in errors[0], (argv, proc.stderr)


def test_every_project_error_base_is_reported_by_main(capsys):
    """A SnceNavError of any package (bags, simulator, ROS layer) and the learning modules' ValueErrors reach the
    user as one line: main() catches their common bases."""
    from snce_nav.data.errors import BagError
    from snce_nav.errors import SnceNavError
    from snce_nav.ros.errors import RosLayerError
    from snce_nav.sim.errors import SimError

    from snce_nav.cli import main as cli

    for cls in (BagError, SimError, RosLayerError):
        assert issubclass(cls, SnceNavError) and issubclass(cls, cli.USER_ERRORS)
    assert issubclass(OSError, cli.USER_ERRORS) and issubclass(ValueError, cli.USER_ERRORS)


def test_bench_prints_only_what_it_measured():
    """No figure of another program (CrowdNav's simulator) in the bench's output or JSON."""
    from snce_nav.jobs import bench

    assert not hasattr(bench, "REFERENCE_TEST500_S")
    result = {"orca_test500_s": 0.1, "env_steps_per_s_b500": 1, "env_steps_per_s_b1": 1, "peak_traced_mb_b500": 1,
              "peak_rss_mb": 1, "evaluate_orca500_process": {"median_s": 0.4, "min_s": 0.3, "max_s": 0.5, "runs": 5}}
    text = bench.format_bench(result)
    assert "reference" not in text and "x the" not in text
    assert "0.400 s median of 5" in text and "whole process" in text


def test_whole_process_time_is_measured_by_running_the_command(tmp_path):
    from snce_nav.jobs.bench import whole_process_seconds

    marker = tmp_path / "runs"
    script = tmp_path / "fake-snce-nav"
    script.write_text(f"#!/bin/sh\necho \"$@\" >> {marker}\n")
    script.chmod(0o755)
    out = whole_process_seconds(runs=3, command=[str(script)])
    assert out["runs"] == 3 and out["min_s"] <= out["median_s"] <= out["max_s"]
    lines = marker.read_text().splitlines()
    assert len(lines) == 4  # one uncounted run first (it may compile the kernels), then the timed ones
    assert lines[0] == "evaluate --policy orca --episodes 500 --no-progress"


def test_backend_choices_are_the_existing_backends():
    parser = build_parser(["evaluate"])
    assert parser.parse_args(["evaluate", "--backend", "zenoh"]).backend == "zenoh"
    with pytest.raises(SystemExit):
        parser.parse_args(["evaluate", "--backend", "dds"])
