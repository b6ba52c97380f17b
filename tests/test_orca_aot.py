"""The ORCA kernels compiled ahead of time (snce_nav.sim.orca_aot): the same bits as numba's JIT, a cache entry
only for its own key, a start-up without numba, and the JIT when there is no compiled module.

The module is built once per session (about 10 s) into a temporary cache, unless the user's cache already holds
the current key's build (`make venv` runs `snce-nav build-kernels`)."""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from snce_nav.eval.rollout import run_batch
from snce_nav.policies.orca_policy import OrcaPolicy
from snce_nav.sim import kernel_build, orca, orca_aot, step_kernels
from snce_nav.sim.config import SimConfig, phase_seeds


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    """A cache directory holding the current key's compiled kernels."""
    if orca_aot.kernel_path().is_file():
        return orca_aot.cache_dir()
    directory = tmp_path_factory.mktemp("kernel_cache")
    try:
        kernel_build.build(directory)
    except kernel_build.KernelBuildError as exc:  # pragma: no cover - the venv has gcc and numba.pycc
        pytest.fail(f"the ahead-of-time build failed: {exc}")
    return directory


@pytest.fixture(scope="module")
def aot(built):
    module = orca_aot.load(built)
    assert module is not None
    return module


@contextlib.contextmanager
def kernels(kind: str, module=None):
    """This process's orca and step_kernels modules run the JIT's or ``module``'s kernels inside the block."""
    saved = (orca.KERNEL, orca._orca_kernel, orca._crowd_kernel)
    saved_steps = (step_kernels.KERNEL, step_kernels.active_kernels())
    if kind == "jit":
        step_kernels.use_jit()
        assert orca.KERNEL == "jit" and step_kernels.KERNEL == "jit"
    else:
        orca.use_aot(module)
        step_kernels.use_aot(module)
    try:
        yield
    finally:
        orca.KERNEL, orca._orca_kernel, orca._crowd_kernel = saved
        step_kernels.KERNEL = saved_steps[0]
        for name, kernel in saved_steps[1].items():
            setattr(step_kernels, f"_{name}", kernel)


def random_crowds(rng, E, M, spread):
    pos = rng.uniform(-spread, spread, (E, M, 2))
    vel = rng.uniform(-1.5, 1.5, (E, M, 2))
    goal = rng.uniform(-6, 6, (E, M, 2))
    radius = rng.uniform(0.2, 0.6, (E, M))
    valid = rng.random((E, M)) < 0.9
    solve = rng.random((E, M)) < 0.9
    vmax = rng.uniform(0.3, 1.5, (E, M))
    safety = rng.choice([0.0, 0.15, 0.3], (E, M))
    if M > 1:  # some episodes with agents 0 and 1 at the same place with the same velocity: RVO2's NaN
        same = rng.random(E) < 0.1
        pos[same, 1] = pos[same, 0]
        vel[same, 1] = vel[same, 0]
        valid[same, :2] = solve[same, :2] = True
    return pos, vel, goal, radius, valid, solve, vmax, safety


def crowd_args(rng, E, M, spread):
    args = random_crowds(rng, E, M, spread)
    return tuple(np.ascontiguousarray(a) for a in args) + (
        np.float32(rng.choice([4.0, 25.0, 100.0])), int(rng.integers(1, 11)), np.float32(1 / rng.uniform(1, 5)),
        np.float32(4.0))


def test_the_compiled_crowd_kernel_gives_the_jits_bits_on_random_crowds(aot):
    rng = np.random.default_rng(1234)
    cases = [(E, M, spread) for E, M in ((1, 1), (1, 2), (7, 3), (40, 6), (100, 11), (20, 25)) for spread in (1.0, 4.0)]
    outs = {"jit": [], "aot": []}
    inputs = [crowd_args(rng, *case) for case in cases for _ in range(3)]
    for kind in outs:
        with kernels(kind, aot):
            for args in inputs:
                out = np.zeros(args[0].shape)
                orca._crowd_kernel(*args, out)
                outs[kind].append(out)
    for a, b in zip(outs["jit"], outs["aot"]):
        assert a.tobytes() == b.tobytes()  # bit for bit (NaN payloads included, were there any)
    assert sum(np.count_nonzero(a) for a in outs["jit"]) > 1000


def test_the_compiled_single_problem_kernel_gives_the_jits_bits(aot):
    rng = np.random.default_rng(7)
    problems = []
    for P, K in ((1, 1), (5, 2), (50, 6), (200, 12)):
        pos = rng.uniform(-3, 3, (P, K, 2)).astype(np.float32)
        problems.append((pos, rng.uniform(-1, 1, (P, K, 2)).astype(np.float32),
                         rng.uniform(0.2, 0.5, (P, K)).astype(np.float32), rng.random((P, K)) < 0.9,
                         rng.uniform(0.5, 1.5, P).astype(np.float32), rng.uniform(-1, 1, (P, 2)).astype(np.float32),
                         np.float32(100.0), 10, np.float32(0.2), np.float32(4.0)))
    outs = {}
    for kind in ("jit", "aot"):
        with kernels(kind, aot):
            outs[kind] = []
            for args in problems:
                out = np.empty((args[0].shape[0], 2), np.float32)
                orca._orca_kernel(*args, out)
                outs[kind].append(out)
    assert all(a.tobytes() == b.tobytes() for a, b in zip(outs["jit"], outs["aot"]))


@pytest.mark.parametrize("config", [SimConfig(), SimConfig(randomize_attributes=True, human_num=10,
                                                           scenario="square_crossing")], ids=["default", "random"])
def test_50_test_episodes_are_the_same_with_either_kernel(aot, config):
    seeds = phase_seeds("test", 50)
    results = {}
    for kind in ("jit", "aot"):
        with kernels(kind, aot):
            records = run_batch(OrcaPolicy(), config, seeds)
        results[kind] = [(r.seed, r.outcome, r.time, r.ret, r.robot_path.tobytes()) for r in records]
        with kernels(kind, aot):  # the compiled simulator step, one call per step
            records = run_batch(OrcaPolicy(), config, seeds, kernels="step")
        assert [(r.seed, r.outcome, r.time, r.ret, r.robot_path.tobytes()) for r in records] == results[kind]
    assert results["jit"] == results["aot"]
    assert len({r[1] for r in results["jit"]}) >= 1 and len(results["jit"]) == 50


def test_a_cache_entry_of_another_key_is_not_loaded(built, tmp_path, monkeypatch):
    assert orca_aot.load(built) is not None  # control: the current key loads
    changed = tmp_path / "orca.py"
    changed.write_text(orca_aot.SOURCES[0].read_text().replace("RVO_EPSILON", "RVO_EPSILON "))
    current = orca_aot.key()
    monkeypatch.setattr(orca_aot, "SOURCES", (changed,) + tuple(orca_aot.SOURCES[1:]))
    assert orca_aot.key() != current  # a one-character edit of orca.py is another key
    assert orca_aot.kernel_path(built).name != f"orca_{current}.so"
    assert orca_aot.load(built) is None  # the module built from the old source is there, and not loaded


def test_a_broken_file_under_the_current_name_is_not_used(built, tmp_path):
    copy, broken = tmp_path / "copy", tmp_path / "broken"
    copy.mkdir()
    broken.mkdir()
    shutil.copy(orca_aot.kernel_path(built), orca_aot.kernel_path(copy))
    assert orca_aot.load(copy) is not None  # control: a copy of the module loads from another directory
    # (a loaded module's file is mapped: it is replaced by rename, as build() does, never rewritten in place)
    orca_aot.kernel_path(broken).write_bytes(b"not an extension module")
    assert orca_aot.load(broken) is None


EVALUATE_PROBE = """
import io, contextlib, json, sys
from snce_nav.cli.main import main
with contextlib.redirect_stdout(io.StringIO()):
    assert main(['evaluate', '--policy', 'orca', '--episodes', '5', '--no-progress', '--json', sys.argv[1]]) == 0
from snce_nav.sim import orca
print(json.dumps({"kernel": orca.KERNEL,
                  "heavy": sorted({m.split('.')[0] for m in sys.modules} & {"numba", "llvmlite", "scipy", "torch"})}))
"""


def evaluate_in_a_process(cache: Path, out: Path) -> dict:
    env = dict(os.environ, SNCE_NAV_KERNEL_CACHE=str(cache))
    proc = subprocess.run([sys.executable, "-c", EVALUATE_PROBE, str(out)], capture_output=True, text=True,
                          env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_evaluate_on_the_compiled_kernels_imports_neither_numba_nor_torch_and_the_jit_gives_the_same(built, tmp_path):
    fast = evaluate_in_a_process(built, tmp_path / "aot.json")
    assert fast == {"kernel": "aot", "heavy": []}
    empty = tmp_path / "empty_cache"
    empty.mkdir()
    slow = evaluate_in_a_process(empty, tmp_path / "jit.json")  # nothing built there: numba's JIT
    assert slow["kernel"] == "jit" and "numba" in slow["heavy"] and "torch" not in slow["heavy"]
    assert list(empty.iterdir()) == []  # evaluate never builds
    episodes = [json.loads((tmp_path / f"{k}.json").read_text())["per_episode"] for k in ("aot", "jit")]
    assert episodes[0] == episodes[1] and len(episodes[0]) == 5


def test_without_a_compiler_the_build_fails_in_one_line_and_leaves_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    with pytest.raises(kernel_build.KernelBuildError) as info:
        kernel_build.build(tmp_path)
    assert "\n" not in str(info.value) and str(info.value)
    assert list(tmp_path.iterdir()) == []  # no partial module, no temporary directory
    assert kernel_build.build_kernels(tmp_path, optional=True) == 0
    assert kernel_build.build_kernels(tmp_path) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("numba's JIT is used" in line for line in err)


def test_making_the_orca_policy_on_the_compiled_kernels_imports_no_numba(built):
    code = ("import sys; from snce_nav.policies.registry import make_policy; make_policy('orca'); "
            "from snce_nav.sim import CrowdSim, orca; print(orca.KERNEL, 'numba' in sys.modules)")
    env = dict(os.environ, SNCE_NAV_KERNEL_CACHE=str(built))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split() == ["aot", "False"]


def test_importing_the_sim_config_imports_no_kernels():
    code = "import sys, snce_nav.sim.config; print(sorted(m for m in ('snce_nav.sim.orca', 'numba') if m in sys.modules))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "[]"


def test_the_key_follows_the_library_versions(monkeypatch):
    import numba

    assert numba.__version__.encode() in orca_aot._package_version_text("numba")
    current = orca_aot.key()
    real = orca_aot._package_version_text
    monkeypatch.setattr(orca_aot, "_package_version_text", lambda name: real(name).replace(b"0", b"9"))
    assert orca_aot.key() != current
