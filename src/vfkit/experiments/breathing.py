"""Moving tissue: the contour follows a breathing phantom, re-registered at the camera's rate.

:func:`run_moving` does the whole of the seed's Figure V.1 on tissue that moves:

1. The camera is calibrated and the tissue registered by structured light (the frame of
   this first registration is kept: the contour's (u, v) live in it).
2. The surgeon draws an ellipse with the pointer while the tissue breathes; each frame the
   grid and the dot are seen together (red and green), the surface re-registered in the kept
   frame, and the dot's point kept where it lies on the tissue (its (u, v)). The trace
   becomes a contour on the tissue.
3. The simulated operator follows the contour (the curve task) on the breathing tissue, with
   the surface curve fixture on. At the camera's rate the grid is seen again and the
   surface re-registered. ``update`` says what the fixture does with it:

   - ``"none"``: nothing; the fixture keeps the first registration.
   - ``"step"``: the new surface replaces the old at once.
   - ``"smooth"`` (default): the coefficients move from the last registration to the new one
     over the next camera period (one frame of latency), and their rate is fed forward,
     so the fixture's geometry, and with it the commanded twist, changes continuously.

The tool's true tip is scored against the true breathing tissue: its distance from the
surface and, along the tissue, from the drawn path as it moves. The commanded twist's
change an update makes to the fixture's output in one tick (the same position and command
before and after it) shows whether the updates jump.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from vfkit.vision.pipeline import (
    VisionError,
    calibrate,
    contour_error,
    pointer_path,
    register,
    render_frame,
    trace_pointer,
)
from vfkit.vision.scene import VisionConfig, VisionScene

if TYPE_CHECKING:
    from vfkit.control import Controller
    from vfkit.geometry.surface import QuadricSurface, SurfaceContour
    from vfkit.sim import PumaPlant
    from vfkit.specify.surface import SurfaceCurveFixture
    from vfkit.study.operator import OperatorModel
    from vfkit.vision.camera import CameraModel

UPDATES = ("none", "step", "smooth")
SEMI_AXES = (0.030, 0.020)  # m, the drawn ellipse


def breathing_config(**kw) -> VisionConfig:
    """The moving phantom: 3 mm at 0.25 Hz, the radius changing by 3 %."""
    return VisionConfig(
        **{"breathing_mm": 3.0, "breathing_hz": 0.25, "breathing_curvature": 0.03, **kw}
    )


def draw_contour(scene: VisionScene, seconds: float = 9.0, seed: int = 0, **trace_kw):
    """Steps 1 and 2: (calibration, first registration, trace, Contour, SurfaceContour,
    the contour's error (mean, Hausdorff mm) against the path drawn, on the tissue at t=0)."""
    from vfkit.specify.surface import trace_to_surface_contour

    cal = calibrate(scene, seed=seed)
    scene.set_tissue(0.0)
    reg0 = register(scene, cal.camera)
    frame = (reg0.surface.origin, reg0.surface.E)
    static = scene.config.breathing_mm == 0.0
    path = pointer_path(scene, SEMI_AXES, seconds)
    tr = trace_pointer(
        scene,
        cal.camera,
        reg0.surface if static else None,
        path,
        seconds,
        frame=frame,
        seed=seed,
        **trace_kw,
    )
    contour, sc = trace_to_surface_contour(tr.points, reg0.surface, tr.t)
    th = np.linspace(0.0, 2 * math.pi, 2000, endpoint=False)
    truth = scene.tissue_point(
        np.column_stack([SEMI_AXES[0] * np.cos(th), SEMI_AXES[1] * np.sin(th)]), 0.0
    )
    return cal, reg0, tr, contour, sc, contour_error(contour.points, truth)


def run_moving(
    update: str = "smooth",
    seconds: float = 20.0,
    seed: int = 0,
    config: VisionConfig | None = None,
    drawn=None,
    ramp: float = 5e-4,
    tissue_margin: float | None = None,
) -> dict:
    """Steps 1–3 (see the module docstring); ``drawn`` reuses :func:`draw_contour`'s result
    (with its scene) for several runs. Returns deviations (mm), twist jumps and rates.

    ``tissue_margin`` (m): the registered tissue is also a forbidden region, the constraint
    ``tissue`` (a :class:`~vfkit.fixtures.constraints.ForbiddenSurface`, "never closer than
    ``tissue_margin`` to the tissue"), on from the start (the tool starts 1.5 mm beyond the
    margin) and following the registrations as the fixture's surface does; the result adds
    the true tip's clearance to the true breathing tissue."""
    from vfkit.study.trial import run_operator

    if update not in UPDATES:
        raise ValueError(f"update must be one of {', '.join(UPDATES)}, got {update!r}")
    if drawn is None:
        scene = VisionScene(config or breathing_config())
        drawn = (scene, *draw_contour(scene, seed=seed))
    scene, cal, reg0, _, _, sc, drawing_error = drawn
    st = _station(scene, reg0.surface, sc, seconds, seed, ramp, tissue_margin)
    follow = _Follower(update, scene, cal.camera, reg0.surface, st)
    w0 = time.perf_counter()
    run_operator(st.plant, st.ctrl, st.op, seconds, follow.on_tick)
    wall = time.perf_counter() - w0
    res = _result(update, seconds, drawing_error, scene, st, follow, wall)
    if tissue_margin is not None:
        res.update(_clearance(scene, st, follow, tissue_margin))
    return res


class _Station(NamedTuple):
    """Step 3's station: the surface curve fixture, the plant, the controller (in task space,
    the fixture on), the operator model following the moving tissue, the control period
    (s) and the tissue's time at each tick (s)."""

    fx: SurfaceCurveFixture
    plant: PumaPlant
    ctrl: Controller
    op: OperatorModel
    dt: float
    tau: np.ndarray


def _station(
    scene: VisionScene,
    surf0: QuadricSurface,
    sc: SurfaceContour,
    seconds: float,
    seed: int,
    ramp: float,
    tissue_margin: float | None = None,
) -> _Station:
    """Step 3's station on the first registration ``surf0`` with the contour ``sc`` drawn on
    it: the operator's intended path moves as the tissue under it does. With
    ``tissue_margin`` (m) the tissue is the forbidden region ``tissue`` too (run_moving)."""
    from vfkit.control import Controller, ControllerConfig
    from vfkit.sim import PlantConfig, PumaPlant
    from vfkit.specify.surface import SurfaceCurveFixture
    from vfkit.station.config import Q_START, station_arm
    from vfkit.station.session import start_task_space
    from vfkit.study.calibrate import population_users
    from vfkit.study.operator import OperatorModel
    from vfkit.study.trial import STATION_FORCE_STIFFNESS

    fx = SurfaceCurveFixture(sc, k_tau=0.1, force_stiffness=STATION_FORCE_STIFFNESS, ramp=ramp)
    pc = PlantConfig(seed=seed)
    cc = ControllerConfig().model_copy(update={"tool_mass": pc.tool_mass})
    dt = pc.timestep
    n = int(round(seconds / dt))
    t_start = 12.0  # tissue time when the task begins (after the drawing)
    tau = t_start + np.arange(n + 2) * dt
    op = OperatorModel(
        "curve",
        surf0.frame_plane,
        sc.flat,
        population_users(1)[0],
        seconds,
        seed,
        dt,
        surface=surf0,
    )
    # the operator follows the tissue: its intended path moves as the tissue under it does
    xy = op.ref[:, :2] - scene.top0[:2]
    op.add_motion(scene.tissue_point(xy, tau) - scene.tissue_point(xy, np.zeros_like(tau)))
    plant = PumaPlant(pc, q0=Q_START)
    cons = {}
    start = op.ref[0]
    if tissue_margin is not None:
        from vfkit.fixtures.constraints import ForbiddenSurface

        cons["tissue"] = ForbiddenSurface(surf0, tissue_margin)
        start = start + (tissue_margin + 1.5e-3) * surf0.closest_point(start)[1]
    ctrl = Controller(station_arm(plant=pc), cc, fixtures={"curve": fx}, constraints=cons)
    start_task_space(plant, ctrl, start)
    for d in [ctrl.constraint_on(k) for k in cons] + [ctrl.fixture_on("curve")]:
        if not d.ok:
            raise RuntimeError(f"refused: {d.reason}")
    return _Station(fx, plant, ctrl, op, dt, tau)


class _Follower:
    """Step 3's tick observer: keeps the tool tip, the fixture's twist and the operator's
    command of every tick and, at the camera's rate, re-registers the tissue and updates
    the fixture's surface as ``update`` says (module docstring)."""

    def __init__(
        self,
        update: str,
        scene: VisionScene,
        camera: CameraModel,
        surf0: QuadricSurface,
        st: _Station,
    ) -> None:
        self.update, self.scene, self.camera, self.surf0 = update, scene, camera, surf0
        self.fx, self.ctrl, self.dt, self.tau = st.fx, st.ctrl, st.dt, st.tau
        n = len(st.tau) - 2
        self.frame = (surf0.origin, surf0.E)
        self.every = max(1, int(round(1.0 / (scene.config.rate_hz * st.dt))))
        self.tips = np.empty((n, 3))
        self.twists = np.empty((n, 6))
        self.masters = np.empty((n, 6))
        self.k = 0  # ticks seen
        self.state = {
            "c_prev": surf0.c.copy(),
            "c_new": surf0.c.copy(),
            "k_new": 0,
            "frames": 0,
            "failed": 0,
            "wall": 0.0,
            "v_prev": np.zeros(6),
            "v_new": np.zeros(6),
        }
        self.jump = np.zeros(n)  # the fixture's output change from the geometry update alone (m/s)
        self.updated = np.zeros(n, dtype=bool)

    def on_tick(self, t: float, pl: PumaPlant, c: Controller) -> None:
        k = self.k
        self.tips[k] = pl.tip()
        self.twists[k] = c.desired_twist
        self.masters[k] = c.commanded_twist
        self.k = k + 1
        if self.update == "none":
            return
        if k % self.every == 0:  # a camera frame: see the grid, re-register in the kept frame
            c_k = self._register(k)
            if c_k is not None:
                if self.update == "step":
                    self._set_surface(k, self.surf0.with_coefficients(c_k))
                    return
                self._next_registration(k, c_k)
        if self.update == "smooth":
            self._glide(k)

    def _register(self, k: int) -> np.ndarray | None:
        """The camera's frame at tick k re-registered in the kept frame: the surface's new
        coefficients (6,), or None where the registration failed."""
        state = self.state
        w0 = time.perf_counter()
        self.scene.set_tissue(self.tau[k])
        img, _ = render_frame(self.scene)
        try:
            c_k = register(self.scene, self.camera, frame=self.frame, img=img).surface.c
        except VisionError:
            state["failed"] += 1
            c_k = None
        state["wall"] += time.perf_counter() - w0
        state["frames"] += 1
        return c_k

    def _next_registration(self, k: int, c_k: np.ndarray) -> None:
        """smooth: from where the fixture is now to the new registration over the next
        frame, the rate fed forward blended from the last frame's to this one's."""
        state, every = self.state, self.every
        a = max((k - state["k_new"]) / every, 0.0)
        if a > 1.0:  # the last frame failed: the surface was standing still
            state["v_prev"] = np.zeros(6)
        else:
            state["v_prev"] = state["v_prev"] + a * (state["v_new"] - state["v_prev"])
        state["c_prev"] = _blend(state, k, every)
        state["c_new"], state["k_new"] = c_k, k
        state["v_new"] = (c_k - state["c_prev"]) / (every * self.dt)

    def _glide(self, k: int) -> None:
        """smooth: the fixture's surface one tick further towards the newest registration,
        with the blended rate fed forward."""
        state, every = self.state, self.every
        c_now = _blend(state, k + 1, every)
        a = (k + 1 - state["k_new"]) / every
        if a > 1.0:  # no new registration came (a frame failed): the surface stands still
            c_dot = np.zeros(6)
        else:
            c_dot = state["v_prev"] + a * (state["v_new"] - state["v_prev"])
        self._set_surface(k, self.surf0.with_coefficients(c_now), c_dot)

    def _set_surface(
        self, k: int, surface: QuadricSurface, c_dot: np.ndarray | None = None
    ) -> None:
        # the same tool position and command before and after: what the update changes
        p, cmd = self.tips[k], np.array(self.ctrl.commanded_twist)
        before = self.fx.filter(p, cmd).twist[:3]
        self.fx.set_surface(surface, c_dot)
        tissue = self.ctrl.constraints.constraints.get("tissue")
        if tissue is not None:  # the forbidden tissue follows the registrations too
            tissue.set_surface(surface)
        self.jump[k] = np.linalg.norm(self.fx.filter(p, cmd).twist[:3] - before)
        self.updated[k] = True


def _result(
    update: str,
    seconds: float,
    drawing_error: tuple[float, float],
    scene: VisionScene,
    st: _Station,
    follow: _Follower,
    wall: float,
) -> dict:
    """:func:`run_moving`'s result: the true tip's deviations from the moving tissue and
    path, the updates' twist jumps, the commanded twist's steps, the camera's rates."""
    k, dt, state = follow.k, st.dt, follow.state
    jump, updated = follow.jump[:k], follow.updated[:k]
    tips, twists, tt = follow.tips[:k], follow.twists[:k], st.tau[:k]
    off, along = _deviation(scene, tips[::20], tt[::20])
    settle = int(round(1.0 / dt))  # the first second: the operator takes hold
    steps = 1e3 * np.linalg.norm(np.diff(twists[settle:, :3], axis=0), axis=1)  # mm/s a tick
    commands = 1e3 * np.linalg.norm(np.diff(follow.masters[settle:k, :3], axis=0), axis=1)
    return {
        "update": update,
        "seconds": seconds,
        "fault": st.ctrl.fault_log[0][1] if st.ctrl.fault_log else None,
        "drawing_error_mm": list(drawing_error),
        "surface_mm": float(1e3 * np.mean(np.abs(off))),
        "contour_mm": float(1e3 * np.mean(along)),
        "contour_max_mm": float(1e3 * np.max(along)),
        # the largest change of the fixture's output that a geometry update made in one tick
        "update_jump_mm_s": float(1e3 * jump.max()),
        # ... its median and 99th percentile over the ticks that updated the geometry
        "update_jump_median_mm_s": _pct(1e3 * jump[updated], 50),
        "update_jump_p99_mm_s": _pct(1e3 * jump[updated], 99),
        "updates": int(updated.sum()),
        # the commanded twist's largest and 99.9th-percentile change in one tick (after 1 s)
        "twist_step_max_mm_s": float(steps.max()),
        "twist_step_p999_mm_s": float(np.percentile(steps, 99.9)),
        # ... and the operator's own command's, before the fixture
        "command_step_p999_mm_s": float(np.percentile(commands, 99.9)),
        "camera_frames": state["frames"],
        "registrations_failed": state["failed"],
        "camera_hz_sim": scene.config.rate_hz if update != "none" else 0.0,
        "camera_hz_wall": state["frames"] / state["wall"] if state["wall"] else 0.0,
        "wall_s": wall,
        "series_contour_mm": (1e3 * along).round(4).tolist(),
        "series_surface_mm": (1e3 * off).round(4).tolist(),
    }


def _clearance(scene: VisionScene, st: _Station, follow: _Follower, margin: float) -> dict:
    """The true tip's signed distance from the true breathing tissue at every tick: its
    smallest value, the fraction of ticks inside the margin, and the constraint's counts."""
    k = follow.k
    d = np.empty(k)
    for i in range(k):
        center, r = scene.tissue_state(float(st.tau[i]))
        d[i] = np.linalg.norm(follow.tips[i] - center) - r
    cs = st.ctrl.constraints.status()
    return {
        "tissue_margin_mm": 1e3 * margin,
        "clearance_min_mm": float(1e3 * d.min()),
        "clearance_mean_mm": float(1e3 * d.mean()),
        "inside_margin_fraction": float(np.mean(d < margin)),
        "tissue_bound_fraction": cs["bound_fraction"]["tissue"],
        "qp_failed": cs["failed"],
        "series_clearance_mm": (1e3 * d[::20]).round(4).tolist(),  # 50 Hz, as the others
    }


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else 0.0


def _blend(state: dict, k: int, every: int) -> np.ndarray:
    a = min(max((k - state["k_new"]) / every, 0.0), 1.0)
    return state["c_prev"] + a * (state["c_new"] - state["c_prev"])


def _deviation(scene: VisionScene, P: np.ndarray, tau: np.ndarray):
    """The tips' signed distance (n,) from the true tissue and the distance (n,) of their
    foot points from the drawn path on it, each at its own time."""
    th = np.linspace(0.0, 2 * math.pi, 1500, endpoint=False)
    xy = np.column_stack([SEMI_AXES[0] * np.cos(th), SEMI_AXES[1] * np.sin(th)])
    off = np.empty(len(P))
    along = np.empty(len(P))
    for i, (p, t) in enumerate(zip(P, tau, strict=True)):
        center, r = scene.tissue_state(float(t))
        v = p - center
        nv = np.linalg.norm(v)
        off[i] = nv - r
        foot = center + v * (r / nv)
        path = scene.tissue_point(xy, float(t))
        along[i] = np.min(np.linalg.norm(path - foot, axis=1))
    return off, along
