"""Data aggregation (``snce-nav train-dagger``, ``reproduce bc-dagger``): the expert labels the learner's
states, queried samples carry no Social-NCE keys, a killed run resumes to the same weights, and the stage is
chosen on validation."""
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from snce_nav.eval.rollout import run_batch
from snce_nav.learn import dagger
from snce_nav.learn.dagger import DaggerArgs, stage_samples, train_dagger
from snce_nav.policies.registry import make_policy
from snce_nav.sim.config import SimConfig
from snce_nav.studies.bc_dagger import choose_stage


@pytest.fixture(scope="module")
def demo_bag(orca_demos):
    return orca_demos(30)


def _args(demo_bag, out, **over):
    base = dict(data=demo_bag, method="social", demos=20, iterations=2, queries=6, expert="orca", first_epochs=2,
                epochs=1, seed=3, out=out, val_episodes=4, progress=False)
    return DaggerArgs(**{**base, **over})


def test_the_labeler_labels_the_states_the_policy_visits_and_the_policy_still_drives():
    config, seeds = SimConfig(), [2000, 2001, 2002]
    alone = run_batch(make_policy("orca"), config, seeds, phase="train")
    labelled = run_batch(make_policy("orca"), config, seeds, phase="train", labeler=make_policy("sarl"))
    sarl = make_policy("sarl")
    for a, b in zip(alone, labelled):
        assert np.array_equal(a.actions, b.actions)  # ORCA drove both: the same episodes
        assert a.labels is None and b.labels.shape == b.actions.shape
        assert not np.allclose(b.labels, b.actions)  # the labels are another policy's
    # the label of a state is SARL's action there: one state replayed through a fresh simulator
    from snce_nav.sim.crowd_sim import CrowdSim

    sim = CrowdSim(config)
    obs = sim.reset(seeds)
    sarl.reset(config, len(seeds))
    first = sarl.act(obs)
    assert np.array_equal(first, np.stack([r.labels[0] for r in labelled]))


def test_queried_samples_carry_labels_but_no_social_nce_keys(demo_bag, tmp_path):
    args = _args(demo_bag, tmp_path / "run", iterations=1)
    result = train_dagger(args)
    assert [s["stage"] for s in result["stages"]] == [0, 1]
    queried = result["stages"][1]["learner_outcomes"]
    assert sum(queried.values()) == args.queries
    data = stage_samples(args, 1, (1, 2, 3, 4))
    first = stage_samples(args, 0, (1, 2, 3, 4))
    appended = stage_samples(args, 1, (1, 2, 3, 4), first)  # what a run going on from stage 0 trains on
    assert all(getattr(appended, k).equal(getattr(data, k)) for k in ("state", "label", "future_mask", "episode"))
    assert appended.episodes == data.episodes
    n = len(first)
    assert len(data) > n
    assert first.future_mask.any() and data.future_mask[:n].equal(first.future_mask)
    assert not data.future_mask[n:].any()  # the learner's futures are no keys
    assert torch.isfinite(data.label[n:]).all()
    # every stage evaluated on the validation cases, every case recorded
    for s in result["stages"]:
        assert s["val"]["phase"] == "val" and len(s["val"]["cases"]["outcome"]) == args.val_episodes


def test_a_killed_run_resumes_to_the_weights_of_a_run_never_stopped(demo_bag, tmp_path, monkeypatch):
    whole = train_dagger(_args(demo_bag, tmp_path / "whole"))
    calls = {"n": 0}
    real = dagger.query_expert

    def killed_in_stage_2(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    with monkeypatch.context() as m:
        m.setattr(dagger, "query_expert", killed_in_stage_2)
        with pytest.raises(KeyboardInterrupt):
            train_dagger(_args(demo_bag, tmp_path / "killed"))
    assert not (tmp_path / "killed" / "run.json").exists()
    resumed = train_dagger(_args(demo_bag, tmp_path / "killed"))
    strip = lambda stages: [{k: v for k, v in s.items() if not k.endswith("_s")} for s in stages]  # noqa: E731
    assert strip(resumed["stages"]) == strip(whole["stages"])
    for stage in range(3):
        a = torch.load(tmp_path / "whole" / f"stage_{stage:02d}.pt", weights_only=True)
        b = torch.load(tmp_path / "killed" / f"stage_{stage:02d}.pt", weights_only=True)
        assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_directory_of_another_configuration_is_refused_in_one_line(demo_bag, tmp_path):
    out = tmp_path / "run"
    train_dagger(_args(demo_bag, out, iterations=0))
    proc = subprocess.run([sys.executable, "-m", "snce_nav.cli.main", "train-dagger", "--data", str(demo_bag),
                           "--demos", "20", "--iterations", "0", "--queries", "6", "--expert", "orca",
                           "--first-epochs", "3", "--epochs", "1", "--seed", "3", "--val-episodes", "4", "--out",
                           str(out), "--no-progress"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "first_epochs = 2 there, 3 now" in proc.stderr and str(out / "config.json") in proc.stderr


def _runs(collisions, rewards):
    return [{"stages": [{"val": {"collision": c, "reward": r}} for c, r in zip(cs, rs)]}
            for cs, rs in zip(collisions, rewards)]


def test_the_stage_is_chosen_by_mean_validation_collisions_then_reward():
    # stage 2 has the fewest collisions on average although seed 0 likes stage 1
    assert choose_stage(_runs([[0.1, 0.00, 0.02], [0.1, 0.06, 0.01]], [[0.2, 0.3, 0.3], [0.2, 0.3, 0.3]])) == 2
    # a tie in collisions goes to the higher reward
    assert choose_stage(_runs([[0.1, 0.02, 0.02]], [[0.2, 0.31, 0.30]])) == 1


def test_run_json_records_the_command_that_makes_it(demo_bag, tmp_path):
    result = train_dagger(_args(demo_bag, tmp_path / "run", iterations=0))
    on_disk = json.loads((tmp_path / "run" / "run.json").read_text())
    assert on_disk["command"] == result["command"]
    assert "--expert orca" in result["command"] and "--iterations 0" in result["command"]
