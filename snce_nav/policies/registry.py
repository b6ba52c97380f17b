"""Policies by name, as the command line and the ROS nodes name them."""
from __future__ import annotations

import importlib
from pathlib import Path
from typing import Callable

from snce_nav.policies.base import Policy
from snce_nav.policies.orca_policy import OrcaPolicy

_FACTORIES: dict[str, Callable[[Path | None], Policy]] = {
    "orca": lambda checkpoint: OrcaPolicy(),
    # the reference's robot ORCA exactly, its simulator kept across episodes (see OrcaPolicy)
    "orca-crowdnav": lambda checkpoint: OrcaPolicy(persistent_simulator=True),
}
# Modules that register learned policies when imported (they import torch, so only on demand).
_PLUGIN_MODULES = ("snce_nav.policies.sarl", "snce_nav.policies.bc_policy")


def _load_plugins() -> None:
    for module in _PLUGIN_MODULES:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name is None or not module.startswith(exc.name):
                raise


def register_policy(name: str, factory: Callable[[Path | None], Policy]) -> None:
    """Make a policy available by name (factory takes an optional checkpoint path)."""
    _FACTORIES[name] = factory


def available_policies() -> list[str]:
    _load_plugins()
    return sorted(_FACTORIES)


def make_policy(name: str, checkpoint: str | Path | None = None) -> Policy:
    """Build the policy called ``name``; unknown names raise a ValueError listing the known ones."""
    if name not in _FACTORIES:
        _load_plugins()
    if name not in _FACTORIES:
        raise ValueError(f"unknown policy '{name}'; available: {', '.join(available_policies())}")
    return _FACTORIES[name](Path(checkpoint) if checkpoint is not None else None)
