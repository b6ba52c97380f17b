"""`snce-nav bag info BAG`: a bag as a dataset (episodes, outcomes, steps, labels and noise, topics and counts,
simulator configuration, storage and checksums), also for a bag cut short; bad input is one line, exit 2."""
from __future__ import annotations

import hashlib
import json
import shutil

from snce_nav.cli.main import main
from snce_nav.jobs.collect import collect
from snce_nav.sim.config import SimConfig


def test_info_describes_a_noisy_collection(tmp_path, capsys):
    bag = tmp_path / "demos"
    collect(policy_name="sarl", config=SimConfig(human_num=3), episodes=3, noise=0.2, noise_seed=7, out_dir=bag,
            progress=False)
    assert main(["bag", "info", str(bag)]) == 0
    text = capsys.readouterr().out
    digest = hashlib.sha256((bag / "demos.mcap").read_bytes()).hexdigest()
    for expected in ("Episodes:        3 (success 3)", "Noise:           0.2 (seed 7, stream per_batch/1)",
                     "Labels:          /expert/cmd_vel (clean expert commands); 3 of 3 episodes labelled",
                     "Topic: /expert/cmd_vel", "human_num=3", f"sha256 {digest}  demos.mcap", "State:             complete"):
        assert expected in text, expected
    assert main(["bag", "info", "--json", str(bag)]) == 0
    info = json.loads(capsys.readouterr().out)
    counts = {t["topic"]: t["count"] for t in info["topics"]}
    steps = info["dataset"]["steps"]["total"]
    assert counts == {"/crowd/state": steps + 3, "/cmd_vel": steps, "/expert/cmd_vel": steps, "/episode/status": 3}


def test_info_reads_a_bag_cut_short_up_to_the_damage_and_refuses_a_non_bag(tmp_path, capsys):
    bag = tmp_path / "clean"
    collect(policy_name="orca", config=SimConfig(human_num=2), episodes=4, out_dir=bag, progress=False)
    cut = tmp_path / "cut"
    cut.mkdir()
    data = (bag / "clean.mcap").read_bytes()
    (cut / "cut.mcap").write_bytes(data[: len(data) * 2 // 3])  # as a crash leaves it: no summary, no metadata.yaml
    shutil.copy(bag / "snce_nav_meta.json", cut)
    assert main(["bag", "info", str(cut)]) == 0
    text = capsys.readouterr().out
    assert "State:             truncated" in text and "(no metadata.yaml)" in text
    assert "Labels:          /cmd_vel (executed, no noise: exactly the expert's)" in text
    assert "Partial:" in text and "Episodes:        " in text
    (tmp_path / "empty").mkdir()
    assert main(["bag", "info", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a bag" in err[0]
