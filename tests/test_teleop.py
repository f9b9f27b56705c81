"""The master link (seed II.4): motion relative to an anchor, scaling, rotation, clutch,
watchdog, screening and force output, on a fake clock."""

import math

import numpy as np
import pytest

from vfkit.teleop import R_OMEGA_TO_ROBOT, MasterConfig, MasterLink, MasterSample, RateMaster

R = np.array(R_OMEGA_TO_ROBOT)


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def pose(p=(0, 0, 0), yaw=0.0):
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = p
    return T


def drive(link, clock, samples, seconds, rate=1000.0):
    """Tick the link at `rate` for `seconds`, pushing samples [(t, MasterSample)] on time;
    returns the integrated twist (6,) and the commands (N, 6)."""
    dt = 1.0 / rate
    out = []
    k = 0
    for i in range(int(round(seconds * rate))):
        clock.t = i * dt
        while k < len(samples) and samples[k][0] <= clock.t + 1e-12:
            link.push(samples[k][1])
            k += 1
        out.append(link.twist())
    cmds = np.array(out)
    return cmds.sum(axis=0) * dt, cmds


def stream(path, rate, engage=lambda t: True, clutch=lambda t: False, until=None):
    """Samples of a handle path p(t) (3,) at `rate` Hz."""
    n = int(round((until or 1.0) * rate))
    return [
        (k / rate, MasterSample(k / rate, pose(path(k / rate)), engage(k / rate), clutch(k / rate)))
        for k in range(n + 1)
    ]


def test_slave_displacement_is_the_scaled_rotated_master_displacement_at_any_rate():
    for rate in (30.0, 100.0, 1000.0):
        clock = Clock()
        link = MasterLink(MasterConfig(scale=0.5), clock=clock)
        path = lambda t: [0.1 * min(t, 0.6) / 0.6, 0.05 * min(t, 0.6) / 0.6, 0.0]  # noqa: E731
        moved, cmds = drive(link, clock, stream(path, rate, until=1.5), 1.5)
        want = 0.5 * R @ np.array([0.1, 0.05, 0.0])
        assert np.allclose(moved[:3], want, atol=2e-4), (rate, moved[:3], want)
        assert np.abs(np.diff(cmds[:, :3], axis=0)).max() < 0.02  # smooth: ≤ 2 cm/s per tick
    assert link.dropped == {} and link.engaged


def test_rotation_maps_through_R_and_is_not_scaled():
    clock = Clock()
    link = MasterLink(MasterConfig(scale=0.2), clock=clock)
    samples = [
        (k / 100, MasterSample(k / 100, pose(yaw=0.3 * min(k, 50) / 50), True)) for k in range(151)
    ]
    moved, _ = drive(link, clock, samples, 1.5)
    assert np.allclose(moved[3:], R @ [0, 0, 0.3], atol=1e-3)
    assert np.allclose(moved[:3], 0.0, atol=1e-9)


def test_clutch_re_anchors_without_moving_the_slave():
    clock = Clock()
    link = MasterLink(clock=clock)
    path = lambda t: [0.2 * t, 0.0, 0.0]  # noqa: E731
    clutched = lambda t: 0.3 <= t < 0.6  # noqa: E731
    moved, _ = drive(link, clock, stream(path, 200.0, clutch=clutched, until=0.9), 1.2)
    # 0.3 s + 0.3 s of motion count, the clutched 0.3 s do not (one sample at each edge)
    assert moved[0] == pytest.approx((R @ [0.2 * 0.6, 0, 0])[0], abs=3e-3)


def test_engaging_far_from_the_last_pose_does_not_jump():
    clock = Clock()
    link = MasterLink(clock=clock)
    samples = [(0.0, MasterSample(0.0, pose([0, 0, 0]), False))]
    samples += [(t, MasterSample(t, pose([0.3, 0, 0]), t >= 0.5)) for t in np.arange(1, 100) / 100]
    moved, cmds = drive(link, clock, samples, 1.2)
    assert np.abs(cmds).max() < 1e-6 and np.allclose(moved, 0.0)


def test_watchdog_trips_holds_and_needs_a_re_engage():
    clock = Clock()
    link = MasterLink(MasterConfig(timeout=0.05), clock=clock)
    path = lambda t: [0.1 * t, 0.0, 0.0]  # noqa: E731
    # streams to 0.5 s, silent to 0.8 s, streams again (engage held) to 1.2 s, then the operator
    # releases and re-engages at 1.3 s
    s1 = stream(path, 200.0, until=0.5)
    s2 = [x for x in stream(path, 200.0, until=1.2) if x[0] >= 0.8]
    s3 = [x for x in stream(path, 200.0, engage=lambda t: not 1.2 < t < 1.3, until=1.6)]
    s3 = [x for x in s3 if x[0] > 1.2]

    moved_before, cmds = drive(link, clock, s1 + s2 + s3, 1.6)
    ticks = np.arange(len(cmds)) / 1000
    silent = (ticks > 0.5 + 0.05 + 0.002) & (ticks < 1.3)
    assert np.abs(cmds[silent]).max() == 0.0  # held from the trip until the re-engage
    after = ticks > 1.32
    assert np.abs(cmds[after, 0]).max() > 0.05  # moving again after the re-engage
    assert link.dropped["watchdog timeout"] == 1 and link.watchdog == "ok"


def test_a_short_silence_holds_at_once_and_resumes_without_a_trip_a_long_one_trips():
    clock = Clock()
    link = MasterLink(MasterConfig(timeout=1.0, hold_after=0.25), clock=clock)
    path = lambda t: [0.05 * t, 0.0, 0.0]  # noqa: E731  (30 mm over the silence: one step)
    # a 30 Hz sender: streams to 0.5 s, silent for 0.6 s (a late page), streams to 2.0 s,
    # then silent for good
    s = [x for x in stream(path, 30.0, until=2.0) if not 0.5 < x[0] < 1.1]
    moved, cmds = drive(link, clock, s, 3.5)
    ticks = np.arange(len(cmds)) / 1000
    last = max(x[0] for x in s if x[0] <= 0.5)
    held = (ticks > last + 0.25 + 0.0015) & (ticks < 1.09)
    assert np.abs(cmds[held]).max() == 0.0  # still from hold_after on, at once
    assert np.abs(cmds[(ticks > 1.2) & (ticks < 2.0), 0]).min() > 0.0  # resumed, no re-engage
    assert link.holds == 2 and link.dropped.get("watchdog timeout") == 1  # the second trips
    assert link.watchdog == "tripped" and not link.holding
    # the 30 Hz steps were each spread before the hold: every one of them is there
    assert moved[0] == pytest.approx((R @ [0.05 * 2.0, 0, 0])[0], abs=1e-3)


def test_the_smoothed_command_ends_exactly_at_zero_once_the_handle_stops():
    """The low-pass's tail is cut once it is below TAIL_END: a still handle (its pose
    re-sent) commands exactly zero, so no gain downstream turns the tail into motion."""
    from vfkit.teleop.master import TAIL_END

    clock = Clock()
    link = MasterLink(MasterConfig(timeout=1.0, smoothing=0.02), clock=clock)
    path = lambda t: [min(t, 0.3) * 0.05, 0.0, 0.0]  # noqa: E731  (moves, then still)
    _, cmds = drive(link, clock, stream(path, 100.0, until=1.5), 1.5)
    ticks = np.arange(len(cmds)) / 1000
    assert np.abs(cmds[(ticks > 0.1) & (ticks < 0.3), 0]).min() > 0.0  # it moved
    tail = np.abs(cmds[ticks > 0.3]).max(axis=1)
    assert np.any((tail > 0.0) & (tail < 1e-3))  # the tail decays ...
    stop = np.argmax(tail == 0.0)
    assert tail[stop] == 0.0 and not tail[stop:].any()  # ... then is exactly zero, for good
    assert tail[stop - 1] < 10 * TAIL_END


def test_what_a_hold_cut_short_is_dropped_not_moved_after_the_silence():
    clock = Clock()
    cfg = MasterConfig(timeout=1.0, hold_after=0.25, command_speed=0.2, max_step=0.1)
    link = MasterLink(cfg, clock=clock)
    # an 80 mm step (spread over 0.4 s at 0.2 m/s), then 0.5 s of silence, then the same
    # pose again: the handle did not move after the step
    s = [
        (0.0, MasterSample(0.0, pose(), True)),
        (0.03, MasterSample(0.03, pose([0.08, 0, 0]), True)),
    ]
    s += [(0.55, MasterSample(0.55, pose([0.08, 0, 0]), True))]
    _, cmds = drive(link, clock, s, 1.2)
    ticks = np.arange(len(cmds)) / 1000
    assert np.abs(cmds[ticks > 0.03 + 0.25 + 0.0015]).max() == 0.0  # held, and not after
    assert link.holds == 2 and link.holding  # silent again after the last sample


def test_hold_after_must_come_before_the_watchdog():
    with pytest.raises(ValueError, match="below timeout"):
        MasterConfig(timeout=0.25, hold_after=0.25)


def test_bad_samples_are_dropped_counted_and_never_move_the_slave():
    clock = Clock()
    link = MasterLink(clock=clock)
    good = [(k / 100, MasterSample(k / 100, pose(), True)) for k in range(61)]
    bad_pose = pose([0.01, 0, 0])
    skew = pose()
    skew[:3, :3] *= 1.5
    far = pose([5.0, 0, 0])
    nan = pose()
    nan[0, 3] = np.nan
    bad = [
        (0.1, MasterSample(0.105, nan, True)),
        (0.2, MasterSample(0.205, skew, True)),
        (0.3, MasterSample(0.305, far, True)),
        (0.35, MasterSample(0.3, bad_pose, True)),  # timestamp goes back
        (0.4, MasterSample(0.405, pose([0.5, 0, 0]), True)),  # 0.5 m in 5 ms
        (0.45, MasterSample(0.455, pose(), "yes")),
        (0.46, MasterSample(0.46, np.eye(3), True)),
    ]
    samples = sorted(good + bad, key=lambda x: x[0])
    moved, cmds = drive(link, clock, samples, 0.6)
    assert np.abs(cmds).max() == 0.0
    assert link.dropped == {
        "non-finite pose or time": 1,
        "pose not rigid": 1,
        "pose out of range": 1,
        "timestamp not increasing": 1,
        "pose jump too fast": 1,
        "buttons not booleans": 1,
        "pose not 4x4": 1,
    }


def test_force_is_saturated_and_only_sent_while_engaged():
    clock = Clock()
    link = MasterLink(MasterConfig(force_max=4.0), clock=clock)
    assert np.all(link.force([10.0, 0, 0]) == 0)  # nothing received: not engaged
    link.push(MasterSample(0.0, pose(), True))
    link.twist()
    assert np.allclose(link.force([1.0, 2.0, 2.0]), [1.0, 2.0, 2.0])
    assert np.allclose(link.force([30.0, 0.0, 40.0]), [2.4, 0.0, 3.2])  # |f| = 4 N
    assert np.all(link.force([np.nan, 0, 0]) == 0)
    clock.t = 1.0
    link.twist()  # silent for 1 s: tripped
    assert link.watchdog == "tripped" and np.all(link.force([1.0, 0, 0]) == 0)


def test_a_rate_device_shares_the_pose_path():
    clock = Clock()
    link = MasterLink(MasterConfig(scale=1.0), clock=clock)
    rate = RateMaster(link)
    moved = np.zeros(6)
    for i in range(1200):
        clock.t = i / 1000
        if i % 10 == 0 and i <= 1000:  # a device read at 100 Hz for 1 s
            rate.update(clock.t, [0.02, 0, 0, 0, 0, 0.1], engage=True)
        moved += link.twist() / 1000
    assert np.allclose(moved[:3], R @ [0.02, 0, 0], atol=5e-4)
    assert np.allclose(moved[3:], R @ [0, 0, 0.1], atol=5e-3)


def test_master_config_is_validated():
    with pytest.raises(ValueError, match="rotation"):
        MasterConfig(R_master_to_robot=((2, 0, 0), (0, 1, 0), (0, 0, 1)))
    with pytest.raises(ValueError, match="scale"):
        MasterConfig(scale=0)


def test_release_re_anchors_and_waits_for_a_fresh_engage():
    """A change of master: the new device's first pose anchors, nothing moves until its
    engage goes off and on again, and the far-away new pose never becomes a jump."""
    clock = Clock()
    link = MasterLink(MasterConfig(timeout=0.5), clock=clock)
    old = stream(lambda t: [0.1 * t, 0.0, 0.0], 200.0, until=0.3)
    drive(link, clock, old, 0.3)
    link.release()
    assert not link.engaged and link.watchdog == "ok"
    # the new master, 0.4 m away and already engaged, streams on from 0.3 s; its engage
    # is off between 0.6 and 0.7 s, on again afterwards
    new = stream(
        lambda t: [0.4 + 0.1 * t, 0.0, 0.0], 200.0, engage=lambda t: not 0.6 < t < 0.7, until=1.0
    )
    new = [x for x in new if x[0] > 0.3]
    _, cmds = drive(link, clock, new, 1.0)
    ticks = np.arange(len(cmds)) / 1000
    assert np.abs(cmds[(ticks > 0.3) & (ticks < 0.7)]).max() == 0.0  # held
    assert np.abs(cmds[ticks > 0.72, 0]).max() > 0.05  # moving after the fresh engage
    assert np.abs(cmds[:, 0]).max() < 0.2  # its velocity, never the 0.4 m offset
    assert "pose jump too fast" not in link.dropped


# ------------------------------------------------- screening that no message can poison


def feed(link, clock, items, until, rate=1000.0):
    """Tick at `rate` until `until` s; items [(arrival, MasterSample)] are pushed with their
    arrival time on the station's clock. Returns the commands (N, 6)."""
    out, k = [], 0
    for i in range(int(round(until * rate))):
        clock.t = i / rate
        while k < len(items) and items[k][0] <= clock.t + 1e-12:
            link.push(items[k][1], items[k][0])
            k += 1
        out.append(link.twist())
    return np.array(out)


def test_one_absurd_timestamp_is_dropped_and_never_becomes_the_baseline():
    clock = Clock()
    link = MasterLink(MasterConfig(timeout=0.5), clock=clock)
    offset = 1000.0  # the sender's clock is 1000 s ahead of the station's
    items = [
        (k / 100, MasterSample(offset + k / 100, pose([0.001 * k, 0, 0]), True)) for k in range(100)
    ]
    items.insert(30, (0.295, MasterSample(float(0xFFFFFFFF), pose([0.03, 0, 0]), True)))
    cmds = feed(link, clock, items, 1.0)
    assert link.dropped.get("timestamp skew") == 1
    assert "timestamp not increasing" not in link.dropped  # not locked out
    ticks = np.arange(len(cmds)) / 1000
    assert np.abs(cmds[ticks > 0.5, 0]).max() > 0.05  # still moving after it
    assert link.engaged and link.watchdog == "ok"


def test_the_watchdog_bound_grows_with_jitter_never_with_delay_and_stops_at_its_maximum():
    """Samples at 250 Hz: delivered 150 ms late but regularly, the bound stays the timeout;
    delivered with jitter growing to 0-80 ms, in order as TCP does, it grows and holds them
    where a fixed 50 ms bound trips; a 300 ms stall, beyond the hard maximum
    (250 ms), trips it as before; wilder jitter meets the maximum, never more."""
    rng = np.random.default_rng(0)
    path = lambda t: [0.02 * t, 0.0, 0.0]  # noqa: E731
    samples = stream(path, 250.0, until=6.0)

    def run(arrival_of, cfg=None):
        clock = Clock()
        link = MasterLink(cfg or MasterConfig(timeout=0.05), clock=clock)
        items, last = [], -1.0
        for t, smp in samples:
            a = max(last, arrival_of(t))  # in order: a late one holds up those behind it
            items.append((a, smp))
            last = a
        feed(link, clock, items, 5.9)  # ends while samples still come
        return link

    # jitter growing from nothing at 1 s to 0-80 ms at 3 s (an abrupt onset trips once: the
    # bound follows what it has measured, it cannot lead it)
    def jitter(t):
        return t + 0.08 * min(max(t - 1.0, 0.0) / 2.0, 1.0) * rng.random()

    steady = run(lambda t: t + 0.15)
    assert steady.bound == pytest.approx(0.05) and steady.jitter < 1e-6
    assert "watchdog timeout" not in steady.dropped
    jittery = run(jitter)
    assert 0.1 < jittery.bound <= 0.25 and jittery.jitter > 0.03
    assert "watchdog timeout" not in jittery.dropped  # held through the jitter
    fixed = run(jitter, MasterConfig(timeout=0.05, adapt_to_jitter=False))
    assert fixed.bound == 0.05 and fixed.dropped.get("watchdog timeout", 0) >= 1
    stalled = run(lambda t: t + (0.3 if t >= 3.0 else 0.0))  # one 300 ms stall at 3 s
    assert stalled.dropped.get("watchdog timeout", 0) == 1 and stalled.watchdog == "tripped"
    wild = run(lambda t: t + (rng.random() ** 2 if t > 1.0 else 0.0))  # up to a second late
    assert wild.bound == pytest.approx(0.25)  # never beyond the hard maximum


def test_the_commanded_displacement_counts_engaged_motion_from_the_engage():
    """What the master has commanded since its engage (the page's ghost): the engaged
    motion scaled and rotated, not the clutched motion, counted afresh at each engage."""
    clock = Clock()
    link = MasterLink(MasterConfig(scale=0.5), clock=clock)
    clutch = lambda t: 0.5 < t < 0.8  # noqa: E731
    path = lambda t: [0.02 * min(t, 0.5) + 0.04 * max(0.0, min(t, 0.8) - 0.5), 0.0, 0.0]  # noqa: E731
    drive(link, clock, stream(path, 200.0, clutch=clutch, until=1.0), 1.0)
    assert link.commanded == pytest.approx(0.5 * R @ [0.01, 0.0, 0.0], abs=1e-9)
    link.push(MasterSample(1.01, pose(path(1.0)), False))
    link.push(MasterSample(1.02, pose(path(1.0)), True))  # a fresh engage
    link.twist(now=1.02)
    assert not link.commanded.any()


def test_jittered_arrivals_with_regular_timestamps_do_not_trip():
    # 30 Hz samples at 0.5 m/s, delivered in bursts of three (30 ms of network jitter)
    clock = Clock()
    link = MasterLink(MasterConfig(timeout=0.5), clock=clock)
    items = [
        (0.1 * (k // 3) + 0.09, MasterSample(k / 30, pose([0.5 * k / 30, 0, 0]), True))
        for k in range(30)
    ]
    feed(link, clock, items, 1.1)
    assert not any(r in link.dropped for r in ("pose jump too fast", "timestamp skew"))
    assert link.accepted == 30


@pytest.mark.parametrize(
    "jump", [pose([0.1, 0, 0]), pose(yaw=math.radians(170))], ids=["100 mm", "170 deg"]
)
def test_an_engaged_jump_trips_the_link_until_a_fresh_engage(jump):
    clock = Clock()
    link = MasterLink(MasterConfig(timeout=0.5), clock=clock)
    items = [(k / 100, MasterSample(k / 100, pose(), True)) for k in range(20)]
    moved = jump.copy()
    # the jump at 0.2 s, then held there (engaged) until 0.6 s, a release, a fresh engage
    # at 0.7 s, and a slow 10 mm move from there
    for k in range(20, 100):
        t = k / 100
        T = moved.copy()
        if t >= 0.7:
            T[0, 3] += 0.01 * (t - 0.7) / 0.3
        items.append((t, MasterSample(t, T, not 0.6 <= t < 0.7)))
    cmds = feed(link, clock, items, 1.0)
    ticks = np.arange(len(cmds)) / 1000
    assert np.abs(cmds[(ticks >= 0.2) & (ticks < 0.7)]).max() == 0.0  # never moved toward it
    assert (
        link.dropped["pose jump too fast" if jump[0, 3] else "rotation jump too fast"] == 1
    )  # tripped once, not accepted late
    moved_after = cmds[ticks > 0.72].sum(axis=0) / 1000
    assert link.engaged and abs(moved_after[0]) > 0.004  # the fresh engage resumes
    assert abs(moved_after[0]) < 0.011  # from the jumped pose: only the 10 mm move


def test_buttons_alone_engage_and_disengage_without_moving():
    clock = Clock()
    link = MasterLink(MasterConfig(timeout=0.5), clock=clock)
    items = [(0.0, MasterSample(0.0, None, False)), (0.01, MasterSample(0.01, pose(), False))]
    items += [(0.05, MasterSample(0.05, None, True))]
    items += [(k / 100, MasterSample(k / 100, pose([0.001 * k, 0, 0]), True)) for k in range(6, 30)]
    items += [(0.3, MasterSample(0.3, None, False))]
    items += [
        (k / 100, MasterSample(k / 100, pose([0.03 + 0.001 * k, 0, 0]), False))
        for k in range(31, 40)
    ]
    cmds = feed(link, clock, items, 0.4)
    ticks = np.arange(len(cmds)) / 1000
    assert np.abs(cmds[ticks < 0.06]).max() == 0.0
    assert np.abs(cmds[(ticks > 0.1) & (ticks < 0.29), 0]).max() > 0.05
    # released at 0.3 s: only the low-pass's tail of the last step, none of the 9 mm after
    assert abs(cmds[ticks > 0.3, 0].sum() / 1000) < 0.0015 and not link.engaged
    assert np.abs(cmds[ticks > 0.38]).max() < 1e-3


def test_a_consistent_clock_step_re_bases_and_trips_an_engaged_link():
    # the sender's clock jumps 5 s ahead at 0.3 s (an NTP step): after SKEW_RUN samples the
    # baseline follows it, the engaged link trips (a fresh engage needed), no lock-out
    from vfkit.teleop.master import SKEW_RUN

    clock = Clock()
    link = MasterLink(MasterConfig(timeout=0.5), clock=clock)
    items = [
        (k / 100, MasterSample(k / 100 + (5.0 if k >= 30 else 0.0), pose(), not 50 <= k < 55))
        for k in range(100)
    ]
    feed(link, clock, items, 1.0)
    assert link.dropped["timestamp skew"] == SKEW_RUN
    assert link.dropped["sender clock re-based"] == 1
    assert link.engaged and link.watchdog == "ok"  # re-engaged at 0.55 s


def test_a_burst_of_samples_is_commanded_whole_and_never_faster_than_command_speed():
    # 200 Hz samples of a 0.1 m/s hand, delivered in bursts of 20 (a reader starved for
    # 0.1 s): the slave's displacement is the hand's, and no command exceeds command_speed,
    # so the controller (which saturates at 0.25 m/s) never clips any of it
    clock = Clock()
    cfg = MasterConfig(timeout=0.5)
    link = MasterLink(cfg, clock=clock)
    items = [
        (0.1 * (k // 20 + 1), MasterSample(k / 200, pose([0.1 * k / 200, 0, 0]), True))
        for k in range(100)
    ]
    cmds = feed(link, clock, items, 1.5)
    moved = cmds.sum(axis=0) / 1000
    assert moved[:3] == pytest.approx(R @ [0.1 * 99 / 200, 0, 0], abs=2e-4)
    assert np.linalg.norm(cmds[:, :3], axis=1).max() <= cfg.command_speed + 1e-9


def test_an_absurd_first_timestamp_is_replaced_without_a_trip_or_a_lock_out():
    # the first pose after the anchor carries a timestamp 0xFFFFFFFF s: the consistent run
    # that follows replaces that baseline without a trip, and the hand's motion comes through
    from vfkit.teleop.master import SKEW_RUN

    clock = Clock()
    link = MasterLink(MasterConfig(timeout=0.5), clock=clock)
    items = [(0.0, MasterSample(0.0, None, True)), (0.01, MasterSample(4294967295.0, pose(), True))]
    items += [
        (k / 100, MasterSample(k / 100, pose([0.0005 * max(0, k - 10), 0, 0]), True))
        for k in range(2, 60)
    ]
    cmds = feed(link, clock, items, 0.8)
    assert link.dropped["timestamp skew"] == SKEW_RUN
    assert link.dropped["clock baseline replaced"] == 1
    assert "sender clock re-based" not in link.dropped
    assert link.engaged and link.watchdog == "ok"
    moved = cmds.sum(axis=0) / 1000
    assert moved[:3] == pytest.approx(R @ [0.0005 * 49, 0, 0], abs=1e-3)
