"""Rebuilding EpisodeRecords from crowd-state/status streams gives the in-process records, in any arrival order."""
from __future__ import annotations

import random

import numpy as np
import pytest

from snce_nav.eval.metrics import summarize
from snce_nav.eval.rollout import run_episodes
from snce_nav.policies.registry import make_policy
from snce_nav.ros.convert import episode_time, executed_action, human_next_velocities, observation_from_state, state_from_sim
from snce_nav.ros.episodes import EpisodeAssembler
from snce_nav.ros.errors import EpisodeAssemblyError
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.sim.crowd_sim import CrowdSim
from ros_support import episode_messages

CONFIG = SimConfig()
ARRAYS = ("rewards", "d_min", "robot_path", "human_paths", "human_starts", "human_goals", "robot_goal", "human_radius",
          "robot_vel", "robot_theta", "human_vel", "actions")


@pytest.fixture(scope="module")
def records():
    return run_episodes(make_policy("orca"), CONFIG, phase_seeds("test", 6))


def assert_same(a, b):
    assert (a.seed, a.outcome, a.time, a.ret, a.dt, a.v_pref, a.robot_radius, a.phase) == \
           (b.seed, b.outcome, b.time, b.ret, b.dt, b.v_pref, b.robot_radius, b.phase)
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def stream(records):
    messages = []
    for k, rec in enumerate(records):
        states, status = episode_messages(rec, episode_id=k)
        messages += [("state", s) for s in states] + [("status", status)]
    return messages


def feed(assembler, messages):
    out = []
    for kind, m in messages:
        out += assembler.add_state(m) if kind == "state" else assembler.add_status(m)
    return out


def test_records_rebuilt_from_messages_equal_the_in_process_ones(records):
    rebuilt = feed(EpisodeAssembler(CONFIG), stream(records))
    assert len(rebuilt) == len(records)
    for a, b in zip(rebuilt, records):
        assert_same(a, b)
    assert summarize(rebuilt) == summarize(records)


def test_arrival_order_across_topics_does_not_matter(records):
    messages = stream(records)
    random.Random(3).shuffle(messages)  # far worse than DDS ever reorders between topics
    rebuilt = sorted(feed(EpisodeAssembler(CONFIG, keep=len(records) + 1), messages), key=lambda r: r.seed)
    for a, b in zip(rebuilt, records):
        assert_same(a, b)


def test_a_lost_state_drops_only_that_episode_and_duplicates_are_ignored(records):
    messages = stream(records)
    lost = next(i for i, (kind, m) in enumerate(messages) if kind == "state" and m.episode_id == 1 and m.step == 5)
    messages.pop(lost)
    messages.insert(3, messages[2])  # a duplicate of an episode-0 state
    asm = EpisodeAssembler(CONFIG, keep=2)
    rebuilt = feed(asm, messages)
    asm.flush()
    assert [r.seed for r in rebuilt] == [r.seed for k, r in enumerate(records) if k != 1]
    assert asm.dropped == 1 and "episode 1" in asm.problems[0]
    assert asm.duplicates == 1


def test_a_simulator_with_other_settings_is_detected(records):
    states, status = episode_messages(records[0], episode_id=0)
    asm = EpisodeAssembler(SimConfig(discomfort_dist=0.5))
    for s in states:
        asm.add_state(s)
    with pytest.raises(EpisodeAssemblyError, match="return"):
        asm.add_status(status)


def test_observation_from_a_state_is_the_simulators_observation():
    sim = CrowdSim(CONFIG)
    obs = sim.reset([1003])
    for _ in range(7):
        obs, _ = sim.step(np.full((1, 2), 0.3))
    state = state_from_sim(sim, 0, episode_id=0, stamp_ns=0)
    got = observation_from_state(state, CONFIG.dt)
    for name in ("robot_pos", "robot_vel", "robot_theta", "robot_goal", "robot_radius", "robot_v_pref", "human_pos",
                 "human_vel", "human_radius", "human_mask", "time", "active"):
        np.testing.assert_array_equal(getattr(got, name), getattr(obs, name), err_msg=name)
    # privileged policies: the humans' next velocities recomputed from the state alone
    np.testing.assert_array_equal(human_next_velocities(CONFIG, state), obs.human_next_vel)


def test_episode_time_rounds_like_the_simulator():
    sim = CrowdSim(SimConfig(dt=0.1, time_limit=30.0))
    sim.reset([1000])
    for step in range(1, 120):
        sim.step(np.zeros((1, 2)))
        if sim.done[0]:
            break
        assert episode_time(step, 0.1) == sim.time[0]


def test_unicycle_action_is_recovered_from_consecutive_states():
    config = SimConfig(kinematics="unicycle")
    sim = CrowdSim(config)
    sim.reset([1000])
    prev = state_from_sim(sim, 0, episode_id=0, stamp_ns=0)
    sim.step(np.array([[0.7, -0.4]]))
    nxt = state_from_sim(sim, 0, episode_id=0, stamp_ns=0)
    np.testing.assert_allclose(executed_action(prev, nxt, holonomic=False), [0.7, -0.4], atol=1e-12)
