"""The official and ours presets: their values, the departures between them, and the official code's
variants they switch on (noise, event encoder, network, frames, data split), trained for real on a bag."""
import json
from dataclasses import fields

import numpy as np
import pytest
import torch

from snce_nav.cli.main import main
from snce_nav.data import read_bag
from snce_nav.learn.bc import RunDirError, claim_run_dir
from snce_nav.learn.bc_config import BCArgs
from snce_nav.learn.demos import demonstrations_from_episodes, first_samples, official_split
from snce_nav.learn.presets import (DEPARTURES, METHODS, OFFICIAL, OFFICIAL_BY_METHOD, ablation_values,
                                    preset_values, resolve, source)
from snce_nav.policies.bc_policy import (ImitationNetwork, ImitationPolicy, WorldStateEncoder,
                                         load_imitation_network, world_joint_state)
from snce_nav.policies.sarl import goal_frame, to_goal_frame
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.snce import SocialNCE, SocialNCEConfig
from snce_nav.snce.heads import OfficialEventEncoder
from snce_nav.snce.sampling import positive_samples, random_negatives

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def demo_bag(orca_demos):
    return orca_demos(30)


def test_the_departures_lead_from_official_to_ours_one_difference_at_a_time():
    defaults = {f.name: f.default for f in fields(BCArgs)}
    covered = [k for d in DEPARTURES for k in d.fields]
    assert len(covered) == len(set(covered))  # each field changes in one step only
    for method in METHODS:
        official = preset_values("official", method)
        assert BCArgs(**ablation_values(len(DEPARTURES), method), method=method).config() == \
            BCArgs(method=method).config() == resolve("ours", {"method": method}).config()
        # every official value that is not ours is some departure's
        assert {k for k, v in official.items() if v != defaults[k]} <= set(covered)
    for d in DEPARTURES:  # no empty step: each changes the configuration of some method
        assert any(ablation_values(i, m) != ablation_values(i + 1, m)
                   for m in METHODS for i in [DEPARTURES.index(d)])
    for key, setting in {**OFFICIAL, **OFFICIAL_BY_METHOD["random"]}.items():
        assert setting.source and (":" in setting.source or setting.source.startswith("ours")), key
    assert "sampling.py:15" in source("noise_distribution", "social")


def test_official_values_per_method_and_flags_override_them():
    social, random, vanilla = (resolve("official", {"method": m}) for m in METHODS[::-1])
    assert (social.noise_distribution, social.head, social.encoder, social.speed_clip) == ("uniform", "linear",
                                                                                          "world", False)
    assert (social.weight, social.temperature, social.horizon, random.horizon) == (2.0, 0.2, "1-4", "4")
    assert (social.projection_hidden, social.event_hidden, social.lr_schedule) == (16, 8, "plateau")
    assert random.random_noise and not social.random_noise and vanilla.weight == 0.0
    assert (social.demos, social.holdout_fraction, social.sample_fraction, social.eval_last) == (10000, 0.3, 0.5, 11)
    assert resolve("official", {"method": "social", "epochs": 3, "head": "mlp"}).epochs == 3
    assert resolve(None, {}) == BCArgs()
    with pytest.raises(ValueError, match="--preset must be"):
        preset_values("paper", "social")


def test_the_official_split_keeps_35_percent_of_the_leading_samples(demo_bag):
    assert official_split(10_000, 0.3, 0.5) == 3500 and official_split(413_027, 0.3, 0.5) == 144_559
    data = demonstrations_from_episodes(read_bag(demo_bag))
    head = first_samples(data, official_split(len(data), 0.3, 0.5))
    assert len(head) == int((len(data) - int(0.3 * len(data))) * 0.5)
    assert torch.equal(head.state, data.state[:len(head)]) and head.episodes == int(data.episode[len(head) - 1]) + 1
    with pytest.raises(ValueError, match="samples asked"):
        first_samples(data, len(data) + 1)


def test_the_sample_filter_benchmark_computes_the_official_step_values():
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from official_sample_filter import step_values

    rng = np.random.default_rng(3)
    rewards = np.concatenate([rng.uniform(-0.02, 0.0, 30), [1.0]])
    gamma, dt, v_pref = 0.9, 0.25, 1.0
    # the official update_memory's expression, term by term
    expected = [sum(gamma ** (max(t - i, 0) * dt * v_pref) * r * (1 if t >= i else 0) for t, r in enumerate(rewards))
                for i in range(len(rewards))]
    np.testing.assert_allclose(step_values(rewards, gamma, dt, v_pref), expected, rtol=1e-12, atol=1e-15)
    assert (step_values(np.array([-0.01, -0.01, -0.25]), gamma, dt, v_pref) < 0).all()


def test_world_inputs_world_keys_and_the_official_validity(demo_bag):
    episodes = read_bag(demo_bag)
    ours = demonstrations_from_episodes(episodes)
    world = demonstrations_from_episodes(episodes, inputs="world", key_frame="world", key_validity="official")
    ep, T = episodes[0], episodes[0].steps
    assert world.state.shape[1:] == (5, 10)
    expect = world_joint_state(ep.robot_path[:T], ep.robot_vel[:T], np.broadcast_to(ep.robot_goal, (T, 2)),
                               ep.human_paths[:T], ep.human_vel[:T])
    assert np.array_equal(world.state[:T].numpy(), expect)
    assert np.allclose(world.label[:T].numpy(), ep.labels, atol=1e-6)  # the clean expert action, world frame
    cos, sin = goal_frame(ep.robot_path[:T], np.broadcast_to(ep.robot_goal, (T, 2)))
    rotated = to_goal_frame(world.robot_future[:T].numpy().astype(np.float64), cos[:, None], sin[:, None])
    assert np.allclose(rotated, ours.robot_future[:T].numpy(), atol=1e-5)  # the same offsets, other axes
    # official: a sample keeps its keys only while t + 4 <= T - 1, for every horizon at once
    t = np.arange(T)
    assert np.array_equal(world.future_mask[:T].numpy(), np.repeat((t + 4 <= T - 1)[:, None], 4, axis=1))
    assert ours.future_mask[T - 1].tolist() == [True, False, False, False]


def test_uniform_noise_is_the_official_box_and_the_default_is_unchanged():
    future = torch.zeros(2000, 4, 2)
    eps = positive_samples(future, 0.05, torch.Generator().manual_seed(0), "uniform")
    assert eps.abs().max() <= 0.025 and abs(float(eps.std()) - 0.05 / np.sqrt(12)) < 1e-3
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    assert torch.equal(positive_samples(future, 0.05, g1), future + torch.randn(future.shape, generator=g2) * 0.05)
    neg, _ = random_negatives(future, 10, generator=torch.Generator().manual_seed(1))
    radius = neg.norm(dim=-1)
    assert radius.min() >= 0.6 and radius.max() <= 2.6
    noisy, _ = random_negatives(future, 10, generator=torch.Generator().manual_seed(1), noise=0.05,
                                distribution="uniform")
    assert 0 < float((noisy - neg).abs().max()) <= 0.025 + 1e-6


def test_info_nce_across_horizons_is_the_official_cross_entropy():
    """The official loss (contrastive.py: a row per sample and horizon, [positive, every horizon's
    negatives] / tau, cross-entropy towards the positive) is ours with across_horizons on valid keys."""
    from snce_nav.snce import info_nce

    g = torch.Generator().manual_seed(0)
    unit = lambda *shape: torch.nn.functional.normalize(torch.randn(*shape, generator=g), dim=-1)  # noqa: E731
    B, H, M, D, tau = 7, 4, 40, 8, 0.2
    q, pos, neg = unit(B, D), unit(B, H, D), unit(B, H, M, D)
    sim_pos = (q[:, None] * pos).sum(-1)  # (B, H)
    sim_neg = (q[:, None, None] * neg).sum(-1).reshape(B, H * M)
    logits = torch.cat([sim_pos.reshape(-1, 1), sim_neg.repeat_interleave(H, dim=0)], dim=1) / tau
    official = torch.nn.functional.cross_entropy(logits, torch.zeros(B * H, dtype=torch.long))
    ours = info_nce(q, pos, neg, torch.ones(B, H, dtype=torch.bool), torch.ones(B, H, M, dtype=torch.bool), tau, True)
    assert torch.allclose(ours, official, atol=1e-6)


def test_the_official_event_encoder_has_its_layers_and_time_input():
    enc = OfficialEventEncoder(8, 8, (1, 2, 3, 4))
    assert enc.time_input(torch.tensor([1.0, 2.0, 3.0, 4.0])).tolist() == [-1.5, -0.5, 0.5, 1.5]
    shapes = [tuple(p.shape) for p in enc.parameters()]
    assert shapes == [(8, 1), (8,), (8, 2), (8,), (8, 16), (8,), (8, 8), (8,)]
    keys = enc(torch.randn(3, 4, 7, 2), torch.tensor([1.0, 2.0, 3.0, 4.0])[None, :, None])
    assert keys.shape == (3, 4, 7, 8) and torch.allclose(keys.norm(dim=-1), torch.ones(3, 4, 7))
    spatial = OfficialEventEncoder(8, 8, (4,), temporal=False)
    assert [tuple(p.shape) for p in spatial.parameters()] == [(8, 2), (8,), (8, 8), (8,)]
    torch.manual_seed(0)
    snce = SocialNCE(64, SocialNCEConfig(event_encoder="official", event_hidden_dim=8, horizons=(1, 2, 3, 4)))
    assert isinstance(snce.event_encoder, OfficialEventEncoder) and snce.event_encoder.temporal is not None
    h = torch.randn(6, 64, requires_grad=True)
    loss = snce(h, torch.randn(6, 4, 2), torch.randn(6, 4, 5, 2), torch.ones(6, 4, dtype=torch.bool),
                torch.ones(6, 5, dtype=torch.bool), generator=torch.Generator().manual_seed(0))
    loss.backward()
    # autograd reaches the query and both branches of the key encoder, time and location
    assert torch.isfinite(loss) and h.grad.abs().sum() > 0
    assert snce.event_encoder.temporal[0].weight.grad.abs().sum() > 0
    assert snce.event_encoder.spatial[0].weight.grad.abs().sum() > 0


def test_the_world_network_is_the_official_one_and_deploys_unclipped():
    net = ImitationNetwork("world", "linear", clip_speed=False)
    assert isinstance(net.encoder, WorldStateEncoder)
    # the official ExtendedNetwork's parameters: robot 4-32-32, humans 20-64-64, head 64-32, joint 64-64,
    # pairwise 64-64-64, attention 64-64-1, task 4-64-64, joint encoder 128-64, planner 64-2
    official = ((4 * 32 + 32) + (32 * 32 + 32) + (20 * 64 + 64) + (64 * 64 + 64) + (64 * 32 + 32) + (64 * 64 + 64)
                + 2 * (64 * 64 + 64) + (64 * 64 + 64) + (64 + 1) + (4 * 64 + 64) + (64 * 64 + 64) + (128 * 64 + 64)
                + (64 * 2 + 2))
    assert sum(p.numel() for p in net.parameters()) == official
    with torch.no_grad():
        net.head[0].bias.fill_(5.0)  # far above v_pref
    config = SimConfig()
    obs = CrowdSim(config).reset(phase_seeds("test", 3))
    policy = ImitationPolicy(net)
    policy.reset(config, 3)
    speed = np.hypot(*policy.act(obs).T)
    assert (speed > 2 * config.robot_v_pref).all()  # not clipped
    clipped = ImitationPolicy(ImitationNetwork("world", "linear"))
    with torch.no_grad():
        clipped.model.head[0].bias.fill_(5.0)
    clipped.reset(config, 3)
    assert np.allclose(np.hypot(*clipped.act(obs).T), config.robot_v_pref)


def test_the_world_encoder_reads_humans_with_their_offsets_to_the_others_in_order():
    torch.manual_seed(0)
    enc = WorldStateEncoder()
    state = torch.randn(2, 5, 10)
    state[:, :, :6] = state[:, :1, :6]  # the robot's state on every row
    human = state[..., 6:10]
    # the official MultiAgentTransform: row i = [s_i, s_j - s_i for j != i, in j order]
    rows = torch.stack([torch.cat([human[:, i]] + [human[:, j] - human[:, i] for j in range(5) if j != i], dim=-1)
                        for i in range(5)], dim=1)
    emb_human = enc.human_head(enc.human_encoder(rows))
    pair = enc.joint_embedding(torch.cat([enc.robot_encoder(state[:, 0, :4])[:, None].expand(2, 5, -1), emb_human], -1))
    crowd = (torch.softmax(enc.attention(pair), dim=1) * enc.pairwise(pair)).sum(1)
    task = enc.task_encoder(torch.cat([state[:, 0, 4:6] - state[:, 0, :2], state[:, 0, 2:4]], dim=-1))
    expect = enc.joint_encoder(torch.cat([task, crowd], dim=-1))
    assert torch.allclose(enc(state, torch.ones(2, 5, dtype=torch.bool)), expect, atol=1e-6)
    with pytest.raises(ValueError, match="built for 5 humans"):
        enc(torch.randn(1, 3, 10), torch.ones(1, 3, dtype=torch.bool))


def test_train_bc_with_the_official_preset_trains_and_refuses_another_configuration(demo_bag, tmp_path, capsys):
    common = ["--data", str(demo_bag), "--demos", "30", "--epochs", "2", "--checkpoint-every", "1",
              "--eval-episodes", "10", "--no-progress"]
    for method in ("social", "random"):
        out = tmp_path / method
        assert main(["train-bc", "--preset", "official", "--method", method, *common, "--out", str(out)]) == 0
        run = json.loads((out / "run.json").read_text())
        expect = resolve("official", {"method": method, "epochs": 2, "demos": 30, "checkpoint_every": 1,
                                      "eval_episodes": 10, "data": demo_bag, "out": out, "progress": False})
        assert json.loads((out / "config.json").read_text()) == expect.config()
        assert run["args"]["noise_distribution"] == "uniform" and run["evaluation"]["phase"] == "test"
        assert len(run["cases"]["outcome"]) == 2 and len(run["cases"]["outcome"][0]) == 10
        assert run["cases"]["outcome"][1].count("C") / 10 == run["evaluation"]["checkpoints"][1]["collision"]
        net = load_imitation_network(out / run["checkpoints"][-1])
        assert (net.encoder_kind, net.head_kind, net.clip_speed) == ("world", "linear", False)
        samples = official_split(len(demonstrations_from_episodes(
            [e for e in read_bag(demo_bag) if e.outcome.name == "SUCCESS"])), 0.3, 0.5)
        assert run["samples"] == samples
    capsys.readouterr()
    # the same directory with another configuration: one line naming it, nothing overwritten
    before = (tmp_path / "social" / "run.json").read_bytes()
    assert main(["train-bc", "--preset", "official", "--method", "social", *common, "--seed", "1",
                 "--out", str(tmp_path / "social")]) == 2
    err = capsys.readouterr().err
    assert "another configuration (seed = 0 there, 1 now)" in err and len(err.strip().splitlines()) == 1
    assert (tmp_path / "social" / "run.json").read_bytes() == before
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    (legacy / "epoch_0001.pt").write_bytes(b"")
    with pytest.raises(RunDirError, match="without config.json"):
        claim_run_dir(BCArgs(out=legacy))
    (legacy / "config.json").write_text('{"seed": 0, "met')  # truncated
    with pytest.raises(RunDirError, match="config.json: not a readable run configuration"):
        claim_run_dir(BCArgs(out=legacy))
