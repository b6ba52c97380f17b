"""Run bookkeeping shared by the imitation and the RL studies: running the missing runs, reading a run's
result, copying it to ``<results>/runs/`` (with portable paths, never replacing another run's), checking a
reused run directory, and pooling a configuration's seeds.
"""
from __future__ import annotations

import json
import os
import statistics
from pathlib import Path
from typing import Callable

from snce_nav.eval.protocol import EPISODES, METRICS, pool
from snce_nav.jobs.sweep import Job, run_jobs
from snce_nav.learn.bc import CONFIG_FILE, RunDirError, first_difference, read_config
from snce_nav.learn.bc_config import OUTPUT_FIELDS, BCArgs
from snce_nav.studies.specs import Spec

def run_all(jobs: list[tuple[str, list[str], Path]], parallel: int, ray: str | None = None,
            on_done: Callable[[Job], None] | None = None, after: dict[str, Path] | None = None) -> None:
    """Run the commands whose run.json is missing: ``parallel`` at a time here, or as Ray tasks at the
    address ``ray`` (``snce_nav.jobs.sweep``); each (name, command, run directory) logs to its train.log. A job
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


def inside(path: Path, root: Path) -> bool:
    """Whether ``path`` lies in ``root`` (a report written there is listed by its index)."""
    return path.resolve().is_relative_to(root.resolve())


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


def shared_config(runs: list[dict]) -> dict:
    """The training configuration that a row's runs share: their ``args`` without the seed and without where and
    how each was run (a preset row's ``spec`` holds the same values for the fields the preset sets)."""
    drop = {"seed", "threads", *OUTPUT_FIELDS}
    configs = [{k: v for k, v in r["args"].items() if k not in drop} for r in runs]
    differ = sorted(k for c in configs[1:] for k in c if c[k] != configs[0].get(k))
    if differ:
        raise RunDirError(f"the runs {', '.join(r['args'].get('out', '?') for r in runs)} of one row differ in "
                          f"{differ[0]}")
    return configs[0]


def result_saver(kept: dict, by_name: dict, results: Path) -> Callable[[Job], None]:
    """The ``run_all`` callback of the imitation studies: a finished run's result saved to ``<results>/runs/``
    and to ``kept`` (by its key, ``by_name[job name]``); a run whose result was kept already (``--reuse-results``)
    and trained again is compared with it, and the kept one stays."""
    def saved(j: Job) -> None:
        run = read_result(j.out / "run.json")
        if by_name[j.name] in kept:
            print(f"  {j.name}: trained again, {same_evaluation(run, kept[by_name[j.name]])}", flush=True)
        else:
            kept[by_name[j.name]] = save_run_result(run, results / "runs" / f"{j.name}.json", j.name)

    return saved


MEASURED_KEYS = ("speed", "environment")  # how long a run took and where: a rerun measures them anew


def save_result(run_json: Path | None, path: Path, data: dict | None = None) -> None:
    """Copy a run's run.json (or write ``data``) to the results, refusing to replace a different one. A rerun
    that differs only in ``MEASURED_KEYS`` (its timings and machine) is the same result: the saved file, the
    first run's, is kept as it is (a study whose runs/ was lost can then regenerate what later runs need)."""
    text = json.dumps(portable(json.loads(run_json.read_text()) if data is None else data), indent=1) + "\n"
    if path.is_file():
        def outcome(result: dict) -> dict:
            return {k: v for k, v in result.items() if k not in MEASURED_KEYS}

        if outcome(portable(json.loads(path.read_text()))) == outcome(json.loads(text)):
            return
        raise FileExistsError(f"{path}: holds another result of this run; it is not overwritten (move it away "
                              "to replace it)")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def saved_results(saved: Path, names: list[str]) -> dict[str, dict]:
    """The saved results ``<saved>/<name>.json`` of the named runs, by name; a missing one is named in the
    error (run the experiment without --report-only to make it)."""
    missing = [n for n in names if not (saved / f"{n}.json").is_file()]
    if missing:
        raise FileNotFoundError(f"{saved / (missing[0] + '.json')}: no result of this run ({len(missing)} of "
                                f"{len(names)} missing); run the experiment without --report-only")
    return {n: json.loads((saved / f"{n}.json").read_text()) for n in names}


__all__ = ["check_run", "evaluates_alike", "inside", "kept_results", "pooled", "portable", "read_result", "result_saver", "run_all",
           "same_evaluation", "save_result", "save_run_result", "saved_results", "shared_config"]
