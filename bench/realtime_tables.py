"""The "Real time" tables of BENCHMARKS.md, from the committed results (runs nothing):
``bench/results/realtime.json`` (bench/bench_realtime.py) and the real-time sweep CSVs
(``fastron-ompl sweep``); also writes their per-cell summary to ``bench/results/realtime_sweeps.json``.

    .venv/bin/python bench/realtime_tables.py > /tmp/realtime.md
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fastron_ompl.planners.sweep import read_rows, summarise  # noqa: E402

RESULTS = ROOT / "bench" / "results"
SWEEPS = {   # file -> what it is, when it ran (the CSVs carry no date)
    "sweep_realtime_panda.csv": ("Panda scenes, workspace variant, p_max 0.01 / 0.05 / 0.1 (charged: CPU time)",
                                 "2026-12-17 (build of 18:04-18:06), load average 5-12"),
    "sweep_realtime_panda_side.csv": ("panda_moving side by side at p_max 0.05: workspace and exact "
                                      "(charged: CPU time)",
                                      "2026-12-17 (build of 17:45), load average 5-12"),
    "sweep_realtime_panda_side_cspace.csv": ("panda_moving at p_max 0.05: the report's C-space Fastron "
                                             "(charged: CPU time)",
                                             "2026-12-17 (build of 18:04-18:06), load average 5-12"),
    "sweep_realtime_planar_cpu.csv": ("planar arms, workspace variant (charged: CPU time)",
                                      "2026-12-17 (build of 18:04-18:06), load average 5-12"),
    "sweep_realtime_planar.csv": ("planar arms, workspace variant (charged: wall time at load 5-10, an earlier build)",
                                  "2026-12-17 (build of 17:08), load average 5-10"),
}
TABLES = "`.venv/bin/python bench/realtime_tables.py` -> `bench/results/realtime_sweeps.json`"


def loop_table(rt) -> str:
    out = [f"`.venv/bin/python bench/bench_realtime.py --seeds 3 --variants workspace,exact,exact-balls` -> "
           f"`bench/results/realtime.json`, {rt['date']}, load {rt['load_before'][0]:.1f} -> {rt['load_after'][0]:.1f} "
           f"on 2 cores; cycles charged with CPU time (wall time per cycle beside it).", "",
           "| scene | variant | episodes | cycle mean ms | p95 ms | max ms | deadline misses | reached goal | "
           "collisions | wall ms per cycle (as loaded) | largest stage by p95 |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in rt["episodes"]:
        c = e["cycle_ms"]
        top = max(e["stage_ms_p95"], key=e["stage_ms_p95"].get)
        out.append(f"| {e['scene']} | {e['variant']} | {e['episodes']} | {c['mean']:.1f} | {c['p95']:.1f} | "
                   f"{c['max']:.1f} | {e['deadline_misses']}/{e['cycles']} | {e['reached_goal']} | {e['collisions']} | "
                   f"{e.get('wall_cycle_ms_mean', float('nan')):.0f} | {top} {e['stage_ms_p95'][top]:.1f} ms |")
    out += ["", "Model cost per configuration, same configurations and run (µs, wall time as loaded; ratios are what "
            f"to read). Source: the same run, `bench/results/realtime.json`, {rt['date']}, load "
            f"{rt['load_before'][0]:.1f} -> {rt['load_after'][0]:.1f}; tables: {TABLES}.",
            "", "| scene | field, known poses | field, tracker covariance | field, 6-step horizon | "
            "exact balls | coal | python-fcl | field accuracy vs coal | missed collisions |",
            "|---|---|---|---|---|---|---|---|---|"]
    for m in rt["models"]:
        u = m["us_per_config"]
        out.append(f"| {m['scene']} | {u['field, known poses']:.1f} | {u['field, with covariance']:.1f} | "
                   f"{u['field, 6-step horizon']:.1f} | {u.get('exact balls', float('nan')):.1f} | {u['coal']:.1f} | "
                   f"{u.get('python-fcl', float('nan')):.1f} | "
                   f"{m['field_vs_coal']['accuracy']:.4f} | {m['field_vs_coal']['missed_collisions']} |")
    return "\n".join(out)


def sweep_table(summary) -> str:
    out = ["| scene | variant | p_max | episodes | collisions | collision upper 95 % | <= p_max? | success [95 % CI] | "
           ">= 90 %? | time to goal s | median p95 cycle ms | deadline misses | held s |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in summary:
        hi = s["collision_ci"][1]
        slo, shi = s["success_ci"]
        ok_s = "yes" if slo >= 0.9 else ("no" if shi < 0.9 else "open")
        out.append(f"| {s['scene']} | {s['variant']} | {s['p_max']:g} | {s['n']} | "
                   f"{round(s['collision_rate'] * s['n'])} | {hi:.3f} | {'yes' if hi <= s['p_max'] else 'no'} | "
                   f"{s['success_rate']:.3f} [{slo:.3f}, {shi:.3f}] | {ok_s} | {s['time_to_goal']:.2f} | "
                   f"{s['cycle_ms_p95']:.0f} | {100 * s['deadline_miss_rate']:.1f} % | {s['hold_seconds']:.2f} |")
    return "\n".join(out)


def main() -> int:
    rt = json.loads((RESULTS / "realtime.json").read_text())
    print(loop_table(rt))
    cells = {}
    for name, (what, when) in SWEEPS.items():
        path = RESULTS / name
        if not path.is_file():
            continue
        rows = [r for r in read_rows(path) if not r.get("error")]
        n_err = sum(1 for r in read_rows(path) if r.get("error"))
        summary = summarise(rows)
        cells[name] = summary
        print(f"\n**{what}**: `bench/results/{name}` ({len(rows)} episodes, {n_err} error rows; the `fastron-ompl "
              f"sweep` command above with `--csv bench/results/{name}`), run {when}; table: {TABLES}.\n")
        print(sweep_table(summary))
    (RESULTS / "realtime_sweeps.json").write_text(json.dumps(cells, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
