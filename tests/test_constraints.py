"""Hard constraints composed with the fixtures (docs/constraints.md), measured on the
simulator's true tool tip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vfkit.control import Controller
from vfkit.control.collision import MeshDistance, forbidden_mesh
from vfkit.control.constraints import ConstraintLayer
from vfkit.fixtures.constraints import (
    ForbiddenHalfspace,
    ForbiddenSphere,
    JointLimits,
    ToolState,
)
from vfkit.scene import SceneError, load_scene, loads_scene, packaged_scene
from vfkit.sim import PlantConfig, PumaPlant
from vfkit.station import Q_START, LoopRunner, ScriptedOperator, station_arm
from vfkit.station.session import run_task, start_task_space

SEED_TOML = (Path(__file__).parents[1] / "src/vfkit/scenes/seed_tasks.toml").read_text()


def _obstacles(tmp_path: Path) -> tuple[Path, np.ndarray, np.ndarray]:
    """The seed scene with a 1 cm forbidden sphere and a 2 cm forbidden box mesh (an STL)
    on the curve task's circle, where the scripted operator's reference is at 2 s and 4.5 s."""
    import trimesh

    sc = packaged_scene()
    op = ScriptedOperator("curve", sc.planes["table"], sc.curves["circle"], seed=0, dt=1e-3)
    ball, box = op.reference(2.0), op.reference(4.5)
    trimesh.creation.box(extents=(0.02, 0.02, 0.02)).apply_translation(box).export(
        tmp_path / "box.stl"
    )
    text = SEED_TOML + (
        '\n[constraints.ball]\ntype = "forbidden_sphere"\n'
        f"center = [{float(ball[0])!r}, {float(ball[1])!r}, {float(ball[2])!r}]\nradius = 0.01\n"
        '\n[constraints.box]\ntype = "forbidden_mesh"\nfile = "box.stl"\n'
    )
    (tmp_path / "scene.toml").write_text(text)
    return tmp_path / "scene.toml", ball, box


def test_forbidden_regions_keep_the_true_tip_out_and_the_tool_rejoins_the_curve(tmp_path):
    """The curve task's scripted operator, curve fixture on, drives through a forbidden
    sphere and a forbidden box mesh on the circle: with them on, the true tip never enters
    either by more than 0.5 mm and gets past both; with them declared but off, it goes
    through them."""
    path, ball, box = _obstacles(tmp_path)
    scene = load_scene(path)
    assert sorted(scene.constraints) == ["ball", "box"]
    off = run_task("curve", True, 7.0, scene=scene, constraints=False)
    assert off["min_clearance_mm"] < -5.0  # through the obstacles
    on = run_task("curve", True, 9.0, scene=scene, keep_track=True)
    assert on["fault"] is None and on["min_clearance_mm"] > -0.5
    c = on["constraints"]
    assert c["failed"] == 0 and c["solves"] > 0
    assert c["bound_fraction"]["ball"] > 0.0 and c["bound_fraction"]["box"] > 0.0
    tip = on["track"][-1]
    assert np.linalg.norm(tip - box) > 0.02  # past the box, not stuck at its face
    circle = scene.curves["circle"]
    assert circle.closest_point(tip).distance < 0.003  # back on the curve beyond it


def test_a_constraint_met_all_along_leaves_the_run_bitwise_as_without_it():
    sc = packaged_scene()
    far = {"far": ForbiddenSphere([0.0, 0.8, 0.4], 0.05)}  # nowhere near the task
    runs = []
    for constraints in (None, far):
        plant = PumaPlant(PlantConfig(), q0=Q_START)
        ctrl = Controller(station_arm(), fixtures=sc.fixtures, constraints=constraints)
        op = ScriptedOperator("curve", sc.planes["table"], sc.curves["circle"], dt=1e-3)
        start_task_space(plant, ctrl, op.reference(0.0))
        if constraints:
            assert ctrl.constraint_on("far").ok
        assert ctrl.fixture_on("curve").ok
        op.t0 = plant.t
        qs = []
        tip = plant.tip_view
        LoopRunner(
            plant,
            ctrl,
            source=lambda t, c, op=op, tip=tip: op.twist(t, tip),
            on_tick=lambda t, p, c, qs=qs: qs.append(p.data.qpos[:6].copy()),
        ).run(1.0)
        runs.append((np.array(qs), ctrl))
    assert np.array_equal(runs[0][0], runs[1][0])
    assert runs[1][1].constraints.ticks == 1000 and runs[1][1].constraints.solves == 0


def test_switching_a_constraint_on_with_the_tool_inside_it_is_refused():
    plant = PumaPlant(PlantConfig(), q0=Q_START)
    tip = station_arm().fk(Q_START)[:3, 3]
    shaft_end = tip - 0.1 * station_arm().fk(Q_START)[:3, 2]
    ctrl = Controller(
        station_arm(),
        constraints={
            "around": ForbiddenSphere(tip, 0.02),
            "near": ForbiddenSphere(shaft_end + [0.0, 0.0, 0.0], 2e-3),
        },
    )
    start_task_space(plant, ctrl, tip)  # the controller knows where its tool is
    d = ctrl.constraint_on("around")
    assert not d.ok and "the tool is" in d.reason and "inside the forbidden sphere" in d.reason
    assert "move it out" in d.reason and not ctrl.constraints.active
    d = ctrl.constraint_on("nope")
    assert not d.ok and "no constraint named 'nope'" in d.reason and "around" in d.reason
    d = ctrl.constraint_on("near")  # the tip is clear; the shaft's base is inside it
    assert not d.ok and "the tool's shaft is" in d.reason and "inside" in d.reason
    assert ctrl.constraint_off("around").ok


def test_a_mesh_signed_distance_is_exact_for_a_box_and_close_for_a_sphere():
    import trimesh

    rng = np.random.default_rng(4)
    m = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    md = MeshDistance(m.vertices, m.faces)
    for p in rng.uniform(-0.02, 0.02, size=(300, 3)):
        q = np.abs(p) - 0.01
        exact = np.linalg.norm(np.maximum(q, 0.0)) + min(q.max(), 0.0)
        d, g = md.point(p)
        assert d == pytest.approx(exact, abs=1e-6)
        assert np.linalg.norm(g) == pytest.approx(1.0)
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.02)
    md = MeshDistance(s.vertices, s.faces)
    for p in rng.uniform(-0.04, 0.04, size=(100, 3)):
        assert md.point(p)[0] == pytest.approx(np.linalg.norm(p) - 0.02, abs=5e-5)


def _state(rng: np.random.Generator) -> ToolState:
    arm = station_arm()
    q = Q_START + rng.normal(scale=0.2, size=6)
    T, J = arm.fk_jacobian(q)
    return ToolState(q, T[:3, 3].copy(), T[:3, :3].copy(), J, T[:3, 3] - 0.1 * T[:3, 2])


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), k=st.integers(1, 6))
def test_random_constraint_sets_give_finite_rates_that_meet_their_rows(seed, k):
    """Any mix of spheres and half-spaces about the tool (met or not), with joint limits:
    the layer never raises, its rates are finite and meet every row, or it holds."""
    rng = np.random.default_rng(seed)
    s = _state(rng)
    arm = station_arm()
    cons = {"limits": JointLimits(arm.q_min, arm.q_max, arm.qd_max)}
    for i in range(k):
        c = s.tip + rng.normal(scale=0.05, size=3)
        if rng.random() < 0.5:
            cons[f"s{i}"] = ForbiddenSphere(c, rng.uniform(0.005, 0.03))
        else:
            cons[f"h{i}"] = ForbiddenHalfspace(c, rng.normal(size=3))
    layer = ConstraintLayer(cons)
    layer.active = list(cons)
    qd0 = rng.normal(scale=0.5, size=6)
    out = layer.solve(s, qd0)
    qd = qd0 if out is None else out
    assert np.all(np.isfinite(qd))
    for c in cons.values():
        A, b = c.rows(s)
        assert np.all(A @ qd >= b - 1e-6) or np.all(qd == 0.0)


def test_each_constraints_share_of_the_push_sums_to_what_the_qp_took_away():
    """Two walls at a corner, both binding: each one's share of the velocity taken away
    (from its multipliers) points out of its own wall, and the shares sum to the whole
    (no operator's twist in the objective); the next tick starts from the last active set."""
    s = _state(np.random.default_rng(3))
    walls = {"x": ForbiddenHalfspace(s.tip + [0.002, 0, 0], [-1.0, 0, 0])}
    walls["y"] = ForbiddenHalfspace(s.tip + [0, 0.002, 0], [0, -1.0, 0])
    layer = ConstraintLayer(walls)
    layer.active = list(walls)
    v = np.array([0.05, 0.05, 0.01, 0.0, 0.0, 0.0])  # into the corner
    qd0 = np.linalg.lstsq(s.J, v, rcond=None)[0]
    qd = layer.solve(s, qd0)
    assert qd is not None
    removed = s.J[:3] @ (qd - qd0)
    px, py = layer.shares()["x"], layer.shares()["y"]
    assert np.allclose(px + py, removed, atol=1e-9 + 1e-6 * np.linalg.norm(removed))
    # wall x pushes back along -x, wall y along -y
    assert px[0] < -1e-3 and -px[0] > 0.999 * np.linalg.norm(px)
    assert py[1] < -1e-3 and -py[1] > 0.999 * np.linalg.norm(py)
    assert layer.warm_starts == 0
    again = layer.solve(s, qd0)
    assert layer.warm_starts == 1 and np.allclose(again, qd, atol=1e-9)
    layer.solve(s, np.zeros(6))  # rows met: no QP, no share
    assert not any(np.any(v) for v in layer.shares().values())


def test_joint_limit_rows_never_let_the_rates_cross_a_limit():
    arm = station_arm()
    lim = JointLimits(arm.q_min, arm.q_max, arm.qd_max, margin=0.01)
    layer = ConstraintLayer({"limits": lim})
    layer.active = ["limits"]
    rng = np.random.default_rng(2)
    for _ in range(50):
        q = rng.uniform(arm.q_min + 0.005, arm.q_max - 0.005)
        T, J = arm.fk_jacobian(q)
        s = ToolState(q, T[:3, 3].copy(), T[:3, :3].copy(), J, T[:3, 3] - 0.1 * T[:3, 2])
        qd0 = rng.normal(scale=3.0, size=6)
        out = layer.solve(s, qd0)
        qd = qd0 if out is None else out
        q1 = q + 1e-3 * qd
        inside = (q >= arm.q_min + 0.01) & (q <= arm.q_max - 0.01)
        assert np.all(q1[inside] <= arm.q_max[inside] - 0.01 + 1e-9)
        assert np.all(q1[inside] >= arm.q_min[inside] + 0.01 - 1e-9)
        assert np.all(np.abs(qd) <= arm.qd_max + 1e-9)


def test_scene_constraint_tables_are_validated_with_clear_errors(tmp_path):
    bad = SEED_TOML + '\n[constraints.x]\ntype = "forbidden_cube"\ncenter = [0, 0, 0]\n'
    with pytest.raises(SceneError) as e:
        loads_scene(bad)
    assert "constraints.x" in str(e.value) and "forbidden_sphere" in str(e.value)
    missing = SEED_TOML + '\n[constraints.m]\ntype = "forbidden_mesh"\nfile = "nope.stl"\n'
    with pytest.raises(SceneError, match=r"constraints\.m: mesh file .*nope\.stl.* not exist"):
        loads_scene(missing, base=tmp_path)
    neg = SEED_TOML + '\n[constraints.s]\ntype = "forbidden_sphere"\ncenter = [0, 0, 0]\n'
    neg += "radius = -0.01\n"
    with pytest.raises(SceneError, match="radius"):
        loads_scene(neg)
    import trimesh

    open_mesh = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    open_mesh.update_faces(np.arange(len(open_mesh.faces)) > 1)  # two triangles gone
    open_mesh.export(tmp_path / "open.stl")
    holed = SEED_TOML + '\n[constraints.m]\ntype = "forbidden_mesh"\nfile = "open.stl"\n'
    with pytest.raises(SceneError, match="not closed"):
        loads_scene(holed, base=tmp_path)


def test_a_forbidden_mesh_of_ten_thousand_triangles_is_built_and_queried():
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=5, radius=0.02)  # 20,480 triangles
    c = forbidden_mesh(s.vertices, s.faces)
    st_ = _state(np.random.default_rng(0))
    A, b = c.rows(st_)
    assert A.shape[1] == 6 and np.all(np.isfinite(A)) and np.all(np.isfinite(b))
    assert len(c.faces) >= 10_000


def test_a_remote_centre_of_motion_holds_the_true_shaft_through_the_port():
    """A port 6 cm up the stylus: with the RCM on (0.2 mm tolerance) the true shaft's line
    stays within 1 mm of it while the tip, on a hard plane fixture, follows a circle; without
    it the shaft sweeps 15 mm past the port."""
    from vfkit.fixtures import PlaneFixture
    from vfkit.fixtures.constraints import RemoteCentreOfMotion
    from vfkit.geometry import Plane

    T0 = station_arm().fk(Q_START)
    tip0, z0 = T0[:3, 3], T0[:3, 2]
    port = tip0 - 0.06 * z0
    plane = Plane.from_point_normal(tip0, [0, 0, 1])
    got = {}
    for on in (False, True):
        plant = PumaPlant(PlantConfig(), q0=Q_START)
        ctrl = Controller(
            station_arm(),
            fixtures={"p": PlaneFixture(plane, k_tau=0.0)},
            constraints={"port": RemoteCentreOfMotion(port, 2e-4)},
        )
        start_task_space(plant, ctrl, tip0)
        if on:
            assert ctrl.constraint_on("port").ok
        assert ctrl.fixture_on("p").ok
        line = []

        def off_port(t, p, c, line=line):
            z = p.tip_rotation_view.reshape(3, 3)[:, 2]
            tip = p.tip_view
            line.append(np.linalg.norm(port - (tip + ((port - tip) @ z) * z)))

        LoopRunner(
            plant,
            ctrl,
            source=lambda t, c: np.array(
                [0.01 * np.cos(2 * t), 0.01 * np.sin(2 * t) + 0.005, 0, 0, 0, 0]
            ),
            on_tick=off_port,
        ).run(3.0)
        moved = np.linalg.norm(plant.tip() - tip0)
        got[on] = (max(line), moved, abs(plane.signed_distance(plant.tip())), ctrl.fault)
    assert got[False][0] > 0.01 and got[False][1] > 0.01
    line_max, moved, plane_dev, fault = got[True]
    assert fault is None and line_max < 1e-3 and moved > 0.004 and plane_dev < 1.5e-3


def test_a_tool_cone_bounds_the_axis_and_refuses_to_start_outside_it():
    from vfkit.fixtures.constraints import ToolCone

    arm = station_arm()
    T0 = arm.fk(Q_START)
    z0 = T0[:3, 2]
    rng = np.random.default_rng(5)
    cone = ToolCone(z0, np.radians(10.0))
    layer = ConstraintLayer({"cone": cone})
    layer.active = ["cone"]
    for _ in range(30):
        q = Q_START + rng.normal(scale=0.05, size=6)
        T, J = arm.fk_jacobian(q)
        s = ToolState(q, T[:3, 3].copy(), T[:3, :3].copy(), J, T[:3, 3] - 0.1 * T[:3, 2])
        qd0 = rng.normal(scale=1.0, size=6)
        out = layer.solve(s, qd0)
        qd = qd0 if out is None else out
        A, b = cone.rows(s)
        assert np.all(A @ qd >= b - 1e-6)
    tilted = ToolCone(-z0, np.radians(10.0))
    s0 = ToolState(Q_START, T0[:3, 3], T0[:3, :3], arm.fk_jacobian(Q_START)[1], T0[:3, 3])
    assert "turn the tool into the cone" in tilted.refusal(s0) and cone.refusal(s0) is None


def test_scene_rcm_and_tool_cone_tables_build_their_constraints():
    from vfkit.fixtures.constraints import RemoteCentreOfMotion, ToolCone

    text = SEED_TOML + (
        '\n[constraints.port]\ntype = "rcm"\nport = [0.5, -0.2, 0.5]\ntol = 0.001\n'
        '\n[constraints.cone]\ntype = "tool_cone"\naxis = [0, 0, -1]\nhalf_angle = 0.3\n'
    )
    sc = loads_scene(text)
    assert isinstance(sc.constraints["port"], RemoteCentreOfMotion)
    assert isinstance(sc.constraints["cone"], ToolCone) and sc.constraints["cone"].half_angle == 0.3
    with pytest.raises(SceneError, match="half_angle"):
        loads_scene(text.replace("half_angle = 0.3", "half_angle = 4.0"))


def test_the_live_station_switches_its_scene_constraints_by_command_and_reports_them():
    from vfkit.station.live import LiveStation

    sc = packaged_scene()
    far = ForbiddenSphere([0.0, 0.8, 0.4], 0.05)
    scene = load_scene_with(sc, {"far": far})
    st = LiveStation("curve", True, scene)
    try:
        status = st.status()["constraints"]
        assert status["active"] == ["far"] and status["failed"] == 0
        st.execute({"cmd": "constraint", "name": "far", "on": False})
        assert st.status()["constraints"]["active"] == []
        st.execute({"cmd": "constraint", "name": "nope", "on": True})
        name, why = st.refused[-1]
        assert "no constraint named 'nope'" in why
        st.execute({"cmd": "constraint", "name": 3, "on": True})
        assert "must be a constraint's name" in st.refused[-1][1]
        st.execute({"cmd": "constraint", "name": "far", "on": True})
        assert st.status()["constraints"]["active"] == ["far"]
    finally:
        st.close()


def load_scene_with(scene, constraints):
    """``scene`` with ``constraints`` declared (built objects, as a scene file gives)."""
    from vfkit.scene import Scene

    return Scene(scene.planes, scene.curves, scene.fixtures, scene.spec, constraints)


def test_the_page_draws_each_constraint_and_reads_out_its_clearance():
    import trimesh

    from vfkit.fixtures.constraints import RemoteCentreOfMotion
    from vfkit.station.page_text import _constraint_line
    from vfkit.station.page_view import constraint_geometry, draw_constraints

    box = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    cons = {
        "ball": ForbiddenSphere([0.5, 0.0, 0.4], 0.01),
        "box": forbidden_mesh(box.vertices, box.faces),
        "floor": ForbiddenHalfspace([0, 0, 0.3], [0, 0, 1]),
        "port": RemoteCentreOfMotion([0.5, 0.0, 0.5], 1e-3),
        "limits": JointLimits(),
    }
    geo = constraint_geometry(cons)
    assert sorted(geo) == ["ball", "box", "floor", "port"]  # joint limits are not drawn
    assert len(geo["box"]["faces"]) == 12 and geo["ball"]["radius"] == 0.01
    from types import SimpleNamespace

    from vfkit.station.page_view import OFF_RGB, show_constraints_on

    drawn, labels = {}, {}

    class Scene:
        def add_mesh_simple(self, name, V, F, **kw):
            drawn[name] = SimpleNamespace(V=np.asarray(V), color=kw["color"], opacity=kw["opacity"])
            return drawn[name]

        def add_label(self, name, text, position):
            labels[name] = SimpleNamespace(text=text, position=np.asarray(position))
            return labels[name]

    handles, nodes = draw_constraints(Scene(), geo)
    assert sorted(drawn) == [f"/constraints/{n}" for n in ("ball", "box", "floor", "port")]
    assert [x.text for x in labels.values()] == ["ball", "box", "floor", "port"]  # named
    assert len(handles) == 8 and drawn["/constraints/box"].V.shape == (8, 3)
    port = drawn["/constraints/port"]  # an amber ball of at least 6 mm at the port
    assert np.ptp(port.V[:, 0]) == pytest.approx(0.012, rel=0.05)
    assert port.V.mean(axis=0) == pytest.approx([0.5, 0.0, 0.5], abs=1e-4)
    # its label just above it, in the world frame (not offset a second time by its parent)
    assert labels["/constraints/port/name"].position == pytest.approx([0.5, 0, 0.5104], abs=1e-3)
    show_constraints_on(nodes, {"ball"})  # the others off: grey, faint, said in the label
    assert (
        drawn["/constraints/ball"].color != OFF_RGB and drawn["/constraints/box"].color == OFF_RGB
    )
    assert drawn["/constraints/box"].opacity < drawn["/constraints/ball"].opacity
    assert labels["/constraints/box/name"].text == "box (off)"
    show_constraints_on(nodes, {"ball", "box"})
    assert labels["/constraints/box/name"].text == "box" and drawn["/constraints/box"].opacity > 0.3
    show_constraints_on(nodes, {"ball"}, {"clearance_mm": {"ball": 12.34}})  # its clearance
    assert labels["/constraints/ball/name"].text == "ball · 12.3 mm"
    kinds = {"port": "remote centre of motion"}
    room = {"active": ["port"], "clearance_mm": {"port": 0.4}, "kinds": kinds}
    assert "port 0.4 mm to spare" in _constraint_line(room)[0]
    room["clearance_mm"]["port"] = -0.1  # the shaft's line past the tolerance
    assert "port 0.1 mm beyond it" in _constraint_line(room)[0]
    line = _constraint_line(
        {"active": ["ball"], "clearance_mm": {"ball": -0.31, "box": None}, "failed": 2}
    )[0]
    assert "ball -0.3 mm" in line and "off: box" in line and "2 QP failures" in line
    risen = {"active": ["tissue"], "clearance_mm": {"tissue": 1.2}, "margin_mm": {"tissue": 2.0}}
    assert (
        "inside its margin: the tool goes no deeper and is not pushed" in _constraint_line(risen)[0]
    )
    clear = {"active": ["tissue"], "clearance_mm": {"tissue": 2.6}, "margin_mm": {"tissue": 2.0}}
    assert "margin" not in _constraint_line(clear)[0]
    assert _constraint_line(None) == []


def test_a_forbidden_surface_stops_the_true_tip_above_the_tissue_without_pushing_it():
    """The registered dome as a ForbiddenSurface (2 mm): a master pressing down 2 cm/s
    stops the true tip at the margin, not on the tissue; the tissue rising into the margin
    (the surface moved up 3 mm) leaves the tool where it is (no push without a command);
    without the constraint the tool goes below the surface."""
    from vfkit.fixtures.constraints import ForbiddenSurface
    from vfkit.specify.surface import QuadricSurface, dome_points

    tip0 = station_arm().fk(Q_START)[:3, 3]
    top = tip0 - [0.0, 0.0, 0.01]  # the tissue's top 1 cm below the tool
    surf = QuadricSurface.fit(dome_points(top, 0.10, 0.4, 400, 0, 0.0))
    down = np.array([0.0, 0.0, -0.02, 0.0, 0.0, 0.0])
    got = {}
    for on in (False, True):
        plant = PumaPlant(PlantConfig(), q0=Q_START)
        tissue = ForbiddenSurface(surf, 2e-3)
        ctrl = Controller(station_arm(), constraints={"tissue": tissue})
        start_task_space(plant, ctrl, tip0)
        if on:
            assert ctrl.constraint_on("tissue").ok
        r = LoopRunner(plant, ctrl, source=lambda t, c: down)
        r.run(1.5)
        got[on] = surf.closest_point(plant.tip())[2]
        if on:
            risen = QuadricSurface(surf.origin + [0.0, 0.0, 0.003], surf.E, surf.c)
            tissue.set_surface(risen)
            before = plant.tip()
            r.source = None  # nobody drives: the arm holds
            r.run(0.5)
            assert np.linalg.norm(plant.tip() - before) < 2e-4  # not pushed
    assert got[False] < -0.005  # through where the tissue is
    assert 1.0e-3 < got[True] < 3.0e-3  # stopped at the 2 mm margin


def test_a_joint_move_whose_path_enters_a_forbidden_region_is_refused():
    arm = station_arm()
    q_end = Q_START + [0.3, 0.0, 0.0, 0.0, 0.0, 0.0]  # joint 1 swings the tool sideways
    mid = arm.fk(Q_START + [0.15, 0.0, 0.0, 0.0, 0.0, 0.0])[:3, 3]
    plant = PumaPlant(PlantConfig(), q0=Q_START)
    ctrl = Controller(arm, constraints={"wall": ForbiddenSphere(mid, 0.01)})
    start_task_space(plant, ctrl, arm.fk(Q_START)[:3, 3])
    assert ctrl.joint_mode().ok
    assert ctrl.move_joints(q_end).ok  # the constraint is off: the move runs
    assert ctrl.joint_mode().ok
    plant2 = PumaPlant(PlantConfig(), q0=Q_START)
    ctrl2 = Controller(arm, constraints={"wall": ForbiddenSphere(mid, 0.01)})
    start_task_space(plant2, ctrl2, arm.fk(Q_START)[:3, 3])
    assert ctrl2.constraint_on("wall").ok and ctrl2.joint_mode().ok
    d = ctrl2.move_joints(q_end)
    assert not d.ok and "enters the forbidden sphere 'wall'" in d.reason
    assert ctrl2._traj is None  # nothing started


def test_a_recording_of_a_run_with_constraints_has_the_true_tips_clearance(tmp_path):
    from vfkit.station.recording import read_recording

    path, ball, _ = _obstacles(tmp_path)
    scene = load_scene(path)
    out = run_task("curve", True, 3.0, scene=scene, record=str(tmp_path / "run.parquet"))
    table, meta = read_recording(out["recording"])
    clear = table.column("clearance").to_numpy()
    tips = np.column_stack([table.column(k).to_numpy() for k in ("tip_x", "tip_y", "tip_z")])
    assert meta["units"]["clearance"] == "m" and len(clear) == 3000
    expect = np.minimum(
        np.linalg.norm(tips - ball, axis=1) - 0.01,
        [scene.constraints["box"].distance(p)[0] for p in tips],
    )
    assert np.allclose(clear, expect, atol=1e-9)
    assert clear.min() == pytest.approx(1e-3 * out["min_clearance_mm"], abs=1e-9)
    plain = run_task("curve", True, 0.5, record=str(tmp_path / "plain.parquet"))
    assert "clearance" not in read_recording(plain["recording"])[0].column_names


def test_the_obstacle_task_runs_from_the_command_line_with_its_figure(tmp_path):
    """vfkit study --task obstacle: per user, the true tip's clearance to the forbidden
    sphere with its constraint on (never inside) and off (through it), and the figure."""
    import json
    import subprocess
    import sys

    out = tmp_path / "obs"
    cmd = [sys.executable, "-m", "vfkit.cli", "study", "--task", "obstacle", "--out", str(out)]
    cmd += ["--users", "2", "--trials", "2", "--seconds", "8", "--workers", "1", "--json"]
    got = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert got.returncode == 0, got.stderr[-2000:]
    res = json.loads(got.stdout)
    assert sorted(res["users"]) == ["1", "2"]
    for row in res["users"].values():
        assert row["constraint"]["min_clearance_mm"] > -0.5
        assert row["free"]["min_clearance_mm"] < -5.0
    assert (out / "obstacle.png").stat().st_size > 10_000
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)  # resumes
    assert again.returncode == 0 and json.loads(again.stdout) == res


def test_the_packaged_port_task_holds_the_long_shaft_through_its_port(tmp_path):
    """The port task (a 0.30 m shaft, a remote centre of motion 15 cm up it): the curve task
    runs with the true shaft's line within 1 mm of the port and the tip on the plane; with
    the RCM off the shaft sweeps centimetres past the port."""
    from vfkit.station.recording import read_recording

    sc = packaged_scene("port_task")
    port = sc.constraints["port"].port
    arm = station_arm(plant=sc.plant)

    def off_port(out):
        table, _ = read_recording(out["recording"])
        q = np.column_stack([table.column(f"q{i}").to_numpy() for i in range(1, 7)])
        d = []
        for qi in q[::5]:
            T = arm.fk(qi)
            z, tip = T[:3, 2], T[:3, 3]
            d.append(np.linalg.norm(port - (tip + ((port - tip) @ z) * z)))
        return max(d)

    on = run_task("curve", True, 10.0, scene=sc, record=str(tmp_path / "on.parquet"))
    assert on["fault"] is None and on["constraints"]["failed"] == 0
    assert off_port(on) < 1e-3 and on["mean_dev_plane_mm"] < 1.0
    free = run_task(
        "curve", True, 3.0, scene=sc, constraints=False, record=str(tmp_path / "f.parquet")
    )
    assert off_port(free) > 0.02


def test_a_failing_solver_holds_the_arm_and_is_counted_never_raised():
    """The QP's solver failing (here: a name qpsolvers does not know) makes the tick hold:
    zero rates, which meet every row of a region, counted in ``failed``; the loop runs on."""
    tip0 = station_arm().fk(Q_START)[:3, 3]
    plant = PumaPlant(PlantConfig(), q0=Q_START)
    ctrl = Controller(
        station_arm(), constraints={"wall": ForbiddenHalfspace(tip0 + [0.003, 0, 0], [-1, 0, 0])}
    )
    start_task_space(plant, ctrl, tip0)
    ctrl.constraints.solver = "no_such_solver"
    assert ctrl.constraint_on("wall").ok
    r = LoopRunner(plant, ctrl, source=lambda t, c: np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.0]))
    r.run(1.0)
    st = ctrl.status()["constraints"]
    assert st["failed"] > 0 and st["failed"] == st["solves"] and ctrl.fault is None
    assert ctrl.constraints.constraints["wall"].distance(plant.tip())[0] > 0.0  # never past it


def test_a_constraints_share_of_the_force_fed_back_is_in_the_status_and_on_the_page():
    """The operator pushing the tool into a wall with no fixture on: the wall's share of the
    force fed back is the whole of it (one constraint, nothing else pushes), along the
    wall's normal, and the page's readout says so; pulled back, the share and the force are
    zero (the push is this tick's, never summed over ticks)."""
    from vfkit.station.page_text import _constraint_line

    tip0 = station_arm().fk(Q_START)[:3, 3]
    plant = PumaPlant(PlantConfig(), q0=Q_START)
    wall = ForbiddenHalfspace(tip0 + [0.003, 0, 0], [-1, 0, 0])
    ctrl = Controller(station_arm(), constraints={"wall": wall})
    start_task_space(plant, ctrl, tip0)
    assert ctrl.constraint_on("wall").ok
    push = np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
    LoopRunner(plant, ctrl, source=lambda t, c: push).run(1.0)
    st = ctrl.status()["constraints"]
    f = np.asarray(ctrl.force_feedback)
    assert st["force_n"]["wall"] > 1.0  # 20 mm/s taken away at 200 N s/m: 4 N
    assert st["force_n"]["wall"] == pytest.approx(np.linalg.norm(f), rel=1e-6)
    assert f[0] < 0 and -f[0] > 0.99 * np.linalg.norm(f)  # back out of the wall
    assert f"pushing back {st['force_n']['wall']:.1f} N" in _constraint_line(st)[0]
    LoopRunner(plant, ctrl, source=lambda t, c: -push).run(0.2)
    assert ctrl.status()["constraints"]["force_n"]["wall"] == 0.0
    assert not np.any(ctrl.force_feedback)  # nothing left felt once the wall lets go
    assert "pushing" not in _constraint_line(ctrl.status()["constraints"])[0]


def test_what_the_attack_found_is_refused_with_its_reason(tmp_path):
    """An approach gain the arm cannot honour, a name that is not one line, a string for
    ``on``, a cone too narrow to state, an inverted or a millimetre mesh, a mesh file too
    large to read or of another format: each refused when the scene loads, naming what is
    wrong."""
    import trimesh

    def table(body: str) -> str:
        return SEED_TOML + "\n" + body

    sphere = '[constraints.s]\ntype = "forbidden_sphere"\ncenter = [0, 0, 0]\nradius = 0.01\n'
    with pytest.raises(SceneError, match="eta"):
        loads_scene(table(sphere + "eta = 50.0\n"))
    with pytest.raises(ValueError, match="eta must be at most 20"):
        ForbiddenSphere([0, 0, 0], 0.01, eta=50.0)
    with pytest.raises(SceneError, match="on"):
        loads_scene(table(sphere + 'on = "yes"\n'))
    with pytest.raises(SceneError, match="constraints"):
        loads_scene(table(sphere.replace("constraints.s", 'constraints."a\\n# b"')))
    cone = '[constraints.c]\ntype = "tool_cone"\naxis = [0, 0, -1]\nhalf_angle = 1e-9\n'
    with pytest.raises(SceneError, match="half_angle"):
        loads_scene(table(cone))
    box = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False).export(tmp_path / "in.stl")
    trimesh.creation.box(extents=(300.0, 300.0, 300.0)).export(tmp_path / "mm.stl")  # mm
    # a binary STL whose header counts 2 million triangles, refused before it is parsed (a
    # 100 MB file held the station for 6 s and 1.1 GB); a file over the size limit, unread
    # (sparse: no disk is used); a format outside STL, PLY and OBJ
    head = bytes(80) + (2_000_000).to_bytes(4, "little")
    (tmp_path / "huge.stl").write_bytes(head + bytes(50 * 10))
    with open(tmp_path / "big.obj", "wb") as f:
        f.truncate(65_000_000)
    box.export(tmp_path / "box.glb")
    cases = (
        ("in.stl", "wound inwards"),
        ("mm.stl", "in metres"),
        ("huge.stl", "2000000 triangles, more than 200000"),
        ("big.obj", "65 MB, more than 64 MB"),
        ("box.glb", r"read from \.stl, \.ply, \.obj"),
    )
    for name, why in cases:
        mesh = f'[constraints.m]\ntype = "forbidden_mesh"\nfile = "{name}"\n'
        with pytest.raises(SceneError, match=why):
            loads_scene(table(mesh), base=tmp_path)


def test_an_angle_constraint_reads_out_in_degrees_and_a_distance_in_mm():
    from vfkit.fixtures.constraints import ToolCone
    from vfkit.station.page_text import _constraint_line

    arm = station_arm()
    T, J = arm.fk_jacobian(Q_START)
    s = ToolState(Q_START, T[:3, 3], T[:3, :3], J, T[:3, 3] - 0.1 * T[:3, 2])
    cone = ToolCone(T[:3, 2], np.radians(20.0))
    ball = ForbiddenSphere(T[:3, 3] + [0.05, 0.0, 0.0], 0.01)
    layer = ConstraintLayer({"cone": cone, "ball": ball})
    layer.active = ["cone", "ball"]
    layer.solve(s, np.zeros(6))
    st = layer.status()
    assert st["clearance_deg"]["cone"] == pytest.approx(20.0, abs=0.01)
    assert st["clearance_mm"]["cone"] is None and st["clearance_deg"]["ball"] is None
    line = _constraint_line(st)[0]
    assert "cone 20.0°" in line and "ball 40.0 mm" in line
