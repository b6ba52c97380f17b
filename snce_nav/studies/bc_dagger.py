"""``snce-nav reproduce bc-dagger``: imitation beyond covariate shift, with and without Social-NCE.

Every (method, seed) is one ``snce-nav train-dagger`` run (``snce_nav/learn/dagger.py``) from the same first
``--dagger-demos`` demonstrations of ``--data``, in ``<runs>/bc-dagger/<name>``, ``--jobs`` at a time; each
stage of each run is evaluated on the validation cases. Then, on validation only, each method's stage is
chosen: the lowest collision rate of the mean over seeds, then the higher reward (the rule the shipped
policies are chosen by). That stage of every seed is evaluated once on the test cases
(``<run>/test_stage_NN.json``). The report: every stage's validation figures, and the chosen stages' test
figures, each a mean over seeds with its 95 % bootstrap interval over seeds and cases
(``snce_nav.eval.stats``), and Social-NCE - vanilla paired on the same cases.

Each run's run.json (and its test evaluation) is saved to ``<results>/runs/bc-dagger/``; ``--report-only``
recomputes the report from those files alone.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from snce_nav.eval.stats import bootstrap_interval, paired_difference
from snce_nav.learn.dagger import evaluate_stage
from snce_nav.learn.demos import bag_sim_config
from snce_nav.studies.args import ReproduceArgs
from snce_nav.studies.bc import collect_if_missing
from snce_nav.studies.index import show_report
from snce_nav.studies.results import run_all, save_result, saved_results

METHODS = ("vanilla", "social")
LABEL = {"vanilla": "Vanilla", "random": "Random", "social": "Social-NCE"}
CODES = {"collision": "C", "success": "S"}  # the outcome letters of the evaluated cases (protocol.OUTCOME_CODES)


def run_name(method: str, seed: int, args: ReproduceArgs) -> str:
    """A run's name: method, demonstrations, stages, queries per stage, epochs (first, later), seed."""
    return (f"{method}_d{args.dagger_demos}_i{args.dagger_iterations}_q{args.dagger_queries}"
            f"_e{args.dagger_first_epochs}-{args.dagger_epochs}_s{seed}")


def train_command(method: str, seed: int, out: Path, args: ReproduceArgs) -> list[str]:
    return [sys.executable, "-m", "snce_nav.cli.main", "train-dagger", "--data", str(args.data), "--method", method,
            "--seed", str(seed), "--demos", str(args.dagger_demos), "--iterations", str(args.dagger_iterations),
            "--queries", str(args.dagger_queries), "--first-epochs", str(args.dagger_first_epochs),
            "--epochs", str(args.dagger_epochs), "--val-episodes", str(args.eval_episodes), "--out", str(out),
            "--no-progress"]


def choose_stage(runs: list[dict]) -> int:
    """The stage with the lowest mean validation collision rate over the runs, then the higher mean reward
    (the later stage on an exact tie)."""
    stages = len(runs[0]["stages"])
    score = [(-np.mean([r["stages"][i]["val"]["collision"] for r in runs]),
              np.mean([r["stages"][i]["val"]["reward"] for r in runs]), i) for i in range(stages)]
    return max(score)[2]


def _cases(evaluations: list[dict], metric: str) -> np.ndarray:
    """(seeds, 1, cases) of one metric from stage evaluations (``dagger.evaluate_stage``)."""
    if metric == "reward":
        rows = [e["cases"]["reward"] for e in evaluations]
    else:
        rows = [[c == CODES[metric] for c in e["cases"]["outcome"]] for e in evaluations]
    return np.asarray(rows, dtype=np.float64)[:, None, :]


def summary(evaluations: list[dict]) -> dict[str, Any]:
    """Mean and 95 % bootstrap interval (seeds and cases) of success, collision and reward."""
    out = {}
    for metric in ("success", "collision", "reward"):
        iv = bootstrap_interval(_cases(evaluations, metric))
        out[metric] = {"mean": iv.mean, "ci95": [iv.lo, iv.hi],
                       "per_seed": [float(e[metric]) for e in evaluations]}
    out["nav_time"] = {"mean": float(np.mean([e["nav_time"] for e in evaluations if e["nav_time"] is not None]))}
    return out


def analyse(runs: dict[str, list[dict]], tests: dict[str, list[dict]]) -> dict[str, Any]:
    out: dict[str, Any] = {"methods": {}}
    for method, rs in runs.items():
        stages = len(rs[0]["stages"])
        out["methods"][method] = {
            "runs": [r["args"]["out"] for r in rs], "seeds": [r["args"]["seed"] for r in rs],
            "val": [{"stage": i, "samples": float(np.mean([r["stages"][i]["samples"] for r in rs])),
                     **summary([r["stages"][i]["val"] for r in rs])} for i in range(stages)],
            "chosen_stage": choose_stage(rs),
            "test": summary(tests[method]) if method in tests else None}
    if "social" in runs and "vanilla" in runs:
        diffs = []
        for metric in ("collision", "reward"):  # validation: every stage
            for i in range(len(runs["social"][0]["stages"])):
                a = _cases([r["stages"][i]["val"] for r in runs["social"]], metric)
                b = _cases([r["stages"][i]["val"] for r in runs["vanilla"]], metric)
                diffs.append(_difference("val", i, metric, a, b))
        if "social" in tests and "vanilla" in tests:  # test: the chosen stages only
            for metric in ("collision", "reward"):
                a, b = _cases(tests["social"], metric), _cases(tests["vanilla"], metric)
                diffs.append(_difference("test", "chosen", metric, a, b))
        out["differences"] = diffs
    return out


def _difference(phase: str, stage, metric: str, a, b) -> dict:
    iv = paired_difference(a, b)
    return {"phase": phase, "stage": stage, "metric": metric, "difference": iv.mean, "ci95": [iv.lo, iv.hi]}


def _pct(s: dict) -> str:
    return f"{100 * s['mean']:.2f} % [{100 * s['ci95'][0]:.2f}, {100 * s['ci95'][1]:.2f}]"


def _num(s: dict) -> str:
    return f"{s['mean']:.3f} [{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}]"


def write_report(result: dict[str, Any], command: str, results: Path) -> Path:
    """bc-dagger.md (tables), .json (every number) and .png (validation collisions per stage)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for method, r in result["methods"].items():
        x = [v["stage"] for v in r["val"]]
        mean = np.array([100 * v["collision"]["mean"] for v in r["val"]])
        lo = np.array([100 * v["collision"]["ci95"][0] for v in r["val"]])
        hi = np.array([100 * v["collision"]["ci95"][1] for v in r["val"]])
        ax.plot(x, mean, marker="o", label=f"{LABEL[method]} ({len(r['seeds'])} seeds)")
        ax.fill_between(x, lo, hi, alpha=0.2)
    ax.set_xlabel("DAgger stage (0: behavioral cloning)")
    ax.set_ylabel("validation collisions (%)")
    ax.set_title("Imitation with the expert in the loop: mean and 95 % interval")
    ax.legend()
    fig.tight_layout()
    fig.savefig(results / "bc-dagger.png", dpi=120)
    plt.close(fig)
    lines = ["# Imitation with the expert in the loop (DAgger), vanilla and Social-NCE", "", f"Made by `{command}`.",
             "", "Every stage on the validation cases: mean over seeds and 95 % bootstrap interval over seeds and "
             "cases (stage 0 is behavioral cloning on the demonstrations alone; each later stage adds the states "
             "the previous stage's learner visited, labelled by the SARL expert):", "",
             "| method | stage | samples | success | collision | reward |", "|---|---|---|---|---|---|"]
    for method, r in result["methods"].items():
        for v in r["val"]:
            mark = " (chosen)" if v["stage"] == r["chosen_stage"] else ""
            lines.append(f"| {LABEL[method]} | {v['stage']}{mark} | {v['samples']:.0f} | {_pct(v['success'])} | "
                         f"{_pct(v['collision'])} | {_num(v['reward'])} |")
    lines += ["", "Stage chosen per method on validation (lowest mean collision rate, then reward); on the test "
              "cases, once:", "", "| method | stage | seeds | success | collision | reward | nav time (s) |",
              "|---|---|---|---|---|---|---|"]
    for method, r in result["methods"].items():
        t = r["test"]
        if t is None:
            continue
        lines.append(f"| {LABEL[method]} | {r['chosen_stage']} | {len(r['seeds'])} | {_pct(t['success'])} | "
                     f"{_pct(t['collision'])} | {_num(t['reward'])} | {t['nav_time']['mean']:.2f} |")
        lines.append(f"| per seed | | | {' / '.join(f'{x:.3f}' for x in t['success']['per_seed'])} | "
                     f"{' / '.join(f'{100 * x:.1f}' for x in t['collision']['per_seed'])} | "
                     f"{' / '.join(f'{x:.3f}' for x in t['reward']['per_seed'])} | |")
    if result.get("differences"):
        lines += ["", "Social-NCE - vanilla, paired on the same cases (95 % bootstrap over seeds and cases):", "",
                  "| phase | stage | collision (points) | reward |", "|---|---|---|---|"]
        by = {}
        for d in result["differences"]:
            by.setdefault((d["phase"], d["stage"]), {})[d["metric"]] = d
        for (phase, stage), m in by.items():
            c, w = m["collision"], m["reward"]
            lines.append(f"| {phase} | {stage} | {100 * c['difference']:+.2f} [{100 * c['ci95'][0]:+.2f}, "
                         f"{100 * c['ci95'][1]:+.2f}] | {w['difference']:+.4f} [{w['ci95'][0]:+.4f}, "
                         f"{w['ci95'][1]:+.4f}] |")
    md = results / "bc-dagger.md"
    md.write_text("\n".join(lines) + "\n")
    (results / "bc-dagger.json").write_text(json.dumps({"command": command, **result}, indent=1) + "\n")
    return md


def reproduce_bc_dagger(args: ReproduceArgs, ray: str | None = None) -> int:
    methods = list(args.methods or METHODS)
    seeds = list(args.seeds)
    root = Path(args.runs) / "bc-dagger"
    saved = Path(args.results) / "runs" / "bc-dagger"
    names = {m: [run_name(m, s, args) for s in seeds] for m in methods}
    if not args.report_only:
        collect_if_missing(Path(args.data))
        jobs = [(n, train_command(m, s, root / n, args), root / n) for m in methods for s, n in zip(seeds, names[m])]
        run_all(jobs, args.jobs, ray)
        for m in methods:
            for n in names[m]:
                save_result(root / n / "run.json", saved / f"{n}.json")
    loaded = saved_results(saved, [n for m in methods for n in names[m]])
    runs = {m: [loaded[n] for n in names[m]] for m in methods}
    tests: dict[str, list[dict]] = {}
    for m in methods:
        stage = choose_stage(runs[m])
        test_names = [f"{n}_test_stage{stage:02d}" for n in names[m]]
        if not args.report_only:
            for n, tn in zip(names[m], test_names):
                path = root / n / f"test_stage_{stage:02d}.json"
                if not path.is_file():  # the test cases, once per chosen configuration
                    config = bag_sim_config(Path(args.data))
                    path.write_text(json.dumps(evaluate_stage(root / n / f"stage_{stage:02d}.pt", config,
                                                              args.eval_episodes, "test")) + "\n")
                save_result(path, saved / f"{tn}.json")
        got = saved_results(saved, test_names) if all((saved / f"{t}.json").is_file() for t in test_names) else None
        if got is not None:
            tests[m] = [got[t] for t in test_names]
    command = (f"snce-nav reproduce bc-dagger --seeds {' '.join(map(str, seeds))}"
               + (f" --methods {' '.join(methods)}" if args.methods else "")
               + f" --dagger-demos {args.dagger_demos} --dagger-iterations {args.dagger_iterations}"
               + f" --dagger-queries {args.dagger_queries} --dagger-first-epochs {args.dagger_first_epochs}"
               + f" --dagger-epochs {args.dagger_epochs}"
               + (f" --eval-episodes {args.eval_episodes}" if args.eval_episodes != 500 else "")
               + (f" --data {args.data}" if args.data != "data/demos/sarl_train_10k" else "")
               + (f" --results {args.results}" if args.results != "docs/results" else ""))
    return show_report(write_report(analyse(runs, tests), command, Path(args.results)), args.results, args.index)


__all__ = ["METHODS", "analyse", "choose_stage", "reproduce_bc_dagger", "run_name", "summary", "train_command",
           "write_report"]
