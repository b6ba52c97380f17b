"""``snce-nav reproduce``: the paper's imitation-learning experiments, end to end, on this stack.

    snce-nav reproduce bc-sweep      # tau x lambda of Social-NCE, chosen on the validation cases
    snce-nav reproduce bc-table      # vanilla / random / Social-NCE on 5k demonstrations (paper, table)
    snce-nav reproduce bc-low-data   # 1k / 2k / 5k / 10k demonstrations (paper, low-data figure: 2k-10k)
    snce-nav reproduce bc-horizon    # horizons 1, 2, 3, 4 and 1-4 (paper, ablation)
    snce-nav reproduce bc-encoder    # vanilla / Social-NCE with our inputs vs the official code's (ablation)
    snce-nav reproduce bc-schedule   # constant / plateau (the official code's) / cosine learning rate, on val
    snce-nav reproduce bc-table --preset official   # the paper's table in the official code's configuration
    snce-nav reproduce bc-ablation   # official -> ours one departure at a time, on val; both ends on test
    snce-nav reproduce bc-weights    # ours' Social-NCE with its λ, τ and with the official code's, on val
    snce-nav reproduce covariate-shift   # robot-human distances of the expert, bc-vanilla and bc-snce

Each experiment: collect the SARL demonstration bag if it is missing (``snce-nav collect --policy sarl
--episodes 10000 --noise 0.2 --phase train``), train every configuration and seed with
``snce-nav train-bc`` (``--jobs`` at a time, one torch thread each, the cores shared by the key kernels,
or with ``--ray [ADDRESS]`` as tasks of a Ray cluster, ``snce_nav.jobs.runner`` and docs/scale.md;
a run whose ``run.json`` exists is reused, so an interrupted experiment resumes and experiments share
runs; a run directory's name is its key fields and a hash of its whole configuration, and a directory
holding another configuration is refused, never overwritten), copy each run's ``run.json`` (with every
case of every evaluated checkpoint) to ``<results>/runs/<run name>.json``, then write
``docs/results/<experiment>.md`` (table and commands), ``.json`` (every number) and
``.png``, and rewrite the results index ``docs/results/README.md`` (when ``--results`` lies in ``--index``).

    snce-nav reproduce report        # only rewrite docs/results/README.md from the committed report JSON
    snce-nav reproduce bc-table --preset official --report-only   # the report from <results>/runs/ only

The index has one row per report JSON under ``--index`` (the reports of ``snce-nav reproduce`` and the
``--json`` of ``snce-nav eval-checkpoints``): its configurations, collision and reward, and the command
that made it.

Protocol (paper, ``snce_nav.eval.protocol``): the last 10 checkpoints of each run evaluated on the 500
test cases, reported as mean ± std over those checkpoints pooled over the seeds. With ``--epochs E`` the
checkpoints are taken every E/40 epochs, so the last 10 always cover the last quarter of training (every
5 epochs at E = 200). Reports of runs evaluated case by case (every run of this version) also give 95 %
intervals, a bootstrap over seeds and cases (``snce_nav.eval.stats``), and each method's difference to
vanilla (bc-table) or to the previous row (bc-ablation, bc-weights) as a paired interval.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import sys
import time
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Callable

from snce_nav.eval.protocol import EPISODES, METRICS, PHASE, pool
from snce_nav.flags import add_flags, flag
from snce_nav.jobs.runner import Job, add_ray_argument, run_jobs
from snce_nav.learn.bc import (CONFIG_FILE, OUTPUT_FIELDS, SCHEDULES, BCArgs, RunDirError, first_difference,
                               read_config)
from snce_nav.learn.presets import DEPARTURES, PRESETS, ablation_values, preset_values
from snce_nav.policies.bc_policy import ENCODERS

PAPER = {  # Social-NCE paper (ICCV 2021), imitation learning on 5k demonstrations: reward, nav time, collision %
    "table": {"vanilla": (0.28, 10.31, 11.11), "random": (0.24, 10.32, 18.60), "social": (0.32, 10.33, 3.40)},
    "horizon_collision": {"1": 11.24, "2": 9.13, "3": 5.83, "4": 6.09, "1-4": 3.40},
}
METHOD_LABEL = {"vanilla": "Vanilla", "random": "Random", "social": "Social-NCE"}
STEPWISE = ("bc-ablation", "bc-weights")  # each row against the row before of its method, and against vanilla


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
    preset: str | None = None  # official | ours: the preset's values instead of the fields above
    steps: int | None = None  # with preset official: the first `steps` departures of presets.DEPARTURES applied
    preset_demos: int | None = None  # with a preset: fewer demonstrations than it sets (quick checks)
    preset_weight: float | None = None  # with a preset: this λ and τ instead of its own (bc-weights)
    preset_temperature: float | None = None

    def to_dict(self) -> dict:
        """The fields as a report's JSON stores them (the two weight fields only where they are set, so that
        reports written before they existed are drawn again byte for byte)."""
        return {k: v for k, v in self.__dict__.items()
                if not (k in ("preset_weight", "preset_temperature") and v is None)}

    def name(self, epochs: int, seed: int) -> str:
        """The run's readable stem (``run_name`` adds the hash of its whole configuration)."""
        if self.preset is not None:
            steps = "" if self.steps is None else f"_a{self.steps}"
            demos = "" if self.preset_demos is None else f"_d{self.preset_demos}"
            weights = ("" if self.preset_weight is None
                       else f"_w{self.preset_weight:g}_t{self.preset_temperature:g}")
            return f"{self.method}_{self.preset}{steps}{demos}{weights}_e{epochs}_{self.eval_phase}_s{seed}"
        parts = [self.method, f"d{self.demos}"]
        if self.encoder != "sarl":
            parts.append(f"enc-{self.encoder}")
        if self.method != "vanilla":
            parts += [f"h{self.horizon}", f"w{self.weight:g}", f"t{self.temperature:g}"]
        if self.schedule != "constant":
            parts.append(f"lr-{self.schedule}")
        parts += [f"e{epochs}", self.eval_phase, f"s{seed}"]
        return "_".join(parts)

    def preset_base(self) -> dict:
        """The values train-bc's ``--preset`` sets for this spec's method ({} without a preset)."""
        return preset_values(self.preset, self.method)

    def bc_args(self, data: Path, epochs: int, seed: int, out: Path, eval_episodes: int = EPISODES) -> BCArgs:
        """The train-bc configuration of one seed of this spec (checkpoints every epochs/40)."""
        run = {"data": Path(data), "method": self.method, "epochs": epochs, "checkpoint_every": max(1, epochs // 40),
               "seed": seed, "out": Path(out), "eval_phase": self.eval_phase, "eval_episodes": eval_episodes,
               "progress": False, "threads": 1}
        if self.preset is not None:
            values = ablation_values(self.steps, self.method) if self.steps is not None else self.preset_base()
            if self.preset_demos is not None:
                values = {**values, "demos": self.preset_demos}
            if self.preset_weight is not None:
                values = {**values, "weight": self.preset_weight, "temperature": self.preset_temperature}
            return BCArgs(**{**values, **run})
        legacy = {"demos": self.demos, "horizon": self.horizon, "encoder": self.encoder, "lr_schedule": self.schedule}
        if self.method != "vanilla":
            legacy.update(weight=self.weight, temperature=self.temperature)
        return BCArgs(**{**legacy, **run})

    def run_name(self, data: Path, epochs: int, seed: int, eval_episodes: int = EPISODES) -> str:
        """``name`` and the hash of the run's whole configuration (``BCArgs.config_hash``)."""
        return f"{self.name(epochs, seed)}_{self.bc_args(data, epochs, seed, Path('.'), eval_episodes).config_hash()}"


def ablation_specs(methods: tuple[str, ...] = ("vanilla", "social")) -> list[Spec]:
    """bc-ablation's rows: for each method the official configuration, then one departure more per row
    (a departure that changes nothing for the method, e.g. the loss's for vanilla, is no row of its own),
    each on the validation cases; then the two ends, official and ours, on the test cases, once each."""
    specs = []
    for method in methods:
        seen = []
        for steps in range(len(DEPARTURES) + 1):
            values = BCArgs(**ablation_values(steps, method), method=method).config()
            if values in seen:
                continue
            seen.append(values)
            specs.append(_ablation_spec(method, steps, "val"))
    return specs + [_ablation_spec(m, steps, "test") for steps in (0, len(DEPARTURES)) for m in methods]


def _ablation_spec(method: str, steps: int, phase: str) -> Spec:
    """Row ``steps`` of the ablation; its ends are the presets themselves (their runs are shared)."""
    if steps == 0:
        return Spec(method, eval_phase=phase, preset="official")
    if steps == len(DEPARTURES):
        return Spec(method, eval_phase=phase, preset="ours")
    return Spec(method, eval_phase=phase, preset="official", steps=steps)


def weights_specs() -> list[Spec]:
    """bc-weights's rows, on the validation cases: ours for vanilla and Social-NCE, then Social-NCE of ours with
    the official code's λ and τ (the one change of ours that makes the official network worse)."""
    official = preset_values("official", "social")
    return [Spec("vanilla", eval_phase="val", preset="ours"), Spec("social", eval_phase="val", preset="ours"),
            Spec("social", eval_phase="val", preset="ours", preset_weight=official["weight"],
                 preset_temperature=official["temperature"])]


def experiment_specs(experiment: str, weight: float, temperature: float, preset: str | None = None) -> list[Spec]:
    if preset is not None:
        if experiment != "bc-table":
            raise ValueError(f"--preset goes with bc-table (bc-ablation and bc-weights set their presets); not with "
                             f"{experiment}")
        return [Spec(m, preset=preset) for m in ("vanilla", "random", "social")]
    if experiment == "bc-ablation":
        return ablation_specs()
    if experiment == "bc-weights":
        return weights_specs()
    soc = lambda **kw: Spec("social", weight=weight, temperature=temperature, **kw)  # noqa: E731
    if experiment == "bc-table":
        return [Spec("vanilla"), Spec("random", weight=weight, temperature=temperature), soc()]
    if experiment == "bc-low-data":
        # the paper's 2k / 5k / 10k, and 1k
        return [s for d in (1000, 2000, 5000, 10000) for s in (Spec("vanilla", demos=d), soc(demos=d))]
    if experiment == "bc-horizon":
        return [soc(horizon=h) for h in ("1", "2", "3", "4", "1-4")]
    if experiment == "bc-encoder":
        # what drives vanilla's strength: our SARL-style relative inputs vs the official code's absolute ones
        return [s for enc in ("sarl", "absolute") for s in (Spec("vanilla", encoder=enc), soc(encoder=enc))]
    if experiment == "bc-schedule":
        # the learning-rate schedule (constant: the other studies' protocol; plateau: the official code's), on val
        return [s for sched in ("constant", "plateau", "cosine")
                for s in (Spec("vanilla", eval_phase="val", schedule=sched),
                          soc(eval_phase="val", schedule=sched))]
    if experiment == "bc-sweep":
        return [Spec("social", weight=w, temperature=t, eval_phase="val")
                for t in (0.1, 0.2) for w in (0.1, 0.5, 2.0)] + [Spec("vanilla", eval_phase="val")]
    raise ValueError(f"unknown experiment {experiment!r}")


def train_command(spec: Spec, data: Path, epochs: int, seed: int, out: Path,
                  eval_episodes: int = EPISODES) -> list[str]:
    """The train-bc command of one seed of ``spec``: ``--preset`` (if any) and every field whose value
    differs from what the preset (or train-bc's default) would set."""
    args = spec.bc_args(data, epochs, seed, out, eval_episodes)
    base = spec.preset_base()
    cmd = [sys.executable, "-m", "snce_nav.cli.main", "train-bc"]
    if spec.preset is not None:
        cmd += ["--preset", spec.preset]
    for f in fields(BCArgs):
        value = getattr(args, f.name)
        if value == base.get(f.name, f.default):
            continue
        name = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            cmd.append(name if value else "--no-" + name[2:])
        else:
            cmd += [name, str(value)]
    return cmd


def shared_trainings(specs: list[Spec], seeds: list[int], names: dict[tuple[Spec, int], str], data: Path,
                     epochs: int, eval_episodes: int = EPISODES) -> dict[tuple[Spec, int], tuple[Spec, int]]:
    """The runs that need no training of their own: (spec, seed) -> the (spec, seed) whose checkpoints they
    evaluate (``train-bc --evaluate-from``), for runs whose configurations differ only in what is evaluated
    after training (bc-ablation's ends on the validation cases beside their test runs; the protocol step,
    which evaluates 10 checkpoints where official evaluates 11). Of each group of such runs the one on the
    test cases trains, else the first; the trainings are the same, so the checkpoints are too."""
    groups: dict[str, list[tuple[Spec, int]]] = {}
    for s in seeds:
        for spec in specs:
            config = spec.bc_args(data, epochs, s, Path("."), eval_episodes).training_config()
            groups.setdefault(json.dumps(config, sort_keys=True), []).append((spec, s))
    shared = {}
    for members in groups.values():
        source = next((m for m in members if m[0].eval_phase == "test"), members[0])
        shared.update({m: source for m in members if names[m] != names[source]})
    return shared


def run_all(jobs: list[tuple[str, list[str], Path]], parallel: int, ray: str | None = None,
            on_done: Callable[[Job], None] | None = None, after: dict[str, Path] | None = None) -> None:
    """Run the commands whose run.json is missing: ``parallel`` at a time here, or as Ray tasks at the
    address ``ray`` (``snce_nav.jobs.runner``); each (name, command, run directory) logs to its train.log. A job
    named in ``after`` starts once the run in that directory has finished."""
    run_jobs([Job(name, cmd, out, after=(after or {}).get(name)) for name, cmd, out in jobs], parallel, ray,
             on_done)


def pooled(runs: list[dict]) -> dict:
    """mean ± std over the evaluated checkpoints of all seeds (``protocol.pool``), and the per-seed means."""
    out = {"seeds": len(runs), **pool([r["evaluation"] for r in runs])}
    for key in METRICS:
        out[f"{key}_per_seed"] = [r["evaluation"][f"{key}_mean"] for r in runs]
    out["seconds_per_epoch_per_10k_samples"] = statistics.fmean(r["seconds_per_epoch_per_10k_samples"] for r in runs)
    out["samples"] = runs[0]["samples"]
    out["episodes"] = runs[0].get("episodes")
    out["cases"] = runs[0]["evaluation"].get("episodes", EPISODES)
    out["train_minutes"] = statistics.fmean(r["seconds_per_epoch"] * r["epochs"] for r in runs) / 60
    return out


def fmt_std(r: dict, key: str, scale: float = 1.0, digits: int = 3) -> str:
    """The protocol's mean ± std over checkpoints."""
    if r[key] is None:
        return "-"
    return f"{r[key] * scale:.{digits}f} ± {r[key + '_std'] * scale:.{digits}f}"


def fmt(r: dict, key: str, scale: float = 1.0, digits: int = 3) -> str:
    """mean [lo, hi] where the row has a bootstrap interval of ``key``, else the protocol's mean ± std."""
    if f"{key}_ci" in r:
        return _interval_text(r[f"{key}_ci"], scale, digits)
    return fmt_std(r, key, scale, digits)


def describe(spec: Spec) -> str:
    if spec.preset is not None:
        # an ablation row: official and the steps of DEPARTURES up to the one named, in order
        step = ("" if spec.steps is None else f" + {DEPARTURES[0].name}" if spec.steps == 1
                else f" + {DEPARTURES[0].name} … {DEPARTURES[spec.steps - 1].name}")
        weights = ("" if spec.preset_weight is None
                   else f", λ {spec.preset_weight:g}, τ {spec.preset_temperature:g}")
        return f"{METHOD_LABEL[spec.method]} ({spec.preset}{step}{weights})"
    details = [] if spec.method == "vanilla" else [
        f"h {spec.horizon}", f"λ {spec.weight:g}", f"τ {spec.temperature:g}"]
    if spec.encoder != "sarl":
        details.append(f"{spec.encoder} encoder")
    if spec.schedule != "constant":
        details.append(f"{spec.schedule} LR")
    return METHOD_LABEL[spec.method] + (f" ({', '.join(details)})" if details else "")


def protocol_table(experiment: str, rows: list[tuple[Spec, dict]]) -> list[str]:
    """The table of a report without intervals: the paper's protocol, mean ± std over checkpoints."""
    phase = rows[0][0].eval_phase
    r0 = rows[0][1]
    lines = [f"Each row: {r0['seeds']} training seed(s) x the last 10 checkpoints, each evaluated on the {EPISODES} "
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
    return lines


def checkpoints_per_seed(rows: list[tuple[Spec, dict]]) -> str:
    """How many checkpoints per seed the rows evaluate: "10", or "10 or 11" where their protocols differ."""
    return " or ".join(str(n) for n in sorted({r["checkpoints"] // r["seeds"] for _, r in rows}))


def interval_table(experiment: str, rows: list[tuple[Spec, dict]]) -> list[str]:
    """The table of a report whose rows have bootstrap intervals: mean [lo, hi] (95 %) of collision and
    reward, the paired difference of collision, the protocol's mean ± std over checkpoints beside them."""
    r0 = rows[0][1]
    stepwise = experiment in STEPWISE
    per_seed = checkpoints_per_seed(rows)
    checkpoints = f"{per_seed} checkpoints" + (" (the row's protocol)" if " or " in per_seed else "")
    lines = [f"Each row: {r0['seeds']} training seeds x {checkpoints} x {r0['cases']} cases (phase in the row). Figures: mean [95 % interval], a bootstrap over the "
             "seeds and the cases (`snce_nav/eval/stats.py`); Δ is the paired difference of collision to the row "
             "named (seeds and cases drawn together). The protocol's mean ± std over checkpoints is beside them. "
             "Collision in %."]
    if experiment == "bc-weights":
        lines[0] += " The last Δ is Social-NCE's difference to vanilla of the same preset."
    if experiment == "bc-ablation":
        lines[0] += (" A row \"official + A … B\" is the official configuration with every step of "
                     "`presets.DEPARTURES` from A to B applied, in order (a step that leaves a method's configuration "
                     "as it is makes no row of it); the last Δ is Social-NCE's difference to vanilla with the same "
                     "steps.")
    head = ["configuration", "what changed", "phase", "episodes / samples", "collision (%)", "Δ collision (points)",
            "reward", "collision ± std over checkpoints"]
    head += (["Δ collision vs vanilla, same steps (points)"] if experiment == "bc-ablation"
             else ["Δ collision vs vanilla (points)"] if stepwise else ["paper collision"])
    lines += ["", "| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    for spec, r in rows:
        changed = "-"
        if spec.steps is not None:
            step = DEPARTURES[spec.steps - 1]
            changed = f"+ {step.name}: {step.why}"
        elif spec.preset_weight is not None:
            official = preset_values("official", spec.method)
            whose = (" (the official code's)" if (spec.preset_weight, spec.preset_temperature)
                     == (official.get("weight"), official.get("temperature")) else "")
            changed = f"+ weights: λ {spec.preset_weight:g}, τ {spec.preset_temperature:g}{whose}"
        elif spec.preset == "ours" and experiment == "bc-ablation":
            changed = (f"+ {DEPARTURES[-1].name}: {DEPARTURES[-1].why} (= ours)" if spec.eval_phase == "val"
                       else f"every step (= ours), against official on {spec.eval_phase}")
        diff = r.get("collision_diff")
        delta = "-" if diff is None else f"{_interval_text(diff, 100, 2)} vs {diff['vs']}"
        if stepwise:
            gap = r.get("vs_vanilla_diff")
            last = "-" if gap is None else _interval_text(gap, 100, 2)
        else:
            last = f"{PAPER['table'][spec.method][2]:.2f}" if experiment == "bc-table" else "-"
        lines.append(f"| {describe(spec)} | {changed} | {spec.eval_phase} | {r.get('episodes', '-')} / "
                     f"{r['samples']} | {_interval_text(r['collision_ci'], 100, 2)} | {delta} | "
                     f"{_interval_text(r['reward_ci'], 1, 3)} | "
                     f"{fmt_std(r, 'collision', 100, 2)} | {last} |")
    return lines


def _interval_text(d: dict, scale: float, digits: int) -> str:
    return f"{d['mean'] * scale:.{digits}f} [{d['lo'] * scale:.{digits}f}, {d['hi'] * scale:.{digits}f}]"


def write_report(experiment: str, rows: list[tuple[Spec, dict]], command: str, out_dir: Path,
                 name: str | None = None) -> Path:
    """``<name>.md`` (default: the experiment's name) and its plot in ``out_dir``."""
    name = name or experiment
    out_dir.mkdir(parents=True, exist_ok=True)
    r0 = rows[0][1]
    lines = [f"# {name}", "",
             f"Generated by `{command}` on {time.strftime('%Y-%m-%d')}; every number below comes from the run "
             f"directories it lists in `{name}.json`" + (" (their results: `runs/<run>.json`)."
                                                           if "collision_ci" in r0 else "."), ""]
    lines += interval_table(experiment, rows) if "collision_ci" in r0 else protocol_table(experiment, rows)
    costs = [f"{describe(s)} {r['train_minutes']:.1f} min ({r['seconds_per_epoch_per_10k_samples']:.3f} s per epoch "
             "per 10k samples)" for s, r in rows]
    if experiment == "bc-ablation":  # one line a row, its phase named (the ends appear twice)
        lines += ["", "Training cost per run (a row that evaluates another run's checkpoints gives that run's):", "",
                  *(f"- {c}, {s.eval_phase}" for c, (s, _) in zip(costs, rows)), ""]
    else:
        lines += ["", "Training cost per run: " + "; ".join(costs), ""]
    lines += [f"![{name}]({plot(experiment, rows, out_dir, name).name})", ""]
    md = out_dir / f"{name}.md"
    md.write_text("\n".join(lines))
    return md


def collision_bounds(rows: list[tuple[Spec, dict]]) -> tuple[list[tuple[float, float, float]], str]:
    """Each row's collision % as (mean, low, high) and what the bounds are: the 95 % bootstrap interval
    where every row has one, else ± the std over checkpoints (results of older versions)."""
    if all("collision_ci" in r for _, r in rows):
        return [tuple(100 * r["collision_ci"][k] for k in ("mean", "lo", "hi")) for _, r in rows], "95 % interval"
    values = []
    for _, r in rows:
        m, sd = 100 * r["collision"], 100 * r["collision_std"]
        values.append((m, m - sd, m + sd))
    return values, "± std over checkpoints"


def plot(experiment: str, rows: list[tuple[Spec, dict]], out_dir: Path, name: str | None = None) -> Path:
    """The experiment's collision rates (%): curves over the number of demonstrations for bc-low-data
    (± std over checkpoints), one bar per configuration otherwise (its 95 % interval where the results
    have one); ``<name>.png``."""
    from snce_nav.eval.plot import plot_bars, plot_curves, plot_interval_rows

    path = out_dir / f"{name or experiment}.png"
    ylabel = f"collision rate (%), {rows[0][0].eval_phase}"
    if experiment == "bc-low-data":
        curves = {}
        for method in ("vanilla", "social"):
            pts = sorted((s.demos, r) for s, r in rows if s.method == method)
            curves[METHOD_LABEL[method]] = ([d for d, _ in pts], [100 * r["collision"] for _, r in pts],
                                            [100 * r["collision_std"] for _, r in pts])
        return plot_curves(curves, path, "demonstrations (episodes)", f"{ylabel}, ± std over checkpoints", experiment,
                           log_x=True, xticks=([1000, 2000, 5000, 10000], ["1k", "2k", "5k", "10k"]))

    values, spread = collision_bounds(rows)
    if experiment == "bc-ablation":  # 22 rows of long names: horizontal bars
        return plot_interval_rows(
            [f"{describe(s)}, {s.eval_phase}" for s, _ in rows], [v[0] for v in values], [v[1] for v in values],
            [v[2] for v in values], [f"{METHOD_LABEL[s.method]}, {s.eval_phase}" for s, _ in rows], path,
            f"collision rate (%), {spread}", experiment)

    def label(s: Spec) -> str:
        if s.preset is not None:
            step = s.preset if s.steps is None else f"+{s.steps} {DEPARTURES[s.steps - 1].name}"
            if s.preset_weight is not None:
                step += f"\nλ{s.preset_weight:g} τ{s.preset_temperature:g}"
            return f"{METHOD_LABEL[s.method]}\n{step}"
        if experiment == "bc-horizon":
            return s.horizon
        if experiment == "bc-table":
            return METHOD_LABEL[s.method]
        if experiment == "bc-encoder":
            return f"{METHOD_LABEL[s.method]}\n{s.encoder}"
        if experiment == "bc-schedule":
            return f"{METHOD_LABEL[s.method]}\n{s.schedule}"
        return "vanilla" if s.method == "vanilla" else f"λ{s.weight:g} τ{s.temperature:g}"
    return plot_bars([label(s) for s, _ in rows], [m for m, _, _ in values], [(m - lo, hi - m) for m, lo, hi in values],
                     path, f"{ylabel}, {spread}", experiment,
                     xlabel="Social-NCE horizon (steps)" if experiment == "bc-horizon" else "",
                     rotation=30 if experiment == "bc-sweep" else 0)


SHIP_NAMES = {"vanilla": "bc-vanilla", "random": "bc-random", "social": "bc-snce"}


def ship(rows: list[tuple[Spec, dict]], run_dirs: dict[Spec, Path], epochs: int, seed: int, command: str,
         data: Path, eval_episodes: int = EPISODES) -> None:
    """Copy each method's final checkpoint of training seed ``seed`` (its run directory in ``run_dirs``)
    into snce_nav/checkpoints with a model card. The rule is fixed in advance (last epoch, first seed):
    nothing is selected on the test cases. The card's test metrics are measured on the simulator
    settings of the demonstration bag."""
    import shutil

    from snce_nav.eval.metrics import summarize
    from snce_nav.eval.runner import run_episodes
    from snce_nav.learn.bc import bag_sim_config
    from snce_nav.policies.bc_policy import CHECKPOINT_DIR, ImitationPolicy, load_imitation_network
    from snce_nav.sim.config import phase_seeds

    meta = json.loads((data / "snce_nav_meta.json").read_text())
    config = bag_sim_config(data)
    if config is None:
        raise ValueError(f"{data}: the bag's metadata records no sim_config; the cards' test metrics need it")
    for spec, pooled_row in rows:
        name = SHIP_NAMES[spec.method]
        run_dir = run_dirs[spec]
        run = read_result(run_dir / "run.json")
        src = run_dir / run["checkpoints"][-1]
        dst = CHECKPOINT_DIR / f"{name}.pt"
        shutil.copyfile(src, dst)
        test = summarize(run_episodes(ImitationPolicy(load_imitation_network(dst), name=name), config,
                                      phase_seeds("test", 500)))
        card = {
            "name": name,
            "description": f"{describe(spec)} imitation policy: SARL-style attention encoder + velocity head "
                           "(snce_nav/policies/bc_policy.py), trained by behavioral cloning on SARL demonstrations",
            "checkpoint": f"{name}.pt",
            "command": "snce-nav train-bc " + " ".join(train_command(spec, Path("DATA"), epochs, seed, Path("OUT"),
                                                                 eval_episodes)[4:]),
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


# ---------------------------------------------------------------------------------------- the results index
INDEX = "README.md"  # in the results directory: one row per report below it


def _run_stem(run: str) -> tuple[str, str]:
    """("social_d5000_..._test", "0") from a run directory "runs/reproduce/social_d5000_..._test_s0"."""
    m = re.fullmatch(r"(.*)_s(\d+)", Path(run).name)
    return (m.group(1), m.group(2)) if m else (Path(run).name, "")


def index_markdown(root: Path, shown_as: str | None = None) -> str:
    """The results index of ``root``: one row per report JSON in it or below it, in path order.

    Reports of ``snce-nav reproduce`` (``{"command", "rows"}``) and windows of ``snce-nav eval-checkpoints
    --json`` (``{"epochs", "runs", "pooled"}``); other JSON is not listed. ``shown_as`` is how ``root``
    is written in the commands (default: as given).
    """
    shown = root.as_posix() if shown_as is None else shown_as
    reports, windows = [], []
    for path in sorted(root.rglob("*.json"), key=lambda q: q.relative_to(root).as_posix()):
        data = json.loads(path.read_text())
        rel = path.relative_to(root).as_posix()
        if isinstance(data, dict) and {"command", "rows"} <= set(data):
            reports.append((rel, data))
        elif isinstance(data, dict) and {"epochs", "runs", "pooled"} <= set(data):
            windows.append((rel, data))

    def link(rel: str) -> str:
        page = rel[:-len(".json")] + ".md"
        return f"[{rel[:-len('.json')]}]({page if (root / page).is_file() else rel})"

    lines = ["# Results", "",
             "Generated by `snce-nav reproduce report` (and at the end of every `snce-nav reproduce` experiment) "
             "from the report JSON in this directory and below it: do not edit it by hand.", "",
             "Every figure is the paper's protocol: each checkpoint evaluated on the cases, mean ± std over the "
             "checkpoints of all the runs (training seeds) of a configuration together "
             "(`snce_nav/eval/protocol.py`); reports whose runs keep each case's outcome show mean [95 % interval] "
             "instead, a bootstrap over the seeds and the cases (`snce_nav/eval/stats.py`). Collision in %. A row's configurations are in the order of its "
             "figures, separated by \" / \"; the report's page has samples, navigation time, success, the "
             "figures per seed, the training cost and the plot.", "",
             "## Experiments (`snce-nav reproduce`)", "",
             "| report | evaluations | configurations | collision (%) | reward | command |",
             "| --- | --- | --- | --- | --- | --- |"]
    for rel, data in reports:
        rows = [(Spec(**row["spec"]), row) for row in data["rows"]]
        vary_demos = len({spec.demos for spec, _ in rows}) > 1
        first = rows[0][1]
        per_seed = checkpoints_per_seed(rows)
        phases = " or ".join(dict.fromkeys(spec.eval_phase for spec, _ in rows))
        cases = (f"{first['seeds']} seed{'s' if first['seeds'] != 1 else ''} × "
                 f"{per_seed} checkpoint{'s' if per_seed != '1' else ''} × {EPISODES} {phases} cases")
        names = " / ".join(describe(spec) + (f", {spec.demos} demos" if vary_demos else "") for spec, _ in rows)
        collision = " / ".join(fmt(r, "collision", 100, 2) for _, r in rows)
        reward = " / ".join(fmt(r, "reward") for _, r in rows)
        lines.append(f"| {link(rel)} | {cases} | {names} | {collision} | {reward} | `{data['command']}` |")
    if windows:
        lines += ["", "## Windows of epochs (`snce-nav eval-checkpoints`)", "",
                  "| report | evaluations | runs | collision (%) | reward | command |",
                  "| --- | --- | --- | --- | --- | --- |"]
    for rel, data in windows:
        first, last = data["epochs"]
        stems = [_run_stem(r["run"]) for r in data["runs"]]
        if len({stem for stem, _ in stems}) == 1 and all(seed for _, seed in stems):
            runs = f"{stems[0][0]}, seeds {', '.join(seed for _, seed in stems)}"
        else:
            runs = ", ".join(Path(r["run"]).name for r in data["runs"])
        p = data["pooled"]
        cases = (f"{len(data['runs'])} runs, {p['checkpoints']} checkpoints of epochs {first}–{last} × "
                 f"{data['episodes']} {data['phase']} cases")
        command = " ".join(["snce-nav eval-checkpoints", *(r["run"] for r in data["runs"]), "--epochs",
                            str(first), str(last)]
                           + (["--episodes", str(data["episodes"])] if data["episodes"] != EPISODES else [])
                           + (["--phase", data["phase"]] if data["phase"] != PHASE else [])
                           + ["--json", f"{shown}/{rel}"])
        lines.append(f"| {link(rel)} | {cases} | {runs} | {fmt(p, 'collision', 100, 2)} | {fmt(p, 'reward')} | "
                     f"`{command}` |")
    return "\n".join(lines) + "\n"


def write_index(root: Path, shown_as: str | None = None) -> Path:
    """(Re)write ``root/README.md`` from the report JSON in and below ``root``."""
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no results directory (--index)")
    path = root / INDEX
    path.write_text(index_markdown(root, shown_as))
    return path


# ---------------------------------------------------------------------------------------- command line
EXPERIMENTS = ("bc-table", "bc-low-data", "bc-horizon", "bc-sweep", "bc-encoder", "bc-schedule", "bc-ablation",
               "bc-weights", "covariate-shift")


@dataclass
class ReproduceArgs:
    """The options of ``snce-nav reproduce`` (besides the experiment)."""

    data: str = flag("data/demos/sarl_train_10k", "demonstration bag (collected if missing)")
    runs: str = flag("runs/reproduce", "where the train-bc runs go")
    results: str = flag("docs/results", "where the report goes")
    index: str = flag("docs/results", "the results directory whose README.md indexes every report in and below "
                                      "it; rewritten after an experiment whose --results lies in it")
    epochs: int = flag(200, "train-bc --epochs; the last 10 checkpoints, every epochs/40, are evaluated")
    seeds: list[int] = flag(default_factory=lambda: [0, 1, 2, 3, 4], help="training seeds of every configuration")
    weight: float = flag(BCArgs.weight, "Social-NCE lambda (and random's)")
    temperature: float = flag(BCArgs.temperature, "tau")
    methods: list[str] | None = flag(None, "only the configurations of these methods (default: all of the "
                                           "experiment's)", nargs="+", choices=["vanilla", "random", "social"])
    demos: int | None = flag(None, "demonstrations for every configuration (default: the experiment's own, 5000; "
                                   "with the presets: theirs)", type=int)
    lr_schedule: str | None = flag(None, "train-bc --lr-schedule for every configuration (default: constant, as in "
                                         "the other studies)", choices=list(SCHEDULES))
    encoder: str | None = flag(None, "train-bc --encoder for every configuration (default: sarl, ours; absolute: "
                                     "the official code's inputs)", choices=list(ENCODERS))
    preset: str | None = flag(None, "bc-table in a preset's configuration (snce_nav/learn/presets.py): official "
                                    "or ours",
                              choices=list(PRESETS))
    eval_episodes: int = flag(EPISODES, "cases per evaluated checkpoint (the protocol's 500; fewer for quick checks)")
    report_only: bool = flag(False, "recompute the report from the run results under <results>/runs/ only "
                                    "(nothing is trained or evaluated)")
    reuse_results: bool = flag(False, "take a run that has no run directory but a result under <results>/runs/ "
                                      "(committed by an earlier sweep) as done, and train the others: a long sweep "
                                      "goes on across machines; a kept run whose checkpoints another run needs "
                                      "trains again")
    jobs: int = flag(2, "train-bc processes at a time (one torch thread each)")
    rl_episodes: int = flag(5000, "rl-online: training episodes of every run (snce_nav/rl/study.py)")
    rl_variants: list[str] | None = flag(None, "rl-online: only these train-rainbow --snce variants (default: all)",
                                         nargs="+", choices=["none", "random", "social"])
    rl_sim_config: str | None = flag(None, "rl-online: train-rainbow --sim-config of every run (quick checks)")
    rl_explore_episodes: int = flag(5000, "rl-offline: free-exploration episodes of each checkpoint of the dataset")
    rl_updates: int = flag(20000, "rl-offline: updates of every offline run")
    ship: bool = flag(False, "bc-table (also with --preset ours): copy each method's final checkpoint of the first "
                             "seed to snce_nav/checkpoints with a model card")


def _inside(path: Path, root: Path) -> bool:
    return path.resolve().is_relative_to(root.resolve())


def _check_options(ns: argparse.Namespace, specs: list[Spec]) -> list[Spec]:
    """The options that change every spec of a legacy experiment, refused where they cannot apply."""
    changes = {"lr_schedule": ns.lr_schedule, "encoder": ns.encoder}
    if ns.preset is not None or ns.experiment in STEPWISE:
        given = [k for k, v in changes.items() if v is not None]
        given += [k for k in ("weight", "temperature") if getattr(ns, k) != getattr(BCArgs, k)]
        if given:
            flag_name = "--" + given[0].replace("_", "-")
            raise ValueError(f"{flag_name} does not go with the presets (they set it; snce_nav/learn/presets.py)")
        # fewer demonstrations than the presets' (a quick check): every run's name and hash say so
        return specs if ns.demos is None else [replace(s, preset_demos=ns.demos) for s in specs]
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
    return specs


def _collect_if_missing(data: Path) -> None:
    if not (data / "snce_nav_meta.json").is_file():
        print(f"no demonstration bag at {data}: collecting it (10,000 SARL episodes, noise 0.2)", flush=True)
        from snce_nav.jobs.collect import collect
        from snce_nav.sim.config import SimConfig
        print(json.dumps(collect(policy_name="sarl", config=SimConfig(), episodes=10_000, out_dir=data,
                                 phase="train", noise=0.2), indent=2), flush=True)


def check_run(out: Path, args: BCArgs) -> None:
    """A finished run directory must hold ``args``' configuration (its config.json), else it is refused."""
    path = out / CONFIG_FILE
    if not path.is_file():
        raise RunDirError(f"{out}: a finished run without {CONFIG_FILE}; its configuration is unknown, so it is "
                          "neither reused nor overwritten (move it away)")
    there = read_config(path)
    if there != args.config():
        raise RunDirError(f"{out}: holds a run of another configuration than its name says "
                          f"({first_difference(there, args.config())} here); it is neither reused nor overwritten "
                          "(move it away)")


def kept_results(names: dict[tuple[Spec, int], str], args: dict[tuple[Spec, int], BCArgs], runs_dir: Path,
                 results: Path) -> dict[tuple[Spec, int], dict]:
    """``--reuse-results``: the runs without a run directory whose result is already under ``<results>/runs/``
    (committed, say), each checked to hold its configuration; they are not trained again."""
    kept = {}
    for key, n in names.items():
        path = results / "runs" / f"{n}.json"
        if (runs_dir / n / "run.json").is_file() or not path.is_file():
            continue
        result = read_result(path)
        saved = {k: v for k, v in result.get("args", {}).items() if k in BCArgs.__dataclass_fields__}
        try:
            config = BCArgs(**saved).config()
        except TypeError as exc:
            raise RunDirError(f"{path}: not a train-bc run result ({exc})") from None
        # the bag's path as written there (relative to its checkout) and here (as given)
        theirs, mine = ({**c, "data": str(Path(c.get("data", "")).resolve())} for c in (config, args[key].config()))
        if theirs != mine:
            raise RunDirError(f"{path}: holds a run of another configuration than its name says "
                              f"({first_difference(theirs, mine)} here); it is neither reused nor overwritten "
                              "(move it away)")
        kept[key] = result
    if kept:
        print(f"{len(kept)} of {len(names)} runs taken from their results under {results / 'runs'} "
              "(--reuse-results)", flush=True)
    return kept


def evaluates_alike(run: dict, kept: dict) -> bool:
    """Whether two results of one configuration have the same evaluation, case for case."""
    return run.get("cases") == kept.get("cases") and run["evaluation"] == kept["evaluation"]


def same_evaluation(run: dict, kept: dict) -> str:
    """Whether a run trained again evaluates as its kept result did, in words."""
    if evaluates_alike(run, kept):
        return "the same evaluation, case for case, as its kept result"
    a, b = run["evaluation"]["collision_mean"], kept["evaluation"]["collision_mean"]
    here, there = run.get("machine"), kept.get("machine")
    if here and there:
        where = "".join(f"; {k} {here.get(k)!r} here, {there.get(k)!r} then" for k in sorted({*here, *there})
                        if here.get(k) != there.get(k))
    else:
        where = "; the kept result does not record its machine" if here else ""
    return (f"NOT the evaluation of its kept result (collision {a:.4f} against {b:.4f}{where}); the report keeps "
            "the kept result")


def read_result(path: Path) -> dict:
    """A run's result JSON (run.json or its copy under ``<results>/runs/``), naming the file if it is damaged."""
    try:
        return json.loads(path.read_text())
    except ValueError as exc:
        raise RunDirError(f"{path}: not a readable run result ({exc})") from None


def portable(value, root: Path | None = None):
    """``value`` with every absolute path string under ``root`` (the working directory) made relative to it, so
    that a committed result names ``runs/...`` and not one machine's checkout."""
    prefix = str((root or Path.cwd()).resolve()) + os.sep

    def relative(v):
        if isinstance(v, dict):
            return {k: relative(x) for k, x in v.items()}
        if isinstance(v, list):
            return [relative(x) for x in v]
        if isinstance(v, str) and v.startswith(prefix):
            return v[len(prefix):]
        return v

    return relative(value)


def save_run_result(run: dict, path: Path, name: str | None = None) -> dict:
    """Copy a run's run.json to the results (``<results>/runs/``) and return the result the report uses.

    A result already there is never replaced: another configuration's is refused; this configuration's (a
    committed result, say, of a run trained again here) is kept and returned, and where the run trained here
    evaluates differently that is said, so that the report equals ``--report-only`` over the saved results."""
    run = portable(run)
    if path.is_file():
        old = read_result(path)
        same = lambda args: {k: v for k, v in args.items() if k not in OUTPUT_FIELDS}  # noqa: E731
        if same(portable(old)["args"]) != same(run["args"]):
            raise RunDirError(f"{path}: holds the result of another configuration; it is not overwritten")
        if not evaluates_alike(run, old):
            print(f"  {name or path.stem}: the run directory's result is {same_evaluation(run, old)}", flush=True)
        return old
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(run) + "\n")
    return run


def with_intervals(rows: list[tuple[Spec, dict]], runs: dict[Spec, list[dict]], experiment: str) -> None:
    """Add 95 % bootstrap intervals (collision, reward) to every row whose runs were evaluated case by case,
    and the paired difference to vanilla (bc-table) or to the row before of the same method (bc-ablation)."""
    from snce_nav.eval.stats import bootstrap_interval, case_values, paired_difference

    if not all(r.get("cases") for rs in runs.values() for r in rs):
        return  # runs of an older train-bc: the protocol's ± only
    before: dict[tuple[str, str], Spec] = {}
    collision = {spec: case_values(runs[spec], "collision") for spec, _ in rows}  # each read once, used up to 3x
    for spec, row in rows:
        row["collision_ci"] = bootstrap_interval(collision[spec]).to_dict()
        row["reward_ci"] = bootstrap_interval(case_values(runs[spec], "reward")).to_dict()
        if experiment in STEPWISE:
            other = before.get((spec.method, spec.eval_phase))
            before[(spec.method, spec.eval_phase)] = spec
        else:
            other = next((s for s, _ in rows if s.method == "vanilla" and s.eval_phase == spec.eval_phase), None)
        if other is not None and other != spec:
            diff = paired_difference(collision[spec], collision[other])
            row["collision_diff"] = {**diff.to_dict(), "vs": describe(other)}
        if experiment in STEPWISE and spec.method != "vanilla":
            # vanilla with the same steps: its last row at or before this one's step (the loss's steps make none)
            same = [s for s, _ in rows if s.method == "vanilla" and s.eval_phase == spec.eval_phase
                    and _step_count(s) <= _step_count(spec)]
            if same:
                vanilla = max(same, key=_step_count)
                gap = paired_difference(collision[spec], collision[vanilla])
                row["vs_vanilla_diff"] = {**gap.to_dict(), "vs": describe(vanilla)}


def _step_count(spec: Spec) -> int:
    """How many steps of DEPARTURES an ablation row has applied (official 0, ours all)."""
    if spec.steps is not None:
        return spec.steps
    return len(DEPARTURES) if spec.preset == "ours" else 0


def shared_config(runs: list[dict]) -> dict:
    """The training configuration that a row's runs share: their ``args`` without the seed and without where and
    how each was run (a preset row's ``spec`` keeps the Spec's defaults for the fields the preset sets)."""
    drop = {"seed", "threads", *OUTPUT_FIELDS}
    configs = [{k: v for k, v in r["args"].items() if k not in drop} for r in runs]
    differ = sorted(k for c in configs[1:] for k in c if c[k] != configs[0].get(k))
    if differ:
        raise RunDirError(f"the runs {', '.join(r['args'].get('out', '?') for r in runs)} of one row differ in "
                          f"{differ[0]}")
    return configs[0]


def reproduce(ns: argparse.Namespace) -> int:
    index = Path(ns.index)
    if ns.reuse_results and not ns.experiment.startswith("bc-"):
        raise ValueError(f"--reuse-results goes with the bc-* experiments, not with {ns.experiment}")
    if ns.experiment == "report":
        print(f"wrote {write_index(index, ns.index)}")
        return 0
    if ns.experiment == "rl-online":
        from snce_nav.rl.study import reproduce_rl_online

        return reproduce_rl_online(ns)
    if ns.experiment == "rl-offline":
        from snce_nav.rl.study import reproduce_rl_offline

        return reproduce_rl_offline(ns)
    if ns.experiment == "covariate-shift":
        from snce_nav.learn.covariate_shift import covariate_shift

        print(f"wrote {covariate_shift(Path(ns.results), report_only=ns.report_only, runs=Path(ns.runs))}")
        if _inside(Path(ns.results), index):
            print(f"wrote {write_index(index, ns.index)}", flush=True)
        return 0
    if ns.ship and ns.reuse_results:
        raise ValueError("--ship needs the first seed's checkpoints, which a run kept by --reuse-results does not "
                         "have; ship without --reuse-results")
    if ns.ship and (ns.experiment != "bc-table" or ns.preset == "official" or ns.report_only):
        raise ValueError("--ship goes with bc-table, without --preset or with --preset ours, and not with "
                         "--report-only (it ships bc-vanilla, bc-random and bc-snce from the runs' checkpoints)")
    specs = experiment_specs(ns.experiment, ns.weight, ns.temperature, ns.preset)
    if ns.methods:
        specs = [s for s in specs if s.method in ns.methods]
        if not specs:
            raise ValueError(f"--methods {' '.join(ns.methods)} leaves no configuration of {ns.experiment}")
    specs = _check_options(ns, specs)
    data, seeds, runs_dir, results = Path(ns.data), ns.seeds, Path(ns.runs), Path(ns.results)
    report = ns.experiment + (f"-{ns.preset}" if ns.preset is not None else "")
    names = {(spec, s): spec.run_name(data, ns.epochs, s, ns.eval_episodes) for spec in specs for s in seeds}
    if ns.report_only:  # every number from the committed run results, nothing trained or evaluated
        missing = [n for n in names.values() if not (results / "runs" / f"{n}.json").is_file()]
        if missing:
            raise FileNotFoundError(f"{results / 'runs' / (missing[0] + '.json')}: no result of this run "
                                    f"({len(missing)} of {len(names)} missing); run the experiment without "
                                    "--report-only")
        runs = {spec: [read_result(results / "runs" / f"{names[spec, s]}.json") for s in seeds] for spec in specs}
    else:
        _collect_if_missing(data)
        shared = shared_trainings(specs, seeds, names, data, ns.epochs, ns.eval_episodes)
        args = {(spec, s): spec.bc_args(data, ns.epochs, s, runs_dir / n, ns.eval_episodes)
                for (spec, s), n in names.items()}
        for key, n in names.items():  # a reused run must be this configuration
            if (runs_dir / n / "run.json").is_file():
                check_run(runs_dir / n, args[key])
        kept = kept_results(names, args, runs_dir, results) if ns.reuse_results else {}
        # a kept run trains again only where a run without a result evaluates its checkpoints
        needed = {shared[key] for key in shared if key not in kept}

        def job(key: tuple[Spec, int]) -> tuple[str, list[str], Path]:
            spec, s = key
            out = runs_dir / names[key]
            extra = ("--evaluate-from", str(runs_dir / names[shared[key]])) if key in shared else ()
            return names[key], [*train_command(spec, data, ns.epochs, s, out, ns.eval_episodes), *extra], out

        # seed by seed (a sweep cut short has whole seeds of every row; a killed run resumes), in each seed first
        # the runs whose checkpoints others evaluate, then those evaluations (they start once their run is done;
        # they train nothing), then the rest; every result goes to <results>/runs/ as soon as its run is done
        order = []
        for s in seeds:
            keys = [(spec, s) for spec in specs if (spec, s) not in kept or (spec, s) in needed]
            order += ([k for k in keys if k in needed] + [k for k in keys if k in shared]
                      + [k for k in keys if k not in needed and k not in shared])
        by_name = {n: key for key, n in names.items()}

        def saved(j: Job) -> None:  # a kept result stays as it is; its run trained again is compared with it
            run = read_result(j.out / "run.json")
            if by_name[j.name] in kept:
                print(f"  {j.name}: trained again, {same_evaluation(run, kept[by_name[j.name]])}", flush=True)
            else:
                kept[by_name[j.name]] = save_run_result(run, results / "runs" / f"{j.name}.json", j.name)

        run_all([job(k) for k in order], ns.jobs, ns.ray, on_done=saved,
                after={names[k]: runs_dir / names[shared[k]] for k in order if k in shared})
        runs = {spec: [kept.get((spec, s)) or save_run_result(read_result(runs_dir / names[spec, s] / "run.json"),
                                                                results / "runs" / f"{names[spec, s]}.json",
                                                                names[spec, s])
                       for s in seeds] for spec in specs}
    rows = [(spec, pooled(runs[spec])) for spec in specs]
    with_intervals(rows, runs, ns.experiment)
    legacy = ns.preset is None and ns.experiment not in STEPWISE
    command = (f"snce-nav reproduce {ns.experiment} --epochs {ns.epochs} --seeds {' '.join(map(str, seeds))}"
               + (f" --preset {ns.preset}" if ns.preset is not None else "")
               + ("" if ns.experiment == "bc-sweep" or not legacy
                  else f" --weight {ns.weight:g} --temperature {ns.temperature:g}")
               + (f" --methods {' '.join(ns.methods)}" if ns.methods else "")
               + (f" --demos {ns.demos}" if ns.demos is not None else "")
               + (f" --lr-schedule {ns.lr_schedule}" if ns.lr_schedule is not None else "")
               + (f" --encoder {ns.encoder}" if ns.encoder is not None else "")
               + (f" --eval-episodes {ns.eval_episodes}" if ns.eval_episodes != EPISODES else "")
               + (f" --results {ns.results}" if ns.results != "docs/results" else ""))
    md = write_report(ns.experiment, rows, command, results, name=report)
    (results / f"{report}.json").write_text(json.dumps(
        {"command": command, "data": str(data),
         "rows": [{"spec": spec.to_dict(), "config": shared_config(runs[spec]), "runs": [names[spec, s] for s in seeds],
                   **r} for spec, r in rows]},
        indent=2) + "\n")
    print(md.read_text())
    if _inside(results, index):
        print(f"wrote {write_index(index, ns.index)}", flush=True)
    if ns.ship:
        ship(rows, {spec: runs_dir / names[spec, seeds[0]] for spec in specs}, ns.epochs, seeds[0], command, data,
             ns.eval_episodes)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("reproduce", help="regenerate the paper's imitation experiments (docs/results)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", choices=[*EXPERIMENTS, "rl-online", "rl-offline", "report"],
                   help="an experiment, or report: only rewrite the index (--index) from its report JSON")
    add_flags(p, ReproduceArgs)
    add_ray_argument(p, "the train-bc / train-rainbow / collect runs")
    p.set_defaults(func=reproduce)


__all__ = ["ReproduceArgs", "Spec", "experiment_specs", "index_markdown", "pooled", "register", "reproduce",
           "write_index"]
