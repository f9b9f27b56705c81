"""Export a :class:`SerialArm` as URDF or MJCF text (same frames, inertias, limits, geometry).

Link geometry: every link carries simple primitives derived from its DH row, in its own body
(joint i) frame, where joint i turns about z: a segment from the joint origin along z to
(0, 0, d_i) and one on to (a_i, 0, d_i), each skipped when shorter than
:data:`MIN_SEGMENT`; a link with neither (a wrist joint) gets a sphere at its joint. Link 1's
d segment lies on joint 1's fixed axis: it is the pedestal and belongs to the base
(``link0``), and link 1 keeps a sphere at its top (the waist) when it has no a. The
segments are capsules in MJCF and cylinders (the capsule without its end caps, URDF has no
capsule) in URDF, both as ``<visual>`` and ``<collision>``. Radii come from ``radii`` (one
value or a (d, a) pair per link), else :data:`PUMA560_RADII` for the seed's PUMA 560 (name
``"puma560"`` and the lengths of Table III.1), else :data:`DEFAULT_LINK_RADIUS`.

:data:`PUMA560_RADII` are approximations, not measurements: no published table of the
PUMA 560's link cross-sections was found for this module, so the radii are plausible
values for its housings (a column about 0.2 m across, a shoulder housing wider than the
upper arm, forearm and wrist tapering to the flange), rounded to 5 mm. Only the lengths
they go with are sourced: Table III.1 of the seed (d1 = 0.6718 m pedestal and shoulder
height, d2 = 0.1501 m shoulder offset, a2 = 0.4318 m upper arm, a3 = −0.0203 m,
d4 = 0.4331 m forearm, d6 = 0.0558 m flange). Replace them (``radii``) when measured.

MJCF contacts: link geoms have ``contype`` :data:`LINK_CONTYPE` (bit 4) and ``conaffinity``
0, so they never touch each other nor anything whose ``conaffinity`` lacks bit 4 (the
plant's stylus tip: contype 1, conaffinity 2); a phantom whose ``conaffinity`` includes bit
4 is touched by them (:class:`vfkit.sim.plant.PumaPlant`). The base's pedestal sits in the
worldbody with ``contype`` 0: it is fixed, so it touches nothing.

URDF extensions: what URDF cannot say goes into elements of the namespace
:data:`VFKIT_NS` (prefix ``vfkit:``), which URDF readers skip; :func:`from_urdf` reads them
back (see :func:`to_urdf` for what a plain reader loses).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from vfkit.robot.model import SerialArm

#: MuJoCo refuses moving bodies without mass; massless links get this much (kg, kg m²).
MJCF_MIN_MASS = 1e-6
MJCF_MIN_INERTIA = 1e-9
#: URDF mass (kg) written for a massless link (the PUMA's link 1, which has a rotational
#: inertia): a zero mass with a non-zero inertia is no rigid body, and MuJoCo's URDF importer
#: refuses it ("mass and inertia of moving bodies must be larger than mjMINVAL"). It sits at
#: the link's centre of mass, so it adds at most 1e-6 kg × r² to M(q) and 1e-5 N m per metre
#: of lever to g(q), r the distance from the joint axes that move it (zero for the PUMA's
#: link 1, whose centre of mass lies on the joint-1 axis). :func:`from_urdf` removes it.
URDF_MIN_MASS = 1e-6
#: XML namespace of the URDF extension elements (prefix ``vfkit``).
VFKIT_NS = "urn:vfkit:urdf:1"
#: Segments shorter than this (m) are not drawn.
MIN_SEGMENT = 1e-6
#: Link radius (m) of an arm without a radius table.
DEFAULT_LINK_RADIUS = 0.04
#: PUMA 560 link radii (m), per link (along d, along a) — approximations, see above:
#: 1 pedestal and trunk column, 2 shoulder housing and upper arm, 3 elbow, 4 forearm,
#: 5 wrist (a sphere: d = a = 0), 6 flange.
PUMA560_RADII: tuple[tuple[float, float], ...] = (
    (0.100, 0.100),
    (0.090, 0.070),
    (0.060, 0.060),
    (0.045, 0.045),
    (0.040, 0.040),
    (0.030, 0.030),
)
#: MJCF contact bits of the link geoms.
LINK_CONTYPE = 4
LINK_CONAFFINITY = 0
LINK_RGBA = (0.55, 0.57, 0.62, 1.0)


def _fmt(v) -> str:
    # shortest text that reads back as the same double: exports round-trip exactly
    return " ".join(repr(float(x)) for x in np.ravel(v))


def _g(x: float) -> str:
    return repr(float(x))


def _rpy(R: np.ndarray) -> np.ndarray:
    return pin.rpy.matrixToRpy(R)


def _inertia_parts(arm: SerialArm, jid: int) -> tuple[float, np.ndarray, np.ndarray]:
    Y = arm.model.inertias[jid]
    return float(Y.mass), np.asarray(Y.lever), np.asarray(Y.inertia)


# ----------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class LinkSegment:
    """One primitive of link ``link`` (1..n) in its body (joint) frame, or of the fixed base
    (``link`` 0, the pedestal) in the base frame: a capsule from ``start`` (3,) m to ``end``
    (3,) m of radius ``radius`` m, a sphere when they coincide."""

    link: int
    name: str
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    radius: float

    @property
    def length(self) -> float:
        """Distance (m) from start to end."""
        return float(np.linalg.norm(np.subtract(self.end, self.start)))

    @property
    def is_sphere(self) -> bool:
        """True for a link without d and a (a wrist joint): a sphere at its joint."""
        return self.length < MIN_SEGMENT


def is_puma560(arm: SerialArm) -> bool:
    """True for the seed's PUMA 560 (name and Table III.1 lengths), tool or payload aside."""
    from vfkit.robot.puma_ik import matches_puma560

    return arm.name == "puma560" and matches_puma560(arm.links)


def _radii(arm: SerialArm, radii) -> list[tuple[float, float]]:
    if radii is None:
        if is_puma560(arm):
            return list(PUMA560_RADII)
        return [(DEFAULT_LINK_RADIUS, DEFAULT_LINK_RADIUS)] * arm.n
    if len(radii) != arm.n:
        raise ValueError(f"radii needs one entry per link ({arm.n}), got {len(radii)}")
    out = []
    for r in radii:
        rd, ra = (float(r), float(r)) if np.isscalar(r) else (float(r[0]), float(r[1]))
        if not (np.isfinite(rd) and np.isfinite(ra) and rd > 0 and ra > 0):
            raise ValueError(f"link radii must be finite and > 0, got {r!r}")
        out.append((rd, ra))
    return out


def link_segments(arm: SerialArm, radii: Sequence[object] | None = None) -> list[LinkSegment]:
    """The primitives of every link (see the module docstring), in link order.

    ``radii``: n entries, each a radius (m) or a (along d, along a) pair; None for the
    arm's table (:data:`PUMA560_RADII` for the PUMA 560, else :data:`DEFAULT_LINK_RADIUS`).
    """
    out = []
    base = arm.model.jointPlacements[1]
    for i, (link, (rd, ra)) in enumerate(zip(arm.links, _radii(arm, radii), strict=True), 1):
        o, p, q = (0.0, 0.0, 0.0), (0.0, 0.0, float(link.d)), (float(link.a), 0.0, float(link.d))
        segs = []
        if i == 1 and abs(link.d) >= MIN_SEGMENT:
            # the pedestal: link 1's d runs along joint 1's fixed axis, so it does not turn
            # with the waist; it is the base's (link0), in the base frame, and the waist
            # is a sphere where the column meets the shoulder
            a0, b0 = (tuple(float(x) for x in base.act(np.array(v))) for v in (o, p))
            out.append(LinkSegment(0, "link0_pedestal", a0, b0, rd))
            if abs(link.a) < MIN_SEGMENT:
                segs.append(LinkSegment(i, f"link{i}_waist", p, p, rd))
        elif abs(link.d) >= MIN_SEGMENT:
            segs.append(LinkSegment(i, f"link{i}_d", o, p, rd))
        if abs(link.a) >= MIN_SEGMENT:
            segs.append(LinkSegment(i, f"link{i}_a", p, q, ra))
        if not segs:
            segs.append(LinkSegment(i, f"link{i}_joint", o, o, rd))
        out += segs
    return out


def _urdf_shape(seg: LinkSegment) -> tuple[str, str]:
    """(origin element, geometry element) of a segment as a URDF cylinder or sphere."""
    a, b = np.asarray(seg.start), np.asarray(seg.end)
    if seg.is_sphere:
        return (
            f'<origin xyz="{_fmt(a)}" rpy="0 0 0"/>',
            f'<sphere radius="{_g(seg.radius)}"/>',
        )
    u = (b - a) / seg.length
    R = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), u).toRotationMatrix()
    return (
        f'<origin xyz="{_fmt(0.5 * (a + b))}" rpy="{_fmt(_rpy(R))}"/>',
        f'<cylinder radius="{_g(seg.radius)}" length="{_g(seg.length)}"/>',
    )


def _urdf_visual_collision(seg: LinkSegment) -> list[str]:
    origin, geometry = _urdf_shape(seg)
    return [
        f'    <visual name="{seg.name}">',
        f"      {origin}",
        f"      <geometry>{geometry}</geometry>",
        '      <material name="vfkit_link"/>',
        "    </visual>",
        f'    <collision name="{seg.name}">',
        f"      {origin}",
        f"      <geometry>{geometry}</geometry>",
        "    </collision>",
    ]


# --------------------------------------------------------------------------- URDF
def to_urdf(arm: SerialArm, radii: Sequence[object] | None = None) -> str:
    """URDF of the arm: link0 (base), link1..n on revolute joints, and the tool frame.

    Each moving link has a ``<visual>`` and a ``<collision>`` per :func:`link_segments`
    entry (cylinders and spheres; ``radii`` as there). Numbers are written so that they
    read back as the same doubles.

    What a plain URDF reader (one that skips the ``vfkit:`` elements) loses:

    - the motor armature Jm·G² (``<vfkit:armature>`` in each joint): its M(q) lacks that
      diagonal, up to 2.3 kg m² at the PUMA's joint 2;
    - asymmetric Coulomb friction: ``<dynamics friction>`` is the mean of |τ+| and |τ−|,
      the exact pair is ``<vfkit:coulomb>``; viscous friction is ``damping``;
    - exact zero masses: a massless link (the PUMA's link 1, which has a rotational
      inertia) is written with :data:`URDF_MIN_MASS` = 1e-6 kg at its centre of mass, the
      true mass is ``<vfkit:mass>``;
    - the gravity vector (``<vfkit:gravity>``; readers use their own);
    - the DH frames dh1..dhn (``<vfkit:frame>``); the tool frame survives as the fixed link
      ``"frame{n}"``, the DH joint offsets are folded into the joint origins;
    - infinite drive limits, written as effort and velocity 1e6;
    - the capsule end caps of the MJCF geometry (URDF has cylinders).

    :func:`from_urdf` restores all but the friction pair and the geometry into a
    Pinocchio model; :func:`read_urdf_extensions` returns the raw values.
    """
    m = arm.model
    segs = link_segments(arm, radii)
    out = [
        '<?xml version="1.0"?>',
        f'<robot name="{arm.name}" xmlns:vfkit="{VFKIT_NS}">',
        '  <material name="vfkit_link">',
        f'    <color rgba="{_fmt(LINK_RGBA)}"/>',
        "  </material>",
    ]
    base_segs = [s for s in segs if s.link == 0]
    if base_segs:
        out.append('  <link name="link0">')
        out += [ln for seg in base_segs for ln in _urdf_visual_collision(seg)]
        out.append("  </link>")
    else:
        out.append('  <link name="link0"/>')
    for i, link in enumerate(arm.links, start=1):
        mass, com, I = _inertia_parts(arm, i)
        placeholder = mass == 0.0
        out.append(f'  <link name="link{i}">')
        if placeholder:
            out.append(f'    <vfkit:mass value="{_g(mass)}"/>')
        out += [
            "    <inertial>",
            f'      <origin xyz="{_fmt(com)}" rpy="0 0 0"/>',
            f'      <mass value="{_g(URDF_MIN_MASS if placeholder else mass)}"/>',
            f'      <inertia ixx="{_g(I[0, 0])}" ixy="{_g(I[0, 1])}" ixz="{_g(I[0, 2])}" '
            f'iyy="{_g(I[1, 1])}" iyz="{_g(I[1, 2])}" izz="{_g(I[2, 2])}"/>',
            "    </inertial>",
        ]
        out += [ln for seg in segs if seg.link == i for ln in _urdf_visual_collision(seg)]
        out.append("  </link>")
        M = m.jointPlacements[i]
        eff = link.tau_max if np.isfinite(link.tau_max) else 1e6
        vel = link.qd_max if np.isfinite(link.qd_max) else 1e6
        fric = 0.5 * (abs(link.coulomb[0]) + abs(link.coulomb[1]))
        out += [
            f'  <joint name="joint{i}" type="revolute">',
            f'    <parent link="link{i - 1}"/>',
            f'    <child link="link{i}"/>',
            f'    <origin xyz="{_fmt(M.translation)}" rpy="{_fmt(_rpy(M.rotation))}"/>',
            '    <axis xyz="0 0 1"/>',
            f'    <limit lower="{_g(link.q_min)}" upper="{_g(link.q_max)}" '
            f'effort="{_g(eff)}" velocity="{_g(vel)}"/>',
            f'    <dynamics damping="{_g(link.viscous)}" friction="{_g(fric)}"/>',
            f'    <vfkit:armature value="{_g(link.armature)}"/>',
            f'    <vfkit:coulomb positive="{_g(link.coulomb[0])}" '
            f'negative="{_g(link.coulomb[1])}"/>',
            "  </joint>",
        ]
    F = m.frames[arm.tool_frame_id]
    name = F.name
    out += [
        f'  <link name="{name}"/>',
        f'  <joint name="{name}_fixed" type="fixed">',
        f'    <parent link="link{arm.n}"/>',
        f'    <child link="{name}"/>',
        f'    <origin xyz="{_fmt(F.placement.translation)}" '
        f'rpy="{_fmt(_rpy(F.placement.rotation))}"/>',
        "  </joint>",
        f'  <vfkit:gravity xyz="{_fmt(m.gravity.linear)}"/>',
    ]
    for i in range(1, arm.n + 1):
        P = m.frames[m.getFrameId(f"dh{i}")].placement
        out.append(
            f'  <vfkit:frame name="dh{i}" link="link{i}" xyz="{_fmt(P.translation)}" '
            f'rpy="{_fmt(_rpy(P.rotation))}"/>'
        )
    out.append("</robot>")
    return "\n".join(out) + "\n"


@dataclass(frozen=True)
class UrdfExtensions:
    """The ``vfkit:`` elements of a URDF: per joint name the armature (kg m²) and Coulomb
    pair (τ+, τ−) (N m), per link name the true mass (kg), the gravity (3,) m/s² (None if
    absent) and the extra frames as name → (link, placement (4, 4))."""

    armature: dict[str, float]
    coulomb: dict[str, tuple[float, float]]
    mass: dict[str, float]
    gravity: np.ndarray | None
    frames: dict[str, tuple[str, np.ndarray]]


def _tag(name: str) -> str:
    return f"{{{VFKIT_NS}}}{name}"


def _vec(text: str | None) -> np.ndarray:
    return np.array([float(x) for x in (text or "0 0 0").split()])


def read_urdf_extensions(text: str) -> UrdfExtensions:
    """Parse the ``vfkit:`` elements of a URDF written by :func:`to_urdf`."""
    root = ET.fromstring(text)
    armature, coulomb, mass, frames = {}, {}, {}, {}
    for j in root.findall("joint"):
        a = j.find(_tag("armature"))
        if a is not None:
            armature[j.get("name")] = float(a.get("value"))
        c = j.find(_tag("coulomb"))
        if c is not None:
            coulomb[j.get("name")] = (float(c.get("positive")), float(c.get("negative")))
    for lk in root.findall("link"):
        ms = lk.find(_tag("mass"))
        if ms is not None:
            mass[lk.get("name")] = float(ms.get("value"))
    g = root.find(_tag("gravity"))
    for f in root.findall(_tag("frame")):
        T = pin.SE3(pin.rpy.rpyToMatrix(_vec(f.get("rpy"))), _vec(f.get("xyz"))).homogeneous
        frames[f.get("name")] = (f.get("link"), T)
    return UrdfExtensions(
        armature, coulomb, mass, None if g is None else _vec(g.get("xyz")), frames
    )


def _inertia_from_parameters(pi: np.ndarray) -> pin.Inertia:
    """Pinocchio's inverse of ``toDynamicParameters`` (10,), also for a massless body."""
    if pi[0] > 0.0:
        return pin.Inertia.FromDynamicParameters(pi)
    # no mass, hence no first moment: a pure rotational inertia, the same about any point
    ixx, ixy, iyy, ixz, iyz, izz = pi[4:]
    I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    return pin.Inertia(0.0, np.zeros(3), I)


def apply_urdf_extensions(model: pin.Model, text: str) -> pin.Model:
    """Write the ``vfkit:`` values of URDF ``text`` into ``model`` (parsed from the same
    text by Pinocchio) in place: armature, true link masses, gravity, DH frames. Returns it.

    Pinocchio's friction fields are left as parsed (symmetric); the Coulomb pair is in
    :func:`read_urdf_extensions`.
    """
    ext = read_urdf_extensions(text)
    root = ET.fromstring(text)
    for name, value in ext.armature.items():
        jid = model.getJointId(name)
        model.armature[model.joints[jid].idx_v] = value
    for name, true_mass in ext.mass.items():
        el = next(lk for lk in root.findall("link") if lk.get("name") == name)
        inertial = el.find("inertial")
        m_file = float(inertial.find("mass").get("value"))
        com = _vec(inertial.find("origin").get("xyz"))
        ie = inertial.find("inertia")
        v = {k: float(ie.get(k)) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
        I = np.array(
            [
                [v["ixx"], v["ixy"], v["ixz"]],
                [v["ixy"], v["iyy"], v["iyz"]],
                [v["ixz"], v["iyz"], v["izz"]],
            ]
        )
        frame = model.frames[model.getFrameId(name, pin.FrameType.BODY)]
        X = frame.placement  # the link's frame in its joint's frame
        # dynamic parameters are linear in the body: swap the file's mass for the true one
        pi = model.inertias[frame.parentJoint].toDynamicParameters()
        pi -= pin.Inertia(m_file, com, I).se3Action(X).toDynamicParameters()
        pi += pin.Inertia(true_mass, com, I).se3Action(X).toDynamicParameters()
        model.inertias[frame.parentJoint] = _inertia_from_parameters(pi)
    if ext.gravity is not None:
        model.gravity = pin.Motion(np.concatenate([ext.gravity, np.zeros(3)]))
    for name, (link, T) in ext.frames.items():
        fid = model.getFrameId(link, pin.FrameType.BODY)
        parent = model.frames[fid]
        model.addFrame(
            pin.Frame(
                name, parent.parentJoint, fid, parent.placement * pin.SE3(T), pin.FrameType.OP_FRAME
            )
        )
    return model


def from_urdf(text: str) -> pin.Model:
    """Pinocchio model of a URDF written by :func:`to_urdf`, ``vfkit:`` extensions applied:
    the same kinematics, M(q) (armature included) and g(q) as the exported arm."""
    return apply_urdf_extensions(pin.buildModelFromXML(text), text)


# --------------------------------------------------------------------------- MJCF
def _mjcf_geom(seg: LinkSegment, indent: str) -> str:
    # the base's geoms are fixed: nothing the arm moves can be driven into them, and a plane
    # phantom (a table) would cut the pedestal wherever it stands, so they touch nothing
    contype = 0 if seg.link == 0 else LINK_CONTYPE
    common = (
        f'size="{_g(seg.radius)}" contype="{contype}" conaffinity="{LINK_CONAFFINITY}" '
        f'group="1" rgba="{_fmt(LINK_RGBA)}"'
    )
    if seg.is_sphere:
        return f'{indent}<geom name="{seg.name}" type="sphere" pos="{_fmt(seg.start)}" {common}/>'
    return (
        f'{indent}<geom name="{seg.name}" type="capsule" '
        f'fromto="{_fmt(seg.start)} {_fmt(seg.end)}" {common}/>'
    )


def to_mjcf(
    arm: SerialArm,
    timestep: float = 1e-3,
    flange_xml: str = "",
    world_xml: str = "",
    extra_xml: str = "",
    radii: Sequence[object] | None = None,
) -> str:
    """MJCF of the arm: nested bodies with hinge joints, torque motors and a tool site.

    Joint damping, Coulomb friction (``frictionloss``, the mean of |τ+| and |τ−|) and motor
    armature come from the DH links; motors are limited to ±tau_max. The site
    ``"{tool frame}"`` marks the operational point. Each body carries one capsule (or
    sphere) geom per :func:`link_segments` entry (``radii`` as there), ``contype``
    :data:`LINK_CONTYPE`, ``conaffinity`` 0; the bodies' explicit inertials keep the
    geoms out of the dynamics. ``flange_xml`` goes inside a body ``"flange"`` at that frame
    (tools, sensor sites), ``world_xml`` into the worldbody (phantoms, lights),
    ``extra_xml`` before ``</mujoco>`` (sensors, contact settings).
    """
    m = arm.model
    segs = link_segments(arm, radii)
    lines = [
        f'<mujoco model="{arm.name}">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{_g(timestep)}" gravity="{_fmt(m.gravity.linear)}"/>',
        "  <worldbody>",
    ]
    indent = "    "
    lines += [_mjcf_geom(s, indent) for s in segs if s.link == 0]
    for i, link in enumerate(arm.links, start=1):
        M = m.jointPlacements[i]
        q = pin.Quaternion(M.rotation)
        mass, com, I = _inertia_parts(arm, i)
        mass = max(mass, MJCF_MIN_MASS)
        I = I + MJCF_MIN_INERTIA * np.eye(3)
        fric = 0.5 * (abs(link.coulomb[0]) + abs(link.coulomb[1]))
        lines += [
            f'{indent}<body name="link{i}" pos="{_fmt(M.translation)}" '
            f'quat="{_fmt((q.w, q.x, q.y, q.z))}">',
            f'{indent}  <inertial pos="{_fmt(com)}" mass="{_g(mass)}" fullinertia="'
            f'{_fmt((I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]))}"/>',
            f'{indent}  <joint name="joint{i}" type="hinge" axis="0 0 1" '
            f'range="{_g(link.q_min)} {_g(link.q_max)}" damping="{_g(link.viscous)}" '
            f'frictionloss="{_g(fric)}" armature="{_g(link.armature)}"/>',
        ]
        lines += [_mjcf_geom(s, indent + "  ") for s in segs if s.link == i]
        indent += "  "
    F = m.frames[arm.tool_frame_id]
    fq = pin.Quaternion(F.placement.rotation)
    fquat = _fmt((fq.w, fq.x, fq.y, fq.z))
    lines.append(
        f'{indent}<site name="{F.name}" pos="{_fmt(F.placement.translation)}" '
        f'quat="{fquat}" size="0.005"/>'
    )
    if flange_xml:
        lines.append(
            f'{indent}<body name="flange" pos="{_fmt(F.placement.translation)}" quat="{fquat}">'
        )
        lines.append(flange_xml)
        lines.append(f"{indent}</body>")
    for _ in arm.links:
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    if world_xml:
        lines.append(world_xml)
    lines.append("  </worldbody>")
    lines.append("  <actuator>")
    for i, link in enumerate(arm.links, start=1):
        lim = link.tau_max if np.isfinite(link.tau_max) else 1e6
        lines.append(
            f'    <motor name="motor{i}" joint="joint{i}" gear="1" '
            f'ctrlrange="{_g(-lim)} {_g(lim)}"/>'
        )
    lines.append("  </actuator>")
    if extra_xml:
        lines.append(extra_xml)
    lines.append("</mujoco>")
    return "\n".join(lines) + "\n"
