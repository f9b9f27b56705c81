"""The PUMA 560 of the seed (Table III.1) with inertial and drive parameters from the literature.

Kinematics: Table III.1 exactly (standard DH, frame 0 on the floor under joint 1, frame 6
at the centre of the end-effector flange).

Dynamics: the consensus parameters of Corke & Armstrong-Hélouvry (1994), built on
Armstrong, Khatib & Burdick (1986), as tabulated with Paul's standard DH frames (base at
the shoulder, shoulder offset on link 3, frame 6 at the wrist centre). Those frames differ
from the seed's, so the parameters are *mapped*, not copied (:func:`register_frames`): both
tables describe the same links, so for every link k there are a joint map
q_lit,k = σ_k q_seed,k + δ_k (σ ∈ {±1}, δ a multiple of π/2) and a constant transform C_k with
T⁰_k,seed(q) = B · T⁰_k,lit(q_lit) · C_k for all q, where B = Tz(0.6718 m) lifts the
shoulder-level literature base to the seed's floor frame. They are found numerically with the
literature lengths replaced by the seed's (d = 0.1501 m shoulder offset, a = 0.0203 m,
d = 0.4331 m forearm), which makes the residual zero. Then com_seed = C_k⁻¹ com_lit and
I_seed = R_kᵀ I_lit R_k; joint limits and the sign of Coulomb friction follow σ_k, δ_k.
Motor inertia and friction are referred to the joint: Jm·G², B·G², Tc·|G|.

Two literature inertias are not those of a real body, which MuJoCo refuses: link 1 has only
its moment about the joint-1 axis (the only one that enters the dynamics; the two others
are set to half of it) and link 3's (0.066, 0.086, 0.0125) kg m² breaks the triangle
inequality I_xx + I_zz ≥ I_yy, so its smallest moment is raised to 0.020 kg m²
(:func:`vfkit.robot.dh.physical_inertia`). Both corrections land a relative margin of
:data:`vfkit.robot.dh.INERTIA_MARGIN` (of the trace) inside the triangle inequalities rather
than on them, where rounding on some CPUs puts a moment just outside and readers refuse it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from vfkit.robot.dh import DHLink, dh_chain, dh_transform, physical_inertia
from vfkit.robot.model import SerialArm
from vfkit.robot.puma_ik import PUMA560_DH

DEG = np.pi / 180.0

#: Table III.1 of the seed: (d, a, alpha) per link, θ_i = q_i.
SEED_DH = PUMA560_DH

#: Literature model in Paul's standard DH frames (Corke & Armstrong-Hélouvry 1994):
#: d, a, alpha, mass (kg), com (m, link frame), diag inertia about COM (kg m²),
#: Jm (kg m², motor), G (gear ratio), B (N m s/rad, motor), Tc (+, −) (N m, motor),
#: q limits (deg).
LITERATURE = (
    dict(
        d=0.0,
        a=0.0,
        alpha=np.pi / 2,
        m=0.0,
        r=(0, 0, 0),
        I=(0, 0.35, 0),
        Jm=200e-6,
        G=-62.6111,
        B=1.48e-3,
        Tc=(0.395, -0.435),
        qlim=(-160, 160),
    ),
    dict(
        d=0.0,
        a=0.4318,
        alpha=0.0,
        m=17.4,
        r=(-0.3638, 0.006, 0.2275),
        I=(0.13, 0.524, 0.539),
        Jm=200e-6,
        G=107.815,
        B=0.817e-3,
        Tc=(0.126, -0.071),
        qlim=(-45, 225),
    ),
    dict(
        d=0.15005,
        a=0.0203,
        alpha=-np.pi / 2,
        m=4.8,
        r=(-0.0203, -0.0141, 0.070),
        I=(0.066, 0.086, 0.0125),
        Jm=200e-6,
        G=-53.7063,
        B=1.38e-3,
        Tc=(0.132, -0.105),
        qlim=(-225, 45),
    ),
    dict(
        d=0.4318,
        a=0.0,
        alpha=np.pi / 2,
        m=0.82,
        r=(0, 0.019, 0),
        I=(1.8e-3, 1.3e-3, 1.8e-3),
        Jm=33e-6,
        G=76.0364,
        B=71.2e-6,
        Tc=(11.2e-3, -16.9e-3),
        qlim=(-110, 170),
    ),
    dict(
        d=0.0,
        a=0.0,
        alpha=-np.pi / 2,
        m=0.34,
        r=(0, 0, 0),
        I=(0.3e-3, 0.4e-3, 0.3e-3),
        Jm=33e-6,
        G=71.923,
        B=82.6e-6,
        Tc=(9.26e-3, -14.5e-3),
        qlim=(-100, 100),
    ),
    dict(
        d=0.0,
        a=0.0,
        alpha=0.0,
        m=0.09,
        r=(0, 0, 0.032),
        I=(0.15e-3, 0.15e-3, 0.04e-3),
        Jm=33e-6,
        G=76.686,
        B=36.7e-6,
        Tc=(3.96e-3, -10.5e-3),
        qlim=(-266, 266),
    ),
)

#: Peak joint torques (N m), Armstrong, Khatib & Burdick (1986), Table 7.
TAU_MAX = (97.6, 186.4, 89.4, 24.2, 20.1, 21.3)
#: Motor speed limits (rad/s at the motor), Corke (1996); joint limit = value / |G|.
MOTOR_SPEED_MAX = (120.0, 163.0, 129.0, 406.0, 366.0, 440.0)
#: Height of the shoulder (literature base) above the seed's frame 0 (m): Table III.1 d1.
SHOULDER_HEIGHT = 0.6718


@dataclass(frozen=True)
class FrameMap:
    """Joint map q_src = sign · q_dst + offset and per-link constant transforms C (4, 4)."""

    sign: np.ndarray  # (n,)
    offset: np.ndarray  # (n,) rad
    C: tuple[np.ndarray, ...]  # C_k with T_dst = B · T_src · C_k
    residual: float  # worst deviation of C_k over the sampled configurations


def _plain_links(table) -> list[DHLink]:
    return [DHLink(d=d, a=a, alpha=al) for d, a, al in table]


def register_frames(
    src: list[DHLink],
    dst: list[DHLink],
    B: np.ndarray,
    samples: int = 16,
    tol: float = 1e-9,
    seed: int = 0,
    prefer=None,
) -> FrameMap:
    """Find joint maps and constant link transforms between two DH tables of one arm.

    Beam search over σ_k ∈ {±1}, δ_k ∈ {0, ±π/2, π}, keeping every prefix for which each
    C_k is constant (to ``tol``) over random configurations. Several maps can fit (an offset
    absorbed by a later link, the wrist-flip equivalence); the one minimising
    ``prefer(signs, offsets)`` (if given), then the fewest sign flips, then the fewest
    offsets, then the smallest |δ| is returned.
    """
    rng = np.random.default_rng(seed)
    Q = rng.uniform(-np.pi, np.pi, size=(samples, len(dst)))
    dst_frames = [dh_chain(dst, q) for q in Q]
    beam: list[tuple[tuple[float, ...], tuple[float, ...], tuple[np.ndarray, ...], float]] = [
        ((), (), (), 0.0)
    ]
    for k in range(len(dst)):
        grown = []
        for signs, offsets, Cs, worst in beam:
            for sgn in (1.0, -1.0):
                for off in (0.0, np.pi / 2, np.pi, -np.pi / 2):
                    sg = np.array([*signs, sgn])
                    of = np.array([*offsets, off])
                    Cm = np.array(
                        [
                            np.linalg.solve(
                                B @ dh_chain(src[: k + 1], sg * q[: k + 1] + of)[-1], Fd[k]
                            )
                            for q, Fd in zip(Q, dst_frames, strict=True)
                        ]
                    )
                    spread = float(np.max(np.abs(Cm - Cm[0])))
                    if spread <= tol:
                        grown.append(
                            ((*signs, sgn), (*offsets, off), (*Cs, Cm[0]), max(worst, spread))
                        )
        if not grown:
            raise ValueError(f"the two DH tables do not describe the same arm (link {k + 1})")
        beam = grown

    def cost(c):
        sg, of = np.array(c[0]), np.array(c[1])
        first = prefer(sg, of) if prefer is not None else 0
        return (first, int(np.sum(sg < 0)), int(np.sum(of != 0)), float(np.sum(np.abs(of))))

    signs, offsets, Cs, worst = min(beam, key=cost)
    return FrameMap(np.array(signs), np.array(offsets), Cs, worst)


def _literature_links(seed_lengths: bool) -> list[DHLink]:
    links = []
    for p in LITERATURE:
        links.append(DHLink(d=p["d"], a=p["a"], alpha=p["alpha"]))
    if seed_lengths:
        links[2] = links[2].with_(d=SEED_DH[1][0], a=abs(SEED_DH[2][1]))
        links[3] = links[3].with_(d=SEED_DH[3][0])
    return links


def _map_limits(qlim_deg, sgn: float, off: float) -> tuple[float, float]:
    """Literature joint range mapped to seed joint values, shifted by 2πk to centre on 0."""
    lo, hi = sorted(((np.asarray(qlim_deg, float) * DEG - off) * sgn).tolist())
    shift = 2 * np.pi * np.round(0.5 * (lo + hi) / (2 * np.pi))
    return lo - shift, hi - shift


def _zero_outside_limits(signs: np.ndarray, offsets: np.ndarray) -> int:
    """Number of joints whose mapped literature range excludes the seed's q = 0."""
    bad = 0
    for p, sg, of in zip(LITERATURE, signs, offsets, strict=False):
        lo, hi = _map_limits(p["qlim"], sg, of)
        bad += not (lo <= 0.0 <= hi)
    return bad


@lru_cache(maxsize=1)
def seed_frame_map() -> FrameMap:
    """The literature → seed frame registration used by :func:`puma560`.

    Among the equivalent maps, the one that keeps the seed's q = 0 (tool pointing down
    over the table, Table III.1's zero pose) inside the arm's joint ranges is chosen.
    """
    return register_frames(
        _literature_links(True),
        _plain_links(SEED_DH),
        dh_transform(0.0, SHOULDER_HEIGHT, 0.0, 0.0),
        prefer=_zero_outside_limits,
    )


def _physical(k: int, I: np.ndarray, d: float, a: float, alpha: float) -> np.ndarray:
    """The two corrections of the module docstring, in the frame of link k's DH row."""
    if k == 0:
        # a link turning about a fixed axis feels only its moment about that axis (the
        # table gives just that one): add half of it about the two perpendicular axes
        axis = dh_transform(0.0, d, a, alpha)[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        I = I + 0.5 * float(axis @ I @ axis) * (np.eye(3) - np.outer(axis, axis))
    return physical_inertia(I)


def puma560_links() -> list[DHLink]:
    """Table III.1 links carrying the mapped literature parameters."""
    fmap = seed_frame_map()
    links = []
    for k, ((d, a, al), p) in enumerate(zip(SEED_DH, LITERATURE, strict=True)):
        C = fmap.C[k]
        R, t = C[:3, :3], C[:3, 3]
        com = R.T @ (np.asarray(p["r"], float) - t)  # C⁻¹ · com_lit
        I = _physical(k, R.T @ np.diag(p["I"]) @ R, d, a, al)
        sgn, off = fmap.sign[k], fmap.offset[k]
        lo, hi = _map_limits(p["qlim"], sgn, off)
        G = p["G"]
        tc_pos, tc_neg = p["Tc"][0] * abs(G), p["Tc"][1] * abs(G)
        coulomb = (tc_pos, tc_neg) if sgn > 0 else (-tc_neg, -tc_pos)
        links.append(
            DHLink(
                d=d,
                a=a,
                alpha=al,
                q_min=float(lo),
                q_max=float(hi),
                mass=p["m"],
                com=tuple(float(x) for x in com),
                inertia=tuple(tuple(float(x) for x in r) for r in I),
                armature=p["Jm"] * G * G,
                viscous=p["B"] * G * G,
                coulomb=coulomb,
                tau_max=TAU_MAX[k],
                qd_max=MOTOR_SPEED_MAX[k] / abs(G),
            )
        )
    return links


def puma560(tool: object | None = None) -> SerialArm:
    """The seed's PUMA 560 (Table III.1), SI units, operational point at frame 6."""
    return SerialArm(puma560_links(), name="puma560", tool=tool)


def literature_puma560(physical: bool = True) -> SerialArm:
    """The literature model in its own (Paul) frames with the seed's lengths, base lifted by
    Table III.1's d1: the reference the mapping is checked against. ``physical`` applies
    the same two inertia corrections as :func:`puma560` (in these frames)."""
    links = []
    for k, (base, p) in enumerate(zip(_literature_links(True), LITERATURE, strict=True)):
        G = p["G"]
        I = np.diag(p["I"]).astype(float)
        if physical:
            I = _physical(k, I, base.d, base.a, base.alpha)
        links.append(
            base.with_(
                mass=p["m"],
                com=tuple(float(x) for x in p["r"]),
                inertia=tuple(tuple(float(x) for x in r) for r in I),
                armature=p["Jm"] * G * G,
                q_min=-2 * np.pi,
                q_max=2 * np.pi,
            )
        )
    return SerialArm(
        links, name="puma560_literature", base=dh_transform(0.0, SHOULDER_HEIGHT, 0.0, 0.0)
    )
