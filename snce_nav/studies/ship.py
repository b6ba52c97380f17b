"""``snce-nav ship NAME``: the shipped policy of a kind, chosen on validation among every committed candidate.

A shipped name (``bc-snce``, ``bc-vanilla``, ``bc-random``, ``rainbow``, ``rainbow-snce``) stands for the best
agent of its kind that the project has trained, by one rule for every kind:

    the lowest validation collision rate, then the highest validation reward (CrowdNav's discounted return),
    then the source's name (so that the ranking is the same on every machine).

The candidates are every checkpoint whose validation figures a committed result records (under
``docs/results``), and the checkpoint shipped now (evaluated here on the same validation cases):

- imitation (``bc-*``, method vanilla / random / social): every train-bc run evaluated on the validation
  cases (each of its evaluated checkpoints), and every stage of every train-dagger run; on the first 500
  validation cases of the default simulator;
- Rainbow (``rainbow``: ``--snce none``, ``rainbow-snce``: ``--snce social``): every candidate of every online
  (train-rainbow) and offline (train-rainbow-offline) run, validated during training on the first 100
  validation cases.

The committed results keep figures, not weights. Going down the ranking, a candidate counts when its
weights are on this machine and score on its validation cases exactly as its result records (they are
measured again: weights made again on another machine, whose CPU kernels give other floats, or left by
another run are not the candidate's). Choosing the best of hundreds on 500 (or 100) cases favours the
luckiest, so the first ``--confirm`` (5) that count are scored on the rest of the 1,000 validation cases,
which no candidate was chosen on, and the one with the lowest collision rate over all of them, then the
highest reward, ships. The better-ranked candidates passed over are named in the card, each with why, and
printed with the command that makes them; when none counts, nothing is shipped. The chosen one is copied to
``snce_nav/checkpoints`` and evaluated once on the 500 test cases, as ``snce-nav evaluate --policy NAME``
does; its model card records the rule, the number of candidates, the confirmation, the passed-over ones,
the runners-up, the command that made it and the test figures. ``--dry-run`` prints the ranking only;
``--table`` the shipped kinds' cards.
"""
from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import shutil
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Iterator

from snce_nav.errors import SnceNavError
from snce_nav.policies.registry import CHECKPOINT_DIR
from snce_nav.sim.config import SEED_OFFSETS, Phase, SimConfig, phase_seeds

RULE = ("lowest validation collision rate, then highest validation reward (CrowdNav's discounted return), then the "
        "source's name; among every checkpoint with committed validation figures and the one shipped before; of the "
        "first 5 in that order whose weights are on this machine and score on validation as recorded, the one with "
        "the lowest collision rate, then highest reward, over all 1,000 validation cases (the rest of them scored "
        "now)")
KINDS = {"bc-snce": ("bc", "social"), "bc-vanilla": ("bc", "vanilla"), "bc-random": ("bc", "random"),
         "rainbow": ("rainbow", "none"), "rainbow-snce": ("rainbow", "social")}
VAL_EPISODES = {"bc": 500, "rainbow": 100}  # the validation cases each family's candidates were scored on
VAL_CASES = SEED_OFFSETS[Phase.TEST] - SEED_OFFSETS[Phase.VAL]  # 1,000: the validation seeds before the test ones
CONFIRM = 5  # candidates scored on the rest of the validation cases
RAINBOW_FILES = {"rainbow": "rainbow.pt", "rainbow-snce": "rainbow-snce.pt"}


class ShipError(SnceNavError):
    """A kind that cannot be shipped here (no candidate, or the chosen checkpoint is not on this machine)."""


@dataclass(frozen=True)
class Candidate:
    source: str  # the committed result (a path under the results), or "shipped"
    checkpoint: str  # the weights it names, relative to the working directory
    trainer: str  # train-bc | train-dagger | train-rainbow | train-rainbow-offline | shipped
    collision: float
    reward: float
    success: float
    episodes: int
    command: str  # what made (or makes) the checkpoint

    def key(self) -> tuple:
        return (self.collision, -self.reward, self.source, self.checkpoint)


def _default_sim(config: dict | None, training_reward: bool = False) -> bool:
    """Whether a run's simulator settings are the default ones (``training_reward``: but for the reward it was
    trained on; Rainbow trains on the dense reward and is validated on the default settings)."""
    if config is None:
        return True
    if training_reward:
        config = {**config, "reward": SimConfig().reward.value}
    return SimConfig.from_dict(config) == SimConfig()


def _bc_candidates(path: str, d: dict, method: str) -> Iterator[Candidate]:
    args = d.get("args", {})
    if args.get("method") != method or not _default_sim(d.get("sim_config")):
        return
    if "stages" in d:  # train-dagger
        for s in d["stages"]:
            v = s.get("val")
            if v and v.get("episodes") == VAL_EPISODES["bc"]:
                yield Candidate(path, str(Path(args["out"]) / s["checkpoint"]), "train-dagger", v["collision"],
                                v["reward"], v["success"], v["episodes"], d.get("command", ""))
        return
    e = d.get("evaluation")
    if not isinstance(e, dict) or e.get("phase") != "val" or e.get("episodes") != VAL_EPISODES["bc"]:
        return
    trained = Path(d.get("trained_in") or args.get("out", ""))
    for c in e.get("checkpoints", []):
        yield Candidate(path, str(trained / c["checkpoint"]), "train-bc", c["collision"], c["reward"], c["success"],
                        e["episodes"], d.get("command", ""))


def _rainbow_candidates(path: str, d: dict, snce: str) -> Iterator[Candidate]:
    if "run" in d and isinstance(d["run"], dict):  # a saved online result: {"curve", "run": run.json}
        d = d["run"]
    if "rainbow" in d:  # train-rainbow-offline
        config, trainer = d["rainbow"], "train-rainbow-offline"
    else:
        config, trainer = d.get("config", {}), "train-rainbow"
    if not isinstance(config, dict) or config.get("snce") != snce or not _default_sim(d.get("sim_config"), True):
        return
    for v in d.get("validation", []):
        if config.get("val_episodes", VAL_EPISODES["rainbow"]) != VAL_EPISODES["rainbow"]:
            return
        yield Candidate(path, str(Path(config["out"]) / v["checkpoint"]), trainer, v["collision_rate"],
                        v["reward_mean"], v["success_rate"], VAL_EPISODES["rainbow"], d.get("command", ""))


def committed_candidates(name: str, results: Path) -> list[Candidate]:
    """Every candidate of ``name``'s kind that a result JSON under ``results`` records."""
    family, method = KINDS[name]
    found: list[Candidate] = []
    for p in sorted(results.rglob("*.json")):
        try:
            d = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if not isinstance(d, dict):
            continue
        rel = p.as_posix()
        here = list(_bc_candidates(rel, d, method) if family == "bc" else _rainbow_candidates(rel, d, method))
        study = _study_command(results, p)
        found += [c if c.command else replace(c, command=study) for c in here]
    return found


def _study_command(results: Path, result: Path) -> str:
    """The command of the study whose run ``result`` is (``<results>/runs/<study>/<run>.json`` ->
    ``<results>/<study>.json``'s), for a run result that records none of its own; "" when there is none."""
    report = results / f"{result.parent.name}.json"
    try:
        return str(json.loads(report.read_text()).get("command", ""))
    except (OSError, ValueError, AttributeError):
        return ""


def shipped_path(name: str, dest: Path = CHECKPOINT_DIR) -> Path:
    return dest / RAINBOW_FILES.get(name, f"{name}.pt")


def evaluate_policy(name: str, phase: str, episodes: int, checkpoint: Path | None = None,
                    first: int | None = None) -> dict[str, Any]:
    """``snce-nav evaluate --policy NAME [--checkpoint]``'s summary on the first ``episodes`` cases of ``phase``
    (from its case seed ``first`` when given)."""
    from snce_nav.eval.metrics import summarize
    from snce_nav.eval.rollout import run_episodes
    from snce_nav.policies.registry import make_policy

    records = run_episodes(make_policy(name, checkpoint), SimConfig(), phase_seeds(phase, episodes, first), phase=phase)
    return summarize(records)


def shipped_candidate(name: str, dest: Path = CHECKPOINT_DIR) -> Candidate | None:
    """The checkpoint shipped now, scored on its family's validation cases (None when there is none)."""
    path = shipped_path(name, dest)
    if not path.is_file():
        return None
    family = KINDS[name][0]
    s = evaluate_policy(name, "val", VAL_EPISODES[family], path)
    card = path.with_suffix(".json")
    command = json.loads(card.read_text()).get("command", "") if card.is_file() else ""
    return Candidate("shipped", str(path), "shipped", s["collision_rate"], s["reward_mean"], s["success_rate"],
                     VAL_EPISODES[family], command)


def ranking(name: str, results: Path, dest: Path = CHECKPOINT_DIR) -> list[Candidate]:
    """Every candidate of the kind (those under ``results`` and the one shipped in ``dest``), best first by
    ``RULE``."""
    if name not in KINDS:
        raise ShipError(f"{name}: not a shipped kind ({', '.join(KINDS)})")
    found = committed_candidates(name, results)
    now = shipped_candidate(name, dest)
    if now is not None:
        found.append(now)
    if not found:
        raise ShipError(f"{name}: no candidate with validation figures under {results}")
    return sorted(found, key=Candidate.key)


def runners_up(ranked: list[Candidate], best: Candidate, count: int = 5) -> list[dict]:
    """The ``count`` candidates ranked after ``best``, other weights than its (shipping again lists the shipped
    file, the same weights as its run's checkpoint, once)."""
    mine = _digest(best.checkpoint)
    after = (c for c in ranked[ranked.index(best) + 1:] if _digest(c.checkpoint) != mine)
    return [asdict(c) for c in itertools.islice(after, count)]


def _digest(checkpoint: str) -> str | None:
    """The weights' SHA-256 (the same weights under two names are one candidate); None if the file is not here."""
    path = Path(checkpoint)
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def _scores_as_recorded(name: str, c: Candidate) -> dict | None:
    """None when the weights at ``c.checkpoint`` give ``c``'s validation figures; else what they give."""
    if c.trainer == "shipped":  # scored here
        return None
    again = evaluate_policy(name, "val", c.episodes, Path(c.checkpoint))
    same = ((again["collision_rate"], again["success_rate"]) == (c.collision, c.success)
            and abs(again["reward_mean"] - c.reward) <= 1e-9)
    return None if same else again


def choose(name: str, ranked: list[Candidate], confirm: int = CONFIRM) -> tuple[Candidate, list[dict], list[dict]]:
    """The candidate to ship, the better-ranked ones passed over (each with why) and the confirmation.

    Going down ``ranked``, a candidate counts when its weights are on this machine and score on its validation
    cases as its result records (measured again: weights made again on another machine, whose CPU kernels
    give other floats, or left by another run are not the candidate's). The first ``confirm`` that count are
    scored on the rest of the validation cases, which no candidate was chosen on; the one with the lowest
    collision rate over all the validation cases, then the highest reward, is shipped."""
    if confirm < 1:
        raise ShipError(f"--confirm must be at least 1, got {confirm}")
    passed: list[dict] = []
    counted: list[Candidate] = []
    seen: set[str] = set()  # the same weights under two names (the shipped file and its run's) count once
    for c in ranked:
        if not Path(c.checkpoint).is_file():
            passed.append({**asdict(c), "why": "weights not on this machine"})
            continue
        digest = _digest(c.checkpoint)
        if digest in seen:
            continue
        other = _scores_as_recorded(name, c)
        if other is not None:
            passed.append({**asdict(c), "why": f"the weights there score validation collision "
                           f"{other['collision_rate']:.3f}, reward {other['reward_mean']:.4f}: not the candidate's"})
            continue
        seen.add(digest)
        counted.append(c)
        if len(counted) == confirm:
            break
    if not counted:
        best = ranked[0]
        raise ShipError(f"{name}: no candidate's weights are on this machine as their results record; the best on "
                        f"validation is {best.checkpoint} of {best.source} (collision {best.collision:.3f}, reward "
                        f"{best.reward:.4f}): make them with `{best.command}` and ship again; nothing shipped")
    confirmation = []
    for c in counted:
        rest = VAL_CASES - c.episodes
        s = evaluate_policy(name, "val", rest, Path(c.checkpoint), first=c.episodes)
        confirmation.append({**asdict(c), "confirm_cases": [c.episodes, VAL_CASES - 1],
                             "confirm_collision": s["collision_rate"], "confirm_reward": s["reward_mean"],
                             "confirm_success": s["success_rate"],
                             "all_collision": (c.collision * c.episodes + s["collision_rate"] * rest) / VAL_CASES,
                             "all_reward": (c.reward * c.episodes + s["reward_mean"] * rest) / VAL_CASES})
    pick = min(range(len(counted)), key=lambda i: (confirmation[i]["all_collision"], -confirmation[i]["all_reward"],
                                                  counted[i].key()))
    best = counted[pick]
    won = confirmation[pick]
    passed += [{**asdict(c), "why": "more collisions over all the validation cases (confirmation)"
                if confirmation[i]["all_collision"] > won["all_collision"] else
                "as few collisions, a lower reward over all the validation cases (confirmation)"}
               for i, c in enumerate(counted[:pick])]
    order = lambda d: (d["collision"], -d["reward"], d["source"], d["checkpoint"])  # noqa: E731 - Candidate.key
    passed = sorted((d for d in passed if order(d) < best.key()), key=order)  # only those ranked above it
    return best, passed, confirmation


def ship(name: str, results: Path, produced_by: str, ranked: list[Candidate] | None = None,
         dest: Path = CHECKPOINT_DIR, test_episodes: int = 500, confirm: int = CONFIRM) -> Path:
    """Ship the best candidate of ``name`` (``ranking``, or ``ranked``) to ``dest``: its weights, its figures on
    the first ``test_episodes`` test cases (the protocol's 500) and its card."""
    ranked = ranking(name, results, dest) if ranked is None else ranked
    best, passed_over, confirmation = choose(name, ranked, confirm)
    src = Path(best.checkpoint)
    dest.mkdir(parents=True, exist_ok=True)
    dest = shipped_path(name, dest)
    old_card = json.loads(dest.with_suffix(".json").read_text()) if dest.with_suffix(".json").is_file() else {}
    made_by = _made_by(best, old_card)
    if src.resolve() != dest.resolve():
        shutil.copyfile(src, dest)
    test = evaluate_policy(name, "test", test_episodes, dest)
    card = {**made_by, "name": name, "checkpoint": dest.name, "produced_by": produced_by,
            "selection": RULE,
            "shipping": {"rule": RULE, "candidates": len(ranked), "validation_episodes": best.episodes,
                         "chosen": asdict(best), "confirmation": confirmation, "passed_over": len(passed_over),
                         "passed_over_best": passed_over[:10],
                         "runners_up": runners_up(ranked, best),
                         "by_trainer": {t: sum(c.trainer == t for c in ranked) for t in sorted({c.trainer
                                                                                              for c in ranked})}},
            "metrics": {**made_by.get("metrics", {}), f"test_{test_episodes}": {k: test[k] for k in (
                "success_rate", "collision_rate", "timeout_rate", "nav_time", "reward_mean", "dense_reward_mean")}}}
    path = dest.with_suffix(".json")
    path.write_text(json.dumps(card, indent=2) + "\n")
    return path


def _made_by(best: Candidate, old_card: dict) -> dict:
    """What the card says of how the chosen checkpoint was made: the old card's (if it is the one shipped
    before) or the committed result's training record."""
    if best.trainer == "shipped":
        keep = {k: v for k, v in old_card.items() if k not in ("metrics", "shipping", "selection", "produced_by")}
        keep["metrics"] = {k: v for k, v in old_card.get("metrics", {}).items() if k != "test_500"}
        return keep
    d = json.loads(Path(best.source).read_text())
    if best.trainer == "train-dagger":
        stage = next(s for s in d["stages"] if best.checkpoint.endswith(s["checkpoint"]))
        meta = _bag_meta(d["args"]["data"])
        return {"description": f"{KIND_TEXT[d['args']['method']]} imitation policy: SARL-style attention encoder + "
                               "velocity head (snce_nav/policies/bc_policy.py), trained with the SARL expert in the "
                               f"loop (DAgger, snce_nav/learn/dagger.py), stage {stage['stage']} of "
                               f"{len(d['stages']) - 1}",
                "command": d["command"], "config": {**d["args"], "method": d["args"]["method"]},
                "machine": d.get("machine"),
                "data": {"bag": d["args"]["data"], **meta, "demos": d["args"]["demos"],
                         "queried_episodes": stage["episodes"] - d["stages"][0]["episodes"],
                         "samples": stage["samples"]},
                "stage": {k: v for k, v in stage.items() if k != "val"}}
    if best.trainer == "train-bc":
        meta = _bag_meta(d["args"]["data"])
        return {"description": f"{KIND_TEXT[d['args']['method']]} imitation policy: SARL-style attention encoder + "
                               "velocity head (snce_nav/policies/bc_policy.py), trained by behavioral cloning on "
                               "SARL demonstrations",
                "command": _training_command(d), "config": d["args"], "machine": d.get("machine"),
                "data": {"bag": d["args"]["data"], **meta},
                **({"trained_in": d["trained_in"], "evaluated_by": d.get("command", "")} if d.get("trained_in") else {})}
    run = d.get("run", d)
    keep = {k: run[k] for k in ("description", "command", "config", "network", "sim_config", "data", "validation",
                                "speed", "environment") if k in run}
    keep["config"] = run.get("rainbow", run.get("config"))
    return keep


def _training_command(d: dict) -> str:
    """The train-bc command that made a result's checkpoints: its own, or for a run that only evaluated another
    one's checkpoints (``--evaluate-from RUN``), that command training into RUN instead."""
    words = d.get("command", "").split()
    src = d.get("trained_in")
    if not src or "--evaluate-from" not in words:
        return " ".join(words)
    out, i = [], 0
    while i < len(words):
        if words[i] in ("--evaluate-from", "--eval-phase"):
            i += 2
            continue
        out += ["--out", src] if words[i] == "--out" else [words[i]]
        i += 2 if words[i] == "--out" else 1
    return " ".join(out)


KIND_TEXT = {"social": "Social-NCE", "vanilla": "Vanilla", "random": "Random-negatives"}


def _bag_meta(bag: str) -> dict:
    from snce_nav.data.reader import read_metadata

    try:
        meta = read_metadata(bag)
    except (OSError, ValueError, SnceNavError):
        return {"policy": "sarl"}
    out = {k: meta[k] for k in ("generator", "policy", "noise", "phase", "seeds") if k in meta}
    if meta.get("generator") == "snce-nav collect" and "seeds" in meta:  # the command that collects it again
        out["collect_command"] = (f"snce-nav collect --policy {meta.get('policy')} --episodes "
                                  f"{meta['seeds'].get('count')} --noise {meta.get('noise', 0)} --phase "
                                  f"{meta.get('phase', 'train')}")
    return out


def shipped_table(dest: Path = CHECKPOINT_DIR) -> str:
    """A markdown table of every shipped kind's card: how it was chosen and its test figures."""
    rows = ["| policy | made by | chosen from | validation (collision / reward) | test success | collision | "
            "nav time (s) | reward |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name in KINDS:
        path = shipped_path(name, dest).with_suffix(".json")
        if not path.is_file():
            continue
        card = json.loads(path.read_text())
        t = card.get("metrics", {}).get("test_500", {})
        sh = card.get("shipping")
        chosen = (f"{sh['candidates']} candidates: {sh['chosen']['trainer']}" if sh else card.get("selection", "-"))
        val = (f"{sh['chosen']['collision']:.3f} / {sh['chosen']['reward']:.4f} ({sh['validation_episodes']} cases)"
               if sh else "-")
        rows.append(f"| `{name}` | `{card.get('command', '-')}` | {chosen} | {val} | {t.get('success_rate', 0):.3f} | "
                    f"{100 * t.get('collision_rate', 0):.1f} % | {t.get('nav_time', 0):.2f} | "
                    f"{t.get('reward_mean', 0):.3f} |")
    return "\n".join(rows)


def register(subparsers) -> None:
    p = subparsers.add_parser("ship", help="ship the best policy of a kind, chosen on validation among every "
                                           "committed candidate")
    p.add_argument("name", nargs="?", choices=list(KINDS), help="the kind to ship (none with --table)")
    p.add_argument("--table", action="store_true", help="print the shipped kinds' cards as a markdown table")
    p.add_argument("--results", type=Path, default=Path("docs/results"), help="where the committed results are")
    p.add_argument("--dry-run", action="store_true", help="print the ranking only: ship nothing, run no test case")
    p.add_argument("--top", type=int, default=10, help="candidates printed")
    p.add_argument("--confirm", type=int, default=CONFIRM,
                   help="the best candidates whose weights are here scored on the rest of the validation cases")
    p.add_argument("--checkpoints", type=Path, default=CHECKPOINT_DIR,
                   help="the directory of the shipped checkpoints and cards (default: the package's)")
    p.set_defaults(func=_run)


def _run(ns: argparse.Namespace) -> int:
    if ns.table:
        print(shipped_table(ns.checkpoints))
        return 0
    if ns.name is None:
        raise ShipError("name a kind to ship (" + ", ".join(KINDS) + ") or give --table")
    ranked = ranking(ns.name, ns.results, ns.checkpoints)
    print(f"{ns.name}: {len(ranked)} candidates; rule: {RULE}")
    for c in ranked[:ns.top]:
        here = "" if Path(c.checkpoint).is_file() else "  (weights not here)"
        print(f"  collision {c.collision:.3f}  reward {c.reward:.4f}  success {c.success:.3f}  {c.trainer:22s} "
              f"{c.source} {Path(c.checkpoint).name}{here}")
    if ns.dry_run:
        return 0
    path = ship(ns.name, ns.results, f"snce-nav ship {ns.name}" + (f" --results {ns.results}"
                                                                   if ns.results != Path("docs/results") else ""),
                ranked, ns.checkpoints, confirm=ns.confirm)
    card = json.loads(path.read_text())
    t = card["metrics"]["test_500"]
    sh = card["shipping"]
    for c in sh["confirmation"]:
        print(f"  confirmed: {c['source']} {Path(c['checkpoint']).name}: collision {c['collision']:.3f} on "
              f"{c['episodes']} cases, {c['confirm_collision']:.3f} on the other {VAL_CASES - c['episodes']}, "
              f"{c['all_collision']:.4f} on all (reward {c['all_reward']:.4f})")
    for c in sh["passed_over_best"]:
        print(f"  passed over: {c['source']} {Path(c['checkpoint']).name} (collision {c['collision']:.3f}, reward "
              f"{c['reward']:.4f}): {c['why']}; made by `{c['command']}`")
    print(f"shipped {path}: {sh['chosen']['source']} {Path(sh['chosen']['checkpoint']).name} ({sh['passed_over']} "
          f"better candidates passed over); test success {t['success_rate']:.3f}, collision {t['collision_rate']:.3f}, "
          f"reward {t['reward_mean']:.4f}")
    return 0


__all__ = ["KINDS", "RULE", "Candidate", "ShipError", "choose", "committed_candidates", "ranking", "ship", "shipped_table"]
