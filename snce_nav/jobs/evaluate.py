"""The ``snce-nav evaluate`` job: closed-loop evaluation of a policy on CrowdNav's cases.

One pipeline for every backend: run the episodes (``InProcess``; ``RosBackend``: through the ROS graph's
sim_node and policy_node; ``ZenohBackend``: over Zenoh against ``snce-nav serve``), optionally record them to
a bag, summarize them with the same metrics, print the table, and write the JSON contract and a plot when
asked. Each backend imports its own stack inside ``run`` (no rclpy in process or over Zenoh, no torch for ORCA).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, ClassVar, Protocol, Sequence

from snce_nav.errors import SnceNavError
from snce_nav.sim.config import SimConfig, phase_seeds, seed_runs

BACKENDS = ("inproc", "ros", "zenoh")  # where the episodes run


class IncompleteEvaluation(SnceNavError):
    """A backend that could not finish (or whose results may be contaminated) keeps what finished: ``records``
    (seed order), its ``figures``, and the ``missing`` seeds; ``evaluate`` writes them as a partial JSON and
    re-raises (one line, exit 2)."""

    def __init__(self, message: str, records: list, figures: dict | None, missing: list[int]) -> None:
        super().__init__(message)
        self.records, self.figures, self.missing = records, figures, missing


class Backend(Protocol):
    """Where the episodes run: ``run`` returns the records in seed order and the backend's own figures (None:
    none), which the JSON carries under the backend's ``name``."""

    name: ClassVar[str]

    def run(self, policy: str, config: SimConfig, seeds: Sequence[int], *, phase: str, checkpoint: Path | None,
            progress: bool, record: Path | None, echo: Callable[[str], None]) -> tuple[list, dict | None]: ...


@dataclass(frozen=True)
class InProcess:
    """The batched simulator in this process, ``batch_size`` episodes at once; ``record`` is written after."""

    batch_size: int = 500
    name: ClassVar[str] = "inproc"

    def run(self, policy, config, seeds, *, phase, checkpoint, progress, record, echo):
        from snce_nav.eval.rollout import run_episodes
        from snce_nav.policies.registry import make_policy

        records = run_episodes(make_policy(policy, checkpoint), config, seeds, batch_size=self.batch_size,
                               phase=phase, progress=progress)
        if record is not None:
            from snce_nav.data import write_episodes

            write_episodes(record, records, {"generator": "snce-nav evaluate", "policy": policy, "phase": phase,
                                             "noise": 0.0, "sim_config": config.to_dict()},
                           kinematics=config.kinematics.value)
        return records, None


@dataclass(frozen=True)
class RosBackend:
    """sim_node and policy_node as processes (``attach``: the graph already running), episodes through the
    reset service; ``record`` starts recorder_node too."""

    attach: bool = False
    interface: str = "crowd_state"  # or "standard": odom, goal_pose, people in, body-frame cmd_vel out
    sensor: dict | None = None  # standard: sim_node's people_noise, people_range, people_dropout, people_seed
    noise: float = 0.0  # policy_node's action_noise (exploration noise; the clean command on expert/cmd_vel)
    noise_seed: int = 0
    name: ClassVar[str] = "ros"

    def run(self, policy, config, seeds, *, phase, checkpoint, progress, record, echo):
        from snce_nav.ros.backend import evaluate_ros

        records, ros_stats = evaluate_ros(policy, config, seeds, phase=phase, checkpoint=checkpoint,
                                          attach=self.attach, progress=progress, record=record,
                                          interface=self.interface, sensor=self.sensor, noise=self.noise,
                                          noise_seed=self.noise_seed)
        figures = ros_stats.to_dict()
        echo(f"ros: {figures['env_steps_per_s']:.0f} env-steps/s in lockstep; policy decision latency "
             f"p50 {figures['policy_node'].get('latency_p50_ms') or float('nan'):.3f} ms, "
             f"p99 {figures['policy_node'].get('latency_p99_ms') or float('nan'):.3f} ms")
        return records, figures


@dataclass(frozen=True)
class ZenohBackend:
    """Against ``snce-nav serve`` at ``connect`` (None: one started on loopback); ``remote_policy`` runs the
    policy here (placement b); ``lanes`` episodes run at once."""

    connect: str | None = None
    remote_policy: bool = False
    lanes: int = 1
    zenoh_config: Path | None = None  # JSON5 client config: TLS, user/password, connect endpoints
    domain_id: int = 0
    stall_timeout: float = 10.0
    give_up_after: float = 30.0
    name: ClassVar[str] = "zenoh"

    def run(self, policy, config, seeds, *, phase, checkpoint, progress, record, echo):
        from snce_nav.zenoh.remote import ZenohEvaluationError, evaluate_zenoh

        if record is not None:
            raise ValueError("--record is not available with --backend zenoh (record on the serve's side)")
        try:
            records, zenoh_stats = evaluate_zenoh(
                policy, config, seeds, phase=phase, checkpoint=checkpoint, connect=self.connect,
                remote_policy=self.remote_policy, lanes=self.lanes, progress=progress, zenoh_config=self.zenoh_config,
                domain_id=self.domain_id, stall_timeout=self.stall_timeout, give_up_after=self.give_up_after)
        except ZenohEvaluationError as err:
            figures = err.stats.to_dict() if err.stats is not None else None
            if figures is not None:
                echo(self.counts(figures))
            raise IncompleteEvaluation(str(err), err.records, figures, err.unevaluated) from None
        figures = zenoh_stats.to_dict()
        echo(self.counts(figures))
        return records, figures

    @staticmethod
    def counts(figures: dict) -> str:
        """One line: throughput and every count of what was dropped, on both sides."""
        far = figures.get("far_side") or {}
        owned = far.get("ownership", {}).get("per_lane", [])
        far_dropped = far.get("dropped", {})
        far_dropped = far_dropped.get("total", 0) if "total" in far_dropped else sum(far_dropped.values())
        return (f"zenoh: {figures['env_steps_per_s']:.0f} env-steps/s over {figures['lanes']} lane(s), placement "
                f"{figures['placement']}; dropped here: {figures['dropped']['total']} malformed, "
                f"{figures['foreign']['total']} foreign, {figures['out_of_sequence']['total']} out of sequence; "
                f"at the serve: {far_dropped} malformed, {sum(x['foreign_commands'] for x in owned)} foreign "
                f"commands, {sum(x['refused_resets'] for x in owned)} resets refused; seeds run again: "
                f"{len(figures['affected_seeds'])}")


def evaluate(
    *,
    policy: str,
    config: SimConfig,
    episodes: int,
    phase: str = "test",
    seed_offset: int | None = None,
    checkpoint: Path | None = None,
    backend: Backend = InProcess(),
    progress: bool = True,
    record: Path | None = None,
    json_path: Path | None = None,
    plot_path: Path | None = None,
    echo: Callable[[str], None] = print,
) -> dict:
    """Evaluate ``policy`` on ``episodes`` cases of ``phase``; ``echo`` gets the table and what was written.

    Returns the summary as written to ``json_path``: the metrics of ``snce_nav.eval.metrics.summarize``
    (per_episode included) with policy, phase, first/last seed, backend and sim_config (and, for the ros
    backend, its throughput and latency figures; for zenoh, its throughput, dropped payloads and the seeds
    run again or aborted).
    """
    from snce_nav.eval.metrics import summarize
    from snce_nav.eval.report import format_table, write_json

    seeds = phase_seeds(phase, episodes, seed_offset)
    if not seeds:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    meta = {"policy": policy, "phase": phase, "seeds": [seeds[0], seeds[-1]], "backend": backend.name,
            "sim_config": config.to_dict()}
    try:
        records, figures = backend.run(policy, config, seeds, phase=phase, checkpoint=checkpoint,
                                       progress=progress, record=record, echo=echo)
    except IncompleteEvaluation as err:
        _write_partial(err, meta, config, json_path, echo)
        raise
    summary = summarize(records, discomfort_dist=config.discomfort_dist)
    if figures is not None:
        meta[backend.name] = figures
    title = f"{policy} on {len(records)} {phase} cases (seeds {seeds[0]}-{seeds[-1]})"
    echo(format_table(summary, title=title))
    result = {**meta, **summary}
    if json_path is not None:
        write_json(result, json_path)
        echo(f"wrote {json_path}")
    if record is not None:
        echo(f"recorded {len(records)} episodes to {record}")
    if plot_path is not None:
        from snce_nav.eval.plot import plot_episodes

        plot_episodes(records, plot_path, title=title)
        echo(f"wrote {plot_path}")
    return result


def _write_partial(err: IncompleteEvaluation, meta: dict, config: SimConfig, json_path: Path | None,
                   echo: Callable[[str], None]) -> None:
    """The JSON of what finished, marked incomplete: the reason, and the missing seeds as a count and runs."""
    from snce_nav.eval.metrics import summarize
    from snce_nav.eval.report import write_json

    result = dict(meta)
    if err.figures is not None:
        result[meta["backend"]] = err.figures
    result["incomplete"] = {"reason": str(err), "finished": len(err.records),
                            "missing": {"count": len(err.missing), "runs": seed_runs(err.missing)}}
    if err.records:
        result.update(summarize(err.records, discomfort_dist=config.discomfort_dist))
    if json_path is not None:
        write_json(result, json_path)
        echo(f"wrote {json_path} (incomplete: {len(err.records)} episodes finished, {len(err.missing)} missing)")


__all__ = ["BACKENDS", "Backend", "IncompleteEvaluation", "InProcess", "RosBackend", "ZenohBackend", "evaluate"]
