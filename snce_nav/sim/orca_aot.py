"""The ORCA kernels compiled ahead of time: an extension module in the user's kernel cache.

numba's JIT costs a process about 0.8 s before its first ORCA step (importing numba, and loading even a cached
kernel: numba's set-up and typing), more than the 500 test episodes take. ``build()`` compiles the same kernels
(orca.py's ``_crowd_kernel`` and ``_orca_kernel``, with their callees, error_model="numpy") once with
``numba.pycc`` into ``<cache>/snce_nav/orca_<key>.so``; ``load()`` imports it without importing numba. The key
hashes what the machine code depends on: the text of orca.py and of this file, the numba, llvmlite and numpy
versions, the Python version and the platform. A changed source or upgraded library gives another key, so a
stale module is never loaded (it is left in the cache; ``snce-nav build-kernels`` builds the current one).

The cache directory: $SNCE_NAV_KERNEL_CACHE, else $XDG_CACHE_HOME/snce_nav, else ~/.cache/snce_nav.
Without a module for the current key (or without a C compiler to build one) orca.py uses numba's JIT.
This module imports nothing heavy: orca.py imports it on every start.
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
SOURCES = (_HERE / "orca.py", Path(__file__).resolve())

# name in the extension module -> (the kernel in orca.py, its argument types as crowd_orca_velocities /
# orca_velocities pass them: C-contiguous arrays, float32 and int64 scalars)
EXPORTS = {
    "crowd_kernel": ("_crowd_kernel", "void(f8[:, :, ::1], f8[:, :, ::1], f8[:, :, ::1], f8[:, ::1], b1[:, ::1], "
                                      "b1[:, ::1], f8[:, ::1], f8[:, ::1], f4, i8, f4, f4, f8[:, :, ::1])"),
    "orca_kernel": ("_orca_kernel", "void(f4[:, :, ::1], f4[:, :, ::1], f4[:, ::1], b1[:, ::1], f4[::1], "
                                    "f4[:, ::1], f4, i8, f4, f4, f4[:, ::1])"),
}


class KernelBuildError(RuntimeError):
    """The ahead-of-time build failed (no C compiler, numba without pycc, ...); the JIT is used instead."""


def cache_dir() -> Path:
    """Where the compiled kernels live: $SNCE_NAV_KERNEL_CACHE, else $XDG_CACHE_HOME/snce_nav or
    ~/.cache/snce_nav."""
    explicit = os.environ.get("SNCE_NAV_KERNEL_CACHE")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "snce_nav"


def _package_version_text(name: str) -> bytes:
    """The text of a package's _version.py, found without importing the package (b"" if absent)."""
    import importlib.util

    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return b""
    for location in (spec.submodule_search_locations or []) if spec is not None else []:
        try:
            return Path(location, "_version.py").read_bytes()
        except OSError:
            continue
    return b""


def key() -> str:
    """Hash of everything the compiled module depends on (sources, library versions, interpreter, platform)."""
    import numpy as np

    h = hashlib.sha256()
    for path in SOURCES:
        h.update(path.read_bytes())
        h.update(b"\0")
    for name in ("numba", "llvmlite"):
        h.update(_package_version_text(name))
        h.update(b"\0")
    h.update("|".join((np.__version__, sys.version, sys.platform, os.uname().machine if hasattr(os, "uname") else "",
                       str(sys.maxsize), sys.implementation.cache_tag or "")).encode())
    return h.hexdigest()[:20]


def module_name(k: str | None = None) -> str:
    return f"orca_{k or key()}"


def kernel_path(directory: Path | None = None, k: str | None = None) -> Path:
    """The extension module of the current key (whether built or not)."""
    return Path(directory or cache_dir()) / f"{module_name(k)}.so"


def load(directory: Path | None = None):
    """The compiled kernels' module for the current key, or None when it is not built (or does not load)."""
    k = key()
    path = kernel_path(directory, k)
    if not path.is_file():
        return None
    try:
        module = load_file(path, module_name(k))
    except (ImportError, OSError):
        return None
    if not all(callable(getattr(module, export, None)) for export in EXPORTS):
        return None
    return module


def status(directory: Path | None = None) -> str:
    """One line: which ORCA kernels a new process started in this environment runs."""
    path = kernel_path(directory)
    if load(directory) is not None:
        return f"aot ({path})"
    return f"jit (numba; no compiled kernels at {path})"


def build(directory: Path | None = None, force: bool = False) -> Path:
    """Compile the kernels into the cache (a child process; about 15 s) unless they are there; their path.

    The child compiles into a temporary directory beside the target, checks the module against the JIT
    kernels on random problems (bit for bit) and only then is the file renamed into place, so a reader never
    sees a partial or unchecked module. Raises KernelBuildError (one line) when the build fails."""
    import subprocess
    import tempfile

    k = key()
    target = kernel_path(directory, k)
    if target.is_file() and not force:
        return target
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = tempfile.mkdtemp(prefix=".build-", dir=target.parent)
    except OSError as exc:
        raise KernelBuildError(f"cannot write to {target.parent}: {exc.strerror or exc}") from None
    try:
        proc = subprocess.run([sys.executable, "-m", "snce_nav.sim.orca_aot", tmp, module_name(k)],
                              capture_output=True, text=True)
        built = Path(tmp, f"{module_name(k)}.so")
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

    from snce_nav.sim import orca

    orca.use_jit(cache=False)  # fresh dispatchers: nothing read from numba's own cache is linked in
    if orca.KERNEL != "jit":
        raise KernelBuildError("numba is not installed")
    cc = CC(name)
    cc.output_dir = out_dir
    cc.output_file = f"{name}.so"
    # pycc calls the exported function's body with its own flags; a wrapper that only calls the kernel keeps all
    # the arithmetic in the kernel, compiled by its dispatcher exactly as the JIT compiles it.
    crowd, single = orca._crowd_kernel, orca._orca_kernel

    def crowd_kernel(pos, vel, goal, radius, valid, solve, max_speed, safety, range_sq, max_neighbors, inv_th,
                     inv_ts, out):
        crowd(pos, vel, goal, radius, valid, solve, max_speed, safety, range_sq, max_neighbors, inv_th, inv_ts,
              out)

    def orca_kernel(pos, vel, radius, valid, max_speed, pref, range_sq, max_neighbors, inv_th, inv_ts, out):
        single(pos, vel, radius, valid, max_speed, pref, range_sq, max_neighbors, inv_th, inv_ts, out)

    wrappers = {"crowd_kernel": crowd_kernel, "orca_kernel": orca_kernel}
    for export, (_, signature) in EXPORTS.items():
        cc.export(export, signature)(wrappers[export])
    cc.compile()

    # The check: the module must give the JIT's bits on random crowds (before it is renamed into the cache).
    built = load_file(Path(out_dir, f"{name}.so"), name)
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
        orca._crowd_kernel(*args, a)
        built.crowd_kernel(*args, b)
        if a.tobytes() != b.tobytes():
            raise KernelBuildError(f"the compiled kernel differs from the JIT on a random crowd {E}x{M}")


def load_file(path: Path, name: str):
    """Import the extension module at ``path`` (its init function is named after ``name``)."""
    from importlib.machinery import ExtensionFileLoader
    from importlib.util import module_from_spec, spec_from_file_location

    loader = ExtensionFileLoader(name, str(path))
    module = module_from_spec(spec_from_file_location(name, str(path), loader=loader))
    loader.exec_module(module)
    return module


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


if __name__ == "__main__":  # the build's child process: python -m snce_nav.sim.orca_aot OUT_DIR MODULE_NAME
    try:
        _compile(sys.argv[1], sys.argv[2])
    except Exception as exc:  # the parent reports the last line: the error's first line
        import traceback

        traceback.print_exc()
        first = (str(exc).strip().splitlines() or [""])[0]
        print(f"{type(exc).__name__}: {first}" if not isinstance(exc, KernelBuildError) else first, file=sys.stderr)
        sys.exit(1)
