"""The ORCA robot's two modes against the reference re-statement, with randomized humans.

Default (``orca``): every episode's ORCA problem holds that episode's humans, as a reference whose
simulator is built afresh. ``orca-crowdnav``: the reference's own behaviour, one RVO simulator built
at the first step of the run and then only moved, so later episodes keep the first episode's radii.
"""
import json

import numpy as np
import pytest
from crowdnav_reference import Agent, ReferenceOrcaRobot, run_orca_robot_episodes

from snce_nav.cli.main import main
from snce_nav.eval.rollout import run_episodes
from snce_nav.policies.orca_policy import OrcaPolicy
from snce_nav.policies.registry import available_policies, make_policy
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.sim.crowd_sim import CrowdObservation

SEEDS = phase_seeds("test", 40)  # 1000-1039: the two modes part on most of them
CONFIG = SimConfig(randomize_attributes=True)


@pytest.fixture(scope="module")
def reference():
    """The reference's (outcome, time, return) per seed, run in order, for both ways of keeping the simulator."""
    return {mode: run_orca_robot_episodes(SEEDS, ReferenceOrcaRobot(persistent=mode == "persistent"), randomize=True)
            for mode in ("fresh", "persistent")}


def results(records):
    return [(r.outcome.name.lower(), r.time, r.ret) for r in records]


def assert_same_episodes(ours, ref):
    assert [o[:2] for o in ours] == [r[:2] for r in ref]  # outcome and time, exactly
    np.testing.assert_allclose([o[2] for o in ours], [r[2] for r in ref], rtol=0, atol=1e-9)


def test_the_reference_modes_agree_on_the_first_episode_and_part_later(reference):
    fresh, persistent = reference["fresh"], reference["persistent"]
    assert fresh[0] == persistent[0]
    assert sum(f[0] != p[0] for f, p in zip(fresh, persistent)) >= 1  # an outcome changes (seed 1018)
    assert sum(abs(f[2] - p[2]) > 1e-6 for f, p in zip(fresh, persistent)) >= 20  # and most returns


def test_default_orca_robot_matches_a_fresh_simulator_per_episode(reference):
    ours = results(run_episodes(make_policy("orca"), CONFIG, SEEDS))
    assert_same_episodes(ours, reference["fresh"])


def test_orca_crowdnav_from_the_command_line_matches_the_references_kept_simulator(tmp_path, reference):
    out = tmp_path / "orca-crowdnav.json"
    assert main(["evaluate", "--policy", "orca-crowdnav", "--episodes", str(len(SEEDS)), "--randomize-attributes",
                 "--no-progress", "--json", str(out)]) == 0
    ours = [(e["outcome"], e["time"], e["return"]) for e in json.loads(out.read_text())["per_episode"]]
    assert_same_episodes(ours, reference["persistent"])
    assert "orca-crowdnav" in available_policies()


def test_the_kept_simulator_spans_batches_and_runs_of_one_policy_object(reference):
    policy = OrcaPolicy(persistent_simulator=True)
    assert policy.name == "orca-crowdnav" and OrcaPolicy().name == "orca"
    first = run_episodes(policy, CONFIG, SEEDS[:1])
    rest = run_episodes(policy, CONFIG, SEEDS[1:], batch_size=7)  # later runs and batches keep the radii
    assert_same_episodes(results(first + rest), reference["persistent"])
    # a new object starts over: its first episode (seed 1001) is the reference's fresh one
    again = results(run_episodes(OrcaPolicy(persistent_simulator=True), CONFIG, SEEDS[1:2]))
    assert_same_episodes(again, reference["fresh"][1:2])


def observation(robot, humans, present):
    """A one-episode observation of hand-placed reference agents; ``present`` masks humans."""
    return CrowdObservation(
        robot_pos=np.array([[robot.px, robot.py]]), robot_vel=np.array([[robot.vx, robot.vy]]),
        robot_theta=np.zeros(1), robot_goal=np.array([[robot.gx, robot.gy]]), robot_radius=np.array([robot.radius]),
        robot_v_pref=np.array([robot.v_pref]), human_pos=np.array([[(h.px, h.py) for h in humans]]),
        human_vel=np.array([[(h.vx, h.vy) for h in humans]]), human_radius=np.array([[h.radius for h in humans]]),
        human_mask=np.array([present]), time=np.zeros(1), active=np.ones(1, dtype=bool))


def test_the_kept_simulator_is_rebuilt_when_the_number_of_humans_changes():
    rng = np.random.default_rng(2)
    ours, ref = OrcaPolicy(persistent_simulator=True), ReferenceOrcaRobot(persistent=True)
    ours.reset(SimConfig(), 1)
    # counts of present humans, step by step: the reference builds its simulator at 1, 3 and 4
    for step, count in enumerate([5, 5, 3, 5, 5]):
        robot = Agent()
        robot.px, robot.py, robot.gx, robot.gy = 0.0, -1.0, 0.0, 4.0
        robot.vx, robot.vy = 0.0, 0.5
        humans = []
        for _ in range(5):
            h = Agent(radius=rng.uniform(0.3, 0.5))
            h.px, h.py = rng.uniform(-1.2, 1.2), rng.uniform(-0.2, 1.5)
            h.vx, h.vy = rng.uniform(-0.5, 0.5, 2)
            humans.append(h)
        present = [True] * count + [False] * (5 - count)
        expected = ref.predict(robot, humans[:count])
        np.testing.assert_allclose(ours.act(observation(robot, humans, present))[0], expected, atol=1e-6, rtol=0,
                                   err_msg=f"step {step}")
    assert ref.builds == 3
    # and the radii matter in these crowded scenes: a fresh simulator gives another velocity at step 4
    assert not np.allclose(ours.act(observation(robot, humans, [True] * 5))[0],
                           OrcaPolicy().act(observation(robot, humans, [True] * 5))[0], atol=1e-3)
