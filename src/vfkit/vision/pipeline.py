"""The vision pipeline of the seed's Figure V.1, in simulation.

1. **Calibration** (:func:`calibrate`): the chessboard is rendered at ``views`` poses in
   the camera's view; ``cv2.findChessboardCorners`` + ``cornerSubPix`` find its corners and
   ``cv2.calibrateCamera`` the intrinsics. The extrinsics to the robot come from one more view
   of the board lying at a pose measured in the robot frame (its four outer corners touched
   with the stylus, ``touch_noise`` m each, the pose fitted to them) through
   ``cv2.solvePnP``. A board seen upside down (its corners listed from the other end) is
   recognised by the colour of its first square.
2. **Structured light** (:func:`register`): the projector's grid of laser rays lands on the
   tissue (``mj_ray``), the frame is rendered, the red dots are segmented (HSV threshold,
   connected components, intensity-weighted centroids), each dot is matched to its ray (the
   ray's image segment over the working depth, an assignment by ``linear_sum_assignment``)
   and triangulated with it (the midpoint of the camera ray and the laser ray), and a quadric
   is fitted to the points (:class:`vfkit.geometry.surface.QuadricSurface`).
3. **The pointer** (:class:`PointerTracker`): the surgeon's green dot moves along the drawn
   path; each frame it is segmented by colour, and tracked by pyramidal Lucas–Kanade optical
   flow (``cv2.calcOpticalFlowPyrLK``) from the last frame, which bridges frames where the
   colour finds nothing and picks the right blob when it finds several. The pixel's ray
   meets the registered surface (:meth:`QuadricSurface.intersect_ray`): one trace point.
   The trace becomes a contour on the surface by
   :func:`vfkit.specify.surface.trace_to_surface_contour`.

Everything runs at the camera's rate in simulated time (``VisionConfig.rate_hz``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from vfkit.geometry.surface import QuadricSurface
from vfkit.vision.camera import CameraModel
from vfkit.vision.scene import DIM_GREEN, GREEN, RED, VisionScene


class VisionError(RuntimeError):
    """A step of the pipeline that could not be done (no board found, too few dots, ...)."""


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# --------------------------------------------------------------------------- calibration


def _gray(img: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


def find_corners(scene: VisionScene, img: np.ndarray) -> np.ndarray | None:
    """The board's inner corners (n, 2) px, sub-pixel, or None if it is not found."""
    import cv2

    nx, ny = scene.config.board_squares
    g = _gray(img)
    ok, c = cv2.findChessboardCorners(
        g, (nx - 1, ny - 1), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    c = cv2.cornerSubPix(g, c, (5, 5), (-1, -1), crit)
    return c.reshape(-1, 2)


def _orient(scene: VisionScene, img: np.ndarray, corners: np.ndarray, K, dist) -> np.ndarray:
    """The corners in the board's own order. The detector may list the grid from any of
    its corners: each relabelling of the grid (reversed rows, columns, both) is tried, those
    that put the board's printed side away from the camera (a mirror) or fit no pose are
    dropped, and the one whose first square (black on the board) looks dark is kept."""
    import cv2

    nx, ny = scene.config.board_squares
    local = scene.board_corners()
    s = scene.config.board_square
    G = corners.reshape(ny - 1, nx - 1, 2)
    gray = _gray(img)
    best, best_rms = None, np.inf
    for cand in (G, G[::-1, ::-1], G[::-1, :], G[:, ::-1]):
        c = np.ascontiguousarray(cand.reshape(-1, 2))
        ok, rvec, tvec = cv2.solvePnP(local, c, K, dist)
        if not ok:
            continue
        Rb, _ = cv2.Rodrigues(rvec)
        if Rb[:, 2] @ tvec.ravel() >= 0.0:  # the board seen from behind: a mirror labelling
            continue
        proj, _ = cv2.projectPoints(local, rvec, tvec, K, dist)
        rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - c) ** 2, axis=1))))
        first = local[0] + [-0.5 * s, -0.5 * s, 0.0]  # the centre of square (0, 0): black
        uv, _ = cv2.projectPoints(first[None], rvec, tvec, K, dist)
        u, v = np.clip(np.round(uv.ravel()).astype(int), 0, [img.shape[1] - 1, img.shape[0] - 1])
        if rms < 1.0 and gray[v, u] < 100 and rms < best_rms:
            best, best_rms = c, rms
    if best is None:
        raise VisionError("the board's orientation could not be told from its squares")
    return best


@dataclass
class Calibration:
    """The calibrated camera and what it was calibrated from."""

    camera: CameraModel
    views: int  # board views used for the intrinsics
    rms_px: float  # cv2.calibrateCamera's reprojection RMS
    extrinsic_rms_px: float  # the robot-frame view's reprojection RMS
    seconds: float  # wall time


def board_poses(scene: VisionScene, n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """n board poses for the intrinsics, as a person would hold it: between the camera and
    the tissue, spread over the image and in depth, facing the camera, tilted up to 45° and
    turned about its normal."""
    rng = np.random.default_rng(seed)
    cam_dir = np.asarray(scene.config.camera) / np.linalg.norm(scene.config.camera)
    x = np.cross([0.0, 0.0, 1.0], cam_dir)
    x /= np.linalg.norm(x)
    y = np.cross(cam_dir, x)
    R0 = np.column_stack([x, y, cam_dir])  # facing the camera
    dist = float(np.linalg.norm(scene.config.camera))
    half = math.tan(math.radians(scene.config.fovy) / 2)
    out = []
    for _ in range(n):
        d = rng.uniform(0.03, 0.15)  # towards the camera from the tissue's top
        reach = (dist - d) * half  # the half-height of the view at that depth
        lat = rng.uniform(-1, 1, 2) * [0.55 * reach * 4 / 3, 0.55 * reach]
        pos = scene.top0 + d * cam_dir + lat[0] * x + lat[1] * y
        R = (
            R0
            @ _rx(rng.uniform(-0.8, 0.8))
            @ _ry(rng.uniform(-0.8, 0.8))
            @ _rz(rng.uniform(-0.5, 0.5))
        )
        out.append((pos, R))
    return out


def _kabsch(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t with B ≈ A Rᵀ + t (least squares)."""
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cb - R @ ca


def calibrate(
    scene: VisionScene, views: int = 20, seed: int = 0, touch_noise: float = 1e-4
) -> Calibration:
    """Calibrate the camera from rendered board images (see the module docstring)."""
    import cv2

    t0 = time.perf_counter()
    local = scene.board_corners()
    flat = local * [1.0, 1.0, 0.0]  # the corners' own plane: z = 0 for a planar rig
    obj, img_pts = [], []
    size = (scene.config.width, scene.config.height)
    for pos, R in board_poses(scene, views * 3, seed):
        scene.set_board(pos, R)
        img = scene.render()
        c = find_corners(scene, img)
        if c is None:
            continue
        obj.append(flat.astype(np.float32))
        img_pts.append(c.astype(np.float32))
        if len(obj) == views:
            break
    if len(obj) < 4:
        scene.hide_board()
        raise VisionError(f"the board was found in {len(obj)} views; calibration needs 4")
    rms, K, dist, _, _ = cv2.calibrateCamera(
        obj, img_pts, size, None, None, flags=cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    )
    # the extrinsics: the board lying flat above the tissue, its pose touched with the tool
    rng = np.random.default_rng([seed, 1])
    pos = scene.top0 + [0.0, 0.0, 0.05]
    Rb = _rz(0.3)
    scene.set_board(pos, Rb)
    img = scene.render()
    c = find_corners(scene, img)
    scene.hide_board()
    if c is None:
        raise VisionError("the board lying at its touched pose is not in view")
    c = _orient(scene, img, c, K, dist)
    nx, ny = scene.config.board_squares
    s = scene.config.board_square
    fid = np.array(
        [[sx * 0.5 * nx * s, sy * 0.5 * ny * s, 0.001] for sx in (-1, 1) for sy in (-1, 1)]
    )
    touched = pos + fid @ Rb.T + rng.normal(0.0, touch_noise, fid.shape)
    R_fit, t_fit = _kabsch(fid, touched)
    world = local @ R_fit.T + t_fit
    ok, rvec, tvec = cv2.solvePnP(world, c, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise VisionError("solvePnP found no pose for the board")
    proj, _ = cv2.projectPoints(world, rvec, tvec, K, dist)
    ext_rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - c) ** 2, axis=1))))
    R, _ = cv2.Rodrigues(rvec)
    cam = CameraModel(K, dist.ravel(), R, tvec.ravel(), size, float(rms))
    return Calibration(cam, len(obj), float(rms), ext_rms, time.perf_counter() - t0)


# ------------------------------------------------------------------------- segmentation


def segment(
    img: np.ndarray, colour: str, min_area: int = 2, with_brightness: bool = False
) -> np.ndarray:
    """Laser-dot centroids (n, 2) px of one colour ("red" or "green"): an HSV threshold
    (saturated, bright, the colour's hue), connected components, the centroid of each blob
    weighted by its brightness (with ``with_brightness``, a third column: the blob's summed
    brightness)."""
    import cv2

    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    if colour == "red":
        hue = (h <= 8) | (h >= 172)
    elif colour == "green":
        hue = (h >= 45) & (h <= 75)
    else:
        raise ValueError(f"colour must be 'red' or 'green', got {colour!r}")
    mask = (hue & (s >= 150) & (v >= 120)).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = []
    w = v.astype(float) * mask
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < min_area:
            continue
        x0, y0 = stats[i, cv2.CC_STAT_LEFT], stats[i, cv2.CC_STAT_TOP]
        bw, bh = stats[i, cv2.CC_STAT_WIDTH], stats[i, cv2.CC_STAT_HEIGHT]
        sub = w[y0 : y0 + bh, x0 : x0 + bw] * (lab[y0 : y0 + bh, x0 : x0 + bw] == i)
        tot = sub.sum()
        yy, xx = np.mgrid[y0 : y0 + bh, x0 : x0 + bw]
        out.append([(sub * xx).sum() / tot, (sub * yy).sum() / tot, tot])
    A = np.array(out, dtype=float).reshape(-1, 3)
    return A if with_brightness else A[:, :2]


# ------------------------------------------------------------------- structured light


def _closest_between(o1, d1, o2, d2):
    """Midpoints (n, 3) and gaps (n,) between rays o1 + s d1 and o2 + u d2 (rows)."""
    w = o1 - o2
    a = np.sum(d1 * d1, axis=1)
    b = np.sum(d1 * d2, axis=1)
    c = np.sum(d2 * d2, axis=1)
    d = np.sum(d1 * w, axis=1)
    e = np.sum(d2 * w, axis=1)
    den = a * c - b * b
    s = (b * e - c * d) / den
    u = (a * e - b * d) / den
    p1 = o1 + s[:, None] * d1
    p2 = o2 + u[:, None] * d2
    return 0.5 * (p1 + p2), np.linalg.norm(p1 - p2, axis=1)


@dataclass
class Registration:
    """A structured-light registration: the fitted surface and its points."""

    surface: QuadricSurface
    points: np.ndarray  # (n, 3) m, triangulated
    dots: int  # dots segmented
    matched: int  # dots matched to a ray
    gap_mm: float  # mean gap between the camera and laser rays at the matches
    seconds: float  # wall time (render, detect, triangulate, fit)


def grid_frame(scene: VisionScene) -> np.ndarray:
    """Render the structured-light grid on the tissue as it is now."""
    o, D = scene.projector_rays()
    P, N = scene.cast(o, D)
    ok = np.isfinite(P[:, 0])
    return scene.render([(p, n, RED) for p, n in zip(P[ok], N[ok], strict=True)])


def register(
    scene: VisionScene,
    camera: CameraModel,
    frame: tuple[np.ndarray, np.ndarray] | None = None,
    depth_range: float = 0.04,
    img: np.ndarray | None = None,
) -> Registration:
    """Register the tissue's surface from one structured-light frame (rendered now unless
    ``img`` is given); ``frame`` keeps a surface frame (re-registration)."""
    from scipy.optimize import linear_sum_assignment

    t0 = time.perf_counter()
    if img is None:
        img = grid_frame(scene)
    dots = segment(img, "red")
    o, D = scene.projector_rays()
    if len(dots) < 6:
        raise VisionError(f"{len(dots)} laser dots seen; registration needs at least 6")
    # each ray's image segment over the working depth about the tissue's nominal top
    s_nom = (scene.top0[2] - o[2]) / D[:, 2]  # where each ray reaches the top's height
    A = camera.project(o + (s_nom - depth_range)[:, None] * D)
    B = camera.project(o + (s_nom + depth_range)[:, None] * D)
    AB = B - A
    L2 = np.maximum(np.sum(AB * AB, axis=1), 1e-12)
    rel = dots[:, None, :] - A[None, :, :]  # (dots, rays, 2)
    tt = np.clip(np.sum(rel * AB[None], axis=2) / L2[None], 0.0, 1.0)
    dist = np.linalg.norm(rel - tt[..., None] * AB[None], axis=2)
    rows, cols = linear_sum_assignment(dist)
    good = dist[rows, cols] < 3.0  # px
    rows, cols = rows[good], cols[good]
    if len(rows) < 6:
        raise VisionError(f"{len(rows)} dots matched to laser rays; registration needs 6")
    c0, dc = camera.rays(dots[rows])
    P, gap = _closest_between(
        np.broadcast_to(c0, dc.shape), dc, np.broadcast_to(o, dc.shape), D[cols]
    )
    keep = gap < 2e-3
    P = P[keep]
    if len(P) < 6:
        raise VisionError(f"{len(P)} dots triangulated; registration needs 6")
    surf, inl = QuadricSurface.fit_robust(P, frame=frame)
    return Registration(
        surf,
        P[inl],
        len(dots),
        int(keep.sum()),
        float(1e3 * gap[keep].mean()),
        time.perf_counter() - t0,
    )


# ----------------------------------------------------------------------------- pointer


@dataclass
class PointerTracker:
    """The surgeon's green dot, frame by frame: colour segmentation, with Lucas–Kanade
    optical flow from the last frame to bridge misses and choose among blobs.

    The flow runs on the laser's colour contrast (green over the mean of red and blue), where
    the untextured tissue is dark and even a dim dot stands out; a flow estimate that lands
    where there is no contrast is dropped (nothing was tracked). A blob is taken if it lies
    within ``flow_gate_px`` of the flow's estimate, else within ``max_jump_px`` of the last
    dot; after ``reacquire`` frames without the dot, the brightest blob is taken anew."""

    max_jump_px: float = 12.0  # the farthest a blob may be from the last dot (px)
    flow_gate_px: float = 8.0  # ... from where the optical flow puts the dot (px)
    min_contrast: int = 12  # green contrast (0-255) the flow needs under its estimate
    reacquire: int = 5  # frames without the dot before any blob is taken
    last: np.ndarray | None = None
    prev: np.ndarray | None = None
    missed: int = 0
    by_colour: int = 0
    by_flow: int = 0
    lost: int = 0

    def update(self, img: np.ndarray) -> np.ndarray | None:
        """The dot's pixel (2,) in this frame, or None."""
        import cv2

        f = img.astype(np.int16)
        contrast = np.clip(f[..., 1] - (f[..., 0] + f[..., 2]) // 2, 0, 255).astype(np.uint8)
        blobs, bright = _blobs(img)
        flow = None
        if self.last is not None and self.prev is not None and self.missed == 0:
            p1, st, _ = cv2.calcOpticalFlowPyrLK(
                self.prev,
                contrast,
                self.last.reshape(1, 1, 2).astype(np.float32),
                None,
                winSize=(15, 15),
                maxLevel=2,
            )
            if st is not None and st[0, 0] == 1:
                q = p1.reshape(2).astype(float)
                u, v = int(round(q[0])), int(round(q[1]))
                h, w = contrast.shape
                patch = contrast[max(v - 2, 0) : min(v + 3, h), max(u - 2, 0) : min(u + 3, w)]
                if patch.size and int(patch.max()) >= self.min_contrast:
                    flow = q
        found = None
        if len(blobs):
            if flow is not None:
                d = np.linalg.norm(blobs - flow, axis=1)
                k = int(np.argmin(d))
                found = blobs[k] if d[k] <= self.flow_gate_px else None
            if found is None and self.last is not None and self.missed < self.reacquire:
                d = np.linalg.norm(blobs - self.last, axis=1)
                k = int(np.argmin(d))
                found = blobs[k] if d[k] <= self.max_jump_px else None
            if found is None and (self.last is None or self.missed >= self.reacquire):
                found = blobs[int(np.argmax(bright))]
        if found is not None:
            self.by_colour += 1
        elif flow is not None:
            found = flow
            self.by_flow += 1
        else:
            self.lost += 1
        self.prev = contrast
        self.missed = 0 if found is not None else self.missed + 1
        self.last = found if found is not None else self.last
        return found


def _blobs(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Green blobs' centroids (n, 2) px and their summed brightness (n,)."""
    c = segment(img, "green", with_brightness=True)
    return c[:, :2], c[:, 2]


@dataclass
class VisionTrace:
    """A pointer trace seen by the camera, and how it went."""

    points: np.ndarray  # (n, 3) m, the pixels' rays on the registered surface
    t: np.ndarray  # (n,) s, simulated
    truth: np.ndarray  # (n, 3) m, where the dot really was on the tissue
    frames: int
    by_colour: int
    by_flow: int
    lost: int
    seconds: float  # wall time
    achieved_hz: float  # frames per wall-clock second


def pointer_path(scene: VisionScene, semi_axes=(0.030, 0.020), seconds: float = 9.0):
    """The path the surgeon draws: an ellipse about the top, 10 % past its start, at an
    uneven speed; returns f(t) → xy (2,) m (relative to the top at rest)."""

    def at(t: float) -> np.ndarray:
        u = 1.1 * min(max(t / seconds, 0.0), 1.0)
        th = 2 * math.pi * (u + 0.05 * math.sin(2 * math.pi * u))
        return np.array([semi_axes[0] * math.cos(th), semi_axes[1] * math.sin(th)])

    return at


def render_frame(
    scene: VisionScene,
    grid: bool = True,
    pointer: np.ndarray | None = None,
    pointer_rgba: tuple = GREEN,
    extra: list | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """One camera frame of the tissue as it is now: the structured-light grid (red) and the
    pointer's dot (green) where its beam from ``pointer`` = (origin (3,), aim (3,)) meets
    the tissue. Returns the image and the dot's true position (3,) (None: no dot)."""
    dots = []
    if grid:
        o, D = scene.projector_rays()
        P, N = scene.cast(o, D)
        ok = np.isfinite(P[:, 0])
        dots += [(p, n, RED) for p, n in zip(P[ok], N[ok], strict=True)]
    hit = None
    if pointer is not None:
        src, aim = pointer
        P, N = scene.cast(src, (np.asarray(aim) - src)[None])
        if np.isfinite(P[0, 0]):
            hit = P[0]
            dots.append((P[0], N[0], pointer_rgba))
    return scene.render(dots + list(extra or ())), hit


#: Where the surgeon holds the laser pointer, from the tissue's top (m).
POINTER_FROM_TOP = (-0.05, 0.08, 0.25)


def trace_pointer(
    scene: VisionScene,
    camera: CameraModel,
    surface: QuadricSurface | None = None,
    path=None,
    seconds: float = 9.0,
    t0: float = 0.0,
    dropout: float = 0.0,
    glints: float = 0.0,
    seed: int = 0,
    frame: tuple[np.ndarray, np.ndarray] | None = None,
) -> VisionTrace:
    """The surgeon draws ``path`` (f(t) → xy, default :func:`pointer_path`) with the pointer
    for ``seconds``; at the camera's rate each frame is rendered, the dot segmented and
    tracked, and its pixel's ray met with the surface. With ``surface`` None the surface is
    re-registered from the same frame's grid in ``frame`` (moving tissue), and the trace
    point is kept in that frame's (u, v) lifted onto the surface at t0.

    ``dropout``: the fraction of frames in which the dot is too dim for the colour
    threshold (a flicker, a partial occlusion); ``glints``: the fraction with a spurious
    green reflection elsewhere on the tissue. Both test the optical-flow tracking."""
    path = path or pointer_path(scene, seconds=seconds)
    rng = np.random.default_rng(seed)
    rate = scene.config.rate_hz
    n = int(math.floor(seconds * rate)) + 1
    src = scene.top0 + np.asarray(POINTER_FROM_TOP)
    trk = PointerTracker()
    pts, ts, truth = [], [], []
    base = surface
    w0 = time.perf_counter()
    for k in range(n):
        t = t0 + k / rate
        scene.set_tissue(t)
        aim = scene.tissue_point(path(t - t0), t)[0]
        dim = rng.random() < dropout
        extra = []
        if rng.random() < glints:  # a reflection 10-25 mm away from the dot
            a = rng.uniform(0, 2 * math.pi)
            g = path(t - t0) + rng.uniform(0.010, 0.025) * np.array([math.cos(a), math.sin(a)])
            G, GN = scene.cast(src, (scene.tissue_point(g, t)[0] - src)[None])
            if np.isfinite(G[0, 0]):
                extra.append((G[0], GN[0], GREEN))
        rgba = DIM_GREEN if dim else GREEN
        img, hit = render_frame(scene, surface is None, (src, aim), rgba, extra)
        if hit is None:
            continue
        px = trk.update(img)
        if px is None:
            continue
        surf = surface
        if surf is None:
            try:
                surf = register(scene, camera, frame=frame, img=img).surface
            except VisionError:
                continue
            if base is None:
                base = surf
        c0, d = camera.rays(px[None])
        p = surf.intersect_ray(c0, d[0])
        if p is None:
            continue
        if surface is None:  # where it was drawn on the tissue, in the tissue's frame
            p = base.point(surf.uv(p))
            hit = scene.tissue_point(path(t - t0), t0)[0] if t != t0 else hit
        pts.append(p)
        ts.append(t)
        truth.append(hit)
    wall = time.perf_counter() - w0
    return VisionTrace(
        np.array(pts).reshape(-1, 3),
        np.array(ts),
        np.array(truth).reshape(-1, 3),
        n,
        trk.by_colour,
        trk.by_flow,
        trk.lost,
        wall,
        n / max(wall, 1e-9),
    )


def contour_error(points: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Mean and Hausdorff distance (mm) between a closed contour's points and a dense true
    closed path (both (n, 3) m), both directions."""
    from vfkit.geometry import Curve

    a = Curve(truth, closed=True).closest_points(points)[1]
    b = Curve(points, closed=True).closest_points(truth)[1]
    return 1e3 * float(np.concatenate([a, b]).mean()), 1e3 * float(max(a.max(), b.max()))
