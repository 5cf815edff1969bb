"""Headless Chromium screenshots of written HTML (used by the browser test and for docs/ images)."""
from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_chromium() -> str | None:
    for name in CANDIDATES:
        p = shutil.which(name)
        if p:
            return p
    return None


def screenshot(html, png, size=(1000, 700), budget_ms: int = 8000, chromium: str | None = None,
               timeout: float = 120.0) -> Path:
    """Render ``html`` (a file) headless with SwiftShader WebGL and save a PNG screenshot.

    A fresh profile directory per call; no network services (background networking, component
    updates, sync off). Raises ``RuntimeError`` if Chromium is missing or writes no image.
    """
    exe = chromium or find_chromium()
    if exe is None:
        raise RuntimeError("chromium not found (apt-get install chromium)")
    html, png = Path(html).resolve(), Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    if png.exists():
        png.unlink()
    with tempfile.TemporaryDirectory(prefix="fastron-chromium-") as profile:
        cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
               "--enable-unsafe-swiftshader", f"--virtual-time-budget={int(budget_ms)}",
               "--disable-background-networking", "--no-first-run", "--disable-component-update",
               "--disable-sync", "--hide-scrollbars", f"--user-data-dir={profile}", f"--screenshot={png}",
               f"--window-size={int(size[0])},{int(size[1])}", html.as_uri()]
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=timeout)
    if not png.is_file():
        raise RuntimeError(f"chromium wrote no screenshot (exit {proc.returncode}): "
                           f"{proc.stderr.decode(errors='replace')[-800:]}")
    return png
