"""One outcome type and one episode record for the simulator, the runner, the bags and the ROS graph."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from snce_nav.data import read_bag, write_episodes
from snce_nav.data.conventions import outcome_from_status, outcome_to_status
from snce_nav.data.messages import EPISODE_STATUS, typestore
from snce_nav.eval.rollout import run_episodes
from snce_nav.policies.orca_policy import OrcaPolicy
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.sim.episode import EpisodeRecord, Outcome

# what a bag cannot hold: per-step rewards and distances
NOT_IN_A_BAG = {"rewards", "d_min", "episode_id", "start_time_ns"}


def status_types() -> list:
    types = [typestore().types[EPISODE_STATUS]]
    try:  # the rclpy-generated class, where the interface package is built
        from snce_nav_msgs.msg import EpisodeStatus
        types.append(EpisodeStatus)
    except ImportError:
        pass
    return types


@pytest.mark.parametrize("status_type", status_types(), ids=lambda t: t.__module__.split(".")[0])
def test_every_outcome_converts_to_the_status_constant_of_its_name_and_back(status_type) -> None:
    for outcome in Outcome:
        code = outcome_to_status(outcome, status_type)
        assert code == getattr(status_type, outcome.name)
        assert outcome_from_status(code, status_type) is outcome
    assert outcome_to_status("collision", status_type) == status_type.COLLISION


def test_a_status_code_that_no_outcome_names_is_refused() -> None:
    with pytest.raises(ValueError, match="outcome 9"):
        outcome_from_status(9, typestore().types[EPISODE_STATUS])


def test_outcome_parses_codes_and_labels_and_refuses_the_rest() -> None:
    assert Outcome.parse("Success") is Outcome.SUCCESS
    assert Outcome.parse(3) is Outcome.TIMEOUT
    assert [o.label for o in Outcome] == ["running", "success", "collision", "timeout", "aborted"]
    with pytest.raises(ValueError, match="unknown outcome 'crash'"):
        Outcome.parse("crash")


def test_a_bag_gives_back_the_runners_records_field_for_field(tmp_path: Path) -> None:
    config = SimConfig()
    records = run_episodes(OrcaPolicy(), config, phase_seeds("test", 4))
    bag = write_episodes(tmp_path / "bag", records, {"sim_config": config.to_dict()})
    back = read_bag(bag)
    assert [type(r) for r in back] == [EpisodeRecord] * len(records)
    for ours, theirs in zip(back, records):
        assert ours.rewards is None and ours.d_min is None  # not stored in a bag
        assert ours.episode_id is not None and ours.start_time_ns is not None
        for f in dataclasses.fields(EpisodeRecord):
            if f.name in NOT_IN_A_BAG:
                continue
            a, b = getattr(ours, f.name), getattr(theirs, f.name)
            if f.name == "labels" and b is None:  # no expert labels, no noise: the executed commands label it
                np.testing.assert_array_equal(a, ours.actions, err_msg=f.name)
            elif isinstance(b, np.ndarray):
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=f.name)
            elif isinstance(b, dict):
                assert a.keys() == b.keys(), f.name
                for k in b:
                    np.testing.assert_array_equal(a[k], b[k], err_msg=f"{f.name}[{k}]")
            elif isinstance(b, float):
                assert math.isclose(a, b, rel_tol=0, abs_tol=1e-12), f.name
            else:
                assert a == b, f.name
        assert ours.steps == theirs.steps
        np.testing.assert_array_equal(ours.human_starts, theirs.human_starts)


def test_min_separation_comes_from_the_per_step_distances_when_they_are_known() -> None:
    rec = EpisodeRecord(seed=0, outcome=1, time=0.5, ret=0.1, robot_path=np.zeros((3, 2)),
                        human_paths=np.zeros((3, 1, 2)), human_goals=np.zeros((1, 2)), robot_goal=np.zeros(2),
                        robot_radius=0.3, human_radius=np.full(1, 0.3), dt=0.25, v_pref=1.0,
                        d_min=np.array([0.4, 0.2]))
    assert rec.outcome is Outcome.SUCCESS and rec.min_separation == 0.2 and rec.steps == 2


def test_an_aborted_episode_is_counted_named_by_seed_and_kept_through_a_bag(tmp_path: Path) -> None:
    from snce_nav.eval.metrics import summarize
    from snce_nav.eval.report import format_table

    config = SimConfig()
    records = run_episodes(OrcaPolicy(), config, phase_seeds("test", 3))
    aborted = dataclasses.replace(records[1], outcome=Outcome.ABORTED)  # the graph gave up on seed 1001
    summary = summarize([records[0], aborted, records[2]])
    assert summary["aborted_rate"] == pytest.approx(1 / 3) and summary["aborted_seeds"] == [1001]
    assert summary["success_rate"] + summary["collision_rate"] + summary["timeout_rate"] == pytest.approx(2 / 3)
    assert "aborted" in format_table(summary) and "1001" in format_table(summary)
    assert "aborted" not in format_table(summarize(records))  # no row when nothing was aborted
    back = read_bag(write_episodes(tmp_path / "bag", [records[0], aborted], {"sim_config": config.to_dict()}))
    assert [r.outcome for r in back] == [records[0].outcome, Outcome.ABORTED]
