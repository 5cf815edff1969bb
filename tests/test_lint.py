"""Static checks run in the suite (issue 21): mypy on the package, with the configuration in
pyproject.toml ([tool.mypy]: fastron_ompl, planners, viz), reports no error."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_mypy_reports_no_error():
    r = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, f"mypy exited {r.returncode}:\n{r.stdout}\n{r.stderr}"
