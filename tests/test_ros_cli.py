"""The user-facing commands: `snce-nav evaluate --backend ros` returns the in-process JSON, and `snce-nav-graph`
starts sim, policy and recorder, stops after N episodes and leaves a closed, readable bag."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("snce_nav_msgs")
from snce_nav.data import read_bag, read_metadata  # noqa: E402
from snce_nav.ros.processes import graph_environment, random_domain_id  # noqa: E402
from snce_nav.sim.noise import episode_noise, noisy_action  # noqa: E402

BIN = Path(sys.executable).parent


def run(cmd, tmp_path, timeout=240, **env):
    return subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=timeout,
                          env={**graph_environment(), **env})


def test_evaluate_backend_ros_writes_the_same_json_as_inproc(tmp_path):
    common = ["evaluate", "--policy", "orca", "--episodes", "4", "--phase", "val", "--no-progress"]
    ros = run([BIN / "snce-nav", *common, "--backend", "ros", "--json", "ros.json"], tmp_path)
    assert ros.returncode == 0, ros.stderr[-3000:]
    assert "env-steps/s" in ros.stdout
    inproc = run([BIN / "snce-nav", *common, "--json", "inproc.json"], tmp_path)
    assert inproc.returncode == 0, inproc.stderr[-3000:]
    a, b = (json.loads((tmp_path / f).read_text()) for f in ("ros.json", "inproc.json"))
    assert a.pop("backend") == "ros" and b.pop("backend") == "inproc"
    figures = a.pop("ros")
    assert figures["env_steps"] == sum(e["steps"] for e in b["per_episode"])
    assert a == b


def test_graph_launcher_runs_n_episodes_and_closes_the_bag(tmp_path):
    done = run([BIN / "snce-nav-graph", "--episodes", "2", "--phase", "val", "--bag", "bags/demo",
                "--domain-id", str(random_domain_id()), "--log-dir", "logs"], tmp_path)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "2 episodes done" in done.stdout
    assert (tmp_path / "bags/demo/metadata.yaml").exists()
    episodes = read_bag(tmp_path / "bags/demo")
    assert [e.seed for e in episodes] == [0, 1]
    assert "closed" in (tmp_path / "logs/recorder_node.log").read_text()


def test_graph_launcher_injects_noise_and_records_the_clean_labels(tmp_path):
    done = run([BIN / "snce-nav-graph", "--episodes", "2", "--phase", "train", "--policy", "sarl", "--bag", "noisy",
                "--noise", "0.2", "--noise-seed", "4", "--domain-id", str(random_domain_id())], tmp_path)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    meta = read_metadata(tmp_path / "noisy")
    assert (meta["noise"], meta["noise_seed"], meta["noise_stream"]) == (0.2, 4, "per_episode/1")
    episodes = read_bag(tmp_path / "noisy")
    assert len(episodes) == 2
    for e in episodes:  # the executed commands carry the episode's noise, the labels are the clean ones
        noise = episode_noise(0.2, 4, e.seed, e.steps)
        np.testing.assert_array_equal(e.actions, noisy_action(e.labels, noise, 1.0, "holonomic"))
