"""Export a :class:`SerialArm` as URDF or MJCF text (same frames, inertias and limits)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from vfkit.robot.model import SerialArm

#: MuJoCo refuses moving bodies without mass; massless links get this much (kg, kg m²).
MJCF_MIN_MASS = 1e-6
MJCF_MIN_INERTIA = 1e-9


def _fmt(v) -> str:
    return " ".join(f"{float(x):.10g}" for x in np.ravel(v))


def _rpy(R: np.ndarray) -> np.ndarray:
    return pin.rpy.matrixToRpy(R)


def _inertia_parts(arm: SerialArm, jid: int) -> tuple[float, np.ndarray, np.ndarray]:
    Y = arm.model.inertias[jid]
    return float(Y.mass), np.asarray(Y.lever), np.asarray(Y.inertia)


def to_urdf(arm: SerialArm) -> str:
    """URDF of the arm: link0 (base), link1..n on revolute joints, and the tool frame."""
    m = arm.model
    out = ['<?xml version="1.0"?>', f'<robot name="{arm.name}">', '  <link name="link0"/>']
    for i, link in enumerate(arm.links, start=1):
        mass, com, I = _inertia_parts(arm, i)
        out.append(f'  <link name="link{i}">')
        out.append("    <inertial>")
        out.append(f'      <origin xyz="{_fmt(com)}" rpy="0 0 0"/>')
        out.append(f'      <mass value="{mass:.10g}"/>')
        out.append(
            f'      <inertia ixx="{I[0, 0]:.10g}" ixy="{I[0, 1]:.10g}" ixz="{I[0, 2]:.10g}" '
            f'iyy="{I[1, 1]:.10g}" iyz="{I[1, 2]:.10g}" izz="{I[2, 2]:.10g}"/>'
        )
        out.append("    </inertial>")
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
            f'    <limit lower="{link.q_min:.10g}" upper="{link.q_max:.10g}" '
            f'effort="{eff:.10g}" velocity="{vel:.10g}"/>',
            f'    <dynamics damping="{link.viscous:.10g}" friction="{fric:.10g}"/>',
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
        "</robot>",
    ]
    return "\n".join(out) + "\n"


def to_mjcf(
    arm: SerialArm,
    timestep: float = 1e-3,
    flange_xml: str = "",
    world_xml: str = "",
    extra_xml: str = "",
) -> str:
    """MJCF of the arm: nested bodies with hinge joints, torque motors and a tool site.

    Joint damping, Coulomb friction (``frictionloss``, the mean of |τ+| and |τ−|) and motor
    armature come from the DH links; motors are limited to ±tau_max. The site
    ``"{tool frame}"`` marks the operational point. ``flange_xml`` goes inside a body
    ``"flange"`` at that frame (tools, sensor sites), ``world_xml`` into the worldbody
    (phantoms, lights), ``extra_xml`` before ``</mujoco>`` (sensors, contact settings).
    """
    m = arm.model
    lines = [
        f'<mujoco model="{arm.name}">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{timestep:.10g}" gravity="{_fmt(m.gravity.linear)}"/>',
        "  <worldbody>",
    ]
    indent = "    "
    for i, link in enumerate(arm.links, start=1):
        M = m.jointPlacements[i]
        q = pin.Quaternion(M.rotation)
        mass, com, I = _inertia_parts(arm, i)
        mass = max(mass, MJCF_MIN_MASS)
        I = I + MJCF_MIN_INERTIA * np.eye(3)
        fric = 0.5 * (abs(link.coulomb[0]) + abs(link.coulomb[1]))
        lines += [
            f'{indent}<body name="link{i}" pos="{_fmt(M.translation)}" '
            f'quat="{q.w:.10g} {q.x:.10g} {q.y:.10g} {q.z:.10g}">',
            f'{indent}  <inertial pos="{_fmt(com)}" mass="{mass:.10g}" fullinertia="'
            f"{I[0, 0]:.10g} {I[1, 1]:.10g} {I[2, 2]:.10g} {I[0, 1]:.10g} {I[0, 2]:.10g} "
            f'{I[1, 2]:.10g}"/>',
            f'{indent}  <joint name="joint{i}" type="hinge" axis="0 0 1" '
            f'range="{link.q_min:.10g} {link.q_max:.10g}" damping="{link.viscous:.10g}" '
            f'frictionloss="{fric:.10g}" armature="{link.armature:.10g}"/>',
        ]
        indent += "  "
    F = m.frames[arm.tool_frame_id]
    fq = pin.Quaternion(F.placement.rotation)
    lines.append(
        f'{indent}<site name="{F.name}" pos="{_fmt(F.placement.translation)}" '
        f'quat="{fq.w:.10g} {fq.x:.10g} {fq.y:.10g} {fq.z:.10g}" size="0.005"/>'
    )
    if flange_xml:
        lines.append(
            f'{indent}<body name="flange" pos="{_fmt(F.placement.translation)}" '
            f'quat="{fq.w:.10g} {fq.x:.10g} {fq.y:.10g} {fq.z:.10g}">'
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
            f'ctrlrange="{-lim:.10g} {lim:.10g}"/>'
        )
    lines.append("  </actuator>")
    if extra_xml:
        lines.append(extra_xml)
    lines.append("</mujoco>")
    return "\n".join(lines) + "\n"
