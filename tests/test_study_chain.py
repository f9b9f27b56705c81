"""The study's sensing chain: the controller's kinematic error, the tracked marker off the
tip, and the registration that absorbs what is rigid in them (vfkit.study.chain)."""

import numpy as np
import pytest

from vfkit.scene import packaged_scene
from vfkit.study.chain import (
    MARKER_OFFSET,
    Session,
    kinematic_deltas,
    marker_position,
    tip_errors,
    tool_down,
    where_truly,
)
from vfkit.study.protocol import StudyConfig, sessions
from vfkit.study.registration import fiducials, register

CENTRE = np.asarray(packaged_scene().planes["table"].origin, dtype=float)  # the tasks' centre


def test_the_kinematic_error_has_the_stated_size_and_the_model_reaches_where_it_is_told():
    d = kinematic_deltas(np.random.default_rng(4), 2e-3)
    e = tip_errors(d)
    assert np.sqrt(np.mean(np.sum(e * e, axis=1))) == pytest.approx(2e-3, rel=0.05)
    assert not np.any(kinematic_deltas(np.random.default_rng(4), 0.0))
    with pytest.raises(ValueError, match="finite RMS"):
        kinematic_deltas(np.random.default_rng(4), -1.0)
    F = fiducials(CENTRE)[:3]
    np.testing.assert_array_equal(where_truly(F, None), F)
    P = where_truly(F, d)
    off = np.linalg.norm(P - F, axis=1)
    assert (off > 2e-4).all() and (off < 1e-2).all()  # the robot is not where its model says
    # to first order the robot is off its model's point by minus the model's error there
    e8 = tip_errors(d)
    np.testing.assert_allclose(where_truly(fiducials(CENTRE), d), fiducials(CENTRE) - e8, atol=2e-5)


def test_the_registration_absorbs_the_marker_offset_and_the_rigid_part_of_the_model_error():
    rng = np.random.default_rng(5)
    marker = register(rng, CENTRE, scale=0.0, marker=MARKER_OFFSET)
    assert marker.fre_mm < 1e-6 and marker.tre_mm < 1e-6  # a rigid offset: fitted away
    np.testing.assert_allclose(
        marker.T_tracker_robot[:3, 3], tool_down() @ np.array(MARKER_OFFSET), atol=1e-9
    )
    d = kinematic_deltas(np.random.default_rng(6), 2e-3)
    kin = register(rng, CENTRE, scale=0.0, deltas=d)
    raw = np.linalg.norm(where_truly(CENTRE[None], d)[0] - CENTRE) * 1e3
    assert kin.fre_mm > 0.01  # the model's error is not all rigid
    assert kin.tre_mm < 0.5 * raw  # but most of it, at the task, is


def test_a_turn_of_the_tool_moves_the_marker_and_not_the_tip():
    R0 = tool_down()
    tip = np.array([0.5, 0.0, 0.3])
    np.testing.assert_array_equal(marker_position(tip, R0, None), tip)
    a = np.radians(2.0)
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    moved = marker_position(tip, Rx @ R0, MARKER_OFFSET) - marker_position(tip, R0, MARKER_OFFSET)
    r = R0 @ np.array(MARKER_OFFSET)  # the lever in the robot frame; the turn is about x
    assert np.linalg.norm(moved) == pytest.approx(np.hypot(r[1], r[2]) * 2 * np.sin(a / 2))


def test_a_study_has_one_robot_and_a_registration_per_session():
    cfg = StudyConfig(users=2, seed=3)
    (a, ra), (b, rb) = sessions(cfg)
    assert a.kinematics == b.kinematics and a.marker == b.marker  # one PUMA, one tool
    assert a.registration != b.registration and ra.fre_mm > 0 and rb.tre_mm > 0
    assert a.key() != b.key() and isinstance(a, Session) and a.as_dict()["marker"] == list(a.marker)
    other = sessions(cfg.model_copy(update={"seed": 4}))[0][0]
    assert other.kinematics != a.kinematics  # another study seed: another robot's error
    ideal = sessions(cfg.model_copy(update={"registration": "ideal"}))
    # no measurement errors: what is left is the model's error that is not rigid
    exact = register(np.random.default_rng(0), CENTRE, 0.0, deltas=np.reshape(a.kinematics, (6, 4)))
    assert ideal[0][1].fre_mm == pytest.approx(exact.fre_mm, rel=0.05)
    none = cfg.model_copy(
        update={"registration": "ideal", "kinematic_error_mm": 0.0, "marker_mm": (0, 0, 0)}
    )
    assert none.ideal_chain and sessions(none) is None
    with pytest.raises(ValueError, match="marker_mm"):
        StudyConfig(marker_mm=(0.0, 0.0, 1e4))


def test_through_the_chain_the_tracker_sees_the_marker_and_the_fixture_holds_the_model_tip():
    import dataclasses

    from vfkit.study.calibrate import population_users
    from vfkit.study.trial import TrialSpec, run_trial

    p = population_users(1)[0]
    chain = sessions(StudyConfig(users=1))[0][0]
    ideal = run_trial(TrialSpec("plane", 1, 1, "vf", 11, 2.0, p))
    tracked = run_trial(TrialSpec("plane", 1, 1, "vf", 11, 2.0, p, chain=chain))
    # without a chain the tracker sees the true tip (its noise aside)
    assert abs(ideal["table_mm"] - ideal["true_table_mm"]) < 0.2
    # through it the true tip is off the plane by the model's error, and the tracked marker
    # is neither the tip nor the ideal: the registration left some, the turn added some
    assert tracked["true_table_mm"] > ideal["true_table_mm"] + 0.1
    assert abs(tracked["table_mm"] - tracked["true_table_mm"]) > 0.05
    # a still wrist and a noiseless tracker: the registration brings the marker back to the
    # model's tip, which the fixture holds on the curve; the true tip is off it by the model
    still = p.model_copy(update={"tilt_sd": 0.0})
    quiet = dataclasses.replace(chain, tracker_noise=0.0)
    a = run_trial(TrialSpec("curve", 1, 1, "vf", 11, 3.0, still))
    b = run_trial(TrialSpec("curve", 1, 1, "vf", 11, 3.0, still, chain=quiet))
    assert abs(b["table_mm"] - a["table_mm"]) < 0.5  # tracked: as if no chain
    assert b["true_table_mm"] > b["table_mm"] + 0.5  # truly: the model's error


def test_the_tracker_error_splits_into_a_fixed_field_and_noise():
    from vfkit.study.chain import field_error, tracker_field

    f = tracker_field(np.random.default_rng(1), 0.25e-3)
    p = np.random.default_rng(2).uniform(-0.5, 0.5, (20_000, 3))
    e = field_error(f, p)
    assert np.sqrt(np.mean(np.sum(e * e, axis=1))) == pytest.approx(0.25e-3, rel=0.1)
    near = field_error(f, CENTRE + [0.001, 0.0, 0.0]) - field_error(f, CENTRE)
    assert np.linalg.norm(near) < 0.05 * 0.25e-3  # smooth: fixed over a millimetre
    assert tracker_field(np.random.default_rng(1), 0.0) is None
    none, half, full = (
        sessions(StudyConfig(users=1, tracker_systematic=x))[0][0] for x in (0.0, 0.5, 1.0)
    )
    assert none.tracker_field is None and none.tracker_noise is None  # all noise, as before
    assert half.tracker_noise == pytest.approx(0.25e-3 * np.sqrt(0.5))
    assert full.tracker_noise == 0.0
    F, H = np.reshape(full.tracker_field, (-1, 7)), np.reshape(half.tracker_field, (-1, 7))
    np.testing.assert_array_equal(F[:, 3:], H[:, 3:])  # one Vicra: the same field's shape
    np.testing.assert_allclose(F[:, :3], np.sqrt(2.0) * H[:, :3])  # twice its mean square
    assert len({none.key(), half.key(), full.key()}) == 3
    only = StudyConfig(
        registration="ideal", kinematic_error_mm=0.0, marker_mm=(0, 0, 0), tracker_systematic=1.0
    )
    assert not only.ideal_chain and sessions(only) is not None
