"""Control: computed torque, gravity compensation, hybrid admittance, modes, the tick."""

from vfkit.control.admittance import HybridAdmittance
from vfkit.control.computed_torque import computed_torque, perturbed_arm
from vfkit.control.controller import Controller, ControllerConfig
from vfkit.control.modes import Decision, Mode, ModeMachine

__all__ = [
    "Controller",
    "ControllerConfig",
    "Decision",
    "HybridAdmittance",
    "Mode",
    "ModeMachine",
    "computed_torque",
    "perturbed_arm",
]
