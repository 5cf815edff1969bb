"""Seeded fuzzing of the bad-input classes of issue 19, in-process and small (the big corpus, with a
subprocess, a time and a memory limit per case, is ``bench/fuzz.py``; both share its generators).

Every case must end in a clean error (InputError / SceneError, or an OMPL state judged invalid) or,
for valid input, in a right answer: no crash, no wrongly accepted input, no valid input refused.
"""
import importlib.util
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def fuzz():
    spec = importlib.util.spec_from_file_location("bench_fuzz", ROOT / "bench" / "fuzz.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def ctx(fuzz):
    return fuzz.Context()


def _run(fuzz, ctx, cases):
    out = Counter()
    problems = []
    for c in cases:
        r = fuzz.execute(c, ctx)
        out[r["outcome"]] += 1
        if r["outcome"] not in ("clean_error", "accepted"):
            problems.append((c["id"], c.get("what"), r))
    return out, problems


PLANAR = ("planar_2dof", "planar_2dof_moving", "planar_2dof_crossing", "planar_4dof", "planar_4dof_moving",
          "tracking_demo")


def test_fuzz_scenes(fuzz, ctx):
    cases = fuzz.scene_cases(90, np.random.default_rng(11), bases=PLANAR)
    out, problems = _run(fuzz, ctx, cases)
    assert not problems, problems[:5]
    assert out["clean_error"] > 50 and out["accepted"] > 3      # both refusals and valid scenes were tried


def test_fuzz_model_inputs(fuzz, ctx):
    cases = fuzz.input_cases(160, np.random.default_rng(12))
    out, problems = _run(fuzz, ctx, cases)
    assert not problems, problems[:5]
    assert out["clean_error"] > 80 and out["accepted"] > 20
    assert {c["target"] for c in cases} == set(fuzz.MODEL_TARGETS)


def test_fuzz_model_files(fuzz, ctx):
    cases = fuzz.file_cases(80, np.random.default_rng(13))
    out, problems = _run(fuzz, ctx, cases)
    assert not problems, problems[:5]
    assert out["clean_error"] > 50 and out["accepted"] >= 3


def test_fuzz_tracker(fuzz, ctx):
    cases = fuzz.tracker_cases(10, np.random.default_rng(14))
    out, problems = _run(fuzz, ctx, cases)
    assert not problems, problems[:5]
