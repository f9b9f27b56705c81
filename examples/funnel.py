"""The funnel of docs/guide/your-fixture.md: pull onto an insertion axis, stop smoothly at
a target depth.

Two versions of one law. :class:`Funnel` returns its terms from Python (a few lines, tens
of µs a call); :class:`FastFunnel` writes them in a compiled kernel (the speed of the
built-in laws). Both are registered as scene types (``funnel``, ``fast_funnel``), so a
scene names this file in ``imports = ["funnel.py"]`` and uses them.

Geometry: the axis enters at ``entry`` (m) along the unit ``axis`` (the insertion
direction); the stop is ``depth`` (m) along it. Along the axis the tool moves freely;
across it motion is soft (``k_soft``) and drift is pulled back (``kp``, m/s); towards the
stop the allowed speed is ``eta`` × the depth left (1/s), so the tool slows to the stop
without banging. The signed distance is the distance from the axis: with
``activation_distance`` the funnel acts only near it.
"""

import numpy as np

from vfkit.fixtures import (
    CompiledFixture,
    Param,
    ProjectionFixture,
    Terms,
    register_fixture,
)
from vfkit.fixtures.compiled import (
    add_barrier,
    add_correction,
    jit,
    set_axis_projectors,
    set_distance,
)


# --8<-- [start:funnel]
@register_fixture("funnel")
class Funnel(ProjectionFixture):
    """Insertion along an axis with a smooth stop at ``depth``."""

    k_soft = Param("soft gain across the axis (0 hard … 1 free)", hi=1.0)
    kp = Param("speed of the pull back onto the axis (m/s)", hi=1.0)
    eta = Param("approach rate per metre left to the stop (1/s)", hi=1e3)

    def __init__(self, entry, axis, depth: float, k_soft=0.1, kp=0.01, eta=5.0, **options):
        super().__init__(**options)
        a = np.asarray(axis, dtype=float)
        self.entry, self.a, self.depth = (
            np.asarray(entry, dtype=float),
            a / np.linalg.norm(a),
            depth,
        )
        self.A = np.outer(self.a, self.a)  # projector onto the axis
        self.k_soft, self.kp, self.eta = k_soft, kp, eta

    def terms(self, p: np.ndarray, v: np.ndarray) -> Terms:
        r = p - self.entry
        s = float(r @ self.a)  # how far along the axis (m)
        radial = r - s * self.a  # from the axis to p
        return Terms(
            allowed=self.A,
            soft=np.eye(3) - self.A,
            k_soft=self.k_soft,
            corrections=[(self.kp, -radial, 1e-3)],  # back onto the axis, 1 mm deadband
            distance=float(np.linalg.norm(radial)),
            barriers=[(-self.a, self.depth - s, self.eta)],  # the stop, approached smoothly
        )


# --8<-- [end:funnel]


# --8<-- [start:fast]
@jit
def funnel_terms(p, v, dt, prm, out):
    """The funnel's terms, compiled: prm = entry (3), axis (3), depth, k_soft, kp, eta."""
    ax, ay, az = prm[3], prm[4], prm[5]
    rx, ry, rz = p[0] - prm[0], p[1] - prm[1], p[2] - prm[2]
    s = rx * ax + ry * ay + rz * az  # how far along the axis (m)
    qx, qy, qz = rx - s * ax, ry - s * ay, rz - s * az  # from the axis to p
    set_axis_projectors(out, ax, ay, az, prm[7])
    add_correction(out, prm[8], -qx, -qy, -qz, 1e-3)
    set_distance(out, np.sqrt(qx * qx + qy * qy + qz * qz))
    add_barrier(out, -ax, -ay, -az, prm[6] - s, prm[9])


@register_fixture("fast_funnel")
class FastFunnel(CompiledFixture):
    """:class:`Funnel` with its terms in a compiled kernel."""

    kernel = funnel_terms
    n_params = 10
    k_soft = Param("soft gain across the axis (0 hard … 1 free)", hi=1.0, index=7)
    kp = Param("speed of the pull back onto the axis (m/s)", hi=1.0, index=8)
    eta = Param("approach rate per metre left to the stop (1/s)", hi=1e3, index=9)

    def __init__(self, entry, axis, depth: float, k_soft=0.1, kp=0.01, eta=5.0, **options):
        super().__init__(**options)
        a = np.asarray(axis, dtype=float)
        self.entry = np.asarray(entry, dtype=float)  # for reading (check_fixture samples here)
        self.kernel_params[0:3] = entry
        self.kernel_params[3:6] = a / np.linalg.norm(a)
        self.kernel_params[6] = depth
        self.k_soft, self.kp, self.eta = k_soft, kp, eta
        self.compile()


# --8<-- [end:fast]
