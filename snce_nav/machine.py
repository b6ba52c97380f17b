"""What a run's floating-point results depend on besides its configuration, for the records runs write.

A retrained run gives its kept result case for case on the same kind of machine; on another CPU the
kernels round differently and training drifts apart, so every trainer records the machine it ran on.
"""
from __future__ import annotations

import os
import platform


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what ``platform`` knows of it."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            return next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        return cpu


def machine() -> dict:
    """The CPU, the torch build, the kernels it chose and its thread count (a BC run's ``machine``)."""
    import torch

    return {"cpu": cpu_model(), "torch": torch.__version__,
            "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "torch_threads": torch.get_num_threads()}


def environment(threads: int) -> dict:
    """An RL model card's ``environment``: :func:`machine` and the interpreter, architecture and cores."""
    return {**machine(), "threads": threads, "python": platform.python_version(),
            "machine": platform.machine(), "cpu_count": os.cpu_count()}
