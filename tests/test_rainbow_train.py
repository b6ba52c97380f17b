"""`snce-nav train-rainbow` as a user runs it: a killed run resumes from its last checkpoint and continues
the episode count; a NaN loss stops the run with one line naming the update; a run directory of other
settings is refused. Tiny sizes, real simulator, real processes."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from snce_nav.cli.main import main
from snce_nav.policies.rainbow_policy import load_rainbow_network
from snce_nav.rl.offline import bag_transitions
from snce_nav.rl.train import ship

TINY = ["--episodes", "40", "--parallel-envs", "4", "--checkpoint-every", "8", "--val-every", "20",
        "--val-episodes", "4", "--test-episodes", "4", "--learn-start", "64", "--batch-size", "16",
        "--capacity", "5000", "--snce", "social", "--human-num", "3", "--sim-config", "SIM", "--no-progress"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "snce_nav.cli.main", "train-rainbow", *args]


def _tiny(tmp_path: Path) -> list[str]:
    """The tiny run's flags: short episodes (a 6 s time limit) with 3 humans."""
    sim = tmp_path / "sim.yaml"
    sim.write_text("time_limit: 6.0\n")
    return [str(sim) if a == "SIM" else a for a in TINY]


def _episodes(out: Path) -> list[int]:
    return [json.loads(line)["episode"] for line in (out / "log.jsonl").read_text().splitlines()
            if "outcome" in json.loads(line)]


def test_a_killed_run_resumes_from_its_checkpoint_and_a_nan_loss_stops_it(tmp_path, capsys):
    out = tmp_path / "run"
    tiny = _tiny(tmp_path)
    bags = tmp_path / "online"  # the run records its episodes: a killed session leaves a cut bag behind
    tiny = ["--record-bag", str(bags), *tiny]
    proc = subprocess.Popen(_cli(*tiny, "--out", str(out)), env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:  # kill it after its second checkpoint
            state = out / "state.pt"
            if state.exists() and (out / "log.jsonl").exists() and len(_episodes(out)) >= 18:
                break
            assert proc.poll() is None, proc.stdout.read()
            time.sleep(0.2)
        else:
            raise AssertionError("no checkpoint within 120 s")
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    resumed_at = torch.load(out / "state.pt", weights_only=True)["counters"]["finished"]
    assert resumed_at % 8 == 0 and 8 <= resumed_at < 40
    assert len(_episodes(out)) >= resumed_at  # (usually more: episodes logged after the checkpoint, then lost)

    done = subprocess.run(_cli(*tiny[:-1], "--out", str(out)), env=ENV, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    assert f"resumed {out / 'state.pt'} at episode {resumed_at}" in done.stdout
    assert _episodes(out) == list(range(1, 41))  # the count continues, no episode twice, none missing
    card = json.loads((out / "run.json").read_text())
    assert card["data"]["episodes"] == 40 and [v["episode"] for v in card["validation"]] == [20, 40]
    assert card["chosen"]["checkpoint"] in {v["checkpoint"] for v in card["validation"]}
    assert set(card["metrics"]["test_4"]) >= {"success_rate", "reward_mean", "dense_reward_mean"}
    assert {"cpu", "torch_cpu_capability", "threads", "cpu_count"} <= set(card["environment"])  # the machine it ran on
    assert (out / "model.pt").exists()
    # the recorded dataset: the killed session's copies of the rerun episodes give way to the rerun's
    sessions = sorted(bags.iterdir())
    assert [p.name for p in sessions] == ["from_episode_00000", f"from_episode_{resumed_at:05d}"]
    _, _, episodes = bag_transitions(sessions, 3, (1, 2, 3, 4), 1.0, np.random.default_rng(0))
    assert episodes == 40

    # a finished run asked again: nothing retrained or re-evaluated; shipping copies its weights and card
    before = (out / "run.json").read_text()
    # (this and the runs below in this process: the command line was tested above)
    assert main(_cli(*tiny, "--out", str(out))[3:]) == 0 and (out / "run.json").read_text() == before
    shipped = ship(card, "rainbow", tmp_path / "checkpoints")
    assert json.loads(shipped.read_text())["checkpoint"] == "rainbow.pt"
    load_rainbow_network(tmp_path / "checkpoints" / "rainbow.pt")

    # a NaN in the weights: the first update after resuming stops the run, one line naming the update
    state = torch.load(out / "state.pt", weights_only=True)
    state["online"]["feature.weight"][0, 0] = float("nan")
    torch.save(state, out / "state.pt")
    updates = state["counters"]["updates"]
    capsys.readouterr()
    assert main(_cli(*tiny, "--out", str(out), "--episodes", "48")[3:]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"non-finite loss at update {updates + 1}" in lines[0], err

    # another run's settings in the same directory: refused, naming the file and the setting
    assert main(_cli(*tiny, "--out", str(out), "--n-step", "2")[3:]) == 2
    err = capsys.readouterr().err
    assert "n_step" in err and "state.pt" in err and len(err.strip().splitlines()) == 1
