"""`snce-nav export-minari`: a bag the test records becomes a Minari dataset that minari loads and iterates,
with the observations, actions, rewards and terminations the gymnasium environment gives for the same
actions; a bag that does not replay under its metadata is refused naming the episode."""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

minari = pytest.importorskip("minari")

from snce_nav.jobs.collect import collect  # noqa: E402
from snce_nav.rl.minari_export import ExportError, export_minari  # noqa: E402
from snce_nav.sim.config import SimConfig  # noqa: E402
from snce_nav.sim.gym_env import CrowdNavEnv  # noqa: E402


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("bags") / "orca_noisy"
    collect(policy_name="orca", config=SimConfig(human_num=3), episodes=6, out_dir=out, noise=0.3, progress=False)
    return out


@pytest.mark.parametrize("reward", ["crowdnav", "dense"])
def test_round_trip_through_minari_equals_the_environment(bag, tmp_path, reward):
    result = subprocess.run([sys.executable, "-m", "snce_nav.cli.main", "export-minari", str(bag), str(tmp_path),
                             "--reward", reward], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["episodes"] == 6 and summary["dataset_id"] == "snce-nav/orca_noisy-v0"
    os.environ["MINARI_DATASETS_PATH"] = str(tmp_path)
    try:
        dataset = minari.load_dataset(summary["dataset_id"])
    finally:
        os.environ.pop("MINARI_DATASETS_PATH")
    assert dataset.total_episodes == 6 and dataset.total_steps == summary["steps"]
    env = CrowdNavEnv(dataclasses.replace(SimConfig(human_num=3), reward=reward))
    outcomes = set()
    for episode in dataset.iterate_episodes():
        obs, _ = env.reset(seed=int(episode.id) + 2000)  # collect's train cases, in order
        np.testing.assert_allclose(episode.observations[0], obs, rtol=0, atol=1e-12)
        T = len(episode.actions)
        assert episode.observations.shape == (T + 1, 9 + 5 * 3) and episode.rewards.shape == (T,)
        for t in range(T):
            obs, r, term, trunc, info = env.step(episode.actions[t])
            np.testing.assert_allclose(episode.observations[t + 1], obs, rtol=0, atol=1e-9)
            assert episode.rewards[t] == pytest.approx(r, abs=1e-9)
            assert (bool(episode.terminations[t]), bool(episode.truncations[t])) == (term, trunc)
        assert term or trunc
        outcomes.add(info["outcome"])
    assert "success" in outcomes


def test_a_bag_that_does_not_replay_is_refused_naming_the_episode(bag, tmp_path):
    meta_path = bag / "metadata.yaml"
    text = meta_path.read_text()
    # the same bag claiming a 5 s time limit: its episodes replay as timeouts where the bag ran on
    forged = text.replace('"time_limit": 25.0', '"time_limit": 5.0')
    assert forged != text
    meta_path.write_text(forged)
    try:
        with pytest.raises(ExportError, match=r"episode seed=\d+: step \d+ replays as"):
            export_minari(bag, tmp_path / "forged")
    finally:
        meta_path.write_text(text)


def test_a_relative_datasets_directory_works(bag, tmp_path):
    """OUT given relative to the working directory (minari joined a relative MINARI_DATASETS_PATH twice)."""
    result = subprocess.run([sys.executable, "-m", "snce_nav.cli.main", "export-minari", str(bag), "datasets"],
                            capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["path"] == str(tmp_path / "datasets" / summary["dataset_id"]) and summary["episodes"] == 6
