"""``snce-nav reproduce``: the paper's imitation-learning experiments, end to end, on this stack.

    snce-nav reproduce bc-sweep      # tau x lambda of Social-NCE, chosen on the validation cases
    snce-nav reproduce bc-table      # vanilla / random / Social-NCE on 5k demonstrations (paper, table)
    snce-nav reproduce bc-low-data   # 1k / 2k / 5k / 10k demonstrations (paper, low-data figure: 2k-10k)
    snce-nav reproduce bc-horizon    # horizons 1, 2, 3, 4 and 1-4 (paper, ablation)
    snce-nav reproduce bc-encoder    # vanilla / Social-NCE with our inputs vs the official code's (ablation)
    snce-nav reproduce bc-schedule   # constant / plateau (the official code's) / cosine learning rate, on val

Each experiment: collect the SARL demonstration bag if it is missing (``snce-nav collect --policy sarl
--episodes 10000 --noise 0.2 --phase train``), train every configuration and seed with
``snce-nav train-bc`` (``--jobs`` at a time, one torch thread each, the cores shared by the key kernels;
a run whose ``run.json`` exists is reused, so an interrupted experiment resumes and experiments share
runs), then write ``docs/results/<experiment>.md`` (table and commands), ``.json`` (every number) and
``.png``.

Protocol (paper): the last 10 checkpoints of each run evaluated on the 500 test cases, reported as mean
± std over those checkpoints pooled over the seeds. With ``--epochs E`` the checkpoints are taken every
E/40 epochs, so the last 10 always cover the last quarter of training (every 5 epochs at E = 200).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from snce_nav.learn.bc import SCHEDULES, BCArgs
from snce_nav.policies.bc_policy import ENCODERS

PAPER = {  # Social-NCE paper (ICCV 2021), imitation learning on 5k demonstrations: reward, nav time, collision %
    "table": {"vanilla": (0.28, 10.31, 11.11), "random": (0.24, 10.32, 18.60), "social": (0.32, 10.33, 3.40)},
    "horizon_collision": {"1": 11.24, "2": 9.13, "3": 5.83, "4": 6.09, "1-4": 3.40},
}
METHOD_LABEL = {"vanilla": "Vanilla", "random": "Random", "social": "Social-NCE"}


@dataclass(frozen=True)
class Spec:
    """One configuration of train-bc (all seeds of it share the spec)."""

    method: str
    demos: int = 5000
    horizon: str = "1-4"
    weight: float = 0.0
    temperature: float = 0.0
    eval_phase: str = "test"
    encoder: str = "sarl"
    schedule: str = "constant"  # train-bc --lr-schedule

    def name(self, epochs: int, seed: int) -> str:
        parts = [self.method, f"d{self.demos}"]
        if self.encoder != "sarl":
            parts.append(f"enc-{self.encoder}")
        if self.method != "vanilla":
            parts += [f"h{self.horizon}", f"w{self.weight:g}", f"t{self.temperature:g}"]
        if self.schedule != "constant":
            parts.append(f"lr-{self.schedule}")
        parts += [f"e{epochs}", self.eval_phase, f"s{seed}"]
        return "_".join(parts)


def experiment_specs(experiment: str, weight: float, temperature: float) -> list[Spec]:
    soc = lambda **kw: Spec("social", weight=weight, temperature=temperature, **kw)  # noqa: E731
    if experiment == "bc-table":
        return [Spec("vanilla"), Spec("random", weight=weight, temperature=temperature), soc()]
    if experiment == "bc-low-data":
        # the paper's 2k / 5k / 10k, and 1k: about the reference's 45.6k training samples per epoch
        return [s for d in (1000, 2000, 5000, 10000) for s in (Spec("vanilla", demos=d), soc(demos=d))]
    if experiment == "bc-horizon":
        return [soc(horizon=h) for h in ("1", "2", "3", "4", "1-4")]
    if experiment == "bc-encoder":
        # what drives vanilla's strength: our SARL-style relative inputs vs the official code's absolute ones
        return [s for enc in ("sarl", "absolute") for s in (Spec("vanilla", encoder=enc), soc(encoder=enc))]
    if experiment == "bc-schedule":
        # the learning-rate schedule (constant: the protocol; plateau: the official code's), on val
        return [s for sched in ("constant", "plateau", "cosine")
                for s in (Spec("vanilla", eval_phase="val", schedule=sched),
                          soc(eval_phase="val", schedule=sched))]
    if experiment == "bc-sweep":
        return [Spec("social", weight=w, temperature=t, eval_phase="val")
                for t in (0.1, 0.2) for w in (0.1, 0.5, 2.0)] + [Spec("vanilla", eval_phase="val")]
    raise ValueError(f"unknown experiment {experiment!r}")


def train_command(spec: Spec, data: Path, epochs: int, seed: int, out: Path, eval_episodes: int = 500) -> list[str]:
    every = max(1, epochs // 40)
    cmd = [sys.executable, "-m", "snce_nav.cli.main", "train-bc", "--data", str(data), "--method", spec.method,
           "--demos", str(spec.demos), "--horizon", spec.horizon, "--epochs", str(epochs),
           "--checkpoint-every", str(every), "--seed", str(seed), "--out", str(out),
           "--eval-phase", spec.eval_phase, "--eval-episodes", str(eval_episodes), "--no-progress", "--threads", "1"]
    if spec.method != "vanilla":
        cmd += ["--weight", str(spec.weight), "--temperature", str(spec.temperature)]
    if spec.encoder != "sarl":
        cmd += ["--encoder", spec.encoder]
    if spec.schedule != "constant":
        cmd += ["--lr-schedule", spec.schedule]
    return cmd


def run_all(jobs: list[tuple[str, list[str], Path]], parallel: int) -> None:
    """Run the train-bc commands whose run.json is missing, ``parallel`` at a time."""
    todo = [(n, c, o) for n, c, o in jobs if not (o / "run.json").is_file()]
    print(f"{len(jobs) - len(todo)} of {len(jobs)} runs already done; {len(todo)} to train", flush=True)
    running: list[tuple[str, subprocess.Popen, float]] = []
    failed = []
    # one torch thread per run; the compiled key kernel's threads share the cores among the runs (its
    # OpenMP workers spin between batches, so more threads than cores would slow every run down)
    env = dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS=str(max(1, (os.cpu_count() or 1) // parallel)))
    while todo or running:
        while todo and len(running) < parallel:
            name, cmd, out = todo.pop(0)
            out.mkdir(parents=True, exist_ok=True)
            log = open(out / "train.log", "w")
            running.append((name, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env),
                            time.perf_counter()))
            print(f"  started {name}", flush=True)
        time.sleep(1.0)
        for item in list(running):
            name, proc, t0 = item
            if proc.poll() is not None:
                running.remove(item)
                status = "done" if proc.returncode == 0 else f"FAILED (exit {proc.returncode})"
                print(f"  {status} {name} in {time.perf_counter() - t0:.0f} s", flush=True)
                if proc.returncode != 0:
                    failed.append(name)
    if failed:
        raise RuntimeError(f"train-bc failed for {', '.join(failed)}: see their train.log")


METRICS = ("reward", "nav_time", "collision", "success", "timeout")


def pool_checkpoints(evaluations: list[dict]) -> dict:
    """mean ± std of every metric over the checkpoints of several evaluate_checkpoints results together."""
    checkpoints = [c for e in evaluations for c in e["checkpoints"]]
    out = {"checkpoints": len(checkpoints)}
    for key in METRICS:
        vals = [c[key] for c in checkpoints if c[key] is not None]
        out[key] = statistics.fmean(vals) if vals else None
        out[f"{key}_std"] = statistics.pstdev(vals) if len(vals) > 1 else 0.0
    return out


def pooled(runs: list[dict]) -> dict:
    """mean ± std over the evaluated checkpoints of all seeds, and the per-seed means."""
    out = {"seeds": len(runs), **pool_checkpoints([r["evaluation"] for r in runs])}
    for key in METRICS:
        out[f"{key}_per_seed"] = [r["evaluation"][f"{key}_mean"] for r in runs]
    out["seconds_per_epoch_per_10k_samples"] = statistics.fmean(r["seconds_per_epoch_per_10k_samples"] for r in runs)
    out["samples"] = runs[0]["samples"]
    out["train_minutes"] = statistics.fmean(r["seconds_per_epoch"] * r["epochs"] for r in runs) / 60
    return out


def fmt(r: dict, key: str, scale: float = 1.0, digits: int = 3) -> str:
    if r[key] is None:
        return "-"
    return f"{r[key] * scale:.{digits}f} ± {r[key + '_std'] * scale:.{digits}f}"


def describe(spec: Spec) -> str:
    details = [] if spec.method == "vanilla" else [
        f"h {spec.horizon}", f"λ {spec.weight:g}", f"τ {spec.temperature:g}"]
    if spec.encoder != "sarl":
        details.append(f"{spec.encoder} encoder")
    if spec.schedule != "constant":
        details.append(f"{spec.schedule} LR")
    return METHOD_LABEL[spec.method] + (f" ({', '.join(details)})" if details else "")


def write_report(experiment: str, rows: list[tuple[Spec, dict]], command: str, out_dir: Path) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    phase = rows[0][0].eval_phase
    r0 = rows[0][1]
    lines = [f"# {experiment}", "",
             f"Generated by `{command}` on {time.strftime('%Y-%m-%d')}; every number below comes from the run "
             f"directories it lists in `{experiment}.json`.", "",
             f"Each row: {r0['seeds']} training seed(s) x the last 10 checkpoints, each evaluated on the 500 "
             f"{phase} cases; mean ± std over those {r0['checkpoints']} evaluations "
             "(the paper's protocol pooled over seeds). Collision in %.", "",
             "| configuration | demos | samples | reward | nav time (s) | collision (%) | success | "
             "collision per seed (%) | paper reward / time / collision |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for spec, r in rows:
        paper = "-"
        if experiment == "bc-table" and spec.demos == 5000:
            p = PAPER["table"][spec.method]
            paper = f"{p[0]:.2f} / {p[1]:.2f} / {p[2]:.2f}"
        if experiment == "bc-horizon":
            paper = f"- / - / {PAPER['horizon_collision'][spec.horizon]:.2f}"
        per_seed = ", ".join(f"{100 * c:.2f}" for c in r["collision_per_seed"])
        lines.append(f"| {describe(spec)} | {spec.demos} | {r['samples']} | {fmt(r, 'reward')} | "
                     f"{fmt(r, 'nav_time', digits=2)} | {fmt(r, 'collision', 100, 2)} | {fmt(r, 'success')} | "
                     f"{per_seed} | {paper} |")
    lines += ["", "Training cost per run: " + "; ".join(
        f"{describe(s)} {r['train_minutes']:.1f} min ({r['seconds_per_epoch_per_10k_samples']:.3f} s per epoch "
        "per 10k samples)" for s, r in rows), ""]
    lines += [f"![{experiment}]({plot(experiment, rows, out_dir).name})", ""]
    md = out_dir / f"{experiment}.md"
    md.write_text("\n".join(lines))
    return md


def plot(experiment: str, rows: list[tuple[Spec, dict]], out_dir: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    if experiment == "bc-low-data":
        for method in ("vanilla", "social"):
            pts = sorted((s.demos, r) for s, r in rows if s.method == method)
            ax.errorbar([d for d, _ in pts], [100 * r["collision"] for _, r in pts],
                        yerr=[100 * r["collision_std"] for _, r in pts], marker="o", capsize=3,
                        label=METHOD_LABEL[method])
        ax.set_xlabel("demonstrations (episodes)")
        ax.set_xscale("log")
        ax.set_xticks([1000, 2000, 5000, 10000], ["1k", "2k", "5k", "10k"])
    else:
        def label(s: Spec) -> str:
            if experiment == "bc-horizon":
                return s.horizon
            if experiment == "bc-table":
                return METHOD_LABEL[s.method]
            if experiment == "bc-encoder":
                return f"{METHOD_LABEL[s.method]}\n{s.encoder}"
            if experiment == "bc-schedule":
                return f"{METHOD_LABEL[s.method]}\n{s.schedule}"
            return "vanilla" if s.method == "vanilla" else f"λ{s.weight:g} τ{s.temperature:g}"
        labels = [label(s) for s, _ in rows]
        ax.bar(range(len(rows)), [100 * r["collision"] for _, r in rows],
               yerr=[100 * r["collision_std"] for _, r in rows], capsize=3, color="tab:blue")
        ax.set_xticks(range(len(rows)), labels, rotation=30 if experiment == "bc-sweep" else 0)
        if experiment == "bc-horizon":
            ax.set_xlabel("Social-NCE horizon (steps)")
    ax.set_ylabel(f"collision rate (%), {rows[0][0].eval_phase}")
    ax.set_title(experiment)
    ax.grid(alpha=0.3)
    if experiment == "bc-low-data":
        ax.legend()
    fig.tight_layout()
    path = out_dir / f"{experiment}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


SHIP_NAMES = {"vanilla": "bc-vanilla", "random": "bc-random", "social": "bc-snce"}


def ship(rows: list[tuple[Spec, dict]], runs_dir: Path, epochs: int, seed: int, command: str, data: Path) -> None:
    """Copy each method's final checkpoint of training seed ``seed`` into snce_nav/checkpoints with a model
    card. The rule is fixed in advance (last epoch, first seed): nothing is selected on the test cases."""
    import shutil

    from snce_nav.eval.metrics import summarize
    from snce_nav.eval.runner import run_episodes
    from snce_nav.policies.bc_policy import CHECKPOINT_DIR, ImitationPolicy, load_imitation_network
    from snce_nav.sim.config import SimConfig, phase_seeds

    meta = json.loads((data / "snce_nav_meta.json").read_text())
    for spec, pooled_row in rows:
        name = SHIP_NAMES[spec.method]
        run_dir = runs_dir / spec.name(epochs, seed)
        run = json.loads((run_dir / "run.json").read_text())
        src = run_dir / run["checkpoints"][-1]
        dst = CHECKPOINT_DIR / f"{name}.pt"
        shutil.copyfile(src, dst)
        test = summarize(run_episodes(ImitationPolicy(load_imitation_network(dst), name=name), SimConfig(),
                                      phase_seeds("test", 500)))
        card = {
            "name": name,
            "description": f"{describe(spec)} imitation policy: SARL-style attention encoder + velocity head "
                           "(snce_nav/policies/bc_policy.py), trained by behavioral cloning on SARL demonstrations",
            "checkpoint": f"{name}.pt",
            "command": "snce-nav train-bc " + " ".join(train_command(spec, Path("DATA"), epochs, seed, Path("OUT"))[4:]),
            "produced_by": command + " --ship",
            "selection": f"final checkpoint (epoch {epochs}) of training seed {seed}; fixed in advance, not chosen on test",
            "config": run["args"],
            "data": {"bag": str(data), "generator": meta.get("generator"), "policy": meta.get("policy"),
                     "noise": meta.get("noise"), "phase": meta.get("phase"), "seeds": meta.get("seeds"),
                     "episodes_used": run.get("episodes"), "samples": run["samples"],
                     "collect_command": "snce-nav collect --policy sarl --episodes 10000 --noise 0.2 --phase train"},
            "metrics": {"test_500": {k: test[k] for k in ("success_rate", "collision_rate", "timeout_rate",
                                                           "nav_time", "reward_mean") if k in test},
                        "last_10_checkpoints_all_seeds": {k: pooled_row[k] for k in
                                                          ("reward", "reward_std", "nav_time", "collision",
                                                           "collision_std", "success", "seeds")}},
            "training_seconds": run["seconds_per_epoch"] * run["epochs"],
        }
        (CHECKPOINT_DIR / f"{name}.json").write_text(json.dumps(card, indent=2) + "\n")
        print(f"shipped {dst} ({name}): test success {test['success_rate']:.3f}, collision "
              f"{test['collision_rate']:.3f}, reward {test['reward_mean']:.3f}", flush=True)


def reproduce(ns: argparse.Namespace) -> int:
    specs = experiment_specs(ns.experiment, ns.weight, ns.temperature)
    if ns.methods:
        specs = [s for s in specs if s.method in ns.methods]
        if not specs:
            raise ValueError(f"--methods {' '.join(ns.methods)} leaves no configuration of {ns.experiment}")
    if ns.demos is not None:
        if ns.experiment == "bc-low-data":
            raise ValueError("--demos does not go with bc-low-data (it varies the number of demonstrations)")
        specs = [replace(s, demos=ns.demos) for s in specs]
    if ns.lr_schedule is not None:
        if ns.experiment == "bc-schedule":
            raise ValueError("--lr-schedule does not go with bc-schedule (it varies the schedule)")
        specs = [replace(s, schedule=ns.lr_schedule) for s in specs]
    if ns.encoder is not None:
        if ns.experiment == "bc-encoder":
            raise ValueError("--encoder does not go with bc-encoder (it varies the encoder)")
        if ns.ship and ns.encoder != "sarl":
            raise ValueError("--ship ships the SARL-style encoder's policies; it does not go with --encoder absolute")
        specs = [replace(s, encoder=ns.encoder) for s in specs]
    data = Path(ns.data)
    if not (data / "snce_nav_meta.json").is_file():
        print(f"no demonstration bag at {data}: collecting it (10,000 SARL episodes, noise 0.2)", flush=True)
        from snce_nav.jobs.collect import collect
        from snce_nav.sim.config import SimConfig
        print(json.dumps(collect(policy_name="sarl", config=SimConfig(), episodes=10_000, out_dir=data,
                                 phase="train", noise=0.2), indent=2), flush=True)
    seeds = ns.seeds
    runs_dir = Path(ns.runs)
    jobs = []
    for spec in specs:
        for s in seeds:
            name = spec.name(ns.epochs, s)
            jobs.append((name, train_command(spec, data, ns.epochs, s, runs_dir / name), runs_dir / name))
    run_all(jobs, ns.jobs)
    rows = []
    for spec in specs:
        runs = [json.loads((runs_dir / spec.name(ns.epochs, s) / "run.json").read_text()) for s in seeds]
        rows.append((spec, pooled(runs)))
    command = (f"snce-nav reproduce {ns.experiment} --epochs {ns.epochs} --seeds {' '.join(map(str, seeds))}"
               + ("" if ns.experiment == "bc-sweep" else f" --weight {ns.weight:g} --temperature {ns.temperature:g}")
               + (f" --methods {' '.join(ns.methods)}" if ns.methods else "")
               + (f" --demos {ns.demos}" if ns.demos is not None else "")
               + (f" --lr-schedule {ns.lr_schedule}" if ns.lr_schedule is not None else "")
               + (f" --encoder {ns.encoder}" if ns.encoder is not None else "")
               + (f" --results {ns.results}" if ns.results != "docs/results" else ""))
    md = write_report(ns.experiment, rows, command, Path(ns.results))
    (Path(ns.results) / f"{ns.experiment}.json").write_text(json.dumps(
        {"command": command, "data": str(data),
         "rows": [{"spec": spec.__dict__, "runs": [spec.name(ns.epochs, s) for s in seeds], **r} for spec, r in rows]},
        indent=2) + "\n")
    print(md.read_text())
    if ns.ship:
        if ns.experiment != "bc-table":
            raise ValueError("--ship goes with bc-table (it ships bc-vanilla, bc-random and bc-snce)")
        ship(rows, runs_dir, ns.epochs, seeds[0], command, data)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("reproduce", help="regenerate the paper's imitation experiments (docs/results)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", choices=["bc-table", "bc-low-data", "bc-horizon", "bc-sweep", "bc-encoder",
                                          "bc-schedule"])
    p.add_argument("--data", default="data/demos/sarl_train_10k", help="demonstration bag (collected if missing)")
    p.add_argument("--runs", default="runs/reproduce", help="where the train-bc runs go")
    p.add_argument("--results", default="docs/results", help="where the report goes")
    p.add_argument("--epochs", type=int, default=200)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--weight", type=float, default=BCArgs.weight, help="Social-NCE lambda (and random's)")
    p.add_argument("--temperature", type=float, default=BCArgs.temperature, help="tau")
    p.add_argument("--methods", nargs="+", choices=["vanilla", "random", "social"],
                   help="only the configurations of these methods (default: all of the experiment's)")
    p.add_argument("--demos", type=int, default=None,
                   help="demonstrations for every configuration (default: the experiment's own, 5000)")
    p.add_argument("--lr-schedule", choices=list(SCHEDULES), default=None,
                   help="train-bc --lr-schedule for every configuration (default: constant, the issue's protocol)")
    p.add_argument("--encoder", choices=list(ENCODERS), default=None,
                   help="train-bc --encoder for every configuration (default: sarl, ours; absolute: the official "
                        "code's inputs)")
    p.add_argument("--jobs", type=int, default=2, help="train-bc processes at a time (one torch thread each)")
    p.add_argument("--ship", action="store_true",
                   help="bc-table: copy each method's final checkpoint of the first seed to snce_nav/checkpoints "
                        "with a model card")
    p.set_defaults(func=reproduce)


__all__ = ["Spec", "experiment_specs", "pool_checkpoints", "pooled", "register", "reproduce"]
