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

from snce_nav.cli.main import main
from snce_nav.eval.stats import mean_interval, student_t_quantile, welch_interval
from snce_nav.studies.results import portable, save_result
from snce_nav.studies.rl_offline import SHARES, contrast_interval, offline_claims
from snce_nav.studies.rl_online import FINAL, analyse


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


def test_a_saved_result_is_kept_when_a_rerun_differs_only_in_its_timings_and_refused_otherwise(tmp_path):
    path = tmp_path / "runs" / "r.json"
    first = {"name": "r", "metrics": {"test_success": 0.9}, "speed": {"session_s": 10.0}, "environment": {"threads": 1}}
    save_result(None, path, first)
    save_result(None, path, {**first, "speed": {"session_s": 12.5}, "environment": {"threads": 2}})
    assert json.loads(path.read_text()) == first  # the first run's file stays as it was
    with pytest.raises(FileExistsError, match="r.json"):
        save_result(None, path, {**first, "metrics": {"test_success": 0.8}})
    assert json.loads(path.read_text()) == first


def test_rl_online_on_a_tiny_configuration(tmp_path, capsys):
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
    # asked again (in this process: the command line was tested above): nothing runs
    capsys.readouterr()
    assert main(cmd[3:]) == 0 and "6 of 6 runs already done; 0 to run" in capsys.readouterr().out
    # the report again from the saved results alone, with the runs gone
    assert len(list((results / "runs" / "rl-online").glob("*_s[01]_e12.json"))) == 6
    shutil.rmtree(tmp_path / "runs")
    first = (results / "rl-online.json").read_text()
    assert main([*cmd[3:], "--report-only"]) == 0
    assert (results / "rl-online.json").read_text() == first


def test_a_study_cut_short_keeps_its_finished_runs(tmp_path):
    """A run that fails stops the study with an error, but the runs that finished have their results saved."""
    sim = tmp_path / "sim.yaml"
    sim.write_text("time_limit: 6.0\nhuman_num: 3\n")
    broken = tmp_path / "runs" / "rl-online" / "social_s1_e12"
    broken.mkdir(parents=True)
    (broken / "state.pt").write_bytes(b"not a checkpoint")  # its resume fails
    results = tmp_path / "results"
    cmd = [sys.executable, "-m", "snce_nav.cli.main", "reproduce", "rl-online", "--rl-episodes", "12", "--seeds",
           "0", "1", "--rl-variants", "social", "--eval-episodes", "2", "--rl-sim-config", str(sim), "--runs",
           str(tmp_path / "runs"), "--results", str(results), "--index", str(results), "--jobs", "1"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode != 0 and "social_s1_e12 failed" in done.stderr, done.stdout[-2000:] + done.stderr[-2000:]
    assert sorted(p.name for p in (results / "runs" / "rl-online").iterdir()) == ["social_s0_e12.json"]
    assert not (results / "rl-online.json").exists()


def test_rl_offline_on_a_tiny_configuration(tmp_path, capsys):
    sim = tmp_path / "sim.yaml"
    sim.write_text("time_limit: 6.0\nhuman_num: 3\n")
    results = tmp_path / "results"
    cmd = [sys.executable, "-m", "snce_nav.cli.main", "reproduce", "rl-offline", "--rl-episodes", "8",
           "--rl-explore-episodes", "2", "--rl-updates", "4", "--seeds", "0", "--rl-variants", "social",
           "--eval-episodes", "2", "--rl-sim-config", str(sim), "--runs", str(tmp_path / "runs"),
           "--results", str(results), "--index", str(results), "--jobs", "2", "--rl-transition-shares", "0.5"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    report = json.loads((results / "rl-offline.json").read_text())
    # the share drawn over transitions: its own run, next to the episode share in the report
    [over] = report["transition_shares"]
    assert (over["variant"], over["data"], over["runs"]) == ("social", "50", ["social_t50_s0_u4"])
    assert json.loads((tmp_path / "runs" / "rl-offline" / "social_t50_s0_u4" / "run.json").read_text()
                      )["config"]["share_over"] == "transitions"
    assert "--rl-transition-shares 0.5" in report["command"]
    assert "Shares drawn over transitions" in (results / "rl-offline.md").read_text()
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
    runs = [f"social_n{n}_s0_u4.json" for n in (100, 50, 25, 10)] + ["social_t50_s0_u4.json"]
    assert saved == sorted(["online_e8.json", "random_actions_test2.json", "sarl_test2.json", *runs])
    # the second normalization: the SARL expert's test dense return as 100
    expert = json.loads((results / "runs" / "rl-offline" / "sarl_test2.json").read_text())
    assert expert["policy"] == "sarl" and report["expert_score"] == expert["metrics"]["test"]["dense_reward_mean"]
    cell = report["variants"]["social"]["100"]
    dense = cell["test"]["dense_reward_mean"]
    assert cell["expert_normalized"]["mean"] == pytest.approx(
        100 * (dense - report["random_score"]) / (report["expert_score"] - report["random_score"]))
    assert (results / "rl-offline.png").stat().st_size > 10_000
    # the report again from the saved results alone, with the runs gone
    shutil.rmtree(tmp_path / "runs")
    first = (results / "rl-offline.json").read_text()
    assert main([*cmd[3:], "--report-only"]) == 0  # in this process: the command line was tested above
    assert (results / "rl-offline.json").read_text() == first
    (results / "runs" / "rl-offline" / "social_n50_s0_u4.json").unlink()
    capsys.readouterr()
    assert main([*cmd[3:], "--report-only"]) != 0
    err = capsys.readouterr().err
    assert "social_n50_s0_u4.json: no result of this run (1 of 8 missing)" in err and "Traceback" not in err


# ---------------------------------------------------------------------------------------- the claims' states
def _online(curves: dict[str, np.ndarray]) -> dict:
    """analyse() of runs with these (seeds, windows) curves of 100 episodes and no test metrics."""
    runs = {v: [{"name": f"{v}_s{i}", "curve": c.tolist(), "run": {"metrics": {}}} for i, c in enumerate(cs)]
            for v, cs in curves.items()}
    return analyse(runs, 100 * next(iter(curves.values())).shape[1])


def _ramp(end: float, spread: float, seeds: int = 4, windows: int = 50) -> np.ndarray:
    """Curves rising linearly to ``end`` at the last window, seed i offset by spread * (i - mean)."""
    base = np.linspace(-0.2, end, windows)
    return np.stack([base + spread * (i - (seeds - 1) / 2) for i in range(seeds)])


def _claims(result: dict) -> dict[str, dict]:
    return {c["claim"].split()[0]: c for c in result["claims"]}


def test_rl_online_claims_hold_only_where_their_interval_says_so():
    # neither variant's mean curve reaches 0.6: the vanilla claim is not tested (it used to "hold")
    low = _claims(_online({"none": _ramp(0.4, 0.02), "social": _ramp(0.45, 0.02), "random": _ramp(0.3, 0.02)}))
    assert low["vanilla"]["verdict"] == "not tested: neither variant reaches 0.6"
    assert low["vanilla"]["holds"] is False and low["Social-NCE"]["verdict"] == "does not hold"
    # Social-NCE's mean reaches 0.6 by 1,500 episodes, but 4 seeds this far apart leave its lower bound below
    fast = np.concatenate([np.linspace(-0.2, 0.65, 15), np.full(35, 0.65)])
    wide = np.stack([fast + 0.3 * (i - 1.5) for i in range(4)])
    tight = np.stack([fast + 0.001 * (i - 1.5) for i in range(4)])
    slow = _ramp(0.7, 0.001)  # reaches 0.6 after 4,500 episodes, tightly
    loose = _claims(_online({"none": slow, "social": wide}))
    assert loose["Social-NCE"]["verdict"] == "in the means, not significant" and not loose["Social-NCE"]["holds"]
    assert loose["Social-NCE"]["measured"]["reaches_at"] == 1500
    assert loose["Social-NCE"]["measured"]["bound_reaches_at"] is None
    sure = _claims(_online({"none": slow, "social": tight}))
    assert sure["Social-NCE"]["verdict"] == "holds" and sure["Social-NCE"]["holds"] is True
    assert sure["vanilla"]["verdict"] == "holds"  # its upper bound first reaches 0.6 after 4,000 episodes
    # vanilla's mean reaches 0.6 after 4,000 episodes, but its upper bound before: in the means only
    spread_slow = np.stack([slow[0] + 0.3 * (i - 1.5) for i in range(4)])
    assert _claims(_online({"none": spread_slow, "social": tight}))["vanilla"]["verdict"] == \
        "in the means, not significant"
    # vanilla reaching 0.6 by 1,500 episodes contradicts the claim
    assert _claims(_online({"none": tight, "social": tight}))["vanilla"]["verdict"] == "does not hold"


def test_rl_online_final_score_is_the_final_500_episodes():
    curves = _ramp(0.5, 0.05)
    result = _online({"none": curves, "social": curves + 0.1})
    assert result["final_episodes"] == FINAL == 500
    np.testing.assert_allclose(result["variants"]["none"]["final_per_seed"], curves[:, -5:].mean(1))
    assert result["variants"]["none"]["final_sd"] == pytest.approx(curves[:, -5:].mean(1).std(ddof=1))
    np.testing.assert_allclose(result["variants"]["none"]["sd"], curves.std(0, ddof=1))


def _offline(scores: dict[str, dict[str, list[float]]]) -> dict:
    """The part of an rl-offline result the claims read: scores per variant and share, differences to vanilla."""
    result = {"variants": {v: {k: {"scores": xs} for k, xs in row.items()} for v, row in scores.items()},
              "differences": []}
    for v in (x for x in scores if x != "none"):
        for k in SHARES:
            diff, lo, hi = welch_interval(np.array(scores[v][k]), np.array(scores["none"][k]))
            result["differences"].append({"variant": v, "data": k, "difference": diff, "ci95": [lo, hi]})
    return result


def test_rl_offline_claims_hold_only_where_their_interval_says_so():
    jitter = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    vanilla = {k: (100 + jitter).tolist() for k in SHARES}
    # Social-NCE ahead at every share and its lead growing as the data shrink, but 10 % is noisy
    social = {"100": 104 + jitter, "50": 110 + jitter, "25": 113 + jitter, "10": 116 + 12 * jitter}
    noisy = offline_claims(_offline({"none": vanilla, "social": {k: x.tolist() for k, x in social.items()}}),
                           ["none", "social"])
    assert [c["verdict"] for c in noisy] == ["in the means, not significant"] * 2
    assert noisy[1]["measured"]["lead_10_minus_lead_100"] == pytest.approx(12.0)
    assert noisy[1]["measured"]["ci95"][0] < 0 < noisy[1]["measured"]["ci95"][1]
    social["10"] = 116 + jitter
    sure = offline_claims(_offline({"none": vanilla, "social": {k: x.tolist() for k, x in social.items()}}),
                          ["none", "social"])
    assert [c["verdict"] for c in sure] == ["holds", "holds"] and all(c["holds"] for c in sure)
    # behind at one share: the first claim does not hold; random ahead significantly somewhere: its claim fails
    social["50"] = 98 + jitter
    random = {k: (100 + jitter).tolist() for k in SHARES} | {"25": (110 + jitter).tolist()}
    mixed = offline_claims(_offline({"none": vanilla, "social": {k: x.tolist() for k, x in social.items()},
                                     "random": random}), ["none", "social", "random"])
    assert [c["verdict"] for c in mixed] == ["does not hold", "holds", "does not hold"]
    assert mixed[2]["measured"]["significant_at"] == ["25"]


def test_contrast_interval_of_two_groups_is_welch():
    a, b = np.array([1.0, 2.0, 4.0, 7.0]), np.array([0.5, 0.7, 0.2])
    assert contrast_interval([a, b], [1.0, -1.0]) == pytest.approx(welch_interval(a, b))
