"""The shipped Rainbow policies: they load by name, act within v_pref on the batched simulator, agree with
their model cards' network, refuse a foreign checkpoint naming it, and policy_node serves them."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from snce_nav.eval.rollout import run_episodes
from snce_nav.policies.rainbow_policy import CHECKPOINT_DIR, SHIPPED, RainbowCheckpointError, load_rainbow_network
from snce_nav.policies.registry import make_policy
from snce_nav.policies.rainbow_net import RainbowConfig
from snce_nav.sim.config import SimConfig, phase_seeds


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_a_shipped_policy_loads_acts_and_matches_its_card(name):
    card = json.loads((CHECKPOINT_DIR / SHIPPED[name]).with_suffix(".json").read_text())
    assert card["checkpoint"] == SHIPPED[name] and card["network"] == RainbowConfig().__dict__
    assert set(card["metrics"]["test_500"]) >= {"success_rate", "collision_rate", "nav_time", "reward_mean",
                                                "dense_reward_mean"}
    policy = make_policy(name)
    assert policy.name == name and not policy.privileged
    records = run_episodes(policy, SimConfig(), phase_seeds("test", 20))
    assert all(r.outcome.final for r in records)
    speeds = np.concatenate([np.hypot(*r.actions.T) for r in records])
    assert speeds.max() <= 1.0 + 1e-9  # the 81 actions never exceed v_pref
    again = run_episodes(make_policy(name), SimConfig(), phase_seeds("test", 20))
    assert [r.outcome for r in again] == [r.outcome for r in records]  # greedy: deterministic


def test_a_foreign_checkpoint_is_refused_naming_the_file(tmp_path):
    sarl = CHECKPOINT_DIR / "sarl.pt"
    with pytest.raises(RainbowCheckpointError, match=r"sarl\.pt: not a Rainbow network checkpoint"):
        load_rainbow_network(sarl)
    broken = tmp_path / "broken.pt"
    state = torch.load(CHECKPOINT_DIR / SHIPPED["rainbow"], weights_only=True)
    state["feature.weight"] = state["feature.weight"][:, :3]
    torch.save(state, broken)
    with pytest.raises(RainbowCheckpointError, match=r"broken\.pt: feature\.weight has shape"):
        make_policy("rainbow", broken)


def test_policy_node_serves_rainbow_snce(tmp_path):
    pytest.importorskip("snce_nav_msgs")
    from ros_support import ros_graph
    from snce_nav.ros.convert import state_from_sim
    from snce_nav.sim.crowd_sim import CrowdSim
    from test_ros_policy_node import _policy_probe

    sim = CrowdSim(SimConfig())
    sim.reset([1000, 1001])
    policy = make_policy("rainbow-snce")
    policy.reset(SimConfig(), 2)
    expected = policy.act(sim.observe())
    with ros_graph(tmp_path) as (graph, probe):
        node, _, send = _policy_probe(graph, probe, {"policy": "rainbow-snce"})
        for b in range(2):
            np.testing.assert_allclose(send(state_from_sim(sim, b, episode_id=b, stamp_ns=0))[:2], expected[b],
                                       rtol=0, atol=1e-6)
        assert node.stop() == 0
