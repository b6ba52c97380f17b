"""snce-nav reproduce covariate-shift: distances to the nearest human, their histogram, the files."""
import json

import numpy as np
import pytest

from snce_nav.cli.main import main
from snce_nav.studies.covariate_shift import _run_distances, covariate_shift, histogram, nearest_human_distances
from snce_nav.sim.episode import EpisodeRecord, Outcome


def _record(robot, humans):
    robot, humans = np.asarray(robot, float), np.asarray(humans, float)
    return EpisodeRecord(seed=0, outcome=Outcome.SUCCESS, time=0.5, ret=1.0, robot_path=robot, human_paths=humans,
                         human_goals=np.zeros((humans.shape[1], 2)), robot_goal=np.zeros(2), robot_radius=0.3,
                         human_radius=np.full(humans.shape[1], 0.3), dt=0.25, v_pref=1.0)


def test_the_nearest_human_distance_counts_every_state_and_the_closest_human():
    # two steps (three states), two humans: the nearer one counts at each state
    rec = _record([[0, 0], [1, 0], [2, 0]], [[[3, 0], [0, 4]], [[3, 0], [1, 0.5]], [[2, 1.5], [9, 9]]])
    assert nearest_human_distances([rec]).tolist() == [3.0, 0.5, 1.5]
    h = histogram(np.array([0.02, 0.07, 0.07, 7.0]))
    assert h["counts"][0] == 1 and h["counts"][1] == 2 and h["counts"][-1] == 1  # beyond the range: last bin
    assert sum(h["counts"]) == 4 and len(h["edges"]) == len(h["counts"]) + 1


def test_covariate_shift_runs_the_policies_and_redraws_from_its_json(tmp_path, capsys):
    path = covariate_shift(tmp_path, policies=("orca", "bc-vanilla"), cases=5)
    data = json.loads(path.read_text())
    assert set(data["policies"]) == {"orca", "bc-vanilla"} and data["cases"] == 5
    orca = data["policies"]["orca"]
    assert orca["episodes"] == 5 and sum(orca["histogram"]["counts"]) == orca["states"] > 5
    assert 0.0 <= orca["share_below_0.6_m"] <= orca["share_below_0.8_m"] <= orca["share_below_1_m"] <= 1.0
    # per case: what the intervals resample, adding up to the totals
    assert len(orca["per_case"]["states"]) == 5 and sum(orca["per_case"]["states"]) == orca["states"]
    assert sum(orca["per_case"]["share_below_1_m"]) == round(orca["share_below_1_m"] * orca["states"])
    for key in ("collision_rate", "share_below_0.6_m", "share_below_1_m"):
        ci = orca[f"{key}_ci"]
        assert ci["lo"] <= ci["mean"] <= ci["hi"] and ci["mean"] == pytest.approx(orca[key])
    assert data["differences"] == []  # no Social-NCE policy to pair
    png = tmp_path / "covariate-shift.png"
    png.unlink()
    assert main(["reproduce", "covariate-shift", "--report-only", "--results", str(tmp_path / "none"),
                 "--index", str(tmp_path / "none")]) == 2
    assert "no covariate-shift result" in capsys.readouterr().err
    covariate_shift(tmp_path, report_only=True)
    assert png.stat().st_size > 1000 and json.loads(path.read_text()) == data


def test_covariate_shift_pools_the_final_checkpoints_of_the_ours_tables_seeds(tmp_path):
    import shutil

    from snce_nav.policies.bc_policy import CHECKPOINT_DIR

    runs, results = tmp_path / "runs", tmp_path / "results"
    for name, shipped in (("v0", "bc-vanilla"), ("v1", "bc-snce")):  # two "seeds", the final checkpoint last
        (runs / name).mkdir(parents=True)
        shutil.copyfile(CHECKPOINT_DIR / f"{shipped}.pt", runs / name / "epoch_0002.pt")
        shutil.copyfile(CHECKPOINT_DIR / "bc-random.pt", runs / name / "epoch_0001.pt")
        (runs / name / "run.json").write_text(json.dumps({"checkpoints": ["epoch_0001.pt", "epoch_0002.pt"]}))
    results.mkdir()
    (results / "bc-table-ours.json").write_text(json.dumps({"rows": [
        {"spec": {"method": "vanilla"}, "runs": ["v0", "v1"]}, {"spec": {"method": "random"}, "runs": ["nope"]}]}))
    data = json.loads(covariate_shift(results, policies=("bc-vanilla", "bc-snce"), cases=4, runs=runs).read_text())
    pooled = data["seeds_pooled"]["Vanilla (ours, 2 seeds, final checkpoints)"]
    assert list(data["seeds_pooled"]) == ["Vanilla (ours, 2 seeds, final checkpoints)"]  # random rows are not pooled
    assert pooled["episodes"] == 8 and pooled["runs"] == ["v0", "v1"]
    # the seeds' final checkpoints are the shipped ones here, so each seed is that policy's summary
    for seed, shipped in zip(pooled["per_seed"], ("bc-vanilla", "bc-snce")):
        assert seed["states"] == data["policies"][shipped]["states"]
        assert seed["share_below_0.8_m"] == data["policies"][shipped]["share_below_0.8_m"]
    assert pooled["states"] == sum(s["states"] for s in pooled["per_seed"])
    assert pooled["method"] == "vanilla"
    ci = pooled["share_below_1_m_ci"]
    assert ci["lo"] <= ci["mean"] <= ci["hi"] and ci["mean"] == pytest.approx(pooled["share_below_1_m"])
    # the shipped pair is compared case for case; the pooled pair needs both methods
    (diff,) = data["differences"]
    assert (diff["a"], diff["b"]) == ("bc-snce", "bc-vanilla")
    expected = data["policies"]["bc-snce"]["share_below_1_m"] - data["policies"]["bc-vanilla"]["share_below_1_m"]
    assert diff["share_below_1_m"]["mean"] == pytest.approx(expected)
    # each run's distances are kept with the results: without its directory the pooled figure is the same
    kept = results / "covariate-shift-runs"
    assert sorted(p.name for p in kept.iterdir()) == ["v0.npz", "v1.npz"]
    shutil.rmtree(runs / "v1")
    again = json.loads(covariate_shift(results, policies=("bc-vanilla", "bc-snce"), cases=4, runs=runs).read_text())
    assert again["seeds_pooled"] == data["seeds_pooled"]
    # one run neither there nor kept: it is named, and the distances of the others are kept on the way
    # (here for other cases than before, so computed again from the directory)
    (kept / "v1.npz").unlink()
    with pytest.raises(FileNotFoundError, match="v1: no finished run of bc-table-ours.json"):
        covariate_shift(results, policies=("bc-vanilla",), cases=2, runs=runs)
    with np.load(kept / "v0.npz") as z:
        assert int(z["cases"]) == 2 and len(z["states"]) == 2
    assert len(_run_distances(runs / "v0", kept, 2)[0]) == 2
