"""Recordings: the schema of docs/recording.md, written atomically, values from the true state."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from vfkit.cli import main
from vfkit.station import run_task
from vfkit.station.recording import COLUMNS, SCHEMA_VERSION, Recorder, read_recording


def test_a_session_records_every_tick_with_units_and_metadata(tmp_path):
    path = tmp_path / "trial.parquet"
    res = run_task("curve", True, 1.5, seed=3, record=str(path), keep_track=True)
    assert res["recording"] == str(path) and path.exists()
    assert not (tmp_path / "trial.parquet.partial").exists()
    table, meta = read_recording(path)
    assert table.num_rows == 1500
    assert table.column_names == [n for n, _ in COLUMNS] + [
        "fixture_status",
        "mode",
        "fixture",
        "engaged",
    ]
    assert meta["schema_version"] == SCHEMA_VERSION and meta["units"] == dict(COLUMNS)
    assert meta["task"] == "curve" and meta["condition"] == "vf" and meta["seed"] == 3
    assert meta["scene"]["fixtures"]["curve"]["kp_curve"] == 0.01  # the gains are kept
    d = table.to_pydict()
    assert np.allclose(np.diff(d["t"]), 1e-3) and d["t"][0] == 0.0
    tip = np.column_stack([d["tip_x"], d["tip_y"], d["tip_z"]])
    assert np.array_equal(tip, res["track"])  # the true tip, tick for tick
    assert set(d["mode"]) == {"task"} and set(d["fixture"]) == {"curve"}
    assert set(d["fixture_status"]) <= {1, 2}
    # the fixture acted: the filtered twist differs from the commanded one
    cmd = np.column_stack([d[f"cmd_v{a}"] for a in "xyz"])
    des = np.column_stack([d[f"des_v{a}"] for a in "xyz"])
    assert np.abs(cmd - des).max() > 1e-4
    assert np.nanmax(np.abs(d["curve_distance"])) < 0.01


def test_the_metadata_is_strict_json_with_non_finite_numbers_as_strings(tmp_path):
    path = tmp_path / "t.parquet"
    rec = Recorder(path, {"activation": float("inf"), "xs": [1.0, float("nan")], "n": 3})
    rec.close()
    raw = pq.read_schema(path).metadata[b"metadata"].decode()

    def refuse(name):
        raise AssertionError(f"not strict JSON: {name}")

    assert json.loads(raw, parse_constant=refuse) == {
        "activation": "inf",
        "xs": [1.0, "nan"],
        "n": 3,
    }
    _, meta = read_recording(path)  # read back as the floats they were
    assert meta["activation"] == float("inf") and meta["xs"][0] == 1.0
    assert np.isnan(meta["xs"][1]) and meta["n"] == 3


def test_a_recording_is_only_visible_when_complete(tmp_path):
    path = tmp_path / "r.parquet"
    rec = Recorder(path, {"note": "x"}, block=10)
    z = np.zeros(6)
    for i in range(25):
        rec.add(i * 1e-3, z, z, z[:3], z, z, z[:3], np.full(4, np.nan), "task", None, True)
    assert not path.exists()
    assert rec.close() == path
    table = pq.read_table(path)
    assert table.num_rows == 25 and table["fixture"].to_pylist() == [""] * 25
    assert table["fixture_status"].to_pylist() == [-1] * 25
    assert json.loads(table.schema.metadata[b"metadata"])["note"] == "x"


def test_bad_record_paths_are_refused_before_any_work(tmp_path, capsys):
    assert main(["run", "--task", "plane", "--record", str(tmp_path / "x.csv")]) == 2
    assert "a recording is a .parquet file" in capsys.readouterr().err
    assert main(["run", "--task", "plane", "--record", str(tmp_path / "no" / "x.parquet")]) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(ValueError, match="parquet"):
        Recorder(tmp_path / "x.txt")
