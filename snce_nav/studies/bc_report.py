"""The imitation studies' reports: ``<experiment>.md`` (a table of the pooled rows, with bootstrap intervals
where the runs kept every case) and its plot, ``<experiment>.png``.
"""
from __future__ import annotations

import re
import time
from pathlib import Path

from snce_nav.eval.protocol import EPISODES
from snce_nav.learn.presets import DEPARTURES, preset_values
from snce_nav.studies.specs import METHOD_LABEL, STEPWISE, Spec, describe, step_count

PAPER = {  # Social-NCE paper (ICCV 2021), imitation learning on 5k demonstrations: reward, nav time, collision %
    "table": {"vanilla": (0.28, 10.31, 11.11), "random": (0.24, 10.32, 18.60), "social": (0.32, 10.33, 3.40)},
    "horizon_collision": {"1": 11.24, "2": 9.13, "3": 5.83, "4": 6.09, "1-4": 3.40},
}


def fmt_std(r: dict, key: str, scale: float = 1.0, digits: int = 3) -> str:
    """The protocol's mean ± std over checkpoints."""
    if r[key] is None:
        return "-"
    return f"{r[key] * scale:.{digits}f} ± {r[key + '_std'] * scale:.{digits}f}"


def fmt(r: dict, key: str, scale: float = 1.0, digits: int = 3) -> str:
    """mean [lo, hi] where the row has a bootstrap interval of ``key``, else the protocol's mean ± std."""
    if f"{key}_ci" in r:
        return interval_text(r[f"{key}_ci"], scale, digits)
    return fmt_std(r, key, scale, digits)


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
        delta = "-" if diff is None else f"{interval_text(diff, 100, 2)} vs {diff['vs']}"
        if stepwise:
            gap = r.get("vs_vanilla_diff")
            last = "-" if gap is None else interval_text(gap, 100, 2)
        else:
            last = f"{PAPER['table'][spec.method][2]:.2f}" if experiment == "bc-table" else "-"
        lines.append(f"| {describe(spec)} | {changed} | {spec.eval_phase} | {r.get('episodes', '-')} / "
                     f"{r['samples']} | {interval_text(r['collision_ci'], 100, 2)} | {delta} | "
                     f"{interval_text(r['reward_ci'], 1, 3)} | "
                     f"{fmt_std(r, 'collision', 100, 2)} | {last} |")
    return lines


def interval_text(d: dict, scale: float, digits: int) -> str:
    """An interval as "mean [lo, hi]", scaled."""
    return f"{d['mean'] * scale:.{digits}f} [{d['lo'] * scale:.{digits}f}, {d['hi'] * scale:.{digits}f}]"


def report_date(md: Path, command: str) -> str | None:
    """The date of the report at ``md`` if it was generated by ``command`` (None: no such report)."""
    head = md.read_text().splitlines()[2] if md.is_file() else ""
    match = re.match(r"Generated by `(.*)` on (\d{4}-\d{2}-\d{2});", head)
    return match.group(2) if match and match.group(1) == command else None


def write_report(experiment: str, rows: list[tuple[Spec, dict]], command: str, out_dir: Path,
                 name: str | None = None, keep_date: bool = False) -> Path:
    """``<name>.md`` (default: the experiment's name) and its plot in ``out_dir``. The report says the day it
    was made; ``keep_date`` (a report rebuilt from the same run results) keeps the day of the report there."""
    name = name or experiment
    out_dir.mkdir(parents=True, exist_ok=True)
    r0 = rows[0][1]
    date = (keep_date and report_date(out_dir / f"{name}.md", command)) or time.strftime("%Y-%m-%d")
    lines = [f"# {name}", "",
             f"Generated by `{command}` on {date}; every number below comes from the run "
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
                    and step_count(s) <= step_count(spec)]
            if same:
                vanilla = max(same, key=step_count)
                gap = paired_difference(collision[spec], collision[vanilla])
                row["vs_vanilla_diff"] = {**gap.to_dict(), "vs": describe(vanilla)}


__all__ = ["PAPER", "checkpoints_per_seed", "collision_bounds", "fmt", "fmt_std", "interval_table", "interval_text",
           "plot", "protocol_table", "with_intervals", "write_report"]
