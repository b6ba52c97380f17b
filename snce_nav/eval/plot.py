"""PNG plots (matplotlib, imported when a plot is drawn; Agg backend, no display needed): episode
trajectories (``snce-nav evaluate --plot``), the SARL trainer's learning curves, and the study plots of
``snce-nav reproduce`` (bars or curves with error bars)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from snce_nav.sim.episode import EpisodeRecord, Outcome

PANEL_INCHES = 4.0  # each episode panel is PANEL_INCHES * DPI pixels square
DPI = 100
MAX_COLUMNS = 3
CIRCLE_EVERY = 4  # draw the bodies every this many steps


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _human_colours() -> list[str]:
    """The default property-cycle colours (tab10), one per human, repeating past ten."""
    import matplotlib

    return list(matplotlib.rcParams["axes.prop_cycle"].by_key()["color"])


def grid_shape(n_panels: int, max_columns: int = MAX_COLUMNS) -> tuple[int, int]:
    """(rows, columns) of the subplot grid for `n_panels` episodes."""
    cols = max(1, min(max_columns, n_panels))
    return math.ceil(n_panels / cols), cols


def _draw_episode(ax, rec: EpisodeRecord) -> None:
    from matplotlib.patches import Circle

    robot = np.asarray(rec.robot_path, dtype=float)  # (T+1, 2)
    humans = np.asarray(rec.human_paths, dtype=float).reshape(len(robot), -1, 2)  # (T+1, N, 2)
    radii = np.broadcast_to(np.asarray(rec.human_radius, dtype=float), (humans.shape[1],))
    n_frames = len(robot)
    stamps = list(range(0, n_frames, CIRCLE_EVERY))
    if stamps[-1] != n_frames - 1:
        stamps.append(n_frames - 1)
    palette = _human_colours()
    colours = [palette[j % len(palette)] for j in range(humans.shape[1])]

    for j in range(humans.shape[1]):
        ax.plot(humans[:, j, 0], humans[:, j, 1], "-", lw=0.8, color=colours[j])
        for k, t in enumerate(stamps):
            # Fade in with time so the direction of travel reads at a glance.
            alpha = 0.15 + 0.6 * (k + 1) / len(stamps)
            ax.add_patch(Circle(humans[t, j], radii[j], fill=False, lw=0.8, color=colours[j], alpha=alpha))

    ax.plot(robot[:, 0], robot[:, 1], "-", lw=2.0, color="black", label="robot")
    ax.plot(*robot[0], "o", color="black", ms=6, label="start")
    ax.plot(*np.asarray(rec.robot_goal, dtype=float), "*", color="red", ms=12, label="goal")
    ax.add_patch(Circle(robot[-1], rec.robot_radius, fill=True, color="black", alpha=0.35))

    outcome = Outcome.parse(rec.outcome).label
    ax.set_title(f"seed {rec.seed}: {outcome}, {rec.time:.2f} s", fontsize=10)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, lw=0.3, alpha=0.5)


def plot_episodes(
    records: Sequence[EpisodeRecord],
    out_png: str | Path,
    max_episodes: int = 6,
    title: str = "",
) -> Path:
    """Draw the first `max_episodes` episodes, one panel each, into `out_png`; returns the path.

    The robot path is a thick black line (start dot, goal star, translucent disc at its final
    position); each human is a thin coloured line with body circles every CIRCLE_EVERY steps, fainter
    when earlier. The image is (rows * PANEL_INCHES * DPI) x (cols * PANEL_INCHES * DPI) pixels.
    """
    if len(records) == 0:
        raise ValueError("plot_episodes() needs at least one EpisodeRecord; got an empty list")
    if max_episodes < 1:
        raise ValueError(f"max_episodes must be >= 1, got {max_episodes}")
    shown = list(records)[:max_episodes]
    rows, cols = grid_shape(len(shown))

    plt = _pyplot()
    fig, axes = plt.subplots(
        rows, cols, figsize=(cols * PANEL_INCHES, rows * PANEL_INCHES), dpi=DPI, squeeze=False
    )
    try:
        for ax, rec in zip(axes.flat, shown):
            _draw_episode(ax, rec)
        for ax in list(axes.flat)[len(shown):]:
            ax.set_visible(False)
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        out_png = Path(out_png)
        out_png.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out_png, dpi=DPI)  # no bbox_inches="tight": keep the pixel size predictable
    finally:
        plt.close(fig)
    return out_png


STUDY_FIGSIZE = (6, 3.6)  # inches, the study plots of snce-nav reproduce
STUDY_DPI = 110


def _save(fig, out_png: str | Path, dpi: float | None = None) -> Path:
    """Save ``fig`` to ``out_png`` (folders created) at ``dpi``, or at the figure's own."""
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    if dpi is None:
        fig.savefig(out_png)
    else:
        fig.savefig(out_png, dpi=dpi)
    return out_png


def plot_bars(labels: Sequence[str], values: Sequence[float], errors: Sequence[float] | Sequence[Sequence[float]],
              out_png: str | Path, ylabel: str, title: str, xlabel: str = "", rotation: float = 0) -> Path:
    """One bar per label with its error bar (a study of snce-nav reproduce: collision % per configuration).
    An error is one number (± it) or a pair (below, above) for an interval that is not symmetric."""
    if not (len(labels) == len(values) == len(errors)) or not labels:
        raise ValueError(f"plot_bars() needs as many labels, values and errors, at least one; got "
                         f"{len(labels)}, {len(values)}, {len(errors)}")
    yerr = np.asarray(errors, dtype=float)
    if yerr.ndim == 2 and yerr.shape[1] == 2:
        yerr = yerr.T  # matplotlib's layout: a row of lengths below, a row above
    elif yerr.ndim != 1:
        raise ValueError(f"plot_bars() needs one number or a (below, above) pair per error; got shape {yerr.shape}")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=STUDY_FIGSIZE)
    try:
        ax.bar(range(len(values)), values, yerr=yerr, capsize=3, color="tab:blue")
        ax.set_xticks(range(len(values)), labels, rotation=rotation)
        if xlabel:
            ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        return _save(fig, out_png, STUDY_DPI)
    finally:
        plt.close(fig)


def plot_interval_rows(labels: Sequence[str], values: Sequence[float], lo: Sequence[float], hi: Sequence[float],
                       groups: Sequence[str], out_png: str | Path, xlabel: str, title: str) -> Path:
    """One horizontal bar per label, top to bottom, with its interval [lo, hi] and a colour per group (a study
    whose rows have long names, e.g. the steps of an ablation)."""
    n = len(labels)
    if not n or not (len(values) == len(lo) == len(hi) == len(groups) == n):
        raise ValueError(f"plot_interval_rows() needs as many labels, values, bounds and groups, at least one; got "
                         f"{n}, {len(values)}, {len(lo)}, {len(hi)}, {len(groups)}")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(STUDY_FIGSIZE[0] + 2.0, 1.2 + 0.28 * n))
    try:
        colours = {g: f"C{i}" for i, g in enumerate(dict.fromkeys(groups))}
        y = list(range(n))
        err = [[v - a for v, a in zip(values, lo)], [b - v for v, b in zip(values, hi)]]
        ax.barh(y, values, xerr=err, capsize=2, color=[colours[g] for g in groups], height=0.7)
        ax.set_yticks(y, labels, fontsize=8)
        ax.invert_yaxis()
        ax.set_xlabel(xlabel)
        ax.set_title(title)
        ax.grid(alpha=0.3, axis="x")
        ax.legend(handles=[plt.Rectangle((0, 0), 1, 1, color=c) for c in colours.values()], labels=list(colours),
                  fontsize=8, loc="lower right")
        fig.tight_layout()
        return _save(fig, out_png, STUDY_DPI)
    finally:
        plt.close(fig)


def plot_curves(curves: Mapping[str, tuple[Sequence[float], Sequence[float], Sequence[float]]], out_png: str | Path,
                xlabel: str, ylabel: str, title: str, log_x: bool = False,
                xticks: tuple[Sequence[float], Sequence[str]] | None = None) -> Path:
    """One line with error bars per entry of ``curves`` (label -> (xs, ys, ± errors), all as long as xs):
    a study of snce-nav reproduce over a quantity, e.g. collision % against the number of demonstrations."""
    if not curves:
        raise ValueError("plot_curves() needs at least one curve; got none")
    for label, (xs, ys, errs) in curves.items():
        if not len(xs) == len(ys) == len(errs):
            raise ValueError(f"curve {label!r} has {len(xs)} xs, {len(ys)} values and {len(errs)} errors")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=STUDY_FIGSIZE)
    try:
        for label, (xs, ys, errs) in curves.items():
            ax.errorbar(xs, ys, yerr=errs, marker="o", capsize=3, label=label)
        ax.set_xlabel(xlabel)
        if log_x:
            ax.set_xscale("log")
        if xticks is not None:
            ax.set_xticks(*xticks)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        return _save(fig, out_png, STUDY_DPI)
    finally:
        plt.close(fig)


def plot_training_curves(history: Mapping[str, Any], out_png: str | Path, title: str) -> Path:
    """The SARL trainer's learning curves (``snce-nav train-sarl``), four panels: the val cases' outcome
    rates, navigation time and return against the RL episode (with the training episodes' return,
    smoothed), and the training loss.

    ``history``: {"val": [{"episode", "success_rate", "collision_rate", "timeout_rate", "nav_time",
    "reward_mean"}, ...], "train_episodes": [{"return"}, ...], "il_loss": [per epoch],
    "rl_loss": [(episode, loss), ...]}.
    """
    plt = _pyplot()
    val = history["val"]
    x = [v["episode"] for v in val]
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), dpi=110)
    try:
        ax = axes[0, 0]
        ax.plot(x, [v["success_rate"] for v in val], "o-", label="success")
        ax.plot(x, [v["collision_rate"] for v in val], "s-", label="collision")
        ax.plot(x, [v["timeout_rate"] for v in val], "^-", label="timeout")
        ax.set(xlabel="RL episode", ylabel="rate (val cases)", ylim=(-0.02, 1.02))
        ax.legend()
        ax = axes[0, 1]
        ax.plot(x, [v["nav_time"] if v["nav_time"] is not None else np.nan for v in val], "o-")
        ax.set(xlabel="RL episode", ylabel="navigation time of successes (s)")
        ax = axes[1, 0]
        ax.plot(x, [v["reward_mean"] for v in val], "o-", label="val")
        train = history["train_episodes"]
        if train:
            ret = np.array([t["return"] for t in train])
            k = max(1, min(200, len(ret) // 10))
            smooth = np.convolve(ret, np.ones(k) / k, mode="valid")
            ax.plot(np.arange(k, len(ret) + 1), smooth, lw=1, label=f"train (epsilon-greedy, mean of {k})")
        ax.set(xlabel="RL episode", ylabel="discounted return")
        ax.legend()
        ax = axes[1, 1]
        il, rl = history["il_loss"], history["rl_loss"]
        if rl:
            ax.plot([r[0] for r in rl], [r[1] for r in rl], lw=1, label="RL (mean per episode)")
        ax.set(xlabel="RL episode", ylabel="MSE loss", yscale="log")
        if il:
            ax.set_title(f"imitation: {il[0]:.4f} -> {il[-1]:.4f} over {len(il)} epochs", fontsize=9)
        if rl:
            ax.legend()
        for a in axes.flat:
            a.grid(True, lw=0.3, alpha=0.5)
        fig.suptitle(title, fontsize=10)
        fig.tight_layout()
        return _save(fig, out_png)
    finally:
        plt.close(fig)


def plot_scene_markers(markers: Sequence[Any], path: Path | str, title: str = "") -> Path:
    """A top-down view of visualization markers (cylinders as discs, arrows as arrows) as RViz draws them
    in the x-y plane; ``markers`` are visualization_msgs/Marker objects or anything with their fields."""
    from matplotlib.patches import Circle, FancyArrow

    CYLINDER, ARROW = 3, 0  # visualization_msgs/Marker type constants
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(PANEL_INCHES * 1.5, PANEL_INCHES * 1.5), dpi=DPI)
    xs, ys = [], []
    for m in markers:
        rgba = (m.color.r, m.color.g, m.color.b, m.color.a)
        if m.type == CYLINDER and m.action == 0:
            x, y = m.pose.position.x, m.pose.position.y
            ax.add_patch(Circle((x, y), m.scale.x / 2, color=rgba, label=m.ns))
            xs.append(x)
            ys.append(y)
        elif m.type == ARROW and m.action == 0 and len(m.points) == 2:
            a, b = m.points
            ax.add_patch(FancyArrow(a.x, a.y, b.x - a.x, b.y - a.y, width=m.scale.x, head_width=m.scale.y,
                                    head_length=m.scale.z, length_includes_head=True, color=rgba))
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    ax.legend(unique.values(), unique.keys(), loc="upper right", fontsize=8)
    if xs:
        ax.set_xlim(min(xs) - 1.5, max(xs) + 1.5)
        ax.set_ylim(min(ys) - 1.5, max(ys) + 1.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m), frame map")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
