"""The batched CrowdSim: scenarios, ORCA humans, step rules (no torch, no ROS).

The simulator itself (CrowdSim, and the ORCA kernels it loads) is imported on first use, so that
``import snce_nav.sim.config`` stays light."""
from __future__ import annotations

import importlib

from snce_nav.sim.config import Kinematics, Phase, Scenario, SimConfig, phase_seeds
from snce_nav.sim.errors import ActionError, ConfigError, SimError

_LAZY = {"CrowdObservation": "snce_nav.sim.crowd_sim", "CrowdSim": "snce_nav.sim.crowd_sim",
         "StepInfo": "snce_nav.sim.crowd_sim"}

__all__ = ["ActionError", "ConfigError", "CrowdObservation", "CrowdSim", "Kinematics", "Phase", "Scenario",
           "SimConfig", "SimError", "StepInfo", "phase_seeds"]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
