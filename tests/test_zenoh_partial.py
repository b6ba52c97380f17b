"""A killed serve or a killed client keeps what finished: `evaluate` writes the JSON of the finished episodes
(equal to in-process for their seeds) marked incomplete, with the missing seeds as a count and [first, last]
runs, and ends with one short line, exit 2."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import pytest

from snce_nav.eval.metrics import summarize
from snce_nav.eval.rollout import run_episodes
from snce_nav.jobs.evaluate import IncompleteEvaluation, ZenohBackend, evaluate
from snce_nav.policies.registry import make_policy
from snce_nav.sim.config import SimConfig
from snce_nav.zenoh.remote import far_side_figures
from snce_nav.zenoh.serve_process import ServeProcess
from snce_nav.zenoh.session import open_session, session_config

CONFIG = SimConfig()
EPISODES = 2000  # far more than finish before the kill


def check_partial(result: dict) -> None:
    incomplete = result["incomplete"]
    finished = [row["seed"] for row in result["per_episode"]]
    assert incomplete["finished"] == len(finished) > 0
    missing = incomplete["missing"]
    assert missing["count"] + len(finished) == EPISODES
    assert sum(b - a + 1 for a, b in missing["runs"]) == missing["count"] and len(missing["runs"]) <= 4
    reference = summarize(run_episodes(make_policy("orca"), CONFIG, finished))["per_episode"]
    assert result["per_episode"] == json.loads(json.dumps(reference))


def test_a_killed_serve_keeps_the_finished_episodes(tmp_path):
    serve = ServeProcess.start(CONFIG, lanes=2, sim="batched", policy="orca")
    out = tmp_path / "partial.json"
    lines: list[str] = []

    def kill_soon() -> None:
        time.sleep(2.0)
        serve.process.send(signal.SIGKILL)

    killer = threading.Thread(target=kill_soon, daemon=True)
    killer.start()
    try:
        with pytest.raises(IncompleteEvaluation) as err:
            evaluate(policy="orca", config=CONFIG, episodes=EPISODES, progress=False, json_path=out, echo=lines.append,
                     backend=ZenohBackend(connect=serve.endpoint, lanes=2, stall_timeout=1.0, give_up_after=2.0))
    finally:
        killer.join(10)
        serve.stop()
    message = str(err.value)
    assert "no answer from" in message and "seeds not evaluated" in message and len(message) < 300
    check_partial(json.loads(out.read_text()))
    assert any(line.startswith("wrote ") and "incomplete" in line for line in lines)


def test_a_killed_client_keeps_the_finished_episodes(tmp_path):
    serve = ServeProcess.start(CONFIG, lanes=2, sim="batched")
    out = tmp_path / "partial.json"
    try:
        proc = subprocess.Popen([sys.executable, "-m", "snce_nav.cli.main", "evaluate", "--backend", "zenoh",
                                 "--connect", serve.endpoint, "--lanes", "2", "--remote-policy", "--episodes",
                                 str(EPISODES), "--no-progress", "--json", str(out)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        with open_session(session_config(mode="client", connect=[serve.endpoint]), 10.0) as watcher:
            deadline = time.monotonic() + 60
            while far_side_figures(watcher, 0, 2.0).get("steps", 0) < 500:  # some episodes finished
                assert time.monotonic() < deadline and proc.poll() is None, serve.log_text()
                time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=60)
    finally:
        serve.stop()
    assert proc.returncode == 2, stderr[-3000:]
    assert stderr.strip().splitlines() == ["snce-nav evaluate: error: interrupted (SIGTERM)"]
    check_partial(json.loads(out.read_text()))
