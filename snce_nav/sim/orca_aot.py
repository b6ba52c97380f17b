"""The ORCA kernels compiled ahead of time: an extension module in the user's kernel cache.

numba's JIT costs a process about 0.8 s before its first ORCA step (importing numba, and loading even a cached
kernel: numba's set-up and typing), more than the 500 test episodes take. ``kernel_build.build()`` compiles the same
kernels (orca.py's ``_crowd_kernel`` and ``_orca_kernel``; step_kernels.py's simulator step, ORCA-robot action and
ORCA-robot episode; scenario_kernel.py's placement of the humans; with their callees, error_model="numpy") once with ``numba.pycc`` into
``<cache>/snce_nav/orca_<key>.so``; ``load()`` imports it without importing numba. The key hashes what the machine
code depends on: the text of orca.py, step_kernels.py, scenario_kernel.py, this file and kernel_build.py, the
numba, llvmlite and numpy versions, the Python version and the platform. A changed source or upgraded library gives another key, so a
stale module is never loaded (it is left in the cache; ``snce-nav build-kernels`` builds the current one).

The cache directory: $SNCE_NAV_KERNEL_CACHE, else $XDG_CACHE_HOME/snce_nav, else ~/.cache/snce_nav.
Without a module for the current key (or without a C compiler to build one) orca.py uses numba's JIT.
This module only finds and loads the module and imports nothing heavy: orca.py imports it on every start.
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
SOURCES = (_HERE / "orca.py", Path(__file__).resolve(), _HERE / "kernel_build.py", _HERE / "step_kernels.py",
           _HERE / "scenario_kernel.py")

# name in the extension module -> (the kernel in orca.py, step_kernels.py or scenario_kernel.py, its argument
# types as their callers pass them: C-contiguous arrays, float64, float32 and int64 scalars)
EXPORTS = {
    "crowd_kernel": ("_crowd_kernel", "void(f8[:, :, ::1], f8[:, :, ::1], f8[:, :, ::1], f8[:, ::1], b1[:, ::1], "
                                      "b1[:, ::1], f8[:, ::1], f8[:, ::1], f4, i8, f4, f4, f8[:, :, ::1])"),
    "orca_kernel": ("_orca_kernel", "void(f4[:, :, ::1], f4[:, :, ::1], f4[:, ::1], b1[:, ::1], f4[::1], "
                                    "f4[:, ::1], f4, i8, f4, f4, f4[:, ::1])"),
    "sim_step_kernel": ("_sim_step_kernel", "i8(f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[::1], "
                                            "f8[::1], f8[:, :, ::1], f8[:, :, ::1], f8[:, :, ::1], f8[:, ::1], "
                                            "f8[:, ::1], b1[:, ::1], f8[:, :, ::1], f8[::1], i8[::1], b1[::1], "
                                            "i8[::1], f8[::1], f4, i8, f4, f4, f8[::1], f8[::1], b1[::1], "
                                            "f8[:, ::1])"),
    "robot_orca_kernel": ("_robot_orca_kernel", "void(f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1], "
                                                "f8[:, :, ::1], f8[:, :, ::1], f8[:, ::1], b1[:, ::1], b1[::1], f8, "
                                                "f4, i8, f4, f4, f8[:, ::1])"),
    "orca_rollout_kernel": ("_orca_rollout_kernel", "i8(f8[:, ::1], f8[:, ::1], f8[::1], f8[::1], f8[:, :, ::1], "
                                                    "f8[:, :, ::1], f8[:, ::1], f8[:, ::1], b1[:, ::1], f8[::1], "
                                                    "f4, i8, f4, f4, f8, f4, i8, f4, "
                                                    "f4, f8[:, :, ::1], f8[:, :, ::1], f8[:, :, :, ::1], "
                                                    "f8[:, :, :, ::1], f8[:, :, ::1], f8[:, ::1], f8[:, ::1], i8[::1], "
                                                    "i8[::1], f8[::1])"),
    "place_kernel": ("_place_kernel", "void(f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], b1[::1], f8[:, :, ::1], "
                                      "f8[:, :, ::1], f8[:, ::1], f8[:, ::1])"),
}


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


_LOADED: dict = {}  # path -> module: orca.py and step_kernels.py load the same module once


def load(directory: Path | None = None):
    """The compiled kernels' module for the current key, or None when it is not built (or does not load)."""
    k = key()
    path = kernel_path(directory, k)
    if str(path) in _LOADED:
        return _LOADED[str(path)]
    if not path.is_file():
        return None
    try:
        module = load_file(path, module_name(k))
    except (ImportError, OSError):
        return None
    if not all(callable(getattr(module, export, None)) for export in EXPORTS):
        return None
    _LOADED[str(path)] = module
    return module


def status(directory: Path | None = None) -> str:
    """One line: which ORCA kernels a new process started in this environment runs."""
    path = kernel_path(directory)
    if load(directory) is not None:
        return f"aot ({path})"
    return f"jit (numba; no compiled kernels at {path})"


def load_file(path: Path, name: str):
    """Import the extension module at ``path`` (its init function is named after ``name``)."""
    from importlib.machinery import ExtensionFileLoader
    from importlib.util import module_from_spec, spec_from_file_location

    loader = ExtensionFileLoader(name, str(path))
    module = module_from_spec(spec_from_file_location(name, str(path), loader=loader))
    loader.exec_module(module)
    return module
