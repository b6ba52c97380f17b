"""The ``snce-nav evaluate`` job: closed-loop evaluation of a policy on CrowdNav's cases.

One pipeline for every backend: run the episodes (in process, through the ROS graph's sim_node and
policy_node, or over Zenoh against ``snce-nav serve``), optionally record them to a bag, summarize them with the same metrics, print the table, and
write the JSON contract and a plot when asked. Imports are made inside ``evaluate`` so that each backend
loads only its own stack (no rclpy in process or over Zenoh, no torch for ORCA).
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

from snce_nav.sim.config import SimConfig, phase_seeds

BACKENDS = ("inproc", "ros", "zenoh")  # where the episodes run


def evaluate(
    *,
    policy: str,
    config: SimConfig,
    episodes: int,
    phase: str = "test",
    seed_offset: int | None = None,
    checkpoint: Path | None = None,
    backend: str = "inproc",
    batch_size: int = 500,
    progress: bool = True,
    ros_attach: bool = False,
    connect: str | None = None,
    remote_policy: bool = False,
    lanes: int = 1,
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

    zenoh: ``connect`` is the serve's endpoint (None: start one on loopback), ``remote_policy`` runs the
    policy here (placement b), ``lanes`` episodes run at once.
    """
    from snce_nav.eval.metrics import summarize
    from snce_nav.eval.report import format_table, write_json

    if backend not in BACKENDS:
        raise ValueError(f"unknown backend '{backend}'; available: {', '.join(BACKENDS)}")
    seeds = phase_seeds(phase, episodes, seed_offset)
    if not seeds:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    ros_figures = zenoh_figures = None
    if backend == "zenoh":
        from snce_nav.zenoh.remote import evaluate_zenoh

        if record is not None:
            raise ValueError("--record is not available with --backend zenoh (record on the serve's side)")
        records, zenoh_stats = evaluate_zenoh(policy, config, seeds, phase=phase, checkpoint=checkpoint,
                                              connect=connect, remote_policy=remote_policy, lanes=lanes,
                                              progress=progress)
        zenoh_figures = zenoh_stats.to_dict()
        echo(f"zenoh: {zenoh_figures['env_steps_per_s']:.0f} env-steps/s over {zenoh_figures['lanes']} lane(s), "
             f"placement {zenoh_figures['placement']}; {zenoh_figures['dropped']['total']} malformed payloads "
             f"dropped, seeds run again: {zenoh_figures['affected_seeds']}")
    elif backend == "ros":  # sim_node and policy_node as processes, episodes through the reset service
        from snce_nav.ros.evaluate import evaluate_ros

        records, ros_stats = evaluate_ros(policy, config, seeds, phase=phase, checkpoint=checkpoint,
                                          attach=ros_attach, progress=progress, record=record)
        ros_figures = ros_stats.to_dict()
        echo(f"ros: {ros_figures['env_steps_per_s']:.0f} env-steps/s in lockstep; policy decision latency "
             f"p50 {ros_figures['policy_node'].get('latency_p50_ms') or float('nan'):.3f} ms, "
             f"p99 {ros_figures['policy_node'].get('latency_p99_ms') or float('nan'):.3f} ms")
    else:
        from snce_nav.eval.runner import run_episodes
        from snce_nav.policies.registry import make_policy

        records = run_episodes(make_policy(policy, checkpoint), config, seeds, batch_size=batch_size, phase=phase,
                               progress=progress)
        if record is not None:
            from snce_nav.data import write_episodes

            write_episodes(record, records, {"generator": "snce-nav evaluate", "policy": policy, "phase": phase,
                                             "sim_config": config.to_dict()},
                           kinematics=config.kinematics.value)
    summary = summarize(records, discomfort_dist=config.discomfort_dist)
    meta = {"policy": policy, "phase": phase, "seeds": [seeds[0], seeds[-1]], "backend": backend,
            "sim_config": config.to_dict()}
    if ros_figures is not None:
        meta["ros"] = ros_figures
    if zenoh_figures is not None:
        meta["zenoh"] = zenoh_figures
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


__all__ = ["BACKENDS", "evaluate"]
