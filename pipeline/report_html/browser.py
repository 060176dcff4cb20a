"""Headless Chromium for the report's browser test and benchmark (Playwright, imported lazily).

Debian's ``chromium`` is used (no browser download); WebGL without a GPU runs on
SwiftShader, Chromium's software renderer, through ANGLE.
"""

from __future__ import annotations

import os
import shutil

CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]


def chromium_executable() -> str | None:
    """``$P3D_CHROMIUM`` when set (None if it is not a file), else ``chromium`` on the PATH, else
    /usr/bin/chromium; None when there is none."""
    chosen = os.environ.get("P3D_CHROMIUM")
    if chosen:
        return chosen if os.path.isfile(chosen) else None
    for candidate in (shutil.which("chromium"), "/usr/bin/chromium"):
        if candidate and os.path.isfile(candidate):
            return candidate
    return None
