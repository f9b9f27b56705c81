"""Any fixture on any task, a custom operator, and the loop runner's own recording."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vfkit.cli import main
from vfkit.control import Controller
from vfkit.fixtures import unregister_fixture
from vfkit.sim import PlantConfig, PumaPlant
from vfkit.station import Q_START, LoopRunner, run_task, station_arm
from vfkit.station.recording import read_recording


def test_any_fixture_of_the_scene_runs_on_any_task(tmp_path):
    path = tmp_path / "within_on_plane.parquet"
    res = run_task("within", True, 0.5, fixture="plane", record=str(path))
    assert res["fixture"] == "plane"
    table, meta = read_recording(path)
    assert set(table.column("fixture").to_pylist()) == {"plane"}
    assert meta["task"] == "within" and meta["fixture"] == "plane"
    with pytest.raises(ValueError, match=r"no fixture named 'funnel' \(it has: plane, curve"):
        run_task("plane", True, 0.5, fixture="funnel")
    with pytest.raises(ValueError, match="fixture='plane' needs vf=True"):
        run_task("plane", False, 0.5, fixture="plane")


def test_a_custom_operator_drives_the_task_from_the_true_pose(tmp_path):
    seen = []

    def operator(t, T):
        seen.append((t, T))
        return np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.0])  # 20 mm/s along x

    path = tmp_path / "op.parquet"
    res = run_task("plane", False, 0.5, operator=operator, keep_track=True, record=str(path))
    track = res["track"]
    assert len(seen) == 500 and seen[0][0] == 0.0 and seen[1][0] == pytest.approx(1e-3)
    t, T = seen[-1]
    assert T.shape == (4, 4) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    assert np.allclose(T[:3, 3], track[-2])  # the true tip the tick before the last
    moved = track[-1] - track[0]
    assert 0.004 < moved[0] < 0.011 and abs(moved[1]) < 0.001  # along x, accel-limited start
    assert read_recording(path)[1]["operator"].endswith("operator")
    with pytest.raises(ValueError, match="operator must be a callable"):
        run_task("plane", False, 0.5, operator="fast")


def test_an_operator_that_raises_or_gives_garbage_holds_the_arm():
    def bad(t, T):
        if t < 0.25:
            raise RuntimeError("device unplugged")
        return np.full(6, np.nan)

    res = run_task("plane", False, 0.5, operator=bad, keep_track=True)
    track = res["track"]
    assert res["rejected"] == 500 and res["fault"] is None
    assert np.linalg.norm(track - track[0], axis=1).max() < 2e-4  # the true tip held


def test_the_loop_runner_records_a_run_whole(tmp_path):
    pc = PlantConfig()
    plant = PumaPlant(pc, q0=Q_START)
    ctrl = Controller(station_arm(plant=pc))
    path = tmp_path / "loop.parquet"
    runner = LoopRunner(plant, ctrl, record=path, record_metadata={"lab": "bench 2"})
    stats = runner.run(0.2)
    table, meta = read_recording(path)
    assert stats.recording == str(path) and table.num_rows == stats.ticks == 200
    assert meta["lab"] == "bench 2" and meta["plant"]["timestep"] == pc.timestep
    d = table.to_pydict()
    assert d["t"][0] == 0.0 and not any(d["engaged"])  # no source: never engaged
    assert np.allclose(d["tip_x"][-1], plant.tip()[0])
    runner.run(0.1)  # a second run writes its own file whole
    assert read_recording(path)[0].num_rows == 100
    with pytest.raises(ValueError, match="a recording is a .parquet file"):
        LoopRunner(plant, ctrl, record=tmp_path / "x.csv")


def test_vfkit_run_takes_a_user_fixture_from_the_scene_imports(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("VFKIT_PLUGINS", raising=False)
    (tmp_path / "wallfix.py").write_text(
        "import numpy as np\n"
        "from vfkit.fixtures import ProjectionFixture, Terms, register_fixture\n"
        "@register_fixture('trun_wall')\n"
        "class Wall(ProjectionFixture):\n"
        "    def terms(self, p, v):\n"
        "        n = np.array([0.0, 0.0, 1.0])\n"
        "        return Terms(np.eye(3) - np.outer(n, n), np.outer(n, n), 0.0)\n"
    )
    (tmp_path / "s.toml").write_text('imports = ["wallfix.py"]\n[fixtures.w]\ntype = "trun_wall"\n')
    try:
        args = ["run", "--task", "plane", "--scene", str(tmp_path / "s.toml"), "--fixture", "w"]
        assert main([*args, "--seconds", "0.5", "--json"]) == 0
        res = json.loads(capsys.readouterr().out)
        assert res["fixture"] == "w" and res["fault"] is None
        assert main([*args, "--vf", "off"]) == 2
        assert "leave out --vf off" in capsys.readouterr().err
    finally:
        unregister_fixture("trun_wall")
