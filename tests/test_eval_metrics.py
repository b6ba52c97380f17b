"""Metrics, reports and plots on hand-built EpisodeRecords (no simulator involved)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from snce_nav.eval.metrics import path_length, summarize
from snce_nav.eval.plot import (DPI, PANEL_INCHES, STUDY_DPI, STUDY_FIGSIZE, grid_shape, plot_bars, plot_curves,
                                plot_episodes, plot_training_curves)
from snce_nav.sim.episode import EpisodeRecord, Outcome
from snce_nav.eval.report import format_table, write_json

INF = float("inf")


def make_record(
    seed: int = 0,
    outcome: Outcome = Outcome.SUCCESS,
    *,
    d_min=None,
    robot_path=None,
    time: float | None = None,
    ret: float = 0.0,
    n_humans: int = 2,
    dt: float = 0.25,
) -> EpisodeRecord:
    """A consistent record: T steps from d_min (or robot_path), humans walking straight lines."""
    if robot_path is None:
        steps = len(d_min) if d_min is not None else 8
        robot_path = np.stack([np.zeros(steps + 1), np.linspace(-4.0, 4.0, steps + 1)], axis=1)
    robot_path = np.asarray(robot_path, dtype=float)  # (T+1, 2)
    steps = len(robot_path) - 1
    d_min = np.full(steps, 1.0) if d_min is None else np.asarray(d_min, dtype=float)  # (T,)
    assert len(d_min) == steps
    angles = np.linspace(0.0, np.pi, n_humans, endpoint=False)
    human_starts = 4.0 * np.stack([np.cos(angles), np.sin(angles)], axis=1).reshape(n_humans, 2)
    human_goals = -human_starts
    frac = np.linspace(0.0, 1.0, steps + 1)[:, None, None]
    human_paths = human_starts[None] + frac * (human_goals - human_starts)[None]  # (T+1, N, 2)
    return EpisodeRecord(
        seed=seed,
        outcome=outcome,
        time=steps * dt if time is None else time,
        ret=ret,
        rewards=np.zeros(steps),
        d_min=d_min,
        robot_path=robot_path,
        human_paths=human_paths,
        human_goals=human_goals,
        robot_goal=robot_path[-1].copy(),
        robot_radius=0.3,
        human_radius=np.full(n_humans, 0.3),
        dt=dt,
        v_pref=1.0,
    )


@pytest.fixture
def mixed_records() -> list[EpisodeRecord]:
    """3 successes (10, 12, 14 s), 1 collision (5 s), 1 timeout (25 s)."""
    return [
        make_record(1000, Outcome.SUCCESS, time=10.0, ret=0.5),
        make_record(1001, Outcome.SUCCESS, time=12.0, ret=0.3),
        make_record(1002, Outcome.COLLISION, time=5.0, ret=-0.25),
        make_record(1003, Outcome.SUCCESS, time=14.0, ret=0.7),
        make_record(1004, Outcome.TIMEOUT, time=25.0, ret=0.0),
    ]


def _json_leaves(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _json_leaves(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _json_leaves(v)
    else:
        yield obj


def test_outcome_rates_count_episodes_and_add_to_one(mixed_records):
    s = summarize(mixed_records)
    assert s["episodes"] == 5
    assert s["success_rate"] == pytest.approx(0.6)
    assert s["collision_rate"] == pytest.approx(0.2)
    assert s["timeout_rate"] == pytest.approx(0.2)
    assert s["success_rate"] + s["collision_rate"] + s["timeout_rate"] == pytest.approx(1.0)


def test_nav_time_averages_successful_episodes_only(mixed_records):
    s = summarize(mixed_records)
    assert s["nav_time"] == pytest.approx(12.0)
    assert s["nav_time_std"] == pytest.approx(math.sqrt(8.0 / 3.0))  # population std of 10, 12, 14


def test_reward_is_mean_and_population_std_of_discounted_return_over_all_episodes():
    rets = [1.0, 0.5, -0.25, 0.0]
    outcomes = [Outcome.SUCCESS, Outcome.SUCCESS, Outcome.COLLISION, Outcome.TIMEOUT]
    s = summarize([make_record(i, o, ret=r) for i, (o, r) in enumerate(zip(outcomes, rets))])
    assert s["reward_mean"] == pytest.approx(0.3125)
    # deviations 0.6875, 0.1875, -0.5625, -0.3125 -> variance 0.921875 / 4
    assert s["reward_std"] == pytest.approx(math.sqrt(0.23046875))


def test_discomfort_frequency_is_danger_steps_over_all_steps():
    a = make_record(0, d_min=[1.0, 0.15, 0.1, 0.5])  # 2 of 4 steps under 0.2
    b = make_record(1, d_min=[0.2, 0.19, INF])  # 0.2 itself is not discomfort: 1 of 3
    s = summarize([a, b])
    assert s["discomfort_frequency"] == pytest.approx(3.0 / 7.0)
    wider = summarize([a, b], discomfort_dist=0.6)  # 0.15, 0.1, 0.5 | 0.2, 0.19
    assert wider["discomfort_frequency"] == pytest.approx(5.0 / 7.0)


def test_intrusions_count_steps_inside_personal_space_body_to_body():
    a = make_record(0, d_min=[1.0, 0.15, 0.1, 0.5])  # 0.15, 0.1 -> 2 (0.5 is on the boundary)
    b = make_record(1, d_min=[0.2, 0.19, INF])  # 0.2, 0.19 -> 2
    s = summarize([a, b])
    assert s["intrusions_per_episode"] == pytest.approx(2.0)
    assert s["intrusion_rate"] == pytest.approx(4.0 / 7.0)
    tight = summarize([a, b], personal_space=0.12)  # only 0.1
    assert tight["intrusions_per_episode"] == pytest.approx(0.5)
    assert tight["intrusion_rate"] == pytest.approx(1.0 / 7.0)


def test_min_separation_mean_and_min_over_episodes():
    s = summarize([make_record(0, d_min=[1.0, 0.4, 0.6]), make_record(1, d_min=[0.9, -0.05, 0.3])])
    assert s["min_separation_mean"] == pytest.approx((0.4 - 0.05) / 2)
    assert s["min_separation_min"] == pytest.approx(-0.05)
    assert [e["min_separation"] for e in s["per_episode"]] == pytest.approx([0.4, -0.05])


def test_path_length_of_l_shaped_path_and_ratio_to_straight_line():
    l_path = [(0, 0), (1, 0), (3, 0), (3, 2), (3, 4)]  # 3 m east then 4 m north; straight line 5 m
    assert path_length(np.array(l_path, dtype=float)) == pytest.approx(7.0)
    detour = [(0, 0), (10, 0), (10, 10), (0, 10), (0, 0.5)]  # a collision: excluded from the means
    s = summarize(
        [make_record(0, Outcome.SUCCESS, robot_path=l_path), make_record(1, Outcome.COLLISION, robot_path=detour)]
    )
    assert s["path_length_mean"] == pytest.approx(7.0)
    assert s["path_length_ratio"] == pytest.approx(7.0 / 5.0)
    assert [e["path_length"] for e in s["per_episode"]] == pytest.approx([7.0, 39.5])


def test_infinite_and_undefined_values_become_none():
    lonely = [make_record(i, Outcome.TIMEOUT, d_min=[INF] * 5, n_humans=0) for i in range(2)]
    s = summarize(lonely)
    assert s["min_separation_mean"] is None
    assert s["min_separation_min"] is None
    assert all(e["min_separation"] is None for e in s["per_episode"])
    assert s["discomfort_frequency"] == 0.0
    assert s["nav_time"] is None and s["nav_time_std"] is None  # no success
    assert s["path_length_mean"] is None and s["path_length_ratio"] is None
    json.dumps(s, allow_nan=False)


def test_summary_is_strict_json_of_plain_python_types(mixed_records):
    s = summarize(mixed_records)
    text = json.dumps(s, allow_nan=False)
    assert json.loads(text) == s
    assert all(type(v) in (int, float, str, bool, type(None)) for v in _json_leaves(s))


def test_per_episode_entries_follow_the_contract(mixed_records):
    entries = summarize(mixed_records)["per_episode"]
    assert [e["seed"] for e in entries] == [1000, 1001, 1002, 1003, 1004]
    assert [e["outcome"] for e in entries] == ["success", "success", "collision", "success", "timeout"]
    first = entries[0]
    assert set(first) == {
        "seed", "outcome", "time", "return", "min_separation", "steps", "path_length",
        "human_starts", "human_goals",
    }
    assert first["time"] == 10.0 and first["return"] == 0.5 and first["steps"] == 8
    np.testing.assert_allclose(first["human_starts"], mixed_records[0].human_starts)
    assert np.shape(first["human_goals"]) == (2, 2)


def test_empty_record_list_raises_value_error():
    with pytest.raises(ValueError, match="at least one EpisodeRecord"):
        summarize([])


def test_table_shows_the_summary_numbers(mixed_records):
    table = format_table(summarize(mixed_records), title="orca, test phase")
    assert table.splitlines()[0] == "orca, test phase"
    assert "0.600 (3/5)" in table  # success
    assert "0.200 (1/5)" in table  # collision and timeout
    assert "12.00 ± 1.63" in table  # nav time
    assert "0.2500 ± 0.3406" in table  # discounted reward: sqrt(0.58 / 5)
    for label in ("episodes", "nav time (s)", "discomfort freq.", "intrusions/episode", "path length (m)"):
        assert label in table


def test_table_prints_missing_values_as_na():
    table = format_table(summarize([make_record(0, Outcome.COLLISION, d_min=[INF] * 3, n_humans=0)]))
    nav_line = next(line for line in table.splitlines() if line.startswith("nav time"))
    assert nav_line.rstrip().endswith("n/a")


def test_write_json_round_trips(tmp_path, mixed_records):
    s = summarize(mixed_records)
    out = write_json(s, tmp_path / "nested" / "eval.json")
    assert json.loads(out.read_text()) == s


def test_plot_episodes_writes_png_of_grid_size(tmp_path, mixed_records):
    import matplotlib.image as mpimg

    out = plot_episodes(mixed_records[:4], tmp_path / "episodes.png", title="synthetic")
    rows, cols = grid_shape(4)
    assert (rows, cols) == (2, 3)
    image = mpimg.imread(out)
    assert image.shape[:2] == (rows * PANEL_INCHES * DPI, cols * PANEL_INCHES * DPI)
    assert out.stat().st_size > 0 and image[..., :3].std() > 0.01  # something was drawn


def test_plot_episodes_shows_at_most_max_episodes(tmp_path, mixed_records):
    import matplotlib.image as mpimg

    out = plot_episodes(mixed_records, tmp_path / "one.png", max_episodes=1)
    assert mpimg.imread(out).shape[:2] == (PANEL_INCHES * DPI, PANEL_INCHES * DPI)


def test_study_plots_write_pngs_of_the_study_size_and_reject_ragged_data(tmp_path):
    import matplotlib.image as mpimg

    size = (round(STUDY_FIGSIZE[1] * STUDY_DPI), round(STUDY_FIGSIZE[0] * STUDY_DPI))
    bars = plot_bars(["Vanilla", "Social-NCE"], [3.8, 2.3], [1.5, 0.8], tmp_path / "bars.png", "collision (%)", "t")
    assert mpimg.imread(bars).shape[:2] == size
    curves = plot_curves({"Vanilla": ([1000, 5000], [6.0, 4.1], [1.5, 1.5]), "Social-NCE": ([1000, 5000], [4.7, 2.3],
                                                                                         [1.8, 0.8])},
                         tmp_path / "curves.png", "demonstrations", "collision (%)", "t", log_x=True,
                         xticks=([1000, 5000], ["1k", "5k"]))
    assert mpimg.imread(curves).shape[:2] == size
    interval = plot_bars(["Vanilla", "Social-NCE"], [3.1, 2.5], [(1.0, 1.1), (0.9, 1.1)], tmp_path / "ci.png",
                         "collision (%), 95 % interval", "t")
    assert mpimg.imread(interval).shape[:2] == size
    with pytest.raises(ValueError, match="as many labels, values and errors"):
        plot_bars(["a", "b"], [1.0], [0.1], tmp_path / "bad.png", "y", "t")
    with pytest.raises(ValueError, match=r"a \(below, above\) pair per error; got shape \(2, 3\)"):
        plot_bars(["a", "b"], [1.0, 2.0], [(0.1, 0.2, 0.3)] * 2, tmp_path / "bad.png", "y", "t")
    with pytest.raises(ValueError, match="curve 'short' has 2 xs, 1 values"):
        plot_curves({"short": ([1, 2], [1.0], [0.1])}, tmp_path / "bad.png", "x", "y", "t")
    from snce_nav.eval.plot import plot_interval_rows

    rows = plot_interval_rows(["a, val", "b, val", "a, test"], [3.0, 2.0, 4.0], [2.0, 1.5, 3.0], [4.5, 2.5, 5.0],
                              ["a", "b", "a"], tmp_path / "rows.png", "collision (%)", "t")
    height, width = mpimg.imread(rows).shape[:2]
    assert width == round((STUDY_FIGSIZE[0] + 2.0) * STUDY_DPI) and height == round((1.2 + 0.28 * 3) * STUDY_DPI)
    with pytest.raises(ValueError, match="as many labels, values, bounds and groups"):
        plot_interval_rows(["a"], [1.0], [0.5], [1.5, 2.0], ["a"], tmp_path / "bad.png", "x", "t")


def test_training_curves_draw_four_panels(tmp_path):
    import matplotlib.image as mpimg

    val = [{"episode": e, "success_rate": 0.5 + e / 40, "collision_rate": 0.3, "timeout_rate": 0.2 - e / 40,
            "nav_time": None if e == 0 else 11.0 - e / 10, "reward_mean": 0.1 + e / 100} for e in (0, 4, 8)]
    history = {"val": val, "train_episodes": [{"return": 0.01 * i} for i in range(8)], "il_loss": [0.2, 0.1],
               "rl_loss": [(i, 0.05 / i) for i in range(1, 9)]}
    out = plot_training_curves(history, tmp_path / "nested" / "curve.png", "SARL")
    image = mpimg.imread(out)
    assert image.shape[:2] == (770, 1100)  # 10 x 7 inches at 110 dpi
    assert image[..., :3].std() > 0.01
