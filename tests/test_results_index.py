"""docs/results: the index README.md is generated from the committed report JSON, and the committed reports
agree with the code that generates them (nothing under runs/ is needed)."""
import json
import re
from pathlib import Path

import pytest

from snce_nav.cli.main import main
from snce_nav.eval.protocol import METRICS, mean_std, pool
from snce_nav.studies.args import CAUSES
from snce_nav.studies.bc_report import write_report
from snce_nav.studies.index import index_markdown
from snce_nav.studies.specs import Spec

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"


def fabricated_row(method, collision, collision_std, reward, **spec):
    spec = {"method": method, "demos": 5000, "horizon": "1-4", "weight": 0.5 if method != "vanilla" else 0.0,
            "temperature": 0.1 if method != "vanilla" else 0.0, "eval_phase": "test", **spec}
    return {"spec": spec, "runs": [], "seeds": 2, "checkpoints": 20, "reward": reward, "reward_std": 0.004,
            "collision": collision, "collision_std": collision_std}


def test_the_index_has_a_row_per_report_with_its_figures_and_command(tmp_path):
    root = tmp_path / "results"
    (root / "e200").mkdir(parents=True)
    command = "snce-nav reproduce bc-table --epochs 200 --seeds 0 1 --results docs/results/e200"
    (root / "e200" / "bc-table.json").write_text(json.dumps({"command": command, "data": "bag", "rows": [
        fabricated_row("vanilla", 0.0381, 0.0147, 0.3212), fabricated_row("social", 0.023, 0.0081, 0.3281)]}))
    (root / "e200" / "bc-table.md").write_text("# bc-table\n")
    (root / "e200" / "other.json").write_text(json.dumps({"not": "a report"}))
    assert main(["reproduce", "report", "--index", str(root)]) == 0
    text = (root / "README.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| [")]
    assert rows == [
        "| [e200/bc-table](e200/bc-table.md) | 2 seeds × 10 checkpoints × 500 test cases | Vanilla / Social-NCE "
        "(h 1-4, λ 0.5, τ 0.1) | 3.81 ± 1.47 / 2.30 ± 0.81 | 0.321 ± 0.004 / 0.328 ± 0.004 | "
        f"`{command}` |"]
    assert "Windows of epochs" not in text  # no eval-checkpoints JSON here


def test_an_eval_checkpoints_window_is_listed_with_the_command_that_writes_it(tmp_path):
    runs = [{"run": f"runs/reproduce/social_d5000_e40_test_s{s}",
             "checkpoints": [{"checkpoint": "epoch_0020.pt", "reward": 0.3 + s / 100, "nav_time": 10.0,
                              "collision": 0.02 * (s + 1), "success": 1 - 0.02 * (s + 1), "timeout": 0.0}]}
            for s in (0, 1)]
    (tmp_path / "window.json").write_text(json.dumps({"epochs": [20, 20], "phase": "val", "episodes": 100,
                                                      "runs": runs, "pooled": pool(runs)}))
    row = next(line for line in index_markdown(tmp_path, "docs/x").splitlines() if line.startswith("| [window]"))
    assert row == ("| [window](window.json) | 2 runs, 2 checkpoints of epochs 20–20 × 100 val cases | "
                   "social_d5000_e40_test, seeds 0, 1 | 3.00 ± 1.00 | 0.305 ± 0.005 | `snce-nav eval-checkpoints "
                   "runs/reproduce/social_d5000_e40_test_s0 runs/reproduce/social_d5000_e40_test_s1 --epochs 20 20 "
                   "--episodes 100 --phase val --json docs/x/window.json` |")


def test_the_rl_reports_are_listed_with_their_scores_and_claims(tmp_path):
    claims = [{"claim": "random negatives bring no significant gain", "verdict": "holds"}]
    (tmp_path / "rl-online.json").write_text(json.dumps({
        "command": "snce-nav reproduce rl-online --seeds 0 1", "episodes": 12, "final_episodes": 6, "claims": claims,
        "variants": {"none": {"runs": ["a", "b"], "final_mean": 0.5, "final_ci95": 0.04},
                     "social": {"runs": ["c", "d"], "final_mean": 0.61234, "final_ci95": 0.02}}}))
    (tmp_path / "rl-online.md").write_text("# rl-online\n")
    (tmp_path / "rl-offline.json").write_text(json.dumps({
        "command": "snce-nav reproduce rl-offline --seeds 0", "random_score": -0.1, "seeds": [0], "claims": claims,
        "variants": {"social": {k: {"mean": m, "ci95": 0.0} for k, m in (("100", 99.96), ("50", 1), ("10", 80.0))}}}))
    rows = [line for line in index_markdown(tmp_path, "docs/x").splitlines() if line.startswith("| [rl")]
    assert rows == [
        "| [rl-offline](rl-offline.json) | 1 seed × 3 shares | Social-NCE | at 100 % and 10 %: 100.0 ± 0.0, 80.0 ± 0.0 | "
        "random negatives bring no significant gain: **holds** | `snce-nav reproduce rl-offline --seeds 0` |",
        "| [rl-online](rl-online.md) | 2 seeds × 12 episodes | Vanilla / Social-NCE | final 6 episodes: 0.500 ± 0.040 / "
        "0.612 ± 0.020 | random negatives bring no significant gain: **holds** | "
        "`snce-nav reproduce rl-online --seeds 0 1` |"]


def test_the_committed_index_is_what_the_generator_makes_of_the_committed_reports():
    assert (RESULTS / "README.md").read_text() == index_markdown(RESULTS, "docs/results"), (
        "docs/results/README.md is out of date: run `snce-nav reproduce report`")


def test_the_committed_index_holds_the_figures_quoted_for_the_bc_table():
    text = (RESULTS / "README.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| [bc-table](bc-table.md)"))
    assert "3.81 ± 1.47 / 3.64 ± 1.19 / 2.30 ± 0.81" in row and "0.321 ± 0.007 / 0.321 ± 0.007 / 0.328 ± 0.006" in row
    assert row.endswith("`snce-nav reproduce bc-table --epochs 40 --seeds 0 1 2 --weight 0.5 --temperature 0.1` |")


WINDOWS = sorted(p for p in RESULTS.rglob("*.json") if "pooled" in json.loads(p.read_text()))
ROWS = sorted(p for p in RESULTS.rglob("*.json") if "rows" in json.loads(p.read_text()))
# the imitation gap's experiments have their own report writer (bc_causes_report), redrawn below
REPORTS = [p for p in ROWS if json.loads(p.read_text()).get("experiment") not in CAUSES]
CAUSE_REPORTS = [p for p in ROWS if p not in REPORTS]


@pytest.mark.parametrize("path", WINDOWS, ids=lambda p: str(p.relative_to(RESULTS)))
def test_the_protocol_reproduces_the_committed_figures_from_their_checkpoints(path):
    # every number of an eval-checkpoints JSON, bit for bit, from its per-checkpoint evaluations
    data = json.loads(path.read_text())
    for run in data["runs"]:
        for key in METRICS:
            if f"{key}_mean" in run:
                assert mean_std(c[key] for c in run["checkpoints"]) == (run[f"{key}_mean"], run[f"{key}_std"])
    pooled = pool(data["runs"])
    assert {k: pooled[k] for k in data["pooled"]} == data["pooled"]


@pytest.mark.parametrize("path", REPORTS, ids=lambda p: str(p.relative_to(RESULTS)))
def test_the_committed_report_pages_are_what_their_json_makes(path, tmp_path):
    data = json.loads(path.read_text())
    rows = [(Spec(**row["spec"]), row) for row in data["rows"]]
    experiment = data["command"].split()[2]  # "snce-nav reproduce EXPERIMENT ...": a page may be named otherwise
    page = write_report(experiment, rows, data["command"], tmp_path, name=path.stem).read_text()

    def undated(text):
        return re.sub(r" on \d{4}-\d\d-\d\d;", ";", text)
    assert undated(page) == undated(path.with_suffix(".md").read_text())


@pytest.mark.parametrize("path", CAUSE_REPORTS, ids=lambda p: str(p.relative_to(RESULTS)))
def test_the_committed_gap_reports_are_what_report_only_draws_from_the_committed_runs(path, tmp_path, monkeypatch):
    # the report's own command with --report-only in a copy of the tree's layout: the committed run results and
    # the other reports (which the page names when they list the same runs) linked, the page drawn anew
    results = tmp_path / "docs" / "results"
    results.mkdir(parents=True)
    (results / "runs").symlink_to(RESULTS / "runs")
    for other in RESULTS.glob("*.json"):
        if other not in CAUSE_REPORTS:
            (results / other.name).symlink_to(other)
    monkeypatch.chdir(tmp_path)
    assert main([*json.loads(path.read_text())["command"].split()[1:], "--report-only"]) == 0
    for suffix in (".md", ".json"):
        assert (results / path.name).with_suffix(suffix).read_bytes() == path.with_suffix(suffix).read_bytes()


def test_an_experiment_rewrites_the_index_of_the_results_tree_it_reports_into(tmp_path):
    from snce_nav.jobs.collect import collect
    from snce_nav.sim.config import SimConfig

    bag = tmp_path / "demos"
    collect(policy_name="orca", config=SimConfig(), episodes=6, out_dir=bag, noise=0.2, progress=False)
    results = tmp_path / "results"
    argv = ["reproduce", "bc-table", "--data", str(bag), "--runs", str(tmp_path / "runs"), "--results",
            str(results / "tiny"), "--index", str(results), "--epochs", "1", "--seeds", "0", "--methods", "vanilla",
            "--demos", "6", "--jobs", "1"]
    assert main(argv) == 0
    report = json.loads((results / "tiny" / "bc-table.json").read_text())
    row = next(line for line in (results / "README.md").read_text().splitlines()
               if line.startswith("| [tiny/bc-table](tiny/bc-table.md) | 1 seed × 1 checkpoint × 500 test cases"))
    assert row.endswith(f"| `{report['command']}` |") and "--methods vanilla --demos 6" in report["command"]
