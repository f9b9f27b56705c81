"""``vfkit bench``: medians of the hot-path operations on this machine.

Each measurement times batches of calls and reports the median batch time per call, so a
noisy neighbour inflates a few batches, not the result. Fixture queries follow a tool
trajectory (consecutive positions 0.02 mm apart, as at 1 kHz and 2 cm/s) within ±5 mm of
the curve, which is how the control loop calls them.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from vfkit.robot import SerialArm

#: key: (target, "max" or "min", unit, description)
TARGETS: dict[str, tuple[float, str, str, str]] = {
    "fk_jacobian_us": (5.0, "max", "µs", "robot.fk + robot.jacobian (PUMA 560)"),
    "plane_filter_us": (10.0, "max", "µs", "PlaneFixture.filter"),
    "curve_filter_us": (10.0, "max", "µs", "CurveFixture.filter, 1,000-point curve"),
    "within_filter_us": (10.0, "max", "µs", "WithinCurveFixture.filter, 1,000-point contour"),
    "curve_filter_100k_us": (20.0, "max", "µs", "CurveFixture.filter, 100,000-point curve"),
    "rr_step_us": (15.0, "max", "µs", "one resolved-rates step"),
    "vector_samples_per_s": (2e6, "min", "1/s", "CurveFixture.filter_many, 1,000 points"),
    "control_tick_us": (15.0, "max", "µs", "controller tick in task space, curve fixture on"),
    "closed_loop_tick_us": (30.0, "max", "µs", "control tick + sensor read + MuJoCo step"),
    "teleop_period_us_p99": (
        1100.0,
        "max",
        "µs",
        "paced loop period p99, a 1 kHz OpenIGTLink master streaming (vfkit master-sim), "
        "the page open in chromium, real-time class when granted",
    ),
    "trace_contour_10k_s": (
        1.0,
        "max",
        "s",
        "vfkit.specify.trace_to_contour of a 10,000-point noisy trace with outliers",
    ),
    "vision_rate_hz": (
        15.0,
        "min",
        "Hz",
        "camera frames per second: render (MuJoCo offscreen) the laser grid and the pointer, "
        "segment both, register the surface (vfkit.vision, 640 x 480)",
    ),
    "study_wall_s": (
        120.0,
        "max",
        "s",
        "the default in-silico study, 180 trials of 30 s at 1 kHz (full run only)",
    ),
    "teleop_missed_per_10s": (
        0.99,
        "max",
        "",
        "missed deadlines per 10 s with that master (fewer than 1)",
    ),
    "hostile_tool_rate_ratio": (
        0.95,
        "min",
        "",
        "ToolToBase a well-behaved OpenIGTLink client receives, over the nominal 250 Hz, while "
        "200 hostile connection attempts (idle, non-reading, byte-at-a-time, flood) arrive",
    ),
    "hostile_status_rate_ratio": (0.95, "min", "", "the same for StationStatus"),
    "hostile_missed_ratio": (
        1.0,
        "max",
        "",
        "missed deadlines per 10 s under that attack over (2 x those without it + 2)",
    ),
    "startup_page_ratio": (
        6.0,
        "max",
        "",
        "warm start of `vfkit station` (a fresh process, kernels cached) until its page answers "
        "(HTTP 200 through the printed token URL), over startup_import_s measured in the same run",
    ),
    "startup_ready_ratio": (8.0, "max", "", "the same until the station says ready"),
    "startup_cold_s": (
        30.0,
        "max",
        "s",
        "first start of `vfkit station` with an empty kernel cache until it says ready: the "
        "kernels compile (full run, or --cold)",
    ),
    "closed_loop_floor_ratio": (
        2.0,
        "max",
        "",
        "closed_loop_tick_us over its floor, measured in the same run: one MuJoCo step of the "
        "plant + Pinocchio's frame Jacobian + its RNEA at the station's state",
    ),
    "run_tick_ratio": (
        1.5,
        "max",
        "",
        "`vfkit run --task curve --vf on` in a fresh process: its loop's wall time per "
        "simulated tick (10 s run, operator and scoring included) over closed_loop_tick_us",
    ),
    "run_startup_ratio": (
        2.5,
        "max",
        "",
        "`vfkit run --task curve --vf on --seconds 1` wall time over startup_import_s",
    ),
    "user_law_filter_ratio": (
        2.0,
        "max",
        "",
        "the tutorial's compiled user fixture (examples/funnel.py FastFunnel).filter over "
        "PlaneFixture.filter, same samples, same run",
    ),
    "constraint_qp_us_p99": (
        100.0,
        "max",
        "µs",
        "the constraint layer's step (rows, check, QP) with a forbidden mesh of 20,480 "
        "triangles and 4 other constraints, the tool against the mesh: p99",
    ),
    "user_law_tick_ratio": (
        2.0,
        "max",
        "",
        "controller tick with FastFunnel on over the tick with the plane fixture on "
        "(interleaved rounds, same run)",
    ),
    "study_tick_ratio": (
        1.3,
        "max",
        "",
        "the default study's wall time x its worker processes per simulated tick, over "
        "closed_loop_tick_us (full run only)",
    ),
}
#: targets that only the full run (not --quick) measures
FULL_ONLY = frozenset({"study_wall_s", "startup_cold_s", "study_tick_ratio"})
#: measured and reported without a target (a shared, non-real-time machine)
REPORTED: dict[str, tuple[str, str]] = {
    "vision_frame_s": ("s", "one such camera frame"),
    "paced_period_us_p50": ("µs", "paced 1 kHz loop for paced_seconds: period median"),
    "paced_period_us_p99": ("µs", "paced 1 kHz loop: period p99"),
    "paced_period_us_max": ("µs", "paced 1 kHz loop: longest period"),
    "paced_missed": ("", "paced 1 kHz loop: ticks started > 1 period late"),
    "paced_late": ("", "paced 1 kHz loop: ticks started > 0.1 period late"),
    "teleop_pose_to_twist_us_p50": ("µs", "MasterPose arrival to the commanded twist using it"),
    "teleop_pose_to_twist_us_p99": ("µs", "the same, p99"),
    "teleop_force_to_message_us_p50": ("µs", "fixture force to the MasterForce message out"),
    "teleop_force_to_message_us_p99": ("µs", "the same, p99"),
    "hostile_baseline_tool_rate_ratio": ("", "ToolToBase ratio with no hostile client"),
    "hostile_baseline_missed_per_10s": ("", "missed deadlines per 10 s with no hostile client"),
    "hostile_missed_per_10s": ("", "missed deadlines per 10 s under the attack"),
    "hostile_refused": ("", "connections refused or closed by the server during the attack"),
    "startup_import_s": (
        "s",
        "a fresh interpreter importing mujoco, pinocchio, numba, numpy and scipy (median)",
    ),
    "startup_page_s": ("s", "warm start of `vfkit station` until its page answers (median)"),
    "startup_ready_s": ("s", "warm start of `vfkit station` until it says ready (median)"),
    "closed_loop_floor_us": ("µs", "the floor: MuJoCo step + frame Jacobian + RNEA (medians)"),
    "constraint_qp_us_p50": ("µs", "the constraint layer's step with that mesh: median"),
    "constraint_mesh_faces": ("", "the triangles of that forbidden mesh"),
    "constraint_mesh_distance_us": ("µs", "one signed distance to that mesh (coal; median)"),
    "constraint_solves_fraction": ("", "of those steps, the fraction that ran the QP"),
    "floor_mujoco_step_us": ("µs", "one MuJoCo step of the plant (median)"),
    "floor_jacobian_us": ("µs", "Pinocchio's computeFrameJacobian at the tool (median)"),
    "floor_rnea_us": ("µs", "Pinocchio's RNEA (median)"),
    "run_tick_us": ("µs", "`vfkit run`'s loop per simulated tick (a fresh process)"),
    "run_startup_s": ("s", "`vfkit run --seconds 1`, wall time"),
    "user_law_filter_us": ("µs", "FastFunnel.filter (the compiled user fixture, median)"),
    "user_python_filter_us": ("µs", "Funnel.filter (the same law with terms in Python)"),
    "user_law_plane_filter_us": ("µs", "PlaneFixture.filter on the same samples"),
    "user_law_tick_us": ("µs", "controller tick, FastFunnel on (median of rounds)"),
    "user_law_plane_tick_us": ("µs", "controller tick, plane fixture on (median of rounds)"),
}
#: what the deps' import time is measured on
DEPS_IMPORT = "import mujoco, pinocchio, numba, numpy, scipy"


def _median_per_call(fn: Callable[[int], None], calls: int, batches: int = 15) -> float:
    """Median over batches of (batch time / calls) in µs; fn(i) makes call i."""
    fn(0)
    out = []
    for _ in range(batches):
        t0 = time.perf_counter_ns()
        for i in range(calls):
            fn(i)
        out.append((time.perf_counter_ns() - t0) / calls / 1e3)
    return float(np.median(out))


def _trajectory(radius: float, center: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """Tool positions circling the contour, ±5 mm radially and ±2 mm off the plane."""
    rng = np.random.default_rng(seed)
    s = np.arange(n) * 2e-5  # 0.02 mm per tick
    th = s / radius
    wob = 0.005 * np.sin(2 * np.pi * s / 0.05 + rng.uniform(0, 6.3))
    r = radius + wob
    z = 0.002 * np.sin(2 * np.pi * s / 0.07)
    return center + np.column_stack([r * np.cos(th), r * np.sin(th), z])


def _circle(n: int, radius: float = 0.05) -> np.ndarray:
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([radius * np.cos(th), radius * np.sin(th), np.zeros(n)])


def run(
    quick: bool = False, progress: Callable[[str], None] | None = None, cold: bool | None = None
) -> dict:
    """Measure every key of :data:`TARGETS` (plus references and context).

    Returns a flat dict of numbers plus ``targets`` (:func:`evaluate`), ``all_met`` and
    ``machine``. ``cold`` (default: not ``quick``) also times first starts with an empty
    kernel cache in a fresh process: ``vfkit station``'s (``startup_cold_s``) and a short
    session's (``cold_start_s``). Warm starts of ``vfkit station`` are timed in every run
    (:func:`startup`).
    """
    cold = (not quick) if cold is None else cold
    from vfkit.robot import puma560

    say = progress or (lambda _m: None)
    calls = 2000 if quick else 20000
    res: dict[str, float | str | dict] = {}
    rng = np.random.default_rng(1)  # one stream, drawn from in this order by the stages

    say("robot kinematics")
    robot = puma560()
    Q = rng.uniform(-1, 1, size=(calls, 6))
    res["fk_jacobian_us"] = _median_per_call(
        lambda i: (robot.fk(Q[i]), robot.jacobian(Q[i])), calls
    )
    res["fk_jacobian_fused_us"] = _median_per_call(lambda i: robot.fk_jacobian(Q[i]), calls)
    fixtures = _bench_fixtures(res, rng, calls, say)
    _bench_resolved_rates(res, robot, calls, say)
    _bench_vectorised(res, fixtures, rng, quick, say)
    _bench_contour_and_camera(res, say)
    _bench_loops(res, calls, quick, say)
    _bench_user_law(res, rng, calls, quick, say)
    _bench_constraints(res, quick, say)
    _bench_teleop(res, quick, say)
    say("reference libraries (raw Pinocchio, Robotics Toolbox)")
    res.update(_references(robot, Q, calls))
    _bench_startup(res, quick, cold, say)
    res["targets"] = evaluate(res)
    res["all_met"] = all(t["met"] for t in res["targets"].values())
    res["machine"] = _machine()
    return res


def _bench_fixtures(
    res: dict, rng: np.random.Generator, calls: int, say: Callable[[str], None]
) -> dict:
    """The seed's fixtures' ``filter`` along a trajectory (and at a contour's centre, its
    costliest place), into ``res``; returns the fixtures by their key."""
    from vfkit.fixtures import CurveFixture, PlaneFixture, WithinCurveFixture
    from vfkit.geometry import Curve, Plane

    say("fixtures")
    plane = Plane([0.0, 0.0, 0.0], [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    c1k = Curve(_circle(1000), closed=True)
    c100k = Curve(_circle(100_000), closed=True)
    P = _trajectory(0.05, np.zeros(3), calls)
    T = rng.normal(scale=0.02, size=(calls, 6))
    fixtures = {
        "plane_filter_us": PlaneFixture(plane),
        "curve_filter_us": CurveFixture(plane, c1k),
        "within_filter_us": WithinCurveFixture(plane, c1k),
        "curve_filter_100k_us": CurveFixture(plane, c100k),
    }
    for key, fx in fixtures.items():
        res[key] = _median_per_call(lambda i, f=fx: f.filter(P[i], T[i]), calls)
    # the costliest place for a round contour: near its centre every boundary point is
    # almost equally far, and the exact closest-point search must look at many of them
    Pc = rng.normal(scale=0.002, size=(calls, 3)) * [1, 1, 0]
    wc = WithinCurveFixture(plane, c1k)
    res["within_filter_centre_us"] = _median_per_call(lambda i: wc.filter(Pc[i], T[i]), calls)
    return fixtures


def _bench_resolved_rates(
    res: dict, robot: SerialArm, calls: int, say: Callable[[str], None]
) -> None:
    """One resolved-rates step of ``robot`` towards a pose nearby, into ``res``."""
    from vfkit.robot import RRParams, rr_step

    say("resolved rates")
    q0 = np.array([0.0, 0.3, 0.2, 0.1, 0.4, 0.1])
    Td = robot.fk(q0 + 0.05)
    prm = RRParams().packed()
    res["rr_step_us"] = _median_per_call(lambda i: rr_step(robot, q0, Td, 1e-3, _prm=prm), calls)


def _bench_vectorised(
    res: dict, fixtures: dict, rng: np.random.Generator, quick: bool, say: Callable[[str], None]
) -> None:
    """Samples per second of ``filter_many`` (the seed's laws, and a primitive on the generic
    law through ``terms_many``), into ``res``."""
    from vfkit.fixtures import LineFixture  # a primitive on the generic law, via terms_many

    say("vectorised evaluation")
    n = 20_000 if quick else 200_000
    Pv = _trajectory(0.05, np.zeros(3), n)
    Tv = rng.normal(scale=0.02, size=(n, 6))
    rates = {}
    for name, fx in (
        ("plane", fixtures["plane_filter_us"]),
        ("curve", fixtures["curve_filter_us"]),
        ("within", fixtures["within_filter_us"]),
        ("line", LineFixture([0.0, 0.0, 0.0], [1.0, 1.0, 0.0])),
    ):
        fx.filter_many(Pv[:100], Tv[:100])
        best = []
        for _ in range(3 if quick else 7):
            t0 = time.perf_counter()
            fx.filter_many(Pv, Tv)
            best.append(n / (time.perf_counter() - t0))
        rates[name] = float(np.median(best))
    res["vector_samples_per_s"] = rates["curve"]
    res["vector_samples_per_s_line_terms_many"] = rates["line"]
    res["vector_samples_per_s_plane"] = rates["plane"]
    res["vector_samples_per_s_within"] = rates["within"]


def _bench_contour_and_camera(res: dict, say: Callable[[str], None]) -> None:
    """A 10,000-point trace to a contour and one camera frame (0 Hz where nothing can
    render offscreen), into ``res``."""
    say("trace to contour (10,000 points)")
    res.update(_trace_contour())
    say("camera frame (render, segment, register)")
    from vfkit.experiments.camera import bench_frame

    try:
        res.update(bench_frame())
    except Exception as e:  # noqa: BLE001 - no offscreen OpenGL here: the key is not met
        say(f"  the camera could not render: {type(e).__name__}: {e}")
        res.update({"vision_frame_s": float("nan"), "vision_rate_hz": 0.0})


def _bench_loops(res: dict, calls: int, quick: bool, say: Callable[[str], None]) -> None:
    """The closed loop and its floor, ``vfkit run`` in fresh processes, the paced loop and,
    in a full run, the default study, into ``res``."""
    say("closed loop, and its floor (MuJoCo step + frame Jacobian + RNEA)")
    res.update(_closed_loop(seconds=2.0 if quick else 10.0))
    res.update(_floor(calls))
    res["closed_loop_floor_ratio"] = res["closed_loop_tick_us"] / res["closed_loop_floor_us"]
    say("`vfkit run` in fresh processes (1 s and 10 s runs)")
    res.update(_run_cost(repeats=1 if quick else 3))
    res["run_tick_ratio"] = res["run_tick_us"] / res["closed_loop_tick_us"]
    say(f"paced 1 kHz loop ({3 if quick else 60} s)")
    res.update(_paced(seconds=3.0 if quick else 60.0))
    if not quick:
        say("the default in-silico study (6 users x 3 tasks x (5 + 5) trials of 30 s)")
        res.update(_study())


def _funnel_module():
    """examples/funnel.py (the tutorial's fixture) beside the package's sources, imported."""
    from pathlib import Path

    from vfkit.plugins import import_plugin

    path = Path(__file__).resolve().parents[2] / "examples" / "funnel.py"
    if not path.is_file():
        raise RuntimeError(f"{path} not found: the user-law keys need vfkit's source tree")
    return sys.modules[import_plugin(str(path))]


def _bench_constraints(res: dict, quick: bool, say: Callable[[str], None]) -> None:
    """The constraint layer's step (rows of every constraint, the check of q̇₀ and, where
    it breaks a row, the QP) with a 20,480-triangle forbidden mesh, two spheres, a
    half-space and the joint limits, the tool pressed against the mesh; into ``res``."""
    import trimesh

    from vfkit.control.collision import forbidden_mesh
    from vfkit.control.constraints import ConstraintLayer
    from vfkit.fixtures.constraints import (
        ForbiddenHalfspace,
        ForbiddenSphere,
        JointLimits,
        ToolState,
    )
    from vfkit.station import Q_START, station_arm

    say("constraint layer (mesh of 20,480 triangles + 4 constraints)")
    arm = station_arm()
    T, J = arm.fk_jacobian(Q_START)
    tip, R = T[:3, 3], T[:3, :3]
    st = ToolState(Q_START.copy(), tip.copy(), R.copy(), J, tip - 0.1 * R[:, 2])
    ball = trimesh.creation.icosphere(subdivisions=5, radius=0.02)
    mesh = forbidden_mesh(ball.vertices + tip + [0.0, 0.0, -0.0215], ball.faces)
    cons = {
        "mesh": mesh,
        "a": ForbiddenSphere(tip + [0.05, 0.0, 0.0], 0.01),
        "b": ForbiddenSphere(tip + [0.0, 0.05, 0.0], 0.01),
        "floor": ForbiddenHalfspace(tip - [0.0, 0.0, 0.05], [0.0, 0.0, 1.0]),
        "limits": JointLimits(arm.q_min, arm.q_max, arm.qd_max),
    }
    layer = ConstraintLayer(cons)
    layer.active = list(cons)
    qd_down = np.linalg.lstsq(J, np.array([0.0, 0.01, -0.02, 0.0, 0.0, 0.0]), rcond=None)[0]
    n = 500 if quick else 3000
    ts = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        layer.solve(st, qd_down)
        ts[i] = time.perf_counter() - t0
    res["constraint_qp_us_p50"] = 1e6 * float(np.median(ts))
    res["constraint_qp_us_p99"] = 1e6 * float(np.percentile(ts, 99))
    res["constraint_solves_fraction"] = layer.solves / max(layer.ticks, 1)
    res["constraint_mesh_faces"] = len(mesh.faces)
    res["constraint_mesh_distance_us"] = _median_per_call(
        lambda i: mesh.distance(tip + [0.0, 0.001 * (i % 7), 0.0]), 200 if quick else 2000
    )


def _bench_user_law(
    res: dict, rng: np.random.Generator, calls: int, quick: bool, say: Callable[[str], None]
) -> None:
    """The tutorial's funnel, compiled and in Python, against the plane law: per filter call
    on the same samples, and in the controller tick (rounds interleaved), into ``res``."""
    from vfkit.fixtures import PlaneFixture
    from vfkit.geometry import Plane

    say("a compiled user fixture (examples/funnel.py) against the plane law")
    funnel = _funnel_module()
    geo = dict(entry=[0.0, 0.0, 0.05], axis=[0.0, 0.0, -1.0], depth=0.1)
    fast, slow = funnel.FastFunnel(**geo), funnel.Funnel(**geo)
    plane = PlaneFixture(Plane([0.0, 0.0, 0.0], [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]))
    P = rng.normal(scale=0.01, size=(calls, 3))
    T = rng.normal(scale=0.02, size=(calls, 6))
    # interleaved, so that a noisy machine slows both alike
    a, b = [], []
    for _ in range(3):
        a.append(_median_per_call(lambda i: fast.filter(P[i], T[i]), calls // 3))
        b.append(_median_per_call(lambda i: plane.filter(P[i], T[i]), calls // 3))
    res["user_law_filter_us"], res["user_law_plane_filter_us"] = min(a), min(b)
    res["user_law_filter_ratio"] = min(a) / min(b)
    res["user_python_filter_us"] = _median_per_call(lambda i: slow.filter(P[i], T[i]), calls // 10)
    res.update(_user_law_ticks(funnel, seconds=0.5 if quick else 2.0))
    res["user_law_tick_ratio"] = res["user_law_tick_us"] / res["user_law_plane_tick_us"]


def _user_law_ticks(funnel, seconds: float) -> dict:
    """Medians of the controller tick with FastFunnel and with the plane fixture on, in
    alternating rounds on one station (the funnel's axis through the tool, down)."""
    runner = _station(paced=False)
    ctrl = runner.controller
    tip = runner.plant.tip()
    fx = funnel.FastFunnel(entry=tip + [0.0, 0.0, 0.02], axis=[0.0, 0.0, -1.0], depth=0.1)
    ctrl.fixture_off()
    d = ctrl.set_fixtures({**ctrl.fixtures, "funnel": fx})
    if not d.ok:
        raise RuntimeError(d.reason)
    rounds: dict[str, list[float]] = {"funnel": [], "plane": []}
    for _ in range(4):
        for name in rounds:
            ctrl.fixture_off()
            if not ctrl.fixture_on(name).ok:
                raise RuntimeError(f"fixture {name} refused")
            stats = runner.run(seconds / 4)
            rounds[name].append(float(np.median(stats.control_us)))
    return {
        "user_law_tick_us": float(np.median(rounds["funnel"])),
        "user_law_plane_tick_us": float(np.median(rounds["plane"])),
    }


def _bench_teleop(res: dict, quick: bool, say: Callable[[str], None]) -> None:
    """Teleoperation through OpenIGTLink with the page open (and, in a full run, without
    real-time scheduling), then under hostile connection attempts, into ``res``."""
    secs = 3.0 if quick else 30.0
    say(f"teleoperation: 1 kHz OpenIGTLink master, the page open in chromium ({secs:g} s)")
    res.update(_teleop(seconds=secs))
    if not quick:
        say(f"the same without real-time scheduling ({secs:g} s)")
        res.update(_teleop(seconds=secs, realtime=False, prefix="teleop_normal"))
    secs = 2.0 if quick else 10.0
    say(f"OpenIGTLink under attack: 200 hostile connection attempts ({secs:g} s, and without)")
    res.update(_hostile(seconds=secs))


def _bench_startup(res: dict, quick: bool, cold: bool, say: Callable[[str], None]) -> None:
    """``vfkit station``'s start-up (first and warm starts, the deps' import beside them),
    the ratios over the earlier measurements, and a cold session start, into ``res``."""
    say(
        "vfkit station start-up: "
        + ("first start (empty kernel cache), then " if cold else "")
        + "warm starts, the deps' import beside them"
    )
    res.update(startup(cold=cold, warm_runs=1 if quick else 3, import_runs=3 if quick else 5))
    res["run_startup_ratio"] = res["run_startup_s"] / res["startup_import_s"]
    if "study_wall_s" in res:  # per simulated tick per worker, over the closed loop's tick
        per_tick = res["study_wall_s"] * res["study_workers"] / res["study_ticks"]
        res["study_tick_ratio"] = 1e6 * per_tick / res["closed_loop_tick_us"]
    if cold:
        say("cold start (empty kernel cache, fresh process)")
        res.update(_cold_start())


def evaluate(res: dict) -> dict[str, dict]:
    """Each target key's target, direction, unit and whether ``res`` meets it."""
    out = {}
    for key, (target, kind, unit, _what) in TARGETS.items():
        if key in FULL_ONLY and key not in res:
            continue  # measured by the full run only
        v = float(res[key])
        met = v <= target if kind == "max" else v >= target
        out[key] = {"value": v, "target": target, "kind": kind, "unit": unit, "met": bool(met)}
    return out


def _station(paced: bool):
    """A station in task space with the curve fixture on and a constant master twist."""
    from vfkit.control import Controller
    from vfkit.scene import packaged_scene as seed_scene
    from vfkit.sim import PlantConfig, PumaPlant
    from vfkit.station import Q_START, LoopRunner, station_arm
    from vfkit.station.session import start_task_space

    scene = seed_scene()
    plant = PumaPlant(PlantConfig(), q0=Q_START)
    ctrl = Controller(station_arm(), fixtures=scene.fixtures)
    start_task_space(plant, ctrl, ctrl.arm.fk(Q_START)[:3, 3] + [0.05, 0.0, 0.0])
    ctrl.fixture_on("curve")
    twist = np.array([0.0, 0.01, -0.002, 0.0, 0.0, 0.0])
    return LoopRunner(plant, ctrl, source=lambda t, c: twist, paced=paced)


def _closed_loop(seconds: float) -> dict:
    """Medians of the controller tick and of the whole tick (read + control + step)."""
    stats = _station(paced=False).run(seconds)
    return {
        "control_tick_us": float(np.median(stats.control_us)),
        "closed_loop_tick_us": float(np.median(stats.tick_us)),
        "closed_loop_realtime_factor": stats.realtime_factor,
    }


def _floor(calls: int) -> dict:
    """The closed loop's floor at the station's state (task space, curve fixture on): one
    MuJoCo step of the plant (on a copy of its data), Pinocchio's frame Jacobian at the
    tool and its RNEA, each the median per call."""
    import mujoco
    import pinocchio as pin

    runner = _station(paced=False)
    runner.run(0.05)
    plant, arm = runner.plant, runner.controller.arm
    d = mujoco.MjData(plant.model)
    mujoco.mj_copyData(d, plant.model, plant.data)
    q = np.array(plant.data.qpos[:6], dtype=float)
    qd = np.array(plant.data.qvel[:6], dtype=float)
    a = np.zeros(6)
    step = _median_per_call(lambda i: mujoco.mj_step(plant.model, d), calls)
    fid, frame = arm.tool_frame_id, pin.LOCAL_WORLD_ALIGNED  # as SerialArm.fk_jacobian
    jac = _median_per_call(
        lambda i: pin.computeFrameJacobian(arm.model, arm.data, q, fid, frame), calls
    )
    rnea = _median_per_call(lambda i: pin.rnea(arm.model, arm.data, q, qd, a), calls)
    return {
        "floor_mujoco_step_us": step,
        "floor_jacobian_us": jac,
        "floor_rnea_us": rnea,
        "closed_loop_floor_us": step + jac + rnea,
    }


def _run_cost(repeats: int) -> dict:
    """`vfkit run --task curve --vf on` in a fresh process, warm kernel cache: the wall time
    of a 1 s run (start-up, the fastest of ``repeats``), and the wall time per simulated
    tick of a 10 s run's loop, operator and scoring included (its ``realtime_factor``, the
    median of ``repeats``; the difference of two wall times would be lost in start-up's
    jitter on a shared machine)."""
    import json
    import sys

    def run(seconds: float) -> tuple[float, dict]:
        cmd = [sys.executable, "-m", "vfkit.cli", "run", "--task", "curve", "--vf", "on"]
        t0 = time.perf_counter()
        r = subprocess.run(
            [*cmd, "--seconds", f"{seconds:g}", "--json"],
            check=True,
            capture_output=True,
            text=True,
        )
        return time.perf_counter() - t0, json.loads(r.stdout)

    run(1.0)  # fills the kernel cache if this is its first use
    short = min(run(1.0)[0] for _ in range(repeats))
    ticks = [1e3 / run(10.0)[1]["realtime_factor"] for _ in range(repeats)]  # µs per tick
    return {"run_startup_s": short, "run_tick_us": float(np.median(ticks))}


def _paced(seconds: float) -> dict:
    """Period statistics of the loop paced to 1 kHz on the wall clock."""
    stats = _station(paced=True).run(seconds)
    per = stats.period_us
    return {
        "paced_period_us_p50": float(np.percentile(per, 50)),
        "paced_period_us_p99": float(np.percentile(per, 99)),
        "paced_period_us_max": float(per.max()),
        "paced_missed": float(stats.missed),
        "paced_late": float(stats.late),
        "paced_seconds": seconds,
    }


def _references(robot, Q: np.ndarray, calls: int) -> dict:
    """FK + Jacobian of the same PUMA 560 by raw Pinocchio (the calls vfkit wraps) and, when
    installed, by the Robotics Toolbox for Python: its ETS model's fastest path
    (``ets().eval`` + ``ets().jacob0``, compiled), its robot-level ``fkine`` + ``jacob0``,
    and its DH model (pure Python)."""
    import pinocchio as pin

    model, data, fid = robot.model, robot.model.createData(), robot.tool_frame_id
    lwa = pin.LOCAL_WORLD_ALIGNED

    def raw(i: int) -> None:
        pin.computeFrameJacobian(model, data, Q[i], fid, lwa)
        data.oMf[fid].homogeneous  # noqa: B018 (the pose, as vfkit returns it)

    out = {"pinocchio_fk_jacobian_us": _median_per_call(raw, calls)}
    try:
        import roboticstoolbox as rtb  # type: ignore[import-not-found]
    except Exception:
        return out
    ets_robot = rtb.models.ETS.Puma560()
    ets = ets_robot.ets()
    dh = rtb.models.DH.Puma560()
    n = max(200, calls // 10)
    out["rtb_ets_fk_jacobian_us"] = _median_per_call(
        lambda i: (ets.eval(Q[i]), ets.jacob0(Q[i])), n
    )
    out["rtb_ets_robot_fkine_jacob0_us"] = _median_per_call(
        lambda i: (ets_robot.fkine(Q[i]), ets_robot.jacob0(Q[i])), n
    )
    out["rtb_dh_fkine_jacob0_us"] = _median_per_call(
        lambda i: (dh.fkine(Q[i]), dh.jacob0(Q[i])), max(100, n // 10)
    )
    return out


def _trace_contour() -> dict:
    """Median time of trace → contour for a 10,000-point drawing: a 4 × 2.5 cm ellipse on a
    tilted plane, 0.3 mm noise, 2 % outliers, uneven speed, 10 % overlap."""
    from vfkit.specify import trace_to_contour

    rng = np.random.default_rng(0)
    n = 10_000
    u = np.linspace(0.0, 1.1, n)
    u = u + 0.03 * np.sin(6 * np.pi * u)
    th = 2 * np.pi * u
    c, s = np.cos(0.3), np.sin(0.3)
    xy = np.column_stack([0.04 * np.cos(th), 0.025 * np.sin(th)])
    P = np.column_stack([xy[:, 0], c * xy[:, 1], -s * xy[:, 1]]) + [0.52, -0.15, 0.40]
    P += rng.normal(0.0, 0.3e-3, P.shape)
    k = rng.choice(n, n // 50, replace=False)
    P[k] += rng.normal(0.0, 0.01, (len(k), 3))
    times = []
    for _ in range(7):
        t0 = time.perf_counter()
        trace_to_contour(P)
        times.append(time.perf_counter() - t0)
    return {"trace_contour_10k_s": float(np.median(times))}


def _study() -> dict:
    """Wall time of the default in-silico study (``vfkit study`` with its defaults) on the
    local cores, in a fresh folder."""
    import tempfile

    from vfkit.study.protocol import StudyConfig, run_study

    cfg = StudyConfig()
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        res = run_study(cfg, d)
        wall = time.perf_counter() - t0
    return {
        "study_wall_s": wall,
        "study_trials": len(res["trials"]),
        "study_ticks": len(res["trials"]) * round(cfg.seconds * 1000.0),  # at 1 kHz
        "study_workers": os.cpu_count(),
    }


def _open_page(url: str):
    """A headless Debian chromium showing ``url`` (software WebGL), or None when Playwright
    or chromium is missing. Returns a function that closes it."""
    from vfkit.station.chromium import CHROMIUM_ARGS, chromium_path

    exe = chromium_path()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return None
    if exe is None:
        return None
    pw = sync_playwright().start()
    browser = pw.chromium.launch(executable_path=exe, args=list(CHROMIUM_ARGS))
    tab = browser.new_page(viewport={"width": 1280, "height": 800})
    tab.goto(url)
    tab.get_by_role("button", name="Emergency stop").wait_for(timeout=60_000)

    def close() -> None:
        browser.close()
        pw.stop()

    return close


def _teleop(
    seconds: float, page: bool = True, realtime: bool | str = "auto", prefix: str = "teleop"
) -> dict:
    """The live station's paced loop while ``vfkit master-sim`` streams MasterPose at 1 kHz
    from another process on loopback, force feedback and status streamed back at 250 Hz,
    and (``page``) the station page served from its own process and open in a headless
    chromium on this machine. ``realtime`` as :meth:`LiveStation.run` (``vfkit station``'s
    default is "auto")."""
    import sys

    from vfkit.station.live import LiveStation

    st = LiveStation("curve", vf=True)
    close_page, shown, proc = None, "none", None
    try:
        net = st.serve_igtl(port=0, rate=250.0)
        if page:
            pp = st.serve_page(port=0)
            close_page = _open_page(pp.url)
            shown = "served, no browser (chromium missing)" if close_page is None else "chromium"
        cmd = [sys.executable, "-m", "vfkit", "master-sim", "--port", str(net.port)]
        # it streams until stopped below: its start-up (imports, engage) varies with the load
        cmd += ["--rate", "1000", "--seconds", f"{seconds + 60.0:g}", "--json"]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        t0 = time.monotonic()
        while net.connected == 0 or st.link.accepted < 100:  # streaming has begun
            if time.monotonic() - t0 > 60 or proc.poll() is not None:
                raise RuntimeError("the master-sim process did not start streaming")
            st.run(0.05)
        st.periods_us.clear()
        st.missed = 0
        st.link.latency.clear()
        st.force_latency.clear()
        st.run(seconds, realtime=realtime)
    finally:
        if close_page is not None:
            close_page()
        st.close()
        if proc is not None:
            proc.terminate()
            proc.communicate(timeout=30)
    t = st.timing()
    out = {
        "period_us_p99": t["period_us_p99"],
        "missed_per_10s": 10.0 * t["missed_deadlines"] / seconds,
        "pose_to_twist_us_p50": t["pose_to_twist_us_p50"],
        "pose_to_twist_us_p99": t["pose_to_twist_us_p99"],
        "force_to_message_us_p50": t["force_to_message_us_p50"],
        "force_to_message_us_p99": t["force_to_message_us_p99"],
        "seconds": seconds,
        "page": shown,
        "realtime": st.realtime,
    }
    return {f"{prefix}_{k}": v for k, v in out.items()}


def hostile_clients(port: int, seconds: float, n: int = 200) -> dict:
    """``n`` hostile connection attempts on ``127.0.0.1:port`` spread over ``seconds``: idle
    sockets, clients that say Hello and never read (4 KiB receive buffer), byte-at-a-time
    headers, and connect-and-close floods, in the proportions 4 : 3 : 2 : 1. Each holds its
    socket until the server closes it or the time is up. Returns what happened."""
    import socket
    import struct

    from vfkit.teleop.igtl import text_message

    kinds = ["idle"] * 4 + ["lazy"] * 3 + ["loris"] * 2 + ["flood"]
    socks: list[tuple[str, socket.socket]] = []
    header = struct.pack(">H12s20sIIQQ", 1, b"STRING", b"MasterPose", 0, 0, 10, 0)
    t0 = time.monotonic()
    made = failed = 0
    sent_bytes: dict[int, int] = {}
    while time.monotonic() - t0 < seconds:
        due = min(n, int(n * (time.monotonic() - t0) / (0.8 * seconds)) + 1)
        while made < due:
            kind = kinds[made % len(kinds)]
            made += 1
            try:
                s = socket.socket()
                if kind == "lazy":
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
                s.settimeout(1.0)
                s.connect(("127.0.0.1", port))
                s.setblocking(False)
                if kind == "lazy":
                    s.send(text_message("Hello", "I never read"))
                if kind == "flood":
                    s.close()
                    continue
                socks.append((kind, s))
            except OSError:
                failed += 1
        for kind, s in socks:  # the byte-at-a-time clients go on, a byte every 0.3 s
            if kind == "loris":
                k = sent_bytes.get(id(s), 0)
                if k < len(header) and (time.monotonic() - t0) > 0.3 * k:
                    try:
                        s.send(header[k : k + 1])
                        sent_bytes[id(s)] = k + 1
                    except OSError:
                        sent_bytes[id(s)] = len(header)
        time.sleep(0.01)
    closed = 0
    for _, s in socks:
        try:
            closed += s.recv(1, socket.MSG_PEEK) == b""
        except BlockingIOError:
            pass
        except OSError:
            closed += 1
        s.close()
    return {"attempts": made, "connect_failed": failed, "closed_by_server": closed}


def counting_client(port: int, start: float, seconds: float) -> dict:
    """A well-behaved OpenIGTLink client on ``127.0.0.1:port``: counts ``ToolToBase`` and
    ``StationStatus`` arriving between ``start`` and ``start + seconds`` s after it
    connected; returns the rates (1/s)."""
    from vfkit.teleop.igtl import IGTLClient

    counts = {"ToolToBase": 0, "StationStatus": 0}
    t0 = time.monotonic()

    def count(msg) -> None:
        if msg.device_name in counts and start <= time.monotonic() - t0 < start + seconds:
            counts[msg.device_name] += 1

    cli = IGTLClient(port=port, on_message=count)
    time.sleep(start + seconds + 0.2)
    cli.close()
    return {k: v / seconds for k, v in counts.items()}


def _hostile(seconds: float) -> dict:
    """A well-behaved OpenIGTLink client's stream rates and the loop's missed deadlines,
    without and then with :func:`hostile_clients` attached; the client, the attacker and
    OpenIGTLink each in a process of its own, the loop as ``vfkit station`` runs it."""
    import sys

    from vfkit.station.live import LiveStation

    rate = 250.0
    out = {}

    def spawn(code: str):
        return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)

    def result(proc) -> dict:
        return json.loads(proc.communicate(timeout=120)[0].strip().splitlines()[-1])

    for attack in (False, True):
        st = LiveStation("curve", vf=True)
        procs = []
        try:
            net = st.serve_igtl(port=0, rate=rate)
            st.run(0.5)
            head = "import json; from vfkit.bench import "
            client = spawn(
                f"{head}counting_client; print(json.dumps(counting_client({net.port}, 2.0, "
                f"{seconds!r})))"
            )
            procs.append(client)
            if attack:
                procs.append(
                    spawn(
                        f"{head}hostile_clients; import time; time.sleep(1.5); "
                        f"print(json.dumps(hostile_clients({net.port}, {seconds!r})))"
                    )
                )
            st.run(2.0)  # the interpreters start, the client connects, the attack begins
            st.periods_us.clear()
            st.missed = 0
            st.run(seconds, realtime="auto")
            got = {k: v / rate for k, v in result(client).items()}
            missed = 10.0 * st.missed / seconds
            if attack:
                rep = result(procs[1])
                dropped = st.dropped()
                out["hostile_refused"] = int(
                    sum(v for k, v in dropped.items() if k.startswith(("refused", "closed")))
                )
                out["hostile_attempts"] = rep["attempts"]
                out["hostile_tool_rate_ratio"] = got["ToolToBase"]
                out["hostile_status_rate_ratio"] = got["StationStatus"]
                out["hostile_missed_per_10s"] = missed
            else:
                out["hostile_baseline_tool_rate_ratio"] = got["ToolToBase"]
                out["hostile_baseline_missed_per_10s"] = missed
        finally:
            st.close()
            for p in procs:
                if p.poll() is None:
                    p.kill()
    out["hostile_missed_ratio"] = out["hostile_missed_per_10s"] / (
        2.0 * out["hostile_baseline_missed_per_10s"] + 2.0
    )
    return out


_COLD_PROBE = """
import time
t0 = time.perf_counter()
from vfkit.station import run_task
run_task("within", True, 0.05)
print(time.perf_counter() - t0)
"""


def _cold_start() -> dict:
    """Seconds from a fresh interpreter to a finished 50 ms within-task session, first with
    an empty kernel cache (every kernel compiles), then again with the cache it filled."""
    import sys
    import tempfile

    out = {}
    with tempfile.TemporaryDirectory(prefix="vfkit-cold-") as d:
        env = {**os.environ, "VFKIT_CACHE_DIR": d}
        for key in ("cold_start_s", "warm_start_s"):
            r = subprocess.run(
                [sys.executable, "-c", _COLD_PROBE], capture_output=True, text=True, env=env
            )
            if r.returncode != 0:
                raise RuntimeError(f"cold-start probe failed: {r.stderr.strip()[-500:]}")
            out[key] = float(r.stdout.strip().splitlines()[-1])
    return out


def deps_import_s(runs: int = 5) -> float:
    """Median seconds for a fresh interpreter to run :data:`DEPS_IMPORT` (start included)."""
    import sys

    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", DEPS_IMPORT], check=True, capture_output=True)
        out.append(time.perf_counter() - t0)
    return float(np.median(out))


def station_start(cache_dir: str | None = None, timeout: float = 600.0) -> dict:
    """Start ``vfkit station`` (page and OpenIGTLink on free ports) in a fresh process and
    stop it once ready: ``page_s`` until its page answers HTTP 200 through the printed token
    URL, ``ready_s`` until it says ready, and whether kernels compiled before (``compiled``).
    ``cache_dir``: its VFKIT_CACHE_DIR (None: the user's own)."""
    import http.cookiejar
    import queue
    import sys
    import threading
    import urllib.request

    env = dict(os.environ)
    if cache_dir is not None:
        env["VFKIT_CACHE_DIR"] = cache_dir
    cmd = [sys.executable, "-m", "vfkit.cli", "station", "--port", "0", "--igtl-port", "0"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [*cmd, "--seconds", "3600"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    lines: queue.SimpleQueue = queue.SimpleQueue()

    def pump(stream) -> None:
        for line in stream:
            lines.put(line)

    for stream in (proc.stdout, proc.stderr):
        threading.Thread(target=pump, args=(stream,), daemon=True).start()
    jar = urllib.request.HTTPCookieProcessor(http.cookiejar.CookieJar())
    opener = urllib.request.build_opener(jar)
    url, page_s, ready_s, compiled, said = None, None, None, False, []
    try:
        while page_s is None or ready_s is None:
            if time.perf_counter() - t0 > timeout or proc.poll() is not None:
                raise RuntimeError(f"vfkit station did not start: {''.join(said)[-800:]}")
            try:
                line = lines.get(timeout=0.01)
                said.append(line)
                if line.startswith("station page: ") and url is None:
                    url = line.split(": ", 1)[1].strip()
                if "station ready" in line and ready_s is None:
                    ready_s = time.perf_counter() - t0
                if "compiling numerical kernels" in line and ready_s is None:
                    compiled = True
            except queue.Empty:
                pass
            if url is not None and page_s is None:
                try:
                    with opener.open(url, timeout=2.0) as r:
                        if r.status == 200:
                            page_s = time.perf_counter() - t0
                except OSError:
                    pass  # not answering yet
    finally:
        proc.terminate()  # as a service manager stops it
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    return {"page_s": page_s, "ready_s": ready_s, "compiled": compiled}


def startup(cold: bool = True, warm_runs: int = 3, import_runs: int = 5) -> dict:
    """Start-up of ``vfkit station``: with ``cold``, a first start into an empty kernel cache
    (``startup_cold_s``, ``startup_cold_page_s``) and warm starts in the cache it filled;
    otherwise warm starts in the user's cache (a start that compiled is run again, up to
    three times more). Warm values are medians over ``warm_runs``; the deps' import time is
    measured before and after them, the ratios are over its median."""
    import tempfile

    out: dict[str, float] = {}
    imports = [deps_import_s(import_runs)]
    with tempfile.TemporaryDirectory(prefix="vfkit-startup-") as d:
        cache = None
        if cold:
            cache = d
            first = station_start(cache)
            out["startup_cold_s"] = first["ready_s"]
            out["startup_cold_page_s"] = first["page_s"]
        runs: list[dict] = []
        retries = 3
        while len(runs) < warm_runs:
            r = station_start(cache)
            if r["compiled"] and retries > 0:
                retries -= 1  # the cache was not full yet: this one was no warm start
                continue
            runs.append(r)
    imports.append(deps_import_s(import_runs))
    imp = float(np.median(imports))
    page = float(np.median([r["page_s"] for r in runs]))
    ready = float(np.median([r["ready_s"] for r in runs]))
    out.update(
        startup_import_s=imp,
        startup_page_s=page,
        startup_ready_s=ready,
        startup_page_ratio=page / imp,
        startup_ready_ratio=ready / imp,
    )
    return out


def _git(*args: str) -> str:
    """``git ARGS`` in this package's folder: its output, stripped (OSError without git,
    CalledProcessError outside a checkout)."""
    return subprocess.run(
        ["git", *args],
        capture_output=True,
        text=True,
        check=True,
        cwd=os.path.dirname(__file__),
    ).stdout.strip()


def _commit() -> str:
    """The checkout's short commit, ``+dirty`` with changes to tracked files ("unknown"
    outside a checkout)."""
    commit = "unknown"
    try:
        commit = _git("rev-parse", "--short", "HEAD")
        if _git("status", "--porcelain", "--untracked-files=no"):
            commit += "+dirty"
    except (OSError, subprocess.CalledProcessError):
        pass
    return commit


def _machine() -> dict:
    commit = _commit()
    from importlib import metadata

    deps = {}
    names = ["numpy", "scipy", "pin", "mujoco", "numba", "pydantic", "matplotlib"]
    try:
        for req in metadata.requires("vfkit") or []:
            name = req.split(";")[0].split("[")[0]
            for sep in "<>=!~ ":
                name = name.split(sep)[0]
            if name and name not in names and "extra ==" not in req:
                names.append(name)
    except metadata.PackageNotFoundError:
        pass
    for name in [*names, "roboticstoolbox-python", "spatialmath-python"]:
        try:
            deps[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            deps[name] = "not installed"
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    from vfkit import __version__

    return {
        "commit": commit,
        "vfkit": __version__,
        "python": platform.python_version(),
        "os": platform.platform(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        **deps,
    }


def report(res: dict) -> str:
    """Human-readable table with targets and whether each is met."""
    lines = [f"{'key':30} {'value':>12}  {'target':>12}  met  what"]
    for key, t in evaluate(res).items():
        _, kind, unit, what = TARGETS[key]
        v, target = t["value"], t["target"]
        sign = "≤" if kind == "max" else "≥"
        val = f"{v:,.2f}" if v < 1e4 else f"{v:,.0f}"
        tgt = f"{sign} {target:,.0f}" if target >= 100 else f"{sign} {target:g}"
        met = "yes" if t["met"] else "NO "
        lines.append(f"{key:30} {val:>12}  {tgt:>12}  {met}  {what} ({unit})")
    for k, (unit, what) in REPORTED.items():
        lines.append(f"{k:30} {float(res[k]):>12,.2f}  {'':>12}  {'':3}  {what} ({unit})")
    skip = {"machine", "targets", "all_met"}
    extra = [k for k in res if k not in TARGETS and k not in REPORTED and k not in skip]
    for k in extra:
        lines.append(f"{k:30} {float(res[k]):>12,.2f}")
    lines.append(
        "all targets met"
        if all(t["met"] for t in evaluate(res).values())
        else "SOME TARGETS MISSED"
    )
    m = res.get("machine", {})
    lines.append(f"machine: {json.dumps(m)}")
    return "\n".join(lines)
