"""What the simulated camera sees: the dome phantom on its table, a calibration board, laser
dots, rendered offscreen by MuJoCo.

:class:`VisionScene` builds its own MuJoCo model (the tissue on a mocap body, so that it can
breathe; a chessboard on another, moved into view for calibration), renders RGB frames with
``mujoco.Renderer`` (``MUJOCO_GL=egl`` where there is no display; software rendering on
machines without a GPU, some 15–40 ms a frame) and casts laser rays with ``mj_ray`` against
the rendered geometry, so a dot lands where the beam meets the tissue. Laser dots are drawn
as small emissive discs lying on the surface (added to the frame's scene, not the model).
The robot is not in this scene: it occludes nothing.
"""

from __future__ import annotations

import math
import os

import numpy as np
from pydantic import Field

from vfkit._config import ConfigModel, Coord

#: Geom groups: the tissue and the table are what lasers hit; the board is for calibration.
TISSUE_GROUP, TABLE_GROUP, BOARD_GROUP = 1, 2, 3
RED = (1.0, 0.05, 0.05, 1.0)  # the structured-light grid's dots
GREEN = (0.1, 1.0, 0.1, 1.0)  # the surgeon's pointer
DIM_GREEN = (0.03, 0.10, 0.03, 1.0)  # the pointer flickering, partly occluded: too dim


class VisionConfig(ConfigModel):
    """The simulated camera, its rate, the phantom it looks at and the laser projector."""

    width: int = Field(640, ge=64, le=4096)  # px
    height: int = Field(480, ge=48, le=4096)  # px
    fovy: float = Field(25.0, gt=1.0, lt=170.0)  # degrees, vertical
    camera: tuple[Coord, Coord, Coord] = (0.25, -0.30, 0.35)  # m, from the tissue's top
    rate_hz: float = Field(15.0, gt=0.0, le=240.0)  # frames per simulated second
    top: tuple[Coord, Coord, Coord] = (0.52008, -0.1501, 0.40436)  # the dome's top (m)
    radius: float = Field(0.10, gt=0.01, le=1.0)  # the dome's sphere (m)
    cap_height: float = Field(0.025, gt=0.0, le=0.2)  # above the table (m)
    projector: tuple[Coord, Coord, Coord] = (-0.12, -0.33, 0.40)  # m, from the top
    grid: int = Field(9, ge=3, le=40)  # grid × grid laser rays
    grid_span: float = Field(0.075, gt=0.0, le=0.5)  # m across, at the top's height
    grid_angle: float = Field(20.0, ge=-90.0, le=90.0)  # degrees about the vertical
    dot_radius: float = Field(1.5e-3, gt=0.0, le=0.01)  # m, a laser dot on the tissue
    board_squares: tuple[int, int] = (9, 6)  # columns, rows of the chessboard
    board_square: float = Field(0.012, gt=0.0, le=0.1)  # m
    breathing_mm: float = Field(0.0, ge=0.0, le=20.0)  # the top's rise and fall (amplitude)
    breathing_hz: float = Field(0.25, ge=0.0, le=2.0)
    breathing_curvature: float = Field(0.03, ge=0.0, le=0.3)  # relative radius change


def _check_gl() -> None:
    """Refuse, with the fix, an OpenGL back end that cannot render here: MuJoCo chose it
    when first imported (vfkit chooses EGL on a machine without a display, if vfkit was
    imported before mujoco)."""
    import sys

    try:
        from mujoco.rendering.classic import gl_context

        chosen = getattr(gl_context, "GLContext", None)
        backend = getattr(chosen, "__module__", "") or ""
    except ImportError:  # another MuJoCo layout: let the renderer say what is wrong
        return
    headless = not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY")
    if sys.platform.startswith("linux") and headless and "glfw" in backend:
        raise RuntimeError(
            "the simulated camera renders offscreen and this machine has no display: set "
            "MUJOCO_GL=egl (or osmesa) before importing mujoco, or import vfkit first"
        )


def _look_at(pos: np.ndarray, target: np.ndarray) -> str:
    zb = pos - target
    zb /= np.linalg.norm(zb)
    x = np.cross([0.0, 0.0, 1.0], zb)
    x /= np.linalg.norm(x)
    y = np.cross(zb, x)
    return " ".join(f"{v:.9g}" for v in (*x, *y))


def _f(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.ravel(v))


class VisionScene:
    """The camera's world (see the module docstring). ``config``: :class:`VisionConfig`."""

    def __init__(self, config: VisionConfig | None = None) -> None:
        import mujoco

        _check_gl()
        self.config = c = config or VisionConfig()
        self.top0 = np.asarray(c.top, dtype=float)
        self.model = mujoco.MjModel.from_xml_string(self._xml())
        self.data = mujoco.MjData(self.model)
        self._tissue_body = self.model.body("tissue").mocapid[0]
        self._board_body = self.model.body("board").mocapid[0]
        self._tissue_geom = self.model.geom("tissue").id
        self.hide_board()
        self.set_tissue(0.0)
        self._renderer = None
        self._option = None
        self.frames = 0

    # ------------------------------------------------------------------ model
    def _xml(self) -> str:
        c = self.config
        top = self.top0
        cam = top + np.asarray(c.camera)
        table_z = top[2] - c.cap_height
        nx, ny = c.board_squares
        s = c.board_square
        hx, hy = 0.5 * nx * s + 0.01, 0.5 * ny * s + 0.01
        squares = []
        for i in range(nx):
            for j in range(ny):
                if (i + j) % 2 == 0:  # square (0, 0) is black
                    x = (i - 0.5 * (nx - 1)) * s
                    y = (j - 0.5 * (ny - 1)) * s
                    squares.append(
                        f'<geom type="box" pos="{_f([x, y, 0.0011])}" '
                        f'size="{_f([0.5 * s, 0.5 * s, 0.0001])}" rgba="0.02 0.02 0.02 1" '
                        f'group="{BOARD_GROUP}" contype="0" conaffinity="0"/>'
                    )
        return f"""<mujoco model="vfkit vision">
  <visual>
    <global offwidth="{max(c.width, 640)}" offheight="{max(c.height, 480)}"/>
    <quality shadowsize="0" offsamples="8"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0 0 0"/>
    <map znear="0.01" zfar="50"/>
  </visual>
  <asset><material name="matte" specular="0" shininess="0"/></asset>
  <worldbody>
    <light pos="{_f(top + [0.1, -0.1, 1.0])}" dir="0 0 -1" directional="true"
           diffuse="0.5 0.5 0.5" specular="0 0 0"/>
    <geom name="table" type="box" pos="{_f([top[0], top[1], table_z - 0.01])}"
          size="0.4 0.4 0.01" rgba="0.35 0.38 0.42 1" material="matte"
          group="{TABLE_GROUP}" contype="0" conaffinity="0"/>
    <body name="tissue" mocap="true" pos="{_f(top - [0, 0, c.radius])}">
      <geom name="tissue" type="sphere" size="{c.radius:.9g}" rgba="0.86 0.62 0.58 1"
            material="matte" group="{TISSUE_GROUP}" contype="0" conaffinity="0"/>
    </body>
    <body name="board" mocap="true" pos="0 0 -10">
      <geom type="box" pos="0 0 0" size="{_f([hx, hy, 0.001])}" rgba="0.97 0.97 0.97 1"
            material="matte" group="{BOARD_GROUP}" contype="0" conaffinity="0"/>
      {"".join(squares)}
    </body>
    <camera name="cam" pos="{_f(cam)}" xyaxes="{_look_at(cam, top)}" fovy="{c.fovy:.9g}"/>
  </worldbody>
</mujoco>"""

    # ------------------------------------------------------------- the tissue
    def tissue_state(self, t: float) -> tuple[np.ndarray, float]:
        """The breathing tissue at time t s: its sphere's centre (3,) m and radius (m). The
        top rises and falls by ``breathing_mm`` at ``breathing_hz`` while the curvature
        changes by ``breathing_curvature`` (relative radius)."""
        c = self.config
        ph = math.sin(2 * math.pi * c.breathing_hz * t)
        r = c.radius * (1.0 + c.breathing_curvature * ph)
        top = self.top0 + [0.0, 0.0, 1e-3 * c.breathing_mm * ph]
        return top - [0.0, 0.0, r], r

    def set_tissue(self, t: float) -> None:
        """Move the tissue to its state at time t (s); t = 0 is at rest (mid-breath)."""
        import mujoco

        center, r = self.tissue_state(t)
        self.data.mocap_pos[self._tissue_body] = center
        self.model.geom_size[self._tissue_geom, 0] = r
        self.model.geom_rbound[self._tissue_geom] = r
        mujoco.mj_forward(self.model, self.data)
        self.t = t

    def tissue_point(self, xy: np.ndarray, t: float | np.ndarray | None = None) -> np.ndarray:
        """Points on the tissue (n, 3) m over xy (n, 2) m relative to the top at rest, at
        time t s (one time, or one per point (n,); default: the tissue's now)."""
        c = self.config
        xy = np.atleast_2d(xy)
        tt = np.broadcast_to(np.asarray(self.t if t is None else t, dtype=float), len(xy))
        ph = np.sin(2 * math.pi * c.breathing_hz * tt)  # as tissue_state
        r = c.radius * (1.0 + c.breathing_curvature * ph)
        top = self.top0[2] + 1e-3 * c.breathing_mm * ph
        z = top - r + np.sqrt(np.maximum(r * r - np.sum(xy**2, axis=1), 0.0))
        return np.column_stack([self.top0[0] + xy[:, 0], self.top0[1] + xy[:, 1], z])

    # --------------------------------------------------------------- the board
    def hide_board(self) -> None:
        import mujoco

        self.data.mocap_pos[self._board_body] = [0.0, 0.0, -10.0]
        mujoco.mj_forward(self.model, self.data)

    def set_board(self, pos: np.ndarray, R: np.ndarray) -> None:
        """Place the chessboard: its centre pos (3,) m and orientation R (3, 3)."""
        import mujoco

        q = np.empty(4)
        mujoco.mju_mat2Quat(q, np.asarray(R, dtype=float).ravel())
        self.data.mocap_pos[self._board_body] = pos
        self.data.mocap_quat[self._board_body] = q
        mujoco.mj_forward(self.model, self.data)

    def board_corners(self, pos: np.ndarray | None = None, R: np.ndarray | None = None):
        """The board's inner corners: local (n, 3) m in OpenCV's row-major order, and, with
        a pose, in the robot frame. The corners lie on the black squares' top (1.2 mm)."""
        nx, ny = self.config.board_squares
        s = self.config.board_square
        ii, jj = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1))
        local = np.column_stack(
            [
                (ii.ravel() - 0.5 * (nx - 2)) * s,
                (jj.ravel() - 0.5 * (ny - 2)) * s,
                np.full(ii.size, 0.0012),
            ]
        )
        if pos is None:
            return local
        return local, np.asarray(pos) + local @ np.asarray(R).T

    # --------------------------------------------------------------- rendering
    def render(self, dots: list[tuple[np.ndarray, np.ndarray, tuple]] | None = None):
        """One RGB frame (height, width, 3) uint8 with laser ``dots`` (point (3,), surface
        normal (3,), rgba) drawn as emissive discs on the surface."""
        import mujoco

        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.config.height, self.config.width)
        r = self._renderer
        if self._option is None:
            self._option = mujoco.MjvOption()
            self._option.geomgroup[:] = 1  # the board's group too
        r.update_scene(self.data, camera="cam", scene_option=self._option)
        scn = r.scene
        mat = np.empty(9)
        quat = np.empty(4)
        for p, n, rgba in dots or ():
            if scn.ngeom >= scn.maxgeom:
                break
            mujoco.mju_quatZ2Vec(quat, np.asarray(n, dtype=float))
            mujoco.mju_quat2Mat(mat, quat)
            g = scn.geoms[scn.ngeom]
            mujoco.mjv_initGeom(
                g,
                mujoco.mjtGeom.mjGEOM_CYLINDER,
                np.array([self.config.dot_radius, 2e-5, 0.0]),
                np.asarray(p, dtype=float) + 5e-5 * np.asarray(n, dtype=float),
                mat,
                np.asarray(rgba, dtype=np.float32),
            )
            g.emission = 1.0
            scn.ngeom += 1
        self.frames += 1
        return r.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -------------------------------------------------------------- the lasers
    def cast(self, origin: np.ndarray, directions: np.ndarray):
        """Where laser rays from origin (3,) along directions (n, 3) meet the tissue or the
        table: hit points (n, 3) m (NaN: none) and surface normals (n, 3)."""
        import mujoco

        groups = np.zeros(6, dtype=np.uint8)
        groups[TISSUE_GROUP] = groups[TABLE_GROUP] = 1
        gid = np.zeros(1, dtype=np.int32)
        nrm = np.zeros(3)
        P = np.full((len(directions), 3), np.nan)
        N = np.full((len(directions), 3), np.nan)
        o = np.asarray(origin, dtype=float)
        for i, d in enumerate(np.asarray(directions, dtype=float)):
            u = d / np.linalg.norm(d)
            x = mujoco.mj_ray(self.model, self.data, o, u, groups, 1, -1, gid, nrm)
            if x >= 0:
                P[i] = o + x * u
                N[i] = nrm
        return P, N

    def projector_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """The structured-light projector: its origin (3,) m and its grid × grid unit ray
        directions (n, 3), aimed at a square grid of ``grid_span`` at mid-cap height under the top,
        turned by ``grid_angle`` (so that no two rays share an epipolar line)."""
        c = self.config
        o = self.top0 + np.asarray(c.projector)
        k = np.linspace(-0.5, 0.5, c.grid) * c.grid_span
        gx, gy = np.meshgrid(k, k)
        a = math.radians(c.grid_angle)
        x = math.cos(a) * gx - math.sin(a) * gy
        y = math.sin(a) * gx + math.cos(a) * gy
        aim = self.top0 - [0.0, 0.0, 0.5 * c.cap_height]  # the grid's centre: mid-cap
        targets = aim + np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
        d = targets - o
        return o, d / np.linalg.norm(d, axis=1, keepdims=True)
