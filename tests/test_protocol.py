"""The paper's evaluation protocol (snce_nav/eval/protocol.py): checkpoints on the cases of a phase, on the
simulator settings of the training bag; mean ± std over checkpoints; runs pooled."""
import json
import random
import shutil

import pytest
import torch

from snce_nav.data import write_episodes
from snce_nav.eval.metrics import summarize
from snce_nav.eval.protocol import evaluate_checkpoints, mean_std, pool
from snce_nav.eval.rollout import run_episodes
from snce_nav.jobs.collect import collect
from snce_nav.learn.bc import train
from snce_nav.learn.bc_config import BCArgs
from snce_nav.learn.demos import bag_sim_config
from snce_nav.studies.eval_checkpoints import evaluate_runs
from snce_nav.policies.bc_policy import CHECKPOINT_DIR, ImitationPolicy, load_imitation_network
from snce_nav.policies.orca_policy import OrcaPolicy
from snce_nav.sim.config import SimConfig, phase_seeds

torch.set_num_threads(1)


def test_mean_std_leaves_out_none_and_is_none_for_nothing():
    assert mean_std([]) == (None, None)
    assert mean_std([None, None]) == (None, None)
    assert mean_std([0.25]) == (0.25, 0.0)
    assert mean_std([1.0, None, 3.0]) == (2.0, 1.0)  # population std: sqrt(((1-2)^2 + (3-2)^2) / 2)


def test_mean_std_is_correctly_rounded_so_the_order_of_the_values_does_not_matter():
    rng = random.Random(0)
    values = [rng.uniform(0.0, 1.0) * 10 ** rng.randint(-3, 3) for _ in range(200)]
    shuffled = values[:]
    rng.shuffle(shuffled)
    assert mean_std(values) == mean_std(shuffled) == mean_std(reversed(values))
    assert mean_std([0.1] * 10)[0] == 0.1  # sum(0.1 ten times) / 10 in floats is 0.09999999999999999


@pytest.fixture(scope="module")
def tiny_checkpoints(tmp_path_factory):
    """Two train-bc checkpoints: the shipped vanilla and Social-NCE networks, under epoch names."""
    out = tmp_path_factory.mktemp("ckpt")
    paths = []
    for epoch, name in ((1, "bc-vanilla"), (2, "bc-snce")):
        path = out / f"epoch_000{epoch}.pt"
        shutil.copyfile(CHECKPOINT_DIR / f"{name}.pt", path)
        paths.append(path)
    return paths


def test_each_checkpoint_is_evaluated_on_the_phase_cases_and_summarized_over_checkpoints(tiny_checkpoints):
    config = SimConfig()
    result = evaluate_checkpoints(tiny_checkpoints, config, episodes=4, phase="val")
    assert result["episodes"] == 4 and result["phase"] == "val"
    assert [c["checkpoint"] for c in result["checkpoints"]] == ["epoch_0001.pt", "epoch_0002.pt"]
    for row, path in zip(result["checkpoints"], tiny_checkpoints):
        s = summarize(run_episodes(ImitationPolicy(load_imitation_network(path)), config, phase_seeds("val", 4),
                                   phase="val"))
        assert row == {"checkpoint": path.name, "reward": s["reward_mean"], "nav_time": s["nav_time"],
                       "collision": s["collision_rate"], "success": s["success_rate"], "timeout": s["timeout_rate"]}
    assert result["checkpoints"][0]["reward"] != result["checkpoints"][1]["reward"]  # two different policies
    assert result["reward_std"] > 0
    for key in ("reward", "collision", "success", "timeout", "nav_time"):
        assert (result[f"{key}_mean"], result[f"{key}_std"]) == mean_std(c[key] for c in result["checkpoints"])


def test_runs_are_pooled_over_all_their_checkpoints(tiny_checkpoints):
    a = evaluate_checkpoints(tiny_checkpoints, SimConfig(), episodes=3)
    b = evaluate_checkpoints(tiny_checkpoints[:1], SimConfig(), episodes=3)
    pooled = pool([a, b])
    assert pooled["checkpoints"] == 3
    rewards = [c["reward"] for c in a["checkpoints"] + b["checkpoints"]]
    assert (pooled["reward"], pooled["reward_std"]) == mean_std(rewards)
    assert pooled["reward_std"] > 0


@pytest.fixture(scope="module")
def three_human_bag(tmp_path_factory):
    """Demonstrations recorded with 3 humans instead of the default 5."""
    out = tmp_path_factory.mktemp("bags") / "orca_3humans"
    collect(policy_name="orca", config=SimConfig(human_num=3), episodes=8, out_dir=out, noise=0.2, progress=False)
    return out


def test_a_run_is_evaluated_on_the_simulator_settings_of_its_training_bag(three_human_bag, tmp_path):
    assert bag_sim_config(three_human_bag) == SimConfig(human_num=3)
    run = tmp_path / "run"
    result = train(BCArgs(data=three_human_bag, method="vanilla", demos=8, epochs=2, checkpoint_every=1,
                          out=run, eval_last=2, eval_episodes=4, progress=False))
    last = result.checkpoints[-2:]
    assert result.evaluation == evaluate_checkpoints(last, SimConfig(human_num=3), 4)
    assert result.evaluation != evaluate_checkpoints(last, SimConfig(), 4)  # not the default 5 humans
    assert json.loads((run / "run.json").read_text())["sim_config"]["human_num"] == 3
    # eval-checkpoints takes the same settings from the run
    window = evaluate_runs([run], 1, 2, episodes=4)
    assert window["runs"][0]["checkpoints"] == result.evaluation["checkpoints"]


def test_runs_of_different_simulator_settings_are_not_pooled(three_human_bag, tmp_path):
    default_bag = tmp_path / "orca_5humans"
    collect(policy_name="orca", config=SimConfig(), episodes=4, out_dir=default_bag, noise=0.2, progress=False)
    for name, bag in (("three", three_human_bag), ("five", default_bag)):
        train(BCArgs(data=bag, method="vanilla", demos=4, epochs=1, checkpoint_every=1, out=tmp_path / name,
                     eval_last=0, progress=False))
    with pytest.raises(ValueError, match="trained on other simulator settings"):
        evaluate_runs([tmp_path / "three", tmp_path / "five"], 1, 1, episodes=2)


def test_a_bag_without_simulator_settings_trains_but_is_not_evaluated(tmp_path):
    records = run_episodes(OrcaPolicy(), SimConfig(), phase_seeds("train", 3), noise=0.2, phase="train")
    bag = write_episodes(tmp_path / "bare", records, {"generator": "a test without sim_config"})
    assert bag_sim_config(bag) is None
    with pytest.raises(ValueError, match="records no sim_config"):
        train(BCArgs(data=bag, method="vanilla", demos=3, epochs=1, out=tmp_path / "evaluated", progress=False))
    assert not (tmp_path / "evaluated").exists()  # refused before training
    train(BCArgs(data=bag, method="vanilla", demos=3, epochs=1, out=tmp_path / "plain", eval_last=0, progress=False))
    assert json.loads((tmp_path / "plain" / "run.json").read_text())["sim_config"] is None
