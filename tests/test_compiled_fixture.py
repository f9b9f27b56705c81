"""User laws at the built-ins' speed (CompiledFixture, a compiled terms kernel), smooth
one-sided barriers, and the tick's dt reaching a user's terms: on examples/funnel.py."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vfkit.control import Controller, ControllerConfig
from vfkit.fixtures import CompiledFixture, ProjectionFixture, Terms, unregister_fixture
from vfkit.fixtures.compiled import jit, set_plane_projectors
from vfkit.plugins import import_plugin
from vfkit.scene import Scene, packaged_scene
from vfkit.station import run_task, station_arm
from vfkit.station.recording import read_recording

FUNNEL = Path(__file__).resolve().parents[1] / "examples" / "funnel.py"
GEO = dict(entry=[0.5, 0.0, 0.3], axis=[0.0, 0.0, -1.0], depth=0.05)


@pytest.fixture(scope="module")
def funnel():
    import sys

    mod = sys.modules[import_plugin(str(FUNNEL))]
    yield mod
    for name in ("funnel", "fast_funnel"):
        unregister_fixture(name)


def _samples(n=400, seed=0):
    rng = np.random.default_rng(seed)
    P = np.array([0.5, 0.0, 0.27]) + 0.02 * rng.standard_normal((n, 3))
    T = 0.05 * rng.standard_normal((n, 6))
    return P, T


def test_the_compiled_funnel_is_the_python_funnel(funnel):
    slow, fast = funnel.Funnel(**GEO), funnel.FastFunnel(**GEO)
    P, T = _samples()
    a = np.array([slow.filter(P[i], T[i]).twist for i in range(len(P))])
    b = np.array([fast.filter(P[i], T[i]).twist for i in range(len(P))])
    assert np.abs(a - b).max() < 1e-12 and np.abs(a - T).max() > 1e-3  # the law acts
    Tm, Fm, Dm = fast.filter_many(P, T)
    assert np.abs(Tm - b).max() < 1e-12 and set(Dm[:, 0]) == {2.0}
    t = fast.terms(P[0], T[0, :3])
    ts = slow.terms(P[0], T[0, :3])
    assert np.allclose(t.allowed, ts.allowed) and t.k_soft == ts.k_soft
    assert np.allclose(t.barriers[0][0], ts.barriers[0][0]) and t.barriers[0][1:] == pytest.approx(
        ts.barriers[0][1:]
    )
    fast.set_gain("k_soft", 0.5)  # a live gain reaches the kernel's parameters
    assert fast.kernel_params[7] == 0.5 and fast.gains()["k_soft"] == 0.5
    slow.k_soft = 0.5
    assert np.allclose(fast.filter(P[1], T[1]).twist, slow.filter(P[1], T[1]).twist)
    with pytest.raises(ValueError, match=r"k_soft must be a finite number in \[0, 1\]"):
        fast.set_gain("k_soft", 2.0)


@jit
def _nan_below(p, v, dt, prm, out):  # NaN projectors below z = 0
    set_plane_projectors(out, 0.0, 0.0, 1.0 if p[2] > 0.0 else np.nan, 0.1)


class NaNBelow(CompiledFixture):
    kernel = _nan_below


def test_a_compiled_kernels_bad_terms_give_status_0_never_law_applied():
    fx = NaNBelow()
    assert fx.filter([0, 0, 0.1], np.ones(6)).status == 2
    with pytest.raises(ValueError, match="NaNBelow.terms: allowed has a non-finite entry"):
        fx.filter([0, 0, -0.1], np.ones(6))
    out_tw, out_f, diag = np.ones(6), np.ones(3), np.ones(4)
    fx.filter_into(np.array([0, 0, -0.1]), np.ones(6), out_tw, out_f, diag)
    assert diag[0] == 0 and not out_tw.any() and not out_f.any()
    assert fx.invalid_terms == 2 and "non-finite" in fx.last_terms_problem
    with pytest.raises(ValueError, match="NaNBelow.kernel at row 1: allowed"):
        fx.filter_many([[0, 0, 0.1], [0, 0, -0.1]], np.ones((2, 6)))
    with pytest.raises(TypeError, match="kernel must be a terms kernel compiled"):
        type("NoKernel", (CompiledFixture,), {})()


def test_a_users_terms_may_take_the_ticks_dt():
    seen = []

    class Paced(ProjectionFixture):
        def terms(self, p, v, dt):
            seen.append(dt)
            return Terms(np.eye(3), np.zeros((3, 3)), 0.0)

    fx = Paced()
    fx.filter(np.zeros(3), np.zeros(6))
    cfg = ControllerConfig(dt=0.002)
    ctrl = Controller(station_arm(), cfg, fixtures={"paced": fx})
    ctrl.warm_up(fx)
    fx.filter(np.zeros(3), np.zeros(6))
    assert seen[0] == 1e-3 and seen[-1] == 0.002


def _bangs(v: np.ndarray, threshold: float) -> int:
    """Sign changes of a command among its samples beyond ``threshold`` in magnitude."""
    big = v[np.abs(v) > threshold]
    return int((np.diff(np.sign(big)) != 0).sum())


def test_the_funnels_stop_is_reached_smoothly_on_the_true_tool(funnel, tmp_path):
    seed = packaged_scene()
    start = run_task("plane", False, 0.01, keep_track=True)["track"][0]
    fx = funnel.FastFunnel(entry=start, axis=[0.0, 0.0, -1.0], depth=0.01, eta=5.0)
    scene = Scene(dict(seed.planes), dict(seed.curves), {"funnel": fx}, seed.spec)

    def push(t, T):  # pressing down at 30 mm/s, with an 8 Hz tremor of ±3 mm/s
        return np.array([0.0, 0.0, -0.03 + 0.003 * np.sin(2 * np.pi * 8 * t), 0, 0, 0])

    path = tmp_path / "stop.parquet"
    res = run_task(
        "plane",
        True,
        2.0,
        scene=scene,
        fixture="funnel",
        operator=push,
        keep_track=True,
        record=str(path),
    )
    depth = start[2] - res["track"][:, 2]  # along the axis, on the true tip
    vz = np.asarray(read_recording(path)[0].column("des_vz"))
    at_stop = depth > 0.008
    assert at_stop.sum() > 500  # it got there and stayed
    assert depth.max() < 0.0105  # at most 0.5 mm past the stop
    assert _bangs(vz[at_stop], 5e-4) == 0  # the command never reverses at the stop
    assert np.abs(vz[depth > 0.0095]).max() < 0.008  # and arrives slowly (the hand: 30 mm/s)
