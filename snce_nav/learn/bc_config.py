"""train-bc's configuration as data: ``BCArgs`` (every flag of ``snce-nav train-bc``) and the lists of
fields that say which of them shape a run's results. The trainer (``learn/bc.py``), the presets
(``learn/presets.py``) and the studies read it; it reads none of them.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

from snce_nav.eval.protocol import EPISODES, PHASE
from snce_nav.flags import flag

# fields that only the Social-NCE loss reads: a vanilla run's configuration leaves them out
SNCE_FIELDS = ("horizon", "weight", "temperature", "across_horizons", "key_frame", "key_validity",
               "noise_distribution", "event_encoder", "event_hidden", "projection_hidden", "random_noise")
SCHEDULES = ("constant", "plateau", "cosine")


OUTPUT_FIELDS = ("out", "progress", "resume", "evaluate_from")  # where and how a run is made, not what it is
EVAL_FIELDS = ("eval_last", "eval_episodes", "eval_phase")  # what is evaluated after training, not what is trained


@dataclass
class BCArgs:
    data: Path = flag(Path("data/demos"), "demonstration bag (snce-nav collect --policy sarl --noise 0.2)")
    method: str = flag("social", "vanilla | random | social")
    demos: int = flag(5000, "number of demonstration episodes used (the first ones of the bag)")
    successful_only: bool = flag(True, "learn only from the demonstrations that reached the goal")
    encoder: str = flag("sarl", "sarl | absolute (the official code's input structure in the goal frame) | world "
                                "(the official network on world-frame inputs)", choices=["sarl", "absolute", "world"])
    head: str = flag("mlp", "mlp: h -> 64 -> 2 | linear: one Linear(h, 2), the official planner (query = its input)",
                     choices=["mlp", "linear"])
    speed_clip: bool = flag(True, "deploy with the speed clipped to v_pref (--no-speed-clip: as the official code)")
    holdout_fraction: float = flag(0.0, "official split: the last fraction of the samples is held out (0.3)")
    sample_fraction: float = flag(1.0, "official split: train on this leading fraction of the rest (0.5)")
    key_frame: str = flag("goal", "Social-NCE keys in the goal frame | world axes (official); both relative to "
                                  "the robot", choices=["goal", "world"])
    key_validity: str = flag("ours", "ours: each horizon's keys while it lies in the episode | official: a sample "
                                     "keeps its keys only if its longest horizon does", choices=["ours", "official"])
    noise_distribution: str = flag("gaussian", "noise of the keys: gaussian N(0, 0.05^2) | uniform U(-0.025, 0.025) "
                                               "(official)", choices=["gaussian", "uniform"])
    event_encoder: str = flag("joint", "joint: one first layer on [x, y] + horizon term | official: separate "
                                       "time and space layers (a spatial encoder for one horizon)",
                              choices=["joint", "official"])
    event_hidden: int = flag(16, "event encoder's hidden width (official 8)")
    projection_hidden: int = flag(32, "projection head's hidden width (official 16)")
    random_noise: bool = flag(False, "random baseline: noise on its negatives too (the official local sampling)")
    horizon: str = flag("1-4", "1 | 2 | 3 | 4 | 1-4 (steps ahead of the Social-NCE keys)")
    weight: float = flag(0.1, "lambda, Social-NCE weight")
    temperature: float = flag(0.1, "tau")
    across_horizons: bool = flag(True, "pair each horizon's positive with the negatives of all horizons")
    epochs: int = flag(200, "passes over the demonstration samples")
    lr: float = flag(1e-3, "Adam's learning rate")
    lr_schedule: str = flag("cosine", "cosine (decay to 0) | constant | plateau (the official code's); see "
                                      "lr_scheduler()")
    batch_size: int = flag(128, "samples per Adam step")
    checkpoint_every: int = flag(5, "epochs between checkpoints (and the last epoch)")
    seed: int = flag(0, "seed of torch: initial weights, sample order, Social-NCE's noise")
    out: Path = flag(Path("runs/bc"), "run directory: checkpoints epoch_NNNN.pt and run.json")
    eval_last: int = flag(10, "evaluate the last K checkpoints on the cases of --eval-phase (0: skip)")
    eval_episodes: int = flag(EPISODES, "cases per checkpoint evaluation")
    eval_phase: str = flag(PHASE, "test for results; val for choosing hyper-parameters (the sweep)")
    threads: int = flag(1, "torch's threads and the Social-NCE key kernel's")
    fused: bool = flag(True, "hand-written network backward, flat Adam, compiled key kernel; --no-fused: autograd")
    progress: bool = flag(True, "progress bar")
    resume: bool = flag(True, "go on from the run directory's resume point (resume.pt, written with every "
                              "checkpoint) when a killed run left one; --no-resume starts over")
    evaluate_from: Path | None = flag(None, "train nothing: evaluate the checkpoints of this finished run, trained "
                                            "with the same configuration but for the --eval-* flags (its "
                                            "config.json says so), and write run.json to --out", type=Path)

    def config(self) -> dict:
        """Every field that shapes the run's results: all but where and how it is run (``OUTPUT_FIELDS``), and
        for vanilla the fields only the Social-NCE loss reads (``SNCE_FIELDS``), for social the
        random baseline's ``random_noise``, so that runs which train the same model share one configuration."""
        unused = set(OUTPUT_FIELDS) | (set(SNCE_FIELDS) if self.method == "vanilla" else set())
        if self.method == "social":
            unused.add("random_noise")
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(self).items() if k not in unused}

    def training_config(self) -> dict:
        """``config()`` without the fields of the evaluation after training: runs with equal training
        configurations train the same checkpoints."""
        return training_part(self.config())

    def config_hash(self) -> str:
        """A short digest of ``config()``: equal configurations, equal hash."""
        text = json.dumps(self.config(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:10]

    def horizons(self) -> tuple[int, ...]:
        if self.horizon == "1-4":
            return (1, 2, 3, 4)
        h = int(self.horizon)
        if h not in (1, 2, 3, 4):
            raise ValueError(f"--horizon must be 1, 2, 3, 4 or 1-4, got {self.horizon!r}")
        return (h,)


def training_part(config: dict) -> dict:
    """A run configuration (``BCArgs.config()``, a config.json) without the evaluation fields (``EVAL_FIELDS``)."""
    return {k: v for k, v in config.items() if k not in EVAL_FIELDS}


__all__ = ["EVAL_FIELDS", "OUTPUT_FIELDS", "SCHEDULES", "SNCE_FIELDS", "BCArgs", "training_part"]
