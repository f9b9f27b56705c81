"""The simulated PUMA 560: a MuJoCo plant built from the same model as ``vfkit.robot``.

The plant is torque driven (motors saturate at the literature's peak torques), has joint
damping and Coulomb friction, brakes on joints whose motor is disabled (a stiff lock that
slips above the brake torque), and
a stylus tool on a wrist force/torque sensor. A controller reads it only through
:meth:`PumaPlant.read` — quantised incremental encoders, noisy absolute potentiometers and
the F/T sensor — never through the simulator's state; :meth:`truth` is for scoring and tests.

Contacts: the stylus tip (contype 1, conaffinity 2) and the phantom (contype 2, conaffinity
1 | 4) touch each other as before; the arm's link geoms (contype 4, conaffinity 0, from
:func:`vfkit.robot.export.to_mjcf`) touch only the phantom, never each other nor the tip, so
a link pressed into the phantom meets it physically and :meth:`PumaPlant.link_contacts`
reports it. Link 1 (pedestal and column) is excluded from world contacts: it lies on joint
1's fixed axis, so the arm cannot move it into anything, and an infinite plane phantom cuts
it wherever the table is.
"""

from __future__ import annotations

from typing import Annotated, Literal

import mujoco
import numpy as np
from pydantic import Field, field_validator, model_validator

from vfkit._config import ConfigModel, Coord
from vfkit._jit import entry, jit
from vfkit.robot import Sensors, SerialArm, puma560
from vfkit.robot.export import LINK_CONTYPE, to_mjcf
from vfkit.robot.puma import LITERATURE

#: Most vertices a mesh phantom may have (faces: twice this).
MAX_MESH = 200_000
HalfSize = Annotated[float, Field(gt=0.0, le=100.0)]
Index = Annotated[int, Field(ge=0)]
Brake = Annotated[float, Field(ge=0.0, le=1e4)]


class PlanePhantom(ConfigModel):
    """A flat rigid surface (a table or tissue phantom) the tool can touch."""

    kind: Literal["plane"] = "plane"
    center: tuple[Coord, Coord, Coord]
    normal: tuple[Coord, Coord, Coord] = (0.0, 0.0, 1.0)
    size: float = Field(0.3, gt=0.0, le=100.0)  # half-width (m)

    @field_validator("normal")
    @classmethod
    def _nonzero(cls, v):
        if not np.linalg.norm(v) > 0:
            raise ValueError("normal must be a non-zero vector")
        return v


class BoxPhantom(ConfigModel):
    """A rigid box the tool can touch."""

    kind: Literal["box"] = "box"
    center: tuple[Coord, Coord, Coord]
    half_size: tuple[HalfSize, HalfSize, HalfSize]  # m


class DomePhantom(ConfigModel):
    """A curved rigid phantom: the cap of a sphere of ``radius`` (m) whose top is ``top``
    (a sphere geom centred ``radius`` below it; the table, if any, hides the rest)."""

    kind: Literal["dome"] = "dome"
    top: tuple[Coord, Coord, Coord]
    radius: float = Field(0.10, gt=0.0, le=10.0)

    @property
    def center(self) -> np.ndarray:
        return np.asarray(self.top, dtype=float) - [0.0, 0.0, self.radius]


class MeshPhantom(ConfigModel):
    """A rigid triangle mesh (vertices in m, faces as vertex indices)."""

    kind: Literal["mesh"] = "mesh"
    vertices: Annotated[list[tuple[Coord, Coord, Coord]], Field(min_length=4, max_length=MAX_MESH)]
    faces: Annotated[list[tuple[Index, Index, Index]], Field(min_length=4, max_length=2 * MAX_MESH)]

    @model_validator(mode="after")
    def _faces_index_vertices(self) -> MeshPhantom:
        n = len(self.vertices)
        bad = next((f for f in self.faces if max(f) >= n), None)
        if bad is not None:
            raise ValueError(f"face {list(bad)} names a vertex beyond the {n} given")
        return self


class PlantConfig(ConfigModel):
    """Simulation settings (SI units)."""

    timestep: float = Field(1e-3, gt=0.0, le=0.01)
    tool_length: float = Field(0.10, ge=0.0, le=1.0)  # flange to stylus tip (m)
    tool_mass: float = Field(0.05, gt=0.0, le=20.0)  # kg
    tool_radius: float = Field(0.003, gt=0.0, le=0.05)  # tip sphere radius (m)
    encoder_counts: int = Field(1000, ge=1, le=10**8)  # counts per motor revolution (quadrature)
    pot_noise: float = Field(2e-3, ge=0.0, le=1.0)  # potentiometer noise σ (rad)
    ft_noise: float = Field(
        0.05, ge=0.0, le=100.0
    )  # F/T force noise σ (N); torque noise σ/10 (N m)
    brake_torque: tuple[Brake, Brake, Brake, Brake, Brake, Brake] = (
        150.0,
        250.0,
        120.0,
        30.0,
        30.0,
        30.0,
    )  # N m
    brake_engage_time: float = Field(
        0.03, gt=0.0, le=1.0
    )  # s for an engaging brake to reach full torque
    # joint friction: "asymmetric" = the literature's Coulomb values (τ+ moving forward, τ−
    # backward; MuJoCo's frictionloss carries their mean, an applied torque the difference),
    # "symmetric" = the mean magnitude in both directions
    friction: Literal["asymmetric", "symmetric"] = "asymmetric"
    friction_speed: float = Field(0.01, gt=0.0, le=1.0)  # rad/s over which the bias builds
    phantom: (
        Annotated[
            PlanePhantom | BoxPhantom | DomePhantom | MeshPhantom, Field(discriminator="kind")
        ]
        | None
    ) = None  # in TOML a table with kind = "plane" | "box" | "dome" | "mesh"
    seed: int = Field(0, ge=0)


#: MuJoCo contact bits: tip and phantom as before, the phantom also touched by the links.
TIP_CONTYPE, TIP_CONAFFINITY = 1, 2
PHANTOM_CONTYPE, PHANTOM_CONAFFINITY = 2, 1 | LINK_CONTYPE


def tool_inertia(config: PlantConfig) -> tuple[float, np.ndarray, np.ndarray]:
    """The stylus as a rigid body on the flange: mass (kg), centre of mass (3,) m and
    inertia (3, 3) kg m² about it, in the flange frame (DH frame 6, z along the stylus).
    The plant simulates exactly this body; the controller's model carries the same."""
    m, L, r = config.tool_mass, config.tool_length, config.tool_radius
    I_perp = m * (L * L / 12.0 + r * r / 4.0) + 1e-8  # solid rod about its centre
    I_axis = m * r * r / 2.0 + 1e-8
    return m, np.array([0.0, 0.0, L / 2.0]), np.diag([I_perp, I_perp, I_axis])


class PumaPlant:
    """MuJoCo PUMA 560 with a stylus tool, sensors and an optional phantom surface."""

    def __init__(
        self,
        config: PlantConfig | None = None,
        arm: SerialArm | None = None,
        q0: np.ndarray | None = None,
    ) -> None:
        self.config = cfg = config or PlantConfig()
        self.arm = arm or puma560()
        self.model = mujoco.MjModel.from_xml_string(self._xml())
        self.data = mujoco.MjData(self.model)
        self.n = self.model.nu
        self._rng = np.random.default_rng(cfg.seed)
        self._tool = self.model.body("tool").id
        self._tip = self.model.site("tip").id
        self._tip_geom = self.model.geom("tip").id
        # geom id → link body name, for the arm's link geoms (contype LINK_CONTYPE)
        self._link_geoms = {
            g: self.model.body(int(self.model.geom_bodyid[g])).name
            for g in range(self.model.ngeom)
            if self.model.geom_contype[g] == LINK_CONTYPE
        }
        brake = np.asarray(cfg.brake_torque, dtype=float)
        if brake.shape != (self.n,):
            raise ValueError(f"brake_torque needs {self.n} values, got {brake.size}")
        n = self.n
        # the step's and the sensors' arrays packed into one buffer each (one argument to
        # the compiled code instead of a dozen), named views bound by _bind_views
        self._B = np.zeros(6 * n + 2)
        self._S = np.zeros(4 * n + 8)
        self._bind_views()
        self._brake[:] = brake
        self._S[-2:] = self.model.sensor("ft_force").adr[0], self.model.sensor("ft_torque").adr[0]
        G = np.array([abs(p["G"]) for p in LITERATURE])[:n]
        self.counts_per_rad[:] = cfg.encoder_counts * G / (2 * np.pi)  # motor-side encoders
        self.brakes = np.ones(n, dtype=bool)
        coul = self.arm.coulomb[:n]
        # asymmetric Coulomb friction τ_f(q̇) = m sgn q̇ + b |sgn q̇|: frictionloss is m (the
        # mean of |τ+| and |τ−|, in the MJCF), the bias b = (τ+ + τ−)/2 is applied here
        if cfg.friction == "asymmetric":
            self._fric_bias[:] = 0.5 * (coul[:, 0] + coul[:, 1])
        # brake lock: ~50 Hz on the reflected motor inertia, well damped, slips at the limit
        inertia = self.model.dof_armature[:n] + 1e-3
        w = 2 * np.pi * 50.0
        self._brake_k[:] = w * w * inertia
        self._brake_d[:] = 2 * 0.8 * w * inertia
        q_start = np.zeros(n) if q0 is None else np.asarray(q0, dtype=float)
        self.data.qpos[:] = q_start
        self._lock[:] = q_start
        self._engage[:] = 1.0  # brakes start fully engaged (arm power off)
        mujoco.mj_forward(self.model, self.data)
        self._q_power_on[:] = q_start
        self._noise_block = 1024
        self._noise_i = self._noise_block
        self._noise = np.zeros((self._noise_block, n + 6))  # potentiometers, then F/T
        self._push: tuple[np.ndarray, np.ndarray] | None = None
        self._B[6 * n :] = cfg.timestep / cfg.brake_engage_time, cfg.friction_speed
        self._bind_entries()

    def _bind_entries(self) -> None:
        """The step's and the sensors' compiled code, called straight (:func:`vfkit._jit.entry`)
        on the plant's own views, whose types never change."""
        q, qd, B, S = self._qpos, self._qvel, self._B, self._S
        _applied_torque(q, qd, self.brakes, B.copy(), np.zeros_like(self._qfrc))
        self._applied = entry(_applied_torque, q, qd, self.brakes, B, self._qfrc)
        _read_sensors(q, self._sensordata, S.copy(), self._noise, 0)
        self._read = entry(_read_sensors, q, self._sensordata, S, self._noise, 0)

    def _bind_views(self) -> None:
        """The tick's views of MuJoCo's buffers (allocated once with the data: each property
        access would build a new array); bound again when the plant is copied."""
        d = self.data
        self._qpos, self._qvel = d.qpos[: self.n], d.qvel[: self.n]
        self._ctrl, self._qfrc, self._sensordata = d.ctrl, d.qfrc_applied, d.sensordata
        #: The true tool tip (3,) m as MuJoCo holds it: a view that every step updates, for
        #: per-tick readers (an operator model, a scorer); read it, copy it to keep it.
        self.tip_view = d.site_xpos[self._tip]
        #: The true tool rotation, row-major (9,), the same kind of view.
        self.tip_rotation_view = d.site_xmat[self._tip]
        n, B, S = self.n, self._B, self._S
        # B: the brakes' lock, stiffness, damping, torque and engagement, the friction bias
        # (n each), the engagement step and the friction speed (see _applied_torque)
        self._lock, self._brake_k, self._brake_d = B[:n], B[n : 2 * n], B[2 * n : 3 * n]
        self._brake, self._engage, self._fric_bias = (
            B[3 * n : 4 * n],
            B[4 * n : 5 * n],
            B[5 * n : 6 * n],
        )
        # S: the power-on pose, counts per rad, encoders, potentiometers (n each), the F/T
        # reading (6) and the F/T sensors' addresses in sensordata (see _read_sensors)
        self._q_power_on, self.counts_per_rad = S[:n], S[n : 2 * n]
        self._enc, self._pot, self._ft = S[2 * n : 3 * n], S[3 * n : 4 * n], S[4 * n : 4 * n + 6]
        self._sensors = Sensors(float(d.time), self._enc, self._pot, self._ft)

    def __getstate__(self) -> dict:
        """A copy's state without the bound compiled entries (bound again on arrival)."""
        state = dict(self.__dict__)
        state.pop("_applied", None)
        state.pop("_read", None)
        return state

    def __setstate__(self, state: dict) -> None:
        """A copy (``copy.deepcopy``, pickle) views its own data, not the original's."""
        self.__dict__.update(state)
        self._bind_views()
        self._bind_entries()

    # ----------------------------------------------------------------- model
    def _xml(self) -> str:
        c = self.config
        L, r = c.tool_length, c.tool_radius
        # tool body on the flange: the force/torque sensor measures what it transmits
        _, com, I = tool_inertia(c)
        flange = (
            f'<body name="tool"><inertial pos="{_f(com)}" mass="{c.tool_mass:.9g}" '
            f'diaginertia="{_f(np.diag(I))}"/>'
            f'<site name="ft" pos="0 0 0" size="0.004"/>'
            f'<geom name="stylus" type="capsule" fromto="0 0 0 0 0 {max(L - r, 1e-4):.6g}" '
            f'size="{r * 0.6:.6g}" contype="0" conaffinity="0" rgba="0.7 0.7 0.75 1"/>'
            f'<geom name="tip" type="sphere" pos="0 0 {L:.6g}" size="{r:.6g}" '
            f'contype="{TIP_CONTYPE}" conaffinity="{TIP_CONAFFINITY}" '
            'friction="0.3 0.005 0.0001" rgba="0.9 0.2 0.2 1"/>'
            f'<site name="tip" pos="0 0 {L:.6g}" size="0.002"/></body>'
        )
        world, asset = self._phantom_xml()
        extra = asset + (
            '<contact><exclude body1="world" body2="link1"/></contact>'
            "<sensor>"
            '<force name="ft_force" site="ft"/><torque name="ft_torque" site="ft"/>'
            "</sensor>"
        )
        return to_mjcf(
            self.arm, timestep=c.timestep, flange_xml=flange, world_xml=world, extra_xml=extra
        )

    def _phantom_xml(self) -> tuple[str, str]:
        ph = self.config.phantom
        if ph is None:
            return "", ""
        common = (
            f'contype="{PHANTOM_CONTYPE}" conaffinity="{PHANTOM_CONAFFINITY}" '
            'solref="0.002 1" rgba="0.85 0.6 0.55 1"'
        )
        if isinstance(ph, PlanePhantom):
            n = np.asarray(ph.normal, float)
            n /= np.linalg.norm(n)
            q = np.empty(4)
            mujoco.mju_quatZ2Vec(q, n)
            return (
                f'<geom name="phantom" type="plane" pos="{_f(ph.center)}" quat="{_f(q)}" '
                f'size="{ph.size:.6g} {ph.size:.6g} 0.01" {common}/>'
            ), ""
        if isinstance(ph, DomePhantom):
            return (
                f'<geom name="phantom" type="sphere" pos="{_f(ph.center)}" '
                f'size="{ph.radius:.6g}" {common}/>'
            ), ""
        if isinstance(ph, BoxPhantom):
            return (
                f'<geom name="phantom" type="box" pos="{_f(ph.center)}" '
                f'size="{_f(ph.half_size)}" {common}/>'
            ), ""
        asset = (
            f'<asset><mesh name="phantom_mesh" vertex="{_f(np.ravel(ph.vertices))}" '
            f'face="{" ".join(str(i) for i in np.ravel(ph.faces))}"/></asset>'
        )
        return f'<geom name="phantom" type="mesh" mesh="phantom_mesh" {common}/>', asset

    # ------------------------------------------------------------- stepping
    @property
    def t(self) -> float:
        return float(self.data.time)

    def step(self, tau: np.ndarray) -> None:
        """Apply joint torques (6,) N m (saturated at ±tau_max) for one timestep."""
        self._ctrl[:] = tau
        if self._push is not None:
            self._apply_push()
        self._applied(self._qpos, self._qvel, self.brakes, self._B, self._qfrc)
        mujoco.mj_step(self.model, self.data)

    def set_brakes(self, engaged: np.ndarray) -> None:
        """Engage (True) or release each joint's brake; the controller ties them to motors.

        An engaging brake locks the joint where it is."""
        new = np.asarray(engaged, dtype=bool) & ~self.brakes
        self._lock[new] = self.data.qpos[: self.n][new]
        self._engage[new] = 0.0
        self.brakes[:] = engaged

    def push(self, force: np.ndarray, torque: np.ndarray | None = None) -> None:
        """Apply an external force (3,) N (and torque, N m) at the tool tip, world frame,
        until changed: a hand pushing the tool."""
        f = np.array(force, dtype=float).reshape(3)
        m = np.zeros(3) if torque is None else np.array(torque, dtype=float).reshape(3)
        self._push = None if not (f.any() or m.any()) else (f, m)
        self._apply_push()

    @property
    def pushing(self) -> bool:
        """True while an external force or torque (:meth:`push`) acts on the tool."""
        return self._push is not None

    def _apply_push(self) -> None:
        # xfrc_applied acts at the body's centre of mass: move the tip force there (again
        # every step, as the tool moves)
        if self._push is None:
            self.data.xfrc_applied[self._tool] = 0.0
            return
        f, m = self._push
        lever = self.data.site_xpos[self._tip] - self.data.xipos[self._tool]
        self.data.xfrc_applied[self._tool, :3] = f
        self.data.xfrc_applied[self._tool, 3:] = m + np.cross(lever, f)

    # ---------------------------------------------------------------- sensors
    def read(self) -> Sensors:
        """Sensor readings of this tick (the only input a controller gets).

        The readings and their arrays are the plant's, overwritten by the next call: copy to
        keep.
        """
        i = self._noise_i
        if i >= self._noise_block:  # noise drawn in blocks: cheap per tick
            cfg, n = self.config, self.n
            m = self._noise_block
            self._noise[:, :n] = self._rng.normal(scale=cfg.pot_noise, size=(m, n))
            sig = np.array([cfg.ft_noise] * 3 + [cfg.ft_noise / 10] * 3)
            self._noise[:, n:] = self._rng.normal(size=(m, 6)) * sig
            i = 0
        self._noise_i = i + 1
        self._read(self._qpos, self._sensordata, self._S, self._noise, i)
        s = self._sensors
        s.t = float(self.data.time)
        return s

    def tip(self) -> np.ndarray:
        """True tool-tip position (3,) m (what a person or a tracker sees)."""
        return self.data.site_xpos[self._tip].copy()

    def truth(self) -> dict[str, np.ndarray]:
        """Ground truth for scoring and tests: q, q̇, tool-tip position and rotation."""
        d = self.data
        return dict(
            q=d.qpos[: self.n].copy(),
            qd=d.qvel[: self.n].copy(),
            tip=d.site_xpos[self._tip].copy(),
            R_tip=d.site_xmat[self._tip].reshape(3, 3).copy(),
        )

    def warnings(self) -> dict[str, int]:
        """MuJoCo's warning counters that are non-zero (e.g. ``mjWARN_BADCTRL``).

        Link contact is not a simulator warning: see :attr:`link_in_contact`."""
        out = {}
        for name, w in mujoco.mjtWarning.__members__.items():
            if name != "mjNWARNING" and self.data.warning[int(w)].number:
                out[name] = int(self.data.warning[int(w)].number)
        return out

    def contact_force(self) -> float:
        """Normal force (N) between the tool tip and the phantom, 0 without contact."""
        total = 0.0
        f6 = np.zeros(6)
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            if self._tip_geom in (c.geom1, c.geom2):
                mujoco.mj_contactForce(self.model, self.data, i, f6)
                total += abs(f6[0])
        return total

    def link_contacts(self) -> list[str]:
        """Names (``"link{i}"``, sorted) of the arm's links touching the phantom now."""
        found = set()
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            if c.exclude:  # in the margin gap, not touching
                continue
            for g in (c.geom1, c.geom2):
                if g in self._link_geoms:
                    found.add(self._link_geoms[g])
        return sorted(found, key=lambda s: (len(s), s))

    def link_contact_force(self) -> float:
        """Total normal force (N) between the arm's links and the phantom, 0 without."""
        total = 0.0
        f6 = np.zeros(6)
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            if not c.exclude and (c.geom1 in self._link_geoms or c.geom2 in self._link_geoms):
                mujoco.mj_contactForce(self.model, self.data, i, f6)
                total += abs(f6[0])
        return total

    @property
    def link_in_contact(self) -> bool:
        """True while any link of the arm (not the tool) touches the phantom."""
        return bool(self.link_contacts())


@jit
def _applied_torque(q, qd, on, B, out):
    """Joint torques the plant applies besides the motors: on a braked joint a stiff damped
    lock, saturating (slipping) at the brake torque, which builds up over the engagement
    time (``engage`` 0 → 1 by ``step``); on a free joint the asymmetric part of Coulomb
    friction, −b min(1, |q̇|/v_s). ``B`` holds lock, k, d, limit, engage and bias (n each),
    then step and v_s."""
    n = on.shape[0]
    lock, k, d, limit = B[:n], B[n : 2 * n], B[2 * n : 3 * n], B[3 * n : 4 * n]
    engage, bias, step, vs = B[4 * n : 5 * n], B[5 * n : 6 * n], B[6 * n], B[6 * n + 1]
    for i in range(n):
        if not on[i]:
            out[i] = -bias[i] * min(1.0, abs(qd[i]) / vs)
        else:
            e = min(1.0, engage[i] + step)
            engage[i] = e
            lim = limit[i] * e
            t = -k[i] * (q[i] - lock[i]) - d[i] * qd[i]
            if t > lim:
                t = lim
                lock[i] = q[i] + lim / k[i]  # slipping drags the lock along
            elif t < -lim:
                t = -lim
                lock[i] = q[i] - lim / k[i]
            out[i] = t


@jit
def _read_sensors(q, sensordata, S, noise, k):
    """One tick's readings into ``S`` (the power-on pose q0, counts per rad, then encoders,
    potentiometers, F/T, then the F/T sensors' addresses); ``noise`` (m, n + 6) is the
    noise block (potentiometers, then F/T), ``k`` this tick's row."""
    n = q.shape[0]
    q0, cpr, enc, pot = S[:n], S[n : 2 * n], S[2 * n : 3 * n], S[3 * n : 4 * n]
    ft = S[4 * n : 4 * n + 6]
    adr_f, adr_m = int(S[4 * n + 6]), int(S[4 * n + 7])
    for i in range(n):
        enc[i] = np.round((q[i] - q0[i]) * cpr[i]) / cpr[i]  # quantised incremental encoder
        pot[i] = q[i] + noise[k, i]  # noisy absolute potentiometer
    for j in range(3):
        ft[j] = sensordata[adr_f + j] + noise[k, n + j]
        ft[3 + j] = sensordata[adr_m + j] + noise[k, n + 3 + j]


def _f(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.ravel(v))
