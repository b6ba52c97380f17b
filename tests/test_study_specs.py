"""A report row's ``spec`` says what its runs trained: with a preset, the fields the preset sets hold the
preset's values (as the row's ``config``, the runs' train-bc arguments, does), not the dataclass's defaults."""
from __future__ import annotations

from pathlib import Path

from snce_nav.studies.specs import PRESET_FIELDS, Spec, ablation_specs, experiment_specs, weights_specs


def _trained(spec: Spec) -> dict:
    args = spec.bc_args(Path("data"), 200, 0, Path("out"))
    return {field: getattr(args, arg) for field, arg in PRESET_FIELDS.items()}


def test_a_preset_spec_records_the_configuration_it_trains():
    specs = [*experiment_specs("bc-table", 2.0, 0.2, preset="official"),
             *experiment_specs("bc-table", 2.0, 0.2, preset="ours"), *ablation_specs(), *weights_specs(),
             Spec("social", preset="official", preset_demos=500)]
    for spec in specs:
        written = spec.to_dict()
        assert {k: written[k] for k in PRESET_FIELDS} == _trained(spec), spec
    official = Spec("social", preset="official").to_dict()
    assert (official["demos"], official["encoder"], official["schedule"], official["weight"]) == \
        (10000, "world", "plateau", 2.0)
    assert Spec("social", preset="official", preset_demos=500).to_dict()["demos"] == 500
    # the row's other fields as before: the preset, its steps, the phase
    assert (official["preset"], official["steps"], official["eval_phase"]) == ("official", None, "test")


def test_a_spec_without_preset_is_written_as_it_is():
    spec = Spec("social", demos=2000, weight=0.5, temperature=0.1, encoder="absolute", schedule="plateau")
    assert spec.to_dict() == {"method": "social", "demos": 2000, "horizon": "1-4", "weight": 0.5,
                              "temperature": 0.1, "eval_phase": "test", "encoder": "absolute", "schedule": "plateau",
                              "preset": None, "steps": None, "preset_demos": None}
    assert {k: spec.to_dict()[k] for k in PRESET_FIELDS} == _trained(spec)
    assert Spec(**spec.to_dict()) == spec
