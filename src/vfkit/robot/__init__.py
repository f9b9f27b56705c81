"""Robot models: DH tables → Pinocchio, the PUMA 560 preset, resolved rates, planning."""

from vfkit.robot.dh import DHLink, dh_chain, dh_transform
from vfkit.robot.interface import Sensors
from vfkit.robot.model import SerialArm
from vfkit.robot.planner import QuinticTrajectory, plan_joint_move, quintic_duration
from vfkit.robot.puma import literature_puma560, puma560
from vfkit.robot.resolved_rates import (
    IKResult,
    RRParams,
    RRStep,
    orientation_error,
    rr_step,
    solve_ik,
    twist_step,
)

__all__ = [
    "DHLink",
    "IKResult",
    "QuinticTrajectory",
    "RRParams",
    "RRStep",
    "SerialArm",
    "Sensors",
    "dh_chain",
    "dh_transform",
    "literature_puma560",
    "orientation_error",
    "plan_joint_move",
    "puma560",
    "quintic_duration",
    "rr_step",
    "solve_ik",
    "twist_step",
]
