"""A serial arm built from a DH table into a Pinocchio model (kinematics and dynamics).

Pinocchio joint i rotates about the z axis of DH frame i−1 (eq. III.1), so its placement in
joint i−1's frame is Tz(d_{i−1}) Tx(a_{i−1}) Rx(α_{i−1}) Rz(offset_i); link i's inertia, given
in DH frame i, is moved into joint i's frame by Tz(d_i) Tx(a_i) Rx(α_i). The operational frame
``"frame{n}"`` is DH frame n (Table III.1: the centre of the end-effector flange) composed
with an optional tool transform.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from vfkit._checks import as_matrix
from vfkit.robot.dh import DHLink


def _q(q: object, n: int) -> np.ndarray:
    qa = np.asarray(q, dtype=np.float64)
    if qa.shape != (n,):
        raise ValueError(f"q must have shape ({n},), got shape {qa.shape}")
    return qa


class SerialArm:
    """Revolute serial arm from standard DH ``links``; SI units throughout.

    ``base`` (4, 4) places DH frame 0 in the world; ``tool`` (4, 4) is appended to DH frame n.
    The Pinocchio ``model`` is immutable after construction; ``data`` is this object's
    workspace (one per control loop, as in Pinocchio's ``algorithm(model, data, ...)``).
    """

    def __init__(
        self,
        links: Sequence[DHLink],
        name: str = "arm",
        base: object | None = None,
        tool: object | None = None,
        gravity: Sequence[float] = (0.0, 0.0, -9.81),
    ) -> None:
        if len(links) < 1:
            raise ValueError("a serial arm needs at least one DH link")
        self.links = tuple(links)
        self.name = name
        self.n = len(self.links)
        self.base = np.eye(4) if base is None else as_matrix(base, (4, 4), "base")
        self.tool = np.eye(4) if tool is None else as_matrix(tool, (4, 4), "tool")
        model = pin.Model()
        model.name = name
        parent = 0
        placement = pin.SE3(self.base)
        for i, link in enumerate(self.links, start=1):
            M = placement * pin.SE3(pin.utils.rotate("z", link.offset), np.zeros(3))
            jid = model.addJoint(
                parent,
                pin.JointModelRZ(),
                M,
                f"joint{i}",
                max_effort=np.array([link.tau_max if np.isfinite(link.tau_max) else 1e6]),
                max_velocity=np.array([link.qd_max if np.isfinite(link.qd_max) else 1e6]),
                min_config=np.array([link.q_min]),
                max_config=np.array([link.q_max]),
            )
            C = pin.SE3(link.constant)
            Y = pin.Inertia(link.mass, np.asarray(link.com, float), np.asarray(link.inertia, float))
            model.appendBodyToJoint(jid, Y.se3Action(C), pin.SE3.Identity())
            model.addFrame(pin.Frame(f"dh{i}", jid, 0, C, pin.FrameType.OP_FRAME))
            placement = C
            parent = jid
        tool_frame = pin.Frame(
            f"frame{self.n}", parent, 0, placement * pin.SE3(self.tool), pin.FrameType.OP_FRAME
        )
        self.tool_frame_id = model.addFrame(tool_frame)
        model.armature[:] = [lk.armature for lk in self.links]
        model.gravity = pin.Motion(np.array([*gravity, 0.0, 0.0, 0.0]))
        self.model = model
        self.data = model.createData()
        self.q_min = np.array([lk.q_min for lk in self.links])
        self.q_max = np.array([lk.q_max for lk in self.links])
        self.qd_max = np.array([lk.qd_max for lk in self.links])
        self.tau_max = np.array([lk.tau_max for lk in self.links])
        self.viscous = np.array([lk.viscous for lk in self.links])
        self.coulomb = np.array([lk.coulomb for lk in self.links])
        self._fid = self.tool_frame_id
        self._lwa = pin.LOCAL_WORLD_ALIGNED

    # ------------------------------------------------------------------ kinematics
    def fk(self, q: object) -> np.ndarray:
        """Pose (4, 4) of the operational frame (DH frame n ∘ tool) in the world.  # eq. III.2"""
        qa = _q(q, self.n)
        pin.forwardKinematics(self.model, self.data, qa)
        return pin.updateFramePlacement(self.model, self.data, self._fid).homogeneous

    def jacobian(self, q: object) -> np.ndarray:
        """Geometric Jacobian (6, n) at the operational point, world axes, rows [v; w]."""
        qa = _q(q, self.n)
        return pin.computeFrameJacobian(self.model, self.data, qa, self._fid, self._lwa)

    def fk_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both :meth:`fk` and :meth:`jacobian` from one pass (the control tick's call)."""
        J = pin.computeFrameJacobian(self.model, self.data, q, self._fid, self._lwa)
        return self.data.oMf[self._fid].homogeneous, J

    def frames(self, q: object) -> list[np.ndarray]:
        """World poses (4, 4) of DH frames 1..n (for drawing and checks)."""
        qa = _q(q, self.n)
        pin.framesForwardKinematics(self.model, self.data, qa)
        return [
            self.data.oMf[self.model.getFrameId(f"dh{i}")].homogeneous.copy()
            for i in range(1, self.n + 1)
        ]

    # -------------------------------------------------------------------- dynamics
    def inverse_dynamics(self, q: object, qd: object, qdd: object) -> np.ndarray:
        """Joint torques (n,) N·m: M(q) q̈ + C(q, q̇) q̇ + g(q), motor armature included.

        Friction is not included; see :meth:`friction`.
        """
        return pin.rnea(self.model, self.data, _q(q, self.n), _q(qd, self.n), _q(qdd, self.n))

    def gravity(self, q: object) -> np.ndarray:
        """Gravity torques g(q) (n,) N·m."""
        return pin.computeGeneralizedGravity(self.model, self.data, _q(q, self.n))

    def mass_matrix(self, q: object) -> np.ndarray:
        """Joint-space inertia M(q) (n, n) kg·m², symmetric, armature on the diagonal."""
        M = pin.crba(self.model, self.data, _q(q, self.n))
        return np.triu(M) + np.triu(M, 1).T

    def nonlinear_effects(self, q: object, qd: object) -> np.ndarray:
        """C(q, q̇) q̇ + g(q) (n,) N·m."""
        return pin.nonLinearEffects(self.model, self.data, _q(q, self.n), _q(qd, self.n))

    def friction(self, qd: object) -> np.ndarray:
        """Joint friction torques (n,) N·m: viscous·q̇ + Coulomb (τ+ for q̇ > 0, τ− for q̇ < 0)."""
        v = _q(qd, self.n)
        coul = np.where(v > 0, self.coulomb[:, 0], np.where(v < 0, self.coulomb[:, 1], 0.0))
        return self.viscous * v + coul

    # ------------------------------------------------------------------------- IK
    def ik(self, T_desired: object, q0: object, params=None, max_iter: int = 5000):
        """Resolved-rates inverse kinematics from q0 to the pose T_desired (4, 4).

        Returns :class:`vfkit.robot.resolved_rates.IKResult`; see that module.
        """
        from vfkit.robot.resolved_rates import solve_ik

        return solve_ik(self, T_desired, q0, params=params, max_iter=max_iter)

    def with_payload(self, mass: float, com: object, inertia: object) -> SerialArm:
        """Copy of this arm carrying a rigid payload on its last link (a tool).

        ``mass`` kg, ``com`` (3,) m and ``inertia`` (3, 3) kg m² about the payload's centre
        of mass, both in DH frame n (the flange); combined with link n by the parallel-axis
        theorem.
        """
        m2 = float(mass)
        if not (np.isfinite(m2) and m2 >= 0.0):
            raise ValueError(f"payload mass must be finite and >= 0, got {mass!r}")
        c2 = np.asarray(com, dtype=float).reshape(3)
        I2 = as_matrix(inertia, (3, 3), "payload inertia")
        last = self.links[-1]
        m1, c1, I1 = last.mass, np.asarray(last.com, float), np.asarray(last.inertia, float)
        m = m1 + m2
        if m == 0.0:
            return self
        c = (m1 * c1 + m2 * c2) / m

        def shift(mk: float, d: np.ndarray) -> np.ndarray:
            return mk * (float(d @ d) * np.eye(3) - np.outer(d, d))  # parallel axis

        I = I1 + shift(m1, c1 - c) + I2 + shift(m2, c2 - c)
        I = 0.5 * (I + I.T)
        link = last.with_(
            mass=m, com=tuple(float(x) for x in c), inertia=tuple(tuple(map(float, r)) for r in I)
        )
        return SerialArm(
            (*self.links[:-1], link),
            name=self.name,
            base=self.base,
            tool=self.tool,
            gravity=tuple(self.model.gravity.linear),
        )

    def within_limits(self, q: object) -> bool:
        """True if every joint value is inside [q_min, q_max]."""
        qa = _q(q, self.n)
        return bool(np.all(qa >= self.q_min) and np.all(qa <= self.q_max))

    def __repr__(self) -> str:
        return f"SerialArm({self.name!r}, {self.n} joints)"
