"""policy_node's guards as plain classes (no rclpy, no DDS): bounds, speed clamp, sim-time staleness, watchdog."""
from __future__ import annotations

import re

import numpy as np
import pytest

from snce_nav.ros.convert import state_from_sim
from snce_nav.ros.errors import MalformedMessageError
from snce_nav.ros.policy_guard import SPEED_TOLERANCE, Bounds, SimTime, Watchdog, check_state, clamp_speed
from snce_nav.sim.config import SimConfig
from snce_nav.sim.crowd_sim import CrowdSim


def _state():
    sim = CrowdSim(SimConfig())
    sim.reset([1000])
    return state_from_sim(sim, 0, episode_id=0, stamp_ns=0)


@pytest.mark.parametrize("column,row,value,field", [
    (7, None, 1e6, "robot v_pref"), (3, None, 1e6, "robot speed"), (6, None, 50.0, "robot radius"),
    (0, None, 1e7, "robot position"), (9, None, -1e7, "robot goal"), (7, 2, 1e6, "human v_pref of humans[2]"),
    (4, 1, 1e6, "human speed of humans[1]"), (6, 3, 50.0, "human radius of humans[3]"),
    (1, 0, 1e7, "human position of humans[0]"), (10, 4, 1e7, "human goal of humans[4]")])
def test_states_outside_the_bounds_are_refused_naming_the_field(column, row, value, field):
    state = _state()
    check_state(state, Bounds())  # the simulator's own state passes
    (state.robot if row is None else state.humans[row])[column] = value
    check_state(state)  # finite and positive: only the bounds refuse it
    with pytest.raises(MalformedMessageError, match=re.escape(field)):
        check_state(state, Bounds())


def test_the_command_never_exceeds_v_pref_and_a_respectful_policy_is_left_bit_for_bit():
    a, changed = clamp_speed(np.array([3.0, 4.0]), 1.0, "holonomic")
    assert changed and np.isclose(np.hypot(*a), 1.0) and np.allclose(a, [0.6, 0.8])
    a, changed = clamp_speed(np.array([-7.0, 0.3]), 2.0, "unicycle")
    assert changed and a.tolist() == [-2.0, 0.3]
    # ORCA's own overshoot (up to 5.1 % over v_pref on the val and test cases) passes untouched
    for action in (np.array([0.6, 0.8]), np.array([0.6, 0.8]) * 1.0513, np.array([0.1, -0.2])):
        out, changed = clamp_speed(action, 1.0, "holonomic")
        assert not changed and out is action
    a, changed = clamp_speed(np.array([0.6, 0.8]) * (1 + SPEED_TOLERANCE) * 1.001, 1.0, "holonomic")
    assert changed and np.isclose(np.hypot(*a), 1.0)


def test_staleness_is_judged_on_the_newest_sim_time_and_forgotten_on_reset():
    t = SimTime(stale_ns=500_000_000)
    assert not t.stale(0)  # the first sim-stamped state at t=0 is fresh whatever the wall clock says
    t.observe(10_000_000_000)
    assert not t.stale(9_600_000_000) and t.stale(9_400_000_000)
    assert t.stale(9_600_000_000, clock_ns=10_200_000_000)  # /clock ahead of the states (use_sim_time)
    t.reset()  # a restarted simulator starts at 0 again
    assert not t.stale(0)
    assert not SimTime(None).stale(0, clock_ns=10**12)


def test_watchdog_fires_once_per_silence_and_only_after_a_fresh_state():
    w = Watchdog(0.5)
    assert not w.due(100.0)  # nothing to stop yet
    w.fresh(100.0)
    assert not w.due(100.4) and w.due(100.6) and not w.due(101.0)
    w.fresh(101.0)
    assert w.due(101.6)
    assert not Watchdog(None).due(1e9)
