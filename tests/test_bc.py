"""Imitation learning from demonstration bags, with and without Social-NCE."""
import json

import numpy as np
import pytest
import torch

from snce_nav.data import read_bag
from snce_nav.jobs.collect import collect
from snce_nav.learn.bc import train
from snce_nav.learn.bc_config import BCArgs
from snce_nav.learn.demos import demonstrations_from_episodes
from snce_nav.policies.sarl import from_goal_frame, goal_frame, to_goal_frame
from snce_nav.policies.bc_policy import (ImitationCheckpointError, ImitationNetwork, ImitationPolicy,
                                         load_imitation_network)
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.sim.episode import Outcome

torch.set_num_threads(1)


def first_actions(policy, n):
    """The policy's actions in the first state of the first n test cases."""
    config = SimConfig()
    obs = CrowdSim(config).reset(phase_seeds("test", n))
    policy.reset(config, n)
    return policy.act(obs)


@pytest.fixture(scope="module")
def demo_bag(orca_demos):
    return orca_demos(40)


def test_demonstration_tensors_have_futures_in_the_goal_frame_with_end_masks(demo_bag):
    episodes = read_bag(demo_bag)
    data = demonstrations_from_episodes(episodes, (1, 2, 3, 4))
    ep = episodes[0]
    T = ep.steps
    assert len(data) == sum(e.steps for e in episodes)
    assert data.state.shape[1:] == (5, 13) and data.robot_future.shape[1:] == (4, 2)
    # the last step of an episode only has the horizon-1 future (state T exists, T+1 does not)
    assert data.future_mask[T - 1].tolist() == [True, False, False, False]
    assert data.future_mask[0].all()
    # horizon 1 future = the robot's displacement over one step, rotated into the goal frame
    c, s = goal_frame(ep.robot_path[0], ep.robot_goal)
    expected = to_goal_frame(ep.robot_path[1] - ep.robot_path[0], c, s)
    np.testing.assert_allclose(data.robot_future[0, 0].numpy(), expected, atol=1e-5)
    np.testing.assert_allclose(from_goal_frame(data.label[0].numpy(), c, s), ep.labels[0], atol=1e-5)


@pytest.mark.parametrize("method", ["vanilla", "social", "random"])
def test_training_lowers_the_imitation_loss_and_writes_checkpoints(demo_bag, tmp_path, method):
    args = BCArgs(data=demo_bag, method=method, demos=40, epochs=6, checkpoint_every=2, out=tmp_path / method,
                  eval_last=0, progress=False, batch_size=256)
    result = train(args)
    assert result.losses[-1]["task"] < 0.7 * result.losses[0]["task"]
    assert [p.name for p in result.checkpoints] == ["epoch_0002.pt", "epoch_0004.pt", "epoch_0006.pt"]
    run = json.loads((tmp_path / method / "run.json").read_text())
    assert run["seconds_per_epoch_per_10k_samples"] > 0
    if method != "vanilla":
        assert result.losses[-1]["snce"] > 0


def test_a_trained_checkpoint_drives_the_simulator(demo_bag, tmp_path):
    result = train(BCArgs(data=demo_bag, method="social", demos=40, epochs=2, checkpoint_every=2,
                          out=tmp_path / "run", eval_last=0, progress=False))
    a = first_actions(ImitationPolicy(load_imitation_network(result.checkpoints[-1])), 8)
    assert a.shape == (8, 2) and np.isfinite(a).all()
    assert (np.hypot(a[:, 0], a[:, 1]) <= 1.0 + 1e-9).all()  # clipped to v_pref


def test_wrong_checkpoints_are_refused_with_the_file_named(tmp_path):
    bad = tmp_path / "other.pt"
    torch.save({"weight": torch.zeros(3)}, bad)
    with pytest.raises(ImitationCheckpointError, match="other.pt.*not an imitation-policy checkpoint"):
        load_imitation_network(bad)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(ImitationCheckpointError, match="junk.pt"):
        load_imitation_network(junk)
    shaped = tmp_path / "shape.pt"
    sd = ImitationNetwork().state_dict()
    sd["head.0.weight"] = torch.zeros(3, 3)
    torch.save(sd, shaped)
    with pytest.raises(ImitationCheckpointError, match="head.0.weight has shape"):
        load_imitation_network(shaped)


def test_bags_without_noise_are_labelled_by_their_executed_commands(tmp_path):
    out = tmp_path / "clean"
    collect(policy_name="orca", config=SimConfig(), episodes=2, out_dir=out, progress=False)
    episodes = read_bag(out)
    assert all(np.array_equal(ep.labels, ep.actions) for ep in episodes)
    assert len(demonstrations_from_episodes(episodes)) == sum(ep.steps for ep in episodes)


def test_only_successful_demonstrations_are_kept_by_default(demo_bag):
    from snce_nav.learn.demos import load_demonstrations
    episodes = read_bag(demo_bag)
    ok = [e for e in episodes if e.outcome is Outcome.SUCCESS]
    assert 0 < len(ok) < len(episodes)  # the noisy ORCA robot collides sometimes
    kept = load_demonstrations(demo_bag, 40, successful_only=True)
    assert kept.episodes == len(ok) and len(kept) == sum(e.steps for e in ok)
    assert len(load_demonstrations(demo_bag, 40)) == sum(e.steps for e in episodes)


def test_reproduce_trains_in_subprocesses_and_writes_the_report(demo_bag, tmp_path):
    from snce_nav.studies.bc_report import write_report
    from snce_nav.studies.results import pooled, run_all
    from snce_nav.studies.specs import Spec, train_command
    specs = [Spec("vanilla", demos=40), Spec("social", demos=40, weight=0.5, temperature=0.2)]
    jobs = [(s.name(2, 0), train_command(s, demo_bag, 2, 0, tmp_path / s.name(2, 0), eval_episodes=20),
             tmp_path / s.name(2, 0)) for s in specs]
    assert len({j[0] for j in jobs}) == 2
    run_all(jobs, parallel=2)
    rows = [(s, pooled([json.loads((o / "run.json").read_text())])) for s, (_, _, o) in zip(specs, jobs)]
    for _, r in rows:
        assert r["checkpoints"] == 2 and 0.0 <= r["collision"] <= 1.0 and r["samples"] > 0
    md = write_report("bc-table", rows, "snce-nav reproduce bc-table (test)", tmp_path / "results")
    text = md.read_text()
    assert "| Vanilla | 40 |" in text and "Social-NCE (h 1-4, λ 0.5, τ 0.2)" in text
    assert (tmp_path / "results" / "bc-table.png").stat().st_size > 1000
    mtime = (jobs[0][2] / "run.json").stat().st_mtime
    run_all(jobs, parallel=2)  # finished runs are reused, not retrained
    assert (jobs[0][2] / "run.json").stat().st_mtime == mtime


def shipped_card(name):
    from snce_nav.policies.bc_policy import CHECKPOINT_DIR
    return json.loads((CHECKPOINT_DIR / f"{name}.json").read_text())


@pytest.mark.parametrize("name", ["bc-vanilla", "bc-random", "bc-snce"])
def test_shipped_imitation_checkpoints_have_cards_and_drive(name):
    from snce_nav.policies.bc_policy import CHECKPOINT_DIR
    from snce_nav.policies.registry import make_policy
    card = shipped_card(name)
    assert (CHECKPOINT_DIR / card["checkpoint"]).is_file()
    assert card["command"].startswith(("snce-nav train-bc", "snce-nav train-dagger"))
    assert card["data"]["policy"] == "sarl"
    assert card["config"]["method"] == {"bc-vanilla": "vanilla", "bc-random": "random", "bc-snce": "social"}[name]
    policy = make_policy(name)
    assert not policy.privileged
    a = first_actions(policy, 16)
    assert a.shape == (16, 2) and np.isfinite(a).all()


def test_the_shipped_social_nce_card_reproduces_on_the_test_cases():
    # the model card's metrics are what `snce-nav evaluate --policy bc-snce` gives (deterministic)
    from snce_nav.eval.metrics import summarize
    from snce_nav.eval.rollout import run_episodes
    from snce_nav.policies.registry import make_policy
    card = shipped_card("bc-snce")["metrics"]["test_500"]
    s = summarize(run_episodes(make_policy("bc-snce"), SimConfig(), phase_seeds("test", 500)))
    assert s["collision_rate"] == card["collision_rate"] and s["success_rate"] == card["success_rate"]
    assert abs(s["reward_mean"] - card["reward_mean"]) < 1e-9


def test_training_is_reproducible_for_a_seed(demo_bag, tmp_path):
    runs = [train(BCArgs(data=demo_bag, method="social", demos=40, epochs=1, checkpoint_every=1, seed=3,
                         out=tmp_path / f"run{i}", eval_last=0, progress=False)) for i in range(2)]
    a, b = (torch.load(r.checkpoints[-1], weights_only=True) for r in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_absolute_encoder_sees_only_absolute_states_and_ignores_absent_humans():
    from snce_nav.policies.bc_policy import AbsoluteStateEncoder
    from snce_nav.policies.sarl import rotate_joint_state
    torch.manual_seed(0)
    enc = AbsoluteStateEncoder()
    rng = np.random.default_rng(0)
    B, N = 6, 5
    robot, vel, goal = rng.normal(size=(B, 2)), rng.normal(size=(B, 2)), rng.normal(size=(B, 2)) * 4
    hpos, hvel = rng.normal(size=(B, N, 2)) * 3, rng.normal(size=(B, N, 2))
    mask = np.ones((B, N), dtype=bool)
    mask[:, 3] = False
    args = (np.full(B, 0.3), np.full(B, 1.0))
    state = torch.as_tensor(rotate_joint_state(robot, vel, goal, *args, hpos, hvel, np.full((B, N), 0.3), mask))
    h = enc(state, torch.as_tensor(mask))
    assert h.shape == (B, enc.feature_dim) and torch.isfinite(h).all()
    # an absent human's state does not matter (its slot still does: the offsets to the other humans are
    # concatenated in slot order, as in the official code, so the branch is not permutation-invariant)
    moved = hpos.copy()
    moved[:, 3] += 10.0
    state2 = torch.as_tensor(rotate_joint_state(robot, vel, goal, *args, moved, hvel, np.full((B, N), 0.3), mask))
    torch.testing.assert_close(enc(state2, torch.as_tensor(mask)), h)
    assert enc(state[:, :3], torch.as_tensor(mask[:, :3])).shape == (B, enc.feature_dim)  # fewer slots: padded
    # a rigid shift of robot, goal and humans together changes nothing (the frame's origin is the goal)
    shift = np.array([1.5, -2.0])
    state3 = torch.as_tensor(rotate_joint_state(robot + shift, vel, goal + shift, *args, hpos + shift[None], hvel,
                                                np.full((B, N), 0.3), mask))
    torch.testing.assert_close(enc(state3, torch.as_tensor(mask)), h, atol=1e-5, rtol=1e-4)


def test_absolute_encoder_trains_and_its_checkpoints_load_as_such(demo_bag, tmp_path):
    result = train(BCArgs(data=demo_bag, method="social", encoder="absolute", demos=40, epochs=2,
                          checkpoint_every=2, out=tmp_path / "abs", eval_last=0, progress=False))
    net = load_imitation_network(result.checkpoints[-1])
    assert net.encoder_kind == "absolute"
    a = first_actions(ImitationPolicy(net), 4)
    assert a.shape == (4, 2) and np.isfinite(a).all()
    assert load_imitation_network(_save(tmp_path / "sarl.pt", ImitationNetwork())).encoder_kind == "sarl"
    with pytest.raises(ValueError, match="encoder must be one of"):
        ImitationNetwork("cnn")


def _save(path, net):
    torch.save(net.state_dict(), path)
    return path


def test_encoder_ablation_specs_name_their_runs_and_pass_the_encoder(tmp_path):
    from snce_nav.studies.specs import Spec, experiment_specs, train_command
    specs = experiment_specs("bc-encoder", 0.5, 0.1)
    assert [(s.method, s.encoder) for s in specs] == [("vanilla", "sarl"), ("social", "sarl"),
                                                      ("vanilla", "absolute"), ("social", "absolute")]
    # the SARL rows are the very runs of bc-table (shared, not retrained)
    assert specs[0].name(40, 1) == Spec("vanilla").name(40, 1) == "vanilla_d5000_e40_test_s1"
    assert specs[3].name(40, 0) == "social_d5000_enc-absolute_h1-4_w0.5_t0.1_e40_test_s0"
    cmd = train_command(specs[3], tmp_path, 40, 0, tmp_path / "out")
    assert cmd[cmd.index("--encoder") + 1] == "absolute"
    assert "--encoder" not in train_command(specs[1], tmp_path, 40, 0, tmp_path / "out")


def test_reproduce_encoder_override_names_the_runs_and_is_refused_where_it_cannot_apply(tmp_path, capsys):
    from dataclasses import replace

    from snce_nav.cli.main import main
    from snce_nav.studies.specs import experiment_specs
    # bc-table with the official code's inputs: every run carries the encoder in its name (never shared
    # with the SARL-encoder runs of the same method)
    specs = [replace(s, encoder="absolute", demos=3500) for s in experiment_specs("bc-table", 2.0, 0.2)]
    assert [s.name(40, 0) for s in specs] == ["vanilla_d3500_enc-absolute_e40_test_s0",
                                              "random_d3500_enc-absolute_h1-4_w2_t0.2_e40_test_s0",
                                              "social_d3500_enc-absolute_h1-4_w2_t0.2_e40_test_s0"]
    missing = tmp_path / "no_bag"
    assert main(["reproduce", "bc-encoder", "--encoder", "absolute", "--data", str(missing)]) != 0
    assert "--encoder does not go with bc-encoder" in capsys.readouterr().err
    assert main(["reproduce", "bc-table", "--encoder", "absolute", "--ship", "--data", str(missing)]) != 0
    assert "does not go with --encoder absolute" in capsys.readouterr().err
    assert not missing.exists()


def test_reproduce_refuses_a_method_filter_that_leaves_nothing_before_touching_data(tmp_path, capsys):
    from snce_nav.cli.main import main
    missing = tmp_path / "no_bag"
    assert main(["reproduce", "bc-horizon", "--methods", "vanilla", "--data", str(missing)]) != 0
    assert "leaves no configuration of bc-horizon" in capsys.readouterr().err
    assert not missing.exists()  # nothing was collected


def test_reproduce_refuses_demos_override_for_the_low_data_study(tmp_path, capsys):
    from snce_nav.cli.main import main
    missing = tmp_path / "no_bag"
    assert main(["reproduce", "bc-low-data", "--demos", "2000", "--data", str(missing)]) != 0
    assert "--demos does not go with bc-low-data" in capsys.readouterr().err
    assert not missing.exists()


def test_learning_rate_schedules_follow_their_rules():
    from snce_nav.learn.bc import build, lr_scheduler
    # plateau (the official code's): halved once the objective has not improved by 1 % for epochs/10 epochs
    args = BCArgs(method="vanilla", epochs=20, lr_schedule="plateau")
    _, _, opt = build(args)
    sched = lr_scheduler(opt, args)
    for loss in [1.0, 0.9, 0.8] + [0.799] * 3:  # improving, then flat: patience 2, so halved on the 3rd flat
        sched.step(loss)
    assert opt.param_groups[0]["lr"] == pytest.approx(5e-4)
    for _ in range(4):  # cooldown of 2 epochs, then patience again
        sched.step(0.799)
    assert opt.param_groups[0]["lr"] == pytest.approx(5e-4)
    sched.step(0.799)
    assert opt.param_groups[0]["lr"] == pytest.approx(2.5e-4)
    # cosine: from lr down to 0 over the run's epochs
    args = BCArgs(method="vanilla", epochs=10, lr_schedule="cosine")
    _, _, opt = build(args)
    sched = lr_scheduler(opt, args)
    lrs = []
    for _ in range(10):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()  # no gradients: changes nothing, keeps the scheduler's call order
        sched.step()
    assert lrs[0] == pytest.approx(1e-3) and lrs[5] == pytest.approx(5e-4)
    assert all(a > b for a, b in zip(lrs, lrs[1:])) and opt.param_groups[0]["lr"] == pytest.approx(0.0, abs=1e-12)
    assert lr_scheduler(opt, BCArgs(lr_schedule="constant")) is None


def test_training_records_the_scheduled_learning_rate(demo_bag, tmp_path):
    result = train(BCArgs(data=demo_bag, method="social", demos=40, epochs=4, checkpoint_every=2, out=tmp_path,
                          eval_last=0, progress=False, lr_schedule="cosine"))
    lrs = [row["lr"] for row in result.losses]
    assert lrs[0] == pytest.approx(1e-3) and lrs == sorted(lrs, reverse=True) and lrs[-1] < 5e-4


def test_an_unknown_schedule_is_refused_before_the_bag_is_read(tmp_path):
    with pytest.raises(ValueError, match="--lr-schedule must be one of constant, plateau, cosine"):
        train(BCArgs(data=tmp_path / "no_bag", lr_schedule="step", out=tmp_path / "out", progress=False))
    assert not (tmp_path / "out").exists()


def test_schedule_specs_name_their_runs_and_pass_the_schedule(tmp_path, capsys):
    from snce_nav.cli.main import main
    from snce_nav.studies.specs import Spec, experiment_specs, train_command
    specs = experiment_specs("bc-schedule", 0.5, 0.1)
    assert [(s.method, s.schedule, s.eval_phase) for s in specs][:2] == [("vanilla", "constant", "val"),
                                                                        ("social", "constant", "val")]
    assert {s.schedule for s in specs} == {"constant", "plateau", "cosine"}
    # the constant rows are the sweep's runs (shared, not retrained)
    assert specs[1].name(40, 0) == "social_d5000_h1-4_w0.5_t0.1_e40_val_s0"
    assert Spec("vanilla", schedule="plateau").name(40, 0) == "vanilla_d5000_lr-plateau_e40_test_s0"
    cmd = train_command(Spec("social", weight=0.5, temperature=0.1, schedule="plateau"), tmp_path, 40, 0, tmp_path)
    assert cmd[cmd.index("--lr-schedule") + 1] == "plateau"
    constant = train_command(specs[1], tmp_path, 40, 0, tmp_path)  # the legacy studies' rate, not the default
    assert constant[constant.index("--lr-schedule") + 1] == "constant"
    assert "--lr-schedule" not in train_command(Spec("social", schedule="cosine"), tmp_path, 40, 0, tmp_path)
    missing = tmp_path / "no_bag"
    assert main(["reproduce", "bc-schedule", "--lr-schedule", "cosine", "--data", str(missing)]) != 0
    assert "--lr-schedule does not go with bc-schedule" in capsys.readouterr().err
    assert not missing.exists()


@pytest.mark.parametrize("preset", ["ours", "official"])
def test_fused_training_follows_autograd_training_and_saves_plain_checkpoints(demo_bag, tmp_path, preset):
    # the default step (hand-written network backward, flat Adam, compiled key kernel) and --no-fused
    # (autograd) train the same way up to rounding, on our network and loss and on the official ones;
    # checkpoints hold the network's own tensors only
    from snce_nav.learn.presets import resolve
    runs = {fused: train(resolve(preset, dict(data=demo_bag, method="social", demos=40, epochs=2, checkpoint_every=1,
                                              seed=5, out=tmp_path / str(fused), eval_last=0, progress=False,
                                              fused=fused)))
            for fused in (True, False)}
    for a, b in zip(runs[True].losses, runs[False].losses):
        assert a["task"] == pytest.approx(b["task"], rel=1e-3) and a["snce"] == pytest.approx(b["snce"], rel=1e-3)
    sd = torch.load(runs[True].checkpoints[-1], weights_only=True)
    net = ImitationNetwork() if preset == "ours" else ImitationNetwork("world", "linear", clip_speed=False)
    assert list(sd) == list(net.state_dict())
    assert all(t.untyped_storage().nbytes() == t.numel() * t.element_size() for t in sd.values())
    net.load_state_dict(sd)


def test_eval_checkpoints_applies_the_protocol_to_a_window_of_epochs(demo_bag, tmp_path, capsys):
    from snce_nav.cli.main import main
    from snce_nav.eval.protocol import evaluate_checkpoints
    run = tmp_path / "run"
    train(BCArgs(data=demo_bag, method="vanilla", demos=40, epochs=3, checkpoint_every=1, seed=3, out=run,
                 eval_last=0, progress=False))
    out = tmp_path / "window.json"
    assert main(["eval-checkpoints", str(run), "--epochs", "2", "3", "--episodes", "6", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert [c["checkpoint"] for c in result["runs"][0]["checkpoints"]] == ["epoch_0002.pt", "epoch_0003.pt"]
    direct = evaluate_checkpoints([run / "epoch_0002.pt", run / "epoch_0003.pt"], SimConfig(), 6, "test")
    assert result["runs"][0]["collision_mean"] == direct["collision_mean"]
    assert result["pooled"]["checkpoints"] == 2 and result["pooled"]["reward"] == pytest.approx(direct["reward_mean"])
    assert "| pooled | 2 |" in capsys.readouterr().out
    # a window without checkpoints, a reversed window and a missing run: one clear line each, exit != 0
    assert main(["eval-checkpoints", str(run), "--epochs", "10", "20"]) != 0
    assert "no checkpoint between epochs 10 and 20 (it has epochs 1-3)" in capsys.readouterr().err
    assert main(["eval-checkpoints", str(run), "--epochs", "3", "2"]) != 0
    assert "the first epoch is after the last" in capsys.readouterr().err
    assert main(["eval-checkpoints", str(tmp_path / "nope"), "--epochs", "1", "2"]) != 0
    assert "no such train-bc run directory" in capsys.readouterr().err
