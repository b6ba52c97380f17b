"""The imitation studies of ``snce-nav reproduce`` (the bc-* experiments): every configuration and seed trained
with train-bc (or its saved result read), pooled and reported, and ``--ship``: the bc-table's policies copied
to snce_nav/checkpoints with their model cards.
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from snce_nav.eval.protocol import EPISODES
from snce_nav.learn.bc_config import BCArgs
from snce_nav.studies.args import ReproduceArgs
from snce_nav.studies.bc_report import with_intervals, write_report
from snce_nav.studies.index import write_index
from snce_nav.studies.results import (check_run, inside, kept_results, pooled, read_result, result_saver, run_all,
                                      save_run_result, shared_config)
from snce_nav.studies.specs import STEPWISE, Spec, describe, experiment_specs, shared_trainings, train_command

DEFAULT_DATA = ReproduceArgs.__dataclass_fields__["data"].default  # the bag the commands need not name
SHIP_NAMES = {"vanilla": "bc-vanilla", "random": "bc-random", "social": "bc-snce"}


def ship(rows: list[tuple[Spec, dict]], run_dirs: dict[Spec, Path], epochs: int, seed: int, command: str,
         data: Path, eval_episodes: int = EPISODES) -> None:
    """Copy each method's final checkpoint of training seed ``seed`` (its run directory in ``run_dirs``)
    into snce_nav/checkpoints with a model card. The rule is fixed in advance (last epoch, first seed):
    nothing is selected on the test cases. The card's test metrics are measured on the simulator
    settings of the demonstration bag."""
    import shutil

    from snce_nav.eval.metrics import summarize
    from snce_nav.eval.rollout import run_episodes
    from snce_nav.learn.demos import bag_sim_config
    from snce_nav.policies.bc_policy import CHECKPOINT_DIR, ImitationPolicy, load_imitation_network
    from snce_nav.sim.config import phase_seeds

    meta = json.loads((data / "snce_nav_meta.json").read_text())
    config = bag_sim_config(data)
    if config is None:
        raise ValueError(f"{data}: the bag's metadata records no sim_config; the cards' test metrics need it")
    from snce_nav.sim.config import Kinematics

    unicycle = config.kinematics is Kinematics.UNICYCLE  # a differential-drive robot's policies: <name>-unicycle
    seeds = meta.get("seeds") or {}
    collect = (f"snce-nav collect --policy {meta.get('policy')} --episodes {seeds.get('count', 10000)} --noise "
               f"{meta.get('noise')} --phase {meta.get('phase', 'train')}"
               + (" --kinematics unicycle" if unicycle else ""))
    for spec, pooled_row in rows:
        name = SHIP_NAMES[spec.method] + ("-unicycle" if unicycle else "")
        run_dir = run_dirs[spec]
        run = read_result(run_dir / "run.json")
        src = run_dir / run["checkpoints"][-1]
        dst = CHECKPOINT_DIR / f"{name}.pt"
        shutil.copyfile(src, dst)
        test = summarize(run_episodes(ImitationPolicy(load_imitation_network(dst), name=name,
                                                      kinematics=config.kinematics), config,
                                      phase_seeds("test", 500)))
        card = {
            "name": name,
            "description": f"{describe(spec)} imitation policy: SARL-style attention encoder + velocity head "
                           "(snce_nav/policies/bc_policy.py), trained by behavioral cloning on SARL demonstrations"
                           + (" of a differential-drive (unicycle) robot; the predicted velocity becomes (v, "
                              "rotation)" if unicycle else ""),
            "checkpoint": f"{name}.pt",
            "command": "snce-nav train-bc " + " ".join(train_command(spec, Path("DATA"), epochs, seed, Path("OUT"),
                                                                 eval_episodes)[4:]),
            "produced_by": command + " --ship",
            "selection": f"final checkpoint (epoch {epochs}) of training seed {seed}; fixed in advance, not chosen on test",
            "config": run["args"],
            "data": {"bag": str(data), "generator": meta.get("generator"), "policy": meta.get("policy"),
                     "noise": meta.get("noise"), "phase": meta.get("phase"), "seeds": meta.get("seeds"),
                     "episodes_used": run.get("episodes"), "samples": run["samples"],
                     "collect_command": collect},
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


def check_options(experiment: str, args: ReproduceArgs, specs: list[Spec]) -> list[Spec]:
    """The options that change every spec of a legacy experiment, refused where they cannot apply."""
    changes = {"lr_schedule": args.lr_schedule, "encoder": args.encoder}
    if args.preset is not None or experiment in STEPWISE:
        given = [k for k, v in changes.items() if v is not None]
        given += [k for k in ("weight", "temperature") if getattr(args, k) != getattr(BCArgs, k)]
        if given:
            flag_name = "--" + given[0].replace("_", "-")
            raise ValueError(f"{flag_name} does not go with the presets (they set it; snce_nav/learn/presets.py)")
        # fewer demonstrations than the presets' (a quick check): every run's name and hash say so
        return specs if args.demos is None else [replace(s, preset_demos=args.demos) for s in specs]
    if args.demos is not None:
        if experiment == "bc-low-data":
            raise ValueError("--demos does not go with bc-low-data (it varies the number of demonstrations)")
        specs = [replace(s, demos=args.demos) for s in specs]
    if args.lr_schedule is not None:
        if experiment == "bc-schedule":
            raise ValueError("--lr-schedule does not go with bc-schedule (it varies the schedule)")
        specs = [replace(s, schedule=args.lr_schedule) for s in specs]
    if args.encoder is not None:
        if experiment == "bc-encoder":
            raise ValueError("--encoder does not go with bc-encoder (it varies the encoder)")
        if args.ship and args.encoder != "sarl":
            raise ValueError("--ship ships the SARL-style encoder's policies; it does not go with --encoder absolute")
        specs = [replace(s, encoder=args.encoder) for s in specs]
    return specs


def collect_if_missing(data: Path) -> None:
    """Collect the SARL demonstration bag at ``data`` unless it is there."""
    if not (data / "snce_nav_meta.json").is_file():
        print(f"no demonstration bag at {data}: collecting it (10,000 SARL episodes, noise 0.2)", flush=True)
        from snce_nav.jobs.collect import collect
        from snce_nav.sim.config import SimConfig
        print(json.dumps(collect(policy_name="sarl", config=SimConfig(), episodes=10_000, out_dir=data,
                                 phase="train", noise=0.2), indent=2), flush=True)




def reproduce_bc(experiment: str, args: ReproduceArgs, ray: str | None = None) -> int:
    """One imitation experiment (a bc-* of ``EXPERIMENTS``): train what is missing (or, with ``--report-only``,
    read the saved results), pool the seeds, write the report and the index; ``ray``: ``--ray``'s address."""
    index = Path(args.index)
    if args.ship and args.reuse_results:
        raise ValueError("--ship needs the first seed's checkpoints, which a run kept by --reuse-results does not "
                         "have; ship without --reuse-results")
    if args.ship and (experiment != "bc-table" or args.preset == "official" or args.report_only):
        raise ValueError("--ship goes with bc-table, without --preset or with --preset ours, and not with "
                         "--report-only (it ships bc-vanilla, bc-random and bc-snce from the runs' checkpoints)")
    specs = experiment_specs(experiment, args.weight, args.temperature, args.preset)
    if args.methods:
        specs = [s for s in specs if s.method in args.methods]
        if not specs:
            raise ValueError(f"--methods {' '.join(args.methods)} leaves no configuration of {experiment}")
    specs = check_options(experiment, args, specs)
    data, seeds, runs_dir, results = Path(args.data), args.seeds, Path(args.runs), Path(args.results)
    report = experiment + (f"-{args.preset}" if args.preset is not None else "")
    names = {(spec, s): spec.run_name(data, args.epochs, s, args.eval_episodes) for spec in specs for s in seeds}
    if args.report_only:  # every number from the committed run results, nothing trained or evaluated
        missing = [n for n in names.values() if not (results / "runs" / f"{n}.json").is_file()]
        if missing:
            raise FileNotFoundError(f"{results / 'runs' / (missing[0] + '.json')}: no result of this run "
                                    f"({len(missing)} of {len(names)} missing); run the experiment without "
                                    "--report-only")
        runs = {spec: [read_result(results / "runs" / f"{names[spec, s]}.json") for s in seeds] for spec in specs}
    else:
        collect_if_missing(data)
        shared = shared_trainings(specs, seeds, names, data, args.epochs, args.eval_episodes)
        bc_args = {(spec, s): spec.bc_args(data, args.epochs, s, runs_dir / n, args.eval_episodes)
                for (spec, s), n in names.items()}
        for key, n in names.items():  # a reused run must be this configuration
            if (runs_dir / n / "run.json").is_file():
                check_run(runs_dir / n, bc_args[key])
        kept = kept_results(names, bc_args, runs_dir, results) if args.reuse_results else {}
        # a kept run trains again only where a run without a result evaluates its checkpoints
        needed = {shared[key] for key in shared if key not in kept}

        def job(key: tuple[Spec, int]) -> tuple[str, list[str], Path]:
            spec, s = key
            out = runs_dir / names[key]
            extra = ("--evaluate-from", str(runs_dir / names[shared[key]])) if key in shared else ()
            return names[key], [*train_command(spec, data, args.epochs, s, out, args.eval_episodes), *extra], out

        # seed by seed (a sweep cut short has whole seeds of every row; a killed run resumes), in each seed first
        # the runs whose checkpoints others evaluate, then those evaluations (they start once their run is done;
        # they train nothing), then the rest; every result goes to <results>/runs/ as soon as its run is done
        order = []
        for s in seeds:
            keys = [(spec, s) for spec in specs if (spec, s) not in kept or (spec, s) in needed]
            order += ([k for k in keys if k in needed] + [k for k in keys if k in shared]
                      + [k for k in keys if k not in needed and k not in shared])
        by_name = {n: key for key, n in names.items()}

        run_all([job(k) for k in order], args.jobs, ray, on_done=result_saver(kept, by_name, results),
                after={names[k]: runs_dir / names[shared[k]] for k in order if k in shared})
        runs = {spec: [kept.get((spec, s)) or save_run_result(read_result(runs_dir / names[spec, s] / "run.json"),
                                                                results / "runs" / f"{names[spec, s]}.json",
                                                                names[spec, s])
                       for s in seeds] for spec in specs}
    rows = [(spec, pooled(runs[spec])) for spec in specs]
    with_intervals(rows, runs, experiment)
    legacy = args.preset is None and experiment not in STEPWISE
    command = (f"snce-nav reproduce {experiment} --epochs {args.epochs} --seeds {' '.join(map(str, seeds))}"
               + (f" --preset {args.preset}" if args.preset is not None else "")
               + ("" if experiment == "bc-sweep" or not legacy
                  else f" --weight {args.weight:g} --temperature {args.temperature:g}")
               + (f" --methods {' '.join(args.methods)}" if args.methods else "")
               + (f" --demos {args.demos}" if args.demos is not None else "")
               + (f" --lr-schedule {args.lr_schedule}" if args.lr_schedule is not None else "")
               + (f" --encoder {args.encoder}" if args.encoder is not None else "")
               + (f" --eval-episodes {args.eval_episodes}" if args.eval_episodes != EPISODES else "")
               + (f" --data {args.data}" if args.data != DEFAULT_DATA else "")
               + (f" --results {args.results}" if args.results != "docs/results" else ""))
    md = write_report(experiment, rows, command, results, name=report, keep_date=args.report_only)
    (results / f"{report}.json").write_text(json.dumps(
        {"command": command, "data": str(data),
         "rows": [{"spec": spec.to_dict(), "config": shared_config(runs[spec]), "runs": [names[spec, s] for s in seeds],
                   **r} for spec, r in rows]},
        indent=2) + "\n")
    print(md.read_text())
    if inside(results, index):
        print(f"wrote {write_index(index, args.index)}", flush=True)
    if args.ship:
        ship(rows, {spec: runs_dir / names[spec, seeds[0]] for spec in specs}, args.epochs, seeds[0], command, data,
             args.eval_episodes)
    return 0


__all__ = ["SHIP_NAMES", "check_options", "collect_if_missing", "reproduce_bc", "ship"]
