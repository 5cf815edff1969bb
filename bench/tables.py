"""Every table of BENCHMARKS.md, printed again from the committed results files (runs no benchmark).

    .venv/bin/python bench/tables.py            # every table, each after its Source line
    .venv/bin/python bench/tables.py --check    # exit 1, naming them, if BENCHMARKS.md has a table
                                                # these commands do not print row for row

Each entry of ``COMMANDS`` is the table command a BENCHMARKS.md table names (a bench script's
``--table FILE`` and the like); a new table in BENCHMARKS.md needs its command here, so that a table
can be neither copied by hand nor left behind by a changed script.
"""
from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
R = "bench/results/"

COMMANDS = [
    ["realtime_tables.py"],
    ["bench_model.py", "--table", R + "model_clutter_cloud.json"],
    ["bench_model.py", "--table", R + "model_shelf_bands.json"],
    ["bench_model.py", "--table", R + "model.json"],
    ["bench_ablation.py", "--table", R + "ablation_workspace.json"],
    ["bench_ablation.py", "--table", R + "ablation.json"],
    ["bench_planning.py", "--table", R + "planning_exact_balls.json"],
    ["bench_planning.py", "--table", R + "planning.json"],
    ["bench_planning.py", "--table", R + "planning_rrtconnect_e2e.json"],
    ["bench_tracking.py", "--table", R + "tracking.json"],
    ["bench_calibration.py", "--table", R + "calibration.json"],
    ["bench_dynamic_eval.py", "--summary", "--middle", "--table"],
    ["bench_dynamic_sigma.py", "--diagnose-table"],
    ["bench_label_efficiency.py", "--table"],
    ["bench_speed.py", "--table", R + "speed_before.json", R + "speed_after.json", R + "speed_after_d23f947.json"],
    ["bench_loop.py", "--table", R + "loop_panda_probabilistic.json", R + "loop_panda_fastron.json"],
    ["bench_support_growth.py", "--table", R + "support_growth.json"],
    ["bench_cloud_checker.py", "--table", R + "cloud_checker.json"],
    ["fuzz.py", "--table", R + "fuzz.json"],
    ["bench_path_risk.py", "--table", R + "path_risk.json"],
    ["bench_path_risk.py", "--table", R + "path_risk_shelf.json"],
    ["bench_exceeds.py", "--table", R + "exceeds.json"],
    ["bench_realtime.py", "--table"] + [R + f"realtime_rt_{b}_{r}.json" for r in (1, 2, 3) for b in ("before", "after")]
    + [R + f"realtime_rt_maxball_{r}.json" for r in (1, 2)],
    ["bench_realtime.py", "--table"] + [R + f"realtime_rt_hand_{b}.json" for b in ("before", "after", "maxball", "evade")],
    ["bench_arms.py", "--table", R + "arms.json", R + "arms_self.json"],
    ["bench_arms.py", "--table", R + "arms_tight_ur5_bins.json", R + "arms_tight_xarm7_bins.json",
     R + "arms_tight_z1_bins.json", R + "arms_tight_ur10_bins.json"],
    ["bench_arms.py", "--table", R + "arms_hybrid_ur10_bins.json", R + "arms_hybrid_z1_bins.json"],
    ["bench_arms.py", "--table", R + "arms_hybrid_ur10_bins_targets.json"],
    ["bench_hybrid_call.py", "--table", R + "hybrid_call_ur10_bins.json"],
    ["bench_arms.py", "--table", R + "arms_tight_ur5_bins_run1.json", R + "arms_tight_xarm7_bins_run1.json",
     R + "arms_tight_z1_bins_5mm.json"],
    ["bench_arms.py", "--table", R + "arms_tight_ur10_bins_full.json"],
    ["bench_arms.py", "--table", R + "arms_tight_ur10_bins_gamma150.json", R + "arms_tight_ur10_bins_gamma600.json"],
    ["bench_arms.py", "--table", R + "arms_inflation.json"],
    ["bench_arms.py", "--table"] + [R + f"arms_tight_ur3_bins_val{t}mm.json" for t in (8, 6, 5)],
    ["bench_arms.py", "--table", R + "arms_tight_ur3_bins_val_scaled.json"],
    ["bench_arms.py", "--table", R + "arms_tight_ur3_bins.json"],
    ["bench_arms.py", "--table", R + "arms_tight_ur3_bins_8mm.json"],
    ["bench_arms.py", "--table", R + "arms_tight_ur3_bins_5mm.json"],
    ["bench_arms.py", "--table", R + "arms_tight_ur3_bins_s11_seed1.json"],
    ["bench_arms.py", "--table", R + "arms_tight_ur10_bins_s11.json", R + "arms_tight_ur10_bins_s11_seed1.json"],
    ["diag_workspace.py", "--table", R + "diag_ur10_bins_dense.json", R + "diag_ur10_bins_msp20k.json",
     R + "diag_ur10_bins_msp20k_mu60k.json", R + "diag_ur10_bins_beta10.json"],
    ["diag_workspace.py", "--table", R + "diag_z1_bins_msp20k_mu60k.json"],
    ["bench_arms.py", "--table", R + "arms_tight_z1_bins_s11.json", R + "arms_tight_z1_bins_s11_5mm.json",
     R + "arms_tight_z1_bins_s11_5mm_seed1.json"],
] + [["sweep_report.py", "--csv", R + f"{name}.csv"]
     for name in ("sweep_4dof_ps1500", "sweep_4dof", "sweep_nomargin", "sweep", "sweep_2026-12-15")] + [
    ["sweep_report.py", "--csv", R + "sweep_path_risk_panda.csv", "--when", "2026-12-17 20:17-20:45 UTC, load 6-9"],
    ["sweep_report.py", "--csv", R + "sweep_path_risk_panda_final.csv", "--when", "2026-12-17 20:57-21:03 UTC, load 3-5"]]
# printed by the run itself and committed as such (bench_probability.py prints its table at the end)
PRINTED = [R + "probability.txt"]

SEPARATOR = re.compile(r"^\s*\|(\s*:?-+:?\s*\|)+\s*$")


def tables(lines: list[str]) -> list[tuple[int, list[str]]]:
    """(line index, rows without the separator) of each markdown table in ``lines``."""
    out, i = [], 0
    while i < len(lines) - 1:
        if lines[i].lstrip().startswith("|") and SEPARATOR.match(lines[i + 1]):
            j = i + 2
            while j < len(lines) and lines[j].lstrip().startswith("|"):
                j += 1
            out.append((i, [lines[i].strip()] + [x.strip() for x in lines[i + 2:j]]))
            i = j
        else:
            i += 1
    return out


def printed() -> str:
    """the output of every table command, and the committed printed outputs."""
    parts = []
    for cmd in COMMANDS:
        r = subprocess.run([sys.executable, str(ROOT / "bench" / cmd[0]), *cmd[1:]], cwd=ROOT,
                           capture_output=True, text=True, timeout=600)
        if r.returncode != 0:
            raise SystemExit(f"bench/{' '.join(cmd)} failed ({r.returncode}):\n{r.stderr[-2000:]}")
        parts.append(r.stdout)
    parts += [(ROOT / p).read_text(encoding="utf-8") for p in PRINTED]
    return "\n".join(parts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true", help="check BENCHMARKS.md's tables against the printed ones")
    ap.add_argument("--doc", default=str(ROOT / "BENCHMARKS.md"))
    args = ap.parse_args(argv)
    text = printed()
    if not args.check:
        print(text)
        return 0
    rows = {line.strip() for line in text.splitlines()}
    doc = Path(args.doc).read_text(encoding="utf-8").splitlines()
    bad = [(i, t) for i, t in tables(doc) if any(row not in rows for row in t)]
    for i, t in bad:
        missing = [row for row in t if row not in rows]
        print(f"{args.doc}:{i + 1}: {len(missing)} of {len(t)} rows printed by no table command, "
              f"first: {missing[0][:100]}")
    print(f"{len(tables(doc)) - len(bad)} of {len(tables(doc))} tables printed row for row by the table commands")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
