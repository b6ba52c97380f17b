"""``snce-nav reproduce rl-online``: the paper's online RL curves, vanilla / random / Social-NCE Rainbow.

Every (variant, seed) is one ``snce-nav train-rainbow`` run in ``<runs>/rl-online/<variant>_s<seed>_e<E>``,
``--jobs`` at a time (``reproduce``'s runner: one torch thread each). A run with a ``run.json`` is done and
reused; an unfinished one resumes from its own ``state.pt``, so an interrupted study resumes. Then:

- the curve of each run: its per-episode dense return (log.jsonl), averaged over windows of
  ``WINDOW`` episodes; per variant the mean over seeds with a 95 % Student-t interval, drawn shaded
  (``<results>/rl-online.png``) and tabulated every 500 episodes (``rl-online.md``, numbers in ``.json``);
- the paper's claims, each tested and stated as holding or not: Social-NCE's mean curve reaches 0.6 before
  2,000 episodes, vanilla's not before 4,000, and random negatives bring no significant gain over vanilla
  (Welch interval of the difference of the final 500 episodes' means over seeds includes 0 or is below);
- success / collision / time / reward of each run's chosen agent on the test cases (its model card).

Each run's curve and run.json are saved to ``<results>/runs/rl-online/<run>.json``; the report is computed
from those files, and ``--report-only`` recomputes it from them alone, without the runs.

``snce-nav reproduce rl-offline`` (``reproduce_rl_offline``): the paper's offline dataset (an online vanilla
run of ``--rl-episodes`` recorded with ``--record-bag``, and ``--rl-explore-episodes`` free-exploration
episodes, ``rainbow-explore``, of its checkpoints at 5, 10, 30 and 50 % of the run: 500 / 1k / 3k / 5k of
10k), offline Rainbow (``train-rainbow-offline``, lambda 0.1) on 100 / 50 / 25 / 10 % of its episodes per
variant and seed, and the normalized score 100 (score - random) / (online best - random) of the test dense
returns next to the paper's, with intervals over seeds, Welch differences to vanilla and the paper's claims
tested (``rl-offline.md``, ``.json``, ``.png``). Each run's ``run.json`` (and the online run's, and the random
actions' test metrics) is copied to ``<results>/runs/rl-offline/``; ``--report-only`` recomputes the report
from those files alone.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

VARIANTS = ("none", "random", "social")
LABEL = {"none": "Vanilla", "random": "Random", "social": "Social-NCE"}
WINDOW = 100  # episodes per point of a curve
THRESHOLD = 0.6  # the paper's reward level
PAPER = {"social_before": 2000, "vanilla_after": 4000}  # episodes to reach 0.6 (paper, online RL figure)
FINAL = 500  # episodes whose mean is each run's final score
TEST_KEYS = ("success_rate", "collision_rate", "nav_time", "reward_mean", "dense_reward_mean")


# ---------------------------------------------------------------------------------------- statistics
def student_t_quantile(p: float, df: int) -> float:
    """The p-quantile (p > 0.5) of Student's t with ``df`` degrees of freedom, by bisection on its CDF
    (Simpson's rule on the density; exact to ~1e-9 for the levels used here)."""
    log_c = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)

    def cdf(x: float) -> float:
        n = 2000
        xs = np.linspace(0.0, x, n + 1)
        f = np.exp(log_c - (df + 1) / 2 * np.log1p(xs * xs / df))
        return 0.5 + (x / n / 3) * (f[0] + f[-1] + 4 * f[1:-1:2].sum() + 2 * f[2:-1:2].sum())

    lo, hi = 0.0, 1000.0
    for _ in range(100):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if cdf(mid) < p else (lo, mid)
    return (lo + hi) / 2


def mean_interval(values: np.ndarray, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Mean over the first axis (seeds) and the half-width of its Student-t interval (0 for one seed)."""
    values = np.asarray(values, dtype=float)
    n = values.shape[0]
    mean = values.mean(0)
    if n < 2:
        return mean, np.zeros_like(mean)
    half = student_t_quantile(0.5 + level / 2, n - 1) * values.std(0, ddof=1) / math.sqrt(n)
    return mean, half


def welch_interval(a: np.ndarray, b: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """Difference of means a - b and its Welch interval (Welch-Satterthwaite degrees of freedom)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    diff = float(a.mean() - b.mean())
    if va + vb == 0:
        return diff, diff, diff
    df = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
    half = student_t_quantile(0.5 + level / 2, max(1, int(round(df)))) * math.sqrt(va + vb)
    return diff, diff - half, diff + half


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
    out: dict[str, Any] = {"window": w, "episodes": episodes, "variants": {}}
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
            "reaches_threshold_at": first_reaching(mean, THRESHOLD, w),
            "final_mean": float(final_mean), "final_ci95": float(final_half),
            "final_per_seed": finals[variant].tolist(),
            "test": {k: float(np.mean(vals)) if vals else None for k, vals in per_seed.items()},
            "test_ci95": {k: float(mean_interval(np.array(vals))[1]) if vals else None for k, vals in per_seed.items()},
            "test_per_seed": per_seed,
        }
    v = out["variants"]
    claims = []
    if "social" in v:
        at = v["social"]["reaches_threshold_at"]
        claims.append({"claim": f"Social-NCE reaches {THRESHOLD} in < {PAPER['social_before']} episodes",
                       "holds": at is not None and at < PAPER["social_before"], "measured": at})
    if "none" in v:
        at = v["none"]["reaches_threshold_at"]
        claims.append({"claim": f"vanilla needs > {PAPER['vanilla_after']} episodes to reach {THRESHOLD}",
                       "holds": at is None or at > PAPER["vanilla_after"], "measured": at})
    if "none" in v and "random" in v and len(finals["none"]) > 1 and len(finals["random"]) > 1:
        diff, lo, hi = welch_interval(finals["random"], finals["none"])
        claims.append({"claim": "random negatives: no significant gain over vanilla (final episodes)",
                       "holds": lo <= 0.0, "measured": {"difference": diff, "ci95": [lo, hi]}})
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


# ---------------------------------------------------------------------------------------- report
def write_report(result: dict[str, Any], command: str, results: Path) -> Path:
    """rl-online.md (table, claims, commands), .json (every number) and .png (curves with shaded intervals)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results.mkdir(parents=True, exist_ok=True)
    w = result["window"]
    fig, ax = plt.subplots(figsize=(7, 4))
    for variant, r in result["variants"].items():
        x = (np.arange(len(r["mean"])) + 1) * w
        mean, half = np.array(r["mean"]), np.array(r["ci95"])
        n = len(r["runs"])
        ax.plot(x, mean, label=f"{LABEL[variant]} ({n} seed{'s' if n != 1 else ''})")
        ax.fill_between(x, mean - half, mean + half, alpha=0.25)
    ax.axhline(THRESHOLD, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("training episodes")
    ax.set_ylabel(f"dense return (mean of {w} episodes)")
    ax.set_title("Rainbow online: mean and 95 % interval over seeds")
    ax.legend()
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
    lines += ["", "Claims of the paper, tested" + (" (on one seed: an observation, not a test)" if seeds < 2 else "")
              + ":", ""]
    for c in result["claims"]:
        m = c["measured"]
        if m is None:
            measured = f"the mean curve never reaches {THRESHOLD} in the run"
        elif isinstance(m, dict):
            measured = f"random - vanilla {m['difference']:+.3f}, Welch 95 % [{m['ci95'][0]:+.3f}, {m['ci95'][1]:+.3f}]"
        else:
            measured = f"the mean curve first reaches {THRESHOLD} in the window ending at episode {m}"
        lines.append(f"- {c['claim']}: **{'holds' if c['holds'] else 'does not hold'}** ({measured})")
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


# ---------------------------------------------------------------------------------------- command
def train_command(variant: str, seed: int, episodes: int, out: Path, eval_episodes: int,
                  sim_config: Path | None) -> list[str]:
    cmd = [sys.executable, "-m", "snce_nav.cli.main", "train-rainbow", "--snce", variant, "--seed", str(seed),
           "--episodes", str(episodes), "--out", str(out), "--no-progress",
           "--val-episodes", str(min(100, eval_episodes)), "--test-episodes", str(eval_episodes),
           "--val-every", str(min(500, episodes)), "--checkpoint-every", str(min(250, episodes))]
    return cmd + (["--sim-config", str(sim_config)] if sim_config is not None else [])


def reproduce_rl_online(ns: argparse.Namespace) -> int:
    """The rl-online experiment with ``reproduce``'s options (seeds, jobs, runs, results, eval_episodes)."""
    from snce_nav.learn.reproduce import _inside, run_all, write_index

    episodes, seeds = int(ns.rl_episodes), list(ns.seeds)
    variants = list(ns.rl_variants or VARIANTS)
    sim_config = Path(ns.rl_sim_config) if ns.rl_sim_config else None
    root = Path(ns.runs) / "rl-online"
    dirs = {v: [root / f"{v}_s{s}_e{episodes}" for s in seeds] for v in variants}
    saved = Path(ns.results) / "runs" / "rl-online"
    if not ns.report_only:
        jobs = [(d.name, train_command(v, s, episodes, d, ns.eval_episodes, sim_config), d)
                for v in variants for s, d in zip(seeds, dirs[v])]
        run_all(jobs, ns.jobs, ns.ray)
        for d in (d for v in variants for d in dirs[v]):
            _save_result(None, saved / f"{d.name}.json", run_result(d, episodes))
    loaded = saved_results(saved, [d.name for v in variants for d in dirs[v]])
    runs = {v: [loaded[d.name] for d in dirs[v]] for v in variants}
    command = (f"snce-nav reproduce rl-online --rl-episodes {episodes} --seeds {' '.join(map(str, seeds))}"
               + (f" --rl-variants {' '.join(variants)}" if ns.rl_variants else "")
               + (f" --rl-sim-config {sim_config}" if sim_config else "")
               + (f" --eval-episodes {ns.eval_episodes}" if ns.eval_episodes != 500 else "")
               + (f" --results {ns.results}" if ns.results != "docs/results" else ""))
    md = write_report(analyse(runs, episodes), command, Path(ns.results))
    print(md.read_text())
    if _inside(Path(ns.results), Path(ns.index)):
        print(f"wrote {write_index(Path(ns.index), ns.index)}", flush=True)
    return 0


__all__ = ["analyse", "mean_interval", "reproduce_rl_online", "student_t_quantile", "welch_interval"]


# ---------------------------------------------------------------------------------------- offline
FRACTIONS = (1.0, 0.5, 0.25, 0.1)  # share of the dataset's experiences (paper: 100 / 50 / 25 / 10 %)
CHECKPOINT_SHARES = (0.05, 0.1, 0.3, 0.5)  # the exploring checkpoints, as shares of the online run (500 ... 5000 of 10k)
PAPER_OFFLINE = {"none": (80.1, 75.2, 53.2, 14.4), "random": (81.3, 71.5, 51.7, 7.0),
                 "social": (91.6, 84.6, 79.2, 69.0)}  # normalized score at 100 / 50 / 25 / 10 % (paper)


class RandomActions:
    """A uniformly random one of the 81 actions at every step (the normalized score's 0)."""

    name = "random-actions"
    privileged = False

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, config, batch_size: int) -> None:
        pass

    def act(self, obs) -> np.ndarray:
        from snce_nav.policies.sarl import NUM_ACTIONS
        from snce_nav.rl.rainbow import world_actions

        index = self.rng.integers(NUM_ACTIONS, size=obs.batch_size)
        return np.where(obs.active[:, None], world_actions(index, obs.robot_pos, obs.robot_goal, obs.robot_v_pref), 0.0)


def normalized(score: float, random: float, best: float) -> float:
    """100 (score - random) / (online best - random)."""
    return 100.0 * (score - random) / (best - random)


def _cli() -> list[str]:
    return [sys.executable, "-m", "snce_nav.cli.main"]


def reproduce_rl_offline(ns: argparse.Namespace) -> int:
    """The rl-offline experiment: the dataset (an online vanilla run recorded, then free exploration of
    four of its checkpoints), offline Rainbow on shares of it, normalized scores against the paper's."""
    from snce_nav.eval.metrics import summarize
    from snce_nav.eval.runner import run_episodes
    from snce_nav.jobs.runner import Job, run_jobs
    from snce_nav.learn.reproduce import run_all
    from snce_nav.sim.config import Phase, SimConfig, phase_seeds

    online_episodes, explore, updates = int(ns.rl_episodes), int(ns.rl_explore_episodes), int(ns.rl_updates)
    seeds, variants = list(ns.seeds), list(ns.rl_variants or VARIANTS)
    sim_flags = ["--sim-config", ns.rl_sim_config] if ns.rl_sim_config else []
    root = Path(ns.runs) / "rl-offline"
    data = root / f"data_e{online_episodes}_x{explore}"
    every = max(1, online_episodes // 20)
    online = root / f"online_e{online_episodes}"
    evals = ["--val-episodes", str(min(100, ns.eval_episodes)), "--test-episodes", str(ns.eval_episodes)]
    # the exploring checkpoints (episodes), each once (tiny runs round several shares to the same one)
    ks = sorted({max(every, int(round(share * online_episodes / every)) * every) for share in CHECKPOINT_SHARES})
    # seed by seed, so a sweep cut short still has whole tables over its first seeds
    names = {(v, f, s): f"{v}_n{int(f * 100)}_s{s}_u{updates}" for s in seeds for f in FRACTIONS for v in variants}
    random_name = f"random_actions_test{ns.eval_episodes}"
    if ns.report_only:
        return _offline_report(ns, names, online.name, random_name, ks)
    run_all([(online.name, _cli() + ["train-rainbow", "--snce", "none", "--seed", "0", "--episodes",
                                     str(online_episodes), "--out", str(online), "--record-bag", str(data / "online"),
                                     "--val-every", str(every), "--no-progress", *evals, *sim_flags], online)],
            1, ns.ray)
    bags = sorted((data / "online").iterdir())
    collects = [Job(f"explore_{k:05d}", _cli() + [
        "collect", "--policy", "rainbow-explore", "--checkpoint", str(online / "candidates" / f"episode_{k:05d}.pt"),
        "--episodes", str(explore), "--phase", "train", "--seed-offset", str(2000 + online_episodes + i * explore),
        "--out", str(data / f"explore_{k:05d}"), "--no-progress", *sim_flags], data / f"explore_{k:05d}",
        done="metadata.yaml", log_name="collect.log", fresh=True) for i, k in enumerate(ks)]
    run_jobs(collects, ns.jobs, ns.ray)
    bags += [c.out for c in collects]
    jobs = [(n, _cli() + ["train-rainbow-offline", "--data", *map(str, bags), "--snce", v, "--fraction", str(f),
                          "--seed", str(s), "--updates", str(updates), "--val-every", str(max(1, updates // 10)),
                          "--out", str(root / n), "--cache", str(data / "cache"), "--no-progress", *evals], root / n)
            for (v, f, s), n in names.items()]
    run_all(jobs, ns.jobs, ns.ray)
    saved = Path(ns.results) / "runs" / "rl-offline"
    for n in [online.name, *names.values()]:
        _save_result(root / n / "run.json", saved / f"{n}.json")
    config = SimConfig() if not ns.rl_sim_config else _sim_config(Path(ns.rl_sim_config))
    random_metrics = summarize(run_episodes(RandomActions(), config, phase_seeds(Phase.TEST, ns.eval_episodes)))
    random_metrics.pop("per_episode", None)
    _save_result(None, saved / f"{random_name}.json", {"name": random_name, "policy": RandomActions.name,
                                                          "seed": 0, "metrics": {"test": random_metrics}})
    return _offline_report(ns, names, online.name, random_name, ks)


def _save_result(run_json: Path | None, path: Path, data: dict | None = None) -> None:
    """Copy a run's run.json (or write ``data``) to the results, refusing to replace a different one."""
    from snce_nav.learn.reproduce import portable

    text = json.dumps(portable(json.loads(run_json.read_text()) if data is None else data), indent=1) + "\n"
    if path.is_file() and portable(json.loads(path.read_text())) != json.loads(text):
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


def _test_metrics(result: dict) -> dict:
    """The test metrics of a saved result (one test phase per run)."""
    return next(v for k, v in result["metrics"].items() if k.startswith("test"))


OFFLINE_KEYS = ("success_rate", "collision_rate", "nav_time", "dense_reward_mean")
SHARES = tuple(str(int(f * 100)) for f in FRACTIONS)  # the report's keys of FRACTIONS: "100", "50", "25", "10"


def _offline_report(ns: argparse.Namespace, names: dict, online_name: str, random_name: str, ks: list[int]) -> int:
    """rl-offline.{md,json,png} from the saved results alone (``<results>/runs/rl-offline/``)."""
    from snce_nav.learn.reproduce import _inside, write_index

    results = Path(ns.results)
    loaded = saved_results(results / "runs" / "rl-offline", [online_name, random_name, *names.values()])
    seeds = sorted({s for _, _, s in names})
    variants = list(dict.fromkeys(v for v, _, _ in names))
    random_score = _test_metrics(loaded[random_name])["dense_reward_mean"]
    online = _test_metrics(loaded[online_name])
    best = online["dense_reward_mean"]
    result: dict[str, Any] = {"random_score": random_score, "online_best_score": best,
                              "online_best": {k: online[k] for k in OFFLINE_KEYS}, "seeds": seeds,
                              "variants": {}, "differences": [], "claims": []}
    for v in variants:
        row = {}
        for f, key in zip(FRACTIONS, SHARES):
            cards = [loaded[names[v, f, s]] for s in seeds]
            tests = [_test_metrics(c) for c in cards]
            scores = np.array([normalized(t["dense_reward_mean"], random_score, best) for t in tests])
            mean, half = mean_interval(scores[:, None])
            raw = {k: np.array([t[k] for t in tests], dtype=float) for k in OFFLINE_KEYS}
            row[key] = {
                "validation": {  # what choosing on validation did: the chosen candidate against the last one
                    "chosen_update": [c["chosen"]["update"] for c in cards],
                    "chosen_dense_return": [c["chosen"]["dense_reward_mean"] for c in cards],
                    "last_dense_return": [c["validation"][-1]["dense_reward_mean"] for c in cards]},
                "runs": [names[v, f, s] for s in seeds], "scores": scores.tolist(), "mean": float(mean[0]),
                "ci95": float(half[0]), "test": {k: float(x.mean()) for k, x in raw.items()},
                "test_ci95": {k: float(mean_interval(x[:, None])[1][0]) for k, x in raw.items()},
                "test_per_seed": {k: x.tolist() for k, x in raw.items()}}
        result["variants"][v] = row
    if "none" in variants and len(seeds) > 1:
        for v in (x for x in variants if x != "none"):
            for i, key in enumerate(SHARES):
                diff, lo, hi = welch_interval(np.array(result["variants"][v][key]["scores"]),
                                              np.array(result["variants"]["none"][key]["scores"]))
                paper = PAPER_OFFLINE[v][i] - PAPER_OFFLINE["none"][i]
                result["differences"].append({"variant": v, "data": key, "difference": diff, "ci95": [lo, hi],
                                              "paper": round(paper, 1)})
        by = {(d["variant"], d["data"]): d for d in result["differences"]}
        if "social" in variants:
            above = [k for k in SHARES if by["social", k]["ci95"][0] > 0]
            result["claims"].append({"claim": "Social-NCE scores above vanilla at every share of the data",
                                     "holds": len(above) == 4, "measured": {"significant_at": above}})
            gaps = [by["social", k]["difference"] for k in SHARES]
            result["claims"].append({"claim": "Social-NCE's lead over vanilla is larger with 10 % of the data than "
                                              "with all of it (paper: +54.6 against +11.5 points)",
                                     "holds": bool(gaps[3] > gaps[0]), "measured": {"differences": gaps}})
        if "random" in variants:
            gain = [k for k in SHARES if by["random", k]["ci95"][0] > 0]
            result["claims"].append({"claim": "random negatives bring no significant gain over vanilla",
                                     "holds": not gain, "measured": {"significant_at": gain}})
    command = (f"snce-nav reproduce rl-offline --rl-episodes {ns.rl_episodes} --rl-explore-episodes "
               f"{ns.rl_explore_episodes} --rl-updates {ns.rl_updates} --seeds {' '.join(map(str, seeds))}"
               + (f" --rl-variants {' '.join(variants)}" if ns.rl_variants else "")
               + (f" --rl-sim-config {ns.rl_sim_config}" if ns.rl_sim_config else "")
               + (f" --eval-episodes {ns.eval_episodes}" if ns.eval_episodes != 500 else "")
               + (f" --results {ns.results}" if ns.results != "docs/results" else ""))
    md = _write_offline_report(result, command, ks, results)
    print(md.read_text())
    if _inside(results, Path(ns.index)):
        print(f"wrote {write_index(Path(ns.index), ns.index)}", flush=True)
    return 0


def _write_offline_report(result: dict[str, Any], command: str, ks: list[int], results: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shares = SHARES
    n = len(result["seeds"])
    pm = (lambda m, h, d: f"{m:.{d}f} ± {h:.{d}f}") if n > 1 else (lambda m, h, d: f"{m:.{d}f}")
    lines = ["# Offline RL: Rainbow from a fixed dataset", "", f"Made by `{command}` (`--report-only` "
             "recomputes it from the run results in `runs/rl-offline/`).", "",
             "Dataset: the episodes of an online vanilla run (recorded as it trained) and free-exploration episodes "
             f"of each of its checkpoints after {', '.join(map(str, ks))} episodes. Each run trains on a random share "
             "of the dataset's episodes and is scored by the test dense return of its agent chosen on validation. "
             "Normalized score = 100 (score - random) / (online best - random), with random = uniformly random "
             f"actions ({result['random_score']:.3f}) and online best = the online run's chosen agent "
             f"({result['online_best_score']:.3f}; success {result['online_best']['success_rate']:.3f}, collision "
             f"{result['online_best']['collision_rate']:.3f}). Mean" + (" ± 95 % Student-t half-width" if n > 1
                                                                          else "")
             + f" over {n} seed{'s' if n != 1 else ''}, the paper's in brackets:", "",
             "| variant | " + " | ".join(f"{s} %" for s in shares) + " |", "|---|" + "---|" * len(shares)]
    for v, row in result["variants"].items():
        lines.append(f"| {LABEL[v]} | " + " | ".join(
            f"{pm(row[s]['mean'], row[s]['ci95'], 1)} ({p})" for s, p in zip(shares, PAPER_OFFLINE[v]))
            + " |")
    if result["differences"]:
        lines += ["", "Against vanilla, normalized points (difference of the means over seeds, Welch 95 % interval; "
                  "the paper's difference in brackets):", "",
                  "| variant | " + " | ".join(f"{s} %" for s in shares) + " |", "|---|" + "---|" * len(shares)]
        for v in (x for x in result["variants"] if x != "none"):
            ds = {d["data"]: d for d in result["differences"] if d["variant"] == v}
            lines.append(f"| {LABEL[v]} | " + " | ".join(
                f"{ds[s]['difference']:+.1f} [{ds[s]['ci95'][0]:+.1f}, {ds[s]['ci95'][1]:+.1f}] "
                f"({ds[s]['paper']:+.1f})" for s in shares) + " |")
    if result["claims"]:
        lines += ["", "Claims of the paper, tested:", ""]
        for c in result["claims"]:
            m = c["measured"]
            said = (f"significant at {', '.join(k + ' %' for k in m['significant_at']) or 'no share'}"
                    if "significant_at" in m else "differences " + ", ".join(f"{x:+.1f}" for x in m["differences"]))
            lines.append(f"- {c['claim']}: **{'holds' if c['holds'] else 'does not hold'}** ({said})")
    lines += ["", "The chosen agents on the test cases, mean" + (" ± 95 % half-width" if n > 1 else "")
              + " over seeds:", "", "| variant | data | success | collision | nav time (s) | dense return |",
              "|---|---|---|---|---|---|"]
    for v, row in result["variants"].items():
        for s in shares:
            r = row[s]
            lines.append(f"| {LABEL[v]} | {s} % | " + " | ".join(
                pm(r["test"][k], r["test_ci95"][k], 3) for k in OFFLINE_KEYS) + " |")
    lines += ["", "What choosing on validation did: dense return on the validation cases of the chosen candidate "
              "and of the last one (the end of training), mean over seeds, and the updates of the chosen ones:", "",
              "| variant | " + " | ".join(f"{s} %" for s in shares) + " |", "|---|" + "---|" * len(shares)]
    for v, row in result["variants"].items():
        cells = []
        for s in shares:
            val = row[s]["validation"]
            cells.append(f"{np.mean(val['chosen_dense_return']):.3f} / {np.mean(val['last_dense_return']):.3f} "
                         f"({', '.join(f'{u // 1000}k' for u in val['chosen_update'])})")
        lines.append(f"| {LABEL[v]} | " + " | ".join(cells) + " |")
    fig, ax = plt.subplots(figsize=(6, 4))
    x = np.array([int(s) for s in shares])
    for i, (v, row) in enumerate(result["variants"].items()):
        mean = [row[s]["mean"] for s in shares]
        half = [row[s]["ci95"] for s in shares]
        line = ax.errorbar(x * (1 + 0.03 * (i - 1)), mean, yerr=half, marker="o", capsize=3,
                           label=f"{LABEL[v]} ({n} seed{'s' if n != 1 else ''})")
        ax.plot(x, PAPER_OFFLINE[v], ls=":", marker="x", color=line[0].get_color(), label=f"{LABEL[v]}, paper")
    ax.set_xscale("log")
    ax.set_xticks(x, [f"{s} %" for s in shares])
    ax.set_xlabel("share of the dataset")
    ax.set_ylabel("normalized score")
    ax.set_title("Offline Rainbow: mean and 95 % interval over seeds")
    ax.legend(fontsize=7)
    fig.tight_layout()
    results.mkdir(parents=True, exist_ok=True)
    fig.savefig(results / "rl-offline.png", dpi=120)
    plt.close(fig)
    md = results / "rl-offline.md"
    md.write_text("\n".join(lines) + "\n")
    (results / "rl-offline.json").write_text(json.dumps({"command": command, **result}, indent=2) + "\n")
    return md


def _sim_config(path: Path):
    from snce_nav.cli.main import read_sim_config_file

    return read_sim_config_file(path)
