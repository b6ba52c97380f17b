"""``snce-nav ship``: one rule (validation collisions, then reward) over every committed candidate of a kind,
the chosen weights shipped with a card whose test figures are what ``evaluate`` gives, and a chosen
checkpoint that is not on the machine named with the command that makes it."""
import json
import shutil
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

from snce_nav.learn.bc import train
from snce_nav.learn.bc_config import BCArgs
from snce_nav.studies.ship import ShipError, evaluate_policy, ranking, ship, shipped_table


def _tiny_checkpoint(orca_demos, tmp_path_factory, epochs: int, seed: int):
    """The last checkpoint of a train-bc run of ``epochs`` epochs on 20 ORCA demonstrations."""
    out = tmp_path_factory.mktemp("bc") / "run"
    result = train(BCArgs(data=orca_demos(30), method="social", demos=20, epochs=epochs, checkpoint_every=epochs,
                          seed=seed, out=out, eval_last=0, progress=False))
    return result.checkpoints[-1]


@pytest.fixture(scope="module")
def checkpoint(orca_demos, tmp_path_factory):
    return _tiny_checkpoint(orca_demos, tmp_path_factory, epochs=1, seed=1)


def _bc_result(out, method, figures):
    return {"args": {"method": method, "out": str(out), "data": "data/demos/x"}, "command": f"snce-nav train-bc {out}",
            "sim_config": None, "evaluation": {"phase": "val", "episodes": 500, "checkpoints": [
                {"checkpoint": f"epoch_{i:04d}.pt", "collision": c, "reward": r, "success": 1 - c}
                for i, (c, r) in enumerate(figures, 1)]}}


def _dagger_result(out, method, figures):
    return {"args": {"method": method, "out": str(out), "data": "data/demos/x", "demos": 20},
            "command": f"snce-nav train-dagger --out {out}", "sim_config": None,
            "stages": [{"stage": i, "checkpoint": f"stage_{i:02d}.pt", "episodes": 20 + 6 * i, "samples": 100 * (i + 1),
                        "val": {"episodes": 500, "collision": c, "reward": r, "success": 1 - c}}
                       for i, (c, r) in enumerate(figures)]}


@pytest.fixture(scope="module")
def second_checkpoint(orca_demos, tmp_path_factory):
    return _tiny_checkpoint(orca_demos, tmp_path_factory, epochs=2, seed=5)


@pytest.fixture(scope="module")
def real_val(checkpoint):
    """The tiny checkpoint's own figures on the 500 validation cases (what a committed result records)."""
    s = evaluate_policy("bc-snce", "val", 500, checkpoint)
    return s["collision_rate"], s["reward_mean"], s["success_rate"]


def _write_results(tmp_path, best):
    """A results tree: a train-bc run, a train-dagger run whose stage 1 is ``best`` (collision, reward), and
    results that are no candidates of bc-snce."""
    root = tmp_path / "results"
    (root / "runs").mkdir(parents=True)
    c = best[0]
    (root / "runs" / "bc.json").write_text(json.dumps(_bc_result(tmp_path / "bc", "social",
                                                                 [(c + 0.02, 0.32), (c + 0.01, 0.30), (c + 0.01, 0.31)])))
    (root / "runs" / "dagger.json").write_text(json.dumps(_dagger_result(tmp_path / "dagger", "social",
                                                                         [(c + 0.04, 0.3), best])))
    # another method's and a test-phase result are no candidates of bc-snce
    (root / "runs" / "vanilla.json").write_text(json.dumps(_bc_result(tmp_path / "v", "vanilla", [(0.0, 0.4)])))
    test = _bc_result(tmp_path / "t", "social", [(0.0, 0.4)])
    test["evaluation"]["phase"] = "test"
    (root / "runs" / "test.json").write_text(json.dumps(test))
    return root


@pytest.fixture
def results(tmp_path):
    return _write_results(tmp_path, (0.008, 0.29))


def test_the_rule_ranks_every_candidate_by_collisions_then_reward(results, tmp_path):
    ranked = ranking("bc-snce", results, dest=tmp_path / "shipped")
    c = 0.008
    assert [(c.trainer, c.collision, c.reward) for c in ranked] == [
        ("train-dagger", c, 0.29), ("train-bc", c + 0.01, 0.31), ("train-bc", c + 0.01, 0.30),
        ("train-bc", c + 0.02, 0.32), ("train-dagger", c + 0.04, 0.3)]
    assert ranked[0].checkpoint.endswith("stage_01.pt")


def test_weights_that_are_not_here_are_named_with_the_command_that_makes_them(results, tmp_path):
    with pytest.raises(ShipError, match=r"stage_01\.pt .*make them with `snce-nav train-dagger --out"):
        ship("bc-snce", results, "test", dest=tmp_path / "shipped", test_episodes=10)
    proc = subprocess.run([sys.executable, "-m", "snce_nav.cli.main", "ship", "bc-snce", "--results", str(results),
                           "--checkpoints", str(tmp_path / "shipped")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "stage_01.pt" in proc.stderr
    assert not (tmp_path / "shipped").exists()  # nothing shipped


def test_the_chosen_weights_ship_with_a_card_that_evaluate_reproduces(tmp_path, checkpoint, real_val):
    results = _write_results(tmp_path, real_val[:2])
    # the dagger result records the tiny checkpoint's real validation figures for its stage 1
    data = json.loads((results / "runs" / "dagger.json").read_text())
    data["stages"][1]["val"]["success"] = real_val[2]
    (results / "runs" / "dagger.json").write_text(json.dumps(data))
    (tmp_path / "dagger").mkdir()
    shutil.copyfile(checkpoint, tmp_path / "dagger" / "stage_01.pt")
    dest = tmp_path / "shipped"
    card = json.loads(ship("bc-snce", results, "snce-nav ship bc-snce", dest=dest, test_episodes=10).read_text())
    assert (dest / "bc-snce.pt").read_bytes() == checkpoint.read_bytes()
    assert card["command"] == f"snce-nav train-dagger --out {tmp_path / 'dagger'}"
    assert card["shipping"]["candidates"] == 5 and card["shipping"]["chosen"]["collision"] == real_val[0]
    assert card["shipping"]["by_trainer"] == {"train-bc": 3, "train-dagger": 2}
    again = evaluate_policy("bc-snce", "test", 10, dest / "bc-snce.pt")
    assert card["metrics"]["test_10"]["collision_rate"] == again["collision_rate"]
    assert card["metrics"]["test_10"]["reward_mean"] == again["reward_mean"]
    table = shipped_table(dest)
    assert "| `bc-snce` | `snce-nav train-dagger" in table and "5 candidates: train-dagger" in table
    # shipped once, the checkpoint is a candidate itself the next time (scored on the validation cases)
    ranked = ranking("bc-snce", results, dest=dest)
    assert len(ranked) == 6 and any(c.trainer == "shipped" for c in ranked)


def test_weights_that_do_not_score_as_their_result_records_are_passed_over(tmp_path, checkpoint, real_val):
    # stage 1 records better figures than these weights give: passed over for the train-bc checkpoint behind it
    results = _write_results(tmp_path, (real_val[0] - 0.001, real_val[1]))
    (tmp_path / "dagger").mkdir()
    shutil.copyfile(checkpoint, tmp_path / "dagger" / "stage_01.pt")
    with pytest.raises(ShipError, match="no candidate's weights are on this machine"):
        ship("bc-snce", results, "test", dest=tmp_path / "shipped", test_episodes=10)
    assert not (tmp_path / "shipped").exists()
    bc = json.loads((results / "runs" / "bc.json").read_text())  # the second best: the train-bc run's epoch 2
    bc["evaluation"]["checkpoints"][1].update(collision=real_val[0], reward=real_val[1], success=real_val[2])
    (results / "runs" / "bc.json").write_text(json.dumps(bc))
    (tmp_path / "bc").mkdir()
    shutil.copyfile(checkpoint, tmp_path / "bc" / "epoch_0002.pt")
    card = json.loads(ship("bc-snce", results, "test", dest=tmp_path / "shipped", test_episodes=10).read_text())
    assert card["shipping"]["chosen"]["checkpoint"].endswith("epoch_0002.pt")
    assert card["shipping"]["passed_over"] == 1
    assert "not the candidate's" in card["shipping"]["passed_over_best"][0]["why"]


def test_the_best_candidates_are_confirmed_on_the_rest_of_the_validation_cases(tmp_path, checkpoint,
                                                                               second_checkpoint):
    figures = {}
    for ckpt in (checkpoint, second_checkpoint):
        first = evaluate_policy("bc-snce", "val", 500, ckpt)
        rest = evaluate_policy("bc-snce", "val", 500, ckpt, first=500)
        figures[ckpt] = (first, (first["collision_rate"] + rest["collision_rate"]) / 2,
                         (first["reward_mean"] + rest["reward_mean"]) / 2)
    # both recorded as stages of one DAgger run, their own first-500 figures
    results = tmp_path / "results"
    (results / "runs").mkdir(parents=True)
    run = _dagger_result(tmp_path / "dagger", "social", [(figures[c][0]["collision_rate"], figures[c][0]["reward_mean"])
                                                          for c in (checkpoint, second_checkpoint)])
    for stage, c in zip(run["stages"], (checkpoint, second_checkpoint)):
        stage["val"]["success"] = figures[c][0]["success_rate"]
    (results / "runs" / "dagger.json").write_text(json.dumps(run))
    (tmp_path / "dagger").mkdir()
    shutil.copyfile(checkpoint, tmp_path / "dagger" / "stage_00.pt")
    shutil.copyfile(second_checkpoint, tmp_path / "dagger" / "stage_01.pt")
    card = json.loads(ship("bc-snce", results, "test", dest=tmp_path / "shipped", test_episodes=10).read_text())
    expected = min((checkpoint, second_checkpoint), key=lambda c: (figures[c][1], -figures[c][2]))
    assert (tmp_path / "shipped" / "bc-snce.pt").read_bytes() == expected.read_bytes()
    conf = card["shipping"]["confirmation"]
    assert len(conf) == 2 and all(c["confirm_cases"] == [500, 999] for c in conf)
    assert sorted(round(c["all_collision"], 9) for c in conf) == sorted(round(figures[c][1], 9)
                                                                        for c in (checkpoint, second_checkpoint))
    # a confirmed candidate passed over is named with the reason the figures give: more collisions, or a tie on
    # them and a lower reward
    won = next(c for c in conf if c["checkpoint"] == card["shipping"]["chosen"]["checkpoint"])
    for d in card["shipping"]["passed_over_best"]:
        mine = next(c for c in conf if c["checkpoint"] == d["checkpoint"])
        more = mine["all_collision"] > won["all_collision"]
        assert d["why"].startswith("more collisions" if more else "as few collisions"), (d["why"], mine, won)


def test_a_candidate_passed_over_at_confirmation_is_named_with_the_reason_its_figures_give(tmp_path, monkeypatch):
    """The reason is the rule's: more collisions over the 1,000 validation cases, or as few and a lower reward. The
    validation figures are given (the rule, not the evaluation, is under test here)."""
    from snce_nav.studies import ship as ship_module
    from snce_nav.studies.ship import Candidate, choose

    # confirmation figures per file: a ties b on collisions with a lower reward; c has more collisions
    rest = {"a.pt": (0.0, 0.340), "b.pt": (0.0, 0.350), "c.pt": (0.002, 0.360)}
    ranked = []
    for i, name in enumerate(("c.pt", "a.pt", "b.pt")):  # the first 100 cases rank c, then a, then b
        (tmp_path / name).write_bytes(bytes([i]))
        ranked.append(Candidate("shipped", str(tmp_path / name), "shipped", 0.0, 0.36 - 0.01 * i, 1.0, 100, "make"))

    def figures(name, phase, episodes, checkpoint, first=0):
        collision, reward = rest[Path(checkpoint).name]
        return {"collision_rate": collision, "reward_mean": reward, "success_rate": 1.0 - collision}

    monkeypatch.setattr(ship_module, "evaluate_policy", figures)
    best, passed, _ = choose("rainbow-snce", ranked, confirm=3)
    assert Path(best.checkpoint).name == "b.pt"
    why = {Path(d["checkpoint"]).name: d["why"] for d in passed}
    assert why["c.pt"].startswith("more collisions") and why["a.pt"].startswith("as few collisions, a lower reward")
    # the runners-up list other weights only: the shipped file holding b's weights is not b's runner-up
    shutil.copyfile(best.checkpoint, tmp_path / "shipped.pt")
    again = Candidate("shipped", str(tmp_path / "shipped.pt"), "shipped", 0.0, 0.3, 1.0, 100, "make")
    assert ship_module.runners_up([*ranked, again], ranked[0]) == [asdict(c) for c in (ranked[1], ranked[2], again)]
    assert ship_module.runners_up([*ranked, again], best) == []
