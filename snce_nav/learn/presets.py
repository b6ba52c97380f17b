"""The two configurations of the imitation study, as data: ``official`` and ``ours``, and the steps between.

``official`` is the configuration of the official Social-NCE code (vita-epfl/social-nce, ``crowd_nav/``,
its run scripts ``script/run_{vanilla,local,snce}.sh``), each value with the file and line it follows.
``ours`` is train-bc's defaults. ``DEPARTURES`` lists every difference, official -> ours, one step each
(``snce-nav reproduce bc-ablation`` trains the configurations the steps lead through, on the validation
cases): applying all of them to ``official`` gives ``ours``, which ``tests/test_presets.py`` checks.

    snce-nav train-bc --preset official --method social      # flags given after override the preset
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Mapping

from snce_nav.learn.bc_config import BCArgs

PRESETS = ("official", "ours")
METHODS = ("vanilla", "random", "social")


@dataclass(frozen=True)
class Setting:
    """One value of the official configuration and where the official code sets it."""

    value: Any
    source: str  # file:line in vita-epfl/social-nce (crowd_nav/...), and how it is read


# The official configuration for every method (train-bc field -> Setting).
OFFICIAL: dict[str, Setting] = {
    "demos": Setting(10000, "configs/demonstrate.config:2 (il_episodes = 10000 SARL demonstrations)"),
    "successful_only": Setting(True, "utils/dataset.py:36 (samples of value > 0 only; a bag has no per-step "
                                     "reward, so: the successful episodes)"),
    "holdout_fraction": Setting(0.3, "imitate.py:70 (validation_split = 0.3), utils/dataset.py:100,107 (the last "
                                     "int(0.3 S) samples)"),
    "sample_fraction": Setting(0.5, "script/run_*.sh:8 (DATA_PERCENT=0.50 -> --percent_label), utils/dataset.py:107 "
                                    "(the first int((S - int(0.3 S)) * 0.5) samples: 35 %)"),
    "encoder": Setting("world", "policy/sail.py:8-100 (ExtendedNetwork on sail.py:132-140's world-frame "
                                "[px, py, vx, vy, gx, gy] and humans' [px, py, vx, vy])"),
    "head": Setting("linear", "policy/sail.py:63,97-100 (planner = Linear(64, 2) on feat_joint, which "
                              "imitate.py:115,120 hands to Social-NCE as the query's input)"),
    "speed_clip": Setting(False, "policy/sail.py:124-126 (ActionXY(action), unclipped)"),
    "epochs": Setting(200, "script/run_*.sh:9 (NUM_EPOCH=200)"),
    "lr": Setting(1e-3, "imitate.py:24,200 (Adam, lr 1e-3)"),
    "batch_size": Setting(128, "imitate.py:23"),
    "lr_schedule": Setting("plateau", "imitate.py:201-202,213 (ReduceLROnPlateau on the training loss, factor "
                                      "0.5, threshold 0.01, cooldown = patience, min_lr 1e-5), script/run_snce.sh:12 "
                                      "and run_local.sh:12, run_vanilla.sh:11 (patience = NUM_EPOCH/10)"),
    "checkpoint_every": Setting(5, "imitate.py:35,215-218 (save_every 5)"),
    "eval_last": Setting(11, "README.md:58 (\"Averaged results from the 150th to 200th epochs\": the checkpoints "
                             "of epochs 150, 155, ..., 200), script/run_snce.sh:25-29, run_vanilla.sh:24-27 (each "
                             "checkpoint on the 500 test cases, test.py:123)"),
    "weight": Setting(2.0, "script/run_snce.sh:10, script/run_local.sh:10 (WEIGHT_NCE=2.0)"),
    "temperature": Setting(0.2, "imitate.py:28 (default 0.2; the run scripts' PREFIX names temperature-0.20)"),
    "across_horizons": Setting(True, "snce/contrastive.py:68 (each horizon's positive against every horizon's "
                                     "negatives)"),
    "key_frame": Setting("world", "snce/sampling.py:57-58,70,82,109-110 (seed - robot[:, :2]: world axes "
                                  "relative to the robot)"),
    "key_validity": Setting("official", "utils/dataset.py:22-33 (seeds past the episode zeroed), "
                                        "snce/sampling.py:24-32 (a sample with any zeroed seed drops out)"),
    "noise_distribution": Setting("uniform", "snce/sampling.py:15,57-58,109-110 (rand().sub(0.5) * 0.05: "
                                             "U(-0.025, 0.025) per axis)"),
    "event_encoder": Setting("official", "snce/model.py:19-57 (EventEncoder / SpatialEncoder), imitate.py:189-192, "
                                         "time input snce/contrastive.py:57-58 (k - 1.5)"),
    "event_hidden": Setting(8, "imitate.py:190,192 (hidden_dim=8, head_dim=8)"),
    "projection_hidden": Setting(16, "imitate.py:188 (ProjHead(feat_dim=64, hidden_dim=16, head_dim=8))"),
}

# What differs by method (applied over OFFICIAL).
OFFICIAL_BY_METHOD: dict[str, dict[str, Setting]] = {
    "vanilla": {"weight": Setting(0.0, "script/run_vanilla.sh:19 (--contrast_weight=0.0)")},
    "random": {
        "horizon": Setting("4", "script/run_local.sh:20 (--contrast_sampling='local'), imitate.py:27 (horizon 4), "
                                "snce/contrastive.py:39-40 (the 4th step only)"),
        "random_noise": Setting(True, "snce/sampling.py:73-82 (10 negatives at radius U[0.6, 2.6] around the "
                                      "positive's seed, uniform angle, plus the noise; imitate.py:29 range 2.0)"),
    },
    "social": {"horizon": Setting("1-4", "script/run_snce.sh:20 (--contrast_sampling='event'), "
                                         "snce/sampling.py:86-112 (4 horizons, 8 negatives per human each)")},
}


@dataclass(frozen=True)
class Departure:
    """One difference between the official configuration and ours: the fields it sets to ours' values."""

    name: str  # short label (an ablation row)
    fields: tuple[str, ...]
    why: str


# In this order bc-ablation applies them. The data step comes late: the rows before it train on the official
# split's 144.6k samples, not ours' 206.6k, so they cost 30 % less; any order is one path from official to ours.
DEPARTURES: tuple[Departure, ...] = (
    Departure("protocol", ("eval_last",), "the last 10 checkpoints (epochs 155-200) instead of 11 (150-200)"),
    Departure("schedule", ("lr_schedule",), "a cosine decay to 0 instead of halving on plateaus"),
    Departure("weights", ("weight", "temperature"), "λ 0.1, τ 0.1 instead of 2.0, 0.2"),
    Departure("noise", ("noise_distribution",), "N(0, 0.05²) instead of U(-0.025, 0.025) per axis"),
    Departure("key validity", ("key_validity",), "each horizon's keys while it lies in the episode"),
    Departure("event encoder", ("event_encoder", "event_hidden"),
              "one first layer on [x, y] plus a per-horizon term (δt/4), hidden 16, instead of separate time "
              "and space layers, hidden 8, time k - 1.5"),
    Departure("projection head", ("projection_hidden",), "hidden 32 instead of 16"),
    Departure("key frame", ("key_frame",), "keys in the goal frame instead of world axes"),
    Departure("random baseline", ("horizon", "random_noise"),
              "random: 10 noiseless negatives on each of 4 horizons with the event encoder, instead of 10 noisy "
              "ones on the 4th step with a spatial encoder"),
    Departure("query", ("head",), "a 64-64-2 head, so the query sits two layers from the output"),
    Departure("data", ("demos", "holdout_fraction", "sample_fraction"),
              "every sample of the first 5k demonstrations instead of the first 35 % of the samples of 10k"),
    Departure("inputs", ("encoder", "speed_clip"),
              "the SARL-style encoder on the rotated joint state, speed clipped to v_pref, instead of the official "
              "network on world-frame inputs, unclipped"),
)


def _defaults() -> dict[str, Any]:
    return {f.name: getattr(BCArgs, f.name) for f in fields(BCArgs)}


def preset_values(preset: str | None, method: str) -> dict[str, Any]:
    """The field values a preset sets for ``method`` ({} for None; ``ours``: train-bc's defaults)."""
    if preset is None:
        return {}
    if method not in METHODS:
        raise ValueError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    defaults = _defaults()
    if preset == "ours":
        return {k: defaults[k] for k in (*OFFICIAL, *OFFICIAL_BY_METHOD[method])}
    if preset == "official":
        return {k: s.value for k, s in {**OFFICIAL, **OFFICIAL_BY_METHOD[method]}.items()}
    raise ValueError(f"--preset must be one of {', '.join(PRESETS)}, got {preset!r}")


def ablation_values(steps: int, method: str) -> dict[str, Any]:
    """The official configuration of ``method`` with the first ``steps`` departures applied (ours' values)."""
    if not 0 <= steps <= len(DEPARTURES):
        raise ValueError(f"an ablation has 0 to {len(DEPARTURES)} steps, got {steps}")
    values = preset_values("official", method)
    defaults = _defaults()
    for departure in DEPARTURES[:steps]:
        values.update({k: defaults[k] for k in departure.fields})
    return values


def resolve(preset: str | None, given: Mapping[str, Any]):
    """The BCArgs of a run: the preset's values for its method, then the flags given over them."""
    method = given.get("method", BCArgs.method)
    return BCArgs(**{**preset_values(preset, method), **given})


def source(field: str, method: str) -> str:
    """Where the official code sets ``field`` for ``method`` (for the docs and the reports)."""
    setting = OFFICIAL_BY_METHOD.get(method, {}).get(field) or OFFICIAL.get(field)
    if setting is None:
        raise KeyError(f"the official preset does not set {field!r}")
    return setting.source


__all__ = ["DEPARTURES", "METHODS", "OFFICIAL", "OFFICIAL_BY_METHOD", "PRESETS", "Departure",
           "Setting", "ablation_values", "preset_values", "resolve", "source"]
