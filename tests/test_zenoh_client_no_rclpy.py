"""The remote evaluator needs no ROS: `snce-nav evaluate --backend zenoh` in a process where importing rclpy
fails (a package named rclpy that raises on import comes first on PYTHONPATH) evaluates against a serve
started outside it, in both placements, and gives the in-process per-episode results."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from snce_nav.eval.metrics import summarize
from snce_nav.eval.rollout import run_episodes
from snce_nav.policies.registry import make_policy
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.zenoh.serve_process import ServeProcess

EPISODES = 6


@pytest.fixture(scope="module")
def no_rclpy(tmp_path_factory):
    """A PYTHONPATH directory whose rclpy (and rclpy.* ) cannot be imported."""
    root = tmp_path_factory.mktemp("no_rclpy")
    (root / "rclpy").mkdir()
    (root / "rclpy" / "__init__.py").write_text("raise ImportError('rclpy is not available in this test')\n")
    return root


@pytest.mark.parametrize("remote_policy", [True, False])
def test_the_zenoh_client_runs_where_rclpy_cannot_be_imported(tmp_path, no_rclpy, remote_policy):
    config = SimConfig()
    serve = ServeProcess.start(config, lanes=2, sim="batched", policy=None if remote_policy else "orca")
    out = tmp_path / "result.json"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(no_rclpy), os.environ.get("PYTHONPATH", "")])}
    probe = ("import sys, runpy; sys.argv = ['snce-nav'] + sys.argv[1:]\n"
             "try:\n    runpy.run_module('snce_nav.cli.main', run_name='__main__')\n"
             "finally:\n    assert 'rclpy' not in sys.modules or sys.modules['rclpy'] is None\n")
    try:
        check = subprocess.run([sys.executable, "-c", "import rclpy"], env=env, capture_output=True, text=True,
                               timeout=60)
        assert check.returncode != 0 and "rclpy is not available" in check.stderr
        cmd = [sys.executable, "-c", probe, "evaluate", "--backend", "zenoh", "--connect", serve.endpoint,
               "--lanes", "2", "--episodes", str(EPISODES), "--no-progress", "--json", str(out)]
        if remote_policy:
            cmd.append("--remote-policy")
        run = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    finally:
        serve.stop()
    assert run.returncode == 0, run.stderr[-3000:]
    result = json.loads(out.read_text())
    reference = summarize(run_episodes(make_policy("orca"), config, phase_seeds("test", EPISODES)))
    assert result["backend"] == "zenoh" and result["zenoh"]["placement"] == ("b" if remote_policy else "a")
    assert result["per_episode"] == json.loads(json.dumps(reference["per_episode"]))
