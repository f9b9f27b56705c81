"""The extension API's worked examples (examples/user_fixtures.py), run as the docs show them:
a one-sided wall and a sphere, registered, declared in TOML, vectorised, in the closed loop."""

import importlib.util
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from vfkit.control import Controller
from vfkit.fixtures import (
    ProjectionFixture,
    Terms,
    fixture_types,
    register_fixture,
    unregister_fixture,
)
from vfkit.geometry import Plane
from vfkit.scene import SceneError, load_scene, loads_scene
from vfkit.sim import PlantConfig, PumaPlant
from vfkit.station import Q_START, LoopRunner, station_arm
from vfkit.station.operator import ScriptedOperator
from vfkit.station.session import start_task_space

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


@pytest.fixture(scope="module")
def ex():
    spec = importlib.util.spec_from_file_location("user_fixtures", EXAMPLES / "user_fixtures.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["user_fixtures"] = mod
    spec.loader.exec_module(mod)
    yield mod
    for name in ("wall", "sphere", "fast_sphere"):
        unregister_fixture(name)


def test_each_worked_example_is_under_20_lines():
    text = (EXAMPLES / "user_fixtures.py").read_text()
    blocks = re.findall(r"# --8<-- \[start:(\w+)\]\n(.*?)# --8<-- \[end:\1\]", text, re.S)
    assert {name for name, _ in blocks} == {"wall", "sphere", "fast_sphere"}
    for name, body in blocks:
        lines = [ln for ln in body.strip().splitlines() if ln.strip()]
        assert len(lines) < 20, (name, len(lines))


def test_the_wall_blocks_only_motion_into_it(ex):
    wall = ex.Wall([0, 0, 0.4], [0, 0, 1], force_stiffness=500.0)
    at = np.array([0.5, 0.0, 0.399])  # 1 mm into the wall
    into = wall.filter(at, [0.1, 0.05, -0.2, 0.1, 0, 0])
    assert np.allclose(into.twist, [0.1, 0.05, 0.0, 0.1, 0, 0])  # normal part removed
    assert into.plane_distance == pytest.approx(-0.001)
    assert np.allclose(into.force, [0, 0, 500.0 * 0.001])  # K · depth · n
    away = wall.filter(at, [0.1, 0.05, 0.2, 0, 0, 0])
    assert np.allclose(away.twist[:3], [0.1, 0.05, 0.2])
    above = wall.filter([0.5, 0.0, 0.45], [0, 0, -0.2, 0, 0, 0])
    assert np.allclose(above.twist[:3], [0, 0, -0.2]) and np.allclose(above.force, 0.0)


def test_the_sphere_keeps_motion_tangent_and_pulls_back(ex):
    ball = ex.Sphere([0, 0, 0], 0.05, k_tau=0.0, kp=0.01)
    out = ball.filter([0.06, 0, 0], [0.1, 0.2, 0.3, 0, 0, 0])
    assert np.allclose(out.twist[:3], [-0.01, 0.2, 0.3])  # radial removed, pulled in at kp
    assert out.plane_distance == pytest.approx(0.01)


def test_every_primitive_gets_the_shared_options_and_live_gains(ex):
    ball = ex.Sphere([0, 0, 0], 0.05, activation_distance=0.02, R_master=np.diag([1, -1, -1]))
    assert ball.filter([0.1, 0, 0], [0.1, 0, 0, 0, 0, 0]).status == 1  # too far: passes
    assert ball.filter([0.06, 0, 0], [0.1, 0, 0, 0, 0, 0]).status == 2
    assert set(ball.gains()) >= {"ka", "activation_distance", "force_stiffness", "k_tau", "kp"}
    ball.set_gain("k_tau", 0.5)
    assert ball.filter([0.06, 0, 0], [0.1, 0, 0, 0, 0, 0]).twist[0] == pytest.approx(0.04)
    with pytest.raises(ValueError, match=r"k_tau must be a finite number in \[0, inf\]"):
        ball.set_gain("k_tau", float("nan"))
    with pytest.raises(ValueError, match="has no gain 'radius'"):
        ball.set_gain("radius", 1.0)
    wall = ex.Wall([0, 0, 0], [0, 0, 1], force_stiffness=100.0, R_master=np.diag([1, -1, -1]))
    assert np.allclose(wall.filter([0, 0, -0.01], np.zeros(6)).force, [0, 0, -1.0])


def test_vectorised_terms_many_matches_the_per_sample_law_without_a_python_loop(ex):
    rng = np.random.default_rng(0)
    P = rng.normal(scale=0.06, size=(500, 3))
    T = rng.normal(scale=0.1, size=(500, 6))
    T[9, 2] = np.inf  # (filter_many refuses non-finite positions; twists are screened)
    slow = ex.Sphere([0, 0, 0], 0.05, activation_distance=0.03)
    fast = ex.FastSphere([0, 0, 0], 0.05, activation_distance=0.03)
    want = slow.filter_many(P, T)

    def no_loop(*_):
        raise AssertionError("filter_many fell back to per-sample terms()")

    fast.terms = no_loop
    got = fast.filter_many(P, T)
    for w, g in zip(want, got, strict=True):
        assert np.allclose(w, g, equal_nan=True)
    assert got[2][9, 0] == 0 and np.all(got[0][9] == 0)  # a non-finite twist: zero output


def test_user_types_are_declared_in_toml(ex):
    s = load_scene(EXAMPLES / "user_fixtures.toml")
    wall, ball = s.fixtures["floor"], s.fixtures["ball"]
    assert isinstance(wall, ex.Wall) and isinstance(ball, ex.Sphere)
    assert wall.force_stiffness == 500.0 and np.allclose(wall.n, [0, 0, 1])
    assert ball.r == 0.05 and ball.k_tau == 0.05 and ball.activation_distance == 0.02
    s2 = loads_scene("[fixtures.b]\ntype = 'sphere'\ncenter = [0, 0, 0]\nradius = 0.1\nka = 0.5\n")
    assert s2.fixtures["b"].ka == 0.5  # ka passes through **options to the base class
    with pytest.raises(SceneError, match=r"fixtures\.w\.nromal: unknown key"):
        loads_scene("[fixtures.w]\ntype = 'wall'\npoint = [0, 0, 0]\nnromal = [0, 0, 1]\n")
    with pytest.raises(SceneError, match=r"fixtures\.w\.normal: missing"):
        loads_scene("[fixtures.w]\ntype = 'wall'\npoint = [0, 0, 0]\n")
    with pytest.raises(SceneError, match="radius: expected a number, got a boolean"):
        loads_scene("[fixtures.b]\ntype = 'sphere'\ncenter = [0, 0, 0]\nradius = true\n")
    known = r"unknown fixture type .torus. \(known: .*register_fixture.*imports"
    with pytest.raises(SceneError, match=known):
        loads_scene("[fixtures.b]\ntype = 'torus'\n")


def test_a_user_type_can_take_scene_planes_by_name():
    class Slab(ProjectionFixture):  # stay between a plane and a parallel one `depth` below
        def __init__(self, plane: Plane, depth: float = 0.01, **options) -> None:
            super().__init__(**options)
            self.plane, self.depth = plane, depth

        def terms(self, p, v):
            d = self.plane.signed_distance(p)
            return Terms(np.eye(3), np.zeros((3, 3)), 0.0, distance=d + self.depth)

    register_fixture("slab", Slab)
    try:
        s = loads_scene(
            "[planes.t]\norigin = [0, 0, 0.1]\nnormal = [0, 0, 1]\n"
            "[fixtures.s]\ntype = 'slab'\nplane = 't'\ndepth = 0.02\n"
        )
        assert s.fixtures["s"].plane is s.planes["t"] and s.fixtures["s"].depth == 0.02
        with pytest.raises(SceneError, match="unknown plane 'nope'"):
            loads_scene("[fixtures.s]\ntype = 'slab'\nplane = 'nope'\n")
        with pytest.raises(ValueError, match="already registered"):
            register_fixture("slab", ProjectionFixture)
        with pytest.raises(ValueError, match="built-in"):
            register_fixture("plane", Slab)
    finally:
        unregister_fixture("slab")
    assert "slab" not in fixture_types()


def test_the_wall_holds_the_real_tool_in_the_closed_loop(ex):
    """An operator pushing 1 cm/s into a wall: the true tip (plant.tip()) stays at the wall."""
    pc = PlantConfig()
    plant = PumaPlant(pc, q0=Q_START)
    arm = station_arm(plant=pc)
    tip0 = arm.fk(Q_START)[:3, 3]
    wall_z = tip0[2] - 0.004
    ctrl = Controller(arm, fixtures={"wall": ex.Wall([0, 0, wall_z], [0, 0, 1])})
    start_task_space(plant, ctrl, tip0)
    assert ctrl.fixture_on("wall").ok
    down = np.array([0.0, 0.0, -0.01, 0, 0, 0])
    lowest = [np.inf]

    def watch(t, pl, c):
        lowest[0] = min(lowest[0], pl.tip()[2])

    LoopRunner(plant, ctrl, source=lambda t, c: down, on_tick=watch).run(1.5)
    assert lowest[0] > wall_z - 0.001  # within 1 mm of the wall, pushed for 1.5 s
    assert plant.tip()[2] < wall_z + 0.001  # and it did reach the wall


def test_the_scripted_operator_follows_any_curve_by_arc_length():
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    r = 0.05 * (1 + 0.25 * np.cos(2 * th) + 0.1 * np.sin(3 * th))  # a kidney-like contour
    from vfkit.geometry import Curve

    c = np.array([0.5, -0.15, 0.4])
    curve = Curve(c + np.c_[r * np.cos(th), 0.8 * r * np.sin(th), 0 * th], closed=True)
    plane = Plane.from_point_normal(c, [0, 0, 1])
    op = ScriptedOperator("curve", plane, curve)
    ts = np.linspace(0, 30, 301)
    ref = np.array([op.reference(t) for t in ts])
    _, d, s = curve.closest_points(ref)
    assert d.max() < 1e-9  # on the curve, not on a circle of its mean radius
    steps = np.diff(np.unwrap(s / curve.length * 2 * np.pi)) * curve.length / (2 * np.pi)
    assert np.allclose(steps, op.speed * 0.1, rtol=1e-6)  # at the operator's speed
    within = ScriptedOperator("within", plane, curve)
    sd = [curve.signed_distance_in_plane(within.reference(t), plane) for t in ts]
    assert min(sd) < -0.5e-3 and max(sd) > 0.5e-3  # crosses the rim both ways
    assert max(abs(x) for x in sd) < 0.1 * within.radius
    with pytest.raises(ValueError, match="closed curve"):
        ScriptedOperator("within", plane, Curve(curve.points[:50], closed=False))
