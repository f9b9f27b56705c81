"""The station's set-up: the arm and start pose (:mod:`vfkit.sim.rig`) and the browser
handle's master link."""

from __future__ import annotations

# the arm and its start pose live with the plant (the network process and the experiments
# below the station need them); the station's names for them stay these
from vfkit.sim.rig import Q_START, TOOL_LENGTH, station_arm

__all__ = [
    "PAGE_HOLD",
    "PAGE_MAX_STEP",
    "PAGE_TIMEOUT",
    "Q_START",
    "TOOL_LENGTH",
    "page_master",
    "station_arm",
]

#: The browser handle's master link (s): it holds (zero twist) from :data:`PAGE_HOLD` without
#: a sample and trips the watchdog after :data:`PAGE_TIMEOUT`. The page's heartbeat is the
#: page process's, a Python web server sharing the CPU with the browser's software WebGL: on
#: two loaded cores it came 0.6-0.8 s late a few times a minute while the operator's tab kept
#: answering its pings (``vfkit soak --page``, docs/benchmarks.md). The operator really gone
#: is seen sooner: a closed tab ends its engagement at once, a tab that stops answering is
#: withheld after the page's liveness bound (1 s), and the arm never moves without a sample.
PAGE_HOLD, PAGE_TIMEOUT = 0.25, 1.0
#: The largest engaged step (m) between two of the browser handle's samples: its gizmo reports
#: at the renderer's frame rate, which under software WebGL is 1-7 frames/s and stalls up to
#: a second on a loaded machine, so a hand at 50-100 mm/s moves it 50-100 mm between two
#: reports (seen under load: 53-68 mm in one step, tripping the default 50 mm). The link
#: spreads an accepted step at its command speed (0.2 m/s), and the speed screen (3 m/s)
#: still trips a teleport.
PAGE_MAX_STEP = 0.10


def page_master(timeout: float | None = None, **settings):
    """The master link's settings for the browser handle: the handle is drawn in the
    robot's frame (R = I), :data:`PAGE_HOLD` and ``timeout`` (default :data:`PAGE_TIMEOUT`;
    no hold stage when it is not above :data:`PAGE_HOLD`), steps up to :data:`PAGE_MAX_STEP`;
    ``settings``: other
    :class:`~vfkit.teleop.MasterConfig` fields (scale, force_max, ...)."""
    from vfkit.teleop import MasterConfig

    timeout = PAGE_TIMEOUT if timeout is None else timeout
    identity = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    settings.setdefault("max_step", PAGE_MAX_STEP)
    return MasterConfig(
        timeout=timeout,
        hold_after=PAGE_HOLD if PAGE_HOLD < timeout else None,
        R_master_to_robot=identity,
        **settings,
    )
