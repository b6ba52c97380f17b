"""The batched CrowdSim: scenarios, ORCA humans, step rules (no torch, no ROS)."""
from snce_nav.sim.config import Kinematics, Phase, Scenario, SimConfig, phase_seeds
from snce_nav.sim.crowd_sim import CrowdObservation, CrowdSim, StepInfo
from snce_nav.sim.errors import ActionError, ConfigError, SimError

__all__ = ["ActionError", "ConfigError", "CrowdObservation", "CrowdSim", "Kinematics", "Phase", "Scenario",
           "SimConfig", "SimError", "StepInfo", "phase_seeds"]
