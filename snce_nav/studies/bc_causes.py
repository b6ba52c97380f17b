"""``snce-nav reproduce bc-second-expert`` and ``bc-paper-data``: two experiments that separate the causes of the
imitation gap of the official configuration (Social-NCE collides more on this stack than in the paper, vanilla
as much), each on the validation cases, official vanilla and official Social-NCE, ``--seeds`` each (3: ``--seeds
0 1 2``), beside the same preset and seeds on the standard bag (``--data``):

- ``bc-second-expert``: are the demonstrations the cause? A second SARL expert (``snce-nav train-sarl --seed
  --expert-seed``, every other setting the shipped expert's), ``--expert-episodes`` demonstrations collected with
  it as the standard bag was (``snce-nav collect --policy sarl --checkpoint <it> --phase train --noise 0.2``),
  the official preset trained on them. If Social-NCE moves by more than the seed spread, they matter.
- ``bc-paper-data``: the paper's stated data size, 5,000 demonstrations with no hold-out (``train-bc --preset
  official --demos 5000 --holdout-fraction 0 --sample-fraction 1``), where the official scripts train on the
  first 35 % of the samples of 10,000 (about 3,428 successful episodes).

The chain resumes step by step, each step skipped when its output is complete: the expert
(``<runs>/bc-second-expert/<expert>/sarl.json``, its model card), its bag (``<bag>/metadata.yaml``), each
training (``<runs>/<run>/run.json``; a killed one resumes). Runs are named as every bc-* run (``Spec.run_name``:
key fields, the expert or the split, and the hash of the whole configuration), so the standard bag's rows are the
runs of ``bc-table --preset official`` / ``bc-ablation`` of the same seeds on validation: with
``--reuse-results`` their committed results under ``<results>/runs/`` are taken (their configuration checked).
``--test`` adds every row once on the test cases (each val run's checkpoints evaluated, ``train-bc
--evaluate-from``; nothing is chosen on them): only for the rows that a table reports. ``--report-only`` draws the
report from ``<results>/runs/`` alone (``bc_causes_report``).
"""
from __future__ import annotations

import hashlib
import sys
from dataclasses import dataclass, replace
from pathlib import Path

from snce_nav.jobs.sweep import Job, run_jobs
from snce_nav.learn.bc import RunDirError
from snce_nav.learn.bc_config import BCArgs
from snce_nav.studies.args import CAUSES, ReproduceArgs
from snce_nav.studies.bc import collect_if_missing
from snce_nav.studies.bc_causes_report import write_causes_report
from snce_nav.studies.index import show_report
from snce_nav.studies.results import (check_run, kept_results, read_result, result_saver, run_all,
                                      save_result, save_run_result)
from snce_nav.studies.specs import Spec, train_command

METHODS = ("vanilla", "social")
PAPER_DEMOS = 5000  # the paper: "5,000 demonstrations"; all of them trained on (no hold-out, every sample)
NOISE = 0.2  # the standard bag's action noise (docs/sarl.md)
DEFAULTS = ReproduceArgs.__dataclass_fields__


@dataclass(frozen=True)
class Condition:
    """One source of demonstrations and data split: its rows are official vanilla and Social-NCE on it."""

    key: str  # standard | second-expert | paper-data
    label: str
    data: Path
    specs: tuple[Spec, ...]


def expert_name(args: ReproduceArgs) -> str:
    return f"sarl-s{args.expert_seed}" + ("-quick" if args.expert_quick else "")


def expert_dir(args: ReproduceArgs) -> Path:
    return Path(args.runs) / "bc-second-expert" / expert_name(args)


def expert_bag(args: ReproduceArgs) -> Path:
    """The second expert's bag, beside the standard one: ``<expert>_train_<episodes>_n0.2``."""
    return Path(args.data).parent / f"{expert_name(args)}_train_{args.expert_episodes}_n{NOISE:g}"


def check_causes_options(experiment: str, args: ReproduceArgs) -> None:
    """The options that do not go with these experiments (they fix the preset and the methods), in one line."""
    if args.preset is not None:
        raise ValueError(f"--preset does not go with {experiment} (its rows are the official preset)")
    for name in ("lr_schedule", "encoder"):
        if getattr(args, name) is not None:
            raise ValueError(f"--{name.replace('_', '-')} does not go with {experiment} (the official preset sets it)")
    for name in ("weight", "temperature"):
        if getattr(args, name) != getattr(BCArgs, name):
            raise ValueError(f"--{name} does not go with {experiment} (the official preset sets it)")
    if args.ship:
        raise ValueError(f"--ship goes with bc-table, not with {experiment}")
    if args.methods and not set(args.methods) <= set(METHODS):
        raise ValueError(f"{experiment} trains official vanilla and Social-NCE; --methods takes vanilla and social")
    if experiment == "bc-second-expert" and args.expert_seed == 0:
        raise ValueError("--expert-seed 0 is the shipped expert's seed; the second expert needs another")
    if args.expert_episodes < 1:
        raise ValueError(f"--expert-episodes must be >= 1, got {args.expert_episodes}")


def conditions(experiment: str, args: ReproduceArgs) -> list[Condition]:
    """The standard bag's rows, then the experiment's (``--demos``: fewer demonstrations everywhere, quick
    checks; ``--test``: each row again on the test cases)."""
    methods = [m for m in METHODS if not args.methods or m in args.methods]
    phases = ("val", "test") if args.test else ("val",)

    def specs(**kw) -> tuple[Spec, ...]:
        return tuple(Spec(m, eval_phase=p, preset="official", preset_demos=args.demos, **kw)
                     for p in phases for m in methods)

    standard = Condition("standard", "standard bag (shipped expert, seed 0)", Path(args.data), specs())
    if experiment == "bc-second-expert":
        name = expert_name(args)
        return [standard, Condition("second-expert", f"second expert ({name}: train-sarl --seed {args.expert_seed})",
                                    expert_bag(args), specs(expert=name))]
    paper = specs(preset_holdout=0.0, preset_sample=1.0)
    if args.demos is None:
        paper = tuple(replace(s, preset_demos=PAPER_DEMOS) for s in paper)
    return [standard, Condition("paper-data", f"the paper's size ({args.demos or PAPER_DEMOS} demonstrations, no "
                                              "hold-out, every sample)", Path(args.data), paper)]


# ---------------------------------------------------------------------------------------- the second expert
def _cli() -> list[str]:
    return [sys.executable, "-m", "snce_nav.cli.main"]


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def make_expert(args: ReproduceArgs, ray: str | None, saved: Path) -> None:
    """Train the second expert unless its model card is there, collect its bag unless it is complete, and save
    both records under ``saved`` (the report reads them there)."""
    out, bag = expert_dir(args), expert_bag(args)
    card_path, checkpoint = out / "sarl.json", out / "sarl.pt"
    if card_path.is_file():
        config = read_result(card_path).get("config", {})
        if (config.get("seed"), config.get("quick")) != (args.expert_seed, args.expert_quick):
            raise RunDirError(f"{card_path}: an expert of another configuration (seed {config.get('seed')}, quick "
                              f"{config.get('quick')}); it is neither reused nor overwritten (move it away)")
    train = [*_cli(), "train-sarl", "--seed", str(args.expert_seed), "--checkpoint", str(checkpoint), "--no-progress",
             *(["--quick"] if args.expert_quick else [])]
    run_jobs([Job(expert_name(args), train, out, done="sarl.json", log_name="train.log")], 1, ray)
    settings = {"policy": "sarl", "checkpoint": str(checkpoint), "phase": "train", "noise": NOISE,
                "count": args.expert_episodes}
    if (bag / "metadata.yaml").is_file():
        meta = read_result(bag / "snce_nav_meta.json")
        there = {**{k: meta.get(k) for k in ("policy", "checkpoint", "phase", "noise")},
                 "count": meta.get("seeds", {}).get("count")}
        if there != settings:
            differ = next(k for k in settings if there[k] != settings[k])
            raise RunDirError(f"{bag}: a bag of other settings ({differ} {there[differ]!r}, here {settings[differ]!r}); "
                              "it is neither reused nor overwritten (move it away)")
    collect = [*_cli(), "collect", "--policy", "sarl", "--checkpoint", str(checkpoint), "--episodes",
               str(args.expert_episodes), "--noise", f"{NOISE:g}", "--phase", "train", "--out", str(bag), "--no-progress"]
    run_jobs([Job(bag.name, collect, bag, done="metadata.yaml", log_name="collect.log", fresh=True)], 1, ray)
    meta = read_result(bag / "snce_nav_meta.json")
    card = read_result(card_path)
    save_result(None, saved / f"{expert_name(args)}.json", {
        "train_command": " ".join(["snce-nav", *train[3:]]), "checkpoint": str(checkpoint),
        "checkpoint_sha256": sha256(checkpoint), "card": card})
    save_result(None, saved / f"{bag.name}.json", {
        "collect_command": " ".join(["snce-nav", *collect[3:]]), "bag": str(bag),
        "checkpoint_sha256": sha256(checkpoint), "meta": {k: v for k, v in meta.items() if k != "bag"}})


# ---------------------------------------------------------------------------------------- the trainings
def train_rows(conds: list[Condition], args: ReproduceArgs, names: dict, ray: str | None) -> dict:
    """Train (or take) every row's runs; {(spec, seed): result}. A test row evaluates its val row's checkpoints."""
    runs_dir, results = Path(args.runs), Path(args.results)
    data = {spec: c.data for c in conds for spec in c.specs}
    bc_args = {(spec, s): spec.bc_args(data[spec], args.epochs, s, runs_dir / n, args.eval_episodes)
               for (spec, s), n in names.items()}
    for key, n in names.items():  # a reused run must be this configuration
        if (runs_dir / n / "run.json").is_file():
            check_run(runs_dir / n, bc_args[key])
    kept = kept_results(names, bc_args, runs_dir, results) if args.reuse_results else {}
    source = {(spec, s): (replace(spec, eval_phase="val"), s) for spec, s in names if spec.eval_phase == "test"}
    # a kept val run trains again where a test row without a result needs its checkpoints
    needed = {source[k] for k in source if k not in kept and source[k] in kept}
    todo = [k for k in names if k not in kept or k in needed]
    order = [k for k in todo if k not in source] + [k for k in todo if k in source]
    by_name = {n: k for k, n in names.items()}

    def job(key) -> tuple[str, list[str], Path]:
        spec, s = key
        extra = ("--evaluate-from", str(runs_dir / names[source[key]])) if key in source else ()
        return names[key], [*train_command(spec, data[spec], args.epochs, s, runs_dir / names[key],
                                           args.eval_episodes), *extra], runs_dir / names[key]

    run_all([job(k) for k in order], args.jobs, ray, on_done=result_saver(kept, by_name, results),
            after={names[k]: runs_dir / names[source[k]] for k in order if k in source})
    return {k: kept.get(k) or save_run_result(read_result(runs_dir / n / "run.json"), results / "runs" / f"{n}.json", n)
            for k, n in names.items()}


def command_line(experiment: str, args: ReproduceArgs) -> str:
    """The command that makes the report (the options that differ from their defaults)."""
    parts = [f"snce-nav reproduce {experiment} --epochs {args.epochs} --seeds {' '.join(map(str, args.seeds))}"]
    if args.methods:
        parts.append(f"--methods {' '.join(args.methods)}")
    if args.demos is not None:
        parts.append(f"--demos {args.demos}")
    if experiment == "bc-second-expert":
        parts.append(f"--expert-seed {args.expert_seed} --expert-episodes {args.expert_episodes}"
                     + (" --expert-quick" if args.expert_quick else ""))
    for name, value in (("eval_episodes", args.eval_episodes), ("data", args.data), ("results", args.results)):
        if value != DEFAULTS[name].default:
            parts.append(f"--{name.replace('_', '-')} {value}")
    if args.test:
        parts.append("--test")
    return " ".join(parts)


def reproduce_causes(experiment: str, args: ReproduceArgs, ray: str | None = None) -> int:
    """One of ``CAUSES``: the chain (expert, bag, trainings) where it is missing, or with ``--report-only`` the
    saved results only; then the report and the index."""
    check_causes_options(experiment, args)
    results = Path(args.results)
    saved = results / "runs" / "bc-second-expert"
    conds = conditions(experiment, args)
    names = {(spec, s): spec.run_name(c.data, args.epochs, s, args.eval_episodes)
             for c in conds for spec in c.specs for s in args.seeds}
    if args.report_only:
        missing = [n for n in names.values() if not (results / "runs" / f"{n}.json").is_file()]
        if missing:
            raise FileNotFoundError(f"{results / 'runs' / (missing[0] + '.json')}: no result of this run "
                                    f"({len(missing)} of {len(names)} missing); run the experiment without "
                                    "--report-only")
        runs = {k: read_result(results / "runs" / f"{n}.json") for k, n in names.items()}
    else:
        collect_if_missing(Path(args.data))
        if experiment == "bc-second-expert":
            make_expert(args, ray, saved)
        runs = train_rows(conds, args, names, ray)
    provenance = {}
    if experiment == "bc-second-expert":
        for what, path in (("expert", saved / f"{expert_name(args)}.json"), ("bag", saved / f"{expert_bag(args).name}.json")):
            if not path.is_file():
                raise FileNotFoundError(f"{path}: no record of the second expert's {what}; run the experiment "
                                        "without --report-only")
            provenance[what] = read_result(path)
    md = write_causes_report(experiment, conds, args.seeds, names, runs, provenance, command_line(experiment, args),
                             results, keep_date=args.report_only)
    return show_report(md, results, args.index)


__all__ = ["CAUSES", "Condition", "PAPER_DEMOS", "check_causes_options", "command_line", "conditions", "expert_bag",
           "expert_dir", "expert_name", "make_expert", "reproduce_causes", "train_rows"]
