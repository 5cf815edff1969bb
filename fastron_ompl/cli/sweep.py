"""``fastron-ompl sweep SCENES... --p-max 0.01,0.05,0.1,0.2 --seeds N --workers K [--dask ADDRESS]``:
replanning episodes over scenes x thresholds x seeds (x variants x risk rules), appended to a CSV (a rerun skips
finished episodes), then a summary table and a plot of collision and success rate versus p_max."""
from __future__ import annotations

from pathlib import Path

from fastron_ompl.errors import InputError
from fastron_ompl.planners.replanning import MODEL_KINDS, VARIANTS


def _floats(text: str, name: str) -> list[float]:
    try:
        vals = [float(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise InputError(f"{name}: expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise InputError(f"{name}: expected at least one value")
    return vals


def add_arguments(p) -> None:
    p.add_argument("scenes", nargs="+", help="scene YAML files with moving obstacles")
    p.add_argument("--p-max", default="0.01,0.05,0.1,0.2", help="comma-separated thresholds")
    p.add_argument("--seeds", type=int, default=10, help="N seeds per scene and threshold (default 10)")
    p.add_argument("--first-seed", type=int, default=0, help="seeds S..S+N-1 (default 0)")
    p.add_argument("--workers", type=int, default=2, help="process-pool workers (default 2)")
    p.add_argument("--dask", default=None, help="Dask scheduler address (tcp://host:8786) or scheduler file")
    p.add_argument("--variants", default="workspace",
                   help=f"comma-separated, from {','.join(VARIANTS)} (default workspace; ik is the report's C-space model)")
    p.add_argument("--model", choices=MODEL_KINDS, default="auto")
    p.add_argument("--risk-rules", default="state", dest="risk_rules",
                   help="comma-separated remaining-path checks: state (largest P <= p_max), path (path-risk "
                        "bound <= --path-risk); default state")
    p.add_argument("--path-risk", type=float, default=0.05, dest="path_risk",
                   help="the path rule's budget on the remaining path's risk bound (default 0.05)")
    p.add_argument("--lockstep", action="store_const", const="lockstep", dest="mode", default="realtime",
                   help="compute takes no simulated time (debugging only; default: real time, compute charged)")
    p.add_argument("--seconds", type=float, default=10.0, help="episode time limit, s (default 10)")
    p.add_argument("--csv", default="sweep.csv", help="results, appended (default sweep.csv)")
    p.add_argument("--plot", default=None, help="PNG of collision and success rate vs p_max (default: CSV stem)")
    p.add_argument("--markdown", action="store_true", help="print the summary as a Markdown table")
    p.add_argument("--no-progress", action="store_true")


def run(args) -> int:
    from fastron_ompl.planners.sweep import format_table, make_tasks, plot_summary, read_rows, run_sweep, summarise

    if args.seeds < 1:
        raise InputError(f"--seeds: expected >= 1, got {args.seeds}")
    for s in args.scenes:
        if not Path(s).is_file():
            raise InputError(f"scenes: file not found: {s}")
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    if args.first_seed < 0:
        raise InputError(f"--first-seed: expected >= 0, got {args.first_seed}")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    rules = [r.strip() for r in str(getattr(args, "risk_rules", "state")).split(",") if r.strip()]
    tasks = make_tasks(args.scenes, _floats(args.p_max, "--p-max"), seeds, variants, args.model, args.seconds,
                       mode=args.mode, risk_rules=rules, path_risk=getattr(args, "path_risk", 0.05))
    counts = run_sweep(tasks, args.csv, workers=args.workers, dask=args.dask, progress=not args.no_progress)
    keys = {t.key() for t in tasks}
    from fastron_ompl.planners.sweep import row_key
    rows = [r for r in read_rows(args.csv) if row_key(r) in keys]
    print(f"{counts['ran']} episodes run, {counts['skipped']} already in {args.csv}, {counts['errors']} errors")
    summary = summarise(rows)
    print(format_table(summary, markdown=args.markdown))
    png = plot_summary(summary, args.plot or Path(args.csv).with_suffix(".png"))
    print(f"wrote {png}")
    return 0
