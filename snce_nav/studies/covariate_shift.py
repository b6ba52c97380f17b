"""``snce-nav reproduce covariate-shift``: how close each policy lets the robot come to the humans.

The Social-NCE paper's appendix explains the imitation policies' collisions by covariate shift: a
cloned policy drifts into states the expert rarely visits (the robot close to a human), where its
demonstrations teach it little. This measures the states themselves: on the 500 test cases, for the
expert (``sarl``) and the shipped ``bc-vanilla`` and ``bc-snce``, the distance from the robot's centre
to the nearest human's centre at every state of every episode (the start, and the state after each
step, so that a collision's contact state counts), as a histogram, with the share of states closer
than 0.6 m (two body radii: in contact), 0.8 m (inside the 0.2 m discomfort zone) and 1.0 m. One shipped
checkpoint is one draw, so where the ``--preset ours`` table and its runs are there, the final checkpoints
of all its training seeds are pooled per method as well (and drawn instead of the shipped ones). Every
collision rate and share has a 95 % bootstrap interval (over the cases, and the seeds where they are
pooled), and Social-NCE - vanilla a paired one. Writes ``covariate-shift.json`` (every count, per case as
well) and ``.png`` (the whole histogram, and its close range).
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from snce_nav.sim.episode import EpisodeRecord, Outcome

POLICIES = ("sarl", "bc-vanilla", "bc-snce")
CASES = 500
BIN_WIDTH = 0.05  # m
MAX_DISTANCE = 5.0  # m: the last bin holds everything farther
THRESHOLDS = (0.6, 0.8, 1.0)  # m: contact (two radii of 0.3 m), the discomfort zone's edge (+ 0.2 m), 1 m
CLOSE = (0.3, 1.2)  # m: the range of the plot's second panel


def nearest_human_distances(records: Sequence[EpisodeRecord]) -> np.ndarray:
    """Centre distance (m) from the robot to its nearest human at every state: the start and after each step."""
    parts = []
    for rec in records:
        if rec.human_paths.shape[1] == 0:
            continue
        T = rec.steps
        d = np.linalg.norm(rec.human_paths[:T + 1] - rec.robot_path[:T + 1, None, :], axis=-1)  # (T + 1, N)
        parts.append(d.min(axis=1))
    return np.concatenate(parts) if parts else np.zeros(0)


def histogram(distances: np.ndarray) -> dict:
    """Counts per BIN_WIDTH bin from 0 to MAX_DISTANCE (the last bin also counts what lies beyond)."""
    edges = np.arange(0.0, MAX_DISTANCE + BIN_WIDTH / 2, BIN_WIDTH)
    counts, _ = np.histogram(np.minimum(distances, MAX_DISTANCE - 1e-9), bins=edges)
    return {"edges": [round(float(e), 6) for e in edges], "counts": [int(c) for c in counts]}


def _share(t: float) -> str:
    return f"share_below_{t:g}_m"


def episode_distances(records: Sequence[EpisodeRecord]) -> tuple[list[np.ndarray], list[int]]:
    """Each episode's nearest-human distances (``nearest_human_distances``) and whether it collided."""
    return ([nearest_human_distances([rec]) for rec in records],
            [int(r.outcome is Outcome.COLLISION) for r in records])


def summary(records: Sequence[EpisodeRecord], per_case: bool = False) -> dict:
    """The episodes' state count, collision rate, median distance, histogram and shares; with ``per_case``,
    under the key ``per_case``, each episode's (case order) states, how many lie closer than each threshold,
    and whether it collided: what the intervals resample."""
    return summarize(*episode_distances(records), per_case=per_case)


def summarize(parts: Sequence[np.ndarray], collided: Sequence[int], per_case: bool = False) -> dict:
    """``summary`` from each episode's distances and collision flag."""
    d = np.concatenate(parts) if len(parts) else np.zeros(0)
    collided = [int(c) for c in collided]
    out = {"episodes": len(parts), "states": int(d.size), "collision_rate": sum(collided) / len(parts),
           "median_m": float(np.median(d)), "histogram": histogram(d)}
    for t in THRESHOLDS:
        out[_share(t)] = float((d < t).mean())
    if per_case:
        out["per_case"] = {"states": [int(p.size) for p in parts], "collision": collided,
                           **{_share(t): [int((p < t).sum()) for p in parts] for t in THRESHOLDS}}
    return out


def _ratios(counts: Sequence[dict]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(numerators, denominators), each (seeds, cases), of the collision rate and of every share."""
    states = np.array([c["states"] for c in counts])
    out = {"collision_rate": (np.array([c["collision"] for c in counts]), np.ones_like(states))}
    out.update({_share(t): (np.array([c[_share(t)] for c in counts]), states) for t in THRESHOLDS})
    return out


def with_intervals(data: dict) -> dict:
    """Add 95 % bootstrap intervals (``snce_nav.eval.stats``) from the per-case counts: each policy's
    collision rate and shares over its cases (``<key>_ci``), the pooled seeds' over seeds and cases, and the
    paired differences Social-NCE - vanilla (the shipped pair, and the pooled pair) in ``differences``."""
    from snce_nav.eval.stats import paired_ratio_difference, ratio_interval

    units = {name: [s["per_case"]] for name, s in data["policies"].items()}
    units.update({name: [s["per_case"] for s in p["per_seed"]] for name, p in data.get("seeds_pooled", {}).items()})
    ratios = {name: _ratios(c) for name, c in units.items()}
    for name, entry in (*data["policies"].items(), *data.get("seeds_pooled", {}).items()):
        for key, (num, den) in ratios[name].items():
            entry[f"{key}_ci"] = ratio_interval(num, den).to_dict()
    pooled = {p["method"]: name for name, p in data.get("seeds_pooled", {}).items() if "method" in p}
    pairs = [("bc-snce", "bc-vanilla"), (pooled.get("social"), pooled.get("vanilla"))]
    data["differences"] = [
        {"a": a, "b": b, **{key: paired_ratio_difference(*ratios[a][key], *ratios[b][key]).to_dict()
                            for key in ratios[a]}}
        for a, b in pairs if a in ratios and b in ratios and np.shape(ratios[a]["collision_rate"][0])
        == np.shape(ratios[b]["collision_rate"][0])]
    return data


TABLE = "bc-table-ours.json"  # in the results: the runs whose seeds' final checkpoints are pooled
POOLED = ("vanilla", "social")
# in the results: each pooled run's distances, kept so that the pooled figure is recomputed without the run
# directories (they are not committed, and a table's seeds may be retrained in different sittings)
RUN_DISTANCES = "covariate-shift-runs"


def covariate_shift(results: Path, policies: Sequence[str] = POLICIES, cases: int = CASES,
                    report_only: bool = False, runs: Path | None = None) -> Path:
    """Run ``policies`` on the first ``cases`` test cases (default simulator settings: those the
    demonstration bag of the bc policies was collected with) and write the JSON and the plot; with
    ``report_only``, only redraw the plot from the JSON already there.

    With ``runs`` (the reproduce runs' directory) and ``<results>/bc-table-ours.json`` present, also pool
    the final checkpoint of every training seed of that table's vanilla and Social-NCE rows (``pooled``:
    the seeds' episodes together, and each seed's shares), so that a method is not one checkpoint. A run's
    distances are kept in ``<results>/covariate-shift-runs/<run>.npz`` and read from there when its
    directory is gone."""
    path = results / "covariate-shift.json"
    if report_only:
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no covariate-shift result to draw; run it without --report-only")
        data = json.loads(path.read_text())
        plot_histograms(_plotted(data), results / "covariate-shift.png")
        return path
    from snce_nav.eval.rollout import run_episodes
    from snce_nav.policies.registry import make_policy
    from snce_nav.sim.config import SimConfig, phase_seeds

    config = SimConfig()
    seeds = phase_seeds("test", cases)
    table = results / TABLE
    kept = results / RUN_DISTANCES
    pooled_runs = _table_runs(table, runs) if runs is not None and table.is_file() else {}
    _require_runs(pooled_runs, kept, cases, table)
    per = {name: summary(run_episodes(make_policy(name), config, seeds, phase="test"), per_case=True)
           for name in policies}
    pooled = {}
    for (method, label), run_dirs in pooled_runs.items():
        per_seed = [_run_distances(d, kept, cases) for d in run_dirs]
        pooled[label] = {**summarize([p for parts, _ in per_seed for p in parts],
                                     [c for _, flags in per_seed for c in flags]),
                         "method": method, "runs": [d.name for d in run_dirs],
                         "per_seed": [{k: v for k, v in summarize(parts, flags, per_case=True).items()
                                       if k != "histogram"} for parts, flags in per_seed]}
    command = "snce-nav reproduce covariate-shift" + (f" --results {results}" if results != Path("docs/results")
                                                        else "")
    out = {"command": command, "date": time.strftime("%Y-%m-%d"), "cases": cases, "phase": "test",
           "distance": "robot centre to the nearest human centre (m), every pre-action state",
           "policies": per}
    if pooled:
        out["seeds_pooled"] = pooled
        out["seeds_pooled_from"] = f"{TABLE}: the final checkpoint of each training seed"
    out["intervals"] = ("95 % bootstrap intervals (`snce_nav/eval/stats.py` ratio_interval): cases resampled, and "
                        "the seeds too where they are pooled; a share is a ratio of the drawn cases' state counts; "
                        "differences paired (the same draw of seeds and cases on both sides)")
    with_intervals(out)
    results.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")
    plot_histograms(_plotted(out), results / "covariate-shift.png")
    return path


def _plotted(data: dict) -> dict:
    """What the plot draws: the expert and the pooled seeds where there are any, else every policy."""
    if not data.get("seeds_pooled"):
        return data["policies"]
    expert = {k: v for k, v in data["policies"].items() if k == "sarl"}
    return {**expert, **data["seeds_pooled"]}


def _table_runs(table: Path, runs: Path) -> dict[tuple[str, str], list[Path]]:
    """The run directories of the table's vanilla and Social-NCE rows, by (method, label)."""
    from snce_nav.studies.specs import METHOD_LABEL

    rows = json.loads(table.read_text())["rows"]
    out = {}
    for row in rows:
        method = row["spec"]["method"]
        if method in POOLED:
            dirs = [runs / name for name in row["runs"]]
            out[method, f"{METHOD_LABEL[method]} (ours, {len(dirs)} seeds, final checkpoints)"] = dirs
    return out


def _require_runs(pooled_runs: dict[tuple[str, str], list[Path]], kept: Path, cases: int, table: Path) -> None:
    """Every pooled run finished or its distances for ``cases`` kept; else the distances of the finished ones
    are kept, and the first missing run is named."""
    dirs = [d for ds in pooled_runs.values() for d in ds]
    missing = [d for d in dirs if not (d / "run.json").is_file() and not _is_kept(kept / f"{d.name}.npz", cases)]
    if missing:
        for d in dirs:
            if d not in missing:
                _run_distances(d, kept, cases)
        raise FileNotFoundError(f"{missing[0]}: no finished run of {table.name} (its seeds' final checkpoints are "
                                f"pooled; {len(missing)} missing, the distances of the others kept in {kept}); run "
                                "`snce-nav reproduce bc-table --preset ours` first, or point --runs at its runs")


def _is_kept(path: Path, cases: int) -> bool:
    """Whether ``path`` keeps a run's distances on the first ``cases`` test cases."""
    if not path.is_file():
        return False
    with np.load(path) as z:
        return int(z["cases"]) == cases


def _run_distances(run_dir: Path, kept: Path, cases: int) -> tuple[list[np.ndarray], list[int]]:
    """``episode_distances`` of the run's final checkpoint on the first ``cases`` test cases: read from
    ``kept`` when it holds them for as many cases, else computed (the run directory must be there) and kept."""
    path = kept / f"{run_dir.name}.npz"
    if _is_kept(path, cases):
        with np.load(path) as z:
            bounds = np.cumsum(z["states"])[:-1]
            return list(np.split(z["distances"], bounds)), [int(c) for c in z["collision"]]
    from snce_nav.eval.rollout import run_episodes
    from snce_nav.sim.config import SimConfig, phase_seeds

    parts, collided = episode_distances(run_episodes(_final_checkpoint_policy(run_dir), SimConfig(),
                                                     phase_seeds("test", cases), phase="test"))
    kept.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, cases=cases, states=np.array([p.size for p in parts], np.int64),
                        distances=np.concatenate(parts), collision=np.array(collided, np.int8))
    return parts, collided


def _final_checkpoint_policy(run_dir: Path):
    from snce_nav.policies.bc_policy import ImitationPolicy, load_imitation_network

    run = json.loads((run_dir / "run.json").read_text())
    return ImitationPolicy(load_imitation_network(run_dir / run["checkpoints"][-1]), name=run_dir.name)


def plot_histograms(per: dict, png: Path) -> Path:
    """The policies' distance histograms as shares of their states, one step curve each: the whole range,
    and the close range (``CLOSE``) where the policies differ."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10.0, 3.8 + 0.25 * len(per)))
    for name, s in per.items():
        edges = np.asarray(s["histogram"]["edges"])
        share = np.asarray(s["histogram"]["counts"], dtype=float) / max(s["states"], 1)
        label = (f"{name}: {100 * s['share_below_0.6_m']:.3f} % < 0.6 m, {100 * s['share_below_0.8_m']:.2f} % "
                 f"< 0.8 m; collision {100 * s['collision_rate']:.1f} %")
        for ax in axes:
            ax.stairs(100 * share, edges, label=label)
    for ax in axes:
        for t in THRESHOLDS:
            ax.axvline(t, color="grey", linewidth=0.8, linestyle=":")
        ax.set_xlabel("distance from the robot to the nearest human (m)")
        ax.set_ylabel("share of states (%)")
    close = (edges >= CLOSE[0]) & (edges <= CLOSE[1])
    top = max(100 * c / max(s["states"], 1) for s in per.values()
              for c, keep in zip(s["histogram"]["counts"], close[:-1]) if keep)
    axes[1].set_xlim(*CLOSE)
    axes[1].set_yscale("log")
    axes[1].set_ylim(1e-3, 1.5 * top)
    axes[1].set_title("close range (log scale)")
    axes[0].set_title(f"covariate shift: {next(iter(per.values()))['episodes']} test cases, every state")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.tight_layout(rect=(0, 0.07 * len(per) / (1 + 0.07 * len(per)), 1, 1))
    fig.legend(handles, labels, loc="lower center", fontsize=8, frameon=False)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return png


__all__ = ["POLICIES", "covariate_shift", "histogram", "nearest_human_distances", "summary",
           "with_intervals"]
