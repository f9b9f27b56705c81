"""Telemanipulation across a delayed link (docs/teleop.md, "Across a network"): the delay
line, the hand on the master, the passivity layer, and the rig measured on the simulator's
true state and the hand model's own energy."""

from __future__ import annotations

import json
import subprocess
import sys
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vfkit.teleop.delay import DelayLine, load_trace
from vfkit.teleop.hand import HandDevice, HandParams
from vfkit.teleop.passivity import PassivityLayer


def _sent_ticks(line: DelayLine, n: int) -> np.ndarray:
    """Push ticks 0..n-1 (each sample its own index) and return which came out at each."""
    return np.array([line.step(np.array([float(k)]))[0] for k in range(n)])


def test_a_constant_delay_gives_each_sample_that_many_ticks_late():
    out = _sent_ticks(DelayLine(1, 1e-3, delay=0.05, initial=[-1.0]), 200)
    assert np.all(out[:50] == -1.0)  # nothing has arrived yet: the initial value
    assert np.array_equal(out[50:], np.arange(150.0))


def test_jitter_keeps_the_order_and_loss_stalls_everything_behind_it_without_dropping():
    jit = _sent_ticks(DelayLine(1, 1e-3, delay=0.05, jitter=0.03, seed=4), 2000)
    assert np.all(np.diff(jit) >= 0.0)  # in order, as TCP delivers
    age = np.arange(2000) - jit
    assert 20 <= age[100:].min() and age[100:].max() <= 80
    assert np.array_equal(jit, _sent_ticks(DelayLine(1, 1e-3, 0.05, 0.03, seed=4), 2000))
    lossy = DelayLine(1, 1e-3, delay=0.01, loss=0.01, seed=1)
    out = _sent_ticks(lossy, 5000)
    assert lossy.stalls > 20 and np.all(np.diff(out) >= 0.0)
    age = np.arange(5000) - out
    assert age.max() >= 200  # a resend 200 ms late holds up what follows (head of line)
    for _ in range(400):  # let the queue drain: every sample arrives, none is lost
        lossy.step(np.array([-5.0]))
    assert lossy.delivered == 5400 - sum(1 for a, *_ in lossy._queue)
    assert out[-1] < 5000 and set(np.unique(out)).issubset(set(np.arange(5000.0)))


def test_the_wall_clock_delay_lets_messages_through_in_order_after_their_delay():
    from vfkit.teleop.delay import WallDelay

    w = WallDelay(delay=0.05, jitter=0.03, seed=2)
    times = np.arange(0.0, 2.0, 0.004) + 100.0
    rel = np.array([w.release_at(t) for t in times])
    assert np.all(np.diff(rel) >= 0.0) and np.all(rel >= times + 0.02 - 1e-12)
    lossy = WallDelay(delay=0.01, loss=0.05, seed=3)
    rel = np.array([lossy.release_at(t) for t in times])
    assert lossy.stalls > 10 and (rel - times).max() >= 0.2  # a resend holds up the rest


def test_a_measured_trace_is_read_and_bad_settings_are_refused(tmp_path):
    f = tmp_path / "rtt.csv"
    f.write_text("time_s,delay_ms\n0,100\n1,300\n")
    tr = load_trace(str(f))
    assert tr[:, 1] == pytest.approx([0.1, 0.3])  # s
    one_way = tr * [1.0, 0.5]  # half the round trip
    assert DelayLine(1, 1e-3, trace=one_way).delay_at(0.5) == pytest.approx(0.1)
    f.write_text("0,100\n0,200\n")
    with pytest.raises(ValueError, match="times must increase"):
        load_trace(str(f))
    f.write_text("0,100\n1,abc\n")
    with pytest.raises(ValueError, match="line 2"):
        load_trace(str(f))
    with pytest.raises(ValueError, match="must be a CSV file"):
        load_trace(str(tmp_path))  # a folder, as a missing file: a usage error (exit 2)
    from vfkit.teleop.netproc import _ping

    pings: dict = {}
    for _ in range(20):
        _ping(pings, 1.0, threading.Lock())
    assert len(pings) == 8  # the last few, their nonces random: none to guess ahead
    assert len({n % 1000 for n in pings}) > 2
    bad = (({"delay": -1.0}, "delay"), ({"loss": 0.9}, "loss"), ({"jitter": np.nan}, "jitter"))
    for kw, what in bad:
        with pytest.raises(ValueError, match=what):
            DelayLine(1, 1e-3, **kw)


def test_the_hand_reaches_its_intent_and_counts_the_work_it_does():
    """No force: the handle settles where the hand means it to be, and the energy the hand
    put in is the handle's kinetic energy (back to zero at rest: the arm's damping is the
    hand's own). A constant force of 1 N against it: the handle stops 1/K_h short, the hand
    having done the force's work, 1 N × the distance."""
    h = HandDevice(HandParams(), np.zeros(3))
    x_i = np.array([0.01, 0.0, 0.0])
    for _ in range(4000):
        h.step(x_i, np.zeros(3), np.zeros(3), 1e-3)
    assert h.x == pytest.approx(x_i, abs=1e-6)
    assert h.energy == pytest.approx(0.0, abs=1e-6)
    f = np.array([-1.0, 0.0, 0.0])
    h2 = HandDevice(HandParams(), np.zeros(3))
    for _ in range(6000):
        h2.step(x_i, np.zeros(3), f, 1e-3)
    assert h2.x[0] == pytest.approx(0.01 - 1.0 / 135.0, abs=1e-6)
    assert h2.energy == pytest.approx(h2.x[0] * 1.0, rel=1e-3)
    assert np.linalg.norm(h2.saturate(np.array([30.0, 0.0, 0.0]))) == pytest.approx(8.0)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), delay=st.integers(0, 120))
def test_the_passivity_controller_never_puts_out_more_than_came_in(seed, delay):
    """Any forces and velocities on both ports, any delay (ticks): with the controller on,
    neither port's output ever exceeds the other side's input received, and neither the
    rendered force nor the commanded velocity ever grows in magnitude."""
    rng = np.random.default_rng(seed)
    dt = 1e-3
    pl = PassivityLayer(True)
    fwd, back = [0.0] * (delay + 1), [0.0] * (delay + 1)
    for k in range(600):
        f, v = rng.normal(size=3), rng.normal(scale=0.1, size=3)
        fo = pl.master_force(f, v, back[k % (delay + 1)], dt)
        assert np.linalg.norm(fo) <= np.linalg.norm(f) + 1e-12
        pl.observe_master(fo, v, back[k % (delay + 1)], dt)
        fwd[k % (delay + 1)] = pl.master.e_in  # arrives delay ticks later
        fs, vs = rng.normal(size=3), rng.normal(scale=0.1, size=3)
        e_m = fwd[(k + 1) % (delay + 1)] if delay else pl.master.e_in
        vo = pl.slave_velocity(vs, fs, e_m, dt)
        assert np.linalg.norm(vo) <= np.linalg.norm(vs) + 1e-12
        pl.observe_slave(vo, fs, e_m, dt)
        back[k % (delay + 1)] = pl.slave.e_in
    assert pl.observed_min_j >= -1e-12
    off = PassivityLayer(False)
    assert off.master_force(np.ones(3), np.ones(3), 0.0, dt) == pytest.approx(np.ones(3))


def test_pressing_into_the_plane_across_200_ms_stays_passive_only_with_the_layer():
    """The contact test at a 200 ms round trip: without the passivity layer the hand is given
    more energy than it put in and the tool rings; with it the hand's energy never goes below
    zero and the tool's peak to peak stays within twice its value at 0 ms."""
    from vfkit.experiments.teleop import run_link

    off = run_link("contact", 200.0, False)
    on = run_link("contact", 200.0, True)
    on0 = run_link("contact", 0.0, True)
    for r in (off, on, on0):
        assert r["fault"] is None
    assert off["energy_min_j"] < -1e-3
    assert on["energy_min_j"] >= -1e-3 and on0["energy_min_j"] >= -1e-3
    assert on["contact_osc_mm"] <= 2.0 * on0["contact_osc_mm"] < off["contact_osc_mm"]
    assert on["passivity_status"]["dissipated_j"] > 0.0
    assert on["passivity_status"]["observed_min_j"] >= -1e-9


def test_teleop_bench_writes_its_table_and_figure_and_the_plane_fixture_holds(tmp_path):
    out = tmp_path / "tb"
    r = subprocess.run(
        [sys.executable, "-m", "vfkit", "teleop-bench", "--delays", "0,200", "--passivity",
         "on", "--seconds", "3", "--out", str(out), "--json"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = {row["delay_ms"]: row for row in json.loads(r.stdout)}
    assert set(rows) == {0.0, 200.0} and all(x["passivity"] == "on" for x in rows.values())
    assert rows[200.0]["plane_dev_mm"] <= 1.5 * rows[0.0]["plane_dev_mm"]
    assert all(x["energy_min_j"] >= -1e-3 and not x["faults"] for x in rows.values())
    table = json.loads((out / "teleop_bench.json").read_text())
    assert [t["delay_ms"] for t in table] == [0.0, 200.0] and "runs" in table[0]
    assert (out / "teleop_bench.png").stat().st_size > 30_000
    bad = subprocess.run(
        [sys.executable, "-m", "vfkit", "teleop-bench", "--delays", "0,5000"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert bad.returncode == 2 and "[0, 2000] ms" in bad.stderr


def test_the_study_runs_across_a_delayed_link_with_its_statistics(tmp_path):
    """vfkit study --delay: each trial's operator drives a simulated hand on a master across
    the link (its file named by the delay, its metrics with the hand's energy), and the
    study's statistics come out as without it; a live study refuses it."""
    out = tmp_path / "s"
    args = ["--users", "2", "--trials", "2", "--seconds", "1.5", "--no-report", "--json"]
    r = subprocess.run(
        [sys.executable, "-m", "vfkit", "study", *args, "--delay", "100", "--out", str(out)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "study.json").read_text())["config"]["delay_ms"] == 100.0
    res = json.loads((out / "results.json").read_text())
    trials = res["trials"]
    assert len(trials) == 24 and all(t["name"].endswith("-d100ms") for t in trials)
    assert all(t["hand_energy_min_j"] >= -1e-3 and t["fault"] is None for t in trials)
    assert {t["task"] for t in res["tests"]} == {"plane", "curve", "within"}
    assert {g["task"] for g in res["group"]} == {"plane", "curve", "within"}
    live = subprocess.run(
        [sys.executable, "-m", "vfkit", "study", "--live", "--delay", "100", "--out", str(out)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert live.returncode == 2 and "--delay" in live.stderr
