"""Support for the multi-process ROS tests and the recorder benchmark (kept out of the shipped package).

``ros_graph``: node processes on a private domain and an in-process probe node. Every graph a test starts
lives on a random ROS_DOMAIN_ID with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, so DDS traffic stays on
loopback and parallel test runs do not see each other. The node processes are the package's ``NodeGraph``
(always ended: SIGINT, then SIGKILL; they also die with the test process), the probe its ``GraphClient``.

``prepare_episodes`` / ``replay``: real CrowdSim episodes (run in process with a policy), turned into the
messages sim_node publishes for them (``episode_messages``, the inverse of ``EpisodeAssembler.build``) and
published at a fixed message rate exactly as sim_node publishes them, so the recorder's consistency checks
apply to them as to a live simulation; ``count_bag_messages`` counts what a bag holds.

Tests import this module as ``ros_support`` (conftest.py puts tests/ on sys.path); so does
benchmarks/recorder_loss.py, which puts tests/ on sys.path itself. rclpy is imported only by ``ros_graph``
and ``replay``, so the assembler's tests run without it.
"""
from __future__ import annotations

import os
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Iterator, Sequence

import numpy as np

from snce_nav.data.conventions import FRAME_ID, outcome_to_status
from snce_nav.eval.rollout import run_episodes
from snce_nav.policies.registry import make_policy
from snce_nav.ros.cdr import CrowdStateData, agent_row, encode_crowd_state
from snce_nav.ros.episodes import StatusData
from snce_nav.ros.processes import DISCOVERY_RANGE, NodeGraph, random_domain_id
from snce_nav.sim.config import SimConfig, phase_seeds
from snce_nav.sim.episode import EpisodeRecord, Outcome

if TYPE_CHECKING:
    from snce_nav.ros.client import GraphClient


@contextmanager
def ros_graph(workdir: Path) -> Iterator[tuple[NodeGraph, "GraphClient"]]:
    """A NodeGraph (parameters files and logs in ``workdir``) and a probe GraphClient on the same fresh domain.

    Both are closed whatever happens, the node processes first.
    """
    from snce_nav.ros.client import GraphClient

    os.environ[DISCOVERY_RANGE] = "LOCALHOST"  # for the nodes and the probe alike
    graph = NodeGraph(workdir, random_domain_id(), log_dir=workdir)
    probe = None
    try:
        probe = GraphClient("probe", graph.domain_id, turn=0.02)
        yield graph, probe
    finally:
        graph.close()
        if probe is not None:
            probe.close()


Episode = tuple[list[CrowdStateData], StatusData]


def episode_messages(record: EpisodeRecord, episode_id: int, start_ns: int = 0) -> tuple[list[CrowdStateData], StatusData]:
    """The crowd states and final status sim_node publishes for ``record`` (the inverse of
    ``snce_nav.ros.episodes.EpisodeAssembler.build``)."""
    T = record.steps
    n = len(record.human_radius)
    dt_ns = round(record.dt * 1e9)
    human_v_pref = np.broadcast_to(np.asarray(record.extra.get("human_v_pref", 0.0), float), (n,))
    states = []
    for t in range(T + 1):
        humans = np.array([agent_row(record.human_paths[t, i], record.human_vel[t, i], record.human_radius[i],
                                     human_v_pref[i], 0.0, record.human_goals[i]) for i in range(n)]).reshape(n, -1)
        robot = agent_row(record.robot_path[t], record.robot_vel[t], record.robot_radius, record.v_pref,
                          float(record.robot_theta[t]), record.robot_goal)
        states.append(CrowdStateData(stamp_ns=start_ns + t * dt_ns, frame_id=FRAME_ID, episode_id=episode_id, step=t,
                                     seed=int(record.seed), robot_id=0, robot=robot,
                                     human_ids=np.arange(1, n + 1, dtype=np.int32), humans=humans))
    outcome = Outcome.parse(record.outcome)
    status = StatusData(episode_id=episode_id, seed=int(record.seed), phase=record.phase, outcome=outcome,
                        time=float(record.time), discounted_return=float(record.ret),
                        min_separation=float(record.min_separation), steps=T)
    return states, status


def prepare_episodes(messages: int, config: SimConfig | None = None, *, policy: str = "orca",
                     phase: str = "train") -> tuple[list[Episode], list]:
    """Whole episodes whose states and final statuses add up to at least ``messages`` messages.

    Returns the (states, status) per episode and the in-process EpisodeRecords they came from.
    """
    config = config or SimConfig()
    per_episode = config.max_steps // 2 + 2  # a first guess; more batches follow if short
    records, episodes, count, start = [], [], 0, 0
    while count < messages:
        need = max(1, (messages - count) // per_episode + 1)
        seeds = phase_seeds(phase, need, phase_seeds(phase, 1)[0] + start)
        start += need
        for rec in run_episodes(make_policy(policy), config, seeds, phase=phase):
            if count >= messages:
                break
            states, status = episode_messages(rec, episode_id=len(episodes), start_ns=0)
            episodes.append((states, status))
            records.append(rec)
            count += len(states) + 1
    # stamps run on like sim_node's clock: episode k+1 starts one dt after the final state of episode k
    dt_ns, clock = round(config.dt * 1e9), 0
    for states, _ in episodes:
        for s in states:
            s.stamp_ns += clock
        clock = states[-1].stamp_ns + dt_ns
    return episodes, records


@dataclass
class ReplayResult:
    states: int
    statuses: int
    wall_s: float
    late_ms_max: float  # worst lateness against the schedule

    @property
    def messages(self) -> int:
        return self.states + self.statuses

    @property
    def rate_hz(self) -> float:
        return self.messages / self.wall_s if self.wall_s > 0 else 0.0


def replay(node, episodes: Sequence[Episode], rate_hz: float, *, state_topic: str = "crowd/state",
           status_topic: str = "episode/status", subscribers: int = 1, depth: int = 1000,
           discovery_timeout: float = 30.0, stop_after_episodes: int | None = None) -> ReplayResult:
    """Publish ``episodes`` from ``node`` (an rclpy node) at ``rate_hz`` messages per second.

    Waits until ``subscribers`` subscriptions match both topics, paces every message (state or status)
    on a fixed schedule, and finally waits until every reliable subscriber acknowledged everything.
    """
    from rclpy.duration import Duration
    from snce_nav_msgs.msg import CrowdState, EpisodeStatus

    from snce_nav.ros import qos

    pub_state = node.create_publisher(CrowdState, state_topic, qos.reliable(depth))
    pub_status = node.create_publisher(EpisodeStatus, status_topic, qos.reliable(depth))
    deadline = time.monotonic() + discovery_timeout
    while pub_state.get_subscription_count() < subscribers or pub_status.get_subscription_count() < subscribers:
        if time.monotonic() > deadline:
            raise TimeoutError(f"no {subscribers} subscriber(s) on {state_topic} and {status_topic} "
                               f"after {discovery_timeout:g}s")
        time.sleep(0.05)
    time.sleep(0.5)  # let discovery settle on the subscriber's side too
    period = 1.0 / float(rate_hz)
    n_states = n_status = 0
    late = 0.0
    t0 = time.perf_counter()
    k = 0

    def wait_slot() -> None:
        nonlocal late
        due = t0 + k * period
        while True:
            now = time.perf_counter()
            if now >= due:
                late = max(late, now - due)
                return
            if due - now > 0.002:
                time.sleep(due - now - 0.001)

    for index, (states, status) in enumerate(episodes):
        if stop_after_episodes is not None and index >= stop_after_episodes:
            break
        for s in states:
            wait_slot()
            pub_state.publish(encode_crowd_state(s))
            n_states += 1
            k += 1
        wait_slot()
        msg = EpisodeStatus(episode_id=status.episode_id, seed=status.seed, phase=status.phase,
                            outcome=outcome_to_status(status.outcome, EpisodeStatus), time=status.time,
                            discounted_return=status.discounted_return, min_separation=status.min_separation,
                            steps=status.steps)
        msg.header.frame_id = states[-1].frame_id
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(states[-1].stamp_ns, 10**9)
        pub_status.publish(msg)
        n_status += 1
        k += 1
    wall = time.perf_counter() - t0
    pub_state.wait_for_all_acked(Duration(seconds=30))
    pub_status.wait_for_all_acked(Duration(seconds=30))
    return ReplayResult(states=n_states, statuses=n_status, wall_s=wall, late_ms_max=late * 1e3)


def count_bag_messages(bag) -> dict[str, int]:
    """Messages per topic in a bag's MCAP files, counted with the mcap package's reader (not ours)."""
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    for path in sorted(Path(bag).glob("*.mcap")):
        with open(path, "rb") as f:
            for _, channel, _ in make_reader(f).iter_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts
