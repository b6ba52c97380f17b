"""Demonstrations from a robot's own topics: a bag of ``odom``, ``people``, ``goal_pose`` and ``cmd_vel``
(what ``ros2 bag record`` on a robot among people holds) -> crowd episodes (``EpisodeRecord``), written as a
normal demonstration bag by ``convert_robot_bag`` (``snce-nav bag convert-robot``).

Topics (defaults; a namespaced name such as ``/robot1/odom`` is found by itself when it is the only one of
its type ending in the same name): ``/odom`` (nav_msgs/Odometry: pose in the global frame, twist in the
body frame, REP-105/103), ``/people`` (geometry_msgs/PoseArray in odom's frame), ``/goal_pose``
(geometry_msgs/PoseStamped in odom's frame), ``/cmd_vel`` (geometry_msgs/Twist or TwistStamped, body
frame). Messages in another frame than odom's are counted and left out (no tf here).

Timeline: odom, people and goal_pose by their header stamps (the robot's clock); cmd_vel by the time the
bag logged it. A step is an odom message at least 3/4 dt after the previous step (odom faster than 1/dt is
subsampled); its people are the people message of the same stamp, else the latest before it; its goal is
the latest goal_pose stamped at or before it.

Episodes: a new goal (another stamp or position) or a jump of the robot (more than ``JUMP`` m between two
steps: a relocalization, or the simulator's next episode) starts one. An episode ends, as CrowdSim ends
it, at the first step that reaches the goal (within the robot's radius), touches a person (swept
distance of the step's motion) or reaches ``time_limit - 1`` s; one cut by a new goal before that ends
ABORTED. People velocities are estimated from the positions by ``robot_frames.PeopleTracker`` (as
policy_node does with PoseArray people), each step's people put in the order of the previous step's by
nearest match (so person i is the same person throughout).

Labels: the action of step k is the last cmd_vel logged before the odom of step k+1 (zero when that
command is older than ``cmd_timeout``: the robot's base stops then), turned from the body frame at step
k's heading into the simulator's convention (``robot_frames.body_to_action``) and bounded as sim_node
bounds it (v_pref; a unicycle's turn to ``rotation_limit``).

Nothing is dropped silently: every skipped episode, step and message is counted by reason
(``Conversion.skipped``, printed by ``summary``): episodes with a gap in the stamps (more than
``max_gap``, default 1.5 dt, between two steps, or no people message within it), episodes whose number
of people changes (a dataset episode holds a fixed crowd), episodes without a step, the unfinished
episode at the end of the bag, odom before the first goal, steps after an episode ended before a new goal.
A bag that cannot serve (another robot's topics, no goal, truncated or damaged) raises BagReadError in
one line naming the bag and what is missing or damaged.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from snce_nav.data import messages as m
from snce_nav.data.errors import BagReadError
from snce_nav.data.mcap_file import scan_files
from snce_nav.data.reader import bag_files
from snce_nav.data.robot_frames import PeopleTracker, body_to_action, to_world, yaw_of
from snce_nav.data.writer import write_episodes
from snce_nav.sim.config import Kinematics, SimConfig
from snce_nav.sim.episode import EpisodeRecord, Outcome
from snce_nav.sim.rules import crowdnav_reward, discounted_return, swept_distance

ODOM, PEOPLE, GOAL, CMD_VEL = "odom", "people", "goal", "cmd_vel"
DEFAULT_TOPICS = {ODOM: "/odom", PEOPLE: "/people", GOAL: "/goal_pose", CMD_VEL: "/cmd_vel"}
TYPES = {ODOM: ("nav_msgs/msg/Odometry",), PEOPLE: ("geometry_msgs/msg/PoseArray",),
         GOAL: ("geometry_msgs/msg/PoseStamped",), CMD_VEL: (m.TWIST, m.TWIST_STAMPED)}
JUMP = 1.0  # m between two steps: a new episode (as policy_node's StandardController)
PEOPLE_GATE = 1.0  # m: the farthest a person is matched to one of the previous step
GENERATOR = "snce-nav bag convert-robot"

SKIP_TEXT = {
    "gap": "episode(s) with a gap in the stamps",
    "people_count": "episode(s) whose number of people changes",
    "no_step": "episode(s) without a step",
    "unfinished": "unfinished episode(s) at the end of the bag",
    "before_goal": "odom message(s) before the first goal_pose",
    "after_end": "step(s) after an episode ended, before a new goal",
    "other_frame": "message(s) in another frame than odom's",
    "duplicate": "odom message(s) repeating a stamp",
}


@dataclass
class Conversion:
    """The episodes of a robot-topics bag and what was left out (``skipped``: reason -> count)."""

    bag: str
    episodes: list[EpisodeRecord]
    skipped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SKIP_TEXT, 0))
    messages: dict[str, int] = field(default_factory=dict)  # topic -> messages read
    topics: dict[str, str] = field(default_factory=dict)  # role -> topic name used
    subsampled: int = 0  # odom messages between steps (odom faster than 1/dt)
    largest_gap: float = 0.0  # s, of the episodes skipped for a gap
    unfinished_steps: int = 0

    @property
    def steps(self) -> int:
        return sum(ep.steps for ep in self.episodes)

    def skipped_text(self) -> str:
        parts = []
        for key, count in self.skipped.items():
            if count:
                text = f"{count} {SKIP_TEXT[key]}"
                if key == "gap":
                    text += f" (largest {self.largest_gap:.3f} s)"
                elif key == "unfinished":
                    text += f" ({self.unfinished_steps} steps)"
                parts.append(text)
        return ", ".join(parts) or "nothing"

    def summary(self) -> str:
        outcomes: dict[str, int] = {}
        for ep in self.episodes:
            outcomes[ep.outcome.label] = outcomes.get(ep.outcome.label, 0) + 1
        counts = ", ".join(f"{n} {k}" for k, n in outcomes.items())
        sub = f"; {self.subsampled} odom messages between steps unused" if self.subsampled else ""
        return (f"{self.bag}: {len(self.episodes)} episode(s) ({counts}), {self.steps} steps; skipped: "
                f"{self.skipped_text()}{sub}")


# -- reading -------------------------------------------------------------------------------------------
def _pick_topics(where: str, found: dict[str, str], topics: dict[str, str]) -> dict[str, str]:
    """role -> topic: the one asked for, else the only topic of the role's type ending in its name."""
    chosen = {}
    listing = ", ".join(f"{t} ({ty})" for t, ty in sorted(found.items())) or "none"
    for role, topic in topics.items():
        if topic not in found:
            tail = "/" + DEFAULT_TOPICS[role].rsplit("/", 1)[-1]
            same = [t for t, ty in found.items() if t.endswith(tail) and ty in TYPES[role]]
            if topic == DEFAULT_TOPICS[role] and len(same) == 1:
                topic = same[0]
            else:
                flag = "--goal-topic" if role == GOAL else f"--{role.replace('_', '-')}-topic"
                raise BagReadError(f"{where}: no {topic} topic ({' or '.join(TYPES[role])}), which a robot-topics "
                                   f"bag needs; the bag holds: {listing} (another name: {flag})")
        if found[topic] not in TYPES[role]:
            raise BagReadError(f"{where}: topic {topic} is {found[topic]}, not {' or '.join(TYPES[role])}")
        chosen[role] = topic
    return chosen


def _stamp(header: Any) -> int:
    return int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)


def _read(path: Path, topics: dict[str, str], out: Conversion) -> dict[str, list]:
    """The decoded messages per role, as plain tuples, in log order."""
    where = str(path)
    scan = scan_files(bag_files(path)[0], summary=True)
    if scan.foreign:
        raise BagReadError(scan.foreign)
    if not scan.complete:
        state = "truncated" if scan.truncated else "damaged"
        raise BagReadError(f"{where}: bag is {state} ({scan.problem}); nothing is converted from a damaged bag")
    found = {c.topic: (scan.schemas[c.schema_id].name if c.schema_id in scan.schemas else "")
             for c in scan.channels.values()}
    chosen = _pick_topics(where, found, topics)
    out.topics = chosen
    role_of = {c.id: role for c in scan.channels.values() for role, t in chosen.items() if c.topic == t}
    store = m.typestore()
    rows: dict[str, list] = {ODOM: [], PEOPLE: [], GOAL: [], CMD_VEL: []}
    for log_time, _, cid, data in sorted(scan.messages, key=lambda x: (x[0], x[1])):
        role = role_of.get(cid)
        if role is None:
            continue
        topic = chosen[role]
        try:
            msg = store.deserialize_cdr(data, found[topic])
        except Exception as err:
            raise BagReadError(f"{where}: topic {topic}: message logged at {log_time} ns does not decode: "
                               f"{err}") from None
        out.messages[topic] = out.messages.get(topic, 0) + 1
        if role == ODOM:
            q, p, t = msg.pose.pose.orientation, msg.pose.pose.position, msg.twist.twist.linear
            rows[ODOM].append((log_time, _stamp(msg.header), msg.header.frame_id, p.x, p.y,
                               yaw_of(q.x, q.y, q.z, q.w), t.x, t.y))
        elif role == PEOPLE:
            pos = np.array([[q.position.x, q.position.y] for q in msg.poses], dtype=np.float64).reshape(-1, 2)
            rows[PEOPLE].append((log_time, _stamp(msg.header), msg.header.frame_id, pos))
        elif role == GOAL:
            rows[GOAL].append((log_time, _stamp(msg.header), msg.header.frame_id, msg.pose.position.x,
                               msg.pose.position.y))
        else:
            twist = getattr(msg, "twist", msg)
            rows[CMD_VEL].append((log_time, twist.linear.x, twist.linear.y, twist.angular.z))
    for role in (ODOM, GOAL):
        if not rows[role]:
            raise BagReadError(f"{where}: topic {chosen[role]} holds no message")
    return rows


# -- episodes ------------------------------------------------------------------------------------------
def _order_like(prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """``cur`` (N, 2) reordered so that row i is the detection nearest row i of ``prev`` (greedy, closest pairs
    first, within PEOPLE_GATE; the rest in their order)."""
    if len(prev) != len(cur) or not len(cur):
        return cur
    dist = np.hypot(cur[:, None, 0] - prev[None, :, 0], cur[:, None, 1] - prev[None, :, 1])
    slot = np.full(len(cur), -1)
    used = np.zeros(len(prev), dtype=bool)
    for flat in np.argsort(dist, axis=None, kind="stable"):
        i, j = divmod(int(flat), len(prev))
        if dist[i, j] > PEOPLE_GATE:
            break
        if slot[i] < 0 and not used[j]:
            slot[i], used[j] = j, True
    free = iter(np.flatnonzero(~used))
    for i in range(len(cur)):
        if slot[i] < 0:
            slot[i] = next(free)
    out = np.empty_like(cur)
    out[slot] = cur
    return out


def _bounded(action: np.ndarray, config: SimConfig) -> np.ndarray:
    """As sim_node executes a command: scaled down to v_pref; a unicycle's turn clipped to rotation_limit."""
    v = config.robot_v_pref
    if config.kinematics is Kinematics.HOLONOMIC:
        speed = math.hypot(action[0], action[1])
        return action * (v / speed) if speed > v else action
    return np.array([float(np.clip(action[0], -v, v)),
                     float(np.clip(action[1], -config.rotation_limit, config.rotation_limit))])


@dataclass
class _Step:
    log: int
    stamp: int
    x: float
    y: float
    yaw: float
    vel: tuple[float, float]
    people: np.ndarray | None  # (N, 2), None: no people message within max_gap
    goal: tuple  # (stamp, x, y)


def _episode(steps: list[_Step], cmds: list[tuple], cmd_logs: list[int], config: SimConfig, cmd_timeout: float,
             index: int, cut: bool) -> tuple[EpisodeRecord | None, int]:
    """The episode of one goal's steps (already checked for gaps and crowd size): (record, steps left after its
    end). One that did not end before its steps ran out is ABORTED when ``cut`` (a new goal came), else None."""
    dt, n = config.dt, len(steps[0].people)
    pos = np.array([[s.x, s.y] for s in steps])
    theta = np.array([s.yaw % (2 * math.pi) for s in steps])
    people = [steps[0].people]
    for s in steps[1:]:
        people.append(_order_like(people[-1], s.people))
    humans = np.stack(people).reshape(len(steps), n, 2)
    tracker = PeopleTracker(gate=PEOPLE_GATE, max_age=max(1.0, 4 * dt))
    human_vel = np.stack([tracker.update(humans[k], steps[k].stamp / 1e9) for k in range(len(steps))])
    goal = np.array(steps[0].goal[1:], dtype=np.float64)
    actions, codes, d_min = [], [], []
    end = None
    for k in range(len(steps) - 1):
        logged = steps[k + 1].log
        i = bisect.bisect_left(cmd_logs, logged) - 1
        if i >= 0 and logged - cmds[i][0] <= cmd_timeout * 1e9:
            _, lx, ly, az = cmds[i]
            action = _bounded(body_to_action(lx, ly, az, config.kinematics, float(theta[k]), dt), config)
        else:
            action = np.zeros(2)
        actions.append(action)
        span = max((steps[k + 1].stamp - steps[k].stamp) / 1e9, 1e-9)
        robot_v = (pos[k + 1] - pos[k]) / span
        human_v = (humans[k + 1] - humans[k]) / span
        dist = swept_distance(humans[k] - pos[k], human_v - robot_v, span) - config.human_radius - config.robot_radius
        d = float(dist.min()) if n else math.inf
        d_min.append(d)
        time_k = (steps[k].stamp - steps[0].stamp) / 1e9
        if time_k >= config.time_limit - 1:
            outcome = Outcome.TIMEOUT
        elif d < 0:
            outcome = Outcome.COLLISION
        elif math.hypot(*(pos[k + 1] - goal)) < config.robot_radius:
            outcome = Outcome.SUCCESS
        else:
            outcome = Outcome.RUNNING
        codes.append(int(outcome))
        if outcome is not Outcome.RUNNING:
            end = k + 1
            break
    if end is None:
        if not cut:
            return None, 0
        end = len(steps) - 1
        codes[-1] = int(Outcome.ABORTED)
    T = end
    rewards = crowdnav_reward(config, np.array(d_min), np.array(codes))
    world_vel = np.array([s.vel for s in steps[:T + 1]])
    record = EpisodeRecord(
        seed=index, outcome=Outcome(codes[-1]), time=(steps[T].stamp - steps[0].stamp) / 1e9,
        ret=discounted_return(rewards, config.gamma, dt, config.robot_v_pref),
        robot_path=pos[:T + 1], human_paths=humans[:T + 1], human_goals=humans[T].copy(), robot_goal=goal,
        robot_radius=config.robot_radius, human_radius=np.full(n, config.human_radius), dt=dt,
        v_pref=config.robot_v_pref, rewards=rewards, d_min=np.array(d_min), robot_vel=world_vel,
        robot_theta=theta[:T + 1], human_vel=human_vel[:T + 1], actions=np.array(actions).reshape(T, 2),
        phase="train", episode_id=index, start_time_ns=steps[0].stamp,
        extra={"human_v_pref": np.full(n, config.human_v_pref)})
    return record, len(steps) - 1 - T


def read_robot_topics(path: Path | str, config: SimConfig | None = None, *, topics: dict[str, str] | None = None,
                      cmd_timeout: float = 0.5, max_gap: float | None = None) -> Conversion:
    """The episodes of a robot-topics bag (the module's docstring says how), with what was skipped.

    ``config``: the robot's and the people's sizes and speeds, the step ``dt``, the kinematics and
    ``time_limit`` (SimConfig's defaults when None). ``topics``: role (odom, people, goal, cmd_vel) ->
    topic name, for those that differ from ``DEFAULT_TOPICS``. Raises BagReadError when no episode results.
    """
    path = Path(path)
    config = config or SimConfig()
    wanted = {**DEFAULT_TOPICS, **(topics or {})}
    out = Conversion(str(path), [])
    rows = _read(path, wanted, out)
    dt_ns = round(config.dt * 1e9)
    gap_ns = round((max_gap if max_gap else 1.5 * config.dt) * 1e9)
    frame = rows[ODOM][0][2]
    for role in (PEOPLE, GOAL):
        keep = [r for r in rows[role] if r[2] == frame]
        out.skipped["other_frame"] += len(rows[role]) - len(keep)
        rows[role] = keep
    if not rows[GOAL]:
        raise BagReadError(f"{path}: topic {out.topics[GOAL]}: no goal in odom's frame '{frame}' "
                           f"({out.skipped['other_frame']} messages in other frames)")
    odoms = [r for r in rows[ODOM] if r[2] == frame]
    out.skipped["other_frame"] += len(rows[ODOM]) - len(odoms)
    odoms.sort(key=lambda r: r[1])
    goals = sorted({(stamp, x, y): log for log, stamp, _, x, y in rows[GOAL]}.items(), key=lambda g: (g[0][0], g[1]))
    goals = [(g[0][0], *g[0]) for g in goals]  # (stamp, stamp, x, y), by stamp, then as logged
    goals.sort()
    goal_stamps = [g[0] for g in goals]
    people = {}
    for _, stamp, _, pos in rows[PEOPLE]:
        people.setdefault(stamp, pos)
    people_stamps = sorted(people)
    cmds = rows[CMD_VEL]
    cmd_logs = [c[0] for c in cmds]

    steps: list[_Step] = []
    last = None
    for log, stamp, _, x, y, yaw, bvx, bvy in odoms:
        if last is not None and stamp == last:
            out.skipped["duplicate"] += 1
            continue
        if last is not None and stamp - last < 0.75 * dt_ns:
            out.subsampled += 1
            continue
        last = stamp
        g = bisect.bisect_right(goal_stamps, stamp) - 1
        if g < 0:
            out.skipped["before_goal"] += 1
            continue
        p = bisect.bisect_right(people_stamps, stamp) - 1
        seen = people[people_stamps[p]] if p >= 0 and stamp - people_stamps[p] <= gap_ns else None
        steps.append(_Step(log, stamp, x, y, yaw, to_world(bvx, bvy, yaw), seen, goals[g][1:]))

    # segments: one per goal, cut where the robot jumps
    segments: list[list[_Step]] = []
    for s in steps:
        cur = segments[-1] if segments else None
        jump = math.hypot(s.x - cur[-1].x, s.y - cur[-1].y) > JUMP if cur else False
        if cur is None or s.goal != cur[-1].goal or (jump and s.stamp - cur[-1].stamp <= gap_ns):  # a gap is no jump
            segments.append([s])
        else:
            cur.append(s)
    for i, seg in enumerate(segments):
        final = i == len(segments) - 1
        gaps = [(b.stamp - a.stamp) / 1e9 for a, b in zip(seg, seg[1:])]
        if any(s.people is None for s in seg) or any(g * 1e9 > gap_ns for g in gaps):
            out.skipped["gap"] += 1
            missing = [gap_ns / 1e9] if any(s.people is None for s in seg) else []
            out.largest_gap = max([out.largest_gap, *[g for g in gaps if g * 1e9 > gap_ns], *missing])
            continue
        if len({len(s.people) for s in seg}) > 1:
            out.skipped["people_count"] += 1
            continue
        if len(seg) < 2:
            out.skipped["no_step"] += 1
            continue
        record, left = _episode(seg, cmds, cmd_logs, config, cmd_timeout, len(out.episodes), cut=not final)
        if record is None:
            out.skipped["unfinished"] += 1
            out.unfinished_steps += len(seg) - 1
            continue
        out.episodes.append(record)
        out.skipped["after_end"] += left
    if not out.episodes:
        raise BagReadError(f"{path}: no demonstration episode in the bag; skipped: {out.skipped_text()}")
    return out


def convert_robot_bag(path: Path | str, out: Path | str, config: SimConfig | None = None,
                      **options: Any) -> Conversion:
    """Convert a robot-topics bag into a demonstration bag at ``out`` (``snce-nav collect``'s layout; the
    executed command is the label: metadata ``noise`` 0); ``options``: those of ``read_robot_topics``."""
    config = config or SimConfig()
    result = read_robot_topics(path, config, **options)
    meta = {"generator": GENERATOR, "source": str(path), "noise": 0, "sim_config": config.to_dict(),
            "robot_topics": result.topics, "skipped": {k: v for k, v in result.skipped.items() if v},
            "cmd_timeout": options.get("cmd_timeout", 0.5)}
    write_episodes(out, result.episodes, meta, kinematics=config.kinematics)
    return result


__all__ = ["DEFAULT_TOPICS", "Conversion", "convert_robot_bag", "read_robot_topics"]
