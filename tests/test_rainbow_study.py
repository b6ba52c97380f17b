"""`snce-nav reproduce rl-online` on a tiny configuration (2 seeds x 12 episodes x 3 variants, short
episodes): runs in parallel, writes the curve PNG, table, claims and JSON, and a second call reuses the
finished runs. The interval arithmetic against textbook values."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from snce_nav.eval.stats import mean_interval, student_t_quantile, welch_interval
from snce_nav.studies.results import portable


def test_student_t_quantiles_and_intervals():
    # Student's t table, two-sided 95 %
    for df, t in ((1, 12.7062), (2, 4.3027), (7, 2.3646), (30, 2.0423)):
        assert student_t_quantile(0.975, df) == pytest.approx(t, abs=2e-4)
    values = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    mean, half = mean_interval(values)
    np.testing.assert_allclose(mean, [2.0, 0.0])
    assert half[0] == pytest.approx(4.3027 * 1.0 / np.sqrt(3), abs=1e-3) and half[1] == 0.0
    diff, lo, hi = welch_interval(np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0, 3.0]))
    assert diff == 0.0 and lo < 0 < hi


def test_saved_results_name_paths_inside_the_checkout_relatively(tmp_path):
    run = {"args": {"out": str(tmp_path / "runs" / "a"), "cache": [str(tmp_path / "data" / "cache")],
                    "record_bag": None, "elsewhere": "/opt/data/x", "name": "runs"}}
    assert portable(run, tmp_path) == {"args": {"out": "runs/a", "cache": ["data/cache"], "record_bag": None,
                                                "elsewhere": "/opt/data/x", "name": "runs"}}


def test_rl_online_on_a_tiny_configuration(tmp_path):
    sim = tmp_path / "sim.yaml"
    sim.write_text("time_limit: 6.0\nhuman_num: 3\n")
    results = tmp_path / "results"
    cmd = [sys.executable, "-m", "snce_nav.cli.main", "reproduce", "rl-online", "--rl-episodes", "12", "--seeds",
           "0", "1", "--eval-episodes", "2", "--rl-sim-config", str(sim), "--runs", str(tmp_path / "runs"),
           "--results", str(results), "--index", str(results), "--jobs", "2"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stdout[-2000:] + first.stderr[-2000:]
    assert "0 of 6 runs already done; 6 to run" in first.stdout
    report = json.loads((results / "rl-online.json").read_text())
    assert set(report["variants"]) == {"none", "random", "social"}
    for variant in report["variants"].values():
        assert len(variant["runs"]) == 2 and len(variant["mean"]) == len(variant["ci95"]) == 1
        assert variant["test"]["success_rate"] is not None
    assert [c["claim"].split()[0] for c in report["claims"]] == ["Social-NCE", "vanilla", "random"]
    assert all(isinstance(c["holds"], bool) for c in report["claims"])
    md = (results / "rl-online.md").read_text()
    assert "| episodes | Vanilla | Random | Social-NCE |" in md and "Claims of the paper, tested" in md
    assert (results / "rl-online.png").stat().st_size > 10_000
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert second.returncode == 0 and "6 of 6 runs already done; 0 to run" in second.stdout
    # the report again from the saved results alone, with the runs gone
    assert len(list((results / "runs" / "rl-online").glob("*_s[01]_e12.json"))) == 6
    shutil.rmtree(tmp_path / "runs")
    first = (results / "rl-online.json").read_text()
    again = subprocess.run(cmd + ["--report-only"], capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-2000:]
    assert (results / "rl-online.json").read_text() == first


def test_rl_offline_on_a_tiny_configuration(tmp_path):
    sim = tmp_path / "sim.yaml"
    sim.write_text("time_limit: 6.0\nhuman_num: 3\n")
    results = tmp_path / "results"
    cmd = [sys.executable, "-m", "snce_nav.cli.main", "reproduce", "rl-offline", "--rl-episodes", "8",
           "--rl-explore-episodes", "2", "--rl-updates", "4", "--seeds", "0", "--rl-variants", "social",
           "--eval-episodes", "2", "--rl-sim-config", str(sim), "--runs", str(tmp_path / "runs"),
           "--results", str(results), "--index", str(results), "--jobs", "2"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    report = json.loads((results / "rl-offline.json").read_text())
    assert set(report["variants"]) == {"social"}
    assert set(report["variants"]["social"]) == {"100", "50", "25", "10"}
    data = sorted(p.name for p in (tmp_path / "runs" / "rl-offline" / "data_e8_x2").iterdir())
    assert data == ["cache", "explore_00001", "explore_00002", "explore_00004", "online"]
    # one cache entry per bag, built once and shared by the runs (two at a time here)
    cached = sorted(p.name.split("-")[0] for p in (tmp_path / "runs" / "rl-offline" / "data_e8_x2" / "cache").iterdir())
    assert cached == ["explore_00001", "explore_00002", "explore_00004", "from_episode_00000"]
    run = json.loads((tmp_path / "runs" / "rl-offline" / "social_n25_s0_u4" / "run.json").read_text())
    assert run["config"]["fraction"] == 0.25 and run["rainbow"]["weight"] == 0.1
    assert "| Social-NCE |" in (results / "rl-offline.md").read_text()
    saved = sorted(p.name for p in (results / "runs" / "rl-offline").iterdir())
    runs = [f"social_n{n}_s0_u4.json" for n in (100, 50, 25, 10)]
    assert saved == sorted(["online_e8.json", "random_actions_test2.json", *runs])
    assert (results / "rl-offline.png").stat().st_size > 10_000
    # the report again from the saved results alone, with the runs gone
    shutil.rmtree(tmp_path / "runs")
    first = (results / "rl-offline.json").read_text()
    again = subprocess.run(cmd + ["--report-only"], capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-2000:]
    assert (results / "rl-offline.json").read_text() == first
    (results / "runs" / "rl-offline" / "social_n50_s0_u4.json").unlink()
    gone = subprocess.run(cmd + ["--report-only"], capture_output=True, text=True, timeout=120)
    assert gone.returncode != 0 and "social_n50_s0_u4.json: no result of this run (1 of 6 missing)" in gone.stderr
    assert "Traceback" not in gone.stderr
