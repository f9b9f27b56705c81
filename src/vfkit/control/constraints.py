"""The constraint layer: every active hard constraint composed with the fixture in one QP.

Each tick the task step computes the joint rates q̇₀ of the fixture's twist (resolved rates,
eq. II.7). If q̇₀ satisfies the rows ``A q̇ ≥ b`` of every active constraint
(:mod:`vfkit.fixtures.constraints`, taken at the reference pose q_d that the rates
integrate), it is used as it is: the solve is skipped and the tick is exactly the one without
constraints. Otherwise the joint rates are

    q̇ = argmin ½ (q̇ − q̇₀)ᵀ H (q̇ − q̇₀) + ½ w_m ‖J q̇ − ẋ_m‖²_W   subject to   A q̇ ≥ b,
    H = Jᵀ W J + μ I,

the rates nearest q̇₀ in the tool's twist (W weights the rotation against the translation;
μ keeps the problem strictly convex at a singularity), pulled with weight w_m = W_MASTER
towards the operator's own twist ẋ_m (where an obstacle's face blocks the fixture's motion,
the operator's command steers the tool along it). DAQP solves it, called directly (another
solver of ``qpsolvers`` by its name). Should the solver fail, the tick holds (q̇ = 0, which
satisfies every row of a forbidden region and of the joint limits) and counts it; nothing
raises in the loop. docs/constraints.md has the measurements.
"""

from __future__ import annotations

import numpy as np

from vfkit.fixtures.constraints import Constraint, ToolState

#: The QP solver: DAQP (a dual active-set solver for small dense problems, called directly),
#: or another solver's name in qpsolvers.
SOLVER = "daqp"
#: Weight of the tool's rotation against its translation in the QP's objective (m/rad).
W_ROT = 0.05
#: Joint-rate regularisation μ of the objective.
MU = 1e-6
#: Weight of the operator's own twist beside the fixture's in the QP's objective.
W_MASTER = 0.3
#: A row counts as met when A q̇ ≥ b − TOL.
TOL = 1e-12


class ConstraintLayer:
    """The active constraints of a controller, their QP and their counts.

    ``constraints``: name → constraint (all declared; :meth:`switch_on` activates one)."""

    def __init__(
        self, constraints: dict[str, Constraint], shaft: float = 0.1, solver: str = SOLVER
    ) -> None:
        self.constraints = dict(constraints)
        self.shaft = float(shaft)  # m, the tool's shaft from its base to the tip
        self.solver = solver
        self.active: list[str] = []
        self.ticks = 0  # ticks with a constraint active
        self.solves = 0  # ticks whose q̇₀ broke a row: the QP ran
        self.failed = 0  # QP failures: the tick held
        self.bound = {name: 0 for name in self.constraints}  # ticks a constraint's row bound
        self.clearance = {name: np.inf for name in self.constraints}  # last, m
        self._W = np.diag([1.0, 1.0, 1.0, W_ROT**2, W_ROT**2, W_ROT**2])
        self._A, self._b = np.empty((0, 0)), np.empty(0)  # the rows' buffers, reused

    def state(self, q: np.ndarray, T: np.ndarray, J: np.ndarray) -> ToolState:
        """The tool state at joints ``q`` (n,), tip pose ``T`` (4, 4) and tip Jacobian ``J``
        (6, n): the shaft runs ``shaft`` m back from the tip along the tool's z axis."""
        tip = T[:3, 3].copy()
        R = T[:3, :3].copy()
        return ToolState(q.copy(), tip, R, J, tip - self.shaft * R[:, 2])

    def apply(self, q, T, J, qd: np.ndarray, master: np.ndarray | None = None):
        """This tick's constrained joint rates, in place in ``qd`` (n,) (the task step's
        q̇₀): None when q̇₀ met every active row (``qd`` untouched), else the tool's linear
        velocity (3,) m/s that the constraints took away from q̇₀ (for the force feedback).
        ``master``: the operator's twist (6,) before the fixture, the QP's second target."""
        st = self.state(q, T, J)
        out = self.solve(st, qd, master)
        if out is None:
            return None
        dv = J[:3] @ (out - qd)
        qd[:] = out
        return dv

    def switch_on(self, name: str, st: ToolState) -> str | None:
        """Activate constraint ``name`` at the tool state ``st``: None, or why not."""
        if name not in self.constraints:
            have = ", ".join(sorted(self.constraints)) or "none"
            return f"no constraint named {name!r} (declared: {have})"
        why = self.constraints[name].refusal(st)
        if why is None and name not in self.active:
            self.active.append(name)
        return why

    def switch_off(self, name: str) -> str | None:
        """Deactivate constraint ``name``: None, or why not."""
        if name not in self.constraints:
            return f"no constraint named {name!r}"
        if name in self.active:
            self.active.remove(name)
        return None

    def solve(
        self, st: ToolState, qd0: np.ndarray, master: np.ndarray | None = None
    ) -> np.ndarray | None:
        """The joint rates (n,) for this tick given the unconstrained ``qd0`` (n,): None when
        ``qd0`` already meets every active row (use it as it is). With ``master`` (6,), the
        operator's twist before the fixture, the objective also pulls (weight W_MASTER)
        towards it: where a constraint blocks the fixture's motion, the operator's own
        command steers the tool along the obstacle instead of stopping it."""
        self.ticks += 1
        n = st.J.shape[1]
        size = sum(self.constraints[k].max_rows(n) for k in self.active)
        if self._A.shape != (size, n):
            self._A, self._b = np.empty((size, n)), np.empty(size)
        A, b, k = self._A, self._b, 0
        spans = []
        for name in self.active:
            c = self.constraints[name]
            m = c.rows_into(st, A[k:], b[k:])
            spans.append((name, k, k + m))
            k += m
            self.clearance[name] = c.last_clearance
        A, b = A[:k], b[:k]
        if np.all(A @ qd0 >= b - TOL):
            return None
        self.solves += 1
        J = st.J
        JW = J.T @ self._W
        P = JW @ J + MU * np.eye(J.shape[1])
        q = -P @ qd0
        if master is not None and W_MASTER > 0.0:
            P = P + W_MASTER * (JW @ J)
            q = q - W_MASTER * (JW @ master)
        qd = self._qp(P, q, -A, -b)
        if qd is None:
            self.failed += 1
            return np.zeros_like(qd0)
        slack = A @ qd - b
        for name, i, j in spans:
            if j > i and slack[i:j].min() <= 1e-9:
                self.bound[name] += 1
        return qd

    def _qp(self, P, q, G, h) -> np.ndarray | None:
        """min ½ xᵀ P x + qᵀ x subject to G x ≤ h: DAQP called directly (4–5 µs here against
        12–13 µs through qpsolvers, the same solution), another solver through qpsolvers;
        None where it fails."""
        try:
            if self.solver == "daqp":
                import daqp

                x, _, flag, _ = daqp.solve(P, q, -G, np.full(len(h), 1e30), -h)
                if flag < 1:
                    return None
            else:
                from qpsolvers import solve_qp

                x = solve_qp(P, q, G, h, solver=self.solver)
        except Exception:  # noqa: BLE001 - a solver's failure must not stop the loop: hold
            return None
        if x is None or not np.all(np.isfinite(x)):
            return None
        return np.asarray(x, dtype=float)

    def add(self, name: str, constraint: Constraint) -> None:
        """Declare one more constraint (off)."""
        self.bound[name], self.clearance[name] = 0, np.inf
        self.constraints[name] = constraint

    def status(self) -> dict:
        """Counts and the last clearances (mm) for the station's status and run reports (its
        dicts copied whole first: another thread may be declaring a constraint)."""
        ticks, bound, clear = self.ticks, dict(self.bound), dict(self.clearance)
        cons = dict(self.constraints)
        return {
            "active": list(self.active),
            "ticks": ticks,
            "solves": self.solves,
            "failed": self.failed,
            "bound_fraction": {k: (v / ticks if ticks else 0.0) for k, v in bound.items()},
            # the clearance and margin of a distance constraint in mm, of an angle's in degrees
            "clearance_mm": {k: _shown(v, cons[k], "m") for k, v in clear.items()},
            "clearance_deg": {k: _shown(v, cons[k], "rad") for k, v in clear.items()},
            "margin_mm": {k: _shown(c.margin, c, "m") for k, c in cons.items()},
            "margin_deg": {k: _shown(c.margin, c, "rad") for k, c in cons.items()},
        }


def _shown(v: float, c: Constraint, unit: str) -> float | None:
    """``v`` (m or rad, as ``c`` measures) in mm or degrees where ``c``'s unit is ``unit``;
    None otherwise, or where it is not finite."""
    if getattr(c, "unit", "m") != unit or not np.isfinite(v):
        return None
    return 1e3 * float(v) if unit == "m" else float(np.degrees(v))
