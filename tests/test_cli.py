"""The command line: evaluate's JSON contract, collect's bags, clear errors on bad input."""
import json
import subprocess
import sys

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from snce_nav.cli.main import main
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
