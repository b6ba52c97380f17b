"""The reports of ``bc-second-expert`` and ``bc-paper-data`` (``studies/bc_causes.py``): ``<experiment>.md`` and
``.json`` from the run results alone, so that ``--report-only`` draws them again byte for byte.

Every row: mean [95 % bootstrap interval over seeds and cases] (``snce_nav.eval.stats``). Each row of the
experiment is set against the same method and phase on the standard bag, paired (the same training seed, which
sets the initial weights and batch order, and the same cases). The rule, fixed before the runs: Social-NCE's
move counts as more than the seed spread when |Δ| exceeds the SD over seeds of the per-seed collision rates
(the root mean square of the two rows' SDs); the cause is named only when the paired interval excludes 0 too,
else "in the means, not significant".
"""
from __future__ import annotations

import json
import statistics
import time
from pathlib import Path
from typing import Any

from snce_nav.eval.stats import bootstrap_interval, case_values, paired_difference
from snce_nav.studies.bc_report import PAPER, interval_text, report_date
from snce_nav.studies.results import pooled, shared_config
from snce_nav.studies.specs import describe

QUESTION = {
    "bc-second-expert": ("Do the demonstrations matter? The official preset on the demonstrations of a second SARL "
                         "expert (another train-sarl seed, every other setting the shipped expert's), collected as "
                         "the standard bag was.", "the demonstrations matter"),
    "bc-paper-data": ("Does the paper's stated data size matter? The official preset on 5,000 demonstrations with "
                      "no hold-out and every sample (the official scripts: the first 35 % of the samples of 10,000, "
                      "about 3,428 successful episodes).", "the data size matters"),
}


def seed_sd(r: dict) -> float | None:
    values = r["collision_per_seed"]
    return statistics.stdev(values) if len(values) > 1 else None


def judge(delta: dict, spread: float | None) -> str:
    """Δ against the seed spread and its interval, in words."""
    if spread is None:
        return "one seed: no seed spread to compare with"
    beyond = abs(delta["mean"]) > spread
    excludes = delta["lo"] > 0 or delta["hi"] < 0
    if beyond and excludes:
        return "more than the seed spread, interval excludes 0"
    if beyond:
        return "more than the seed spread in the means, not significant"
    return "within the seed spread"


def analyse(experiment: str, conds: list, seeds: list[int], names: dict, runs: dict) -> dict[str, Any]:
    """Rows (pooled, intervals), each row of the experiment against the standard bag, Social-NCE - vanilla per
    condition and phase, and the conclusion."""
    rows, values = [], {}
    for c in conds:
        for spec in c.specs:
            rs = [runs[spec, s] for s in seeds]
            collision = case_values(rs, "collision")
            values[spec] = collision
            r = {"condition": c.key, "spec": spec.to_dict(), "config": shared_config(rs),
                 "runs": [names[spec, s] for s in seeds], **pooled(rs)}
            r["collision_ci"] = bootstrap_interval(collision).to_dict()
            r["reward_ci"] = bootstrap_interval(case_values(rs, "reward")).to_dict()
            r["collision_seed_sd"] = seed_sd(r)
            rows.append((c, spec, r))
    standard, other = conds
    by = {(c.key, spec.method, spec.eval_phase): (spec, r) for c, spec, r in rows}
    moves, gaps = [], []
    for spec in other.specs:
        base, b = by[standard.key, spec.method, spec.eval_phase]
        r = by[other.key, spec.method, spec.eval_phase][1]
        diff = paired_difference(values[spec], values[base]).to_dict()
        sds = [x for x in (b["collision_seed_sd"], r["collision_seed_sd"]) if x is not None]
        spread = (sum(x * x for x in sds) / len(sds)) ** 0.5 if len(sds) == 2 else None
        moves.append({"method": spec.method, "phase": spec.eval_phase, "collision_diff": diff, "seed_spread": spread,
                      "verdict": judge(diff, spread)})
    for c in conds:
        for phase in dict.fromkeys(s.eval_phase for s in c.specs):
            if (c.key, "social", phase) in by and (c.key, "vanilla", phase) in by:
                soc, van = by[c.key, "social", phase][0], by[c.key, "vanilla", phase][0]
                gaps.append({"condition": c.key, "phase": phase,
                             "collision_diff": paired_difference(values[soc], values[van]).to_dict()})
    social = next((m for m in moves if m["method"] == "social" and m["phase"] == "val"), None)
    cause = QUESTION[experiment][1]
    if social is None:
        conclusion = "no Social-NCE rows on validation: no conclusion"
    elif social["seed_spread"] is None:
        conclusion = "one seed: no seed spread, no conclusion"
    elif social["verdict"].endswith("interval excludes 0"):
        conclusion = f"{cause}: Social-NCE moves {100 * social['collision_diff']['mean']:+.2f} points on validation"
    elif social["verdict"].startswith("more than"):
        conclusion = (f"{cause}? in the means, not significant: Social-NCE moves "
                      f"{100 * social['collision_diff']['mean']:+.2f} points, its interval includes 0")
    else:
        conclusion = (f"not shown that {cause}: Social-NCE moves {100 * social['collision_diff']['mean']:+.2f} "
                      "points on validation, within the seed spread")
    return {"rows": rows, "moves": moves, "gaps": gaps, "conclusion": conclusion}


def _diff(d: dict) -> str:
    return f"{100 * d['mean']:+.2f} [{100 * d['lo']:+.2f}, {100 * d['hi']:+.2f}]"


def _expert_lines(provenance: dict) -> list[str]:
    """What the second expert is and how its bag was made, and the shipped expert beside it."""
    from snce_nav.policies.bc_policy import CHECKPOINT_DIR

    def test(card: dict) -> str:
        t = card.get("metrics", {}).get("test_oracle")
        return "no test evaluation" if t is None else (
            f"test ({card.get('config', {}).get('test_episodes', '?')} cases, oracle lookahead): success "
            f"{t['success_rate']:.3f}, collision {t['collision_rate']:.3f}")
    expert, bag = provenance["expert"], provenance["bag"]
    card = expert["card"]
    shipped = CHECKPOINT_DIR / "sarl.json"
    lines = ["## The second expert", "",
             f"- Trained by `{expert['train_command']}` ({card.get('wall_time_s', {}).get('training_s', 0) / 60:.0f} "
             f"min), checkpoint `{expert['checkpoint']}` (sha256 {expert['checkpoint_sha256'][:16]}…); its model "
             f"card's {test(card)}.",
             f"- Demonstrations: `{bag['collect_command']}`; the bag records checkpoint `{bag['meta']['checkpoint']}` "
             f"(sha256 {bag['checkpoint_sha256'][:16]}…), {bag['meta']['seeds']['count']} train cases from seed "
             f"{bag['meta']['seeds']['first']}, noise {bag['meta']['noise']:g} ({bag['meta']['noise_stream']})."]
    if shipped.is_file():
        lines.append(f"- The shipped expert (the standard bag's, seed 0, `snce_nav/checkpoints/sarl.json`): "
                     f"{test(json.loads(shipped.read_text()))}.")
    return lines + [""]


def shared_reports(results: Path, runs: list[str]) -> list[str]:
    """The other reports in ``results`` whose rows list any of ``runs`` (the standard bag's rows are theirs)."""
    out = []
    for path in sorted(results.glob("*.json")):
        if path.stem in QUESTION:
            continue
        try:
            data = json.loads(path.read_text())
        except ValueError:
            continue
        listed = {n for row in data.get("rows", []) if isinstance(row, dict) for n in row.get("runs", [])}
        if listed & set(runs):
            out.append(path.stem)
    return out


def runs_by_condition(conds: list, seeds: list[int], runs: dict) -> list[tuple[Any, list[dict]]]:
    return [(c, [runs[spec, s] for spec in c.specs for s in seeds]) for c in conds]


def machines(rs: list[dict]) -> str:
    """The machines that trained ``rs``, in words (older runs record none)."""
    seen = {}
    for r in rs:
        m = r.get("machine")
        text = "not recorded" if not m else f"{m.get('cpu')} {m.get('torch_cpu_capability')}, torch {m.get('torch')}"
        seen[text] = seen.get(text, 0) + 1
    return ", ".join(f"{k} ({n} run{'s' if n != 1 else ''})" for k, n in seen.items())


def write_causes_report(experiment: str, conds: list, seeds: list[int], names: dict, runs: dict, provenance: dict,
                        command: str, results: Path, keep_date: bool = False) -> Path:
    """``<results>/<experiment>.md`` and ``.json``; ``keep_date``: the date of the report there if it was made by
    the same command (``--report-only``)."""
    results.mkdir(parents=True, exist_ok=True)
    a = analyse(experiment, conds, seeds, names, runs)
    md = results / f"{experiment}.md"
    date = (keep_date and report_date(md, command)) or time.strftime("%Y-%m-%d")
    r0 = a["rows"][0][2]
    standard_runs = [n for c, _, r in a["rows"] if c.key == "standard" for n in r["runs"]]
    shared = shared_reports(results, standard_runs)
    lines = [f"# {experiment}", "",
             f"Generated by `{command}` on {date}; every number below comes from the runs listed in "
             f"`{experiment}.json` (their results: `runs/<run>.json`).", "",
             QUESTION[experiment][0], "",
             f"Each row: {r0['seeds']} training seed(s) × {r0['checkpoints'] // r0['seeds']} checkpoints × "
             f"{r0['cases']} cases (phase in the row), official preset. Figures: mean [95 % interval], a bootstrap "
             "over the seeds and the cases; Δ: paired difference to the same method and phase on the standard bag "
             "(same seed, same cases). Collision in %; the paper's figures are on the test cases.",
             "", "| demonstrations | configuration | phase | episodes / samples | collision (%) | collision per "
             "seed (%) | SD over seeds | Δ collision vs standard bag (points) | reward | paper collision |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    moves = {(m["method"], m["phase"]): m for m in a["moves"]}
    for c, spec, r in a["rows"]:
        m = moves.get((spec.method, spec.eval_phase)) if c.key != "standard" else None
        delta = "-" if m is None else f"{_diff(m['collision_diff'])}: {m['verdict']}"
        sd = "-" if r["collision_seed_sd"] is None else f"{100 * r['collision_seed_sd']:.2f}"
        paper = f"{PAPER['table'][spec.method][2]:.2f}" if spec.eval_phase == "test" else "-"
        lines.append(f"| {c.label} | {describe(spec)} | {spec.eval_phase} | {r.get('episodes', '-')} / {r['samples']} "
                     f"| {interval_text(r['collision_ci'], 100, 2)} | "
                     f"{', '.join(f'{100 * x:.2f}' for x in r['collision_per_seed'])} | {sd} | {delta} | "
                     f"{interval_text(r['reward_ci'], 1, 3)} | {paper} |")
    lines += ["", "Social-NCE − vanilla, paired (points):", ""]
    lines += [f"- {next(c.label for c in conds if c.key == g['condition'])}, {g['phase']}: {_diff(g['collision_diff'])}"
              for g in a["gaps"]] or ["- none (one method only)"]
    lines += ["", f"**Conclusion (validation, Social-NCE):** {a['conclusion']}.", "",
              "The standard bag's rows are the runs " + ", ".join(f"`{n}`" for n in standard_runs)
              + (f", which {', '.join(f'`{s}.json`' for s in shared)} list too (the same names, so the same "
                 "configuration hash)" if shared else "") + ".", "",
              "Machines (each run's `machine`; a retraining on another machine moves one seed's collision rate by "
              "up to about 1.3 points, docs/snce.md): "
              + "; ".join(f"{c.label}: {machines(rs)}" for c, rs in runs_by_condition(conds, seeds, runs)) + ".", ""]
    if provenance:
        lines += _expert_lines(provenance)
    lines += ["Training cost per run: " + "; ".join(
        f"{c.label}, {describe(s)}, {s.eval_phase}: {r['train_minutes']:.1f} min" for c, s, r in a["rows"]), ""]
    md.write_text("\n".join(lines))
    expert = {} if not provenance else {
        "train_command": provenance["expert"]["train_command"], "checkpoint": provenance["expert"]["checkpoint"],
        "checkpoint_sha256": provenance["expert"]["checkpoint_sha256"],
        "test": provenance["expert"]["card"].get("metrics", {}).get("test_oracle"),
        "collect_command": provenance["bag"]["collect_command"], "bag": provenance["bag"]["bag"],
        "bag_checkpoint": provenance["bag"]["meta"]["checkpoint"]}
    (results / f"{experiment}.json").write_text(json.dumps(
        {"command": command, "experiment": experiment, "seeds": list(seeds),
         "conditions": [{"key": c.key, "label": c.label, "data": str(c.data)} for c in conds],
         **({"expert": expert} if expert else {}),
         "rows": [r for _, _, r in a["rows"]], "moves": a["moves"], "gaps": a["gaps"], "conclusion": a["conclusion"],
         "standard_runs_listed_by": shared}, indent=2) + "\n")
    return md


__all__ = ["QUESTION", "analyse", "judge", "machines", "runs_by_condition", "seed_sd", "shared_reports", "write_causes_report"]
