"""SARL's training: discounted returns and TD targets, stored episodes, the replay buffer, tiny training runs
and the train-sarl command line."""
from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import torch

from snce_nav.rl.buffer import ReplayBuffer, ReplayError
from snce_nav.rl.sarl import (Args, args_from_namespace, command_line, discounted_returns, new_memory,
                              register, sampled_targets, store_episode, td_targets, train)
from snce_nav.policies.sarl import load_sarl
from snce_nav.sim.config import SimConfig

torch.set_num_threads(1)


# ---------------------------------------------------------------------------------------- learning pieces
def test_discounted_returns_and_td_targets():
    np.testing.assert_allclose(discounted_returns(np.array([0.0, -0.1, 1.0]), 0.5), [0.2, 0.4, 1.0])

    class Const(torch.nn.Module):
        def forward(self, state, mask=None):
            return torch.full((len(state),), 2.0)

    t = td_targets(Const(), torch.zeros(3, 5, 13), torch.ones(3, 5, dtype=torch.bool), np.array([0.0, -0.1, 1.0]), 0.5)
    torch.testing.assert_close(t, torch.tensor([1.0, 0.9, 1.0]))


def test_stored_episodes_link_each_state_to_the_next_and_sampled_targets_stop_at_the_end():
    memory = new_memory(10, SimConfig())
    states = np.arange(3, dtype=np.float32)[:, None, None] * np.ones((3, 5, 13), np.float32)  # state i filled with i
    store_episode(memory, states, np.ones((3, 5), bool), np.array([0.0, -0.1, 1.0]), np.array([7.0, 8.0, 9.0]))
    batch = memory.get(torch.arange(3))
    torch.testing.assert_close(batch["next_state"][:, 0, 0], torch.tensor([1.0, 2.0, 2.0]))
    assert batch["done"].tolist() == [False, False, True]
    torch.testing.assert_close(batch["value"], torch.tensor([7.0, 8.0, 9.0]))

    class FirstFeature(torch.nn.Module):
        def forward(self, state, mask=None):
            return state[:, 0, 0]

    torch.testing.assert_close(sampled_targets(FirstFeature(), batch, 0.5), torch.tensor([0.5, 0.9, 1.0]))


def test_replay_buffer_overwrites_the_oldest_entries_and_samples_shapes():
    buf = ReplayBuffer(5, {"x": ((2,), torch.float32), "done": ((), torch.bool)})
    buf.add(x=torch.arange(8.0).reshape(4, 2), done=torch.zeros(4, dtype=torch.bool))
    buf.add(x=torch.tensor([[10.0, 11.0], [12.0, 13.0]]), done=torch.ones(2, dtype=torch.bool))
    assert len(buf) == 5 and buf.added == 6
    held = sorted(buf.data["x"][:, 0].tolist())
    assert held == [2.0, 4.0, 6.0, 10.0, 12.0]  # the first entry (0) was overwritten
    batch = buf.sample(16, torch.Generator().manual_seed(0))
    assert batch["x"].shape == (16, 2) and batch["done"].dtype == torch.bool
    seen = torch.cat([b["x"] for b in buf.epoch(2)])
    assert sorted(seen[:, 0].tolist()) == held
    with pytest.raises(ReplayError, match="'x'"):
        buf.add(x=torch.zeros(3, 3), done=torch.zeros(3, dtype=torch.bool))
    with pytest.raises(ReplayError, match="missing"):
        buf.add(x=torch.zeros(3, 2))
    with pytest.raises(ReplayError, match="empty"):
        ReplayBuffer(3, {"x": ((), torch.float32)}).sample(1)


def test_tiny_training_run_reduces_the_loss_and_writes_checkpoint_card_and_plot(tmp_path, capsys):
    card = train(Args(quick=True, checkpoint=str(tmp_path / "sarl.pt"), il_epochs=3, targets="sample"), progress=False)
    # without the bars each validation is still printed, one line each
    printed = [line for line in capsys.readouterr().out.splitlines() if line.startswith("val @ ")]
    assert len(printed) == len(card["history"]["val"]) > 1
    il = card["history"]["il_loss"]
    assert len(il) == 3 and il[-1] < il[0]
    assert (tmp_path / "sarl.pt").is_file() and (tmp_path / "sarl_curve.png").stat().st_size > 0
    saved = json.loads((tmp_path / "sarl.json").read_text())
    assert saved["command"].startswith("snce-nav train-sarl") and "--quick" in saved["command"]
    assert "--checkpoint" not in saved["command"] and saved["outputs"]["checkpoint"] == str(tmp_path / "sarl.pt")
    assert saved["data"]["imitation"]["stored_states"] > 0 and saved["data"]["rl"]["episodes"] == 20
    for mode in ("test_oracle", "test_constant_velocity"):
        m = saved["metrics"][mode]
        assert m["episodes"] == 8
        assert m["success_rate"] + m["collision_rate"] + m["timeout_rate"] == pytest.approx(1.0)
    assert saved["wall_time_s"]["training_s"] > 0
    policy = load_sarl(tmp_path / "sarl.pt", mode="constant-velocity")
    assert policy.name == "sarl-cv"


def test_rl_from_saved_imitation_weights_repeats_the_full_run(tmp_path):
    common = dict(quick=True, il_epochs=2, rl_episodes=12, val_episodes=0, test_episodes=0)
    train(Args(checkpoint=str(tmp_path / "full.pt"), save_il=str(tmp_path / "il.pt"), **common), progress=False)
    train(Args(checkpoint=str(tmp_path / "rl.pt"), il_checkpoint=str(tmp_path / "il.pt"), **common), progress=False)
    full, rl = (torch.load(tmp_path / name, weights_only=True) for name in ("full.pt", "rl.pt"))
    il = torch.load(tmp_path / "il.pt", weights_only=True)
    assert all(torch.equal(full[k], rl[k]) for k in full)
    assert not all(torch.equal(full[k], il[k]) for k in full)  # RL did change the weights




# ---------------------------------------------------------------------------------------- command line
def test_train_sarl_subcommand_parses_into_args():
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    ns = parser.parse_args(["train-sarl", "--rl-episodes", "7", "--optimizer", "adam", "--quick", "--rl-lr", "3e-4"])
    args = args_from_namespace(ns)
    assert (args.rl_episodes, args.optimizer, args.quick, args.rl_lr, args.il_epochs) == (7, "adam", True, 3e-4, 50)
    assert command_line(args) == "snce-nav train-sarl --rl-episodes 7 --rl-lr 0.0003 --optimizer adam --quick"
    assert callable(ns.func)
    with pytest.raises(ValueError, match="optimizer"):
        Args(optimizer="rmsprop").resolved()
