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
    """Copy of ``arm`` whose dynamic parameters are off by up to ``fraction`` (0.1 = ±10 %).

    For robustness studies, each link independently (u ~ U(−f, f) drawn per quantity):
    mass and inertia × (1 + u), the centre of mass moved by f · max(|com|, 0.05 m) in a
    random direction, armature × (1 + u), viscous and both Coulomb friction values × (1 + u).
    Kinematics (and so the task geometry) are unchanged.
    """
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"model error fraction must be in [0, 1), got {fraction}")
    rng = np.random.default_rng(seed)
    links: list[DHLink] = []

    def k() -> float:
        return 1.0 + rng.uniform(-fraction, fraction)

    for lk in arm.links:
        km = k()
        I = tuple(tuple(km * x for x in row) for row in lk.inertia)
        com = np.asarray(lk.com, float)
        d = rng.normal(size=3)
        d *= fraction * max(float(np.linalg.norm(com)), 0.05) / np.linalg.norm(d)
        kc = k()
        links.append(
            lk.with_(
                mass=lk.mass * km,
                inertia=I,
                com=tuple(float(x) for x in com + d),
                armature=lk.armature * k(),
                viscous=lk.viscous * k(),
                coulomb=(lk.coulomb[0] * kc, lk.coulomb[1] * kc),
            )
        )
    return SerialArm(
        links,
        name=f"{arm.name}_perturbed",
        base=arm.base,
        tool=arm.tool,
        gravity=tuple(arm.model.gravity.linear),
    )
