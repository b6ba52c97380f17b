"""The experiments of ``snce-nav reproduce``'s imitation studies as data: one ``Spec`` per configuration of
train-bc (every seed of it shares the spec), the specs of each experiment, and the train-bc command of a run.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass, fields
from pathlib import Path

from snce_nav.eval.protocol import EPISODES
from snce_nav.learn.bc_config import BCArgs
from snce_nav.learn.presets import DEPARTURES, ablation_values, preset_values

METHOD_LABEL = {"vanilla": "Vanilla", "random": "Random", "social": "Social-NCE"}
VARIANT_LABEL = {"none": "Vanilla", "random": "Random", "social": "Social-NCE"}  # Rainbow's --snce variants
STEPWISE = ("bc-ablation", "bc-weights")  # each row against the row before of its method, and against vanilla
# the fields a report's JSON stores only where they are set (reports of before they existed stay as they were)
OPTIONAL_FIELDS = ("preset_weight", "preset_temperature", "preset_holdout", "preset_sample", "expert")
# Spec field -> the BCArgs field it sets without a preset (with one, the preset sets it)
PRESET_FIELDS = {"demos": "demos", "horizon": "horizon", "weight": "weight", "temperature": "temperature",
                 "encoder": "encoder", "schedule": "lr_schedule"}


@dataclass(frozen=True)
class Spec:
    """One configuration of train-bc (all seeds of it share the spec)."""

    method: str
    demos: int = 5000
    horizon: str = "1-4"
    weight: float = 0.0
    temperature: float = 0.0
    eval_phase: str = "test"
    encoder: str = "sarl"
    schedule: str = "constant"  # train-bc --lr-schedule
    preset: str | None = None  # official | ours: the preset's values instead of the fields above
    steps: int | None = None  # with preset official: the first `steps` departures of presets.DEPARTURES applied
    preset_demos: int | None = None  # with a preset: fewer demonstrations than it sets (quick checks)
    preset_weight: float | None = None  # with a preset: this λ and τ instead of its own (bc-weights)
    preset_temperature: float | None = None
    # with a preset: this hold-out and sample fraction instead of its own split (bc-paper-data: 0 and 1)
    preset_holdout: float | None = None
    preset_sample: float | None = None
    expert: str | None = None  # the demonstrations' expert where it is not the shipped one (bc-second-expert)

    def to_dict(self) -> dict:
        """The fields as a report's JSON stores them (``OPTIONAL_FIELDS`` only where they are set, so that
        reports written before they existed are drawn again byte for byte). With a preset, the fields the
        preset sets (demos, horizon, weight, temperature, encoder, schedule) hold what the runs trained with,
        not the dataclass's defaults, which ``bc_args`` ignores for a preset."""
        out = {k: v for k, v in self.__dict__.items() if not (k in OPTIONAL_FIELDS and v is None)}
        if self.preset is not None:
            trained = self.bc_args(Path("."), 1, 0, Path("."))
            out.update({field: getattr(trained, arg) for field, arg in PRESET_FIELDS.items()})
        return out

    def name(self, epochs: int, seed: int) -> str:
        """The run's readable stem (``run_name`` adds the hash of its whole configuration)."""
        if self.preset is not None:
            steps = "" if self.steps is None else f"_a{self.steps}"
            demos = "" if self.preset_demos is None else f"_d{self.preset_demos}"
            weights = ("" if self.preset_weight is None
                       else f"_w{self.preset_weight:g}_t{self.preset_temperature:g}")
            split = ("" if self.preset_holdout is None
                     else f"_ho{self.preset_holdout:g}_sf{self.preset_sample:g}")
            expert = "" if self.expert is None else f"_{self.expert}"
            return (f"{self.method}_{self.preset}{steps}{demos}{weights}{split}{expert}_e{epochs}_{self.eval_phase}"
                    f"_s{seed}")
        parts = [self.method, f"d{self.demos}"]
        if self.encoder != "sarl":
            parts.append(f"enc-{self.encoder}")
        if self.method != "vanilla":
            parts += [f"h{self.horizon}", f"w{self.weight:g}", f"t{self.temperature:g}"]
        if self.schedule != "constant":
            parts.append(f"lr-{self.schedule}")
        parts += [f"e{epochs}", self.eval_phase, f"s{seed}"]
        return "_".join(parts)

    def preset_base(self) -> dict:
        """The values train-bc's ``--preset`` sets for this spec's method ({} without a preset)."""
        return preset_values(self.preset, self.method)

    def bc_args(self, data: Path, epochs: int, seed: int, out: Path, eval_episodes: int = EPISODES) -> BCArgs:
        """The train-bc configuration of one seed of this spec (checkpoints every epochs/40)."""
        run = {"data": Path(data), "method": self.method, "epochs": epochs, "checkpoint_every": max(1, epochs // 40),
               "seed": seed, "out": Path(out), "eval_phase": self.eval_phase, "eval_episodes": eval_episodes,
               "progress": False, "threads": 1}
        if self.preset is not None:
            values = ablation_values(self.steps, self.method) if self.steps is not None else self.preset_base()
            if self.preset_demos is not None:
                values = {**values, "demos": self.preset_demos}
            if self.preset_weight is not None:
                values = {**values, "weight": self.preset_weight, "temperature": self.preset_temperature}
            if self.preset_holdout is not None:
                values = {**values, "holdout_fraction": self.preset_holdout, "sample_fraction": self.preset_sample}
            return BCArgs(**{**values, **run})
        legacy = {"demos": self.demos, "horizon": self.horizon, "encoder": self.encoder, "lr_schedule": self.schedule}
        if self.method != "vanilla":
            legacy.update(weight=self.weight, temperature=self.temperature)
        return BCArgs(**{**legacy, **run})

    def run_name(self, data: Path, epochs: int, seed: int, eval_episodes: int = EPISODES) -> str:
        """``name`` and the hash of the run's whole configuration (``BCArgs.config_hash``)."""
        return f"{self.name(epochs, seed)}_{self.bc_args(data, epochs, seed, Path('.'), eval_episodes).config_hash()}"


def ablation_specs(methods: tuple[str, ...] = ("vanilla", "social")) -> list[Spec]:
    """bc-ablation's rows: for each method the official configuration, then one departure more per row
    (a departure that changes nothing for the method, e.g. the loss's for vanilla, is no row of its own),
    each on the validation cases; then the two ends, official and ours, on the test cases, once each."""
    specs = []
    for method in methods:
        seen = []
        for steps in range(len(DEPARTURES) + 1):
            values = BCArgs(**ablation_values(steps, method), method=method).config()
            if values in seen:
                continue
            seen.append(values)
            specs.append(_ablation_spec(method, steps, "val"))
    return specs + [_ablation_spec(m, steps, "test") for steps in (0, len(DEPARTURES)) for m in methods]


def _ablation_spec(method: str, steps: int, phase: str) -> Spec:
    """Row ``steps`` of the ablation; its ends are the presets themselves (their runs are shared)."""
    if steps == 0:
        return Spec(method, eval_phase=phase, preset="official")
    if steps == len(DEPARTURES):
        return Spec(method, eval_phase=phase, preset="ours")
    return Spec(method, eval_phase=phase, preset="official", steps=steps)


def weights_specs() -> list[Spec]:
    """bc-weights's rows, on the validation cases: ours for vanilla and Social-NCE, then Social-NCE of ours with
    the official code's λ and τ (the one change of ours that makes the official network worse)."""
    official = preset_values("official", "social")
    return [Spec("vanilla", eval_phase="val", preset="ours"), Spec("social", eval_phase="val", preset="ours"),
            Spec("social", eval_phase="val", preset="ours", preset_weight=official["weight"],
                 preset_temperature=official["temperature"])]


def experiment_specs(experiment: str, weight: float, temperature: float, preset: str | None = None) -> list[Spec]:
    if preset is not None:
        if experiment != "bc-table":
            raise ValueError(f"--preset goes with bc-table (bc-ablation and bc-weights set their presets); not with "
                             f"{experiment}")
        return [Spec(m, preset=preset) for m in ("vanilla", "random", "social")]
    if experiment == "bc-ablation":
        return ablation_specs()
    if experiment == "bc-weights":
        return weights_specs()
    soc = lambda **kw: Spec("social", weight=weight, temperature=temperature, **kw)  # noqa: E731
    if experiment == "bc-table":
        return [Spec("vanilla"), Spec("random", weight=weight, temperature=temperature), soc()]
    if experiment == "bc-low-data":
        # the paper's 2k / 5k / 10k, and 1k
        return [s for d in (1000, 2000, 5000, 10000) for s in (Spec("vanilla", demos=d), soc(demos=d))]
    if experiment == "bc-horizon":
        return [soc(horizon=h) for h in ("1", "2", "3", "4", "1-4")]
    if experiment == "bc-encoder":
        # what drives vanilla's strength: our SARL-style relative inputs vs the official code's absolute ones
        return [s for enc in ("sarl", "absolute") for s in (Spec("vanilla", encoder=enc), soc(encoder=enc))]
    if experiment == "bc-schedule":
        # the learning-rate schedule (constant: the other studies' protocol; plateau: the official code's), on val
        return [s for sched in ("constant", "plateau", "cosine")
                for s in (Spec("vanilla", eval_phase="val", schedule=sched),
                          soc(eval_phase="val", schedule=sched))]
    if experiment == "bc-sweep":
        return [Spec("social", weight=w, temperature=t, eval_phase="val")
                for t in (0.1, 0.2) for w in (0.1, 0.5, 2.0)] + [Spec("vanilla", eval_phase="val")]
    raise ValueError(f"unknown experiment {experiment!r}")


def train_command(spec: Spec, data: Path, epochs: int, seed: int, out: Path,
                  eval_episodes: int = EPISODES) -> list[str]:
    """The train-bc command of one seed of ``spec``: ``--preset`` (if any) and every field whose value
    differs from what the preset (or train-bc's default) would set."""
    args = spec.bc_args(data, epochs, seed, out, eval_episodes)
    base = spec.preset_base()
    cmd = [sys.executable, "-m", "snce_nav.cli.main", "train-bc"]
    if spec.preset is not None:
        cmd += ["--preset", spec.preset]
    for f in fields(BCArgs):
        value = getattr(args, f.name)
        if value == base.get(f.name, f.default):
            continue
        name = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            cmd.append(name if value else "--no-" + name[2:])
        else:
            cmd += [name, str(value)]
    return cmd


def shared_trainings(specs: list[Spec], seeds: list[int], names: dict[tuple[Spec, int], str], data: Path,
                     epochs: int, eval_episodes: int = EPISODES) -> dict[tuple[Spec, int], tuple[Spec, int]]:
    """The runs that need no training of their own: (spec, seed) -> the (spec, seed) whose checkpoints they
    evaluate (``train-bc --evaluate-from``), for runs whose configurations differ only in what is evaluated
    after training (bc-ablation's ends on the validation cases beside their test runs; the protocol step,
    which evaluates 10 checkpoints where official evaluates 11). Of each group of such runs the one on the
    test cases trains, else the first; the trainings are the same, so the checkpoints are too."""
    groups: dict[str, list[tuple[Spec, int]]] = {}
    for s in seeds:
        for spec in specs:
            config = spec.bc_args(data, epochs, s, Path("."), eval_episodes).training_config()
            groups.setdefault(json.dumps(config, sort_keys=True), []).append((spec, s))
    shared = {}
    for members in groups.values():
        source = next((m for m in members if m[0].eval_phase == "test"), members[0])
        shared.update({m: source for m in members if names[m] != names[source]})
    return shared


def describe(spec: Spec) -> str:
    if spec.preset is not None:
        # an ablation row: official and the steps of DEPARTURES up to the one named, in order
        step = ("" if spec.steps is None else f" + {DEPARTURES[0].name}" if spec.steps == 1
                else f" + {DEPARTURES[0].name} … {DEPARTURES[spec.steps - 1].name}")
        weights = ("" if spec.preset_weight is None
                   else f", λ {spec.preset_weight:g}, τ {spec.preset_temperature:g}")
        split = ("" if spec.preset_holdout is None else
                 f", {spec.to_dict()['demos']} demos, hold-out {spec.preset_holdout:g}, share {spec.preset_sample:g}")
        expert = "" if spec.expert is None else f", {spec.expert}'s demonstrations"
        return f"{METHOD_LABEL[spec.method]} ({spec.preset}{step}{weights}{split}{expert})"
    details = [] if spec.method == "vanilla" else [
        f"h {spec.horizon}", f"λ {spec.weight:g}", f"τ {spec.temperature:g}"]
    if spec.encoder != "sarl":
        details.append(f"{spec.encoder} encoder")
    if spec.schedule != "constant":
        details.append(f"{spec.schedule} LR")
    return METHOD_LABEL[spec.method] + (f" ({', '.join(details)})" if details else "")


def step_count(spec: Spec) -> int:
    """How many steps of DEPARTURES an ablation row has applied (official 0, ours all)."""
    if spec.steps is not None:
        return spec.steps
    return len(DEPARTURES) if spec.preset == "ours" else 0


__all__ = ["METHOD_LABEL", "VARIANT_LABEL", "OPTIONAL_FIELDS", "PRESET_FIELDS", "STEPWISE", "Spec", "ablation_specs", "describe", "experiment_specs", "shared_trainings",
           "step_count", "train_command", "weights_specs"]
