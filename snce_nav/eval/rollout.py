"""The in-process backend: run a batched policy on the batched simulator and record every episode."""
from __future__ import annotations

from typing import Callable, Iterator, Sequence

import numpy as np

from snce_nav.sim import step_kernels
from snce_nav.sim.noise import check_noise_stream, episode_noise, noisy_action
from snce_nav.policies.base import Policy
from snce_nav.sim.config import Kinematics, SimConfig
from snce_nav.sim.crowd_sim import CrowdSim
from snce_nav.sim.episode import EpisodeRecord, Outcome
from snce_nav.sim.rules import discounted_return
from snce_nav.sim.scenarios import start_arrays


def run_batch(
    policy: Policy,
    config: SimConfig,
    seeds: Sequence[int],
    *,
    noise: float = 0.0,
    noise_seed: int = 0,
    noise_stream: str = "batch",
    batch_start: int = 0,
    phase: str = "test",
    on_finished: Callable[[int], None] | None = None,
    labeler: Policy | None = None,
    kernels: str = "episode",
) -> list[EpisodeRecord]:
    """Run len(seeds) episodes at once until all are done; one record per seed, in seed order.

    ``noise`` > 0 adds U(-noise, noise) per axis to the executed action and records the clean action as the
    label (demonstrations with exploration noise), drawn as ``noise_stream`` says (``snce_nav.sim.noise``):
    "batch", one stream for the batch seeded with (``noise_seed``, ``batch_start``: the batch's first
    episode in the whole collection), the action unclipped; "episode", each episode's own stream seeded with
    (``noise_seed``, its case seed), its speed limited to v_pref (what policy_node draws in the ROS graph).
    ``on_finished(n)`` is called with the number of episodes that ended at each step (progress bars).
    ``labeler``: a second policy queried at every state the episodes visit (an expert labelling a learner's
    states, as data aggregation does); its action is recorded as the label, the executed one stays
    ``policy``'s (plus any noise).
    ``kernels``: "episode" plays whole episodes in one compiled call where the policy offers it
    (``compiled_rollout``: the ORCA robot) and nothing is added (no noise, no labeler), else steps the simulator
    one compiled call per step; "step" always steps; "numpy" steps the simulator's numpy path. The episodes are
    the same to the bit whichever runs them (tests/test_step_kernels.py).
    """
    if kernels not in ("episode", "step", "numpy"):
        raise ValueError(f"kernels must be 'episode', 'step' or 'numpy', got {kernels!r}")
    B, N, T = len(seeds), config.human_num, config.max_steps
    if (kernels == "episode" and noise == 0 and labeler is None and config.kinematics is Kinematics.HOLONOMIC
            and hasattr(policy, "compiled_rollout")):
        policy.reset(config, B)
        whole = policy.compiled_rollout()
        records = None if whole is None else _compiled_episodes(config, seeds, whole, phase)
        if records is not None:
            if on_finished is not None:
                for count in np.bincount([r.steps for r in records], minlength=T + 1)[1:]:
                    on_finished(int(count))
            return records
    sim = CrowdSim(config, compiled=kernels != "numpy")
    obs = sim.reset(seeds)
    policy.reset(config, B)
    if labeler is not None:
        labeler.reset(config, B)
    robot_pos = np.full((T + 1, B, 2), np.nan)
    robot_vel = np.full((T + 1, B, 2), np.nan)
    robot_theta = np.full((T + 1, B), np.nan)
    human_pos = np.full((T + 1, B, N, 2), np.nan)
    human_vel = np.full((T + 1, B, N, 2), np.nan)
    actions = np.full((T, B, 2), np.nan)
    labels = np.full((T, B, 2), np.nan) if noise > 0 or labeler is not None else None
    rewards = np.zeros((T, B))
    d_min = np.full((T, B), np.inf)
    check_noise_stream(noise_stream)
    per_episode = noise > 0 and noise_stream == "episode"
    noise_rows = np.stack([episode_noise(noise, noise_seed, s, T) for s in seeds], axis=1) if per_episode else None
    rng = np.random.default_rng([int(noise_seed), int(batch_start)]) if noise > 0 and not per_episode else None

    def snapshot(k: int, mask: np.ndarray) -> None:
        robot_pos[k, mask] = obs.robot_pos[mask]
        robot_vel[k, mask] = obs.robot_vel[mask]
        robot_theta[k, mask] = obs.robot_theta[mask]
        human_pos[k, mask] = obs.human_pos[mask]
        human_vel[k, mask] = obs.human_vel[mask]

    snapshot(0, np.ones(B, dtype=bool))
    k = 0
    while not sim.done.all():
        if k >= T:  # cannot happen with a valid config: timeout ends every episode
            raise RuntimeError(f"episodes still running after {T} steps")
        clean = np.asarray(policy.act(obs), dtype=np.float64)
        executed = clean
        if noise > 0:
            executed = (noisy_action(clean, noise_rows[k], sim.robot_v_pref, config.kinematics) if per_episode
                        else clean + rng.uniform(-noise, noise, size=clean.shape))
            labels[k] = clean
        if labeler is not None:
            labels[k] = np.asarray(labeler.act(obs), dtype=np.float64)
        run = obs.active
        executed = np.where(run[:, None], executed, 0.0)
        actions[k] = executed
        obs, info = sim.step(executed)
        rewards[k] = info.reward
        d_min[k] = info.d_min
        snapshot(k + 1, info.stepped)
        k += 1
        if on_finished is not None:
            on_finished(int((info.stepped & info.done).sum()))

    records = []
    for b in range(B):
        n = int(sim.steps[b])
        r = rewards[:n, b].copy()
        records.append(EpisodeRecord(
            seed=int(seeds[b]), outcome=Outcome(int(sim.outcome[b])), time=float(sim.time[b]),
            ret=discounted_return(r, config.gamma, config.dt, float(sim.robot_v_pref[b])),
            rewards=r, d_min=d_min[:n, b].copy(), robot_path=robot_pos[: n + 1, b].copy(),
            human_paths=human_pos[: n + 1, b].copy(), human_goals=sim.human_goal[b].copy(), robot_goal=sim.robot_goal[b].copy(),
            robot_radius=float(sim.robot_radius[b]), human_radius=sim.human_radius[b].copy(), dt=config.dt,
            v_pref=float(sim.robot_v_pref[b]), robot_vel=robot_vel[: n + 1, b].copy(),
            robot_theta=robot_theta[: n + 1, b].copy(), human_vel=human_vel[: n + 1, b].copy(),
            actions=actions[:n, b].copy(), labels=None if labels is None else labels[:n, b].copy(), phase=phase,
            extra={"human_v_pref": sim.human_v_pref[b].copy()}))
    return records


def _compiled_episodes(config: SimConfig, seeds: Sequence[int], whole: tuple, phase: str) -> list[EpisodeRecord] | None:
    """run_batch's records of the policy whose (ORCA parameters, safety space) are ``whole``, every episode
    played in one compiled call (step_kernels.orca_rollout); None where the numpy path must raise an error.
    A record's arrays are views of the batch's buffers (one region each, never shared between records)."""
    start, theta = start_arrays(config, seeds)
    goal, radius, v_pref = start[1].copy(), start[2].copy(), start[3].copy()
    human_goal, human_radius, human_v_pref = start[5].copy(), start[6].copy(), start[7].copy()
    human_params = CrowdSim(config).orca_params
    out = step_kernels.orca_rollout(config, human_params, whole[0], whole[1], *start)
    if out is None:
        return None
    steps, T = out["steps"], config.max_steps
    # discounted_return's weights gamma^(t dt v_pref), once per v_pref (the same values it computes per episode)
    weights = {v: np.power(config.gamma, np.arange(T) * config.dt * v) for v in set(v_pref.tolist())}
    # EpisodeRecord's min_separation (the smallest d_min), for every episode at once
    min_sep = np.where(np.arange(T) < steps[:, None], out["d_min"], np.inf).min(axis=1, initial=np.inf)
    outcomes = tuple(Outcome)
    records = []
    for b, seed in enumerate(seeds):
        n, v = int(steps[b]), float(v_pref[b])
        r = out["rewards"][b, :n]
        records.append(EpisodeRecord(
            seed=int(seed), outcome=outcomes[int(out["outcome"][b])], time=float(out["time"][b]),
            ret=float(np.sum(weights[v][:n] * r)), rewards=r, d_min=out["d_min"][b, :n],
            robot_path=out["robot_pos"][b, :n + 1], human_paths=out["human_pos"][b, :n + 1],
            human_goals=human_goal[b], robot_goal=goal[b], robot_radius=float(radius[b]),
            human_radius=human_radius[b], dt=config.dt, v_pref=v, robot_vel=out["robot_vel"][b, :n + 1],
            robot_theta=np.full(n + 1, theta[b]), human_vel=out["human_vel"][b, :n + 1],
            actions=out["actions"][b, :n], labels=None, phase=phase, min_separation=float(min_sep[b]),
            extra={"human_v_pref": human_v_pref[b]}))
    return records


def iter_episodes(
    policy: Policy,
    config: SimConfig,
    seeds: Sequence[int],
    *,
    batch_size: int = 500,
    noise: float = 0.0,
    noise_seed: int = 0,
    noise_stream: str = "batch",
    phase: str = "test",
    progress: bool = False,
    labeler: Policy | None = None,
    kernels: str = "episode",
) -> Iterator[EpisodeRecord]:
    """Yield records for ``seeds`` in order, running ``batch_size`` episodes at a time."""
    seeds = [int(s) for s in seeds]
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(seeds), unit="ep", desc=f"{getattr(policy, 'name', 'policy')} {phase}")
    try:
        for start in range(0, len(seeds), batch_size):
            chunk = seeds[start:start + batch_size]
            yield from run_batch(policy, config, chunk, noise=noise, noise_seed=noise_seed, noise_stream=noise_stream,
                                 batch_start=start, phase=phase, on_finished=bar.update if bar is not None else None,
                                 labeler=labeler, kernels=kernels)
    finally:
        if bar is not None:
            bar.close()


def run_episodes(policy: Policy, config: SimConfig, seeds: Sequence[int], **kwargs) -> list[EpisodeRecord]:
    """All records of ``iter_episodes`` as a list."""
    return list(iter_episodes(policy, config, seeds, **kwargs))
