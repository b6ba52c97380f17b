"""snce-nav reproduce for the presets: bc-table --preset official, bc-ablation, run names that encode the
whole configuration, the per-run results, and --report-only recomputing every table from them."""
import json
import re
import shutil

import pytest

from snce_nav.cli.main import main
from snce_nav.learn.bc import RunDirError, train
from snce_nav.learn.presets import DEPARTURES, resolve
from snce_nav.studies.specs import Spec, ablation_specs, experiment_specs, train_command


@pytest.fixture(scope="module")
def demo_bag(orca_demos):
    return orca_demos(30)


def test_run_names_encode_the_whole_configuration(tmp_path):
    a, b = Spec("social", preset="official"), Spec("social", preset="official", steps=3)
    name = a.run_name(tmp_path, 200, 0)
    assert name.startswith("social_official_e200_test_s0_") and len(name.rsplit("_", 1)[1]) == 10
    assert name == a.run_name(tmp_path, 200, 0)  # deterministic
    others = {b.run_name(tmp_path, 200, 0), a.run_name(tmp_path, 200, 1), a.run_name(tmp_path / "x", 200, 0),
              a.run_name(tmp_path, 200, 0, eval_episodes=20), Spec("social", preset="ours").run_name(tmp_path, 200, 0)}
    assert name not in others and len(others) == 5
    # legacy specs keep their readable stem and get the hash too
    assert Spec("vanilla").run_name(tmp_path, 40, 1).startswith("vanilla_d5000_e40_test_s1_")
    # the command passes the preset and only what differs from it
    cmd = train_command(b, tmp_path, 200, 0, tmp_path / "out")
    assert cmd[cmd.index("--preset") + 1] == "official" and "--noise-distribution" not in cmd
    assert cmd[cmd.index("--eval-last") + 1] == "10"  # the first departure, applied
    assert cmd[cmd.index("--out") + 1] == str(tmp_path / "out") and "--no-progress" in cmd
    assert "--eval-phase" not in cmd  # test: train-bc's default
    val = train_command(Spec("social", preset="official", eval_phase="val"), tmp_path, 200, 0, tmp_path)
    assert val[val.index("--eval-phase") + 1] == "val"


def test_the_ablation_rows_run_on_validation_and_the_ends_once_on_test():
    specs = ablation_specs(("vanilla", "social"))
    val = [s for s in specs if s.eval_phase == "val"]
    test = [s for s in specs if s.eval_phase == "test"]
    assert {(s.method, s.preset, s.steps) for s in test} == {(m, p, None) for m in ("vanilla", "social")
                                                             for p in ("official", "ours")}
    social = [s for s in val if s.method == "social"]
    vanilla = [s for s in val if s.method == "vanilla"]
    # Social-NCE: every departure but the random baseline's changes its configuration
    assert len(social) == len(DEPARTURES) and social[0].preset == "official" and social[-1].preset == "ours"
    assert len(vanilla) < len(social)  # the loss's departures change nothing for vanilla
    assert [s.method for s in experiment_specs("bc-table", 0.1, 0.1, "official")] == ["vanilla", "random", "social"]
    with pytest.raises(ValueError, match="--preset goes with bc-table"):
        experiment_specs("bc-horizon", 0.1, 0.1, "official")


def test_reproduce_bc_table_official_then_report_only(demo_bag, tmp_path, capsys):
    results, runs = tmp_path / "results", tmp_path / "runs"
    args = ["reproduce", "bc-table", "--preset", "official", "--data", str(demo_bag), "--demos", "30",
            "--epochs", "2", "--seeds", "0", "--eval-episodes", "10", "--runs", str(runs), "--results", str(results),
            "--index", str(results), "--jobs", "2", "--methods", "vanilla", "social"]
    assert main(args) == 0
    report = json.loads((results / "bc-table-official.json").read_text())
    assert [r["spec"]["method"] for r in report["rows"]] == ["vanilla", "social"]
    social = report["rows"][1]
    # the row says what was trained: the preset's values, not the Spec's defaults that the preset overrides
    assert social["config"]["encoder"] == "world" and social["config"]["weight"] == 2.0
    assert "seed" not in social["config"] and "out" not in social["config"]
    ci = social["collision_ci"]
    assert ci["lo"] <= social["collision"] <= ci["hi"] and social["collision_diff"]["vs"] == "Vanilla (official)"
    for name in social["runs"]:
        saved = json.loads((results / "runs" / f"{name}.json").read_text())
        assert saved["args"]["encoder"] == "world" and len(saved["cases"]["outcome"][0]) == 10
        assert json.loads((runs / name / "config.json").read_text())["noise_distribution"] == "uniform"
    md = (results / "bc-table-official.md").read_text()
    assert "Social-NCE (official)" in md and "[" in md and "3.40" in md  # mean [lo, hi], the paper's figure
    index = (results / "README.md").read_text()
    assert "bc-table-official" in index
    # every number again from the saved results alone: the runs may be gone
    for d in runs.iterdir():
        for f in d.iterdir():
            f.unlink()
        d.rmdir()
    # a report made on another day: rebuilt from the same results, it keeps its day, byte for byte
    md = re.sub(r" on \d{4}-\d{2}-\d{2};", " on 2020-01-02;", md, count=1)
    (results / "bc-table-official.md").write_text(md)
    capsys.readouterr()
    assert main([*args, "--report-only"]) == 0
    assert json.loads((results / "bc-table-official.json").read_text())["rows"] == report["rows"]
    assert (results / "bc-table-official.md").read_text() == md and " on 2020-01-02;" in md
    (results / "runs" / f"{social['runs'][0]}.json").unlink()
    capsys.readouterr()
    assert main([*args, "--report-only"]) == 2
    err = capsys.readouterr().err
    assert social["runs"][0] in err and "no result of this run" in err


@pytest.mark.parametrize("reuse", [False, True])
def test_a_saved_result_is_never_replaced_by_its_run_trained_again(demo_bag, tmp_path, capsys, reuse):
    results, runs = tmp_path / "results", tmp_path / "runs"
    args = ["reproduce", "bc-table", "--preset", "official", "--data", str(demo_bag), "--demos", "30",
            "--epochs", "1", "--seeds", "0", "--eval-episodes", "4", "--runs", str(runs), "--results", str(results),
            "--index", str(results), "--methods", "vanilla"]
    assert main(args) == 0
    report = json.loads((results / "bc-table-official.json").read_text())
    name = report["rows"][0]["runs"][0]
    saved = (results / "runs" / f"{name}.json").read_bytes()
    # the run directory now holds a run trained again elsewhere that evaluates otherwise
    run = json.loads((runs / name / "run.json").read_text())
    run["evaluation"]["collision_mean"] = 0.987
    first = run["cases"]["outcome"][0]
    run["cases"]["outcome"][0] = ("S" if first[0] == "C" else "C") + first[1:]  # one case's outcome, S/C/T
    (runs / name / "run.json").write_text(json.dumps(run))
    capsys.readouterr()
    assert main([*args, "--reuse-results"] if reuse else args) == 0
    out = capsys.readouterr().out
    assert f"{name}: the run directory's result is NOT the evaluation of its kept result (collision 0.9870" in out
    assert (results / "runs" / f"{name}.json").read_bytes() == saved
    assert json.loads((results / "bc-table-official.json").read_text())["rows"] == report["rows"]
    assert main([*args, "--report-only"]) == 0
    assert json.loads((results / "bc-table-official.json").read_text())["rows"] == report["rows"]


def ablation_args(demo_bag, root):
    """bc-ablation of vanilla on toy sizes, into ``root``/runs and ``root``/results."""
    return ["reproduce", "bc-ablation", "--data", str(demo_bag), "--demos", "30", "--epochs", "1", "--seeds", "0",
            "--eval-episodes", "3", "--runs", str(root / "runs"), "--results", str(root / "results"),
            "--index", str(root / "results"), "--methods", "vanilla"]


@pytest.fixture(scope="module")
def vanilla_ablation(demo_bag, tmp_path_factory):
    """One toy bc-ablation run, read by the tests below (the ones that change it work on a copy)."""
    root = tmp_path_factory.mktemp("ablation")
    assert main(ablation_args(demo_bag, root)) == 0
    return root


def test_reproduce_ablation_trains_its_rows_on_validation(vanilla_ablation):
    tmp_path = vanilla_ablation
    results = tmp_path / "results"
    report = json.loads((results / "bc-ablation.json").read_text())
    phases = [r["spec"]["eval_phase"] for r in report["rows"]]
    assert phases.count("test") == 2 and set(phases[:-2]) == {"val"}
    rows = report["rows"]
    assert rows[1]["collision_diff"]["vs"] == "Vanilla (official)"  # each row against the one before
    md = (results / "bc-ablation.md").read_text()
    assert "+ protocol:" in md and "+ data:" in md and "(= ours)" in md
    # the ends on validation and the protocol step evaluate the checkpoints of the ends' test runs
    by_spec = {(r["spec"]["preset"], r["spec"]["steps"], r["spec"]["eval_phase"]): r["runs"][0] for r in rows}
    trained_in = {}
    for key, name in by_spec.items():
        saved = json.loads((results / "runs" / f"{name}.json").read_text())
        trained_in[key] = saved.get("trained_in", "").rsplit("/", 1)[-1]
        assert bool(trained_in[key]) != any((tmp_path / "runs" / name).glob("epoch_*.pt")), key
    assert trained_in[("official", None, "val")] == trained_in[("official", 1, "val")] == by_spec["official", None,
                                                                                                     "test"]
    assert trained_in[("ours", None, "val")] == by_spec["ours", None, "test"]
    assert sum(bool(v) for v in trained_in.values()) == 3  # the other rows train


def test_reproduce_bc_weights_runs_ours_with_the_official_weights_on_validation(demo_bag, tmp_path, capsys):
    results, runs = tmp_path / "results", tmp_path / "runs"
    args = ["reproduce", "bc-weights", "--data", str(demo_bag), "--demos", "30", "--epochs", "1", "--seeds", "0",
            "--eval-episodes", "3", "--runs", str(runs), "--results", str(results), "--index", str(results)]
    assert main(args) == 0
    report = json.loads((results / "bc-weights.json").read_text())
    rows = report["rows"]
    assert [(r["spec"]["method"], r["spec"]["eval_phase"], r["spec"]["preset"]) for r in rows] == [
        ("vanilla", "val", "ours"), ("social", "val", "ours"), ("social", "val", "ours")]
    ours, official = rows[1]["config"], rows[2]["config"]
    assert (ours["weight"], ours["temperature"]) == (0.1, 0.1) and (official["weight"], official["temperature"]) == (
        2.0, 0.2)
    assert {k: v for k, v in official.items() if k not in ("weight", "temperature")} == {
        k: v for k, v in ours.items() if k not in ("weight", "temperature")}  # nothing else differs
    assert "_w2_t0.2_" in rows[2]["runs"][0] and "preset_weight" not in rows[1]["spec"]
    assert rows[2]["collision_diff"]["vs"] == "Social-NCE (ours)"
    assert rows[2]["vs_vanilla_diff"]["vs"] == rows[1]["vs_vanilla_diff"]["vs"] == "Vanilla (ours)"
    md = (results / "bc-weights.md").read_text()
    assert "Social-NCE (ours, λ 2, τ 0.2)" in md and "(the official code's)" in md
    assert main([*args, "--report-only"]) == 0
    assert json.loads((results / "bc-weights.json").read_text())["rows"] == rows
    capsys.readouterr()
    assert main([*args, "--weight", "0.5"]) == 2
    assert "--weight does not go with the presets" in capsys.readouterr().err


def test_reuse_results_goes_on_from_the_results_of_another_machine(demo_bag, vanilla_ablation, tmp_path, capsys):
    results, runs = tmp_path / "results", tmp_path / "runs"
    args = ablation_args(demo_bag, tmp_path)
    # elsewhere: the results copied, no run directories, and two results missing, one of a row that evaluates the
    # official test run's checkpoints, one of a row that trains
    shutil.copytree(vanilla_ablation / "results", results)
    rows = json.loads((results / "bc-ablation.json").read_text())["rows"]
    name = {(r["spec"]["preset"], r["spec"]["steps"], r["spec"]["eval_phase"]): r["runs"][0] for r in rows}
    for key in (("official", None, "val"), ("official", 2, "val")):
        (results / "runs" / f"{name[key]}.json").unlink()
    capsys.readouterr()
    assert main([*args, "--reuse-results"]) == 0
    out = capsys.readouterr().out
    assert f"{name['official', None, 'test']}: trained again, the same evaluation, case for case" in out
    # the missing two run, and the official test run trains again for its checkpoints; nothing else
    assert sorted(p.name for p in runs.iterdir()) == sorted(name[k] for k in (
        ("official", None, "val"), ("official", 2, "val"), ("official", None, "test")))
    wall = ("seconds_per_epoch_per_10k_samples", "train_minutes")
    same = lambda rs: [{k: v for k, v in r.items() if k not in wall} for r in rs]  # noqa: E731
    assert same(json.loads((results / "bc-ablation.json").read_text())["rows"]) == same(rows)
    # a kept result must hold the configuration its name says
    path = results / "runs" / f"{name['ours', None, 'val']}.json"
    saved = json.loads(path.read_text())
    saved["args"]["lr"] = 0.5
    path.write_text(json.dumps(saved))
    shutil.rmtree(runs)
    capsys.readouterr()
    assert main([*args, "--reuse-results"]) == 2
    err = capsys.readouterr().err
    assert path.name in err and "(lr = 0.5 there, 0.001 here)" in err and len(err.strip().splitlines()) == 1


def _small(demo_bag, out, **over):
    values = dict(data=demo_bag, method="social", demos=30, epochs=2, checkpoint_every=1, seed=3, out=out, eval_last=2,
                  eval_episodes=6, progress=False)
    return resolve("official", {**values, **over})


def test_evaluate_from_gives_the_evaluation_of_a_run_trained_for_it(demo_bag, tmp_path):
    source = train(_small(demo_bag, tmp_path / "test"))
    direct = train(_small(demo_bag, tmp_path / "val", eval_phase="val"))
    derived = train(_small(demo_bag, tmp_path / "derived", eval_phase="val", evaluate_from=tmp_path / "test"))
    assert derived.cases == direct.cases and derived.evaluation["collision_mean"] == direct.evaluation["collision_mean"]
    assert derived.cases != source.cases  # other cases
    run = json.loads((tmp_path / "derived" / "run.json").read_text())
    assert run["trained_in"] == str(tmp_path / "test") and run["losses"] == source.losses
    assert set(run["machine"]) == {"cpu", "torch", "torch_cpu_capability", "torch_threads"}  # the training's
    assert not any((tmp_path / "derived").glob("epoch_*.pt"))
    # a run of another training, or one not finished, is refused naming it and what differs
    with pytest.raises(RunDirError, match=r"test: trained with another configuration \(seed = 3 there, 4 here\)"):
        train(_small(demo_bag, tmp_path / "other", eval_phase="val", seed=4, evaluate_from=tmp_path / "test"))
    (tmp_path / "test" / "run.json").unlink()
    with pytest.raises(RunDirError, match="not a finished train-bc run"):
        train(_small(demo_bag, tmp_path / "late", eval_phase="val", evaluate_from=tmp_path / "test"))


def test_reproduce_refuses_legacy_overrides_with_a_preset(tmp_path, capsys):
    missing = tmp_path / "no_bag"
    assert main(["reproduce", "bc-table", "--preset", "official", "--encoder", "sarl", "--data", str(missing)]) == 2
    assert "--encoder does not go with the presets" in capsys.readouterr().err
    for preset in ("official", "ours"):  # official: not shippable; report-only: no checkpoints to ship
        assert main(["reproduce", "bc-table", "--preset", preset, "--ship", "--data", str(missing),
                     "--report-only", "--results", str(tmp_path)]) == 2
        assert "--ship goes with bc-table, without --preset or with --preset ours" in capsys.readouterr().err
    assert main(["reproduce", "bc-table", "--preset", "ours", "--ship", "--reuse-results", "--data", str(missing),
                 "--results", str(tmp_path)]) == 2
    assert "--ship needs the first seed's checkpoints" in capsys.readouterr().err
    assert main(["reproduce", "rl-online", "--reuse-results", "--results", str(tmp_path)]) == 2
    assert "--reuse-results goes with the bc-* experiments, not with rl-online" in capsys.readouterr().err
    assert not missing.exists()


def test_reproduce_ours_ships_seed_0_final_checkpoint_with_a_card_that_retrains_it(demo_bag, tmp_path, monkeypatch):
    import snce_nav.policies.bc_policy as bc_policy

    monkeypatch.setattr(bc_policy, "CHECKPOINT_DIR", tmp_path / "checkpoints")
    (tmp_path / "checkpoints").mkdir()
    runs = tmp_path / "runs"
    assert main(["reproduce", "bc-table", "--preset", "ours", "--ship", "--data", str(demo_bag), "--demos", "30",
                 "--epochs", "2", "--seeds", "0", "1", "--eval-episodes", "5", "--runs", str(runs), "--results",
                 str(tmp_path / "results"), "--index", str(tmp_path / "results"), "--methods", "social"]) == 0
    card = json.loads((tmp_path / "checkpoints" / "bc-snce.json").read_text())
    report = json.loads((tmp_path / "results" / "bc-table-ours.json").read_text())
    seed0 = runs / report["rows"][0]["runs"][0]
    assert card["selection"].startswith("final checkpoint (epoch 2) of training seed 0")
    assert (tmp_path / "checkpoints" / "bc-snce.pt").read_bytes() == (seed0 / "epoch_0002.pt").read_bytes()
    assert "--preset ours" in card["command"] and "--preset ours" in card["produced_by"]
    assert set(card["metrics"]["test_500"]) >= {"success_rate", "collision_rate", "reward_mean"}
    # the card's command, with the data and an output filled in, trains the very configuration shipped
    command = card["command"].split()[1:]
    command[command.index("DATA")] = str(demo_bag)
    command[command.index("OUT")] = str(tmp_path / "again")
    assert main([*command[:command.index("--epochs") + 1], "0", *command[command.index("--epochs") + 2:]]) == 2
    command[command.index("--epochs") + 1] = "1"
    assert main(command) == 0
    again = json.loads((tmp_path / "again" / "config.json").read_text())
    shipped = json.loads((seed0 / "config.json").read_text())
    assert {k: v for k, v in again.items() if k != "epochs"} == {k: v for k, v in shipped.items() if k != "epochs"}


def test_a_finished_run_directory_of_another_configuration_is_refused_naming_the_field(tmp_path):
    from snce_nav.learn.bc import CONFIG_FILE
    from snce_nav.studies.results import check_run

    args = _small(tmp_path / "bag", tmp_path / "run")
    (tmp_path / "run").mkdir()
    with pytest.raises(RunDirError, match=f"run: a finished run without {CONFIG_FILE}"):
        check_run(tmp_path / "run", args)
    (tmp_path / "run" / CONFIG_FILE).write_text(json.dumps({**args.config(), "seed": 4}))
    with pytest.raises(RunDirError, match=r"another configuration than its name says \(seed = 4 there, 3 here\)"):
        check_run(tmp_path / "run", args)
    (tmp_path / "run" / CONFIG_FILE).write_text(json.dumps(args.config()))
    check_run(tmp_path / "run", args)  # its own configuration: taken


def test_each_ablation_row_of_social_nce_is_paired_with_vanilla_of_the_same_steps():
    import numpy as np

    from snce_nav.studies.bc_report import with_intervals
    from snce_nav.studies.specs import describe

    specs = ablation_specs(("vanilla", "social"))
    rng = np.random.default_rng(0)

    def run(rate):
        outcome = [["C" if x < rate else "S" for x in rng.random(40)] for _ in range(2)]
        return {"cases": {"outcome": outcome, "reward": [[0.3] * 40] * 2, "seeds": list(range(40))}}

    runs = {s: [run(0.3 if s.method == "vanilla" else 0.1) for _ in range(3)] for s in specs}
    rows = [(s, {}) for s in specs]
    with_intervals(rows, runs, "bc-ablation")
    by = {(s.method, s.steps, s.preset, s.eval_phase): r for s, r in rows}
    # the noise step changes nothing for vanilla: its vanilla is the schedule row, the last vanilla step before
    noise = next(i for i, d in enumerate(DEPARTURES, 1) if d.name == "noise")
    schedule = next(i for i, d in enumerate(DEPARTURES, 1) if d.name == "schedule")
    gap = by["social", noise, "official", "val"]["vs_vanilla_diff"]
    assert gap["vs"] == describe(Spec("vanilla", eval_phase="val", preset="official", steps=schedule))
    assert gap["lo"] <= gap["mean"] <= gap["hi"] < 0  # Social-NCE collides less here by construction
    assert by["social", None, "ours", "test"]["vs_vanilla_diff"]["vs"] == "Vanilla (ours)"
    assert by["social", None, "official", "val"]["vs_vanilla_diff"]["vs"] == "Vanilla (official)"
    assert all("vs_vanilla_diff" not in r for s, r in rows if s.method == "vanilla")
    assert describe(Spec("social", eval_phase="val", preset="official", steps=noise)) == \
        f"Social-NCE (official + {DEPARTURES[0].name} … noise)"


def test_a_retrained_run_that_differs_from_its_kept_result_names_what_differs_in_the_machine():
    from snce_nav.studies.results import same_evaluation

    ev = {"collision_mean": 0.1, "checkpoints": []}
    box = {"cpu": "AMD EPYC", "torch": "2.13.0+cpu", "torch_cpu_capability": "AVX512", "torch_threads": 2}
    assert same_evaluation({"cases": [1], "evaluation": ev, "machine": box},
                           {"cases": [1], "evaluation": ev}).startswith("the same evaluation")
    other = {**ev, "collision_mean": 0.09}
    line = same_evaluation({"cases": [1], "evaluation": ev, "machine": box},
                           {"cases": [1], "evaluation": other, "machine": {**box, "torch_cpu_capability": "AVX2"}})
    assert line.startswith("NOT the evaluation") and "0.1000 against 0.0900" in line
    assert "torch_cpu_capability 'AVX512' here, 'AVX2' then" in line and line.count(" here, ") == 1
    assert "does not record its machine" in same_evaluation({"cases": [1], "evaluation": ev, "machine": box},
                                                           {"cases": [1], "evaluation": other})
