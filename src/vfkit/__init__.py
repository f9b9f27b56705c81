"""vfkit: virtual-fixture primitives and a simulated PUMA 560 station for shared control.

vfkit implements the system of the thesis *User-specified virtual fixtures for augmenting
human-robot interaction*: kinematic filters that shape an operator's commanded twist
(Chapter II), a PUMA 560 with a 1 kHz computed-torque controller and the seed's planner
subsystems (Chapter III), and the seed's three tasks, scored as its Chapter IV does.

Packages (SI units throughout: m, s, rad, N):

- :mod:`vfkit.geometry` -- planes, polyline curves with exact closest points, projectors.
- :mod:`vfkit.fixtures` -- the fixture laws (plane, curve, within a contour, point, line)
  and the extension API (:class:`~vfkit.fixtures.ProjectionFixture`, registration).
- :mod:`vfkit.robot` -- DH arms on Pinocchio, the seed's PUMA 560, closed-form and
  resolved-rates inverse kinematics, joint-space planning, URDF/MJCF export.
- :mod:`vfkit.control` -- the station controller: mode machine, computed torque, task space.
- :mod:`vfkit.sim` -- the MuJoCo plant: motors, brakes, encoders, potentiometers, F/T sensor.
- :mod:`vfkit.station` -- the loop that joins them, headless sessions, safety scenarios.
- :mod:`vfkit.scene` -- TOML scene files, validated.
- :mod:`vfkit.specify` -- user-specified fixtures: traces to contours, curved tissue.
- :mod:`vfkit.vision` -- the simulated camera: calibration, structured light, the pointer.
- :mod:`vfkit.experiments` -- the tasks on a dome phantom, the camera's run, breathing tissue.

Start with ``vfkit demo`` (or ``make run``), ``vfkit run --task curve``, or from Python::

    from vfkit.station import run_task
    print(run_task("curve", vf=True, seconds=5.0)["mean_dev_curve_mm"])

The user guide is in ``docs/guide`` (``make docs`` builds it with the API reference).
"""

import os as _os
import sys as _sys

__version__ = "0.1.0"

# MuJoCo picks its OpenGL back end when it is first imported. Without a display, the
# offscreen camera (vfkit.vision) needs EGL: choose it unless the user chose.
if (
    _sys.platform.startswith("linux")
    and not _os.environ.get("DISPLAY")
    and not _os.environ.get("WAYLAND_DISPLAY")
):
    _os.environ.setdefault("MUJOCO_GL", "egl")
