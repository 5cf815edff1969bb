"""``fastron-ompl`` command line: one sub-command per job; each lives in its own module."""
from __future__ import annotations

import argparse
import importlib
import sys

from fastron_ompl.errors import InputError, SceneError

# sub-command -> (module, help); modules expose add_arguments(parser) and run(args) -> int
COMMANDS = {
    "plan": ("fastron_ompl.cli.plan", "train (or load) a model for a scene, plan with OMPL, verify the path"),
    "train": ("fastron_ompl.cli.train", "train a Fastron model for a scene and report its accuracy"),
    "track": ("fastron_ompl.cli.track", "simulate a noisy sensor and track the scene's obstacles (UKF)"),
    "dynamic": ("fastron_ompl.cli.dynamic", "run per-cycle model updates among moving obstacles (IK-shift heuristic)"),
    "viz": ("fastron_ompl.cli.viz", "draw a scene, a planned path or an episode in meshcat; write self-contained HTML"),
    "run": ("fastron_ompl.cli.run", "run one replanning episode among moving obstacles"),
    "sweep": ("fastron_ompl.cli.sweep", "episodes over scenes x safety thresholds x seeds"),
}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = argparse.ArgumentParser(prog="fastron-ompl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    # Only the chosen sub-command's module is imported (numpy, OMPL, pinocchio load with it), so
    # `fastron-ompl --help` answers at once. A module that fails to import is an error, not a
    # missing command.
    chosen = next((a for a in argv if not a.startswith("-")), None)
    runners = {}
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            runners[name] = mod.run
    args = parser.parse_args(argv)
    try:
        return int(runners[args.command](args) or 0)
    except (SceneError, InputError) as e:      # bad input: one line, no traceback
        print(f"fastron-ompl {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except OSError as e:                       # a path the user gave (missing, a directory, no permission)
        print(f"fastron-ompl {args.command}: error: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fastron-ompl {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception:                          # a bug: show it, and ask for a report
        import traceback

        traceback.print_exc()
        print(f"fastron-ompl {args.command}: internal error (a bug, not your input): please report it with the "
              "command line and the traceback above", file=sys.stderr)
        return 1


def _one_line(e) -> str:
    """The message on one line (YAML errors quote the file over several)."""
    return " ".join(str(e).split())


if __name__ == "__main__":
    sys.exit(main())
