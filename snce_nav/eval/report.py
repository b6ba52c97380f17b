"""Human-readable views of a metrics summary: a fixed-width table, and JSON."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

MISSING = "n/a"  # shown for None (no successful episode, no human, ...)


def _num(x: float | None, digits: int = 3) -> str:
    return MISSING if x is None else f"{x:.{digits}f}"


def _pm(mean: float | None, std: float | None, digits: int = 3) -> str:
    if mean is None:
        return MISSING
    return f"{mean:.{digits}f} ± {_num(std, digits)}"


def _rate(summary: Mapping[str, Any], key: str) -> str:
    """A rate with its episode count, e.g. '0.850 (85/100)'."""
    n = summary["episodes"]
    rate = summary[key]
    return f"{rate:.3f} ({round(rate * n)}/{n})"


def _table_rows(summary: Mapping[str, Any]) -> list[tuple[str, str]]:
    path = _num(summary.get("path_length_mean"), 2)
    if summary.get("path_length_ratio") is not None:
        path += f" (x{summary['path_length_ratio']:.3f} straight line)"
    return [
        ("episodes", str(summary["episodes"])),
        ("success", _rate(summary, "success_rate")),
        ("collision", _rate(summary, "collision_rate")),
        ("timeout", _rate(summary, "timeout_rate")),
        *([("aborted", _rate(summary, "aborted_rate") + " seeds " + ", ".join(map(str, summary["aborted_seeds"])))]
          if summary.get("aborted_rate") else []),
        ("nav time (s)", _pm(summary.get("nav_time"), summary.get("nav_time_std"), 2)),
        ("discounted reward", _pm(summary.get("reward_mean"), summary.get("reward_std"), 4)),
        (
            "min separation (m)",
            f"mean {_num(summary.get('min_separation_mean'))}, min {_num(summary.get('min_separation_min'))}",
        ),
        ("discomfort freq.", _num(summary.get("discomfort_frequency"))),
        ("intrusions/episode", _num(summary.get("intrusions_per_episode"), 2)),
        ("path length (m)", path),
    ]


def format_table(summary: Mapping[str, Any], title: str = "") -> str:
    """Plain-text two-column table of a `summarize()` result; None values print as 'n/a'."""
    rows = _table_rows(summary)
    key_w = max(len(k) for k, _ in rows)
    val_w = max(len(v) for _, v in rows)
    rule = "-" * (key_w + 3 + val_w)
    lines = []
    if title:
        lines += [title, rule]
    lines += [f"{k:<{key_w}} | {v}" for k, v in rows]
    if title:
        lines.append(rule)
    return "\n".join(lines)


def write_json(summary: Mapping[str, Any], path: str | Path) -> Path:
    """Write a summary as indented JSON (strict: NaN/inf are refused), creating parent folders."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path
