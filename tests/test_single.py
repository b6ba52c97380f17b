"""The one-observation decisions (snce_nav/policies/single.py) equal the modules' own: to the bit (imitation,
SARL), in the chosen action (Rainbow, whose Q-values equal to float32 rounding)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from snce_nav.policies import single
from snce_nav.policies.bc_policy import ImitationNetwork, ImitationPolicy
from snce_nav.policies.rainbow_net import RainbowNetwork
from snce_nav.policies.rainbow_policy import RainbowPolicy
from snce_nav.policies.registry import make_policy
from snce_nav.policies.sarl import rotate_joint_state
from snce_nav.sim.config import Kinematics, SimConfig, phase_seeds
from snce_nav.sim.crowd_sim import CrowdSim


def test_the_joint_state_of_one_row_is_the_batched_one_to_the_bit():
    rng = np.random.default_rng(3)
    for k in range(300):
        n = int(rng.integers(1, 8))
        robot = [rng.normal(0, 4, 2), rng.normal(0, 1, 2), rng.normal(0, 4, 2), rng.uniform(0.1, 0.5),
                 rng.uniform(0.5, 1.5)]
        humans = [rng.normal(0, 4, (n, 2)), rng.normal(0, 1, (n, 2)), rng.uniform(0.1, 0.5, n), rng.random(n) < 0.8]
        theta = rng.uniform(-4, 4) if k % 2 else None
        batched = rotate_joint_state(*[np.asarray(a)[None] for a in robot + humans],
                                     robot_theta=None if theta is None else np.array([theta]))[0]
        one = single.joint_state(*robot, *humans, robot_theta=theta)
        assert one.dtype == np.float32 and one.tobytes() == batched.tobytes()


def _play(policy, config: SimConfig, seeds) -> list[np.ndarray]:
    """Every action of the episodes of ``seeds``, one observation at a time."""
    actions = []
    for seed in seeds:
        sim = CrowdSim(config)
        policy.reset(config, 1)
        obs = sim.reset([seed])
        while not sim.done[0]:
            action = policy.act(obs)
            actions.append(action)
            obs, _ = sim.step(action)
    return actions


def _same_with_and_without(policy, config: SimConfig, seeds) -> None:
    assert policy.single is not None
    fast = _play(policy, config, seeds)
    layers, policy.single = policy.single, None
    slow = _play(policy, config, seeds)
    policy.single = layers
    assert len(fast) == len(slow) and all(a.tobytes() == b.tobytes() for a, b in zip(fast, slow))


@pytest.mark.parametrize("head, unicycle", [("mlp", False), ("linear", False), ("mlp", True)])
def test_an_imitation_network_decides_one_observation_as_its_module_does(head, unicycle):
    torch.manual_seed(0)
    kinematics = Kinematics.UNICYCLE if unicycle else Kinematics.HOLONOMIC
    policy = ImitationPolicy(ImitationNetwork("sarl", head), name="bc", frozen=True)
    _same_with_and_without(policy, SimConfig(kinematics=kinematics), phase_seeds("val", 3))


def test_the_shipped_policies_decide_one_observation_as_their_modules_do():
    for name in ("bc-snce", "rainbow-snce"):
        _same_with_and_without(make_policy(name), SimConfig(), phase_seeds("val", 2))


def test_a_rainbow_network_decides_one_observation_as_its_module_does_and_only_when_frozen():
    torch.manual_seed(1)
    model = RainbowNetwork().eval()
    _same_with_and_without(RainbowPolicy(model, frozen=True), SimConfig(), phase_seeds("val", 2))
    assert RainbowPolicy(model).single is None  # a network being trained is read through its module
    assert RainbowPolicy(model, explore=True, frozen=True).single is None  # noisy exploration: the module's noise
    assert ImitationPolicy(ImitationNetwork("world"), frozen=True).single is None  # other encoders: the module


def test_observations_with_people_out_of_view_and_finished_episodes_decide_as_the_modules_do():
    """Absent humans (masked), one person in view, nobody in view (the goal action) and a finished episode."""
    config = SimConfig()
    sim = CrowdSim(config)
    policies = [make_policy("bc-snce"), make_policy("rainbow-snce")]
    for policy in policies:
        policy.reset(config, 1)
    obs = sim.reset([phase_seeds("val", 1)[0]])
    for _ in range(6):
        obs, _ = sim.step(policies[0].act(obs))
    cases = []
    for absent in ([1, 3], [0, 1, 2, 3], [0, 1, 2, 3, 4]):
        masked = obs.select(np.array([0]))
        masked.human_mask[0, absent] = False
        cases.append(masked)
    finished = obs.select(np.array([0]))
    finished.active[0] = False
    cases.append(finished)
    for policy in policies:
        for case in cases:
            fast = policy.act(case)
            layers, policy.single = policy.single, None
            slow = policy.act(case)
            policy.single = layers
            assert fast.tobytes() == slow.tobytes()


def test_the_lookahead_value_pass_equals_the_value_network_at_every_batch_size_and_mask():
    from snce_nav.policies.sarl import SarlValueNetwork

    torch.manual_seed(2)
    model = SarlValueNetwork().eval()
    weights = single.Weights(model)
    rng = np.random.default_rng(4)
    for batch, humans in ((1, 5), (81, 5), (512, 5), (37, 10), (3, 1)):
        state = torch.from_numpy(rng.normal(size=(batch, humans, 13)).astype(np.float32))
        for mask in (torch.ones(batch, humans, dtype=torch.bool), torch.from_numpy(rng.random((batch, humans)) < 0.6),
                     torch.zeros(batch, humans, dtype=torch.bool)):
            with torch.inference_mode():
                assert single.sarl_values(weights, state, mask).numpy().tobytes() == model(state, mask).numpy().tobytes()



def test_the_lookahead_multiplies_through_onednn_from_500_rows_and_not_for_one_observation(monkeypatch):
    """One observation's lookahead (81 states x 5 humans = 405 rows) keeps F.linear's products, so its values
    are the module's bits; a batch of episodes goes through oneDNN (``layers._ONEDNN_LINEAR`` called), its
    values within float32 rounding of F.linear's and the same best action."""
    from torch.nn import functional as F

    from snce_nav.policies import layers, sarl

    assert sarl.LOOKAHEAD_PRODUCT is layers.onednn_linear
    oned = layers._ONEDNN_LINEAR
    config = SimConfig()
    model = sarl.load_value_network()
    calls = []
    monkeypatch.setattr(layers, "_ONEDNN_LINEAR", lambda *args: calls.append(1) or oned(*args))
    for batch, used in ((1, False), (8, True)):
        calls.clear()
        obs = CrowdSim(config).reset(phase_seeds("test", batch))
        fast, plain = sarl.SarlPolicy(model), sarl.SarlPolicy(model, product=F.linear)
        for policy in (fast, plain):
            policy.reset(config, batch)
        got, _ = fast.action_values(obs)
        assert bool(calls) == used
        want, _ = plain.action_values(obs)
        if batch == 1:
            assert got.tobytes() == want.tobytes()
        else:  # on this machine even bit for bit, which oneDNN does not promise
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
            assert (got.argmax(1) == want.argmax(1)).all()

def test_the_rainbow_arrays_give_the_modules_q_values_to_float32_rounding():
    """``RainbowArrays`` (numpy, fused layers) against ``RainbowNetwork.q_values`` on random observations with
    and without absent people: the values within half its tie margin of the module's (values of order
    0.1-1) and the same greedy action."""
    rng = np.random.default_rng(5)
    for name in ("rainbow-snce", "rainbow"):
        policy = make_policy(name)
        model = policy.model
        for k in range(200):
            n = int(rng.integers(1, 8))
            state = rng.normal(size=(n, 13)).astype(np.float32)
            state[:, :6] = state[0, :6]  # the robot's part is the same in every row
            mask = rng.random(n) < 0.7 if k % 2 else np.ones(n, dtype=bool)
            mask[int(rng.integers(n))] = True
            with torch.inference_mode():
                module = model.q_values(torch.from_numpy(state[None]), torch.from_numpy(mask[None]))[0].numpy()
            mine = policy.single.q_values(state, mask)
            assert mine.shape == module.shape and np.abs(mine - module).max() < policy.single.TIE / 2
            assert policy.single.greedy(state, mask) == int(module.argmax())
    # near ties go to the module's own operations: with every decision a "tie", the same actions, all counted
    arrays = make_policy("rainbow-snce").single
    arrays.TIE = 10.0
    state = rng.normal(size=(5, 13)).astype(np.float32)
    with torch.inference_mode():
        module = make_policy("rainbow-snce").model.q_values(torch.from_numpy(state[None]),
                                                           torch.ones(1, 5, dtype=torch.bool))[0].numpy()
    assert arrays.greedy(state, np.ones(5, dtype=bool)) == int(module.argmax()) and arrays.exact_decisions == 1


def test_an_action_far_below_the_others_keeps_its_q_value():
    """Every logit of one action some 100 below the rest (its advantage bias lowered in the module and in the
    arrays alike): the softmax shifted by the largest logit of all would lose it, so it is shifted per action."""
    policy = make_policy("rainbow-snce")
    model = policy.model
    atoms = model.config.atoms
    with torch.no_grad():
        model.advantage[1].bias_mu[7 * atoms:8 * atoms] -= 100.0
    arrays = single.RainbowArrays(single.Weights(model), atoms, 81, model.support)
    state = np.random.default_rng(6).normal(size=(5, 13)).astype(np.float32)
    mask = np.ones(5, dtype=bool)
    with torch.inference_mode():
        module = model.q_values(torch.from_numpy(state[None]), torch.from_numpy(mask[None]))[0].numpy()
    mine = arrays.q_values(state, mask)
    assert np.isfinite(mine).all() and np.abs(mine - module).max() < arrays.TIE / 2
