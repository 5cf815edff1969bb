"""Every command in README.md runs as written, in a fast variant.

What runs (in a temporary working directory, through the real CLI, in README order, so each command
finds the files the ones before it wrote):
- every line of the README's ```bash blocks;
- every inline `fastron-ompl SUB ARGS...` command of the prose (after the blocks: some read their files);
- every inline mention of a bare sub-command (`fastron-ompl plan`): its ``--help`` answers.
``make demo`` is checked to run the command its comment names (``make -n``), which then runs here;
``make test`` is this suite and is not run again.

Fast variants, the only changes made to a command: a scene file gets a copy with a smaller training
budget (``model.n_initial`` <= 5000, ``rounds`` <= 3, ``allowance`` <= 2000: same obstacles, so a
model trained on the copy carries the real scene's fingerprint); ``track --seconds 2``,
``run --seconds 1.5``, ``sweep`` one seed at one threshold on one worker for 1.5 s, ``dynamic`` 2
cycles on 500 test configurations, ``train --test 500``. Every command must exit
with 0 (``plan``: solved and verified by the ground truth), except the UR5 ``plan`` the README
says stops at its start: it must exit with 1 and say why. Commands on the Panda and the UR5 are
the slow test.
"""
from __future__ import annotations

import re
import shlex
import subprocess
from pathlib import Path

import pytest
import yaml

from fastron_ompl.cli.main import main

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
SLOW_ROBOTS = ("panda", "ur5")
# the conftest's Panda budget (11 000 labels, ~16 s): enough for RRTConnect from panda_shelf's start
BUDGET = {"n_initial": 5000, "rounds": 3, "allowance": 2000}
# sub-command -> options set (or replaced) in its fast variant
FAST = {"track": {"--seconds": "2"},
        "run": {"--seconds": "1.5"},
        "sweep": {"--seeds": "1", "--p-max": "0.05", "--workers": "1", "--seconds": "1.5"},
        "dynamic": {"--cycles": "2", "--test": "500"},
        "train": {"--test": "500"}}


def bash_commands(text: str) -> list[str]:
    """The command lines of the ```bash blocks (comments and blank lines dropped)."""
    out = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in block.splitlines():
            line = line.split(" #")[0].strip()
            if line and not line.startswith("#"):
                out.append(line)
    return out


def inline_commands(text: str) -> list[str]:
    """Inline `fastron-ompl ...` code spans of the prose (outside the code blocks)."""
    prose = re.sub(r"```.*?```", "", text, flags=re.S)
    return [c.strip() for c in re.findall(r"`((?:\.venv/bin/)?fastron-ompl [^`]+)`", prose)]


def _fast_scene(path: str, tmp: Path) -> str:
    """A copy of the scene ``path`` with a smaller training budget (files it names made absolute)."""
    src = (ROOT / path) if not Path(path).is_absolute() else Path(path)
    if src.suffix != ".yaml":
        src = ROOT / "scenes" / f"{path}.yaml"          # a shipped scene by name
    data = yaml.safe_load(src.read_text())
    robot = data.get("robot", {})
    for key in ("urdf", "srdf"):
        if isinstance(robot.get(key), str):
            robot[key] = str((src.parent / robot[key]).resolve())
    if "package_dirs" in robot:
        robot["package_dirs"] = [str((src.parent / d).resolve()) for d in robot["package_dirs"]]
    for o in data.get("obstacles", []):
        if isinstance(o.get("file"), str):
            o["file"] = str((src.parent / o["file"]).resolve())
    model = data.setdefault("model", {})
    for key, most in BUDGET.items():
        model[key] = min(int(model.get(key, most)), most)
    out = tmp / "fast_scenes" / src.name
    out.parent.mkdir(exist_ok=True)
    out.write_text(yaml.safe_dump(data))
    return str(out)


def fast_variant(command: str, tmp: Path) -> list[str]:
    """argv for ``main`` of a README command line, in its fast variant."""
    argv = shlex.split(command)
    assert argv[0] in ("fastron-ompl", ".venv/bin/fastron-ompl"), command
    argv = argv[1:]
    sub = argv[0]
    i = 1
    while i < len(argv) and not argv[i].startswith("-"):     # the positionals: scenes (viz: a path JSON)
        if argv[i].endswith(".yaml") or sub != "viz":
            argv[i] = _fast_scene(argv[i], tmp)
        i += 1
    for opt, value in FAST.get(sub, {}).items():
        if opt in argv:
            argv[argv.index(opt) + 1] = value
        else:
            argv += [opt, value]
    return argv


def _run(command: str, tmp: Path, capsys) -> None:
    argv = fast_variant(command, tmp)
    rc = main(argv)
    cap = capsys.readouterr()
    assert rc == 0, (f"{command}\n  ran as: fastron-ompl {shlex.join(argv)}\n  exit {rc}\n"
                     f"{cap.out[-2000:]}\n{cap.err[-2000:]}")


def _commands():
    text = README.read_text()
    block = bash_commands(text)
    assert block, "no bash blocks in README.md"
    return text, block


def test_readme_lists_runnable_commands():
    """The README's commands are the ones tested below: make demo, make test and CLI lines only."""
    _, block = _commands()
    for line in block:
        assert line in ("make demo", "make test") or line.startswith(".venv/bin/fastron-ompl "), line
    # make demo runs the command its README comment names
    text = README.read_text()
    named = re.search(r"make demo +#.*\((fastron-ompl run [^)]+)\)", text).group(1)
    dry = subprocess.run(["make", "-n", "demo"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    assert any(ln.strip().endswith(named.removeprefix("fastron-ompl ")) and "fastron-ompl run" in ln
               for ln in dry.splitlines()), (named, dry)


def test_readme_commands_run_as_written(tmp_path, monkeypatch, capsys):
    """The README's command lines (planar arms, tracking) and its inline commands, fast variants."""
    text, block = _commands()
    monkeypatch.chdir(tmp_path)
    named = re.search(r"make demo +#.*\((fastron-ompl run [^)]+)\)", text).group(1)
    fast = [c for c in block if c.startswith(".venv/") and not any(r in c for r in SLOW_ROBOTS)]
    assert any("viz" in c for c in fast) and any("plan" in c for c in fast)
    for command in [named] + fast:
        _run(command, tmp_path, capsys)
    # viz read the path plan --out wrote, before it: the outputs it names exist
    for name in ("planar_2dof_path.json", "planar.html", "cspace.png", "episode.html", "track.png"):
        assert (tmp_path / name).is_file(), name
    inline = inline_commands(text)
    full = [c for c in inline if len(shlex.split(c)) > 2]
    bare = {shlex.split(c)[1] for c in inline if len(shlex.split(c)) == 2}
    assert full and {"plan", "train", "track", "run", "viz", "dynamic"} <= bare, (full, bare)
    for command in full:
        if not any(r in command for r in SLOW_ROBOTS):          # the robot ones: the slow test
            _run(command, tmp_path, capsys)
    for sub in sorted(bare):
        with pytest.raises(SystemExit) as e:
            main([sub, "--help"])
        assert e.value.code == 0 and "usage: fastron-ompl " + sub in capsys.readouterr().out


@pytest.mark.slow
def test_readme_robot_commands_run_as_written(tmp_path, monkeypatch, capsys):
    """The README's Panda and UR5 command lines (train, then plan with the trained file), fast variants."""
    _, block = _commands()
    monkeypatch.chdir(tmp_path)
    slow = [c for c in block if c.startswith(".venv/") and any(r in c for r in SLOW_ROBOTS)]
    assert any("train" in c for c in slow) and any("plan" in c for c in slow)
    for command in slow:
        _run(command, tmp_path, capsys)
    assert (tmp_path / "panda.npz").is_file() and (tmp_path / "ur5.npz").is_file()
    # the README's UR5 plan command stops at the start and says why (the README explains it)
    text = README.read_text()
    ur5 = next(c for c in inline_commands(text) if "ur5_bins" in c and c.split()[1] == "plan")
    assert "Invalid start" in text.split(ur5)[1][:200]
    assert main(fast_variant(ur5, tmp_path)) == 1
    out = capsys.readouterr().out
    assert "Invalid start" in out and "mm clear" in out and "conservative model" in out, out
