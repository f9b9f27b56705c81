"""PD + inverse dynamics (computed torque), seed Section III.2, Figure III.3.

τ = M(q) (q̈_d + s·(K_P e + K_D ė)) + C(q, q̇) q̇ + g(q), with e = q_d − q, ė = q̇_d − q̇,
evaluated as one recursive Newton-Euler pass (Pinocchio ``rnea``) of the controller's own
model. ``s`` scales the PD gains: 0 gives gravity compensation (III.3), ramps between 0 and
1 keep mode changes smooth. Motor enable scales and torque saturation are applied after
(the controller's tick runs this law in compiled form, see ``vfkit.control._kernels``).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from vfkit.robot import DHLink, SerialArm


def computed_torque(arm: SerialArm, q: np.ndarray, qd: np.ndarray, a: np.ndarray) -> np.ndarray:
    """M(q) a + C(q, q̇) q̇ + g(q) (n,) N m for the commanded acceleration a (n,)."""
    return pin.rnea(arm.model, arm.data, q, qd, a)


def perturbed_arm(arm: SerialArm, fraction: float, seed: int = 0) -> SerialArm:
    """Copy of ``arm`` with each link's mass and inertia scaled by 1 + u, u ~ U(−f, f).

    For robustness studies: the controller's model differs from the plant by ``fraction``
    (0.1 = up to ±10 %); centres of mass and kinematics are unchanged.
    """
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"model error fraction must be in [0, 1), got {fraction}")
    rng = np.random.default_rng(seed)
    links: list[DHLink] = []
    for lk in arm.links:
        k = 1.0 + rng.uniform(-fraction, fraction)
        I = tuple(tuple(k * x for x in row) for row in lk.inertia)
        links.append(lk.with_(mass=lk.mass * k, inertia=I))
    return SerialArm(
        links,
        name=f"{arm.name}_perturbed",
        base=arm.base,
        tool=arm.tool,
        gravity=tuple(arm.model.gravity.linear),
    )
