"""Policies by name, as the command line and the ROS nodes name them.

A policy's module is imported when that policy is made, not before: importing the registry costs nothing,
``orca`` loads the simulator's ORCA only, and the learned policies (which import torch) load their own module.
"""
from __future__ import annotations

import importlib
from pathlib import Path
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:
    from snce_nav.policies.base import Policy

# The checkpoints the project ships, one <name>.pt (state_dict) and <name>.json (model card) per policy.
CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "checkpoints"


def _orca(persistent_simulator: bool) -> Callable[[Path | None], "Policy"]:
    def make(checkpoint: Path | None) -> "Policy":
        from snce_nav.policies.orca_policy import OrcaPolicy

        return OrcaPolicy(persistent_simulator=persistent_simulator)
    return make


_FACTORIES: dict[str, Callable[[Path | None], "Policy"]] = {
    "orca": _orca(False),
    # the reference's robot ORCA exactly, its simulator kept across episodes (see OrcaPolicy)
    "orca-crowdnav": _orca(True),
}
# Modules that register learned policies when imported, with the names they register: making one of those
# names imports that module only (a name not listed here imports them all before it is refused).
_PLUGIN_MODULES = {
    "snce_nav.policies.sarl": ("sarl", "sarl-cv", "sarl-unicycle", "sarl-unicycle-oracle"),
    "snce_nav.policies.bc_policy": ("bc", "bc-vanilla", "bc-random", "bc-snce", "bc-snce-unicycle"),
    "snce_nav.policies.rainbow_policy": ("rainbow", "rainbow-snce", "rainbow-explore"),
}


def _load_plugin(module: str) -> None:
    try:
        importlib.import_module(module)
    except ModuleNotFoundError as exc:  # a module not written yet must not break the rest
        if exc.name is None or not module.startswith(exc.name):
            raise


def _load_plugins() -> None:
    for module in _PLUGIN_MODULES:
        _load_plugin(module)


def register_policy(name: str, factory: Callable[[Path | None], "Policy"]) -> None:
    """Make a policy available by name (factory takes an optional checkpoint path)."""
    _FACTORIES[name] = factory


def available_policies() -> list[str]:
    _load_plugins()
    return sorted(_FACTORIES)


def make_policy(name: str, checkpoint: str | Path | None = None) -> "Policy":
    """Build the policy called ``name``; unknown names raise a ValueError listing the known ones."""
    if name not in _FACTORIES:
        for module, names in _PLUGIN_MODULES.items():
            if name in names:
                _load_plugin(module)
    if name not in _FACTORIES:
        _load_plugins()
    if name not in _FACTORIES:
        raise ValueError(f"unknown policy '{name}'; available: {', '.join(available_policies())}")
    return _FACTORIES[name](Path(checkpoint) if checkpoint is not None else None)
