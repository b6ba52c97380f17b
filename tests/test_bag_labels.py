"""Every demonstration bag trains: without /expert/cmd_vel the executed /cmd_vel is the label (exact when the
metadata says no noise was injected; a note when it says nothing); train-bc, train-rainbow-offline and
export-minari take bags of recorder_node (through the real ROS graph), of `evaluate --record` in process and
of `collect`, and say in one line what a bag lacks when it cannot serve."""
from __future__ import annotations

import numpy as np
import pytest

from snce_nav.cli.main import main
from snce_nav.data import read_bag, read_metadata, write_episodes
from snce_nav.jobs.collect import collect
from snce_nav.jobs.evaluate import InProcess, evaluate
from snce_nav.sim.config import SimConfig

SEEDS = 3


@pytest.fixture(scope="module")
def recorder_bag(tmp_path_factory):
    """rainbow's train cases recorded by recorder_node through a lockstep graph (no noise); its commands are
    among the 81 actions, so the offline RL dataset takes them too."""
    pytest.importorskip("snce_nav_msgs")
    from snce_nav.ros.backend import evaluate_ros
    from snce_nav.ros.processes import DISCOVERY_RANGE
    from snce_nav.sim.config import phase_seeds

    bag = tmp_path_factory.mktemp("labels") / "recorded"
    mp = pytest.MonkeyPatch()
    mp.setenv(DISCOVERY_RANGE, "LOCALHOST")
    try:
        evaluate_ros("rainbow", SimConfig(), phase_seeds("train", SEEDS), phase="train", record=bag,
                     startup_timeout=90.0)
    finally:
        mp.undo()
    return bag


def _train_bc(bag, out, capsys) -> tuple[int, str]:
    code = main(["train-bc", "--data", str(bag), "--demos", str(SEEDS), "--epochs", "1", "--checkpoint-every", "1",
                 "--eval-last", "0", "--out", str(out), "--no-progress"])
    return code, capsys.readouterr().err


def test_a_recorder_bag_without_expert_topic_trains_every_command(recorder_bag, tmp_path, capsys):
    episodes = read_bag(recorder_bag)
    assert read_metadata(recorder_bag)["noise"] == 0.0 and len(episodes) == SEEDS  # the recorder says: no noise
    assert all(np.array_equal(e.labels, e.actions) for e in episodes)
    code, err = _train_bc(recorder_bag, tmp_path / "bc", capsys)
    assert code == 0 and "note:" not in err and (tmp_path / "bc" / "epoch_0001.pt").exists()
    assert main(["export-minari", str(recorder_bag), str(tmp_path / "minari")]) == 0
    assert main(["train-rainbow-offline", "--data", str(recorder_bag), "--updates", "2", "--val-every", "2",
                 "--val-episodes", "1", "--test-episodes", "0", "--batch-size", "8", "--out",
                 str(tmp_path / "offline"), "--no-progress"]) == 0


def test_in_process_evaluate_record_and_collect_bags_train(tmp_path, capsys):
    evaluate(policy="sarl", config=SimConfig(), episodes=SEEDS, phase="train", backend=InProcess(),
             progress=False, record=tmp_path / "evaluated", echo=lambda _: None)
    collect(policy_name="sarl", config=SimConfig(), episodes=SEEDS, out_dir=tmp_path / "collected", progress=False)
    for name in ("evaluated", "collected"):
        assert read_metadata(tmp_path / name)["noise"] == 0.0
        code, err = _train_bc(tmp_path / name, tmp_path / f"bc_{name}", capsys)
        assert code == 0 and "note:" not in err, err


def test_a_bag_silent_about_noise_trains_with_one_note(tmp_path, capsys):
    records = read_bag(collect(policy_name="sarl", config=SimConfig(), episodes=SEEDS, out_dir=tmp_path / "c",
                               progress=False)["bag"])
    for r in records:
        r.labels = None
    bag = write_episodes(tmp_path / "silent", records, {"generator": "another recorder",
                                                        "sim_config": SimConfig().to_dict()})
    assert all(np.array_equal(r.labels, r.actions) for r in read_bag(bag))
    code, err = _train_bc(bag, tmp_path / "bc", capsys)
    notes = [line for line in err.splitlines() if line.startswith("note:")]
    assert code == 0 and len(notes) == 1 and str(bag) in notes[0] and "does not say whether" in notes[0]


def test_a_noisy_bag_without_labels_is_refused_in_one_line(tmp_path, capsys):
    out = collect(policy_name="sarl", config=SimConfig(), episodes=SEEDS, out_dir=tmp_path / "c", noise=0.2,
                  progress=False)["bag"]
    records = read_bag(out)
    for r in records:
        r.labels = None  # a recorder that never got the clean commands
    meta = {k: v for k, v in read_metadata(out).items() if k != "bag"}  # "bag" is the writer's own
    bag = write_episodes(tmp_path / "unlabelled", records, meta)
    assert all(r.labels is None for r in read_bag(bag))
    code, err = _train_bc(bag, tmp_path / "bc", capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "noise 0.2 was injected" in lines[0] and "/expert/cmd_vel" in lines[0]
    code = main(["train-rainbow-offline", "--data", str(bag), "--out", str(tmp_path / "off")])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "exploration noise 0.2" in lines[0]
