"""Batched ORCA against the RVO2 library (pyrvo): the same velocities on random configurations."""
import numpy as np
import pyrvo
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from snce_nav.sim.orca import OrcaParams, crowd_orca_velocities, orca_velocities, preferred_velocity


def rvo2_velocity(pos, vel, rad, max_speed, pref, params=OrcaParams()):
    """Slot 0's new velocity from a fresh RVO2 simulator, the way CrowdNav's ORCA policy asks for it."""
    args = (params.neighbor_dist, params.max_neighbors, params.time_horizon, params.time_horizon_obst)
    sim = pyrvo.RVOSimulator(params.time_step, *args, 0.3, 1.0)
    for k in range(len(pos)):
        sim.add_agent(tuple(map(float, pos[k])), *args, float(rad[k]), float(max_speed if k == 0 else 1.0),
                      tuple(map(float, vel[k])))
    sim.set_agent_pref_velocity(0, tuple(map(float, pref)))
    for k in range(1, len(pos)):
        sim.set_agent_pref_velocity(k, (0.0, 0.0))
    sim.do_step()
    return np.array(sim.get_agent_velocity(0).to_tuple())


def random_problems(rng, P, K, spread):
    pos = rng.uniform(-spread, spread, (P, K, 2))
    vel = rng.uniform(-1.2, 1.2, (P, K, 2))
    rad = rng.choice([0.31, 0.46, 0.51], size=(P, K))
    max_speed = rng.uniform(0.5, 1.5, P)
    pref = rng.uniform(-1.5, 1.5, (P, 2))
    return pos, vel, rad, max_speed, pref


@pytest.mark.parametrize("spread,K", [(4.0, 6), (1.5, 6), (8.0, 12)])
def test_orca_matches_rvo2_on_thousands_of_random_configurations(spread, K):
    # spread 1.5 packs agents so that many overlap (RVO2's collision branch) and LP3 runs;
    # K = 12 > max_neighbors = 10 exercises the neighbour cut, spread 8 the neighbour distance.
    rng = np.random.default_rng(int(spread * 10) + K)
    P = 2000
    pos, vel, rad, vmax, pref = random_problems(rng, P, K, spread)
    ours = orca_velocities(pos, vel, rad, np.ones((P, K), bool), vmax, pref)
    ref = np.stack([rvo2_velocity(pos[p], vel[p], rad[p], vmax[p], pref[p]) for p in range(P)])
    np.testing.assert_allclose(ours, ref, atol=1e-6, rtol=0)


def test_invalid_agents_are_ignored_like_absent_ones():
    rng = np.random.default_rng(3)
    pos, vel, rad, vmax, pref = random_problems(rng, 300, 6, 3.0)
    valid = np.ones((300, 6), bool)
    valid[:, 4:] = False
    ours = orca_velocities(pos, vel, rad, valid, vmax, pref)
    ref = np.stack([rvo2_velocity(pos[p, :4], vel[p, :4], rad[p, :4], vmax[p], pref[p]) for p in range(300)])
    np.testing.assert_allclose(ours, ref, atol=1e-6, rtol=0)


finite = st.floats(-5, 5, allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(finite, finite, st.floats(-1, 1), st.floats(-1, 1)), min_size=1, max_size=7),
       st.tuples(st.floats(-2, 2), st.floats(-2, 2)), st.floats(0.3, 1.5))
def test_orca_property_matches_rvo2_and_respects_max_speed(agents, pref, vmax):
    a = np.array(agents, dtype=np.float64)
    pos, vel = a[None, :, :2], a[None, :, 2:]
    rad = np.full((1, len(a)), 0.31)
    ours = orca_velocities(pos, vel, rad, np.ones((1, len(a)), bool), np.array([vmax]), np.array([pref]))[0]
    # exactly coincident agents give NaN in RVO2 too (0/0); equal_nan compares those
    ref = rvo2_velocity(pos[0], vel[0], rad[0], vmax, pref)
    np.testing.assert_allclose(ours, ref, atol=1e-6, rtol=0)
    if np.isfinite(ours).all():
        # RVO2's float32 linear program 3 (overlapping agents) can end a hair outside the max-speed circle
        # (e.g. 1.0000385 for vmax 1, agents 0.25 m apart): never more than RVO2 itself
        assert np.hypot(*ours) <= max(vmax, float(np.hypot(*ref))) * (1 + 1e-5)


def test_crowd_layout_equals_per_agent_problems():
    """crowd_orca_velocities (all agents of an episode at once) = one RVO2 problem per agent."""
    rng = np.random.default_rng(7)
    E, M = 40, 6
    pos = rng.uniform(-4, 4, (E, M, 2))
    vel = rng.uniform(-1, 1, (E, M, 2))
    goal = rng.uniform(-4, 4, (E, M, 2))
    radius = np.full((E, M), 0.3)
    vmax = np.ones((E, M))
    safety = np.full((E, M), 0.15)
    ours = crowd_orca_velocities(pos, vel, goal, radius, np.ones((E, M), bool), np.ones((E, M), bool), vmax,
                                 safety)
    for e in range(E):
        for i in range(M):
            order = [i] + [j for j in range(M) if j != i]
            pref = preferred_velocity(pos[e, i], goal[e, i])
            ref = rvo2_velocity(pos[e, order], vel[e, order], radius[e, order] + 0.01 + 0.15, 1.0, pref)
            np.testing.assert_allclose(ours[e, i], ref, atol=1e-6, rtol=0)


def test_preferred_velocity_is_clipped_to_unit_length_not_v_pref():
    v = preferred_velocity(np.array([[0.0, 0.0], [0.0, 0.0]]), np.array([[3.0, 4.0], [0.3, 0.4]]))
    np.testing.assert_allclose(v, [[0.6, 0.8], [0.3, 0.4]])
