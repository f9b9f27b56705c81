"""The simulated station's fixed set-up: the stylus, the start pose, and the arm built from
them (the controller's model of the plant's PUMA 560 and stylus)."""

from __future__ import annotations

import numpy as np

from vfkit.robot import SerialArm, dh_transform, puma560
from vfkit.sim.plant import PlantConfig, tool_inertia

#: Stylus length from the flange (frame 6) to the tip (m).
TOOL_LENGTH = 0.10
#: Start pose (rad): elbow up, wrist away from its q5 = 0 singularity, tool pointing down.
Q_START = np.array([0.0, 0.7, -0.2, 0.0, 0.5, 0.0])


def station_arm(tool_length: float = TOOL_LENGTH, plant: PlantConfig | None = None) -> SerialArm:
    """The PUMA 560 with its operational point at the stylus tip (the controller's model),
    carrying the stylus of ``plant`` (mass, centre of mass and inertia; the default plant's
    stylus when None). ``plant.tool_length`` wins over ``tool_length`` when given."""
    pc = plant or PlantConfig(tool_length=tool_length)
    mass, com, inertia = tool_inertia(pc)
    arm = puma560(tool=dh_transform(0.0, pc.tool_length, 0.0, 0.0))
    return arm.with_payload(mass, com, inertia)
