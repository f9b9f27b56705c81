import json
import re
import subprocess
import sys

import mujoco
import numpy as np

from vfkit.bench import FULL_ONLY, REPORTED, TARGETS
from vfkit.cli import main
from vfkit.scene import packaged_scene
from vfkit.station import run_task


def vfkit(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "vfkit.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=600,
    )


def test_demo_runs_and_writes_a_figure(tmp_path):
    r = vfkit("demo", "--seconds", "0.5", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "within" in r.stdout and "plane mean" in r.stdout
    png = tmp_path / "demo.png"
    assert png.exists() and png.read_bytes()[:4] == b"\x89PNG"


def test_fixtures_reduce_deviation_in_the_seed_tasks():
    scene = packaged_scene()
    res = {
        (t, vf): run_task(t, vf, 3.0, scene=scene)
        for t in ("plane", "curve", "within")
        for vf in (False, True)
    }
    for t in ("plane", "curve", "within"):
        assert res[t, True]["mean_dev_plane_mm"] < 0.5 * res[t, False]["mean_dev_plane_mm"], t
        assert res[t, True]["weighted_dev_mm"] < res[t, False]["weighted_dev_mm"], t
    assert res["curve", True]["mean_dev_curve_mm"] < 0.5 * res["curve", False]["mean_dev_curve_mm"]


def test_bench_json_has_every_target_key():
    r = vfkit("bench", "--quick", "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    for key in [*(k for k in TARGETS if k not in FULL_ONLY), *REPORTED]:
        assert key in res and np.isfinite(res[key]) and res[key] >= 0
    assert res["control_tick_us"] > 0 and res["closed_loop_tick_us"] > res["control_tick_us"]
    assert 900 < res["paced_period_us_p50"] < 1100
    assert "commit" in res["machine"]
    assert "study_wall_s" not in res["targets"]  # the full run's only
    for key, (target, kind, _, _) in TARGETS.items():  # each target with its met flag
        if key in FULL_ONLY:
            continue
        t = res["targets"][key]
        assert t["target"] == target and t["kind"] == kind and t["value"] == res[key]
        assert t["met"] == (res[key] <= target if kind == "max" else res[key] >= target)
    assert res["all_met"] == all(t["met"] for t in res["targets"].values())
    # the reference libraries, measured in the same run
    assert res["pinocchio_fk_jacobian_us"] > 0 and res["rtb_ets_fk_jacobian_us"] > 0
    for dep in ("numpy", "pin", "mujoco", "numba", "scipy", "pydantic", "roboticstoolbox-python"):
        assert res["machine"][dep] != "not installed", dep


def test_bench_check_exits_1_when_a_target_is_missed(monkeypatch, capsys):
    from vfkit import bench

    fake = {key: target for key, (target, *_rest) in TARGETS.items()}  # exactly on target
    fake.update({k: 0.0 for k in REPORTED})

    def run(**_):
        return {**fake, "targets": bench.evaluate(fake), "all_met": True, "machine": {}}

    monkeypatch.setattr(bench, "run", run)
    assert main(["bench", "--json", "--check"]) == 0
    fake["control_tick_us"] = 2 * TARGETS["control_tick_us"][0]
    assert bench.evaluate(fake)["control_tick_us"]["met"] is False

    def run_missed(**_):
        t = bench.evaluate(fake)
        return {**fake, "targets": t, "all_met": False, "machine": {}}

    monkeypatch.setattr(bench, "run", run_missed)
    capsys.readouterr()
    assert main(["bench", "--check"]) == 1
    out = capsys.readouterr()
    assert "SOME TARGETS MISSED" in out.out and "control_tick_us" in out.err
    assert main(["bench"]) == 0  # without --check a miss is reported, not an error


def test_export_mjcf_loads_in_mujoco(tmp_path):
    out = tmp_path / "puma.xml"
    assert main(["export", "--format", "mjcf", "-o", str(out)]) == 0
    model = mujoco.MjModel.from_xml_path(str(out))
    assert model.nq == 6 and model.nu == 6


def test_scene_command_reports_errors_with_exit_code_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[fixtures.a]\ntype = 'plane'\nplane = 'nope'\n")
    assert main(["scene", str(bad)]) == 2
    assert "unknown plane 'nope'" in capsys.readouterr().err
    good = tmp_path / "good.toml"
    good.write_text(
        "[planes.p]\norigin = [0, 0, 0]\nnormal = [0, 0, 1]\n"
        "[fixtures.a]\ntype = 'plane'\nplane = 'p'\n"
    )
    assert main(["scene", str(good)]) == 0
    assert "PlaneFixture" in capsys.readouterr().out


def test_run_prints_the_metrics_as_json(tmp_path):
    r = vfkit("run", "--task", "curve", "--vf", "on", "--seconds", "1", "--seed", "2", "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    for key in (
        "mean_dev_plane_mm",
        "rms_dev_plane_mm",
        "max_dev_plane_mm",
        "mean_dev_curve_mm",
        "rms_dev_curve_mm",
        "realtime_factor",
        "tick_us_p50",
        "tick_us_p99",
    ):
        assert np.isfinite(res[key])
    assert res["task"] == "curve" and res["vf"] is True and res["realtime_factor"] > 1
    scene = tmp_path / "hard.toml"
    text, n = re.subn(  # the plane fixture's k_tau, whatever its comment
        r"(\[fixtures\.plane\][^\[]*?\nk_tau = )0\.1", r"\g<1>0.0", seed_scene_text()
    )
    assert n == 1
    scene.write_text(text)
    r = vfkit("run", "--task", "plane", "--seconds", "1", "--scene", str(scene), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["max_dev_plane_mm"] < 1.5
    bad = vfkit("run", "--task", "plane", "--seconds", "0")
    assert bad.returncode == 2 and "must be a number of seconds in (0, 1e+06]" in bad.stderr


def seed_scene_text():
    from importlib import resources

    return resources.files("vfkit").joinpath("scenes/seed_tasks.toml").read_text()


def test_python_and_cli_give_identical_results_for_one_scene(tmp_path, capsys):
    from importlib import resources

    from vfkit.scene import load_scene

    text = resources.files("vfkit").joinpath("scenes/seed_tasks.toml").read_text()
    f = tmp_path / "stiff.toml"
    f.write_text(
        text + "\n[plant]\ntool_mass = 0.2\n\n[controller]\nkd = [80, 80, 80, 80, 80, 80]\n"
    )
    py = run_task("curve", True, 0.5, seed=3, scene=load_scene(f))
    assert (
        main(
            [
                "run",
                "--task",
                "curve",
                "--seconds",
                "0.5",
                "--seed",
                "3",
                "--scene",
                str(f),
                "--json",
            ]
        )
        == 0
    )
    cli = json.loads(capsys.readouterr().out)
    for k in ("mean_dev_plane_mm", "mean_dev_curve_mm", "weighted_dev_mm"):
        assert py[k] == cli[k]
    default = run_task("curve", True, 0.5, seed=3)  # the scene's tables changed the run
    assert default["mean_dev_curve_mm"] != py["mean_dev_curve_mm"]
