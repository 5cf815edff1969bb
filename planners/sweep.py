"""Safety-threshold sweeps: episodes over scenes x thresholds x seeds (x variants), in parallel.

A task is plain data (:class:`Task`: scene path, threshold, seed, variant, model kind, episode
length) and :func:`run_task` turns it into one CSV row (the episode summary), so the same tasks run
on the standard library's process pool (default) or on a Dask distributed cluster (``--dask
tcp://host:8786`` or a scheduler file; ``pip install 'fastron-ompl[cluster]'``); no OMPL object
crosses a process boundary. Rows are appended to the CSV as they finish (flushed), so an interrupted
sweep keeps its finished episodes and a rerun skips them (key: scene, variant, model, p_max, seed,
seconds). Rates get Wilson 95 % intervals.
"""
from __future__ import annotations

import csv
import math
import os
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fastron_ompl.errors import InputError
from fastron_ompl.planners.execution import SUMMARY_FIELDS

KEY_FIELDS = ("scene", "variant", "model", "p_max", "seed", "seconds", "mode")
CSV_FIELDS = ("scene_path",) + SUMMARY_FIELDS + ("seconds", "model_requested", "error", "risk_rule", "path_risk")


def one_blas_thread():
    """One BLAS thread for an episode, in whatever process runs it (pool or Dask worker): its
    matrices have a few hundred rows, where OpenBLAS' thread pool costs more than it gives (7-10x
    slower posterior fits on this 2-core machine, see BENCHMARKS.md)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


@dataclass(frozen=True)
class Task:
    scene: str                 # path of the scene file
    p_max: float
    seed: int
    variant: str = "ik"
    model: str = "auto"
    seconds: float = 10.0
    mode: str = "realtime"     # the episode's clock (fastron_ompl.planners.execution.MODES): compute charged by default
    risk_rule: str = "state"   # the loop's remaining-path check (LoopSettings.risk_rule) ...
    path_risk: float = 0.05    # ... and its path-risk budget under 'path'

    def key(self) -> tuple:
        return (Path(self.scene).stem, self.variant, self.model, f"{float(self.p_max):.6g}", str(int(self.seed)),
                f"{float(self.seconds):.6g}", self.mode, _rule_key(self.risk_rule, self.path_risk))


def _rule_key(rule, path_risk) -> str:
    # rows written before the risk rule was a sweep axis ran the per-state rule
    rule = str(rule or "state")
    return rule if rule == "state" else f"{rule}:{float(path_risk):.6g}"


def make_tasks(scenes, p_maxes, seeds, variants=("ik",), model="auto", seconds=10.0,
               mode: str = "realtime", risk_rules=("state",), path_risk: float = 0.05) -> list[Task]:
    """Seed-major order (every threshold and variant of seed 0 first), so partial sweeps are balanced."""
    from fastron_ompl.ompl_adapters import check_p_max
    from fastron_ompl.path_risk import check_risk
    from fastron_ompl.planners.execution import MODES
    from fastron_ompl.planners.replanning import RISK_RULES, VARIANTS

    if mode not in MODES:
        raise InputError(f"mode: expected one of {MODES}, got {mode!r}")
    for v in variants:
        if v not in VARIANTS:
            raise InputError(f"variants: expected values from {VARIANTS}, got {v!r}")
    for r in risk_rules:
        if r not in RISK_RULES:
            raise InputError(f"risk_rules: expected values from {RISK_RULES}, got {r!r}")
    path_risk = check_risk(path_risk)
    seeds = list(range(seeds)) if isinstance(seeds, int) else list(seeds)
    out = []
    for seed in seeds:
        for scene in scenes:
            for v in variants:
                for p in p_maxes:
                    for r in risk_rules:
                        out.append(Task(str(scene), check_p_max(p), int(seed), v, model, float(seconds), mode, r,
                                        path_risk))
    return out


def run_task(task: dict) -> dict:
    """Run one episode; returns its CSV row (an ``error`` column instead of raising)."""
    from fastron_ompl.planners.execution import simulate_episode
    from fastron_ompl.planners.replanning import LoopSettings

    t = Task(**task)
    row = {"scene_path": t.scene, "seconds": t.seconds, "model_requested": t.model, "error": "",
           "risk_rule": t.risk_rule, "path_risk": t.path_risk}
    try:
        with one_blas_thread():
            res = simulate_episode(t.scene, settings=LoopSettings(p_max=t.p_max, variant=t.variant, model=t.model,
                                                                  risk_rule=t.risk_rule, path_risk=t.path_risk),
                                   seed=t.seed, seconds=t.seconds, record=False, mode=t.mode)
        row.update(res.summary.row())
        row["model"] = t.model                           # the key column: the requested kind
        row["scene"] = Path(t.scene).stem                # and the scene file, as Task.key has it (a scene's
                                                         # `name` may differ from its file name)
    except Exception as e:                               # a failed episode is a row, not a lost sweep
        row.update({"scene": Path(t.scene).stem, "seed": t.seed, "p_max": t.p_max, "variant": t.variant,
                    "model": t.model, "error": f"{type(e).__name__}: {e} | {traceback.format_exc(limit=3)!r}"})
    return row


def row_key(row: dict) -> tuple:
    # rows written before 2026-12-17 have no mode column: they were lock-step
    return (str(row["scene"]), str(row["variant"]), str(row["model"]), f"{float(row['p_max']):.6g}",
            str(int(float(row["seed"]))), f"{float(row['seconds']):.6g}", str(row.get("mode") or "lockstep"),
            _rule_key(row.get("risk_rule"), row.get("path_risk") or 0.05))


def read_rows(path) -> list[dict]:
    """Rows of a sweep CSV; a torn last line (interrupted write) is ignored."""
    path = Path(path)
    if not path.is_file():
        return []
    rows = []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        # sweeps written before the real-time clock have no ``mode`` column: they ran lock-step
        lockstep = "mode" not in (reader.fieldnames or ())
        for r in reader:
            if lockstep:
                r["mode"] = "lockstep"
            if r.get("error") is None or any(r.get(k) in (None, "") for k in KEY_FIELDS):
                continue
            rows.append(r)
    return rows


class CsvAppender:
    """Append-only CSV: header once, one flushed (and fsynced) line per finished episode."""

    def __init__(self, path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        new = not self.path.is_file() or self.path.stat().st_size == 0
        if not new:
            with open(self.path, newline="") as f:
                header = next(csv.reader(f), [])
            if tuple(header) != CSV_FIELDS:                 # appended rows would shift under an old header
                missing = [k for k in CSV_FIELDS if k not in header]
                raise InputError(f"csv: {self.path} has other columns (missing: {', '.join(missing) or 'none'}; "
                                 "written by an older version): give a new file")
            with open(self.path, "rb") as f:                 # a torn last line: end it first
                f.seek(-1, os.SEEK_END)
                torn = f.read(1) != b"\n"
        self.f = open(self.path, "a", newline="")
        if not new and torn:
            self.f.write("\n")
        self.w = csv.DictWriter(self.f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        if new:
            self.w.writeheader()
            self.f.flush()

    def write(self, row: dict) -> None:
        self.w.writerow(row)
        self.f.flush()
        os.fsync(self.f.fileno())

    def close(self):
        self.f.close()


def _dask_client(address: str):
    try:
        from distributed import Client
    except ImportError:
        raise InputError("dask: the Dask executor needs the 'cluster' extra (pip install 'fastron-ompl[cluster]')") \
            from None
    if address.endswith(".json") and Path(address).is_file():
        return Client(scheduler_file=address)
    return Client(address)


def _collect(finished, out, bar) -> int:
    """Append each finished future's row as it arrives (an interrupted sweep keeps them); the number
    of rows that carry an error."""
    n_err = 0
    for fut in finished:
        row = fut.result()
        n_err += bool(row.get("error"))
        out.write(row)
        if bar is not None:
            bar.update(1)
    return n_err


def run_sweep(tasks, csv_path, workers: int = 2, dask=None, progress: bool = True, limit: int | None = None) -> dict:
    """Run the tasks not yet in ``csv_path``; append each finished row. ``dask``: an address, a
    scheduler-file path or a ``distributed.Client``; else a process pool of ``workers``.
    ``limit``: stop after that many new episodes (tests: an interrupted sweep). Returns counts."""
    done = {row_key(r) for r in read_rows(csv_path)}
    todo = [t for t in tasks if t.key() not in done]
    if limit is not None:
        todo = todo[:int(limit)]
    out = CsvAppender(csv_path)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(todo), desc="episodes", unit="ep", dynamic_ncols=True)
    n_err = 0
    try:
        if not todo:
            pass
        elif dask is not None:
            from distributed import as_completed as dask_as_completed

            client = _dask_client(dask) if isinstance(dask, str) else dask
            futures = [client.submit(run_task, asdict(t), pure=False) for t in todo]
            try:
                n_err = _collect(dask_as_completed(futures), out, bar)
            finally:
                for fut in futures:
                    fut.cancel()
                if isinstance(dask, str):
                    client.close()
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed

            if int(workers) < 1:
                raise InputError(f"workers: expected an integer >= 1, got {workers!r}")
            with ProcessPoolExecutor(max_workers=int(workers), mp_context=mp.get_context("spawn")) as ex:
                futures = [ex.submit(run_task, asdict(t)) for t in todo]
                try:
                    n_err = _collect(as_completed(futures), out, bar)
                except KeyboardInterrupt:
                    for fut in futures:
                        fut.cancel()
                    raise
    finally:
        out.close()
        if bar is not None:
            bar.close()
    return {"skipped": len(tasks) - len([t for t in tasks if t.key() not in done]), "ran": len(todo), "errors": n_err}


# ---------------------------------------------------------------------------- summary

def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial rate ``k / n``."""
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def _b(v) -> bool:
    return str(v).strip().lower() in ("true", "1")


def _median(rows, k) -> float:
    v = [float(r[k]) for r in rows if r.get(k) not in (None, "")]
    return float(np.median(v)) if v else float("nan")


def _sum(rows, k) -> float:
    return float(sum(float(r[k]) for r in rows if r.get(k) not in (None, "")))


def summarise(rows) -> list[dict]:
    """Per (scene, variant, model, p_max, clock): episodes, collision and success rates with 95 %
    CIs, mean time to goal (reached), mean replans, mean cycle time, median per-episode p95 cycle
    time, the share of cycles over their deadline and the median time held still."""
    groups: dict = {}
    for r in rows:
        if r.get("error"):
            continue
        k = (r["scene"], r["variant"], r["model"], float(r["p_max"]), str(r.get("mode") or "lockstep"),
             _rule_key(r.get("risk_rule"), r.get("path_risk") or 0.05))
        groups.setdefault(k, []).append(r)
    out = []
    for (scene, variant, model, p, mode, rule), rs in sorted(groups.items()):
        n = len(rs)
        kc = sum(_b(r["collision"]) for r in rs)
        ks = sum(_b(r["success"]) for r in rs)
        ttg = [float(r["time_to_goal"]) for r in rs if _b(r["reached_goal"])]
        out.append({"scene": scene, "variant": variant, "model": model, "p_max": p, "n": n,
                    "collision_rate": kc / n, "collision_ci": wilson(kc, n),
                    "success_rate": ks / n, "success_ci": wilson(ks, n),
                    "time_to_goal": float(np.mean(ttg)) if ttg else float("nan"),
                    "replans": float(np.mean([float(r["n_replans"]) for r in rs])),
                    "cycle_ms": float(np.mean([float(r["cycle_ms_mean"]) for r in rs])), "mode": mode,
                    "cycle_ms_p95": _median(rs, "cycle_ms_p95"), "deadline_miss_rate":
                        _sum(rs, "deadline_misses") / max(1.0, _sum(rs, "n_cycles")),
                    "hold_seconds": _median(rs, "hold_seconds"), "risk_rule": rule})
    return out


def format_table(summary, markdown: bool = False) -> str:
    # the risk-rule column only when a rule other than the per-state one is in the table (older
    # tables print as they did)
    rule = any(s.get("risk_rule", "state") != "state" for s in summary)
    head = ["scene", "variant", "model", "clock", "p_max"] + (["risk rule"] if rule else []) + [
        "episodes", "collision rate [95% CI]", "success rate [95% CI]", "time to goal s", "replans", "cycle ms",
        "cycle p95 ms", "deadline misses", "held s"]
    lines = []
    if markdown:
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    else:
        lines.append("  ".join(head))
    for s in summary:
        cells = [s["scene"], s["variant"], s["model"], s.get("mode", "lockstep"), f"{s['p_max']:g}"] + (
            [s.get("risk_rule", "state")] if rule else []) + [str(s["n"]),
                 f"{s['collision_rate']:.3f} [{s['collision_ci'][0]:.3f}, {s['collision_ci'][1]:.3f}]",
                 f"{s['success_rate']:.3f} [{s['success_ci'][0]:.3f}, {s['success_ci'][1]:.3f}]",
                 f"{s['time_to_goal']:.2f}", f"{s['replans']:.1f}", f"{s['cycle_ms']:.0f}",
                 f"{s.get('cycle_ms_p95', float('nan')):.0f}", f"{100 * s.get('deadline_miss_rate', 0.0):.1f} %",
                 f"{s.get('hold_seconds', float('nan')):.2f}"]
        lines.append(("| " + " | ".join(cells) + " |") if markdown else "  ".join(cells))
    return "\n".join(lines)


def plot_summary(summary, out) -> Path:
    """Collision rate and success rate versus p_max with 95 % CIs, one line per scene/variant."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    series: dict = {}
    for s in summary:
        series.setdefault(f"{s['scene']} / {s['variant']} / {s.get('risk_rule', 'state')}", []).append(s)
    for label, ss in series.items():
        ss = sorted(ss, key=lambda s: s["p_max"])
        x = np.array([s["p_max"] for s in ss])
        for ax, key in zip(axes, ("collision", "success")):
            y = np.array([s[f"{key}_rate"] for s in ss])
            lo = np.array([s[f"{key}_ci"][0] for s in ss])
            hi = np.array([s[f"{key}_ci"][1] for s in ss])
            ax.errorbar(x, y, yerr=[np.maximum(y - lo, 0), np.maximum(hi - y, 0)], marker="o", capsize=3, label=label)
    xs = sorted({s["p_max"] for s in summary})
    if xs:
        axes[0].plot(xs, xs, "k--", lw=1, label="rate = p_max")
    axes[0].set(xlabel="p_max", ylabel="executed collision rate", title="collisions (95% Wilson CI)")
    axes[1].set(xlabel="p_max", ylabel="success rate", title="goal reached in time, no collision", ylim=(0, 1.02))
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
