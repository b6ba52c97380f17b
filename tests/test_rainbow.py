"""Rainbow's pieces against hand computations and brute-force references: sum tree, n-step targets and
futures, the C51 projection, noisy layers, double-Q target selection, prioritized replay."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from snce_nav.rl.buffer import ReplayError
from snce_nav.policies.rainbow_net import NoisyLinear, RainbowNetwork, world_actions
from snce_nav.policies.sarl import holonomic_actions
from snce_nav.rl.rainbow import TrainingError, categorical_targets, project_distribution, update
from snce_nav.rl.replay import PrioritizedReplay, SumTree, episode_transitions


# ---------------------------------------------------------------------------------------- sum tree
def test_sum_tree_samples_in_proportion_to_priority():
    tree = SumTree(6)  # not a power of two: 8 leaves, two never used
    priority = np.array([1.0, 2.0, 3.0, 4.0, 0.0, 10.0])
    tree.update(np.arange(6), priority)
    assert tree.total == pytest.approx(20.0)
    rng = np.random.default_rng(0)
    leaves = tree.find(rng.uniform(0, tree.total, 200_000))
    freq = np.bincount(leaves, minlength=6) / len(leaves)
    np.testing.assert_allclose(freq, priority / priority.sum(), atol=0.005)
    assert (leaves != 4).all()  # a zero priority is never drawn


def test_sum_tree_find_at_the_boundaries_and_after_updates():
    tree = SumTree(4)
    tree.update(np.arange(4), np.array([1.0, 2.0, 3.0, 4.0]))
    # prefix sums 1, 3, 6, 10: mass m picks the leaf i with sum(p_<i) <= m < sum(p_<=i)
    np.testing.assert_array_equal(tree.find(np.array([0.0, 0.999, 1.0, 2.9, 3.0, 5.99, 6.0, 9.99])),
                                  [0, 0, 1, 1, 2, 2, 3, 3])
    tree.update(np.array([1, 1]), np.array([5.0, 0.5]))  # a repeated index keeps its last value
    assert tree.total == pytest.approx(8.5)
    np.testing.assert_array_equal(tree.find(np.array([1.2, 1.6, 4.4, 4.6])), [1, 2, 2, 3])
    tree.update(np.array([3]), np.array([0.0]))
    assert tree.find(np.array([np.nextafter(tree.total, 0)]))[0] == 2  # the last leaf with priority
    with pytest.raises(ReplayError):
        tree.update(np.array([0]), np.array([np.nan]))


# ---------------------------------------------------------------------------------------- n-step
def _episode(T: int, N: int = 2):
    rng = np.random.default_rng(1)
    states = rng.normal(size=(T + 1, N, 13)).astype(np.float32)
    robot = np.cumsum(rng.normal(size=(T + 1, 2)), axis=0)
    humans = rng.normal(size=(T + 1, N, 2))
    return states, np.ones((T + 1, N), bool), np.arange(T) % 81, robot, humans


def test_n_step_returns_discounts_and_next_states_by_hand():
    states, masks, actions, robot, humans = _episode(4)
    rewards = np.array([1.0, 2.0, 3.0, 4.0])
    g = 0.5
    out = episode_transitions(states, masks, actions, rewards, robot, humans, np.array([0.0, 9.0]), True, 2, g, (1,))
    np.testing.assert_allclose(out["reward"], [1 + g * 2, 2 + g * 3, 3 + g * 4, 4])
    np.testing.assert_allclose(out["discount"], [g ** 2, g ** 2, 0.0, 0.0])  # the last two reach the terminal s_4
    np.testing.assert_array_equal(out["next_state"], states[[2, 3, 4, 4]])
    timeout = episode_transitions(states, masks, actions, rewards, robot, humans, np.array([0.0, 9.0]), False, 2, g,
                                  (1,))
    np.testing.assert_allclose(timeout["discount"], [g ** 2, g ** 2, g ** 2, g])  # a timeout bootstraps from s_4
    one = episode_transitions(states, masks, actions, rewards, robot, humans, np.array([0.0, 9.0]), True, 1, g, (1,))
    np.testing.assert_allclose(one["reward"], rewards)
    np.testing.assert_allclose(one["discount"], [g, g, g, 0.0])


def test_futures_are_in_the_goal_frame_of_the_step_and_masked_past_the_end():
    T = 3
    states, masks, actions, _, _ = _episode(T)
    robot = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0], [1.0, 2.0]])  # goal straight up (+y)
    humans = np.zeros((T + 1, 2, 2))
    humans[:, 0] = [1.0, 0.0]
    out = episode_transitions(states, masks, actions, np.zeros(T), robot, humans, np.array([0.0, 10.0]), False, 1,
                              0.9, (1, 2))
    # goal frame: x towards the goal (+y world), y to its left (-x world)
    np.testing.assert_allclose(out["robot_future"][0], [[1.0, 0.0], [2.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(out["robot_future"][2, 0], [0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(out["human_future"][1, 0, 0], [-1.0, -1.0], atol=1e-12)
    np.testing.assert_array_equal(out["future_mask"], [[True, True], [True, True], [True, False]])


# ---------------------------------------------------------------------------------------- C51
def _projection_reference(p, r, d, z):
    """C51's projection, atom by atom."""
    v_min, v_max, K = z[0], z[-1], len(z)
    dz = (v_max - v_min) / (K - 1)
    out = np.zeros(K)
    for j in range(K):
        tz = min(max(r + d * z[j], v_min), v_max)
        b = (tz - v_min) / dz
        lo, hi = math.floor(b), math.ceil(b)
        if lo == hi:
            out[lo] += p[j]
        else:
            out[lo] += p[j] * (hi - b)
            out[hi] += p[j] * (b - lo)
    return out


def test_c51_projection_matches_the_atom_by_atom_reference():
    rng = np.random.default_rng(2)
    z = torch.linspace(-2.0, 2.0, 51, dtype=torch.float64)
    B = 64
    probs = torch.softmax(torch.as_tensor(rng.normal(size=(B, 51))), dim=1)
    returns = torch.as_tensor(rng.uniform(-3, 3, B))
    discounts = torch.as_tensor(rng.choice([0.0, 0.5, 0.95, 1.0], B))
    returns[:4] = torch.tensor([0.08, 0.0, -2.0, 2.0])  # on atoms and at the edges
    discounts[:4] = torch.tensor([1.0, 0.0, 0.0, 1.0])
    got = project_distribution(probs, returns, discounts, z)
    want = np.stack([_projection_reference(probs[i].numpy(), float(returns[i]), float(discounts[i]), z.numpy())
                     for i in range(B)])
    np.testing.assert_allclose(got.numpy(), want, atol=1e-12)
    np.testing.assert_allclose(got.sum(1).numpy(), 1.0, atol=1e-12)
    # a terminal transition puts all its mass around R
    assert got[1, 25] == pytest.approx(1.0)


# ---------------------------------------------------------------------------------------- noisy layer
def test_noisy_layer_is_factorised_gaussian_and_resamples():
    torch.manual_seed(0)
    layer = NoisyLinear(5, 3)
    x = torch.randn(4, 5)
    g = torch.Generator().manual_seed(1)
    layer.reset_noise(g)
    y1 = layer(x)
    f = lambda e: e.sign() * e.abs().sqrt()  # noqa: E731
    g = torch.Generator().manual_seed(1)
    eps_in, eps_out = f(torch.randn(5, generator=g)), f(torch.randn(3, generator=g))
    weight = layer.weight_mu + layer.weight_sigma * torch.outer(eps_out, eps_in)
    bias = layer.bias_mu + layer.bias_sigma * eps_out
    torch.testing.assert_close(y1, x @ weight.T + bias)
    torch.testing.assert_close(layer(x), y1)  # the same noise until reset
    layer.reset_noise()
    assert not torch.allclose(layer(x), y1)
    layer.eval()  # evaluation: the mean weights, whatever the noise
    torch.testing.assert_close(layer(x), x @ layer.weight_mu.T + layer.bias_mu)


def test_the_taken_actions_head_is_the_full_heads_row():
    # head_at(h, a) = head(h)[rows, a], with the noise on (training) and off, gradients included
    torch.manual_seed(0)
    net = RainbowNetwork()
    net.reset_noise(torch.Generator().manual_seed(2))
    h = torch.randn(24, net.config.feature_dim)
    action = torch.randint(81, (24,))
    for mode in (net.train, net.eval):
        mode()
        full = net.head(h)[torch.arange(24), action]
        grads_full = torch.autograd.grad(full.exp().pow(2).sum(), list(net.parameters()), allow_unused=True)
        taken = net.head_at(h, action)
        grads_taken = torch.autograd.grad(taken.exp().pow(2).sum(), list(net.parameters()), allow_unused=True)
        torch.testing.assert_close(taken, full, rtol=1e-5, atol=1e-6)
        for a, b in zip(grads_taken, grads_full):
            assert (a is None) == (b is None)
            if a is not None:
                torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


# ---------------------------------------------------------------------------------------- double Q
def _batch(B=32, N=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"state": torch.randn(B, N, 13, generator=g), "mask": torch.ones(B, N, dtype=torch.bool),
            "action": torch.randint(81, (B,), generator=g), "reward": torch.randn(B, generator=g) * 0.5,
            "next_state": torch.randn(B, N, 13, generator=g), "next_mask": torch.ones(B, N, dtype=torch.bool),
            "discount": torch.full((B,), 0.9), "robot_future": torch.randn(B, 4, 2, generator=g),
            "human_future": torch.randn(B, 4, N, 2, generator=g), "future_mask": torch.ones(B, 4, dtype=torch.bool)}


def test_double_q_bootstraps_the_target_distribution_of_the_online_greedy_action():
    torch.manual_seed(0)
    online, target = RainbowNetwork().eval(), RainbowNetwork().eval()  # eval: no noise, reproducible
    batch = _batch()
    got = categorical_targets(online, target, batch)
    with torch.no_grad():
        online_best = online.q_values(batch["next_state"], batch["next_mask"]).argmax(1)
        target_best = target.q_values(batch["next_state"], batch["next_mask"]).argmax(1)
        p = target(batch["next_state"], batch["next_mask"])[0].exp()
    assert (online_best != target_best).any()  # otherwise this test could not tell them apart
    rows = torch.arange(len(online_best))
    want = project_distribution(p[rows, online_best], batch["reward"], batch["discount"], target.support)
    torch.testing.assert_close(got, want)
    other = project_distribution(p[rows, target_best], batch["reward"], batch["discount"], target.support)
    assert not torch.allclose(got, other)


def test_update_lowers_the_loss_and_a_nan_loss_names_the_step():
    torch.manual_seed(0)
    online, target = RainbowNetwork(), RainbowNetwork()
    target.load_state_dict(online.state_dict())
    opt = torch.optim.Adam(online.parameters(), lr=1e-3)
    batch, w = _batch(), torch.ones(32)
    first = update(online, target, None, 1.0, opt, batch, w, step=1).rl_loss
    for step in range(2, 30):
        last = update(online, target, None, 1.0, opt, batch, w, step=step)
    assert last.rl_loss < first and last.priorities.shape == (32,)
    with torch.no_grad():
        online.feature.weight[0, 0] = float("nan")
    with pytest.raises(TrainingError, match="non-finite loss at update 31"):
        update(online, target, None, 1.0, opt, batch, w, step=31)


def test_world_actions_turn_the_goal_frame_set_towards_the_goal():
    pos, goal = np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([[0.0, 4.0], [-1.0, 1.0]])
    fastest_straight = 5  # heading 0, the fifth (top) speed
    got = world_actions(np.array([fastest_straight, 0]), pos, goal, np.array([1.0, 1.0]))
    np.testing.assert_allclose(got[0], [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(got[1], [0.0, 0.0])  # stop
    assert np.allclose(holonomic_actions(1.0)[fastest_straight], [1.0, 0.0])


# ---------------------------------------------------------------------------------------- replay
def test_prioritized_replay_weights_priorities_and_state_round_trip():
    states, masks, actions, robot, humans = _episode(10, N=2)
    tr = episode_transitions(states, masks, actions, np.ones(10), robot, humans, np.array([0.0, 5.0]), True, 3, 0.9,
                             (1, 2))
    replay = PrioritizedReplay(16, human_num=2, horizons=2)
    replay.add(tr)
    replay.add(tr)  # 20 transitions into 16 slots: the ring keeps the newest
    assert len(replay) == 16
    rng = np.random.default_rng(0)
    slots, batch, weights = replay.sample(8, beta=0.5, rng=rng)
    assert batch["state"].shape == (8, 2, 13) and batch["human_future"].shape == (8, 2, 2, 2)
    np.testing.assert_allclose(weights.numpy(), 1.0)  # equal priorities: equal weights
    replay.update_priorities(np.array([0]), np.array([100.0]))
    slots, _, weights = replay.sample(4000, beta=1.0, rng=rng)
    share = np.mean(slots == 0)
    p0 = (100.0 + 1e-6) ** 0.5
    assert share == pytest.approx(p0 / (p0 + 15 * 1.0), abs=0.03)
    assert weights[slots == 0].max() < weights[slots != 0].min()  # the frequent one weighs less
    copy = PrioritizedReplay(16, human_num=2, horizons=2)
    copy.load_state_dict(replay.state_dict())
    assert copy.tree.total == replay.tree.total and len(copy) == 16
    torch.testing.assert_close(copy.buffer.data["reward"], replay.buffer.data["reward"])
    with pytest.raises(ReplayError, match="replay field"):
        PrioritizedReplay(16, human_num=3, horizons=2).load_state_dict(replay.state_dict())
