import json
import subprocess
import sys

import mujoco
import numpy as np

from vfkit.bench import TARGETS
from vfkit.cli import main
from vfkit.demo import run_task, seed_scene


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


def test_fixtures_reduce_deviation_in_the_demo_tasks():
    scene = seed_scene()
    for task in ("plane", "curve", "within"):
        off = run_task(None, task, scene, seconds=2.0)
        on = run_task(scene.fixtures[task], task, scene, seconds=2.0)
        assert on["mean_dev_plane_mm"] < 0.5 * off["mean_dev_plane_mm"], task
    curve_off = run_task(None, "curve", scene, seconds=2.0)
    curve_on = run_task(scene.fixtures["curve"], "curve", scene, seconds=2.0)
    assert curve_on["mean_dev_curve_mm"] < curve_off["mean_dev_curve_mm"]


def test_bench_json_has_every_target_key():
    r = vfkit("bench", "--quick", "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    for key in TARGETS:
        assert key in res and np.isfinite(res[key]) and res[key] >= 0
    assert res["control_tick_us"] > 0 and res["closed_loop_tick_us"] > res["control_tick_us"]
    assert 900 < res["paced_period_us_p50"] < 1100
    assert "commit" in res["machine"]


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
