"""Offline Rainbow from bags: a Rainbow exploration bag's commands are read back as the 81 actions exactly,
a tiny offline run trains on (a share of) its episodes and writes its card, and a bag of another policy is
refused with one line naming the bag and the episode."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from snce_nav.data import read_bag
from snce_nav.jobs.collect import collect
from snce_nav.rl import offline
from snce_nav.rl.offline import OfflineArgs, OfflineDataError, action_indices, bag_transitions, train_offline
from snce_nav.policies.rainbow_net import world_actions
from snce_nav.rl.rainbow import TrainingError
from snce_nav.sim.config import SimConfig


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("offline")
    config = SimConfig(human_num=3, time_limit=8.0)
    collect(policy_name="rainbow-explore", config=config, episodes=6, out_dir=root / "explore", progress=False)
    collect(policy_name="orca", config=config, episodes=2, out_dir=root / "orca", progress=False)
    return root


def test_exploration_commands_read_back_as_the_81_actions(bags):
    records = read_bag(bags / "explore")
    greedy_like = 0
    for rec in records:
        index = action_indices(rec, "explore")
        T = rec.steps
        np.testing.assert_allclose(world_actions(index, rec.robot_path[:T], np.broadcast_to(rec.robot_goal, (T, 2)),
                                                 np.full(T, rec.v_pref)), rec.actions, rtol=0, atol=1e-12)
        greedy_like += len(set(index.tolist())) > 1
    assert greedy_like >= 1  # the noisy network explores: not one action throughout
    with pytest.raises(OfflineDataError, match=r"orca: episode seed=\d+ step \d+: command .* 81 actions"):
        action_indices(read_bag(bags / "orca")[0], "orca")


def test_a_tiny_offline_run_and_a_foreign_bag(bags, tmp_path):
    card = train_offline(OfflineArgs(data=[str(bags / "explore")], snce="social", fraction=0.5, updates=20,
                                     val_every=10, val_episodes=2, test_episodes=2, batch_size=16,
                                     out=str(tmp_path / "run"), progress=False))
    steps = {r.seed: r.steps for r in read_bag(bags / "explore")}
    assert card["data"]["episodes"] == 3 and card["data"]["transitions"] in {
        sum(c) for c in _triples(list(steps.values()))}
    assert [v["update"] for v in card["validation"]] == [10, 20] and card["rainbow"]["weight"] == 0.1
    assert (tmp_path / "run" / "model.pt").exists() and "test_2" in card["metrics"]
    foreign = subprocess.run([sys.executable, "-m", "snce_nav.cli.main", "train-rainbow-offline", "--data",
                              str(bags / "orca"), "--out", str(tmp_path / "foreign")], capture_output=True,
                             text=True, timeout=120)
    assert foreign.returncode == 2
    lines = foreign.stderr.strip().splitlines()
    assert len(lines) == 1 and "orca: episode seed=" in lines[0] and "not a Rainbow policy's bag" in lines[0]
    assert json.loads((tmp_path / "run" / "run.json").read_text())["chosen"] == card["chosen"]


def _triples(values: list[int]) -> list[tuple[int, int, int]]:
    return [(a, b, c) for i, a in enumerate(values) for j, b in enumerate(values[i + 1:], i + 1)
            for c in values[j + 1:]]


def test_online_training_records_its_episodes_as_the_online_part(tmp_path):
    from snce_nav.data import read_metadata
    from snce_nav.rl.run import RainbowArgs
    from snce_nav.rl.train import train

    args = RainbowArgs(snce="none", episodes=10, parallel_envs=4, val_every=10, val_episodes=2, test_episodes=0,
                       checkpoint_every=10, learn_start=32, batch_size=16, capacity=2000, out=tmp_path / "run",
                       record_bag=str(tmp_path / "online"), progress=False)
    train(args, SimConfig(human_num=3, time_limit=6.0))
    bag = tmp_path / "online" / "from_episode_00000"
    meta = read_metadata(bag)
    assert meta["part"] == "online" and meta["first_episode"] == 1
    records = read_bag(bag)
    logged = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()
              if '"outcome"' in line]
    assert [r.seed for r in records] == [e["seed"] for e in logged]
    assert [r.outcome.label for r in records] == [e["outcome"] for e in logged]
    card = train_offline(OfflineArgs(data=[str(bag)], updates=4, val_every=4, val_episodes=2, test_episodes=0,
                                     batch_size=16, out=str(tmp_path / "offline"), progress=False))
    assert card["data"]["episodes"] == 10 and card["data"]["parts"] == ["online"]


def test_the_transition_cache_gives_what_the_bags_give(bags, tmp_path):
    """A share drawn from cached bags is the same transitions as one read from the bags; a bag that changes
    gets a new entry instead of its stale one."""
    args = dict(n=3, horizons=(1, 2, 3, 4), fraction=0.5)
    read, _, kept = bag_transitions([bags / "explore"], rng=np.random.default_rng(3), **args)
    for _ in range(2):  # the first call builds the entry, the second reads it
        cached, _, again = bag_transitions([bags / "explore"], rng=np.random.default_rng(3), cache=tmp_path, **args)
        assert again == kept and cached.keys() == read.keys()
        assert all(np.array_equal(cached[k], read[k]) and cached[k].dtype == read[k].dtype for k in read)
    assert len(list(tmp_path.iterdir())) == 1
    (bags / "explore" / "metadata.yaml").touch()
    bag_transitions([bags / "explore"], rng=np.random.default_rng(3), cache=tmp_path, **args)
    assert len(list(tmp_path.iterdir())) == 2


def test_a_share_drawn_over_transitions(bags):
    """--share-over transitions keeps that share of all the rows, from more episodes than the same share of
    whole episodes, each row as it is in the full dataset; an unknown reading is refused."""
    args = dict(n=3, horizons=(1, 2, 3, 4), rng=np.random.default_rng(5))
    full, _, episodes = bag_transitions([bags / "explore"], fraction=1.0, **args)
    rows = len(full["action"])
    part, _, used = bag_transitions([bags / "explore"], fraction=0.5, share_over="transitions", **args)
    assert len(part["action"]) == round(0.5 * rows)
    assert used == episodes  # 6 episodes of many steps: half their rows touch every one of them
    whole = {full["state"][i].tobytes(): i for i in range(rows)}
    picked = [whole[part["state"][i].tobytes()] for i in range(len(part["action"]))]
    assert len(set(picked)) == len(picked)
    assert all(np.array_equal(part[k], full[k][picked]) for k in full)
    with pytest.raises(ValueError, match="--share-over"):
        bag_transitions([bags / "explore"], fraction=0.5, share_over="steps", **args)
    with pytest.raises(ValueError, match="--val-episodes"):  # nothing to choose the kept agent on
        train_offline(OfflineArgs(data=[str(bags / "explore")], val_episodes=0, progress=False))


def _killed_at_update(monkeypatch, update):
    """Make the update loop stop (as a kill would) when it is about to make update ``update``."""
    real = offline.update_step

    def killed(run, args, progress):
        if run.updates + 1 == update:
            raise KeyboardInterrupt
        return real(run, args, progress)

    monkeypatch.setattr(offline, "update_step", killed)


def test_a_killed_offline_run_resumes_to_the_run_never_stopped(bags, tmp_path, monkeypatch):
    # a validation (and resume point) every 10 updates; killed in the 25th: resumed from update 20
    def args(out, **over):
        return OfflineArgs(data=[str(bags / "explore")], snce="social", fraction=1.0, seed=3, updates=40,
                           val_every=10, val_episodes=2, test_episodes=2, batch_size=16, out=str(out),
                           progress=False, **over)

    whole = train_offline(args(tmp_path / "whole"))
    with monkeypatch.context() as m:
        _killed_at_update(m, 25)
        with pytest.raises(KeyboardInterrupt):
            train_offline(args(tmp_path / "killed"))
    assert (tmp_path / "killed" / "state.pt").is_file() and not (tmp_path / "killed" / "run.json").exists()
    resumed = train_offline(args(tmp_path / "killed"))
    assert resumed["resumed_at_update"] == 20 and resumed["validation"] == whole["validation"]
    for v in whole["validation"]:
        a, b = (torch.load(d / v["checkpoint"], weights_only=True) for d in (tmp_path / "whole", tmp_path / "killed"))
        assert all(torch.equal(a[k], b[k]) for k in a), v["checkpoint"]
    assert resumed["metrics"] == whole["metrics"] and not (tmp_path / "killed" / "state.pt").exists()

    # a resume point of other settings is refused naming it and the setting; --no-resume starts over
    with monkeypatch.context() as m:
        _killed_at_update(m, 15)
        with pytest.raises(KeyboardInterrupt):
            train_offline(args(tmp_path / "other"))
    with pytest.raises(TrainingError, match=r"state.pt: a run with other settings \(updates: 40 there, 50 here\)"):
        train_offline(dataclasses.replace(args(tmp_path / "other"), updates=50))
    fresh = train_offline(args(tmp_path / "other", resume=False))
    assert "resumed_at_update" not in fresh and fresh["validation"] == whole["validation"]
