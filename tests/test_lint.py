"""Static checks run in the suite (issue 21), with the configuration in pyproject.toml: mypy on the
package ([tool.mypy]: fastron_ompl, planners, viz) and ruff on the whole checkout ([tool.ruff])
report no error."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_mypy_reports_no_error():
    r = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, f"mypy exited {r.returncode}:\n{r.stdout}\n{r.stderr}"


def test_ruff_reports_no_error():
    r = subprocess.run([sys.executable, "-m", "ruff", "check", "."], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, f"ruff exited {r.returncode}:\n{r.stdout}\n{r.stderr}"
