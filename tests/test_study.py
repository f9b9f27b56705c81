"""The in-silico study: operator model, tracker, trials, the protocol (order, seeds, resume,
workers), the report and the command line."""

import json
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy import signal as sps

from vfkit.station.recording import read_recording
from vfkit.study.operator import OperatorModel, OperatorParams, _ou, _tremor, min_jerk_arc
from vfkit.study.protocol import TASKS, StudyConfig, plan, run_study, trial_seed
from vfkit.study.tracker import SimulatedVicra, tool_position
from vfkit.study.trial import TrialSpec, metrics, run_trial, study_scene

SCENE = study_scene()


# ------------------------------------------------------------------------ operator model
def test_minimum_jerk_segments_cover_the_path_at_the_mean_speed():
    t = np.arange(0.0, 6.0, 1e-3)
    s, ds = min_jerk_arc(t, speed=0.02, segment=0.03)
    assert np.all(np.diff(s) >= -1e-15) and s[0] == 0.0
    T = 0.03 / 0.02
    k = np.searchsorted(t, [T, 2 * T])
    assert np.allclose(s[k], [0.03, 0.06], atol=1e-6)  # a segment ends at rest, on its length
    assert np.allclose(ds[k], 0.0, atol=1e-6)
    assert ds.max() == pytest.approx(1.875 * 0.02, rel=1e-3)  # min-jerk peak = 15/8 mean


def test_tremor_is_band_limited_with_the_stated_rms():
    rng = np.random.default_rng(1)
    p = OperatorParams(tremor_rms=100e-6)
    x = _tremor(rng, 60_000, 1e-3, p)
    assert np.allclose(x.std(axis=0), 100e-6, rtol=1e-6)
    f, pxx = sps.welch(x[:, 0], fs=1000.0, nperseg=4096)
    band = (f >= 8.0) & (f <= 12.0)
    assert f[np.argmax(pxx)] == pytest.approx(10.0, abs=2.5)
    assert pxx[band].sum() > 0.6 * pxx.sum()  # most of the power in 8-12 Hz


def test_the_perception_drift_has_the_stated_spread():
    x = _ou(np.random.default_rng(2), 400_000, 1e-3, 0.003, 1.0)
    assert x.std() == pytest.approx(0.003, rel=0.1)


def test_an_operator_is_deterministic_and_its_twist_finite():
    plane, curve = SCENE.planes["table"], SCENE.curves["circle"]
    a = OperatorModel("curve", plane, curve, OperatorParams(), 2.0, seed=4)
    b = OperatorModel("curve", plane, curve, OperatorParams(), 2.0, seed=4)
    c = OperatorModel("curve", plane, curve, OperatorParams(), 2.0, seed=5)
    assert np.array_equal(a.target, b.target) and not np.array_equal(a.target, c.target)
    still = OperatorModel("curve", plane, curve, OperatorParams(tilt_sd=0.0), 2.0, seed=4)
    tip = a.start.copy()
    turn = []
    for _ in range(200):
        v = a.twist(tip, np.zeros(3))
        assert np.isfinite(v).all()
        assert still.twist(tip, np.zeros(3))[3:].tolist() == [0.0, 0.0, 0.0]  # a still wrist
        turn.append(v[3:].copy())
        tip = tip + v[:3] * 1e-3
    # the hand's turn from its start, over whole trials: 1 degree RMS per axis
    turns = [
        np.cumsum(OperatorModel("curve", plane, curve, OperatorParams(), 30.0, seed=k).wff, 0)
        for k in range(12)
    ]
    rms = np.sqrt(np.mean(np.concatenate(turns) ** 2)) * 1e-3
    assert np.radians(0.8) < rms < np.radians(1.1)
    with pytest.raises(ValueError, match="task must be one of"):
        OperatorModel("nope", plane, curve, OperatorParams(), 1.0)


def test_the_hand_yields_to_a_rising_master_force():
    plane, curve = SCENE.planes["table"], SCENE.curves["circle"]
    p = OperatorParams(tremor_rms=0.0, depth_sd=0.0, lateral_sd=0.0, gain=1e-3)
    op = OperatorModel("plane", plane, curve, p, 1.0, seed=0)
    tip = op.start.copy()
    base = op.twist(tip, np.zeros(3)).copy()
    for k in range(1, 50):  # the force rises along +z by 1 N per tick
        v = op.twist(tip, np.array([0.0, 0.0, float(k)]))
    assert v[2] - base[2] > 0.5 / (p.arm_stiffness * 1e-3) * 0.5  # moves along the force


# ------------------------------------------------------------------------------ tracker
def test_the_simulated_vicra_answers_as_ndi_tracker_get_frame():
    T = np.eye(4)
    T[:3, 3] = [0.5, -0.1, 0.4]
    trk = SimulatedVicra(lambda: T, lambda: 1.5, seed=3)
    ports, stamps, frames, tracking, quality = trk.get_frame()
    assert ports == [1] and stamps == [1.5] and frames == [1] and len(quality) == 1
    M = tracking[0]
    assert M.shape == (4, 4) and np.allclose(M[:3, 3], [500.0, -100.0, 400.0], atol=2.0)  # mm
    err = np.array([tool_position(trk.get_frame()[3][0]) - T[:3, 3] for _ in range(4000)])
    rms3d = math.sqrt((err**2).sum(axis=1).mean())
    assert rms3d == pytest.approx(0.25e-3, rel=0.05)  # NDI's 0.25 mm RMS
    assert np.isnan(tool_position(np.full((4, 4), np.nan))).all()  # a missed frame


def test_a_registered_tracker_frame_comes_back_to_the_robot_frame():
    Tr = np.eye(4)
    Tr[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    Tr[:3, 3] = [1.0, 2.0, 0.5]
    p = np.array([0.4, 0.1, 0.3])
    T = np.eye(4)
    T[:3, 3] = p
    trk = SimulatedVicra(lambda: T, lambda: 0.0, T_tracker_robot=Tr, rms=0.0)
    assert np.allclose(tool_position(trk.get_frame()[3][0], Tr), p, atol=1e-12)


# -------------------------------------------------------------------------------- trials
def test_a_trial_writes_its_file_and_its_metrics(tmp_path):
    spec = TrialSpec("within", 2, 3, "vf", seed=11, seconds=2.0)
    path = tmp_path / f"{spec.name}.parquet"
    m = run_trial(spec, path=path)
    assert m["fault"] is None and m["tracker_frames"] == 40  # 20 Hz for 2 s
    assert m["table_mm"] == m["weighted_dev_mm"] and m["true_table_mm"] > 0
    table, meta = read_recording(path)
    assert table.num_rows == 40  # 20 Hz rows: one per tracker frame
    assert meta["task"] == "within" and meta["user"] == 2 and meta["condition"] == "vf"
    assert meta["metrics"]["table_mm"] == m["table_mm"] and meta["units"]["trk_x"] == "m"
    assert meta["gains"]["kp_plane"] == 0.01 and meta["operator"]["speed"] == 0.02
    trk = np.column_stack([table.column(c).to_numpy() for c in ("trk_x", "trk_y", "trk_z")])
    assert metrics("within", trk, SCENE)["table_mm"] == pytest.approx(m["table_mm"])
    assert run_trial(spec)["table_mm"] == m["table_mm"]  # same seed, same numbers


def test_the_fixture_reduces_the_table_metric_in_every_task():
    for task in ("plane", "curve", "within"):
        wo = run_trial(TrialSpec(task, 1, 1, "no_vf", seed=3, seconds=8.0))["table_mm"]
        w = run_trial(TrialSpec(task, 1, 1, "vf", seed=3, seconds=8.0))["table_mm"]
        assert w < 0.6 * wo, (task, wo, w)


# ------------------------------------------------------------------------------ protocol
def test_the_plan_is_randomised_recorded_and_seeded_by_identity():
    cfg = StudyConfig(users=2, trials=3, seconds=1.0, seed=5, order="random")
    a, b = plan(cfg), plan(cfg)
    assert [s.name for s in a] == [s.name for s in b]
    assert len(a) == 2 * 3 * 2 * 3 and len({s.name for s in a}) == len(a)
    for user in (1, 2):
        mine = [s for s in a if s.user == user]
        assert [s.order for s in mine] == list(range(1, 19))
        conds = [s.condition for s in mine]
        assert conds != sorted(conds)  # conditions interleaved, not blocked
    other = plan(cfg.model_copy(update={"seed": 6}))
    assert [s.name for s in other] != [s.name for s in a]
    s = a[0]
    assert s.seed == trial_seed(5, s.user, s.task, s.condition, s.trial)


def test_the_seeds_order_is_the_default_and_changes_only_the_recorded_order():
    cfg = StudyConfig(users=2, trials=3, seconds=1.0, seed=5)
    assert cfg.order == "seed"
    seeded, rnd = plan(cfg), plan(cfg.model_copy(update={"order": "random"}))
    for user in (1, 2):
        mine = [(s.task, s.condition, s.trial) for s in seeded if s.user == user]
        # Chapter IV: the tasks in turn, five (here three) without, then as many with
        assert mine == [
            (task, cond, k) for task in TASKS for cond in ("no_vf", "vf") for k in (1, 2, 3)
        ]
    by_name = {s.name: s for s in rnd}
    assert {s.name for s in seeded} == set(by_name)
    for s in seeded:  # the same trials, the same seeds and operators: only the order moves
        r = by_name[s.name]
        assert (r.seed, r.params, r.seconds) == (s.seed, s.params, s.seconds)
    assert [s.name for s in seeded] != [s.name for s in rnd]


def _small(tmp_path, name):
    return StudyConfig(users=1, trials=2, seconds=1.0, seed=2), tmp_path / name


def test_a_killed_study_resumes_to_the_uninterrupted_result(tmp_path):
    cfg, whole = _small(tmp_path, "whole")
    ref = run_study(cfg, whole, workers=1)
    cut = tmp_path / "cut"
    code = (
        "from vfkit.study.protocol import StudyConfig, run_study\n"
        f"run_study(StudyConfig(users=1, trials=2, seconds=1.0, seed=2), {str(cut)!r}, "
        "workers=1)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code])
    t0 = time.monotonic()
    while len(list((cut / "trials").glob("*.parquet"))) < 4:
        assert proc.poll() is None, "the study ended before it could be interrupted"
        assert time.monotonic() - t0 < 120
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    written = len(list((cut / "trials").glob("*.parquet")))
    assert 4 <= written < 12 and not (cut / "results.json").exists()
    res = run_study(cfg, cut, workers=1)  # resumes: skips the finished trials
    assert res == ref
    with pytest.raises(ValueError, match="holds a study with other settings"):
        run_study(cfg.model_copy(update={"seed": 3}), cut, workers=1)


def test_the_numbers_do_not_depend_on_the_workers(tmp_path):
    cfg, one = _small(tmp_path, "one")
    a = run_study(cfg, one, workers=1)
    b = run_study(cfg, tmp_path / "two", workers=2)
    assert a == b


def test_the_study_command_line_and_its_report(tmp_path):
    out = tmp_path / "study"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "vfkit",
            "study",
            "--users",
            "1",
            "--trials",
            "2",
            "--seconds",
            "1",
            "--out",
            str(out),
            "--json",
            "--workers",
            "2",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert len(res["tests"]) == 3
    for t in res["tests"]:
        assert set(t) == {
            "task",
            "user",
            "mean_without_mm",
            "mean_with_mm",
            "p_seed_test",
            "p_paired",
            "p_holm",
        }
        assert t["user"] == 1 and t["mean_with_mm"] < t["mean_without_mm"]
        assert t["p_seed_test"] <= t["p_holm"] <= min(1.0, 3 * t["p_seed_test"])
    assert [g["task"] for g in res["group"]] == ["plane", "curve", "within"]
    for g in res["group"]:  # one user: no test across users, null in strict JSON
        assert set(g) == {"task", "p_paired_users", "p_mixed", "effect_mm", "effect_mm_ci"}
        assert g["p_paired_users"] is None and g["p_mixed"] is None
        assert g["effect_mm_ci"] == [None, None] and g["effect_mm"] > 0
    for r in res["power"]:  # one user: how many users is not known, how many trials is
        assert r["users_needed"] is None and r["trials_needed"] >= 2
    assert "NaN" not in (out / "results.json").read_text()
    assert "<h2>Power</h2>" in (out / "report.html").read_text()
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 4 and "http" not in html.split("<body>")[1]
    assert {p.name for p in (out / "figures").glob("*.png")} == {
        "deviation_plane.png",
        "deviation_curve.png",
        "deviation_within.png",
        "predicted_vs_seed.png",
    }
    # the obstacle task in the same folder: its figure joins the report
    args = ["--users", "1", "--trials", "2", "--seconds", "2", "--workers", "1"]
    obs = [sys.executable, "-m", "vfkit", "study", "--task", "obstacle", "--out", str(out)]
    r = subprocess.run([*obs, *args], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 5 and "the obstacle task" in html


def test_the_study_runs_on_a_local_ray_instance(tmp_path):
    cfg = StudyConfig(users=1, trials=2, seconds=0.5, seed=4)
    a = run_study(cfg, tmp_path / "here", workers=1)
    b = run_study(cfg, tmp_path / "ray", ray_address="local")
    assert a == b  # Ray is an engine for the same study: the same numbers


def test_a_scene_file_defines_the_tasks_and_the_trial_length(tmp_path):
    from importlib import resources

    text = resources.files("vfkit").joinpath("scenes/seed_tasks.toml").read_text()
    scene = tmp_path / "wide.toml"
    scene.write_text(text.replace("radius = 0.05", "radius = 0.04") + "\n[trial]\nseconds = 1.0\n")
    out = tmp_path / "s"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "vfkit",
            "study",
            "--users",
            "1",
            "--trials",
            "2",
            "--scene",
            str(scene),
            "--out",
            str(out),
            "--json",
            "--workers",
            "1",
            "--no-report",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    manifest = json.loads((out / "study.json").read_text())
    assert manifest["config"]["seconds"] == 1.0 and manifest["scene_sha256"]
    _, meta = read_recording(next((out / "trials").glob("*.parquet")))
    assert meta["seconds"] == 1.0
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[fixtures.within]", "[fixtures.inside]"))
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "vfkit",
            "study",
            "--scene",
            str(bad),
            "--out",
            str(tmp_path / "b"),
            "--users",
            "1",
            "--trials",
            "2",
            "--seconds",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "a study scene needs fixture 'within'" in r.stderr
    scene.write_text(text.replace("radius = 0.05", "radius = 0.03") + "\n[trial]\nseconds = 1.0\n")
    r = subprocess.run(  # the scene changed under a study: refused, not mixed
        [
            sys.executable,
            "-m",
            "vfkit",
            "study",
            "--users",
            "1",
            "--trials",
            "2",
            "--scene",
            str(scene),
            "--out",
            str(out),
            "--workers",
            "1",
            "--no-report",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "holds a study with other settings" in r.stderr


def test_a_gain_sweep_reports_deviation_against_task_time(tmp_path):
    from vfkit.study.sweep import SweepConfig, run_sweep

    cfg = SweepConfig(
        task="plane", gain="k_tau", values=[0.01, 1.0], users=1, trials=2, seconds=3.0
    )
    res = run_sweep(cfg, tmp_path / "sw", workers=2)
    lo, hi = res["points"]
    assert lo["value"] == 0.01 and hi["value"] == 1.0 and lo["trials"] == 2
    # the non-preferred direction passed whole (k_tau = 1) lets the tool leave the plane
    assert lo["table_mm"] < hi["table_mm"] < res["without_vf"]["table_mm"]
    assert all(p["task_time_s"] > 0 for p in res["points"])
    assert (tmp_path / "sw" / "sweep.png").stat().st_size > 10_000
    again = run_sweep(cfg, tmp_path / "sw", workers=1)  # resumed: every trial is on disk
    assert again == res
    with pytest.raises(ValueError, match="has no gain 'k_nope'"):
        run_sweep(cfg.model_copy(update={"gain": "k_nope"}), tmp_path / "x")
    with pytest.raises(ValueError, match="k_tau = -1.0"):
        run_sweep(cfg.model_copy(update={"values": [-1.0]}), tmp_path / "y")


class _Hand:
    """A page master streaming a still handle from a thread: ``engage`` as set, released
    and pressed again by :meth:`fresh_engage`."""

    def __init__(self, ch, st) -> None:
        import threading

        from vfkit.teleop.netproc import POSE

        self.engage, self._stop, self.st, self.sent = False, threading.Event(), st, 0
        self.T = np.eye(4)  # the handle's pose: moving it moves an engaged tool
        self.speed = 0.0  # m/s along x

        def stream() -> None:
            last = time.perf_counter()
            while not self._stop.is_set():
                now = time.perf_counter()
                self.T[0, 3] += self.speed * (now - last)
                last = now
                ch.put(POSE, now, now, self.engage, False, self.T.copy())
                self.sent += 1
                time.sleep(0.01)  # the stream's rate, 100 Hz

        self._th = threading.Thread(target=stream, daemon=True)
        self._th.start()

    def fresh_engage(self) -> None:
        """Release (until the station has had released samples and is not engaged), then
        press."""
        self.engage = False
        n0, t0 = self.sent, time.monotonic()
        while self.sent < n0 + 5 or self.st.engaged:
            assert time.monotonic() - t0 < 10.0, "the release never reached the station"
            time.sleep(0.01)
        self.engage = True

    def close(self) -> None:
        self._stop.set()
        self._th.join(timeout=5)


def test_a_live_study_prompts_records_aborts_and_resumes(tmp_path):
    import threading

    from vfkit.station.live import LiveStation
    from vfkit.station.questionnaire import TLX_SCALES
    from vfkit.study.live import LiveStudy
    from vfkit.teleop import MasterConfig
    from vfkit.teleop.netproc import Channel

    # a 0.5 s watchdog: the hand streams from a thread of the loop's own process
    st = LiveStation("plane", vf=False, master=MasterConfig(timeout=0.5), master_source="page")
    ch = Channel()
    st.attach(ch)
    cfg = StudyConfig(users=1, trials=2, seconds=0.3, seed=1)
    study = LiveStudy(st, cfg, tmp_path / "live")
    th = threading.Thread(target=st.run, kwargs={"seconds": None}, daemon=True)
    th.start()
    hand = _Hand(ch, st)

    def wait(pred, timeout=20.0):
        t0 = time.monotonic()
        while not pred():
            assert time.monotonic() - t0 < timeout
            time.sleep(0.02)

    try:
        y = st.status()["study"]
        assert y["state"] == "waiting" and y["total"] == 12 and "trial 1 of 12" in y["prompt"]
        first = y["name"]
        hand.fresh_engage()  # engaged before Start trial: the trial waits for a new press
        ch.put_command({"cmd": "trial_start"})
        wait(lambda: study.state == "ready")
        start = st.plant.tip().copy()  # the task's start point, reached by a joint move
        assert not st.engaged and st.ctrl.modes.mode.value == "task"
        t_ready = st.plant.t
        wait(lambda: st.plant.t > t_ready + 0.3)  # 0.3 s of loop at the start point
        assert study.state == "ready"  # nothing is recorded before the fresh engage
        hand.fresh_engage()
        wait(lambda: study.state == "running")
        ch.put_command({"cmd": "fixture", "name": "curve"})  # would change the condition
        wait(lambda: st.refused_total >= 1)
        assert "a trial is running" in st.refused[-1][1]
        ch.put_command({"cmd": "trial_abort"})  # discarded: not counted, the same comes next
        wait(lambda: study.state == "waiting")
        assert study.status()["name"] == first and not list((tmp_path / "live/trials").iterdir())
        n0 = st.refused_total
        ch.put_command({"cmd": "trial_start"})  # engaged for a sixth of it: not counted
        wait(lambda: study.state == "ready")
        hand.fresh_engage()
        wait(lambda: study.state == "running")
        hand.engage = False
        wait(lambda: st.refused_total >= n0 + 1)
        assert "engaged for" in st.refused[-1][1] and "not counted" in st.refused[-1][1]
        assert study.state == "waiting" and study.status()["name"] == first
        assert "not counted" in study.status()["note"]  # the Study folder says why
        hand.fresh_engage()  # the tool driven 10 mm away from the start
        wait(lambda: st.engaged)
        hand.speed = 0.02  # m/s
        wait(lambda: np.linalg.norm(st.plant.tip() - start) > 0.008)
        hand.speed = 0.0
        hand.engage = False
        n0 = st.refused_total
        ch.put_command({"cmd": "motors_off"})
        ch.put_command({"cmd": "trial_start"})
        wait(lambda: st.refused_total >= n0 + 1)
        assert "must have its motors on" in st.refused[-1][1]
        ch.put_command({"cmd": "motors_on"})
        wait(lambda: st.ctrl.modes.motors.all() and st.ctrl.modes.ready.all())
        ch.put_command({"cmd": "task_space"})
        wait(lambda: st.ctrl.modes.mode.value == "task")
        ch.put_command({"cmd": "trial_start"})  # an emergency stop ends a trial uncounted
        wait(lambda: study.state == "ready")
        assert np.linalg.norm(st.plant.tip() - start) < 0.002  # brought back to the start
        hand.fresh_engage()
        wait(lambda: study.state == "running")
        ch.put_command({"cmd": "estop"})
        wait(lambda: study.state == "waiting")
        assert "aborted by a fault" in st.refused[-1][1] and study.status()["name"] == first
        ch.put_command({"cmd": "ack"})
        wait(lambda: st.ctrl.modes.fault is None)
        ch.put_command({"cmd": "motors_on"})
        wait(lambda: st.ctrl.modes.motors.all() and st.ctrl.modes.ready.all())
        ch.put_command({"cmd": "task_space"})
        wait(lambda: st.ctrl.modes.mode.value == "task")
        rating = dict.fromkeys(TLX_SCALES, 50)
        for k in range(12):
            name = study.status()["name"]
            cond = study.status()["condition"]
            ch.put_command({"cmd": "trial_start"})
            wait(lambda: study.state == "ready")
            want = study.current.task if cond == "vf" else None
            assert st.ctrl.modes.fixture == want  # the condition's fixture, switched for it
            hand.fresh_engage()
            wait(lambda k=k: len(study.results) == k + 1)
            table, meta = read_recording(tmp_path / "live" / "trials" / f"{name}.parquet")
            assert meta["live"] is True and meta["condition"] == cond
            assert all(table.column("engaged").to_pylist())  # engaged throughout, as recorded
            assert meta["metrics"]["lap_time_s"] is None or meta["metrics"]["lap_time_s"] > 0
            if k % 2 == 0:  # the block goes on: no questionnaire yet
                wait(lambda: study.state == "waiting")
                continue
            wait(lambda: study.state == "questionnaire")  # a block done: its NASA-TLX
            y = st.status()["study"]
            assert y["tlx"]["scales"] == list(TLX_SCALES) and "NASA-TLX" in y["prompt"]
            n0 = st.refused_total
            ch.put_command({"cmd": "trial_start"})  # the questionnaire comes first
            block = y["tlx"]["block"]
            ch.put_command({"cmd": "tlx", "scores": {**rating, "effort": 47}, "block": block})
            wait(lambda n0=n0: st.refused_total >= n0 + 2)
            assert "answer the NASA-TLX" in st.refused[-2][1] and "effort" in st.refused[-1][1]
            n0 = st.refused_total
            ch.put_command({"cmd": "tlx", "scores": rating, "block": "u09-curve-vf"})
            wait(lambda n0=n0: st.refused_total >= n0 + 1)  # meant for another block
            assert "the page now asks" in st.refused[-1][1] and study.state == "questionnaire"
            ch.put_command(
                {"cmd": "tlx", "scores": {**rating, "effort": 10 * (k // 2)}, "block": block}
            )
            wait(lambda: study.state in ("waiting", "done"))
        wait(lambda: study.state == "done")
        res = json.loads((tmp_path / "live" / "results.json").read_text())
        assert (tmp_path / "live" / "report.html").exists()
        assert [b["effort"] for b in res["tlx"]["blocks"]] == [0, 10, 20, 30, 40, 50]
        assert {t["task"] for t in res["tlx"]["tests"]} == set(TASKS)
        assert all(t["participants"] == 1 for t in res["tlx"]["tests"])
        report = (tmp_path / "live" / "report.html").read_text()
        assert "Workload (NASA-TLX)" in report and "Task completion time" in report
        assert res["live"] is True and "with participants" in report
        assert "in silico" not in report and "Calibration" not in report
        ch.put_command({"cmd": "trial_start"})
        wait(lambda: "every trial of the study is done" in st.refused[-1][1])
    finally:
        hand.close()
        st.stop()
        th.join(timeout=10)
        st.close()
        ch.close(unlink=True)
    again = LiveStudy(LiveStation("plane", vf=False), cfg, tmp_path / "live")
    assert again.state == "done" and len(again.results) == 12  # resumed from the files
    kept = json.loads((tmp_path / "live" / "tlx.json").read_text())
    kept["u01-plane-no_vf"].pop("effort")  # a damaged answer: asked again on resume
    (tmp_path / "live" / "tlx.json").write_text(json.dumps(kept))
    again = LiveStudy(LiveStation("plane", vf=False), cfg, tmp_path / "live")
    assert again.state == "questionnaire" and again.status()["tlx"]["block"] == "u01-plane-no_vf"
    assert len(again.tlx) == 5
    first = next(tmp_path.glob("live/trials/u01-plane-no_vf-t01*.parquet"))
    first.unlink()  # a block's trial to run again: its old answer is not trusted
    again = LiveStudy(LiveStation("plane", vf=False), cfg, tmp_path / "live")
    assert again.state == "waiting" and "u01-plane-no_vf" not in again.tlx
    (tmp_path / "live" / "tlx.json").write_text("[" * 100_000 + "]" * 100_000)  # too deep
    assert LiveStudy(LiveStation("plane", vf=False), cfg, tmp_path / "live").tlx == {}
    with pytest.raises(ValueError, match="interleaves the conditions"):
        LiveStudy(
            LiveStation("plane", vf=False),
            cfg.model_copy(update={"order": "random"}),
            tmp_path / "r",
        )


def test_the_real_ndi_interface_and_the_simulated_vicra_answer_alike(tmp_path):
    from vfkit.study.live import TrackerThread
    from vfkit.study.tracker import ndi_tracker

    rom = tmp_path / "tool.rom"
    rom.write_bytes(b"")
    real = ndi_tracker(str(rom), tracker_type="dummy")  # scikit-surgerynditracker, no device
    sim = SimulatedVicra(lambda: np.eye(4), lambda: 0.0)
    a, b = real.get_frame(), sim.get_frame()
    assert len(a) == len(b) == 5 and all(len(x) == 1 for x in (*a, *b))
    assert np.asarray(a[3][0]).shape == np.asarray(b[3][0]).shape == (4, 4)
    th = TrackerThread(real)  # polled by its own thread, as in a live study
    time.sleep(0.2)
    assert th.error is None and np.isnan(th.latest()).all()  # the dummy never sees a tool
    th.close()


def test_the_seeds_metrics_weight_the_plane_and_count_only_outside_the_contour():
    plane = SCENE.planes["table"]
    c = plane.origin  # the circle's centre (r = 5 cm) on the plane
    n = plane.normal
    out2 = c + np.array([0.052, 0.0, 0.0]) + 0.001 * n  # 2 mm outside, 1 mm above
    in2 = c + np.array([0.048, 0.0, 0.0]) + 0.001 * n  # 2 mm inside, 1 mm above
    m = metrics("within", np.array([out2, in2]), SCENE)
    assert m["mean_dev_plane_mm"] == pytest.approx(1.0, abs=1e-6)
    assert m["mean_dev_curve_mm"] == pytest.approx(1.0, abs=1e-3)  # (2 + 0) / 2: outside only
    assert m["weighted_dev_mm"] == pytest.approx(1.0 + 0.75 * 1.0, abs=1e-3)
    assert m["table_mm"] == m["weighted_dev_mm"]
    m = metrics("curve", np.array([out2, in2]), SCENE)
    assert m["mean_dev_curve_mm"] == pytest.approx(2.0, abs=1e-3)  # in the plane: not √5
    assert m["weighted_dev_mm"] == pytest.approx(2.0 + 0.75, abs=1e-3)
    assert metrics("plane", np.array([out2]), SCENE)["table_mm"] == pytest.approx(1.0)


def test_the_two_conditions_of_a_trial_share_their_draws():
    cfg = StudyConfig(users=1, trials=2, seconds=1.0, seed=5)
    by = {(s.task, s.trial, s.condition): s.seed for s in plan(cfg)}
    for task in ("plane", "curve", "within"):
        assert by[task, 1, "no_vf"] == by[task, 1, "vf"] != by[task, 2, "vf"]


def test_damaged_or_foreign_trial_files_are_rerun_never_trusted(tmp_path):
    cfg, ref_dir = _small(tmp_path, "ref")
    ref = run_study(cfg, ref_dir, workers=1)
    other = run_study(cfg.model_copy(update={"seed": 9}), tmp_path / "other", workers=1)
    assert other != ref
    d = tmp_path / "mixed"
    d.mkdir()
    import shutil

    shutil.copytree(ref_dir / "trials", d / "trials")
    names = sorted(p.name for p in (d / "trials").glob("*.parquet"))
    theirs = sorted((tmp_path / "other" / "trials").glob("*.parquet"))
    (d / "trials" / names[0]).write_bytes(b"not a parquet file")  # damaged
    shutil.copy(theirs[1], d / "trials" / names[1])  # foreign: another study's, renamed
    (d / "trials" / names[2]).unlink()  # missing
    assert run_study(cfg, d, workers=1) == ref  # the three are rerun, the rest kept


def test_a_sweep_names_its_files_apart_and_refuses_a_repeated_value(tmp_path):
    from vfkit.study.sweep import SweepConfig, plan_sweep

    cfg = SweepConfig(task="plane", gain="k_tau", values=[0.1, 0.1000001], users=1, trials=1)
    names = [s.name for s in plan_sweep(cfg)]
    assert all(n.startswith("sweep-") for n in names) and len(set(names)) == len(names)
    with pytest.raises(ValueError, match="a value twice"):
        plan_sweep(cfg.model_copy(update={"values": [0.1, 0.1]}))


def test_a_tracker_that_fails_or_stalls_gives_no_positions():
    from vfkit.study.live import TrackerThread

    class Flaky:
        """A tracker that sees the tool at (500, 0, 0) mm for 5 frames, then fails."""

        def __init__(self):
            self.n = 0

        def get_frame(self):
            self.n += 1
            if self.n > 5:
                raise OSError("serial port gone")
            M = np.eye(4)
            M[:3, 3] = [500.0, 0.0, 0.0]
            return [1], [0.0], [self.n], [M], [0.1]

    Tr = np.eye(4)
    th = TrackerThread(Flaky(), Tr, tip_mm=np.array([0.0, 0.0, 100.0]), rate=200.0)
    t0 = time.monotonic()
    while th.error is None and time.monotonic() - t0 < 5:
        time.sleep(0.01)
    assert isinstance(th.error, OSError) and np.isnan(th.latest()).all()
    th.close()
    # the tip offset in the marker's frame is applied before the registration
    M = np.eye(4)
    M[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]
    M[:3, 3] = [500.0, 0.0, 0.0]
    assert np.allclose(tool_position(M, None, np.array([0.0, 0.0, 100.0])), [0.6, 0.0, 0.0])


def test_the_seed_tasks_apply_appendix_b_and_the_equations_are_a_variant():
    from vfkit.scene import load_scene, packaged_scene

    appb, eq = packaged_scene(), load_scene("seed_tasks_equations")
    for name in ("plane", "curve", "within"):
        a, e = appb.fixtures[name], eq.fixtures[name]
        assert a.gains()["activation_distance"] == 0.01  # epsilon_plane
        assert e.gains()["activation_distance"] == math.inf
        assert a.gains()["eps_plane"] == e.gains()["eps_plane"] == 0.001
        assert e.k_tau_schedule is None and e.pull_away_ratio is None
    for name in ("plane", "within"):  # k_tau_computed multiplies null_P_pi in modes 1 and 3
        assert appb.fixtures[name].k_tau_schedule == (500.0, -0.002)
        assert appb.fixtures[name].pull_away_ratio == 2.0
    curve = appb.fixtures["curve"]  # mode 2: plain k_tau on all but the tangent
    assert curve.k_tau_schedule is None and curve.pull_away_ratio is None
    assert curve.gains()["k_tau"] == curve.gains()["plane_k_tau"] == 0.1
    assert eq.fixtures["curve"].gains()["plane_k_tau"] == 0.0
    with pytest.raises(ValueError, match=r"a packaged scene is one of: (\w+, )*seed_tasks, "):
        load_scene("seed_task")


def test_the_holdout_fits_on_three_seed_trials_and_predicts_the_other_two():
    from vfkit.study.calibrate import holdout, seed_targets
    from vfkit.study.stats import seed_table_data

    with pytest.raises(ValueError, match="disjoint"):
        holdout(fit=(1, 2, 3), test=(3, 4))
    res = holdout(rounds=1, trials=2, predict_trials=2, seconds=0.5, workers=2)
    assert res["fit_trials"] == [1, 2, 3] and res["test_trials"] == [4, 5]
    assert res["calibration"]["on"].endswith("trials 1, 2, 3")
    fit, data = seed_targets((1, 2, 3)), seed_table_data()
    assert len(res["rows"]) == 18
    for r in res["rows"]:
        x = np.asarray(data[(r["task"], r["user"])]["without"])
        assert r["fit_mm"] == pytest.approx(fit[r["user"]][r["task"]])
        assert r["fit_mm"] == pytest.approx(x[:3].mean())
        assert r["held_out_mm"] == pytest.approx(x[3:].mean())
        assert r["error_mm"] == pytest.approx(r["predicted_mm"] - r["held_out_mm"])
        assert r["within_2se"] == (abs(r["error_mm"]) <= 2 * r["held_out_se_mm"])
        assert r["predicted_mm"] > 0 and r["simulated_sd_mm"] >= 0


def test_the_sensitivity_spans_each_unprinted_parameter_and_resumes(tmp_path):
    from vfkit.study.sensitivity import PARAMETERS, SensitivityConfig, run_sensitivity

    cfg = SensitivityConfig(users=1, trials=1, seconds=0.3)
    res = run_sensitivity(cfg, tmp_path, workers=1)
    assert (
        set(res["parameters"])
        == set(PARAMETERS)
        == {
            "deadband_mm",
            "within_k_tau",
            "registration",
            "kinematic_error_mm",
            "marker_lever",
            "tracker_systematic",
            "tilt_deg",
            "within_overshoot",
            "k_stiffness",
        }
    )
    for name, p in res["parameters"].items():
        assert [pt["value"] for pt in p["points"]] == list(PARAMETERS[name]["values"])
        assert len(p["points"]) <= 5 and p["default"] in PARAMETERS[name]["values"]
        for pt in p["points"]:
            assert set(pt) == {"value", *p["tasks"]} and all(pt[t] > 0 for t in p["tasks"])
    for task, b in res["band"].items():
        vals = [pt[task] for p in res["parameters"].values() for pt in p["points"] if task in pt]
        assert b["low_mm"] == min(vals) and b["high_mm"] == max(vals)
        assert b["seed_with_mm"] > 0
    files = sorted((tmp_path / "trials").glob("*.parquet"))
    # each parameter's study value is one trial per task, run once for every parameter
    assert len(files) == 3 + 4 * 3 * 7 + 4 * 1 + 4 * 1
    assert any("force_stiffness=0.0" in f.name for f in files)
    assert sum(f.name.startswith("sens-") for f in files) == 3
    assert all("-ch" in f.name for f in files)  # every trial through a sensing chain
    chains = {f.name.split("-ch")[1] for f in files}
    assert len(chains) == 1 + 4 * 4  # the study's, and 4 other values of four parts
    stamps = {f: f.stat().st_mtime_ns for f in files}
    assert run_sensitivity(cfg, tmp_path, workers=1) == res  # resumed: nothing rerun
    assert {f: f.stat().st_mtime_ns for f in files} == stamps
    assert (tmp_path / "sensitivity.png").stat().st_size > 10_000
    with pytest.raises(ValueError, match="other settings"):
        run_sensitivity(cfg.model_copy(update={"seed": 1}), tmp_path, workers=1)


def test_counterbalanced_orders_balance_the_tasks_and_the_first_condition():
    from collections import Counter

    cfg = StudyConfig(users=12, trials=2, seconds=1.0, order="counterbalanced")
    specs = plan(cfg)
    firsts, pairs, cond_first = Counter(), Counter(), Counter()
    for user in range(1, 13):
        mine = [s for s in specs if s.user == user]
        tasks = list(dict.fromkeys(s.task for s in mine))
        assert sorted(tasks) == sorted(TASKS)
        firsts[tasks[0]] += 1
        pairs.update(zip(tasks, tasks[1:], strict=False))
        for task in TASKS:  # within a task the conditions come as two blocks
            conds = [s.condition for s in mine if s.task == task]
            assert conds in (["no_vf"] * 2 + ["vf"] * 2, ["vf"] * 2 + ["no_vf"] * 2)
        cond_first[(tasks[0], mine[0].condition)] += 1
    six = plan(cfg.model_copy(update={"users": 6}))
    by_place = Counter()  # within every six: each task, in each place, meets each first
    for user in range(1, 7):
        mine = [s for s in six if s.user == user]
        for place, task in enumerate(dict.fromkeys(s.task for s in mine)):
            first = next(s.condition for s in mine if s.task == task)
            by_place[(task, place, first)] += 1
    assert len(by_place) == 3 * 3 * 2 and set(by_place.values()) == {1}
    assert set(firsts.values()) == {4}  # each task first for a third of the participants
    assert len(pairs) == 6 and set(pairs.values()) == {4}  # each task after each other alike
    assert set(cond_first.values()) == {2}  # each first task with each condition first alike
    assert {s.seed for s in specs} == {
        s.seed for s in plan(cfg.model_copy(update={"order": "seed"}))
    }


def test_participant_ids_are_recorded_with_their_trials_and_tests(tmp_path):
    cfg = StudyConfig(users=2, trials=2, seconds=0.5, participants=["P07", "P12"])
    res = run_study(cfg, tmp_path, workers=1)
    assert {(t["user"], t["participant"]) for t in res["trials"]} == {(1, "P07"), (2, "P12")}
    assert {(t["user"], t["participant"]) for t in res["tests"]} == {(1, "P07"), (2, "P12")}
    with pytest.raises(ValueError, match="2 different IDs"):
        StudyConfig(users=2, participants=["P07"])
    with pytest.raises(ValueError, match="with a repeat"):
        StudyConfig(users=2, participants=["P07", "P07"])
    with pytest.raises(ValueError):
        StudyConfig(users=1, participants=["not an id"])


def test_a_lab_registration_is_drawn_per_session_and_moves_only_the_tracked_points(tmp_path):
    from vfkit.study.registration import paired_point_fit, register

    rng = np.random.default_rng(3)
    A = rng.normal(size=(8, 3))
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(
        paired_point_fit(A, A @ R.T + [1.0, 2.0, 3.0])[:3], np.c_[R, [1, 2, 3]], atol=1e-12
    )
    centre = np.array([0.52, -0.15, 0.40])
    assert register(rng, centre, scale=0.0).tre_mm == 0.0
    tre = [register(rng, centre).tre_mm for _ in range(200)]
    assert 0.02 < np.median(tre) < 0.25  # 8 fiducials about the task, by the specs
    cfg = StudyConfig(users=2, trials=2, seconds=0.5, kinematic_error_mm=0.0, marker_mm=(0, 0, 0))
    res = run_study(cfg, tmp_path / "lab", workers=1)
    ideal = run_study(cfg.model_copy(update={"registration": "ideal"}), tmp_path / "id", workers=1)
    assert [r["user"] for r in res["registration"]] == [1, 2] and "registration" not in ideal
    regs = {s.user: s.registration for s in plan(cfg)}
    assert regs[1] != regs[2] and all(len(r) == 16 for r in regs.values())
    for a, b in zip(res["trials"], ideal["trials"], strict=True):
        assert a["true_table_mm"] == b["true_table_mm"]  # the arm did the same
        assert a["table_mm"] != b["table_mm"]  # the tracker saw it through another frame


def test_the_seeds_trials_are_numbered_one_to_five():
    from vfkit.study.calibrate import seed_targets

    assert seed_targets((4, 5))[3]["curve"] == pytest.approx(40.72, abs=0.01)
    for bad in ((0, 1), (6,), ()):
        with pytest.raises(ValueError, match="numbered 1-5"):
            seed_targets(bad)


def test_a_live_study_refuses_the_simulated_registration(capsys, tmp_path):
    from vfkit.cli import main

    out = tmp_path / "never-made"
    for opt in (["--registration-model", "lab"], ["--kinematic-error-mm", "1"], ["--ideal-chain"]):
        assert main(["study", "--live", *opt, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert opt[0] in err and "a live study uses the lab's own" in err
    assert not out.exists()  # refused before anything was written
    assert main(["study", "--ideal-chain", "--marker-mm", "0,0,0", "--out", str(out)]) == 2
    assert "--ideal-chain leaves no chain to set" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["study", "--marker-mm", "40,0", "--out", str(out)])
    assert "need X,Y,Z: three numbers in mm" in capsys.readouterr().err
    assert not out.exists()


def test_the_tracing_operator_keeps_moving_at_its_speed_and_follows_the_power_law():
    from vfkit.study.operator import power_law, submovements

    plane, curve = SCENE.planes["table"], SCENE.curves["circle"]
    for task in ("plane", "curve", "within"):
        op = OperatorModel(task, plane, curve, OperatorParams(), 30.0, seed=2)
        v = np.linalg.norm(np.diff(op.ref, axis=0), axis=1) / 1e-3
        assert v.mean() == pytest.approx(0.02, rel=0.05)  # the mean speed as set
        if task != "within":  # continuous: the hand never stops (the within reach turns)
            assert v.min() > 0.1 * 0.02
    seg = OperatorModel("curve", plane, curve, OperatorParams(motion="segments"), 30.0, seed=2)
    assert (np.linalg.norm(np.diff(seg.ref, axis=0), axis=1) < 1e-9).any()  # it stops
    # the two-thirds power law on an ellipse: V ∝ κ^(-1/3)
    h = 2e-4
    a, b = 0.08, 0.03
    th = np.linspace(0.0, 2 * np.pi, 4000)
    e = np.c_[a * np.cos(th), b * np.sin(th), np.zeros_like(th)]
    sigma, law = power_law(e, h)
    k_end, k_side = a / b**2, b / a**2  # the ends of the long axis, the flat sides
    i_end, i_side = 2000, 1000  # θ = π and π/2, away from the ends of the samples
    assert law[i_side] / law[i_end] == pytest.approx((k_side / k_end) ** (-1 / 3), rel=0.05)
    assert float((1.0 / law[:-1]) @ np.diff(sigma)) == pytest.approx(sigma[-1], rel=1e-9)
    # submovements about 2 Hz: the pace's spectrum peaks there, it never stops
    p = 0.0
    for seed in range(5):
        m = submovements(np.arange(60_000) * 1e-3, 2.0, 0.2, np.random.default_rng(seed))
        assert m.mean() == pytest.approx(1.0) and m.min() > 0.1
        p = p + np.abs(np.fft.rfft(m - m.mean())) ** 2
    f = np.fft.rfftfreq(60_000, 1e-3)
    band = (f > 0.2) & (f < 10.0)
    assert 1.5 < f[band][np.argmax(p[band])] < 2.5


def _wait_until(pred, timeout: float, what: str) -> None:
    """Poll ``pred`` until it holds; fail naming ``what`` after ``timeout`` s."""
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout, f"waited {timeout:g} s for {what}"
        time.sleep(0.05)


def _children(pid: int) -> list[int]:
    """The pool workers among ``pid``'s children (multiprocessing's resource tracker aside)."""
    from pathlib import Path

    kids = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        text = (task / "children").read_text() if (task / "children").exists() else ""
        kids += [int(x) for x in text.split()]
    workers = []
    for k in kids:
        try:
            cmd = Path(f"/proc/{k}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmd:
            workers.append(k)
    return workers


def _alive(pid: int) -> bool:
    from pathlib import Path

    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has ended


def test_a_killed_study_leaves_no_worker_running(tmp_path):
    code = (
        "from vfkit.study.protocol import StudyConfig, run_study\n"
        f"run_study(StudyConfig(users=2, trials=2, seconds=20.0), {str(tmp_path)!r}, workers=2)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code])

    def running() -> bool:  # the pool's workers are running trials (20 s simulated each)
        assert proc.poll() is None, "the study ended before it could be killed"
        return bool(list((tmp_path / "trials").glob("*"))) and len(_children(proc.pid)) >= 2

    _wait_until(running, 120.0, "the study's workers to start trials")
    kids = _children(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # each worker sees its parent gone and ends
    _wait_until(lambda: not any(_alive(k) for k in kids), 30.0, "the orphaned workers to end")


def test_the_nasa_tlx_is_checked_and_tested_across_participants():
    from vfkit.station.questionnaire import TLX_SCALES, tlx_scores
    from vfkit.study.stats import tlx_tests

    ok = dict.fromkeys(TLX_SCALES, 55)
    assert tlx_scores(ok) == ok
    for bad, why in (
        ({**ok, "effort": 101}, "effort"),
        ({**ok, "effort": 12}, "effort"),
        ({**ok, "effort": True}, "effort"),
        ({**ok, "effort": float("nan")}, "effort"),
        ({k: v for k, v in ok.items() if k != "mental"}, "six ratings"),
        ([1, 2, 3], "six ratings"),
    ):
        with pytest.raises(ValueError, match=why):
            tlx_scores(bad)
    blocks = [
        {"user": u, "task": "curve", "condition": c, "raw_tlx": raw}
        for u, (a, b) in enumerate([(60, 40), (70, 45), (55, 50), (65, 35)], 1)
        for c, raw in (("no_vf", a), ("vf", b))
    ]
    curve = next(t for t in tlx_tests(blocks) if t["task"] == "curve")
    assert curve["participants"] == 4 and curve["mean_without"] == 62.5
    assert curve["mean_with"] == 42.5 and 0.0 < curve["p_paired"] < 0.05
    lo, hi = curve["reduction_ci"]
    assert lo < 20.0 < hi
    plane = next(t for t in tlx_tests(blocks) if t["task"] == "plane")
    assert plane["participants"] == 0 and math.isnan(plane["p_paired"])


def test_the_lap_time_is_the_time_one_lap_round_the_task_takes():
    from vfkit.study.trial import lap_time

    plane, curve = SCENE.planes["table"], SCENE.curves["circle"]
    centre = curve.point_at(np.linspace(0.0, curve.length, 64, endpoint=False)).mean(axis=0)
    n = np.asarray(plane.normal, dtype=float)
    a = np.cross(n, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    th = np.linspace(0.0, 3.0 * np.pi, 600)  # a lap and a half in 30 s
    pts = centre + 0.04 * (np.outer(np.cos(th), a) + np.outer(np.sin(th), b))
    assert lap_time(pts, SCENE, 30.0) == pytest.approx(20.0, rel=1e-3)
    assert lap_time(pts[::-1], SCENE, 30.0) == pytest.approx(20.0, rel=1e-3)  # either way
    assert lap_time(pts[:40], SCENE, 30.0) is None  # under an eighth of a lap
    with_gaps = pts.copy()
    with_gaps[::7] = np.nan  # frames the tracker missed
    assert lap_time(with_gaps, SCENE, 30.0) == pytest.approx(20.0, rel=0.02)
