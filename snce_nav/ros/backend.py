"""``snce-nav evaluate --backend ros``: closed-loop episodes through the ROS graph, same records as in process.

By default the evaluator starts its own lockstep sim_node and policy_node as processes on a private random
ROS_DOMAIN_ID with discovery limited to this host, so it never talks to another graph; ``attach=True``
uses the graph already running in the current ROS environment instead (its sim_node must be lockstep with
``auto_reset:=false``). Episodes run one after another through the reset service; the evaluator listens to
crowd/state and episode/status and rebuilds each EpisodeRecord (``snce_nav.ros.episodes``), so
``snce_nav.eval.metrics.summarize`` gives the same JSON as the in-process backend.

A policy that stops answering does not end the run: sim_node publishes the unanswered state again (see
``snce_nav.ros.lockstep``) and, after its ``abort_after``, ends the episode ABORTED, which is counted and
reported with its seed. A policy_node process of the evaluator's own graph that dies is started again; every
new cmd_vel publisher seen (a restarted policy, in attached graphs too) is counted in ``policy_restarts``,
with the seeds that were running, and printed.
"""
from __future__ import annotations

import json
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from rcl_interfaces.srv import GetParameters
from snce_nav_msgs.msg import CrowdState, EpisodeStatus
from snce_nav_msgs.srv import ResetEpisode

from snce_nav.sim.episode import EpisodeRecord, Outcome
from snce_nav.ros import cdr, names, qos
from snce_nav.ros.client import GraphClient
from snce_nav.ros.episodes import EpisodeAssembler
from snce_nav.ros.errors import GraphError
from snce_nav.ros.params import SIM_FIELDS, sim_config_from_values, sim_config_to_values
from snce_nav.ros.processes import NodeGraph, NodeProcess, random_domain_id
from snce_nav.sim.config import SimConfig


@dataclass
class RosRunStats:
    """What the ROS backend measured besides the episodes."""

    domain_id: int | None
    attached: bool
    env_steps: int = 0
    wall_s: float = 0.0
    startup_s: float = 0.0
    policy: dict = field(default_factory=dict)  # the policy node's decision-latency figures
    policy_restarts: int = 0  # new cmd_vel publishers seen after the first (a policy node came back)
    restart_seeds: list = field(default_factory=list)  # the seed running at each restart
    aborted_seeds: list = field(default_factory=list)  # episodes sim_node ended ABORTED

    @property
    def env_steps_per_s(self) -> float:
        return self.env_steps / self.wall_s if self.wall_s > 0 else 0.0

    def to_dict(self) -> dict:
        return {"domain_id": self.domain_id, "attached": self.attached, "env_steps": self.env_steps,
                "wall_s": round(self.wall_s, 3), "env_steps_per_s": round(self.env_steps_per_s, 1),
                "startup_s": round(self.startup_s, 3), "policy_node": self.policy,
                "policy_restarts": self.policy_restarts, "restart_seeds": self.restart_seeds,
                "aborted_seeds": self.aborted_seeds}


class _Evaluator(GraphClient):
    """The evaluation's client node: reset client, state and status listeners."""

    def __init__(self, config: SimConfig, domain_id: int | None) -> None:
        super().__init__("snce_nav_evaluator", domain_id)
        self.assembler = EpisodeAssembler(config)
        self.done: dict[int, EpisodeRecord] = {}
        self.last_message = time.monotonic()
        state_sub = self.node.create_subscription(CrowdState, names.CROWD_STATE, self.on_state, qos.reliable(10000),
                                                  raw=True)
        self.fast_path([state_sub])
        self.node.create_subscription(EpisodeStatus, names.EPISODE_STATUS, self.on_status,
                                      qos.reliable(qos.STATUS_DEPTH))
        self.reset_client = self.node.create_client(ResetEpisode, names.RESET_SERVICE)
        self.policy_publishers: set[bytes] = set()  # endpoint GIDs of the cmd_vel publishers seen so far
        self.last_graph_check = 0.0

    def new_policy_publishers(self, force: bool = False) -> int:
        """How many cmd_vel publishers appeared since the last call (checked at most every 0.2 s, unless
        ``force``)."""
        now = time.monotonic()
        if not force and now - self.last_graph_check < 0.2:
            return 0
        self.last_graph_check = now
        gids = {bytes(i.endpoint_gid) for i in self.node.get_publishers_info_by_topic(
            self.node.resolve_topic_name(names.CMD_VEL))}
        new = gids - self.policy_publishers
        self.policy_publishers |= gids
        return len(new)

    def _collect(self, records: list[EpisodeRecord]) -> None:
        for rec in records:
            self.done[int(rec.episode_id)] = rec

    def on_state(self, data: bytes) -> None:
        self.last_message = time.monotonic()
        self._collect(self.assembler.add_state(cdr.decode_crowd_state(data)))

    def on_status(self, msg: EpisodeStatus) -> None:
        self.last_message = time.monotonic()
        self._collect(self.assembler.add_status(msg))

    def sim_config(self, sim_node: str, timeout: float) -> SimConfig:
        """The running sim_node's SimConfig, read through its parameter service."""
        client = self.node.create_client(GetParameters, f"{sim_node}/get_parameters")
        self.spin_until(client.service_is_ready, timeout, f"{sim_node}'s parameter service")
        request = GetParameters.Request(names=list(SIM_FIELDS))
        response = self.call(client, request, timeout, f"{sim_node}'s parameters")
        from rclpy.parameter import parameter_value_to_python

        values = {n: parameter_value_to_python(v) for n, v in zip(SIM_FIELDS, response.values)}
        return sim_config_from_values(values)


def _wait_for_graph(ev: _Evaluator, processes: Sequence[NodeProcess], timeout: float,
                    interface: str = "crowd_state") -> None:
    ev.spin_until(ev.reset_client.service_is_ready, timeout, f"the {names.RESET_SERVICE} service", processes)
    # the policy publishes commands and listens to states (the evaluator is the other state subscriber), or,
    # with the standard interface, to odom
    if interface == "standard":
        listening = lambda: ev.node.count_subscribers(names.ODOM) >= 1  # noqa: E731
    else:
        listening = lambda: ev.node.count_subscribers(names.CROWD_STATE) >= 2  # noqa: E731
    ev.spin_until(lambda: ev.node.count_publishers(names.CMD_VEL) >= 1 and listening(),
                  timeout, f"a policy on {names.CMD_VEL}", processes)
    # discovery is two-sided; give the last match a moment to complete on the other end
    end = time.monotonic() + 0.3
    ev.spin_until(lambda: time.monotonic() > end, 1.0, "discovery")


def evaluate_ros(
    policy: str,
    config: SimConfig,
    seeds: Sequence[int],
    *,
    phase: str = "test",
    checkpoint: Path | str | None = None,
    attach: bool = False,
    stamped: bool = False,
    sim_node: str = "/sim_node",
    startup_timeout: float = 60.0,
    stall_timeout: float = 20.0,
    progress: bool = False,
    log_dir: Path | None = None,
    record: Path | None = None,
    on_episode: Callable[[int, EpisodeRecord], None] | None = None,
    interface: str = "crowd_state",
    sensor: dict | None = None,
    noise: float = 0.0,
    noise_seed: int = 0,
) -> tuple[list[EpisodeRecord], RosRunStats]:
    """Run one episode per seed through the graph; records in seed order and the run's figures.

    ``interface``: ``crowd_state`` (the policy reads sim_node's CrowdState, commands in the world frame) or
    ``standard`` (it reads odom, goal_pose and people and commands in the body frame, one command per odom:
    ``snce_nav.ros.standard``); ``sensor``: sim_node's people_noise / people_range / people_dropout /
    people_seed for the standard interface. The episodes are rebuilt from crowd/state either way.

    ``record``: also start recorder_node, which records the episodes to this bag directory (closed cleanly
    with SIGINT at the end, as the graph launcher does).

    ``noise`` > 0: policy_node's ``action_noise`` (and ``noise_seed``): the executed commands carry the
    exploration noise of ``snce-nav collect --noise NOISE --noise-seed NOISE_SEED --noise-stream episode``,
    the clean ones go on expert/cmd_vel, and the recorder (told the same) writes them as the labels, so the bag equals collect's
    for the same cases. The records returned are the noisy episodes (labels None).

    ``stamped``: cmd_vel as TwistStamped (stamped with the state's time, so sim_node matches replies to states).

    ``on_episode(index, record)`` is called after each finished episode.
    """
    seeds = [int(s) for s in seeds]
    tmp = tempfile.TemporaryDirectory(prefix="snce_nav_ros_")
    work = Path(tmp.name)
    domain_id = None if attach else random_domain_id()
    graph: NodeGraph | None = None
    processes: list[NodeProcess] = []
    stats = RosRunStats(domain_id=domain_id, attached=attach)
    stats_file = work / "policy_stats.json"
    t_start = time.monotonic()
    ev = None
    try:
        if not attach:
            graph = NodeGraph(work, domain_id, log_dir=work if log_dir is None else log_dir)
            sim_values = sim_config_to_values(config)
            standard = interface == "standard"
            stamped = stamped or standard  # a standard-interface reply names the odom stamp it answers
            # A lean graph: nobody listens to /clock (or, with crowd_state, odom), and in lockstep a state
            # cannot go stale.
            graph.start("sim_node", {**sim_values, "mode": "lockstep", "auto_reset": False, "phase": phase,
                                     "publish_clock": False, "publish_odom": standard, "interface": interface,
                                     **(sensor or {}),
                                     "min_subscribers": (1 if standard else 2) + (record is not None),
                                     "enable_stamped_cmd_vel": stamped})
            policy_params = {**sim_values, "policy": policy, "checkpoint": str(checkpoint or ""),
                             "stale_after": -1.0, "stats_file": str(stats_file), "enable_stamped_cmd_vel": stamped,
                             "interface": interface, **({"control_rate": 0.0} if standard else {}),
                             "action_noise": float(noise), "noise_seed": int(noise_seed)}
            graph.start("policy_node", policy_params)
            if record is not None:
                graph.start("recorder_node", {**sim_values, "bag": str(record), "policy": policy,
                                              "action_noise": float(noise), "noise_seed": int(noise_seed)})
            processes = list(graph.processes.values())
        ev = _Evaluator(config, domain_id)
        _wait_for_graph(ev, processes, startup_timeout, interface)
        ev.new_policy_publishers()
        ev.last_graph_check = 0.0
        policy_proc = graph.processes["policy_node"] if graph is not None else None
        others = [p for p in processes if p is not policy_proc]
        if attach:
            running = ev.sim_config(sim_node, startup_timeout)
            if running != config:
                print(f"note: using the attached {sim_node}'s simulator settings, which differ from the "
                      "command line's")
                ev.assembler.config = running
        stats.startup_s = time.monotonic() - t_start

        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=len(seeds), unit="ep", desc=f"{policy} {phase} (ros)")
        records = []
        restarted_in: list[int] = []  # seeds during which this run started policy_node again, not yet seen

        def count_new_publishers(seed: int, force: bool = False) -> bool:
            """Count new cmd_vel publishers, one this run started for the seed it was started in; whether all
            those it started have been seen."""
            for _ in range(ev.new_policy_publishers(force)):
                at = restarted_in.pop(0) if restarted_in else seed
                stats.policy_restarts += 1
                stats.restart_seeds.append(at)
                print(f"note: a new policy on {names.CMD_VEL} during seed {at} (restart "
                      f"{stats.policy_restarts})", flush=True)
            return not restarted_in

        t0 = time.monotonic()
        try:
            for seed in seeds:
                response = ev.call(ev.reset_client, ResetEpisode.Request(phase=phase, seed=seed), stall_timeout,
                                   f"a reset to seed {seed}")
                if not response.success:
                    raise GraphError(f"sim_node refused a reset to seed {seed}: {response.message}")
                episode_id = int(response.episode_id)
                ev.last_message = time.monotonic()

                def finished() -> bool:
                    nonlocal policy_proc
                    if time.monotonic() - ev.last_message > stall_timeout:
                        raise GraphError(f"no message for {stall_timeout:g}s during seed {seed}; assembler: "
                                         f"{ev.assembler.problems[-3:]}")
                    if policy_proc is not None and not policy_proc.alive():
                        restarts = sum(1 for n in graph.processes if n.startswith("policy_node"))
                        print(f"note: policy_node exited with code {policy_proc.proc.returncode} during seed "
                              f"{seed}; starting it again", flush=True)
                        policy_proc.stop()
                        policy_proc = graph.start("policy_node", policy_params, name=f"policy_node.{restarts}")
                        restarted_in.append(seed)
                    count_new_publishers(seed)
                    return episode_id in ev.done

                ev.spin_until(finished, 3600.0, f"the end of seed {seed}", others)
                rec = ev.done.pop(episode_id)
                records.append(rec)
                if rec.outcome is Outcome.ABORTED:
                    stats.aborted_seeds.append(seed)
                    print(f"note: seed {seed} aborted by sim_node after {rec.steps} steps (no reply from the "
                          "policy)", flush=True)
                if on_episode is not None:
                    on_episode(len(records) - 1, rec)
                if bar is not None:
                    bar.update(1)
            # a policy this run started again may have answered before the graph listed its publisher
            ev.spin_until(lambda: count_new_publishers(seeds[-1], force=True), stall_timeout,
                          "the restarted policy's cmd_vel publisher")
        finally:
            if bar is not None:
                bar.close()
        stats.wall_s = time.monotonic() - t0
        stats.env_steps = sum(r.steps for r in records)
        if record is not None:
            time.sleep(0.5)  # let the recorder take the last episode status before SIGINT closes the bag
        return records, stats
    finally:
        if graph is not None:
            graph.close()
        if ev is not None:
            ev.close()
        if stats_file.exists():
            stats.policy = json.loads(stats_file.read_text(encoding="utf-8"))
        tmp.cleanup()
