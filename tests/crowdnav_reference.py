"""An independent, deliberately plain re-statement of CrowdNav's CrowdSim for tests.

Per-agent Python objects stepped one by one, numpy's *global* legacy generator seeded per case,
and the RVO2 library (pyrvo) solving each agent's ORCA problem exactly as crowd_nav/policy/orca.py
sets it up. It shares no code with snce_nav.sim: it is the oracle the batched simulator is checked
against.

The reference's robot ORCA policy is one object for the whole run: it builds its RVO simulator at its
first prediction and afterwards only moves the agents (new positions and velocities), building it
again only when the number of agents changes, so the radii it avoids stay those of the episode it
was built in. ``ReferenceOrcaRobot(persistent=True)`` does that; ``persistent=False`` builds a
fresh simulator at every prediction (the per-episode semantics).
"""
from __future__ import annotations

import numpy as np
import pyrvo
from numpy.linalg import norm


class Agent:
    def __init__(self, radius=0.3, v_pref=1.0):
        self.radius, self.v_pref = radius, v_pref
        self.px = self.py = self.gx = self.gy = self.vx = self.vy = 0.0
        self.theta = 0.0


def rvo_velocity(self_agent, others, safety_space, time_step=0.25):
    """crowd_nav ORCA.predict: a fresh simulator, agent 0 is self, others with pref velocity 0."""
    params = (10.0, 10, 5.0, 5.0)
    sim = pyrvo.RVOSimulator(time_step, *params, 0.3, 1.0)
    sim.add_agent((self_agent.px, self_agent.py), *params, self_agent.radius + 0.01 + safety_space,
                  self_agent.v_pref, (self_agent.vx, self_agent.vy))
    for o in others:
        sim.add_agent((o.px, o.py), *params, o.radius + 0.01 + safety_space, 1.0, (o.vx, o.vy))
    velocity = np.array((self_agent.gx - self_agent.px, self_agent.gy - self_agent.py))
    speed = np.linalg.norm(velocity)
    pref_vel = velocity / speed if speed > 1 else velocity
    sim.set_agent_pref_velocity(0, tuple(pref_vel))
    for i in range(len(others)):
        sim.set_agent_pref_velocity(i + 1, (0.0, 0.0))
    sim.do_step()
    return sim.get_agent_velocity(0).to_tuple()


def point_to_segment_dist(x1, y1, x2, y2, x3, y3):
    px, py = x2 - x1, y2 - y1
    if px == 0 and py == 0:
        return np.linalg.norm((x3 - x1, y3 - y1))
    u = ((x3 - x1) * px + (y3 - y1) * py) / (px * px + py * py)
    u = min(max(u, 0.0), 1.0)
    x, y = x1 + u * px, y1 + u * py
    return np.linalg.norm((x - x3, y - y3))


class ReferenceCrowdSim:
    def __init__(self, human_num=5, circle_radius=4.0, robot_visible=False, randomize=False,
                 rule="circle_crossing", square_width=10.0):
        self.human_num, self.circle_radius = human_num, circle_radius
        self.rule, self.square_width = rule, square_width
        self.robot_visible, self.randomize = robot_visible, randomize
        self.time_step, self.time_limit, self.discomfort_dist = 0.25, 25, 0.2

    def reset(self, seed):
        np.random.seed(seed)
        self.robot = Agent()
        r = self.robot
        r.px, r.py, r.gx, r.gy, r.theta = 0.0, -self.circle_radius, 0.0, self.circle_radius, np.pi / 2
        self.humans = []
        for _ in range(self.human_num):
            h = Agent()
            if self.randomize:
                h.v_pref = np.random.uniform(0.5, 1.5)
                h.radius = np.random.uniform(0.3, 0.5)
            if self.rule == "square_crossing":
                self._square_human(h)
                self.humans.append(h)
                continue
            while True:
                angle = np.random.random() * np.pi * 2
                px_noise = (np.random.random() - 0.5) * h.v_pref
                py_noise = (np.random.random() - 0.5) * h.v_pref
                px = self.circle_radius * np.cos(angle) + px_noise
                py = self.circle_radius * np.sin(angle) + py_noise
                collide = False
                for a in [self.robot] + self.humans:
                    min_dist = h.radius + a.radius + self.discomfort_dist
                    if norm((px - a.px, py - a.py)) < min_dist or norm((px - a.gx, py - a.gy)) < min_dist:
                        collide = True
                        break
                if not collide:
                    break
            h.px, h.py, h.gx, h.gy = px, py, -px, -py
            self.humans.append(h)
        self.global_time = 0.0

    def _square_human(self, h):
        sign = -1 if np.random.random() > 0.5 else 1
        while True:
            px = np.random.random() * self.square_width * 0.5 * sign
            py = (np.random.random() - 0.5) * self.square_width
            if not any(norm((px - a.px, py - a.py)) < h.radius + a.radius + self.discomfort_dist
                       for a in [self.robot] + self.humans):
                break
        while True:
            gx = np.random.random() * self.square_width * 0.5 * -sign
            gy = (np.random.random() - 0.5) * self.square_width
            if not any(norm((gx - a.gx, gy - a.gy)) < h.radius + a.radius + self.discomfort_dist
                       for a in [self.robot] + self.humans):
                break
        h.px, h.py, h.gx, h.gy = px, py, gx, gy

    def human_actions(self):
        acts = []
        for h in self.humans:
            others = [o for o in self.humans if o is not h]
            if self.robot_visible:
                others = others + [self.robot]
            acts.append(rvo_velocity(h, others, 0.0, self.time_step))
        return acts

    def step(self, action):
        """action: (vx, vy). Returns reward, done, outcome, dmin (over humans before a collision)."""
        human_actions = self.human_actions()
        dmin, collision = float("inf"), False
        for h in self.humans:
            px, py = h.px - self.robot.px, h.py - self.robot.py
            vx, vy = h.vx - action[0], h.vy - action[1]
            ex, ey = px + vx * self.time_step, py + vy * self.time_step
            d = point_to_segment_dist(px, py, ex, ey, 0, 0) - h.radius - self.robot.radius
            if d < 0:
                collision = True
                break
            elif d < dmin:
                dmin = d
        end = np.array((self.robot.px + action[0] * self.time_step, self.robot.py + action[1] * self.time_step))
        reaching_goal = norm(end - np.array((self.robot.gx, self.robot.gy))) < self.robot.radius
        if self.global_time >= self.time_limit - 1:
            reward, done, outcome = 0, True, "timeout"
        elif collision:
            reward, done, outcome = -0.25, True, "collision"
        elif reaching_goal:
            reward, done, outcome = 1, True, "success"
        elif dmin < self.discomfort_dist:
            reward, done, outcome = (dmin - self.discomfort_dist) * 0.5 * self.time_step, False, "danger"
        else:
            reward, done, outcome = 0, False, "nothing"
        self.robot.px, self.robot.py = end
        self.robot.vx, self.robot.vy = action
        for h, (vx, vy) in zip(self.humans, human_actions):
            h.px, h.py = h.px + vx * self.time_step, h.py + vy * self.time_step
            h.vx, h.vy = vx, vy
        self.global_time += self.time_step
        return reward, done, outcome, dmin

    def orca_robot_action(self, safety_space=0.15):
        return rvo_velocity(self.robot, self.humans, safety_space, self.time_step)


class ReferenceOrcaRobot:
    """crowd_nav/policy/orca.py as the robot's policy, kept across episodes like the reference's."""

    def __init__(self, safety_space=0.15, persistent=False, time_step=0.25):
        self.safety_space, self.persistent, self.time_step = safety_space, persistent, time_step
        self.sim = None
        self.builds = 0  # how many simulators were built (tests check when it rebuilds)

    def predict(self, robot, humans):
        if not self.persistent:
            return rvo_velocity(robot, humans, self.safety_space, self.time_step)
        params = (10.0, 10, 5.0, 5.0)
        if self.sim is not None and self.sim.get_num_agents() != len(humans) + 1:
            self.sim = None
        if self.sim is None:
            self.builds += 1
            self.sim = pyrvo.RVOSimulator(self.time_step, *params, 0.3, 1.0)
            self.sim.add_agent((robot.px, robot.py), *params, robot.radius + 0.01 + self.safety_space,
                               robot.v_pref, (robot.vx, robot.vy))
            for h in humans:
                self.sim.add_agent((h.px, h.py), *params, h.radius + 0.01 + self.safety_space, 1.0, (h.vx, h.vy))
        else:
            self.sim.set_agent_position(0, (robot.px, robot.py))
            self.sim.set_agent_velocity(0, (robot.vx, robot.vy))
            for i, h in enumerate(humans):
                self.sim.set_agent_position(i + 1, (h.px, h.py))
                self.sim.set_agent_velocity(i + 1, (h.vx, h.vy))
        velocity = np.array((robot.gx - robot.px, robot.gy - robot.py))
        speed = np.linalg.norm(velocity)
        pref_vel = velocity / speed if speed > 1 else velocity
        self.sim.set_agent_pref_velocity(0, tuple(pref_vel))
        for i in range(len(humans)):
            self.sim.set_agent_pref_velocity(i + 1, (0.0, 0.0))
        self.sim.do_step()
        return self.sim.get_agent_velocity(0).to_tuple()


def run_orca_robot_episodes(seeds, robot_policy, gamma=0.9, **sim_kwargs):
    """The reference's test loop: the episodes one after the other with one robot policy object.

    Returns one (outcome, time, discounted return) per seed, the return being sum_t gamma^(t dt v_pref) r_t.
    """
    results = []
    for seed in seeds:
        env = ReferenceCrowdSim(**sim_kwargs)
        env.reset(seed)
        ret, t, done, outcome = 0.0, 0, False, None
        while not done:
            action = robot_policy.predict(env.robot, env.humans)
            reward, done, outcome, _ = env.step(action)
            ret += gamma ** (t * env.time_step * env.robot.v_pref) * reward
            t += 1
        results.append((outcome, env.global_time, ret))
    return results
