"""Summary of a sweep CSV without running anything (safe while the sweep is still appending to it):
the Markdown table of ``fastron-ompl sweep`` plus the issue's two checks per cell, and the plot.

    .venv/bin/python bench/sweep_report.py --csv bench/results/sweep.csv --plot bench/results/sweep.png \
        --when "2026-12-16, load about 2"      # --when: printed in the tables' Source lines

Reads CSVs of every version (those written before the real-time clock have no ``mode`` column: they
are lock-step).

Checks: ``collision <= p_max`` holds when the upper end of the Wilson 95 % interval of the collision
rate is at or below ``p_max``; ``success >= 90 %`` is reported on the point estimate and on the
interval (``yes`` when the lower end is >= 0.9, ``no`` when the upper end is below, else ``open``).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fastron_ompl.planners.sweep import format_table, plot_summary, read_rows, summarise  # noqa: E402


def checks_table(summary) -> str:
    lines = ["| scene | variant | p_max | episodes | collision upper 95 % | <= p_max? | success [95% CI] | >= 90 %? |",
             "|---|---|---|---|---|---|---|---|"]
    for s in summary:
        hi = s["collision_ci"][1]
        slo, shi = s["success_ci"]
        ok_c = "yes" if hi <= s["p_max"] else "no"
        ok_s = "yes" if slo >= 0.9 else ("no" if shi < 0.9 else "open")
        lines.append(f"| {s['scene']} | {s['variant']} | {s['p_max']:g} | {s['n']} | {hi:.3f} | {ok_c} | "
                     f"{s['success_rate']:.3f} [{slo:.3f}, {shi:.3f}] | {ok_s} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--csv", default=str(ROOT / "bench" / "results" / "sweep.csv"))
    p.add_argument("--plot", default=None, help="also write the plot here")
    p.add_argument("--when", default=None,
                   help="when the sweep ran and the machine load (the CSV has no dates), for the Source line")
    p.add_argument("--p-max", default=None, help="only these thresholds (comma-separated)")
    p.add_argument("--json", default=None, help="also write the summary (one row per cell) as JSON here")
    a = p.parse_args(argv)
    rows = [r for r in read_rows(a.csv) if not r.get("error")]
    if a.p_max:
        keep = {float(v) for v in a.p_max.split(",")}
        rows = [r for r in rows if float(r["p_max"]) in keep]
    n_err = sum(1 for r in read_rows(a.csv) if r.get("error"))
    summary = summarise(rows)
    print(f"{len(rows)} episodes ({n_err} error rows left out) from {a.csv}\n")
    flags = f" --p-max {a.p_max}" if a.p_max else ""
    source = (f"Source: `bench/results/{Path(a.csv).name}` ({len(rows)} episodes), table by "
              f"`.venv/bin/python bench/sweep_report.py --csv bench/results/{Path(a.csv).name}{flags}`"
              + (f"; run {a.when}" if a.when else "") + ".")
    print(source + "\n")
    print(format_table(summary, markdown=True))
    print("\nThe issue's two checks per cell. " + source + "\n")
    print(checks_table(summary))
    if a.plot:
        print(f"\nwrote {plot_summary(summary, a.plot)}")
    if a.json:
        import json
        import os
        import time
        Path(a.json).write_text(json.dumps({"csv": str(a.csv), "date": time.strftime("%Y-%m-%d %H:%M"),
                                            "load": os.getloadavg(), "cells": summary}, indent=1, default=float))
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
