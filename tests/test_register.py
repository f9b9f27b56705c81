"""vfkit register: pivot calibration of the tracked stylus and the paired-point registration
of tracker to robot, in a simulated lab and through the prompts a real tracker gets."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vfkit.cli import main
from vfkit.study.lab import TOOL_TIP_MM, SimulatedLab, collect, register_lab
from vfkit.study.registration import fiducials, fit_errors, paired_point_fit, pivot_calibration

CENTRE = np.array([0.52, -0.15, 0.40])


def test_a_pivot_finds_the_tip_and_refuses_a_pivot_that_cannot():
    rng = np.random.default_rng(0)
    tip, c = np.array([3.0, -130.0, 1.0]), np.array([100.0, 50.0, 1500.0])
    R = Rotation.from_rotvec(rng.normal(0.0, 0.3, (50, 3))).as_matrix()
    p = c - R @ tip
    t, cc, rms, se = pivot_calibration(R, p)
    np.testing.assert_allclose(t, tip, atol=1e-9)
    np.testing.assert_allclose(cc, c, atol=1e-9)
    assert rms < 1e-9 and se < 1e-9
    noisy = pivot_calibration(R, p + rng.normal(0.0, 0.2, p.shape))
    assert 0.05 < noisy[2] < 0.6 and 0.0 < noisy[3] < 1.0
    with pytest.raises(ValueError, match="at least 10 poses"):
        pivot_calibration(R[:5], p[:5])
    still = np.repeat(np.eye(3)[None], 20, axis=0)
    with pytest.raises(ValueError, match="turned through 0.0 degrees"):
        pivot_calibration(still, np.zeros((20, 3)))
    there = np.linspace(0.0, 0.5, 20)  # there and back: the last pose is the first
    ang = np.concatenate([there, there[::-1]])
    R2 = Rotation.from_rotvec(np.c_[ang, 0.3 * np.sin(6 * ang), 0 * ang]).as_matrix()
    np.testing.assert_allclose(pivot_calibration(R2, c - R2 @ tip)[0], tip, atol=1e-6)
    spin = Rotation.from_rotvec(np.outer(np.linspace(0.0, 1.0, 30), [0, 1, 0])).as_matrix()
    with pytest.raises(ValueError, match="about one axis only"):
        pivot_calibration(spin, c - spin @ tip)


def test_the_expected_tre_matches_monte_carlo():
    rng = np.random.default_rng(1)
    A = fiducials(CENTRE)
    target = CENTRE + [0.05, 0.0, 0.0]
    fle = 0.3e-3
    tre2, pred = [], []
    for _ in range(3000):
        B = A + rng.normal(0.0, fle / np.sqrt(3.0), A.shape)
        T = paired_point_fit(A, B)
        tre2.append(np.sum((T[:3, :3] @ target + T[:3, 3] - target) ** 2))
        pred.append(fit_errors(A, B, T, target)["tre_expected"] ** 2)
    # Fitzpatrick's TRE from the true FLE, and on average from the FLE estimated by the FRE
    assert np.sqrt(np.mean(tre2)) == pytest.approx(np.sqrt(np.mean(pred)), rel=0.1)
    exact = fit_errors(A, A, np.eye(4), target)
    assert exact["fre"] == 0.0 and exact["tre_expected"] == 0.0


def test_the_simulated_lab_is_registered_to_within_its_errors():
    F = fiducials(CENTRE)
    lab = SimulatedLab(F, seed=3)
    reg = register_lab(lab.tracker, F, lab.wait, CENTRE)
    assert np.linalg.norm(reg.tip_mm - TOOL_TIP_MM) < 0.5
    T, Tt = reg.T_tracker_robot, lab.T_true
    true_tre = np.linalg.norm((T[:3, :3] - Tt[:3, :3]) @ CENTRE + T[:3, 3] - Tt[:3, 3]) * 1e3
    assert true_tre < 0.5 and 0.02 < reg.fre_mm < 0.5
    assert true_tre < 3 * reg.tre_expected_mm  # the expected TRE is of the right size
    with pytest.raises(ValueError, match="on a line"):
        register_lab(lab.tracker, np.outer(np.arange(4), [0.01, 0, 0]), lab.wait)


def test_a_tool_not_seen_is_refused_by_name():
    class Blind:
        def get_frame(self):
            return [1], [0.0], [1], [np.full((4, 4), np.nan)], [np.nan]

    with pytest.raises(RuntimeError, match="not seen in 20 of 20 frames while pivoting"):
        collect(Blind(), 20, "pivoting")


def test_vfkit_register_writes_what_the_live_study_reads(tmp_path, capsys):
    from vfkit.cli.lab import _registration

    out = tmp_path / "reg.json"
    assert main(["register", "--out", str(out), "--json", "--seed", "2"]) == 0
    printed = json.loads(capsys.readouterr().out)
    data = json.loads(out.read_text())
    assert printed == data and data["tre_true_mm"] < 0.5 and data["fre_mm"] > 0
    T, tip = _registration(str(out))
    assert T.shape == (4, 4) and np.allclose(tip, data["tip_mm"])
    csv = tmp_path / "fid.csv"
    csv.write_text("x,y,z\n500,0,300\n600,0,300\n")
    assert main(["register", "--out", str(out), "--fiducials", str(csv)]) == 2
    assert "at least 3 fiducials" in capsys.readouterr().err
    csv.write_text("\ufeff500,0,300\n6e2,0,300\n500,100,300\n")  # a byte-order mark, 6e2
    from vfkit.cli.lab import _fiducials

    want = [[0.5, 0.0, 0.3], [0.6, 0.0, 0.3], [0.5, 0.1, 0.3]]
    np.testing.assert_allclose(_fiducials(str(csv)), want)
    csv.write_text("500,0,300\n600,0\n")
    assert main(["register", "--out", str(out), "--fiducials", str(csv)]) == 2
    assert "line 2: need x, y, z in mm" in capsys.readouterr().err
    assert main(["register", "--out", str(out), "--tracker", "ndi"]) == 2
    assert "--tracker ndi needs --rom" in capsys.readouterr().err


def test_with_a_real_tracker_each_step_is_prompted(tmp_path, capsys, monkeypatch):
    import vfkit.study.tracker as tracker_module

    F = fiducials(CENTRE)
    lab = SimulatedLab(F, seed=4)  # stands in for the NDI tracker and the person
    monkeypatch.setattr(tracker_module, "ndi_tracker", lambda rom, port=None: lab.tracker)
    steps = iter([("pivot", None)] + [("fiducial", k) for k in range(len(F))])
    monkeypatch.setattr("builtins.input", lambda: lab.wait(*next(steps)) or "")
    out = tmp_path / "reg.json"
    assert main(["register", "--out", str(out), "--tracker", "ndi", "--rom", "stylus.rom"]) == 0
    err = capsys.readouterr().err
    assert "pivot it about the tip" in err and "Touch fiducial 8 of 8" in err
    data = json.loads(out.read_text())
    assert "tre_true_mm" not in data and data["tracker"] == "NDI tracker, ROM stylus.rom"
