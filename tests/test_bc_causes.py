"""snce-nav reproduce bc-second-expert and bc-paper-data: the chain expert -> demonstrations -> trainings ->
evaluation end to end on toy sizes, the run names, the second expert's demonstrations coming from its own
checkpoint, the standard bag's rows being the committed official runs, and --report-only byte for byte."""
import json
import shutil
from pathlib import Path

import pytest

from snce_nav.cli.main import main
from snce_nav.learn.bc_config import BCArgs
from snce_nav.studies.args import ReproduceArgs
from snce_nav.studies.bc_causes import conditions, expert_bag, expert_dir
from snce_nav.studies.specs import train_command

ROOT = Path(__file__).resolve().parent.parent
TOY = ["--demos", "12", "--epochs", "2", "--eval-episodes", "4", "--jobs", "2"]
EXPERT = ["--expert-quick", "--expert-episodes", "12"]


def test_run_names_encode_the_configuration_and_the_standard_rows_are_the_committed_runs():
    default = ReproduceArgs(seeds=[0, 1, 2])
    standard, second = conditions("bc-second-expert", default)
    _, paper = conditions("bc-paper-data", default)
    name = lambda c, spec, s=0: spec.run_name(c.data, 200, s)  # noqa: E731
    assert all("_official_sarl-s1_e200_val_s0_" in name(second, s) for s in second.specs)
    assert all("_official_d5000_ho0_sf1_e200_val_s0_" in name(paper, s) for s in paper.specs)
    assert second.data == Path("data/demos/sarl-s1_train_10000_n0.2")
    cmd = train_command(paper.specs[1], paper.data, 200, 0, Path("out"))
    assert cmd[cmd.index("--demos") + 1] == "5000" and cmd[cmd.index("--holdout-fraction") + 1] == "0.0"
    assert cmd[cmd.index("--sample-fraction") + 1] == "1.0" and cmd[cmd.index("--preset") + 1] == "official"
    # another seed of the expert, another bag: other names and hashes
    other = conditions("bc-second-expert", ReproduceArgs(expert_seed=2))[1]
    assert name(other, other.specs[1]) != name(second, second.specs[1]) and "sarl-s2" in name(other, other.specs[1])
    # the standard bag's rows: the committed official val runs of bc-ablation, of this very configuration
    for spec in standard.specs:
        for s in (0, 1, 2):
            saved = ROOT / "docs" / "results" / "runs" / f"{name(standard, spec, s)}.json"
            args = json.loads(saved.read_text())["args"]
            mine = spec.bc_args(standard.data, 200, s, Path("."), 500).config()
            assert BCArgs(**{k: v for k, v in args.items() if k in BCArgs.__dataclass_fields__}).config() == mine


@pytest.fixture(scope="module")
def study(orca_demos, tmp_path_factory):
    """Both experiments on toy sizes into one tmp --runs/--results (the standard rows shared), then the run
    directories removed so that --report-only can only read the results."""
    root = tmp_path_factory.mktemp("causes")
    bag = root / "demos" / "standard"
    shutil.copytree(orca_demos(30), bag)  # the standard bag stands in for the SARL one; the expert's goes beside
    common = ["--data", str(bag), "--runs", str(root / "runs"), "--results", str(root / "results"),
              "--index", str(root / "results"), *TOY]
    assert main(["reproduce", "bc-second-expert", "--seeds", "0", *EXPERT, *common]) == 0
    assert main(["reproduce", "bc-paper-data", "--seeds", "0", "1", "--methods", "social", "--test", *common]) == 0
    reports = {e: ((root / "results" / f"{e}.md").read_bytes(), (root / "results" / f"{e}.json").read_bytes())
               for e in ("bc-second-expert", "bc-paper-data")}
    args = ReproduceArgs(data=str(bag), runs=str(root / "runs"), expert_quick=True, expert_episodes=12)
    checkpoint, second_bag = expert_dir(args) / "sarl.pt", expert_bag(args)
    kept = root / "kept"
    shutil.copytree(second_bag, kept / "bag")
    shutil.copyfile(checkpoint, kept / "sarl.pt")
    shutil.rmtree(root / "runs")
    return {"root": root, "common": common, "reports": reports, "bag": kept / "bag", "checkpoint": kept / "sarl.pt",
            "second_bag": second_bag}


def test_both_experiments_run_end_to_end_and_report_only_draws_them_again_byte_for_byte(study, capsys):
    results = study["root"] / "results"
    second = json.loads(study["reports"]["bc-second-expert"][1])
    assert [(r["condition"], r["spec"]["method"], r["spec"]["eval_phase"]) for r in second["rows"]] == [
        ("standard", "vanilla", "val"), ("standard", "social", "val"),
        ("second-expert", "vanilla", "val"), ("second-expert", "social", "val")]
    assert all("_official_d12_sarl-s1-quick_e2_val_s0_" in n for r in second["rows"][2:] for n in r["runs"])
    assert [m["method"] for m in second["moves"]] == ["vanilla", "social"] and second["conclusion"]
    assert second["moves"][1]["verdict"] == "one seed: no seed spread to compare with"
    paper = json.loads(study["reports"]["bc-paper-data"][1])
    phases = [(r["condition"], r["spec"]["eval_phase"]) for r in paper["rows"]]
    assert phases == [("standard", "val"), ("standard", "test"), ("paper-data", "val"), ("paper-data", "test")]
    rows = {(r["condition"], r["spec"]["eval_phase"]): r for r in paper["rows"]}
    assert rows["paper-data", "val"]["config"]["holdout_fraction"] == 0.0
    assert rows["paper-data", "val"]["config"]["sample_fraction"] == 1.0
    assert rows["standard", "val"]["config"]["holdout_fraction"] == 0.3
    assert rows["paper-data", "val"]["samples"] > rows["standard", "val"]["samples"]  # the whole of 12, not 35 %
    assert all("_official_d12_ho0_sf1_e2_" in n for n in rows["paper-data", "test"]["runs"])
    assert paper["moves"][0]["seed_spread"] is not None  # two seeds
    # the standard Social-NCE rows of seed 0 are one run, shared by the two experiments
    assert second["rows"][1]["runs"][0] == rows["standard", "val"]["runs"][0]
    for test, val in zip(rows["paper-data", "test"]["runs"], rows["paper-data", "val"]["runs"]):
        # a test row evaluates its val row's checkpoints
        assert json.loads((results / "runs" / f"{test}.json").read_text())["trained_in"].endswith(val)
    md = study["reports"]["bc-second-expert"][0].decode()
    assert "## The second expert" in md and "Conclusion (validation, Social-NCE)" in md
    assert "3.40" in study["reports"]["bc-paper-data"][0].decode()  # the paper's figure beside the test rows
    assert "bc-second-expert" in (results / "README.md").read_text()
    capsys.readouterr()
    assert main(["reproduce", "bc-second-expert", "--seeds", "0", *EXPERT, *study["common"], "--report-only"]) == 0
    assert main(["reproduce", "bc-paper-data", "--seeds", "0", "1", "--methods", "social", "--test",
                 *study["common"], "--report-only"]) == 0
    for experiment, (md_bytes, json_bytes) in study["reports"].items():
        assert (results / f"{experiment}.md").read_bytes() == md_bytes
        assert (results / f"{experiment}.json").read_bytes() == json_bytes


def test_the_second_experts_demonstrations_come_from_its_own_checkpoint(study):
    from snce_nav.jobs.collect import collect
    from snce_nav.learn.demos import load_demonstrations
    from snce_nav.sim.config import SimConfig

    second = json.loads(study["reports"]["bc-second-expert"][1])
    meta = json.loads((study["bag"] / "snce_nav_meta.json").read_text())
    assert meta["policy"] == "sarl" and meta["checkpoint"] == second["expert"]["bag_checkpoint"]
    assert meta["checkpoint"].endswith("sarl-s1-quick/sarl.pt") and meta["noise"] == 0.2
    assert all(r["config"]["data"] == str(study["second_bag"]) for r in second["rows"][2:])
    # the first label of the bag (the clean action on the first case's first state) is the second expert's
    first = load_demonstrations(study["bag"], 1).label[0]
    again, shipped = (study["root"] / "again", study["root"] / "shipped")
    for out, checkpoint in ((again, study["checkpoint"]), (shipped, None)):
        collect(policy_name="sarl", config=SimConfig(), episodes=1, out_dir=out, noise=0.2, checkpoint=checkpoint,
                progress=False)
    assert load_demonstrations(again, 1).label[0].tolist() == first.tolist()
    assert load_demonstrations(shipped, 1).label[0].tolist() != first.tolist()


def test_a_mistake_is_one_line(study, capsys):
    common = study["common"]
    for argv, words in [
        (["reproduce", "bc-second-expert", "--expert-seed", "0", *common], "shipped expert's seed"),
        (["reproduce", "bc-table", "--test", *common], "--test goes with"),
        (["reproduce", "bc-paper-data", "--expert-seed", "3", *common], "--expert-seed goes with bc-second-expert"),
        (["reproduce", "bc-paper-data", "--preset", "official", *common], "--preset does not go"),
        (["reproduce", "bc-paper-data", "--methods", "random", *common], "--methods takes vanilla and social"),
        (["reproduce", "bc-paper-data", "--seeds", "7", "--report-only", *common], "no result of this run"),
    ]:
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert words in err and len(err.splitlines()) == 1, err
