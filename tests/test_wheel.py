"""The package as a user installs it: a wheel built from the checkout, installed in a fresh virtual
environment outside it, runs a shipped scene by name and exposes the public API; building and
installing print no deprecation warning.

The fresh environment takes the dependencies (ompl, pinocchio, ...) from the test environment's
site-packages (``site.addsitedir`` from a ``.pth`` line) instead of downloading them again;
fastron_ompl itself comes from the wheel: the environment's own site-packages precede, so the
checkout's editable finder (a fallback after the path search) is never asked. The test checks that.
"""
from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(cmd, cwd, env=None, timeout=600):
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r.stdout + r.stderr


@pytest.mark.slow
def test_wheel_installs_outside_the_checkout_and_runs_a_scene_by_name(tmp_path):
    wheels = tmp_path / "wheels"
    out = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(wheels), str(ROOT)], cwd=tmp_path)
    assert "deprecat" not in out.lower(), out
    (wheel,) = wheels.glob("fastron_ompl-*.whl")

    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp_path).strip())
    # the dependencies' own .pth files (cmeel's for pinocchio) must run: addsitedir, not a bare path
    (site / "zz_deps.pth").write_text(f"import site; site.addsitedir({sysconfig.get_paths()['purelib']!r})\n")
    out = _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", str(wheel)],
               cwd=tmp_path)
    assert "deprecat" not in out.lower(), out

    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env["MPLBACKEND"] = "Agg"
    where = _run([str(py), "-c", "import fastron_ompl as f, fastron_ompl.planners, fastron_ompl.viz; "
                  "print(f.__file__); print(f.load_scene('panda_shelf').path); print(f.scenes_dir())"], work, env)
    lines = where.strip().splitlines()[-3:]
    assert all(str(site) in line for line in lines), lines           # the wheel's files, not the checkout's
    assert not any(str(ROOT) in line for line in lines), lines
    out = _run([str(env_dir / "bin" / "fastron-ompl"), "run", "planar_2dof_crossing",
                "--json", str(work / "run.json")], work, env)
    assert (work / "run.json").is_file(), out
