"""``snce-nav reproduce rl-offline``: the paper's offline dataset (an online vanilla
run of ``--rl-episodes`` recorded with ``--record-bag``, and ``--rl-explore-episodes`` free-exploration
episodes, ``rainbow-explore``, of its checkpoints at 5, 10, 30 and 50 % of the run: 500 / 1k / 3k / 5k of
10k), offline Rainbow (``train-rainbow-offline``, lambda 0.1) on 100 / 50 / 25 / 10 % of its episodes per
variant and seed, and the normalized score of the test dense returns next to the paper's, twice: 100 (score -
random) / (online best - random), the study's own, and 100 (score - random) / (SARL expert - random), whose 100
is an agent the offline runs do not exceed (as the paper's "optimal agent"); with intervals (95 % and ± 1 SD)
over seeds, Welch differences to vanilla and the paper's claims tested (``verdict``: "holds" only where an
interval says so; ``rl-offline.md``, ``.json``, ``.png``). Each run's ``run.json`` (and the online run's, and
the random actions' and the expert's test metrics) is copied to ``<results>/runs/rl-offline/``;
``--report-only`` recomputes the report from those files alone.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from snce_nav.eval.stats import mean_interval, student_t_quantile, welch_interval
from snce_nav.studies.args import ReproduceArgs
from snce_nav.studies.index import show_report
from snce_nav.studies.results import run_all, save_result, saved_results
from snce_nav.studies.rl_online import FAILS, HOLDS, LABEL, VARIANTS, spread, verdict

FRACTIONS = (1.0, 0.5, 0.25, 0.1)  # share of the dataset's experiences (paper: 100 / 50 / 25 / 10 %)
CHECKPOINT_SHARES = (0.05, 0.1, 0.3, 0.5)  # the exploring checkpoints, as shares of the online run (500 ... 5000 of 10k)
EXPERT = "sarl"  # the expert policy whose test dense return is the second normalization's 100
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
        from snce_nav.policies.rainbow_net import world_actions

        index = self.rng.integers(NUM_ACTIONS, size=obs.batch_size)
        return np.where(obs.active[:, None], world_actions(index, obs.robot_pos, obs.robot_goal, obs.robot_v_pref), 0.0)


def normalized(score: float, random: float, best: float) -> float:
    """100 (score - random) / (online best - random)."""
    return 100.0 * (score - random) / (best - random)


def contrast_interval(groups: list[np.ndarray], weights: list[float], level: float = 0.95) -> tuple[float, float,
                                                                                                    float]:
    """sum_i w_i mean(groups[i]) of independent groups and its Welch interval (Welch-Satterthwaite degrees of
    freedom, rounded as ``welch_interval``'s): e.g. a difference of two differences."""
    means = [float(np.mean(g)) for g in groups]
    parts = [w * w * np.var(g, ddof=1) / len(g) for g, w in zip(groups, weights)]
    est = float(sum(w * m for w, m in zip(weights, means)))
    var = float(sum(parts))
    if var == 0:
        return est, est, est
    df = var ** 2 / sum(p ** 2 / (len(g) - 1) for p, g in zip(parts, groups))
    half = student_t_quantile(0.5 + level / 2, max(1, int(round(df)))) * var ** 0.5
    return est, est - half, est + half


def reference_result(policy, name: str, config, episodes: int) -> dict:
    """A reference policy's test metrics as the study saves them (random actions, the expert)."""
    from snce_nav.eval.metrics import summarize
    from snce_nav.eval.rollout import run_episodes
    from snce_nav.sim.config import Phase, phase_seeds

    metrics = summarize(run_episodes(policy, config, phase_seeds(Phase.TEST, episodes)))
    metrics.pop("per_episode", None)
    return {"name": name, "policy": getattr(policy, "name", type(policy).__name__), "seed": 0,
            "metrics": {"test": metrics}}


def _cli() -> list[str]:
    return [sys.executable, "-m", "snce_nav.cli.main"]


def reproduce_rl_offline(args: ReproduceArgs, ray: str | None = None) -> int:
    """The rl-offline experiment: the dataset (an online vanilla run recorded, then free exploration of
    four of its checkpoints), offline Rainbow on shares of it, normalized scores against the paper's."""
    from snce_nav.jobs.sweep import Job, run_jobs
    from snce_nav.policies.registry import make_policy
    from snce_nav.sim.config import SimConfig

    online_episodes, explore, updates = int(args.rl_episodes), int(args.rl_explore_episodes), int(args.rl_updates)
    seeds, variants = list(args.seeds), list(args.rl_variants or VARIANTS)
    sim_flags = ["--sim-config", args.rl_sim_config] if args.rl_sim_config else []
    root = Path(args.runs) / "rl-offline"
    data = root / f"data_e{online_episodes}_x{explore}"
    every = max(1, online_episodes // 20)
    online = root / f"online_e{online_episodes}"
    evals = ["--val-episodes", str(min(100, args.eval_episodes)), "--test-episodes", str(args.eval_episodes)]
    # the exploring checkpoints (episodes), each once (tiny runs round several shares to the same one)
    ks = sorted({max(every, int(round(share * online_episodes / every)) * every) for share in CHECKPOINT_SHARES})
    # seed by seed, so a sweep cut short still has whole tables over its first seeds
    names = {(v, f, s): f"{v}_n{int(f * 100)}_s{s}_u{updates}" for s in seeds for f in FRACTIONS for v in variants}
    tnames = transition_names(args, seeds, variants, updates)
    random_name = f"random_actions_test{args.eval_episodes}"
    expert_name = f"{EXPERT}_test{args.eval_episodes}"
    if args.report_only:
        return _offline_report(args, names, online.name, (random_name, expert_name), ks, tnames)
    saved = Path(args.results) / "runs" / "rl-offline"

    def keep(job) -> None:  # a finished run's result is copied at once: a study cut short keeps what it did
        save_result(job.out / "run.json", saved / f"{job.name}.json")

    run_all([(online.name, _cli() + ["train-rainbow", "--snce", "none", "--seed", "0", "--episodes",
                                     str(online_episodes), "--out", str(online), "--record-bag", str(data / "online"),
                                     "--val-every", str(every), "--no-progress", *evals, *sim_flags], online)],
            1, ray, on_done=keep)
    bags = sorted((data / "online").iterdir())
    collects = [Job(f"explore_{k:05d}", _cli() + [
        "collect", "--policy", "rainbow-explore", "--checkpoint", str(online / "candidates" / f"episode_{k:05d}.pt"),
        "--episodes", str(explore), "--phase", "train", "--seed-offset", str(2000 + online_episodes + i * explore),
        "--out", str(data / f"explore_{k:05d}"), "--no-progress", *sim_flags], data / f"explore_{k:05d}",
        done="metadata.yaml", log_name="collect.log", fresh=True) for i, k in enumerate(ks)]
    run_jobs(collects, args.jobs, ray)
    bags += [c.out for c in collects]
    planned = sorted([(s, n, v, f, "episodes") for (v, f, s), n in names.items()]
                     + [(s, n, v, f, "transitions") for (v, f, s), n in tnames.items()], key=lambda r: r[0])
    jobs = [(n, _cli() + ["train-rainbow-offline", "--data", *map(str, bags), "--snce", v, "--fraction", str(f),
                          "--share-over", over, "--seed", str(s), "--updates", str(updates), "--val-every",
                          str(max(1, updates // 10)), "--out", str(root / n), "--cache", str(data / "cache"),
                          "--no-progress", *evals], root / n)
            for s, n, v, f, over in planned]  # seed by seed (sorted is stable: episode shares first)
    run_all(jobs, args.jobs, ray, on_done=keep)
    for n in [online.name, *names.values(), *tnames.values()]:  # again for runs finished before this session
        save_result(root / n / "run.json", saved / f"{n}.json")
    config = SimConfig() if not args.rl_sim_config else _sim_config(Path(args.rl_sim_config))
    for name, policy in ((random_name, RandomActions()), (expert_name, make_policy(EXPERT))):
        save_result(None, saved / f"{name}.json", reference_result(policy, name, config, args.eval_episodes))
    return _offline_report(args, names, online.name, (random_name, expert_name), ks, tnames)


def transition_names(args: ReproduceArgs, seeds: list[int], variants: list[str], updates: int) -> dict:
    """The runs at ``--rl-transition-shares`` (shares drawn over transitions): (variant, share, seed) -> name."""
    shares = [float(f) for f in args.rl_transition_shares]
    bad = [f for f in shares if not 0 < f <= 1]
    if bad:
        raise ValueError(f"--rl-transition-shares must be in (0, 1], got {bad[0]:g}")
    return {(v, f, s): f"{v}_t{_percent(f)}_s{s}_u{updates}" for s in seeds for f in shares for v in variants}


def _percent(share: float) -> str:
    """A transitions share as its runs' names and the report's keys write it: 0.1 -> "10"."""
    return str(int(round(share * 100)))


def _test_metrics(result: dict) -> dict:
    """The test metrics of a saved result (one test phase per run)."""
    return next(v for k, v in result["metrics"].items() if k.startswith("test"))


OFFLINE_KEYS = ("success_rate", "collision_rate", "nav_time", "dense_reward_mean")
SHARES = tuple(str(int(f * 100)) for f in FRACTIONS)  # the report's keys of FRACTIONS: "100", "50", "25", "10"


def _offline_report(args: ReproduceArgs, names: dict, online_name: str, references: tuple[str, str],
                    ks: list[int], tnames: dict | None = None) -> int:
    """rl-offline.{md,json,png} from the saved results alone (``<results>/runs/rl-offline/``)."""
    results = Path(args.results)
    random_name, expert_name = references
    tnames = tnames or {}
    loaded = saved_results(results / "runs" / "rl-offline",
                           [online_name, *references, *names.values(), *tnames.values()])
    seeds = sorted({s for _, _, s in names})
    variants = list(dict.fromkeys(v for v, _, _ in names))
    random_score = _test_metrics(loaded[random_name])["dense_reward_mean"]
    online, expert = _test_metrics(loaded[online_name]), _test_metrics(loaded[expert_name])
    best = online["dense_reward_mean"]
    result: dict[str, Any] = {"random_score": random_score, "online_best_score": best,
                              "online_best": {k: online[k] for k in OFFLINE_KEYS},
                              "expert_policy": EXPERT, "expert_score": expert["dense_reward_mean"],
                              "expert": {k: expert[k] for k in OFFLINE_KEYS}, "seeds": seeds,
                              "variants": {}, "differences": [], "claims": []}
    for v in variants:
        row = {}
        for f, key in zip(FRACTIONS, SHARES):
            cards = [loaded[names[v, f, s]] for s in seeds]
            tests = [_test_metrics(c) for c in cards]
            scores = np.array([normalized(t["dense_reward_mean"], random_score, best) for t in tests])
            mean, half = mean_interval(scores[:, None])
            by_expert = np.array([normalized(t["dense_reward_mean"], random_score, result["expert_score"])
                                  for t in tests])
            e_mean, e_half = mean_interval(by_expert[:, None])
            raw = {k: np.array([t[k] for t in tests], dtype=float) for k in OFFLINE_KEYS}
            row[key] = {
                "validation": {  # what choosing on validation did: the chosen candidate against the last one
                    "chosen_update": [c["chosen"]["update"] for c in cards],
                    "chosen_dense_return": [c["chosen"]["dense_reward_mean"] for c in cards],
                    "last_dense_return": [c["validation"][-1]["dense_reward_mean"] for c in cards]},
                "runs": [names[v, f, s] for s in seeds], "scores": scores.tolist(), "mean": float(mean[0]),
                "ci95": float(half[0]), "sd": float(spread(scores[:, None])[0]),
                "expert_normalized": {"scores": by_expert.tolist(), "mean": float(e_mean[0]),
                                      "ci95": float(e_half[0]), "sd": float(spread(by_expert[:, None])[0])},
                "test": {k: float(x.mean()) for k, x in raw.items()},
                "test_ci95": {k: float(mean_interval(x[:, None])[1][0]) for k, x in raw.items()},
                "test_per_seed": {k: x.tolist() for k, x in raw.items()}}
        result["variants"][v] = row
    if "none" in variants and len(seeds) > 1:
        for v in (x for x in variants if x != "none"):
            for i, key in enumerate(SHARES):
                diff, lo, hi = welch_interval(np.array(result["variants"][v][key]["scores"]),
                                              np.array(result["variants"]["none"][key]["scores"]))
                paper = PAPER_OFFLINE[v][i] - PAPER_OFFLINE["none"][i]
                scale = (best - random_score) / (result["expert_score"] - random_score)  # the same test, rescaled
                result["differences"].append({"variant": v, "data": key, "difference": diff, "ci95": [lo, hi],
                                              "expert_normalized": {"difference": diff * scale,
                                                                    "ci95": [lo * scale, hi * scale]},
                                              "paper": round(paper, 1)})
        result["claims"] = offline_claims(result, variants)
    if tnames:
        result["transition_shares"] = transition_shares(result, loaded, tnames)
    command = (f"snce-nav reproduce rl-offline --rl-episodes {args.rl_episodes} --rl-explore-episodes "
               f"{args.rl_explore_episodes} --rl-updates {args.rl_updates} --seeds {' '.join(map(str, seeds))}"
               + (f" --rl-variants {' '.join(variants)}" if args.rl_variants else "")
               + (f" --rl-sim-config {args.rl_sim_config}" if args.rl_sim_config else "")
               + (f" --eval-episodes {args.eval_episodes}" if args.eval_episodes != 500 else "")
               + (" --rl-transition-shares " + " ".join(f"{f:g}" for f in args.rl_transition_shares)
                  if args.rl_transition_shares else "")
               + (f" --results {args.results}" if args.results != "docs/results" else ""))
    md = _write_offline_report(result, command, ks, results)
    return show_report(md, results, args.index)


def _significance(lo: float, hi: float) -> str:
    return "above" if lo > 0 else "below" if hi < 0 else "not significant"


def transition_shares(result: dict[str, Any], loaded: dict, tnames: dict) -> list[dict]:
    """The shares drawn over transitions against the same shares drawn over episodes (normalized scores, online
    best = 100): each variant's two readings, their Welch difference, and whether Social-NCE - vanilla reads the
    same under both (the sign of its Welch 95 % interval)."""
    random_score, best = result["random_score"], result["online_best_score"]
    seeds = result["seeds"]
    rows = []
    for f in sorted({f for _, f, _ in tnames}, reverse=True):
        key = _percent(f)
        by = {}
        for v in dict.fromkeys(v for v, g, _ in tnames if g == f):
            scores = np.array([normalized(_test_metrics(loaded[tnames[v, f, s]])["dense_reward_mean"], random_score,
                                          best) for s in seeds])
            mean, half = mean_interval(scores[:, None])
            row = {"variant": v, "data": key, "runs": [tnames[v, f, s] for s in seeds], "scores": scores.tolist(),
                   "mean": float(mean[0]), "ci95": float(half[0])}
            episodes = result["variants"].get(v, {}).get(key)
            if episodes is not None and len(seeds) > 1:
                diff, lo, hi = welch_interval(scores, np.array(episodes["scores"]))
                row["minus_episodes"] = {"difference": diff, "ci95": [lo, hi]}
            by[v] = row
            rows.append(row)
        if {"social", "none"} <= set(by) and len(seeds) > 1:
            diff, lo, hi = welch_interval(np.array(by["social"]["scores"]), np.array(by["none"]["scores"]))
            against = {"difference": diff, "ci95": [lo, hi], "reads": _significance(lo, hi)}
            same = next((d for d in result["differences"] if d["variant"] == "social" and d["data"] == key), None)
            if same is not None:
                against["episodes_reads"] = _significance(*same["ci95"])
                against["same_conclusion"] = against["reads"] == against["episodes_reads"]
            by["social"]["social_minus_vanilla"] = against
    return rows


def offline_claims(result: dict[str, Any], variants: list[str]) -> list[dict]:
    """The paper's offline claims, each with its ``verdict`` (``holds`` only where the intervals say so)."""
    by = {(d["variant"], d["data"]): d for d in result["differences"]}
    claims = []
    if "social" in variants:
        above = [k for k in SHARES if by["social", k]["ci95"][0] > 0]
        ahead = [k for k in SHARES if by["social", k]["difference"] > 0]
        claims.append({"claim": "Social-NCE scores above vanilla at every share of the data",
                       "verdict": verdict(len(above) == len(SHARES), len(ahead) == len(SHARES)),
                       "measured": {"significant_at": above, "ahead_in_the_means_at": ahead}})
        gaps = [by["social", k]["difference"] for k in SHARES]
        rows = result["variants"]
        est, lo, hi = contrast_interval([np.array(rows[v][k]["scores"]) for v, k in
                                         (("social", "10"), ("none", "10"), ("social", "100"), ("none", "100"))],
                                        [1.0, -1.0, -1.0, 1.0])
        claims.append({"claim": "Social-NCE's lead over vanilla is larger with 10 % of the data than with all of it "
                                "(paper: +54.6 against +11.5 points)",
                       "verdict": verdict(lo > 0, est > 0),
                       "measured": {"differences": gaps, "lead_10_minus_lead_100": est, "ci95": [lo, hi]}})
    if "random" in variants:
        gain = [k for k in SHARES if by["random", k]["ci95"][0] > 0]
        claims.append({"claim": "random negatives bring no significant gain over vanilla",
                       "verdict": FAILS if gain else HOLDS, "measured": {"significant_at": gain}})
    for c in claims:
        c["holds"] = c["verdict"] == HOLDS
    return claims


def _said(m: dict) -> str:
    """What an offline claim's test measured, in words."""
    if "lead_10_minus_lead_100" in m:
        return ("differences " + ", ".join(f"{x:+.1f}" for x in m["differences"]) + "; 10 % minus 100 % "
                f"{m['lead_10_minus_lead_100']:+.1f}, Welch 95 % [{m['ci95'][0]:+.1f}, {m['ci95'][1]:+.1f}]")
    said = f"significant at {', '.join(k + ' %' for k in m['significant_at']) or 'no share'}"
    if "ahead_in_the_means_at" in m:
        said += f"; ahead in the means at {', '.join(k + ' %' for k in m['ahead_in_the_means_at']) or 'no share'}"
    return said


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
    expert = result["expert"]
    top = max(x for row in result["variants"].values() for r in row.values() for x in r["expert_normalized"]["scores"])
    lines += ["", f"The same scores normalized with the SARL expert (`{result['expert_policy']}`, privileged "
              f"lookahead) as 100: 100 (score - random) / (expert - random), expert = its test dense return "
              f"({result['expert_score']:.3f}; success {expert['success_rate']:.3f}, collision "
              f"{expert['collision_rate']:.3f}); the highest single run scores {top:.1f} on this scale, the paper's "
              "scores stay below its 100 (at most 91.6). A rescaling of the same numbers: every difference and claim "
              "below is the same in either. Mean"
              + (" ± 95 % Student-t half-width" if n > 1 else "") + ", the paper's in brackets:", "",
              "| variant | " + " | ".join(f"{s} %" for s in shares) + " |", "|---|" + "---|" * len(shares)]
    for v, row in result["variants"].items():
        lines.append(f"| {LABEL[v]} | " + " | ".join(
            f"{pm(row[s]['expert_normalized']['mean'], row[s]['expert_normalized']['ci95'], 1)} ({p})"
            for s, p in zip(shares, PAPER_OFFLINE[v])) + " |")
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
        lines += ["", "Claims of the paper, tested (**holds** only where the Welch 95 % intervals say so; in "
                  "normalized points, online best = 100):", ""]
        for c in result["claims"]:
            lines.append(f"- {c['claim']}: **{c['verdict']}** ({_said(c['measured'])})")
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
    if result.get("transition_shares"):
        lines += ["", "Shares drawn over transitions (`--share-over transitions`: that share of all the dataset's "
                  "transitions, from any episode) against the same share drawn over episodes, normalized score "
                  "(online best = 100), mean ± 95 % over the same seeds; Welch 95 % interval of the difference:",
                  "", "| variant | data | over episodes | over transitions | transitions - episodes | "
                  "Social-NCE - vanilla, over transitions (over episodes) |", "|---|---|---|---|---|---|"]
        for r in result["transition_shares"]:
            e = result["variants"].get(r["variant"], {}).get(r["data"])
            d, a = r.get("minus_episodes"), r.get("social_minus_vanilla")
            lines.append(
                f"| {LABEL[r['variant']]} | {r['data']} % | {pm(e['mean'], e['ci95'], 1) if e else '-'} | "
                f"{pm(r['mean'], r['ci95'], 1)} | "
                + (f"{d['difference']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]" if d else "-") + " | "
                + (f"{a['difference']:+.1f} [{a['ci95'][0]:+.1f}, {a['ci95'][1]:+.1f}]: {a['reads']}" if a else "")
                + (f" ({a['episodes_reads']}; same conclusion: {'yes' if a['same_conclusion'] else 'no'})"
                   if a and "episodes_reads" in a else "") + " |")
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), sharex=True)
    x = np.array([int(s) for s in shares])
    for (i, j), ax in np.ndenumerate(axes):
        get = (lambda r: r) if i == 0 else (lambda r: r["expert_normalized"])
        for k, (v, row) in enumerate(result["variants"].items()):
            mean = [get(row[s])["mean"] for s in shares]
            half = [get(row[s])["ci95" if j == 0 else "sd"] for s in shares]
            line = ax.errorbar(x * (1 + 0.03 * (k - 1)), mean, yerr=half, marker="o", capsize=3,
                               label=f"{LABEL[v]} ({n} seed{'s' if n != 1 else ''})")
            ax.plot(x, PAPER_OFFLINE[v], ls=":", marker="x", color=line[0].get_color(), label=f"{LABEL[v]}, paper")
        ax.set_xscale("log")
        ax.set_xticks(x, [f"{s} %" for s in shares])
        ax.set_xlabel("share of the dataset's episodes")
        ax.set_ylabel("normalized score, " + ("online best = 100" if i == 0 else "SARL expert = 100"))
        ax.set_title("Offline Rainbow: mean " + ("and 95 % interval" if j == 0 else "± 1 SD (the paper's shading)")
                     + " over seeds", fontsize=10)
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
    from snce_nav.flags import read_sim_config_file

    return read_sim_config_file(path)


__all__ = ["CHECKPOINT_SHARES", "EXPERT", "FRACTIONS", "OFFLINE_KEYS", "PAPER_OFFLINE", "SHARES", "RandomActions",
           "contrast_interval", "normalized", "offline_claims", "reference_result", "reproduce_rl_offline",
           "transition_names", "transition_shares"]
