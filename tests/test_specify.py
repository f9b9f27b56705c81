"""Trace -> contour (vfkit.specify): synthetic traces with known truth, under noise,
outliers, uneven speed and an overlap where the drawing closes; traces that cannot form a
region; the contour as a working fixture."""

import json
import subprocess
import sys

import numpy as np
import pytest

from vfkit.geometry import Curve
from vfkit.specify import (
    TraceError,
    load_contour,
    read_trace_csv,
    scene_with_contour,
    trace_to_contour,
)

CENTER = np.array([0.52008, -0.1501, 0.40436])


def frame(tilt: float) -> np.ndarray:
    """A plane tilted by ``tilt`` rad about x: its in-plane axes and normal (3, 3)."""
    c, s = np.cos(tilt), np.sin(tilt)
    return np.array([[1, 0, 0], [0, c, s], [0, -s, c]]).T  # columns e1, e2, n


def ellipse(th):
    return np.column_stack([0.04 * np.cos(th), 0.025 * np.sin(th)])


def kidney(th):  # a bean with a concave side
    r = 0.03 * (1.0 + 0.3 * np.cos(th) - 0.22 * np.cos(2 * th))
    return np.column_stack([r * np.cos(th), r * np.sin(th)])


def draw(shape, n=3000, over=0.1, noise=0.3e-3, outliers=0.02, tilt=0.3, seed=0, speed=True):
    """A traced drawing of ``shape`` (n points): uneven speed, an overlap of ``over`` turns,
    Gaussian noise (m, per axis), a fraction of outliers a few mm to cm off. Returns the
    trace (n, 3) and the true contour (4000, 3)."""
    rng = np.random.default_rng(seed)
    u = np.linspace(0.0, 1.0 + over, n)
    if speed:
        u = u + 0.03 * np.sin(6 * np.pi * u)  # the hand slows down and speeds up
    F = frame(tilt)
    xy = shape(2 * np.pi * u)
    P = CENTER + xy @ F[:, :2].T + rng.normal(0.0, noise, (n, 3))
    k = rng.choice(n, int(outliers * n), replace=False)
    P[k] += rng.normal(0.0, 0.01, (len(k), 3))  # the laser dot jumps
    T = CENTER + shape(np.linspace(0, 2 * np.pi, 4000, endpoint=False)) @ F[:, :2].T
    return P, T


def errors(contour, truth) -> tuple[float, float]:
    """Mean and Hausdorff distance (mm) between the contour and the true curve."""
    a = Curve(truth, closed=True).closest_points(contour.points)[1]
    b = contour.curve.closest_points(truth)[1]
    return 1e3 * float(np.concatenate([a, b]).mean()), 1e3 * float(max(a.max(), b.max()))


@pytest.mark.parametrize("shape", [ellipse, kidney], ids=["ellipse", "kidney"])
@pytest.mark.parametrize("noise", [0.0, 0.3e-3, 1.0e-3])
def test_a_noisy_drawing_becomes_its_true_contour(shape, noise):
    P, T = draw(shape, noise=noise)
    c = trace_to_contour(P)
    mean, haus = errors(c, T)
    # stated error bounds: noise-free 0.05 / 0.2 mm; 0.3 mm noise 0.15 / 0.6 mm; 1 mm noise
    # 0.4 / 1.5 mm (the drawing's noise, averaged down along the contour)
    lim = {0.0: (0.05, 0.2), 0.3e-3: (0.15, 0.6), 1.0e-3: (0.4, 1.5)}[noise]
    assert mean < lim[0] and haus < lim[1], (mean, haus)
    assert abs(abs(c.normal @ frame(0.3)[:, 2]) - 1.0) < 1e-4  # the plane's normal
    assert c.residual_mm == pytest.approx(1e3 * noise, rel=0.1, abs=0.02)  # noise off the plane
    assert c.outliers >= 0.8 * 0.02 * len(P)  # most of the jumps dropped
    assert c.overlap_points > 0  # the overlap where the drawing closed was cut
    assert Curve(c.points, closed=True).planar_view(c.plane) is not None  # simple, planar
    spacing = np.linalg.norm(np.diff(c.points, axis=0), axis=1)
    near = np.abs(spacing - 1e-3) < 0.05e-3
    assert near.mean() > (0.95 if noise > 0.5e-3 else 0.999)  # resampled every 1 mm


def test_time_stamps_order_a_shuffled_trace():
    P, T = draw(ellipse, outliers=0.0)
    t = np.arange(len(P)) * 0.01
    k = np.random.default_rng(5).permutation(len(P))
    c = trace_to_contour(P[k], t[k])
    assert errors(c, T)[1] < 0.6


def test_a_drawing_not_yet_closed_is_closed_across_a_small_gap():
    P, T = draw(ellipse, over=-0.04, outliers=0.0)  # stops 4 % short of its start
    c = trace_to_contour(P)
    assert 5.0 < c.gap_mm < 15.0 and c.overlap_points == 0
    mean, haus = errors(c, T)
    assert mean < 0.3 and haus < 2.5  # the gap is bridged by the smooth closed spline


@pytest.mark.parametrize(
    "make, reason",
    [
        (lambda: draw(ellipse, n=10)[0], "too short"),
        (lambda: draw(ellipse, over=-0.5, outliers=0.0)[0], "not closed"),
        (
            lambda: np.column_stack([np.linspace(0, 0.1, 500), np.zeros(500), np.zeros(500)]),
            "collinear",
        ),
        (lambda: _figure_eight(), "crosses itself"),
        (lambda: draw(lambda th: 0.002 * ellipse(th), outliers=0.0, noise=0.0)[0], "too short"),
        (lambda: np.full((100, 3), np.nan), "non-finite"),
        (lambda: np.zeros((100, 2)), "(n, 3)"),
    ],
    ids=["few-points", "open", "collinear", "figure-eight", "tiny", "nan", "shape"],
)
def test_a_trace_that_cannot_form_a_region_is_refused_with_the_reason(make, reason):
    with pytest.raises(TraceError, match=reason.replace("(", r"\(").replace(")", r"\)")):
        trace_to_contour(make())


def test_a_drawing_that_goes_on_past_its_start_is_refused_not_cut_to_its_first_lobe():
    """A figure-eight that returns to its start at its crossing, half-way (one lobe kept
    and the other cut, before), and a loop drawn twice, are refused; a loop drawn 10 %
    past its start is cut there, with the length cut reported."""
    for trace in (_figure_eight(turns=0.98), draw(ellipse, over=1.0, outliers=0.0)[0]):
        with pytest.raises(TraceError, match="after it first returns to its start") as e:
            trace_to_contour(trace)
        assert "figure-eight or a second loop" in str(e.value)
    P, _ = draw(ellipse, over=0.1, outliers=0.0)
    c = trace_to_contour(P)
    loop = c.curve.length
    assert 0.05 * loop < 1e-3 * c.overlap_mm < 0.15 * loop  # about a tenth of the loop
    assert c.to_json()["overlap_mm"] == c.overlap_mm


def _figure_eight(turns=1.05):
    th = np.linspace(0, 2 * turns * np.pi, 2000)
    xy = np.column_stack([0.04 * np.sin(th), 0.03 * np.sin(th) * np.cos(th)])
    return CENTER + np.column_stack([xy, np.zeros(len(th))])


def test_the_contour_file_the_command_line_and_a_working_fixture(tmp_path):
    from vfkit.station.session import run_task

    P, T = draw(kidney, tilt=0.0)
    trace = tmp_path / "trace.csv"
    trace.write_text(
        "x,y,z,t\n" + "\n".join(f"{x},{y},{z},{0.01 * i}" for i, (x, y, z) in enumerate(P))
    )
    out = tmp_path / "contour.json"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "vfkit",
            "specify",
            "--trace",
            str(trace),
            "--out",
            str(out),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert {"points", "plane", "residual_mm"} <= set(data)
    assert set(data["plane"]) == {"origin", "normal"}
    c = load_contour(out)
    assert errors(c, T)[1] < 0.6
    pts, t = read_trace_csv(trace)
    assert pts.shape == P.shape and t is not None
    # the drawn region as the within fixture's contour: the true tool stays inside it
    res = run_task("within", True, 4.0, scene=scene_with_contour(c))
    assert res["fault"] is None and res["mean_dev_curve_mm"] < 0.5
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y\n1,2\n")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "vfkit",
            "specify",
            "--trace",
            str(bad),
            "--out",
            str(tmp_path / "c2.json"),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "no column 'z'" in r.stderr


def test_ten_thousand_points_make_a_contour():
    P, T = draw(ellipse, n=10_000)
    assert errors(trace_to_contour(P), T)[1] < 0.6  # (its speed: vfkit bench)
