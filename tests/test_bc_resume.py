"""train-bc goes on after a kill from its last resume point, to the same weights as a run never stopped."""
import pytest
import torch

from snce_nav.learn import bc
from snce_nav.learn.bc import RESUME_FILE, RunDirError, train
from snce_nav.learn.bc_config import BCArgs
from snce_nav.learn.presets import resolve

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def demo_bag(orca_demos):
    return orca_demos(30)


def _args(demo_bag, out, preset="official", **over):
    # 5 epochs, a checkpoint (and resume point) every 2: a kill in epoch 4 resumes after epoch 2
    return resolve(preset, dict(data=demo_bag, method="social", demos=30, epochs=5, checkpoint_every=2, seed=7,
                                out=out, eval_last=0, progress=False, **over))


def _train_killed_in_epoch(monkeypatch, args, epoch):
    """Train ``args`` with run_epoch raising at its ``epoch``-th call, as a kill during that epoch would stop
    the run; the run directory keeps what the run wrote until then."""
    calls = {"n": 0}
    real = bc.run_epoch

    def run_epoch(*a, **k):
        calls["n"] += 1
        if calls["n"] == epoch:
            raise KeyboardInterrupt
        return real(*a, **k)

    with monkeypatch.context() as m:
        m.setattr(bc, "run_epoch", run_epoch)
        with pytest.raises(KeyboardInterrupt):
            train(args)


def _weights(path):
    return torch.load(path, weights_only=True)


@pytest.mark.parametrize("preset,over", [("official", {}), ("ours", {"lr_schedule": "cosine"})])
def test_a_killed_run_resumes_to_the_weights_of_a_run_never_stopped(demo_bag, tmp_path, monkeypatch, preset, over):
    # the official preset has the plateau schedule, the official event encoder and the uniform noise;
    # ours with the cosine schedule: the resume point carries each schedule's state and the generator
    whole = train(_args(demo_bag, tmp_path / "whole", preset, **over))
    _train_killed_in_epoch(monkeypatch, _args(demo_bag, tmp_path / "killed", preset, **over), 4)
    assert (tmp_path / "killed" / RESUME_FILE).is_file()
    assert not (tmp_path / "killed" / "run.json").exists()
    resumed = train(_args(demo_bag, tmp_path / "killed", preset, **over))
    assert [p.name for p in resumed.checkpoints] == [p.name for p in whole.checkpoints]
    for a, b in zip(whole.checkpoints, resumed.checkpoints):
        wa, wb = _weights(a), _weights(b)
        assert all(torch.equal(wa[k], wb[k]) for k in wa), a.name
    assert resumed.losses == whole.losses
    assert len(resumed.epoch_seconds) == 5
    assert not (tmp_path / "killed" / RESUME_FILE).exists()  # a finished run keeps only its run.json


def test_a_damaged_resume_point_is_refused_naming_it_and_no_resume_starts_over(demo_bag, tmp_path, monkeypatch):
    out = tmp_path / "run"
    _train_killed_in_epoch(monkeypatch, _args(demo_bag, out), 4)
    point = out / RESUME_FILE
    point.write_bytes(point.read_bytes()[:100])  # truncated
    with pytest.raises(RunDirError, match=f"{point}: not a readable resume point"):
        train(_args(demo_bag, out))
    result = train(_args(demo_bag, out, resume=False))
    assert len(result.epoch_seconds) == 5 and not point.exists()


def test_a_resume_point_whose_checkpoints_are_gone_is_refused(demo_bag, tmp_path, monkeypatch):
    out = tmp_path / "run"
    _train_killed_in_epoch(monkeypatch, _args(demo_bag, out), 4)
    (out / "epoch_0002.pt").unlink()
    with pytest.raises(RunDirError, match="epoch_0002.pt is gone"):
        train(_args(demo_bag, out))


def test_output_fields_do_not_change_a_runs_configuration(tmp_path):
    a = BCArgs(out=tmp_path / "a", resume=True, progress=True)
    b = BCArgs(out=tmp_path / "b", resume=False, progress=False)
    assert a.config() == b.config() and a.config_hash() == b.config_hash()
