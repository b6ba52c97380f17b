"""Exploration noise in the ROS graph: policy_node's action_noise / noise_seed, the clean command on
expert/cmd_vel, recorded by recorder_node as the labels; in lockstep the bag equals `snce-nav collect --noise`
episode for episode (real sim_node, policy_node and recorder_node processes over Fast DDS on loopback)."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("snce_nav_msgs")

from snce_nav.data import read_bag, read_metadata  # noqa: E402
from snce_nav.sim.noise import episode_noise, noisy_action  # noqa: E402
from snce_nav.jobs.collect import collect  # noqa: E402
from snce_nav.ros.backend import evaluate_ros  # noqa: E402
from snce_nav.ros.processes import DISCOVERY_RANGE  # noqa: E402
from snce_nav.sim.config import SimConfig, phase_seeds  # noqa: E402

NOISE, NOISE_SEED = 0.2, 7


def test_the_noise_of_an_episode_depends_only_on_its_seeds():
    a = episode_noise(NOISE, NOISE_SEED, 2003, 50)
    assert a.shape == (50, 2) and np.abs(a).max() <= NOISE
    np.testing.assert_array_equal(a[:10], episode_noise(NOISE, NOISE_SEED, 2003, 10))
    assert not np.array_equal(a, episode_noise(NOISE, NOISE_SEED, 2004, 50))
    fast = noisy_action(np.array([[1.0, 0.0]]), np.array([[0.2, 0.2]]), 1.0, "holonomic")
    assert np.isclose(np.hypot(*fast[0]), 1.0)  # limited to v_pref, as sim_node would
    np.testing.assert_array_equal(noisy_action(np.array([[0.1, 0.0]]), np.array([[0.1, -0.1]]), 1.0, "holonomic"),
                                  [[0.2, -0.1]])


def test_a_noisy_lockstep_recording_equals_collect_episode_for_episode(tmp_path, monkeypatch):
    monkeypatch.setenv(DISCOVERY_RANGE, "LOCALHOST")
    config, seeds = SimConfig(), phase_seeds("train", 5)
    bag = tmp_path / "graph"
    records, _ = evaluate_ros("sarl", config, seeds, phase="train", record=bag, noise=NOISE, noise_seed=NOISE_SEED,
                              startup_timeout=90.0)
    assert [r.seed for r in records] == seeds
    collect(policy_name="sarl", config=config, episodes=5, phase="train", noise=NOISE, noise_seed=NOISE_SEED,
            noise_stream="episode",
            out_dir=tmp_path / "collect", progress=False)
    graph, ref = read_bag(bag), read_bag(tmp_path / "collect")
    assert [g.seed for g in graph] == [r.seed for r in ref] == seeds
    for g, r in zip(graph, ref):
        assert (g.outcome, g.steps, g.phase) == (r.outcome, r.steps, r.phase), g.seed
        for name in ("robot_path", "robot_vel", "human_paths", "human_vel", "actions", "labels"):
            np.testing.assert_array_equal(getattr(g, name), getattr(r, name), err_msg=f"seed {g.seed} {name}")
        assert not np.array_equal(g.labels, g.actions)  # the clean commands, not the executed ones
        assert g.time == r.time and np.isclose(g.ret, r.ret, rtol=0, atol=1e-9)
    meta = read_metadata(bag)
    assert (meta["noise"], meta["noise_seed"], meta["bag"]["expert_labels"]) == (NOISE, NOISE_SEED, 5)
    assert meta["noise_stream"] == read_metadata(tmp_path / "collect")["noise_stream"] == "per_episode/1"
