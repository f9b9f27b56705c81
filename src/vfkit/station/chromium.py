"""Headless chromium for the page's tests, benchmarks and screenshots: Debian's chromium
driven by Playwright, its WebGL on Mesa's llvmpipe through ANGLE (EGL). On a machine
without a GPU that draws the station's scene about 1.5x as many frames per second as
chromium's own SwiftShader, and Playwright's clicks, which wait for the page to settle,
take a third of the time (docs/benchmarks.md)."""

from __future__ import annotations

import shutil

#: chromium's arguments: no sandbox (CI runs as root), WebGL through ANGLE on Mesa's EGL
CHROMIUM_ARGS = ("--no-sandbox", "--use-gl=angle", "--use-angle=gl-egl", "--ignore-gpu-blocklist")


def chromium_path() -> str | None:
    """Debian's chromium on PATH (``chromium`` or ``chromium-browser``), or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")
