"""Sweeps: plain-data tasks through the process pool and a local Dask cluster (loopback), append-only
CSV with resume after interruption, Wilson intervals, summary table, plot."""
import csv

import numpy as np
import pytest

from fastron_ompl.cli.main import main
from fastron_ompl.errors import InputError
from fastron_ompl.planners.sweep import (
    Task,
    make_tasks,
    one_blas_thread,
    read_rows,
    row_key,
    run_sweep,
    run_task,
    summarise,
    wilson,
)
from fastron_ompl.world.scene import scenes_dir

SCENE = str(scenes_dir() / "planar_2dof_crossing.yaml")


def _tasks(mode="lockstep"):
    return make_tasks([SCENE], [0.05, 0.2], 2, variants=("ik",), model="fastron", seconds=2.0, mode=mode)


def test_tasks_are_plain_data_and_a_task_is_reproducible():
    tasks = _tasks()
    assert len(tasks) == 4 and all(isinstance(t, Task) for t in tasks)
    assert [t.seed for t in tasks] == [0, 0, 1, 1]                       # seed-major
    from dataclasses import asdict
    d = asdict(tasks[0])
    assert set(d) == {"scene", "p_max", "seed", "variant", "model", "seconds", "mode", "risk_rule", "path_risk"}
    assert all(isinstance(v, (str, int, float)) for v in d.values())
    a, b = run_task(d), run_task(d)
    assert a["error"] == "" and row_key(a) == tasks[0].key()
    for k in ("collision", "success", "reached_goal", "min_clearance", "n_replans", "path_length"):
        assert a[k] == b[k]
    bad = run_task({**d, "scene": "missing.yaml"})                       # an error is a row
    assert "missing.yaml" in bad["error"]
    with pytest.raises(InputError, match="variants"):
        make_tasks([SCENE], [0.1], 1, variants=("nope",))


def test_process_pool_sweep_resumes_after_interruption(tmp_path):
    out = tmp_path / "sweep.csv"
    tasks = _tasks()
    c1 = run_sweep(tasks, out, workers=2, progress=False, limit=2)       # interrupted after 2 episodes
    assert c1 == {"skipped": 0, "ran": 2, "errors": 0}
    with open(out, "a") as f:                                            # a torn line from a killed run
        f.write(SCENE + ",planar_2dof_cross")
    first = {row_key(r) for r in read_rows(out)}
    assert len(first) == 2
    c2 = run_sweep(tasks, out, workers=2, progress=False)
    assert c2 == {"skipped": 2, "ran": 2, "errors": 0}
    rows = read_rows(out)
    assert sorted(row_key(r) for r in rows) == sorted(t.key() for t in tasks)   # each once, none lost
    c3 = run_sweep(tasks, out, workers=2, progress=False)
    assert c3["ran"] == 0 and c3["skipped"] == 4
    with open(out) as f:
        assert sum(1 for _ in csv.reader(f)) == 1 + 4 + 1                # header, rows, the torn line
    s = summarise(rows)
    assert [x["p_max"] for x in s] == [0.05, 0.2] and all(x["n"] == 2 for x in s)


def test_risk_rules_are_a_sweep_axis(tmp_path):
    """The loop's remaining-path rule (per-state p_max or path-risk bound) is part of a task and of
    its row's key; a CSV with the columns of an older version is refused, not appended to."""
    tasks = make_tasks([SCENE], [0.2], 1, variants=("workspace",), seconds=1.0, risk_rules=("state", "path"),
                       path_risk=0.1)
    assert [(t.risk_rule, t.path_risk) for t in tasks] == [("state", 0.1), ("path", 0.1)]
    assert len({t.key() for t in tasks}) == 2
    out = tmp_path / "sweep.csv"
    assert run_sweep(tasks, out, workers=1, progress=False) == {"skipped": 0, "ran": 2, "errors": 0}
    rows = read_rows(out)
    assert sorted(r["risk_rule"] for r in rows) == ["path", "state"]
    assert sorted(row_key(r) for r in rows) == sorted(t.key() for t in tasks)
    assert sorted(s["risk_rule"] for s in summarise(rows)) == ["path:0.1", "state"]
    from fastron_ompl.planners.sweep import format_table
    assert "| realtime | 0.2 | path:0.1 | 1 |" in format_table(summarise(rows), markdown=True)
    with pytest.raises(InputError, match="risk_rules"):
        make_tasks([SCENE], [0.1], 1, variants=("workspace",), risk_rules=("segment",))
    with pytest.raises(InputError, match="path_risk"):
        make_tasks([SCENE], [0.1], 1, variants=("workspace",), risk_rules=("path",), path_risk=0.0)
    old = tmp_path / "old.csv"
    old.write_text("scene_path,scene,seed\nx,y,0\n")
    with pytest.raises(InputError, match="csv.*risk_rule"):
        run_sweep(tasks, old, workers=1, progress=False)


def test_resume_keys_on_the_scene_file_when_its_name_differs(tmp_path):
    """A scene whose ``name`` is not its file name: its rows must still be found on a rerun."""
    import yaml
    data = yaml.safe_load(open(SCENE))
    data["name"] = "renamed"
    data["robot"]["urdf"] = str(scenes_dir() / data["robot"]["urdf"])
    scene = tmp_path / "copy_of_crossing.yaml"
    scene.write_text(yaml.safe_dump(data))
    tasks = make_tasks([str(scene)], [0.2], 1, variants=("ik",), model="fastron", seconds=1.0)
    out = tmp_path / "sweep.csv"
    assert run_sweep(tasks, out, workers=1, progress=False)["ran"] == 1
    assert run_sweep(tasks, out, workers=1, progress=False) == {"skipped": 1, "ran": 0, "errors": 0}
    assert [x["scene"] for x in summarise(read_rows(out))] == ["copy_of_crossing"]


def test_dask_local_cluster_sweep_matches_the_pool(tmp_path):
    distributed = pytest.importorskip("distributed")
    tasks = _tasks()[:2]
    pool_csv, dask_csv = tmp_path / "pool.csv", tmp_path / "dask.csv"
    run_sweep(tasks, pool_csv, workers=1, progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        c = run_sweep(tasks, dask_csv, dask=cluster.scheduler_address, progress=False)
    assert c == {"skipped": 0, "ran": 2, "errors": 0}
    key = lambda r: row_key(r)                                            # noqa: E731
    a = {key(r): r for r in read_rows(pool_csv)}
    b = {key(r): r for r in read_rows(dask_csv)}
    assert a.keys() == b.keys()
    for k in a:                                                           # same task, same episode
        for f in ("collision", "success", "min_clearance", "n_replans", "path_length"):
            assert a[k][f] == b[k][f]


def test_an_episode_runs_with_one_blas_thread_whatever_the_executor():
    """run_task limits BLAS itself, so a Dask worker (whose environment the sweep does not set)
    gets the same one thread as a pool worker; the caller's setting is restored afterwards."""
    from threadpoolctl import threadpool_info

    def blas_threads():
        return {i["filepath"]: i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    before = blas_threads()
    assert before                                                         # numpy's OpenBLAS is loaded
    with one_blas_thread():
        assert set(blas_threads().values()) == {1}
    assert blas_threads() == before


def test_wilson_interval():
    lo, hi = wilson(0, 200)
    assert lo == 0.0 and 0.015 < hi < 0.02                               # the "rule of three"-like bound
    lo, hi = wilson(50, 100)
    assert np.isclose(0.5 - lo, hi - 0.5) and 0.40 < lo < 0.41
    assert np.isnan(wilson(0, 0)[0])


def test_sweep_cli_table_and_plot(tmp_path, capsys):
    out = tmp_path / "s.csv"
    png = tmp_path / "s.png"
    rc = main(["sweep", SCENE, "--p-max", "0.1", "--seeds", "1", "--workers", "1", "--variants", "ik", "--model", "fastron",
               "--seconds", "2", "--csv", str(out), "--plot", str(png), "--no-progress", "--markdown"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "| planar_2dof_crossing | ik | fastron | realtime | 0.1 | 1 |" in text      # no rule column: all 'state'
    assert png.stat().st_size > 5000
    assert main(["sweep", SCENE, "--p-max", "0.1,x", "--csv", str(out)]) == 2
    assert "--p-max" in capsys.readouterr().err
