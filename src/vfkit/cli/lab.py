"""The lab's command: ``vfkit register`` (the tracker-to-robot registration: a pivot
calibration of the tracked stylus and a paired-point fit of the fiducials it touches, with a
real NDI tracker or a simulated lab), and the registration file's reader and the live
tracker that ``vfkit study --live --tracker ndi`` use."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ._common import _count, _out_file, _say, _seed

TYPE_CHECKING = False  # typing is not imported at run time: vfkit --help stays fast
if TYPE_CHECKING:
    from typing import Any

    from ._common import AddParser


def _registration(path: str) -> tuple[Any, Any]:
    """A tracker registration file: (T_tracker_robot (4, 4) m, tip_mm (3,))."""
    import numpy as np

    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        T = np.asarray(data["T_tracker_robot"], dtype=float)
        tip = np.asarray(data.get("tip_mm", [0.0, 0.0, 0.0]), dtype=float)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"--registration {path}: {e}") from None
    R = T[:3, :3] if T.shape == (4, 4) else None
    rigid = R is not None and np.allclose(R @ R.T, np.eye(3), atol=1e-6)
    if not (rigid and np.isfinite(T).all() and np.allclose(T[3], [0, 0, 0, 1])):
        raise ValueError(f"--registration {path}: T_tracker_robot must be a rigid 4x4 transform")
    if tip.shape != (3,) or not np.isfinite(tip).all():
        raise ValueError(f"--registration {path}: tip_mm must be [x, y, z]")
    return T, tip


def _live_tracker(a: argparse.Namespace) -> Any:
    """vfkit study --live's tracker thread: None for the simulated Vicra, else the NDI
    tracker of --rom, --tracker-port and --registration."""
    if a.tracker != "ndi":
        return None
    if not a.rom:
        raise ValueError("--tracker ndi needs --rom FILE.rom (the tool's NDI ROM file)")
    if not a.registration:
        raise ValueError(
            "--tracker ndi needs --registration FILE.json (vfkit register writes it): "
            '{"T_tracker_robot": 4x4 '
            '(the robot base in the tracker\'s frame, m), "tip_mm": [x, y, z] (the tool '
            "tip in the marker's frame)}; without it the tracker's positions are not in "
            "the robot's frame"
        )
    T, tip = _registration(a.registration)
    from vfkit.study.live import TrackerThread
    from vfkit.study.tracker import ndi_tracker

    return TrackerThread(ndi_tracker(a.rom, a.tracker_port), T, tip)


def _fiducials(path: str | None) -> Any:
    """The fiducials (n, 3) m in the robot frame: a CSV of x, y, z in mm (a header line
    allowed), or the default 8 corners of a 20 cm cube about the seed tasks' centre."""
    import numpy as np

    if path is None:
        from vfkit.scene import packaged_scene
        from vfkit.study.registration import fiducials

        return fiducials(np.asarray(packaged_scene().planes["table"].origin, dtype=float))
    try:  # utf-8-sig: a spreadsheet's "CSV UTF-8" starts with a byte-order mark
        lines = Path(path).read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"--fiducials {path}: {e}") from None
    rows = []
    for i, line in enumerate(lines, 1):
        cells = [c.strip() for c in line.split(",")]
        try:
            row = [float(c) for c in cells]
        except ValueError:
            row = []
        if not line.strip() or (i == 1 and not row):
            continue  # a blank line, or a first line that is not numbers: the header
        if len(row) != 3 or not np.isfinite(row).all():
            raise ValueError(f"--fiducials {path}, line {i}: need x, y, z in mm, got {line!r}")
        rows.append(row)
    if len(rows) < 3:
        raise ValueError(f"--fiducials {path}: a registration needs at least 3 fiducials")
    return np.array(rows) * 1e-3


def _cmd_register(a: argparse.Namespace) -> int:
    """vfkit register: pivot calibration and paired-point registration, written to --out."""
    import numpy as np

    from vfkit.study.lab import SimulatedLab, register_lab, write_registration

    out = _out_file(a.out, "--out")
    F = _fiducials(a.fiducials)
    say = _say(a.json)
    extra: dict = {}
    if a.tracker == "sim":
        lab = SimulatedLab(F, seed=a.seed)
        tracker = lab.tracker

        def wait(step: str, k: int | None) -> None:
            say("pivoting the stylus in the divot" if step == "pivot" else f"fiducial {k + 1}")
            lab.wait(step, k)

        extra["tracker"] = "simulated NDI Polaris Vicra (vfkit register --tracker sim)"
    else:
        if not a.rom:
            raise ValueError("--tracker ndi needs --rom FILE.rom (the stylus's NDI ROM file)")
        from vfkit.study.tracker import ndi_tracker

        tracker = ndi_tracker(a.rom, a.tracker_port)

        def wait(step: str, k: int | None) -> None:
            if step == "pivot":
                msg = (
                    "Put the stylus tip in a divot and pivot it about the tip (20-30 degrees "
                    f"every way) for the next {a.pivot_frames} frames. Press Enter to start."
                )
            else:
                x, y, z = (F[k] * 1e3).round(1)
                msg = f"Touch fiducial {k + 1} of {len(F)} ({x}, {y}, {z} mm) and press Enter."
            print(msg, file=sys.stderr, flush=True)
            input()

        extra["tracker"] = f"NDI tracker, ROM {a.rom}"
    from vfkit.scene import packaged_scene

    target = np.asarray(packaged_scene().planes["table"].origin, dtype=float)
    reg = register_lab(tracker, F, wait, target, a.pivot_frames, a.point_frames)
    if a.tracker == "sim":  # the truth is known: the registration's actual error
        T, Tt = reg.T_tracker_robot, lab.T_true
        err = (T[:3, :3] @ target + T[:3, 3]) - (Tt[:3, :3] @ target + Tt[:3, 3])
        extra["tre_true_mm"] = float(np.linalg.norm(err) * 1e3)
        extra["tip_error_mm"] = float(np.linalg.norm(reg.tip_mm - lab.tip_true))
    write_registration(out, reg, extra)
    if a.json:
        print(json.dumps({**reg.as_json(), **extra}))
        return 0
    print(
        f"pivot calibration: tip {np.round(reg.tip_mm, 2).tolist()} mm in the marker's frame, "
        f"RMS residual {reg.pivot_rms_mm:.3f} mm, standard error {reg.tip_se_mm:.3f} mm"
    )
    print(
        f"registration: {len(F)} fiducials, FRE {reg.fre_mm:.3f} mm, expected TRE at the task "
        f"{reg.tre_expected_mm:.3f} mm"
        + (f" (actual {extra['tre_true_mm']:.3f} mm)" if "tre_true_mm" in extra else "")
    )
    if reg.frames_missed:
        print(f"the tool was not seen in {reg.frames_missed} frames", file=sys.stderr)
    print(f"written: {out} (vfkit study --live --tracker ndi --registration {out})")
    return 0


def _add_register(sub: argparse._SubParsersAction) -> None:
    """vfkit register's parser."""
    rg = sub.add_parser(
        "register",
        help="register the tracker to the robot: pivot calibration and paired-point fit",
        description="Pivot-calibrate the tracked stylus, then fit the fiducials it touches "
        "(known in the robot's frame) to where the tracker sees its tip; writes the "
        "registration file that vfkit study --live --tracker ndi --registration reads, with "
        "the pivot's residual, the FRE and the expected TRE at the task.",
    )
    rg.add_argument("--out", required=True, metavar="REG.json", help="the registration file")
    rg.add_argument(
        "--tracker",
        choices=("sim", "ndi"),
        default="sim",
        help="sim: a simulated lab (a four-marker stylus, a hand, the Vicra; the default); "
        "ndi: a real NDI tracker through scikit-surgerynditracker, prompting each step",
    )
    rg.add_argument("--rom", default=None, metavar="FILE.rom", help="the stylus's NDI ROM file")
    rg.add_argument("--tracker-port", default=None, metavar="PORT", help="the tracker's port")
    rg.add_argument(
        "--fiducials",
        default=None,
        metavar="FILE.csv",
        help="the fiducials in the robot's frame, x,y,z in mm per line (default: the 8 "
        "corners of a 20 cm cube about the seed tasks' centre)",
    )
    rg.add_argument(
        "--pivot-frames", type=_count, default=200, help="frames while pivoting (200: 10 s)"
    )
    rg.add_argument("--point-frames", type=_count, default=20, help="frames per fiducial (20)")
    rg.add_argument("--seed", type=_seed, default=0, help="the simulated lab's seed (0)")
    rg.add_argument("--json", action="store_true", help="print the registration as JSON")
    rg.set_defaults(func=_cmd_register)


PARSERS: dict[str, AddParser] = {"register": _add_register}
