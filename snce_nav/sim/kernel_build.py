"""The ahead-of-time build of the ORCA kernels (``snce-nav build-kernels``): numba.pycc compiles orca.py's kernels
into the user's kernel cache, where orca_aot finds them. Only the command line and the build's own child process
import this module; orca.py imports orca_aot (the loader) alone."""
from __future__ import annotations

import os
import sys
from pathlib import Path

from snce_nav.sim import orca_aot


class KernelBuildError(RuntimeError):
    """The ahead-of-time build failed (no C compiler, numba without pycc, ...); the JIT is used instead."""


def build(directory: Path | None = None, force: bool = False) -> Path:
    """Compile the kernels into the cache (a child process; about 15 s) unless they are there; their path.

    The child compiles into a temporary directory beside the target, checks the module against the JIT
    kernels on random problems (bit for bit) and only then is the file renamed into place, so a reader never
    sees a partial or unchecked module. Raises KernelBuildError (one line) when the build fails."""
    import subprocess
    import tempfile

    k = orca_aot.key()
    target = orca_aot.kernel_path(directory, k)
    if target.is_file() and not force:
        return target
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = tempfile.mkdtemp(prefix=".build-", dir=target.parent)
    except OSError as exc:
        raise KernelBuildError(f"cannot write to {target.parent}: {exc.strerror or exc}") from None
    try:
        proc = subprocess.run([sys.executable, "-m", "snce_nav.sim.kernel_build", tmp, orca_aot.module_name(k)],
                              capture_output=True, text=True)
        built = Path(tmp, f"{orca_aot.module_name(k)}.so")
        if proc.returncode != 0 or not built.is_file():
            lines = [line.strip() for line in (proc.stderr or proc.stdout).splitlines() if line.strip()]
            raise KernelBuildError(lines[-1] if lines else f"the build exited {proc.returncode}")
        os.replace(built, target)
    finally:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    return target


def _compile(out_dir: str, name: str) -> None:
    """In the child process: compile with numba.pycc, then check the module against the JIT kernels."""
    import numpy as np
    from numba.pycc import CC

    from snce_nav.sim import orca, scenario_kernel, step_kernels

    # fresh dispatchers (orca.py's too): nothing read from numba's own cache is linked in
    step_kernels.use_jit(cache=False)
    scenario_kernel.use_jit(cache=False)
    if orca.KERNEL != "jit" or step_kernels.KERNEL != "jit" or scenario_kernel.KERNEL != "jit":
        raise KernelBuildError("numba is not installed")
    cc = CC(name)
    cc.output_dir = out_dir
    cc.output_file = f"{name}.so"
    # pycc calls the exported function's body with its own flags; a wrapper that only calls the kernel keeps all
    # the arithmetic in the kernel, compiled by its dispatcher exactly as the JIT compiles it.
    crowd, single = orca.active_kernels()

    def crowd_kernel(pos, vel, goal, radius, valid, solve, max_speed, safety, range_sq, max_neighbors, inv_th,
                     inv_ts, out):
        crowd(pos, vel, goal, radius, valid, solve, max_speed, safety, range_sq, max_neighbors, inv_th, inv_ts,
              out)

    def orca_kernel(pos, vel, radius, valid, max_speed, pref, range_sq, max_neighbors, inv_th, inv_ts, out):
        single(pos, vel, radius, valid, max_speed, pref, range_sq, max_neighbors, inv_th, inv_ts, out)

    sim = step_kernels.active_kernels()
    step, robot, rollout = sim["sim_step_kernel"], sim["robot_orca_kernel"], sim["orca_rollout_kernel"]

    def sim_step_kernel(a, rp, rv, rt, rg, rr, rvp, hp, hv, hg, hr, hvp, hm, hnv, t, st, done, oc, cfg, rsq, mnb, ith,
                        its, rew, dmin, bad, flat):
        return step(a, rp, rv, rt, rg, rr, rvp, hp, hv, hg, hr, hvp, hm, hnv, t, st, done, oc, cfg, rsq, mnb, ith, its,
                    rew, dmin, bad, flat)

    def robot_orca_kernel(rp, rv, rg, rr, rvp, hp, hv, hr, hm, active, safety, rsq, mnb, ith, its, out):
        robot(rp, rv, rg, rr, rvp, hp, hv, hr, hm, active, safety, rsq, mnb, ith, its, out)

    def orca_rollout_kernel(rp, rg, rr, rvp, hp, hg, hr, hvp, hm, cfg, rsq, mnb, ith, its, safety, qsq, qnb, qth, qts,
                            prp, prv, php, phv, act, rew, dmin, steps, oc, t):
        return rollout(rp, rg, rr, rvp, hp, hg, hr, hvp, hm, cfg, rsq, mnb, ith, its, safety, qsq, qnb, qth, qts,
                       prp, prv, php, phv, act, rew, dmin, steps, oc, t)

    placer = scenario_kernel.active_kernel()

    def place_kernel(draws, cos, sin, cfg, done, start, goal, radius, v_pref):
        placer(draws, cos, sin, cfg, done, start, goal, radius, v_pref)

    wrappers = {"place_kernel": place_kernel, "crowd_kernel": crowd_kernel, "orca_kernel": orca_kernel,
                "sim_step_kernel": sim_step_kernel, "robot_orca_kernel": robot_orca_kernel,
                "orca_rollout_kernel": orca_rollout_kernel}
    for export, (_, signature) in orca_aot.EXPORTS.items():
        cc.export(export, signature)(wrappers[export])
    cc.compile()

    # The check: the module must give the JIT's bits on random crowds (before it is renamed into the cache).
    built = orca_aot.load_file(Path(out_dir, f"{name}.so"), name)
    rng = np.random.default_rng(0)
    for E, M in ((1, 1), (3, 2), (20, 6), (50, 11)):
        pos = rng.uniform(-4, 4, (E, M, 2))
        vel = rng.uniform(-1, 1, (E, M, 2))
        goal = rng.uniform(-4, 4, (E, M, 2))
        radius = rng.uniform(0.3, 0.5, (E, M))
        valid = rng.random((E, M)) < 0.9
        solve = rng.random((E, M)) < 0.9
        vmax = rng.uniform(0.5, 1.5, (E, M))
        safety = rng.choice([0.0, 0.15], (E, M))
        args = (pos, vel, goal, radius, valid, solve, vmax, safety, np.float32(100.0), 10, np.float32(0.2),
                np.float32(4.0))
        a, b = np.zeros((E, M, 2)), np.zeros((E, M, 2))
        crowd(*args, a)
        built.crowd_kernel(*args, b)
        if a.tobytes() != b.tobytes():
            raise KernelBuildError(f"the compiled kernel differs from the JIT on a random crowd {E}x{M}")
    _check_rollouts(built)


def _check_rollouts(built) -> None:
    """The compiled ORCA-robot episodes must give the JIT's bits (every recorded array) on a few test cases."""
    from snce_nav.sim import scenario_kernel, step_kernels
    from snce_nav.sim.config import SimConfig
    from snce_nav.sim.orca import OrcaParams
    from snce_nav.sim.scenarios import start_arrays

    for config in (SimConfig(), SimConfig(randomize_attributes=True, human_num=10, robot_visible=True),
                   SimConfig(scenario="square_crossing", randomize_attributes=True)):
        found = {}
        for kind in ("jit", "aot"):
            step_kernels.use_jit(cache=False) if kind == "jit" else step_kernels.use_aot(built)
            scenario_kernel.use_jit(cache=False) if kind == "jit" else scenario_kernel.use_aot(built)
            found[kind] = step_kernels.orca_rollout(config, OrcaParams(), OrcaParams(), 0.15,
                                                    *start_arrays(config, range(1000, 1020))[0])
            assert found[kind] is not None
        if any(found["jit"][k].tobytes() != found["aot"][k].tobytes() for k in ("steps", "outcome", "time")) or any(
                found["jit"][k][e, :n + 1].tobytes() != found["aot"][k][e, :n + 1].tobytes()
                for k in ("robot_pos", "human_pos", "human_vel") for e, n in enumerate(found["jit"]["steps"])):
            raise KernelBuildError("the compiled ORCA-robot episodes differ from the JIT's")


def build_kernels(directory: Path | None = None, force: bool = False, optional: bool = False) -> int:
    """The ``snce-nav build-kernels`` job: build (or find) the compiled kernels; one line either way.
    ``optional``: a failed build is not an error (exit 0), the JIT is used."""
    try:
        path = build(directory, force=force)
    except KernelBuildError as exc:
        print(f"snce-nav build-kernels: ORCA kernels not compiled ahead of time ({' '.join(str(exc).split())}); "
              "numba's JIT is used", file=sys.stderr)
        return 0 if optional else 1
    print(f"ORCA kernels compiled ahead of time: {path}")
    return 0


if __name__ == "__main__":  # the build's child process: python -m snce_nav.sim.kernel_build OUT_DIR MODULE_NAME
    try:
        _compile(sys.argv[1], sys.argv[2])
    except Exception as exc:  # the parent reports the last line: the error's first line
        import traceback

        traceback.print_exc()
        first = (str(exc).strip().splitlines() or [""])[0]
        print(f"{type(exc).__name__}: {first}" if not isinstance(exc, KernelBuildError) else first, file=sys.stderr)
        sys.exit(1)
