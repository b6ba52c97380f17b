"""PNG plots: episode trajectories and learning curves (matplotlib, Agg backend, no display needed)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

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


def plot_learning_curve(
    xs: Sequence[float],
    ys: Mapping[str, Sequence[float]],
    out_png: str | Path,
    xlabel: str,
    ylabel: str,
    title: str = "",
) -> Path:
    """One line per entry of `ys` (label -> values, each as long as `xs`) against `xs`; returns the path."""
    if not ys:
        raise ValueError("plot_learning_curve() needs at least one curve in ys; got none")
    for label, values in ys.items():
        if len(values) != len(xs):
            raise ValueError(f"curve {label!r} has {len(values)} values but xs has {len(xs)}")

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=DPI)
    try:
        for label, values in ys.items():
            ax.plot(xs, values, "-", lw=1.5, label=label)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        if title:
            ax.set_title(title)
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend()
        fig.tight_layout()
        out_png = Path(out_png)
        out_png.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out_png, dpi=DPI)
    finally:
        plt.close(fig)
    return out_png
