"""The simulated station's fixed set-up: tool, start pose, and the arms built from them."""

from __future__ import annotations

import numpy as np

from vfkit.robot import SerialArm, dh_transform, puma560

#: Stylus length from the flange (frame 6) to the tip (m).
TOOL_LENGTH = 0.10
#: Start pose (rad): elbow up, wrist away from its q5 = 0 singularity, tool pointing down.
Q_START = np.array([0.0, 0.7, -0.2, 0.0, 0.5, 0.0])


def station_arm(tool_length: float = TOOL_LENGTH) -> SerialArm:
    """The PUMA 560 with its operational point at the stylus tip (the controller's model)."""
    return puma560(tool=dh_transform(0.0, tool_length, 0.0, 0.0))
