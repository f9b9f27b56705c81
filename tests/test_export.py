"""URDF and MJCF exports: exact round trips, link geometry, and link contact in the plant."""

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from vfkit.robot import DHLink, SerialArm, dh_transform, puma560
from vfkit.robot.export import (
    DEFAULT_LINK_RADIUS,
    LINK_CONAFFINITY,
    LINK_CONTYPE,
    MJCF_MIN_INERTIA,
    MJCF_MIN_MASS,
    PUMA560_RADII,
    URDF_MIN_MASS,
    VFKIT_NS,
    from_urdf,
    is_puma560,
    link_segments,
    read_urdf_extensions,
    to_mjcf,
    to_urdf,
)
from vfkit.sim import BoxPhantom, PlanePhantom, PlantConfig, PumaPlant
from vfkit.sim.plant import PHANTOM_CONAFFINITY, TIP_CONAFFINITY, TIP_CONTYPE

PUMA = puma560()
#: the station's start pose (vfkit.station.Q_START): elbow up, tool pointing down
Q_START = np.array([0.0, 0.7, -0.2, 0.0, 0.5, 0.0])


def generic_arm() -> SerialArm:
    """Not the PUMA: offsets, a tilted base and gravity, a tool, and a massless link with a
    rotational inertia whose centre of mass is off every joint axis."""
    I = np.diag
    links = [
        DHLink(
            d=0.3,
            a=0.1,
            alpha=np.pi / 2,
            offset=0.2,
            mass=2.0,
            com=(0.05, 0.0, -0.1),
            inertia=tuple(map(tuple, I([0.01, 0.02, 0.015]))),
            armature=0.5,
        ),
        DHLink(
            d=0.0,
            a=0.4,
            alpha=0.0,
            mass=0.0,
            com=(-0.2, 0.01, 0.0),
            inertia=tuple(map(tuple, I([0.001, 0.01, 0.01]))),
            armature=0.3,
        ),
        DHLink(
            d=0.05,
            a=0.0,
            alpha=-np.pi / 2,
            offset=-0.3,
            mass=1.0,
            com=(0.0, 0.0, 0.02),
            inertia=tuple(map(tuple, I([0.002, 0.002, 0.001]))),
            armature=0.1,
            coulomb=(0.4, -0.2),
        ),
        DHLink(d=0.0, a=0.0, alpha=0.0, mass=0.2, armature=0.01),
    ]
    base = dh_transform(0.3, 0.1, 0.05, 0.2)
    return SerialArm(
        links,
        name="generic",
        base=base,
        tool=dh_transform(0.0, 0.07, 0.0, 0.0),
        gravity=(0.5, 0, -9.8),
    )


ARMS = [
    PUMA,
    puma560(tool=dh_transform(0.0, 0.1, 0.0, 0.0)).with_payload(
        0.05, (0, 0, 0.05), np.diag([4e-5, 4e-5, 1e-6])
    ),
    generic_arm(),
]


def sym(M):
    return np.triu(M) + np.triu(M, 1).T


def configs(arm, rng, k=6):
    return rng.uniform(np.maximum(arm.q_min, -3), np.minimum(arm.q_max, 3), size=(k, arm.n))


# --------------------------------------------------------------------------- URDF


@pytest.mark.parametrize("arm", ARMS, ids=["puma", "station", "generic"])
def test_urdf_round_trip_with_the_extensions_is_exact(arm, rng):
    model = from_urdf(to_urdf(arm))
    data = model.createData()
    fid = model.getFrameId(arm.model.frames[arm.tool_frame_id].name)
    assert np.allclose(model.gravity.linear, arm.model.gravity.linear, rtol=0, atol=0)
    assert np.array_equal(model.armature, arm.model.armature)
    for q in configs(arm, rng):
        pin.framesForwardKinematics(model, data, q)
        np.testing.assert_allclose(data.oMf[fid].homogeneous, arm.fk(q), atol=1e-12)
        for i, T in enumerate(arm.frames(q), start=1):
            np.testing.assert_allclose(
                data.oMf[model.getFrameId(f"dh{i}")].homogeneous, T, atol=1e-12
            )
        M = sym(pin.crba(model, data, q))
        np.testing.assert_allclose(M, arm.mass_matrix(q), rtol=1e-9, atol=1e-12)
        g = pin.computeGeneralizedGravity(model, data, q)
        np.testing.assert_allclose(g, arm.gravity(q), rtol=1e-9, atol=1e-12)


def test_plain_urdf_parse_lacks_exactly_the_armature(rng):
    plain = pin.buildModelFromXML(to_urdf(PUMA))
    data = plain.createData()
    assert np.all(plain.armature == 0.0)  # a plain reader never sees vfkit:armature
    A = np.diag(PUMA.model.armature)
    assert A.max() == pytest.approx(2.3248, abs=1e-4) and np.argmax(np.diag(A)) == 1  # joint 2
    for q in configs(PUMA, rng):
        M = sym(pin.crba(plain, data, q))
        # link 1's 1e-6 kg placeholder sits on the joint-1 axis: it changes nothing
        np.testing.assert_allclose(PUMA.mass_matrix(q) - M, A, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(
            pin.computeGeneralizedGravity(plain, data, q), PUMA.gravity(q), rtol=1e-9, atol=1e-12
        )


def test_urdf_masses_are_positive_and_the_extensions_carry_what_urdf_cannot():
    text = to_urdf(PUMA)
    root = ET.fromstring(text)
    masses = {
        lk.get("name"): float(lk.find("inertial/mass").get("value"))
        for lk in root.findall("link")
        if lk.find("inertial") is not None
    }
    assert masses["link1"] == URDF_MIN_MASS and all(m > 0 for m in masses.values())
    ext = read_urdf_extensions(text)
    assert ext.mass == {"link1": 0.0}
    assert ext.armature == {f"joint{i}": lk.armature for i, lk in enumerate(PUMA.links, 1)}
    assert ext.coulomb == {f"joint{i}": lk.coulomb for i, lk in enumerate(PUMA.links, 1)}
    np.testing.assert_array_equal(ext.gravity, PUMA.model.gravity.linear)
    # the plain friction is the mean magnitude of the asymmetric pair
    j1 = root.find("joint[@name='joint1']/dynamics")
    assert float(j1.get("friction")) == pytest.approx(np.mean(np.abs(PUMA.links[0].coulomb)))
    assert root.find(f"joint/{{{VFKIT_NS}}}armature") is not None


@pytest.mark.parametrize("arm", [PUMA, generic_arm()], ids=["puma", "generic"])
def test_urdf_has_visual_and_collision_for_every_moving_link(arm):
    text = to_urdf(arm)
    segs = link_segments(arm)
    root = ET.fromstring(text)
    for i in range(1, arm.n + 1):
        link = root.find(f"link[@name='link{i}']")
        want = [s.name for s in segs if s.link == i]
        assert want
        assert [v.get("name") for v in link.findall("visual")] == want
        assert [c.get("name") for c in link.findall("collision")] == want
    model = pin.buildModelFromXML(text)
    data = model.createData()
    q = np.full(arm.n, 0.3)
    pin.forwardKinematics(model, data, q)
    for kind in (pin.GeometryType.COLLISION, pin.GeometryType.VISUAL):
        geom = pin.buildGeomFromUrdfString(model, text, kind)
        assert geom.ngeoms == len(segs)
        gdata = geom.createData()
        pin.updateGeometryPlacements(model, data, geom, gdata)
        for obj, M, seg in zip(geom.geometryObjects, gdata.oMg, segs, strict=True):
            assert obj.parentJoint == seg.link
            # the primitive's centre is the segment's midpoint, its axis the segment's
            mid = data.oMi[seg.link].act(0.5 * (np.array(seg.start) + np.array(seg.end)))
            np.testing.assert_allclose(M.translation, mid, atol=1e-12)
            if not seg.is_sphere:
                u = data.oMi[seg.link].rotation @ (np.subtract(seg.end, seg.start) / seg.length)
                np.testing.assert_allclose(M.rotation[:, 2], u, atol=1e-12)
                assert obj.geometry.radius == seg.radius
                assert 2 * obj.geometry.halfLength == pytest.approx(seg.length, rel=1e-12)


def test_a_standard_reader_loads_the_urdf():
    # MuJoCo's own URDF importer: it refuses a moving body of zero mass, so this also checks
    # link 1's placeholder mass, and that it skips the vfkit: elements
    model = mujoco.MjModel.from_xml_string(to_urdf(PUMA))
    assert model.nq == 6 and model.ngeom == len(link_segments(PUMA))


# ----------------------------------------------------------------------- geometry


def test_link_segments_follow_the_dh_table():
    segs = link_segments(PUMA)
    assert [s.name for s in segs] == [
        "link0_pedestal",
        "link1_waist",
        "link2_d",
        "link2_a",
        "link3_a",
        "link4_d",
        "link5_joint",
        "link6_d",
    ]
    by = {s.name: s for s in segs}
    # the pedestal is the fixed base's, the rotating waist a sphere on top of it
    ped, waist = by["link0_pedestal"], by["link1_waist"]
    assert ped.link == 0 and ped.start == (0.0, 0.0, 0.0) and ped.end == (0.0, 0.0, 0.6718)
    assert ped.radius == PUMA560_RADII[0][0] and waist.link == 1 and waist.is_sphere
    assert waist.start == (0.0, 0.0, 0.6718)
    assert by["link2_a"].start == (0.0, 0.0, 0.1501) and by["link2_a"].end == (0.4318, 0, 0.1501)
    assert by["link2_a"].radius == PUMA560_RADII[1][1]
    assert by["link3_a"].end == (-0.0203, 0.0, 0.0)
    assert by["link4_d"].length == pytest.approx(0.4331)
    assert by["link5_joint"].is_sphere and by["link6_d"].length == pytest.approx(0.0558)
    assert is_puma560(ARMS[1]) and not is_puma560(generic_arm())
    assert {s.radius for s in link_segments(generic_arm())} == {DEFAULT_LINK_RADIUS}
    custom = link_segments(PUMA, radii=[0.1, (0.2, 0.3), 0.1, 0.1, 0.1, 0.1])
    assert [s.radius for s in custom if s.link == 2] == [0.2, 0.3]
    with pytest.raises(ValueError, match="one entry per link"):
        link_segments(PUMA, radii=[0.1])
    with pytest.raises(ValueError, match="> 0"):
        link_segments(PUMA, radii=[0.1, 0.1, -0.1, 0.1, 0.1, 0.1])


# --------------------------------------------------------------------------- MJCF


@pytest.mark.parametrize("arm", [PUMA, generic_arm()], ids=["puma", "generic"])
def test_mjcf_link_geoms_and_mass_matrix(arm, rng):
    model = mujoco.MjModel.from_xml_string(to_mjcf(arm))
    data = mujoco.MjData(model)
    segs = link_segments(arm)
    assert model.ngeom == len(segs)
    for seg in segs:
        g = model.geom(seg.name)
        body = model.body(int(g.bodyid[0])).name
        assert body == ("world" if seg.link == 0 else f"link{seg.link}")
        want = (0 if seg.link == 0 else LINK_CONTYPE, LINK_CONAFFINITY)  # the base touches nothing
        assert (g.contype[0], g.conaffinity[0]) == want
        assert g.type[0] == (
            mujoco.mjtGeom.mjGEOM_SPHERE if seg.is_sphere else mujoco.mjtGeom.mjGEOM_CAPSULE
        )
        assert g.size[0] == pytest.approx(seg.radius)
    # the MJCF's floors (MuJoCo needs positive masses and inertias), applied to Pinocchio
    floored = pin.Model(arm.model)
    for j in range(1, arm.n + 1):
        Y = floored.inertias[j]
        floored.inertias[j] = pin.Inertia(
            max(Y.mass, MJCF_MIN_MASS), Y.lever, Y.inertia + MJCF_MIN_INERTIA * np.eye(3)
        )
    fdata, pdata = floored.createData(), arm.model.createData()
    for q in configs(arm, rng):
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        M = np.zeros((arm.n, arm.n))
        mujoco.mj_fullM(model, data, M)
        # Pinocchio's crba, armature included
        np.testing.assert_allclose(M, sym(pin.crba(floored, fdata, q)), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(M, arm.mass_matrix(q), rtol=1e-7, atol=1e-7)
        pin.forwardKinematics(arm.model, pdata, q)
        for seg in segs:
            mid = pdata.oMi[seg.link].act(0.5 * (np.array(seg.start) + np.array(seg.end)))
            np.testing.assert_allclose(data.geom(seg.name).xpos, mid, atol=1e-9)
    assert data.ncon == 0  # links never touch each other


# -------------------------------------------------------------------------- plant


def test_plant_contact_bits_keep_the_tip_and_let_links_touch_only_the_phantom():
    plant = PumaPlant(PlantConfig(phantom=BoxPhantom(center=(0.5, 0, 0.1), half_size=(0.1,) * 3)))
    m = plant.model

    def touch(a, b):
        return bool(
            (m.geom_contype[a] & m.geom_conaffinity[b])
            | (m.geom_contype[b] & m.geom_conaffinity[a])
        )

    tip, phantom = m.geom("tip").id, m.geom("phantom").id
    links = [m.geom(s.name).id for s in link_segments(plant.arm) if s.link > 0]
    base = [m.geom(s.name).id for s in link_segments(plant.arm) if s.link == 0]
    assert base and not any(touch(g, phantom) or touch(g, tip) for g in base)
    assert (
        (m.geom_contype[tip], m.geom_conaffinity[tip]) == (TIP_CONTYPE, TIP_CONAFFINITY) == (1, 2)
    )
    assert m.geom_conaffinity[phantom] == PHANTOM_CONAFFINITY and m.geom_contype[phantom] == 2
    assert touch(tip, phantom)
    assert all(touch(g, phantom) and not touch(g, tip) for g in links)
    assert not any(touch(a, b) for a in links for b in links)


def test_plant_detects_a_link_driven_into_the_phantom():
    # a wall beside the forearm; turning joint 1 swings the forearm into it
    wall = BoxPhantom(center=(0.45, 0.04, 0.73), half_size=(0.12, 0.02, 0.07))
    plant = PumaPlant(PlantConfig(phantom=wall), q0=Q_START)
    assert plant.link_contacts() == [] and not plant.link_in_contact
    plant.set_brakes(np.zeros(6, dtype=bool))
    kp, kd = np.array([300, 600, 300, 30, 30, 10.0]), np.array([60, 120, 60, 3, 3, 1.0])
    tau_max = plant.arm.tau_max
    seen = []
    for k in range(1500):
        t = k * plant.config.timestep
        ref = Q_START + [min(t, 1.0) * 0.6, 0, 0, 0, 0, 0]
        q, qd = plant.data.qpos.copy(), plant.data.qvel.copy()
        tau = plant.data.qfrc_bias + kp * (ref - q) - kd * qd  # gravity-compensated PD
        plant.step(np.clip(tau, -tau_max, tau_max))
        seen.append(plant.link_in_contact)
    assert not seen[0] and seen[-1]
    assert "link4" in plant.link_contacts()
    assert plant.link_contact_force() > 10.0  # the motor presses the forearm on the wall
    assert plant.contact_force() == 0.0  # the tip is nowhere near it
    q1 = plant.truth()["q"][0]
    assert 0.1 < q1 < 0.55  # stopped by the wall before the reference
    assert plant.warnings() == {}


def test_a_plane_phantom_through_the_column_is_not_a_link_contact():
    tip = puma560(tool=dh_transform(0.0, 0.1, 0.0, 0.0)).fk(Q_START)[:3, 3]
    plane = PlanePhantom(center=(tip[0], tip[1], tip[2] - 0.01))  # cuts link 1's column
    plant = PumaPlant(PlantConfig(phantom=plane), q0=Q_START)
    for _ in range(50):
        plant.step(np.zeros(6))
    assert plant.link_contacts() == [] and plant.data.ncon == 0


# ---------------------------------------------------------------------------- CLI


def test_cli_export_output_parses(tmp_path):
    from vfkit.cli import main

    urdf, mjcf = tmp_path / "puma.urdf", tmp_path / "puma.xml"
    assert main(["export", "--format", "urdf", "-o", str(urdf)]) == 0
    assert main(["export", "--format", "mjcf", "-o", str(mjcf)]) == 0
    model = from_urdf(urdf.read_text())
    data = model.createData()
    M = sym(pin.crba(model, data, Q_START))
    np.testing.assert_allclose(M, PUMA.mass_matrix(Q_START), rtol=1e-9, atol=1e-12)
    mj = mujoco.MjModel.from_xml_path(str(mjcf))
    assert mj.nq == 6 and mj.ngeom == len(link_segments(PUMA))
