"""Headless Chromium screenshots of written HTML (used by the browser test and for docs/ images)."""
from __future__ import annotations

import os
import shutil
import signal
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
               timeout: float = 45.0, attempts: int = 4) -> Path:
    """Render ``html`` (a file) headless with SwiftShader WebGL and save a PNG screenshot.

    A fresh profile directory per attempt; no network services (background networking, component
    updates, sync off). Headless Chromium may never finish a page with a virtual-time budget
    (about half the runs here without ``--run-all-compositor-stages-before-draw``, none in 10 with
    it): each attempt is bounded by ``timeout`` and its whole process group is killed before the
    next one. Raises ``RuntimeError`` if Chromium is missing or
    no attempt writes an image.
    """
    exe = chromium or find_chromium()
    if exe is None:
        raise RuntimeError("chromium not found (apt-get install chromium)")
    html, png = Path(html).resolve(), Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    errors = []
    for attempt in range(attempts):
        if png.exists():
            png.unlink()
        with tempfile.TemporaryDirectory(prefix="fastron-chromium-") as profile:
            cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
                   "--enable-unsafe-swiftshader", f"--virtual-time-budget={int(budget_ms)}",
                   # without it, about half the runs here never finish the virtual-time budget
                   "--run-all-compositor-stages-before-draw",
                   "--disable-background-networking", "--no-first-run", "--disable-component-update",
                   "--disable-sync", "--hide-scrollbars", f"--user-data-dir={profile}", f"--screenshot={png}",
                   f"--window-size={int(size[0])},{int(size[1])}", html.as_uri()]
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
            try:
                _, err = proc.communicate(timeout=timeout)
                errors.append(f"attempt {attempt + 1}: exit {proc.returncode}: {err.decode(errors='replace')[-400:]}")
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.communicate()
                errors.append(f"attempt {attempt + 1}: no exit after {timeout:.0f} s")
        if png.is_file() and png.stat().st_size > 0:
            return png
    raise RuntimeError("chromium wrote no screenshot: " + " | ".join(errors))
