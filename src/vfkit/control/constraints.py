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
        #: N per m/s: a constraint's share of the velocity taken away to its share of the
        #: force fed back in the last tick (the controller sets it; 0 where none was fed)
        self.force_scale = 0.0
        self._share_in = None  # the last QP's (P, J_v, {name: A_kᵀ λ_k}), for shares()
        self.warm_starts = 0  # QPs started from the last QP's active set
        self.iterations = 0  # the solver's active-set iterations, summed over the QPs
        self._lam: np.ndarray | None = None  # the last QP's multipliers, for a warm start
        self._spans: list = []  # ... and the layout of their rows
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
            self._lam = self._share_in = None
            return None
        self.solves += 1
        J = st.J
        JW = J.T @ self._W
        P = JW @ J + MU * np.eye(J.shape[1])
        q = -P @ qd0
        if master is not None and W_MASTER > 0.0:
            P = P + W_MASTER * (JW @ J)
            q = q - W_MASTER * (JW @ master)
        # warm start: the last tick's multipliers where the rows are laid out as they were
        warm = self._lam if spans == self._spans else None
        self.warm_starts += warm is not None
        out = self._qp(P, q, A, b, warm)
        if out is None:
            self.failed += 1
            self._lam = self._share_in = None
            return np.zeros_like(qd0)
        qd, lam = out
        self._lam, self._spans = lam, spans
        self._keep_shares(J, P, A, lam, spans)
        slack = A @ qd - b
        for name, i, j in spans:
            if j > i and slack[i:j].min() <= 1e-9:
                self.bound[name] += 1
        return qd

    def _keep_shares(self, J, P, A, lam, spans) -> None:
        """Keep what :meth:`shares` needs of this QP (three small copies: the shares are
        solved only when they are read)."""
        if lam is None:
            self._share_in = None
            return
        self._share_in = (P.copy(), J[:3].copy(), A.copy(), lam, spans)  # read whole or not

    def shares(self) -> dict[str, np.ndarray]:
        """Each constraint's share (3,) m/s of the tool velocity the last tick's QP took
        away from q̇₀ (zero for the others, and for all where no QP ran). The QP's optimality
        condition P q̇ + q + Aᵀλ = 0 makes q̇ the unconstrained minimiser −P⁻¹q plus
        −P⁻¹ A_kᵀ λ_k from each constraint k's rows, so the tool's linear velocity splits as
        Σ_k J_v (−P⁻¹ A_kᵀ λ_k); with no operator's twist in the objective −P⁻¹q = q̇₀ and
        the shares sum to all that was taken away."""
        out = {name: np.zeros(3) for name in list(self.constraints)}
        kept = self._share_in
        if kept is not None:
            P, Jv, A, lam, spans = kept
            M = np.linalg.solve(P, Jv.T)  # (n, 3): P⁻¹ J_vᵀ (P is symmetric)
            for name, i, j in spans:
                lk = lam[i:j]
                if j > i and lk.any():  # only a constraint whose rows bind has a share
                    out[name] = -((A[i:j].T @ lk) @ M)
        return out

    def _qp(self, P, q, A, b, warm=None):
        """min ½ xᵀ P x + qᵀ x subject to A x ≥ b: (x, λ) with λ the rows' multipliers
        (P x + q + Aᵀλ = 0, λ ≤ 0 where a row binds), or None where it fails. DAQP called
        directly (4–5 µs here against 12–13 µs through qpsolvers, the same solution), warm
        started from ``warm`` (the last multipliers); another solver through qpsolvers."""
        try:
            if self.solver == "daqp":
                import daqp

                up = np.full(len(b), 1e30)
                x, _, flag, info = daqp.solve(P, q, A, up, b, dual_start=warm)
                if flag < 1:
                    return None
                lam = np.asarray(info["lam"], dtype=float)
                self.iterations += int(info["iterations"])
            else:
                from qpsolvers import Problem, solve_problem

                sol = solve_problem(Problem(P, q, -A, -b), solver=self.solver)
                x = sol.x if sol.found else None
                lam = None if sol.z is None else -np.asarray(sol.z, dtype=float)
        except Exception:  # noqa: BLE001 - a solver's failure must not stop the loop: hold
            return None
        if x is None or not np.all(np.isfinite(x)):
            return None
        if lam is not None and not np.all(np.isfinite(lam)):
            lam = None
        return np.asarray(x, dtype=float), lam

    def add(self, name: str, constraint: Constraint) -> None:
        """Declare one more constraint (off)."""
        self.bound[name], self.clearance[name] = 0, np.inf
        self.constraints[name] = constraint

    def status(self) -> dict:
        """Counts and the last clearances (mm) for the station's status and run reports (its
        dicts copied whole first: another thread may be declaring a constraint)."""
        ticks, bound, clear = self.ticks, dict(self.bound), dict(self.clearance)
        cons, scale = dict(self.constraints), self.force_scale
        force = {k: scale * float(np.linalg.norm(v)) for k, v in self.shares().items()}
        return {
            "active": list(self.active),
            "ticks": ticks,
            "solves": self.solves,
            "failed": self.failed,
            "warm_starts": self.warm_starts,
            "iterations_per_solve": self.iterations / self.solves if self.solves else 0.0,
            # each constraint's share of the force fed back in the last tick (N)
            "force_n": force,
            "bound_fraction": {k: (v / ticks if ticks else 0.0) for k, v in bound.items()},
            # the clearance and margin of a distance constraint in mm, of an angle's in degrees
            "clearance_mm": {k: _shown(v, cons[k], "m") for k, v in clear.items()},
            "clearance_deg": {k: _shown(v, cons[k], "rad") for k, v in clear.items()},
            "margin_mm": {k: _shown(c.margin, c, "m") for k, c in cons.items()},
            "margin_deg": {k: _shown(c.margin, c, "rad") for k, c in cons.items()},
            "kinds": {k: c.kind for k, c in cons.items()},
        }


def _shown(v: float, c: Constraint, unit: str) -> float | None:
    """``v`` (m or rad, as ``c`` measures) in mm or degrees where ``c``'s unit is ``unit``;
    None otherwise, or where it is not finite."""
    if getattr(c, "unit", "m") != unit or not np.isfinite(v):
        return None
    return 1e3 * float(v) if unit == "m" else float(np.degrees(v))
