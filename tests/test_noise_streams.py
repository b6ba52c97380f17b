"""collect's two exploration-noise streams, as snce_nav/sim/noise.py defines them: "batch" (the default, every
shipped dataset's: one stream per batch, seeded with (noise seed, the batch's first episode), one (B, 2) draw per
step, unclipped) and "episode" (each episode's own stream seeded with (noise seed, case seed), speed limited to
v_pref: what policy_node draws in the ROS graph)."""
from __future__ import annotations

import numpy as np
import pytest

from snce_nav.data import read_bag, read_metadata
from snce_nav.jobs.collect import collect
from snce_nav.sim.config import SimConfig
from snce_nav.sim.noise import episode_noise, noisy_action

NOISE, NOISE_SEED, BATCH = 0.2, 3, 3


def _collect(tmp_path, stream: str | None):
    out = tmp_path / (stream or "default")
    extra = {} if stream is None else {"noise_stream": stream}
    collect(policy_name="orca", config=SimConfig(), episodes=6, out_dir=out, noise=NOISE, noise_seed=NOISE_SEED,
            batch_size=BATCH, progress=False, **extra)
    return read_bag(out), read_metadata(out)


def test_the_default_stream_is_one_draw_per_step_for_the_whole_batch(tmp_path):
    episodes, meta = _collect(tmp_path, None)
    assert meta["noise_stream"] == "per_batch/1"
    for start in range(0, 6, BATCH):
        batch = episodes[start:start + BATCH]
        rng = np.random.default_rng([NOISE_SEED, start])
        draws = np.stack([rng.uniform(-NOISE, NOISE, size=(BATCH, 2)) for _ in range(max(e.steps for e in batch))])
        for j, ep in enumerate(batch):
            np.testing.assert_allclose(ep.actions - ep.labels, draws[:ep.steps, j], rtol=0, atol=1e-12)
    speeds = np.concatenate([np.hypot(*e.actions.T) for e in episodes])
    assert speeds.max() > 1.0  # unclipped: a noisy command may exceed v_pref


def test_the_episode_stream_is_each_episodes_own_limited_to_v_pref(tmp_path):
    episodes, meta = _collect(tmp_path, "episode")
    assert meta["noise_stream"] == "per_episode/1"
    for ep in episodes:
        expected = noisy_action(ep.labels, episode_noise(NOISE, NOISE_SEED, ep.seed, ep.steps), 1.0, "holonomic")
        np.testing.assert_array_equal(ep.actions, expected)
    assert max(np.hypot(*e.actions.T).max() for e in episodes) <= 1.0 + 1e-12


def test_an_unknown_stream_is_refused_in_one_line(tmp_path):
    with pytest.raises(ValueError, match="--noise-stream: 'nope' is none of batch, episode"):
        collect(policy_name="orca", config=SimConfig(), episodes=1, out_dir=tmp_path / "x", noise=NOISE,
                noise_stream="nope", progress=False)
    assert not (tmp_path / "x").exists()
