"""``fastron-ompl`` command line: one sub-command per job; each lives in its own module."""
from __future__ import annotations

import argparse
import importlib
import sys

from .errors import InputError, SceneError

# sub-command -> (module, help); modules expose add_arguments(parser) and run(args) -> int
COMMANDS = {
    "plan": ("planners.plan_cli", "train (or load) a model for a scene, plan with OMPL, verify the path"),
    "train": ("fastron_ompl.train_cli", "train a Fastron model for a scene and report its accuracy"),
    "track": ("fastron_ompl.tracking_cli", "simulate a noisy sensor and track the scene's obstacles (UKF)"),
    "dynamic": ("fastron_ompl.dynamic_cli", "run per-cycle model updates among moving obstacles (IK-shift heuristic)"),
    "viz": ("viz.viz_cli", "draw a scene, a planned path or an episode in meshcat; write self-contained HTML"),
    "run": ("planners.run_cli", "run one replanning episode among moving obstacles"),
    "sweep": ("planners.sweep_cli", "episodes over scenes x safety thresholds x seeds"),
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="fastron-ompl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    runners = {}
    for name, (module, help_text) in COMMANDS.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name and module.startswith(e.name):
                continue  # command not available in this build
            raise
        p = sub.add_parser(name, help=help_text, description=help_text)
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
