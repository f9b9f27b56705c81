"""Standard Denavit-Hartenberg tables (eqs. III.1, III.2) and their link parameters."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """T_i^{i-1} = Rz(θ) Tz(d) Tx(a) Rx(α), shape (4, 4).  # eq. III.1"""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -ca * st, sa * st, a * ct],  # eq. III.1
            [st, ca * ct, -sa * ct, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


@dataclass(frozen=True)
class DHLink:
    """One revolute link of a standard DH table, with its inertial and drive parameters.

    Lengths in m, angles in rad. ``com`` (3,) and ``inertia`` (3, 3, about the centre of
    mass) are expressed in the link's own DH frame i. ``armature`` is the reflected motor
    inertia Jm·G² (kg·m²), ``viscous`` (N·m·s/rad) and ``coulomb`` = (τ+, τ−) (N·m) the
    joint-side friction, ``tau_max`` (N·m) and ``qd_max`` (rad/s) the drive limits.
    """

    d: float
    a: float
    alpha: float
    offset: float = 0.0  # θ_i = q_i + offset
    q_min: float = -np.pi
    q_max: float = np.pi
    mass: float = 0.0
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia: tuple[tuple[float, ...], ...] = field(default=((0.0,) * 3,) * 3)
    armature: float = 0.0
    viscous: float = 0.0
    coulomb: tuple[float, float] = (0.0, 0.0)
    tau_max: float = np.inf
    qd_max: float = np.inf

    def __post_init__(self) -> None:
        for name in ("d", "a", "alpha", "offset", "mass", "armature", "viscous"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise ValueError(f"DH link {name} must be finite, got {v!r}")
        if self.q_min >= self.q_max:
            raise ValueError(f"DH link needs q_min < q_max, got [{self.q_min}, {self.q_max}]")
        if self.mass < 0 or self.armature < 0 or self.viscous < 0:
            raise ValueError("DH link mass, armature and viscous friction must be >= 0")
        I = np.asarray(self.inertia, dtype=float)
        if I.shape != (3, 3) or not np.allclose(I, I.T):
            raise ValueError("DH link inertia must be a symmetric (3, 3) matrix")
        if np.linalg.eigvalsh(I).min() < -1e-12:
            raise ValueError("DH link inertia must be positive semi-definite")
        if not (self.tau_max > 0 and self.qd_max > 0):
            raise ValueError("DH link tau_max and qd_max must be > 0")

    @property
    def constant(self) -> np.ndarray:
        """Tz(d) Tx(a) Rx(α): the part of eq. III.1 after the joint rotation, (4, 4)."""
        return dh_transform(0.0, self.d, self.a, self.alpha)

    def with_(self, **changes) -> DHLink:
        """Copy with fields changed."""
        return replace(self, **changes)


def dh_chain(links: list[DHLink] | tuple[DHLink, ...], q: np.ndarray) -> list[np.ndarray]:
    """Frames T_i^0 for i = 1..n from a DH table (reference implementation of eq. III.2)."""
    T = np.eye(4)
    out = []
    for link, qi in zip(links, q, strict=True):
        T = T @ dh_transform(qi + link.offset, link.d, link.a, link.alpha)  # eq. III.2
        out.append(T)
    return out


#: Relative margin (of the trace) by which :func:`physical_inertia` keeps every principal
#: moment positive and inside the triangle inequalities, so that rounding on any CPU leaves
#: the inertia a real body's (MuJoCo and URDF readers refuse one on the boundary).
INERTIA_MARGIN = 1e-6


def inertia_margin(I: np.ndarray) -> float:
    """Smallest of the principal moments and the triangle slacks I_j + I_k − I_l, over
    the trace (dimensionless); a real body's inertia has it ≥ 0, :func:`physical_inertia`'s
    output ≥ :data:`INERTIA_MARGIN`. ``I`` (3, 3) kg m²."""
    w = np.linalg.eigvalsh(0.5 * (I + I.T))
    tr = float(w.sum())
    if not tr > 0:
        return -np.inf
    slack = [w[j] + w[k] - w[l] for j, k, l in ((0, 1, 2), (1, 2, 0), (2, 0, 1))]
    return float(min(w.min(), *slack) / tr)


def physical_inertia(
    I: np.ndarray, floor: float = 0.0, margin: float = INERTIA_MARGIN
) -> np.ndarray:
    """Smallest change to a symmetric inertia (3, 3) kg m² that makes it a real body's.

    Each principal moment must be positive and not exceed the sum of the other two; a
    moment that is too small is raised to the difference of the other two, plus
    ``2 · margin`` of the trace, so that :func:`inertia_margin` of the result is at least
    ``margin`` (a moment exactly on the boundary is refused by readers on CPUs whose
    rounding puts it just below). ``floor`` raises every principal moment to at least that
    value. The all-zero inertia (a massless link) is returned as it is.
    """
    w, V = np.linalg.eigh(0.5 * (I + I.T))
    if not np.any(w > 0) and floor <= 0:
        return np.zeros((3, 3))
    w = np.maximum(w, floor)
    for _ in range(8):
        pad = 2.0 * margin * float(w.sum())
        changed = False
        for j in range(3):
            others = [w[k] for k in range(3) if k != j]
            need = max(max(others) - min(others), 0.0) + pad
            if w[j] < need:
                w[j] = need
                changed = True
        if not changed:
            break
    return V @ np.diag(w) @ V.T
