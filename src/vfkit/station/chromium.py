"""Headless chromium for the page's tests, benchmarks and screenshots: Debian's chromium
driven by Playwright, its WebGL on Mesa's llvmpipe through ANGLE (EGL). On a machine
without a GPU that draws the station's scene about 1.5x as many frames per second as
chromium's own SwiftShader, and Playwright's clicks, which wait for the page to settle,
take a third of the time (docs/benchmarks.md)."""

from __future__ import annotations

import io
import shutil

import numpy as np

#: chromium's arguments: no sandbox (CI runs as root), WebGL through ANGLE on Mesa's EGL
CHROMIUM_ARGS = ("--no-sandbox", "--use-gl=angle", "--use-angle=gl-egl", "--ignore-gpu-blocklist")


def chromium_path() -> str | None:
    """Debian's chromium on PATH (``chromium`` or ``chromium-browser``), or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


def screenshot(tab) -> np.ndarray:
    """A Playwright page's screenshot as an RGB image (h, w, 3) uint8."""
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(tab.screenshot())).convert("RGB"))


def arrow_pixels(img: np.ndarray, colour: str, right: int) -> np.ndarray:
    """(x, y) pixels (N, 2) of the handle gizmo's red or green arrow in screenshot ``img``
    (h, w, 3), left of pixel column ``right`` (the control panel's edge), the axes widget
    in the lower left corner left out."""
    v = img[:, :right].astype(int).copy()
    v[-150:, :150] = 255
    r, g, b = v[..., 0], v[..., 1], v[..., 2]
    if colour == "red":
        m = (r > 180) & (r - g > 90) & (r - b > 40)
    else:
        m = (g > 150) & (g - r > 60) & (g - b > 40)
    ys, xs = np.nonzero(m)
    return np.c_[xs, ys].astype(float)


def handle_arrow(img: np.ndarray, right: int) -> tuple[np.ndarray, np.ndarray]:
    """Where to grab the handle's red (x) arrow in screenshot ``img`` (px, just inside its
    head), and the arrow's unit direction on screen; the trace should be hidden (its
    colours look like arrows). Raises AssertionError when the arrows are not in view."""
    red, green = arrow_pixels(img, "red", right), arrow_pixels(img, "green", right)
    assert len(red) > 50 and len(green) > 50, "the handle's arrows are not in view"
    head = red[np.argmax(np.linalg.norm(red - green.mean(0), axis=1))]  # the red arrowhead
    d = (head - green.mean(0)) / np.linalg.norm(head - green.mean(0))
    return head - 4 * d, d
