"""``snce-nav reproduce rl-online``: the paper's online RL curves, vanilla / random / Social-NCE Rainbow.

Every (variant, seed) is one ``snce-nav train-rainbow`` run in ``<runs>/rl-online/<variant>_s<seed>_e<E>``,
``--jobs`` at a time (``reproduce``'s runner: one torch thread each). A run with a ``run.json`` is done and
reused; an unfinished one resumes from its own ``state.pt``, so an interrupted study resumes. Then:

- the curve of each run: its per-episode dense return (log.jsonl), averaged over windows of
  ``WINDOW`` episodes; per variant the mean over seeds with a 95 % Student-t interval and the standard
  deviation over seeds (the paper's shading), drawn shaded side by side (``<results>/rl-online.png``) and
  tabulated every 500 episodes (``rl-online.md``, numbers in ``.json``);
- each run's final score: the mean dense return of its final ``FINAL`` (500) episodes, the one "final"
  window of every comparison (the curve's last point is a 100-episode window, not this);
- the paper's claims, each tested (``verdict``): "holds" only where the 95 % interval says so, "in the
  means, not significant" where only the means do, "does not hold", or "not tested" where the run cannot
  decide it: Social-NCE's curve reaches 0.6 before 2,000 episodes (its lower bound, or only its mean),
  vanilla's not before 4,000 (its upper bound stays below; not tested when neither variant's mean curve
  reaches 0.6), and random negatives bring no significant gain over vanilla (Welch interval of the
  difference of the final 500 episodes' means over seeds includes 0 or is below);
- success / collision / time / reward of each run's chosen agent on the test cases (its model card).

Each run's curve and run.json are saved to ``<results>/runs/rl-online/<run>.json``; the report is computed
from those files, and ``--report-only`` recomputes it from them alone, without the runs.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from snce_nav.eval.stats import mean_interval, welch_interval
from snce_nav.studies.args import ReproduceArgs
from snce_nav.studies.index import show_report
from snce_nav.studies.results import run_all, save_result, saved_results
from snce_nav.studies.specs import VARIANT_LABEL

VARIANTS = ("none", "random", "social")
LABEL = VARIANT_LABEL
WINDOW = 100  # episodes per point of a curve
THRESHOLD = 0.6  # the paper's reward level
PAPER = {"social_before": 2000, "vanilla_after": 4000}  # episodes to reach 0.6 (paper, online RL figure)
FINAL = 500  # episodes whose mean is each run's final score
TEST_KEYS = ("success_rate", "collision_rate", "nav_time", "reward_mean", "dense_reward_mean")

HOLDS, IN_MEANS, FAILS = "holds", "in the means, not significant", "does not hold"


def verdict(significant: bool, in_means: bool) -> str:
    """A claim's state: ``HOLDS`` only when its interval says so, ``IN_MEANS`` when only the means do."""
    return HOLDS if significant else IN_MEANS if in_means else FAILS


def spread(values: np.ndarray) -> np.ndarray:
    """The standard deviation over the first axis (seeds), 0 for one seed."""
    values = np.asarray(values, dtype=float)
    return values.std(0, ddof=1) if values.shape[0] > 1 else np.zeros_like(values[0])


# ---------------------------------------------------------------------------------------- curves
def run_curve(log: Path, episodes: int, key: str = "dense_return") -> np.ndarray:
    """Window means of a run's per-episode returns: (episodes // WINDOW,) (the last partial window dropped)."""
    values = [json.loads(line)[key] for line in log.read_text().splitlines() if '"outcome"' in line]
    if len(values) < episodes:
        raise ValueError(f"{log}: {len(values)} episodes logged, expected {episodes}")
    arr = np.asarray(values[:episodes])
    w = min(WINDOW, episodes)
    return arr[: len(arr) // w * w].reshape(-1, w).mean(1)


def first_reaching(curve: np.ndarray, threshold: float, window: int) -> int | None:
    """Episodes until the curve's first window whose mean is >= threshold (its last episode), else None."""
    hit = np.flatnonzero(curve >= threshold)
    return int((hit[0] + 1) * window) if len(hit) else None


def run_result(run_dir: Path, episodes: int) -> dict[str, Any]:
    """What the report needs of one run: its curve (``run_curve``) and its run.json (model card)."""
    return {"name": run_dir.name, "episodes": episodes, "window": min(WINDOW, episodes),
            "curve": run_curve(run_dir / "log.jsonl", episodes).tolist(),
            "run": json.loads((run_dir / "run.json").read_text())}


def analyse(runs: dict[str, list[dict]], episodes: int) -> dict[str, Any]:
    """Curves, intervals, final scores, the claims and the chosen agents' test metrics of the study's runs
    (each a ``run_result``)."""
    w = min(WINDOW, episodes)
    out: dict[str, Any] = {"window": w, "episodes": episodes, "final_episodes": min(FINAL, episodes),
                           "variants": {}}
    finals = {}
    for variant, results in runs.items():
        curves = np.stack([np.asarray(r["curve"], dtype=float) for r in results])
        mean, half = mean_interval(curves)
        last = min(FINAL, episodes)
        finals[variant] = curves[:, -max(1, last // w):].mean(1)
        cards = [r["run"] for r in results]
        tests = [next(iter(c["metrics"].values())) for c in cards if c["metrics"]]
        per_seed = {k: [t[k] for t in tests if t[k] is not None] for k in TEST_KEYS}
        final_mean, final_half = mean_interval(finals[variant])
        out["variants"][variant] = {
            "runs": [r["name"] for r in results], "mean": mean.tolist(), "ci95": half.tolist(),
            "sd": spread(curves).tolist(), "reaches_threshold_at": first_reaching(mean, THRESHOLD, w),
            "final_mean": float(final_mean), "final_ci95": float(final_half),
            "final_sd": float(spread(finals[variant][:, None])[0]),
            "final_per_seed": finals[variant].tolist(),
            "test": {k: float(np.mean(vals)) if vals else None for k, vals in per_seed.items()},
            "test_ci95": {k: float(mean_interval(np.array(vals))[1]) if vals else None for k, vals in per_seed.items()},
            "test_per_seed": per_seed,
        }
    v = out["variants"]
    claims = [c for c in (_social_claim(v, w), _vanilla_claim(v, w)) if c is not None]
    if "none" in v and "random" in v and len(finals["none"]) > 1 and len(finals["random"]) > 1:
        diff, lo, hi = welch_interval(finals["random"], finals["none"])
        claims.append({"claim": "random negatives: no significant gain over vanilla (final episodes)",
                       "verdict": HOLDS if lo <= 0.0 else FAILS, "measured": {"difference": diff, "ci95": [lo, hi]}})
    for c in claims:
        c["holds"] = c["verdict"] == HOLDS
    out["claims"] = claims
    # not a claim of the paper's, but what a reader asks next: Social-NCE against vanilla, at the end
    out["differences"] = []
    for variant in ("social", "random"):
        if variant not in v or "none" not in v or len(finals[variant]) < 2 or len(finals["none"]) < 2:
            continue
        rows = [("final episodes' dense return", finals[variant], finals["none"])]
        rows += [(f"test {k}", np.array(v[variant]["test_per_seed"][k]), np.array(v["none"]["test_per_seed"][k]))
                 for k in ("success_rate", "collision_rate", "dense_reward_mean")]
        for what, a, b in rows:
            if len(a) > 1 and len(b) > 1:
                diff, lo, hi = welch_interval(a, b)
                out["differences"].append({"variant": variant, "of": what, "difference": diff, "ci95": [lo, hi]})
    return out


def _bound(r: dict, sign: int) -> np.ndarray:
    """The curve's 95 % lower (sign -1) or upper (+1) bound over seeds."""
    return np.asarray(r["mean"]) + sign * np.asarray(r["ci95"])


def _social_claim(v: dict, w: int) -> dict | None:
    """Social-NCE reaches THRESHOLD before PAPER["social_before"]: holds when its curve's lower bound does."""
    if "social" not in v:
        return None
    at, low = v["social"]["reaches_threshold_at"], first_reaching(_bound(v["social"], -1), THRESHOLD, w)
    early = PAPER["social_before"]
    return {"claim": f"Social-NCE reaches {THRESHOLD} in < {early} episodes",
            "verdict": verdict(low is not None and low < early, at is not None and at < early),
            "measured": {"variant": "social", "reaches_at": at, "bound": "lower", "bound_reaches_at": low}}


def _vanilla_claim(v: dict, w: int) -> dict | None:
    """Vanilla reaches THRESHOLD only after PAPER["vanilla_after"]: not tested when neither it nor Social-NCE
    reaches it (the claim is of a level the run never shows); holds when vanilla's upper bound stays below
    the level through that many episodes."""
    if "none" not in v:
        return None
    at, high = v["none"]["reaches_threshold_at"], first_reaching(_bound(v["none"], +1), THRESHOLD, w)
    late = PAPER["vanilla_after"]
    measured = {"variant": "none", "reaches_at": at, "bound": "upper", "bound_reaches_at": high}
    claim = f"vanilla needs > {late} episodes to reach {THRESHOLD}"
    if all(v[x]["reaches_threshold_at"] is None for x in ("none", "social") if x in v):
        said = "neither variant reaches" if "social" in v else "vanilla never reaches"
        return {"claim": claim, "verdict": f"not tested: {said} {THRESHOLD}", "measured": measured}
    return {"claim": claim, "verdict": verdict(high is None or high > late, at is None or at > late),
            "measured": measured}


# ---------------------------------------------------------------------------------------- report
def write_report(result: dict[str, Any], command: str, results: Path) -> Path:
    """rl-online.md (table, claims, commands), .json (every number) and .png (curves with shaded intervals)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results.mkdir(parents=True, exist_ok=True)
    w = result["window"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), sharey=True)
    for ax, band, title in zip(axes, ("ci95", "sd"), ("mean and 95 % interval over seeds",
                                                      "mean ± 1 SD over seeds (the paper's shading)")):
        for variant, r in result["variants"].items():
            x = (np.arange(len(r["mean"])) + 1) * w
            mean, half = np.array(r["mean"]), np.array(r[band])
            n = len(r["runs"])
            ax.plot(x, mean, label=f"{LABEL[variant]} ({n} seed{'s' if n != 1 else ''})")
            ax.fill_between(x, mean - half, mean + half, alpha=0.25)
        ax.axhline(THRESHOLD, color="grey", lw=0.8, ls="--")
        ax.set_xlabel("training episodes")
        ax.set_title(f"Rainbow online: {title}", fontsize=10)
        ax.legend()
    axes[0].set_ylabel(f"dense return (mean of {w} episodes)")
    fig.tight_layout()
    fig.savefig(results / "rl-online.png", dpi=120)
    plt.close(fig)
    step = max(1, 500 // w)
    points = list(range(step - 1, len(next(iter(result["variants"].values()))["mean"]), step))
    lines = ["# Online RL: Rainbow, vanilla / random / Social-NCE", "", f"Made by `{command}`.", "",
             "Dense return per training episode (mean over windows of "
             f"{w} episodes), mean ± 95 % Student-t half-width over seeds:", "",
             "| episodes | " + " | ".join(LABEL[v] for v in result["variants"]) + " |",
             "|---|" + "---|" * len(result["variants"])]
    def cell(r: dict, i: int) -> str:  # one seed has no interval
        return f"{r['mean'][i]:.3f}" + (f" ± {r['ci95'][i]:.3f}" if len(r["runs"]) > 1 else "")

    for i in points:
        lines.append(f"| {(i + 1) * w} | " + " | ".join(cell(r, i) for r in result["variants"].values()) + " |")
    seeds = min(len(r["runs"]) for r in result["variants"].values())
    final = result.get("final_episodes", min(FINAL, result["episodes"]))
    lines += ["", f"Final score: each run's mean dense return over its final {final} episodes (the one final window "
              "of the claims and the differences below), mean ± 95 % Student-t half-width and ± 1 SD over seeds:", "",
              "| variant | seeds | final score | 95 % half-width | SD |", "|---|---|---|---|---|"]
    for variant, r in result["variants"].items():
        lines.append(f"| {LABEL[variant]} | {len(r['runs'])} | {r['final_mean']:.3f} | {r['final_ci95']:.3f} | "
                     f"{r.get('final_sd', 0.0):.3f} |")
    lines += ["", "Claims of the paper, tested" + (" (on one seed: an observation, not a test)" if seeds < 2 else "")
              + " (**holds** only where the 95 % interval says so):", ""]
    for c in result["claims"]:
        lines.append(f"- {c['claim']}: **{c['verdict']}** ({_measured(c['measured'])})")
    lines += ["", "Chosen agents (best validation dense return) on the test cases, mean ± 95 % Student-t half-width "
              "over seeds:", "",
              "| variant | seeds | success | collision | nav time (s) | reward | dense reward |",
              "|---|---|---|---|---|---|---|"]
    for variant, r in result["variants"].items():
        t, half = r["test"], r.get("test_ci95", {})
        n = len(r.get("test_per_seed", {}).get("success_rate", r["runs"]))
        cells = ["-" if t[k] is None else f"{t[k]:.3f}" + (f" ± {half[k]:.3f}" if n > 1 and half.get(k) is not None
                                                            else "") for k in TEST_KEYS]
        lines.append(f"| {LABEL[variant]} | {n} | " + " | ".join(cells) + " |")
    if result.get("differences"):
        lines += ["", "Against vanilla (difference of the means over seeds, Welch 95 % interval):", "",
                  "| variant | of | difference | 95 % interval |", "|---|---|---|---|"]
        for d in result["differences"]:
            lines.append(f"| {LABEL[d['variant']]} | {d['of']} | {d['difference']:+.3f} | "
                         f"[{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}] |")
    md = results / "rl-online.md"
    md.write_text("\n".join(lines) + "\n")
    (results / "rl-online.json").write_text(json.dumps({"command": command, **result}, indent=2) + "\n")
    return md


def _measured(m: dict) -> str:
    """What a claim's test measured, in words."""
    if "difference" in m:
        return f"random - vanilla {m['difference']:+.3f}, Welch 95 % [{m['ci95'][0]:+.3f}, {m['ci95'][1]:+.3f}]"
    if m["reaches_at"] is None:
        said = f"{LABEL[m['variant']]}'s mean curve never reaches {THRESHOLD} in the run"
    else:
        said = (f"{LABEL[m['variant']]}'s mean curve first reaches {THRESHOLD} in the window ending at episode "
                f"{m['reaches_at']}")
    at = m["bound_reaches_at"]
    return said + f"; its 95 % {m['bound']} bound " + ("never does" if at is None else f"first does at episode {at}")


# ---------------------------------------------------------------------------------------- command
def run_name(variant: str, seed: int, episodes: int, updates_per_step: int = 1) -> str:
    """A run's directory name: its variant, seed, episodes and (when not 1) updates per environment step."""
    return f"{variant}_s{seed}_e{episodes}" + (f"_ups{updates_per_step}" if updates_per_step != 1 else "")


def train_command(variant: str, seed: int, episodes: int, out: Path, eval_episodes: int,
                  sim_config: Path | None, updates_per_step: int = 1) -> list[str]:
    cmd = [sys.executable, "-m", "snce_nav.cli.main", "train-rainbow", "--snce", variant, "--seed", str(seed),
           "--episodes", str(episodes), "--updates-per-step", str(updates_per_step), "--out", str(out), "--no-progress",
           "--val-episodes", str(min(100, eval_episodes)), "--test-episodes", str(eval_episodes),
           "--val-every", str(min(500, episodes)), "--checkpoint-every", str(min(250, episodes))]
    return cmd + (["--sim-config", str(sim_config)] if sim_config is not None else [])


def reproduce_rl_online(args: ReproduceArgs, ray: str | None = None) -> int:
    """The rl-online experiment with ``reproduce``'s options (seeds, jobs, runs, results, eval_episodes)."""
    episodes, seeds, ups = int(args.rl_episodes), list(args.seeds), int(args.rl_updates_per_step)
    if ups < 1:
        raise ValueError(f"--rl-updates-per-step must be at least 1, got {ups}")
    variants = list(args.rl_variants or VARIANTS)
    sim_config = Path(args.rl_sim_config) if args.rl_sim_config else None
    root = Path(args.runs) / "rl-online"
    dirs = {v: [root / run_name(v, s, episodes, ups) for s in seeds] for v in variants}
    saved = Path(args.results) / "runs" / "rl-online"
    if not args.report_only:
        jobs = [(d.name, train_command(v, s, episodes, d, args.eval_episodes, sim_config, ups), d)
                for v in variants for s, d in zip(seeds, dirs[v])]
        # a finished run's result is copied at once (a study cut short keeps what it did), and all again after
        run_all(jobs, args.jobs, ray, on_done=lambda job: save_result(None, saved / f"{job.name}.json",
                                                                        run_result(job.out, episodes)))
        for d in (d for v in variants for d in dirs[v]):
            save_result(None, saved / f"{d.name}.json", run_result(d, episodes))
    loaded = saved_results(saved, [d.name for v in variants for d in dirs[v]])
    runs = {v: [loaded[d.name] for d in dirs[v]] for v in variants}
    command = (f"snce-nav reproduce rl-online --rl-episodes {episodes} --seeds {' '.join(map(str, seeds))}"
               + (f" --rl-updates-per-step {ups}" if ups != 1 else "")
               + (f" --rl-variants {' '.join(variants)}" if args.rl_variants else "")
               + (f" --rl-sim-config {sim_config}" if sim_config else "")
               + (f" --eval-episodes {args.eval_episodes}" if args.eval_episodes != 500 else "")
               + (f" --results {args.results}" if args.results != "docs/results" else ""))
    return show_report(write_report(analyse(runs, episodes), command, Path(args.results)), args.results, args.index)


__all__ = ["FAILS", "FINAL", "HOLDS", "IN_MEANS", "LABEL", "TEST_KEYS", "THRESHOLD", "VARIANTS", "WINDOW", "analyse",
           "first_reaching", "reproduce_rl_online", "run_curve", "run_name", "run_result", "spread", "train_command",
           "verdict", "write_report"]
