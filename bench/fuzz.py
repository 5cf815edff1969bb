"""Fuzz corpus for bad input (issue 19): scenes, model inputs (models and OMPL adapters), model files,
tracker sequences. Every case runs in a worker subprocess with a time and a memory limit; a case
that overruns the time is a *hang*, one that kills its worker or raises anything but InputError /
SceneError is a *crash*, bad input that gets an answer (or a wrong answer) is *wrongly accepted*.

    .venv/bin/python bench/fuzz.py                      # full corpus -> bench/results/fuzz.json
    .venv/bin/python bench/fuzz.py --scenes 100 --inputs 50 --files 30 --tracker 20 --out /tmp/f.json

Prints per area: tried / clean error / accepted (valid input, right answer) / wrongly accepted /
wrongly rejected (valid input refused) / crash / hang. Cases are generated from one seed
(``--seed``), so a run is reproducible; the JSON keeps every non-clean case with its detail.

The generators and the case runner are also used in-process by ``tests/test_fuzz.py``.
"""
from __future__ import annotations

import argparse
import base64
import copy
import json
import os
import select
import subprocess
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

OUTCOMES = ("clean_error", "accepted", "wrongly_accepted", "wrongly_rejected", "crash", "hang")
AREAS = ("scenes", "model_inputs", "model_files", "tracker")
SCENE_NAMES = ("planar_2dof", "planar_2dof_moving", "planar_2dof_crossing", "planar_4dof", "planar_4dof_crossing",
               "planar_4dof_moving", "tracking_demo", "panda_shelf", "panda_moving")


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def _pick(rng, seq):
    return seq[int(rng.integers(len(seq)))]


# ============================================================================ scene cases

def _yaml_dump(data) -> bytes:
    import yaml

    return yaml.safe_dump(data, sort_keys=False).encode()


def _scene_texts() -> dict:
    from fastron_ompl.world.scene import scenes_dir

    return {n: (scenes_dir() / f"{n}.yaml").read_bytes() for n in SCENE_NAMES}


def _fields(data):
    """Paths to mutate: (path tuple, kind, bounds key or None) for the fields present or addable."""
    from fastron_ompl.world.scene import ModelSettings, SensorSettings, TrackerSettings

    out = []
    for sec, cls in (("model", ModelSettings), ("sensor", SensorSettings), ("tracker", TrackerSettings)):
        for f in cls.__dataclass_fields__.values():
            kind = "str" if f.name in getattr(cls, "KINDS", {}) else ("bool" if f.type == "bool" else
                                                                      ("int" if f.type == "int" else "num"))
            out.append(((sec, f.name), kind, f.default is None))
    for i, o in enumerate(data.get("obstacles") or []):
        if not isinstance(o, dict):
            continue
        out.append((("obstacles", i, "name"), "str", False))
        out.append((("obstacles", i, "shape"), "str", False))
        for k in ("position", "rpy", "size"):
            if k in o or k != "size":
                out.append((("obstacles", i, k), "vec", False))
        for k in ("radius", "length"):
            if k in o:
                out.append((("obstacles", i, k), "num", False))
        m = o.get("motion")
        if isinstance(m, dict):
            out.append((("obstacles", i, "motion", "type"), "str", False))
            for k, v in m.items():
                if k in ("type", "changes"):
                    continue
                if isinstance(v, bool):
                    out.append((("obstacles", i, "motion", k), "bool", False))
                elif isinstance(v, list):
                    out.append((("obstacles", i, "motion", k), "vec", False))
                else:
                    out.append((("obstacles", i, "motion", k), "num", False))
    out += [(("problem", "start"), "vec", False), (("problem", "goal"), "vec", False), (("name",), "str", False),
            (("seed",), "int", False)]
    rb = data.get("robot") or {}
    for k in ("name", "urdf"):
        if k in rb:
            out.append((("robot", k), "str", False))
    return out


def _bounds_for(path):
    """(lo, hi, kind) of a field path, from the loader's own tables (None when unbounded)."""
    from fastron_ompl.validation import SETTING_BOUNDS
    from fastron_ompl.world.scene import MAX_SEED, MOTION_BOUNDS, OBSTACLE_BOUNDS

    if path[0] in ("model", "sensor", "tracker"):
        b = SETTING_BOUNDS.get(f"{path[0]}.{path[1]}") or SETTING_BOUNDS.get(path[1])
        return b
    if path[0] == "obstacles" and len(path) == 3 and path[2] in OBSTACLE_BOUNDS:
        lo, hi = OBSTACLE_BOUNDS[path[2]]
        return (lo, hi, "num")
    if path[0] == "obstacles" and len(path) == 4 and path[3] in MOTION_BOUNDS:
        lo, hi = MOTION_BOUNDS[path[3]]
        return (lo, hi, "num")
    if path == ("seed",):
        return (-MAX_SEED, MAX_SEED, "int")
    return None


def _get(data, path):
    d = data
    for k in path:
        d = d[k]
    return d


def _put(data, path, value):
    d = data
    for k in path[:-1]:
        if isinstance(d, dict) and k not in d:
            d[k] = {}
        d = d[k]
    d[path[-1]] = value


def _out_of_range(rng, lo, hi, kind):
    if kind == "int":
        return int(_pick(rng, [hi + 1, hi * 10 + 7, 10**30, lo - 1 if lo > -10**18 else -10**30, -(10**20)]))
    choices = [hi * (1.0 + rng.uniform(0.01, 10)) + 1e-9, 1e30, 1e300, -1e300, -1e30]
    if kind == "open":
        choices.append(lo)
    if kind == "open_high":
        choices.append(hi)
    if lo > 0:
        choices += [0.0, lo * rng.uniform(0, 0.99), -lo]
    elif lo == 0:
        choices.append(-rng.uniform(1e-6, 10))
    else:
        choices.append(lo * (1.0 + rng.uniform(0.01, 10)) - 1e-9)
    return float(_pick(rng, choices))


WRONG_TYPES = {
    "num": [True, False, "1.5", "0", [1.0], {"a": 1.0}, "nan", "1e3"],
    "int": [True, 1.5, "5", [3], {"n": 1}, 2.0000001],
    "str": [["x"], {"x": 1}, 12, True, 3.5, [], None],
    "bool": [1, 0, "true", "yes", [True], None, 0.0],
    "vec": [[True, 0.0, 0.0], ["0.1", "0", "0"], [[0.1, 0.2, 0.3]], "0.1 0.2 0.3", 5, {"x": 1}, [None, 0, 0],
            [False, True]],
}
NOT_URDF = ["/etc/hostname", "/etc/passwd", "/bin/ls", "/", "/nonexistent/robot.urdf", "SELF", "/proc/cpuinfo",
            "/dev/null"]


def _bomb(rng) -> str:
    levels, fan = int(rng.integers(6, 11)), int(rng.integers(8, 16))
    lines = [f"l0: &l0 [{', '.join(['lol'] * fan)}]"]
    for k in range(1, levels):
        lines.append(f"l{k}: &l{k} [{', '.join([f'*l{k - 1}'] * fan)}]")
    lines.append(f"name: [{', '.join([f'*l{levels - 1}'] * fan)}]")
    return "\n".join(lines) + "\n"


def scene_cases(n: int, rng: np.random.Generator, bases=SCENE_NAMES) -> list[dict]:
    """``n`` scene cases: a base scene (one of ``bases``) and a mutation of a known class
    (``expect`` 'reject' when the result must be refused, 'accept' for controls, 'either' for
    mutations that may stay valid)."""
    import yaml

    texts = _scene_texts()
    classes = ["range", "range", "range", "type", "type", "type", "dup", "unknown", "missing", "encoding",
               "bomb", "deep", "huge", "urdf", "limits", "perturb", "textual", "textual", "valid"]
    out = []
    for i in range(n):
        base = _pick(rng, list(bases))
        data = yaml.safe_load(texts[base])
        cls = classes[i % len(classes)] if i < len(classes) else _pick(rng, classes)
        expect, raw, what = "reject", None, cls
        if cls == "range":
            cands = [f for f in _fields(data) if _bounds_for(f[0]) is not None]
            path, kind, _ = _pick(rng, cands)
            lo, hi, bkind = _bounds_for(path)
            v = _out_of_range(rng, lo, hi, bkind)
            if kind == "vec":
                cur = _get(data, path) if _has(data, path) else [0.0, 0.0, 0.0]
                cur = list(cur) if isinstance(cur, list) and cur else [0.0, 0.0, 0.0]
                if cur and isinstance(cur[0], list):      # waypoints
                    cur = copy.deepcopy(cur)
                    cur[int(rng.integers(len(cur)))][int(rng.integers(3))] = v
                else:
                    cur[int(rng.integers(len(cur)))] = v
                v = cur
            _put(data, path, v)
            what = f"range {'.'.join(map(str, path))}={v!r}"[:120]
        elif cls == "type":
            path, kind, optional = _pick(rng, _fields(data))
            choices = [w for w in WRONG_TYPES[kind] if not (w is None and optional)]
            if path[-1] in ("size",) and kind == "vec":
                choices = [w for w in choices if w != 5]
            v = copy.deepcopy(_pick(rng, choices))
            if kind == "vec" and path[-1] == "points":
                v = [v, [0.5, 0.5, 0.0]]
            _put(data, path, v)
            what = f"type {'.'.join(map(str, path))}={v!r}"[:120]
        elif cls == "dup":
            keys = [k for k in data if k in ("name", "seed", "robot", "problem", "model", "sensor", "tracker")]
            k = _pick(rng, keys)
            raw = _yaml_dump(data) + yaml.safe_dump({k: data[k]}, default_flow_style=True).encode()
            what = f"duplicate {k}"
        elif cls == "unknown":
            target = _pick(rng, ["top", "model", "problem", "obstacle", "motion", "robot"])
            key = _pick(rng, ["colour", "gama", "Gamma", "speeed", "extra", "1", "null"])
            if target == "top":
                data[key] = 1
            elif target == "obstacle" and data.get("obstacles"):
                data["obstacles"][0][key] = 1
            elif target == "motion" and data.get("obstacles") and isinstance(data["obstacles"][0].get("motion"), dict):
                data["obstacles"][0]["motion"][key] = 1
            elif target in data and isinstance(data[target], dict):
                data[target][key] = 1
            else:
                data[key] = 1
            what = f"unknown key {key} in {target}"
        elif cls == "missing":
            opts = [("robot",), ("problem",), ("problem", "start"), ("problem", "goal")]
            if data.get("obstacles"):
                o = data["obstacles"][0]
                opts += [("obstacles", 0, k) for k in ("shape", "position", "size", "radius") if k in o]
                if isinstance(o.get("motion"), dict) and o["motion"].get("type") not in (None, "static"):
                    opts.append(("obstacles", 0, "motion", "type"))
            path = _pick(rng, opts)
            del _get(data, path[:-1])[path[-1]]
            what = f"missing {'.'.join(map(str, path))}"
        elif cls == "encoding":
            txt = _yaml_dump(data)
            mode = _pick(rng, ["utf16", "utf32", "latin1", "badbyte", "nul", "binary", "bom-utf16"])
            if mode == "utf16":
                raw = txt.decode().encode("utf-16")
            elif mode == "utf32":
                raw = txt.decode().encode("utf-32")
            elif mode == "latin1":
                raw = txt + "# caf\u00e9\n".encode("latin-1")
            elif mode == "badbyte":
                k = int(rng.integers(len(txt)))
                raw = txt[:k] + bytes([int(rng.integers(0x80, 0x100))]) + b"\xff" + txt[k:]
            elif mode == "nul":
                k = int(rng.integers(len(txt)))
                raw = txt[:k] + b"\x00" + txt[k:]
            elif mode == "binary":
                raw = rng.integers(0, 256, size=int(rng.integers(16, 4096))).astype(np.uint8).tobytes() + b"\xff\xfe"
            else:
                raw = b"\xff\xfe" + txt.decode().encode("utf-16-le")
            what = f"encoding {mode}"
        elif cls == "bomb":
            raw = _bomb(rng).encode()
            if rng.random() < 0.5:
                raw = _yaml_dump(data).replace(b"\nname:", b"\nname_:", 1) + raw
                raw = raw.replace(b"name_:", b"unused:", 1)
            what = "alias bomb"
        elif cls == "deep":
            d = int(rng.integers(33, 20000))
            mode = _pick(rng, ["brackets", "braces", "block", "recursive"])
            if mode == "brackets":
                raw = b"name: " + b"[" * d + b"]" * d + b"\n"
            elif mode == "braces":
                raw = b"model: " + b"{a: " * d + b"1" + b"}" * d + b"\n"
            elif mode == "block":
                d = min(d, 400)
                raw = "".join("  " * k + f"k{k}:\n" for k in range(d)).encode() + b"  " * d + b"1\n"
            else:
                raw = _yaml_dump(data) + b"extra: &r [1, *r]\n"
            what = f"deep {mode} {d}"
        elif cls == "huge":
            raw = _yaml_dump(data) + b"# " + b"x" * (int(rng.integers(1, 4)) << 20) + b"\n"
            what = "huge file"
        elif cls == "urdf":
            data["robot"] = {"urdf": _pick(rng, NOT_URDF)}
            what = f"urdf {data['robot']['urdf']}"
        elif cls == "limits":
            key = _pick(rng, ["start", "goal"])
            q = list(data["problem"][key])
            q[int(rng.integers(len(q)))] = float(_pick(rng, [10.0, -10.0, 1e6, 4.0, -1e300]))
            data["problem"][key] = q
            what = f"limits problem.{key}"
        elif cls == "perturb":
            expect = "either"
            cands = [f for f in _fields(data) if f[1] in ("num", "int") and _has(data, f[0])
                     and isinstance(_get(data, f[0]), (int, float)) and not isinstance(_get(data, f[0]), bool)]
            if cands:
                path, kind, _ = _pick(rng, cands)
                v = _get(data, path)
                v = int(max(0, round(v * rng.uniform(0.5, 1.5)))) if kind == "int" else float(v) * rng.uniform(0.5, 1.5)
                _put(data, path, v)
                what = f"perturb {'.'.join(map(str, path))}={v!r}"
        elif cls == "textual":
            expect = "either"
            txt = bytearray(texts[base])
            mode = _pick(rng, ["flip", "delete-line", "dup-line", "truncate", "swap-chars"])
            lines = txt.split(b"\n")
            if mode == "flip":
                for _ in range(int(rng.integers(1, 4))):
                    k = int(rng.integers(len(txt)))
                    txt[k] = int(_pick(rng, list(b" :-[]{}&*!|>'\"#,0123456789.eEaz\t\n")))
                raw = bytes(txt)
            elif mode == "delete-line":
                del lines[int(rng.integers(len(lines)))]
                raw = b"\n".join(lines)
            elif mode == "dup-line":
                k = int(rng.integers(len(lines)))
                lines.insert(k, lines[k])
                raw = b"\n".join(lines)
            elif mode == "truncate":
                raw = bytes(txt[: int(rng.integers(len(txt)))])
            else:
                k = int(rng.integers(len(txt) - 1))
                txt[k], txt[k + 1] = txt[k + 1], txt[k]
                raw = bytes(txt)
            what = f"textual {mode}"
        elif cls == "valid":
            expect = "accept"
            raw = texts[base]
            what = "unchanged"
        if raw is None:
            raw = _yaml_dump(data)
        out.append({"area": "scenes", "id": f"scene-{i}", "class": cls, "base": base, "what": what,
                    "expect": expect, "data": _b64(raw)})
    return out


def _has(data, path):
    try:
        _get(data, path)
        return True
    except (KeyError, IndexError, TypeError):
        return False


# ============================================================================ model-input cases

MODEL_TARGETS = ("fastron_fk", "fastron_joint", "per_link", "workspace", "probabilistic", "gp", "hybrid",
                 "horizon", "handle", "ompl_state", "ompl_motion")
METHODS = ("collision_probability", "predict", "predict_proba", "decision_function")


def _input_value(rng, cls, nq):
    """A JSON-able description of a query input of class ``cls`` (rebuilt in the worker)."""
    n = int(rng.integers(0, 6)) if cls != "one-row" else 1
    if cls == "valid":
        return {"rows": n, "fmt": _pick(rng, ["float64", "float32", "int", "list", "fortran", "slice"])}
    return {"rows": max(n, 1)}


INPUT_CLASSES_REJECT = ("width-minus", "width-plus", "width-zero", "shape-0", "3-D", "4-D", "scalar", "string",
                        "strings", "ragged", "nan", "inf", "-inf", "complex", "object", "none", "dict", "bool",
                        "bytes")
INPUT_CLASSES_ACCEPT = ("valid", "one-row", "empty")


def input_cases(n: int, rng: np.random.Generator) -> list[dict]:
    out = []
    for i in range(n):
        target = MODEL_TARGETS[i % len(MODEL_TARGETS)] if i < 3 * len(MODEL_TARGETS) else _pick(rng, MODEL_TARGETS)
        if target.startswith("ompl"):
            cls = _pick(rng, ["in-bounds", "out-of-bounds", "nan", "inf", "huge", "huge", "edge"])
            expect = "accept" if cls in ("in-bounds", "edge") else "reject"
            out.append({"area": "model_inputs", "id": f"input-{i}", "target": target, "class": cls,
                        "expect": expect, "seed": int(rng.integers(2**31)), "what": f"{target} {cls}"})
            continue
        reject = rng.random() < 0.75
        cls = _pick(rng, INPUT_CLASSES_REJECT if reject else INPUT_CLASSES_ACCEPT)
        if target in ("horizon", "handle"):
            method = "collision_probability"
        elif target == "gp":            # its predict is the posterior of the distance, not labels
            method = _pick(rng, ["collision_probability", "predict_proba"])
        elif target == "hybrid":
            method = _pick(rng, ["collision_probability", "predict"])
        else:
            method = _pick(rng, METHODS)
        out.append({"area": "model_inputs", "id": f"input-{i}", "target": target, "method": method, "class": cls,
                    "expect": "reject" if reject else "accept", "seed": int(rng.integers(2**31)),
                    "what": f"{target}.{method} {cls}"})
    return out


def build_input(cls, nq, rng):
    """The query input of a model-input case."""
    rows = int(rng.integers(1, 6))
    Q = rng.uniform(-1.0, 1.0, size=(rows, nq)) * 0.9
    if cls == "valid":
        fmt = _pick(rng, ["float64", "float32", "int", "list", "fortran", "slice"])
        if fmt == "float32":
            return Q.astype(np.float32)
        if fmt == "int":
            return np.zeros((rows, nq), dtype=np.int64)
        if fmt == "list":
            return Q.tolist()
        if fmt == "fortran":
            return np.asfortranarray(Q)
        return np.hstack([Q, Q])[:, ::2][:, :nq]
    if cls == "one-row":
        return Q[0]
    if cls == "empty":
        return np.zeros((0, nq))
    if cls == "width-minus":
        return Q[:, : nq - 1]
    if cls == "width-plus":
        return np.hstack([Q, Q[:, :1]])
    if cls == "width-zero":
        return np.zeros((rows, 0))
    if cls == "shape-0":
        return np.zeros(0)
    if cls == "3-D":
        return Q[None]
    if cls == "4-D":
        return Q[None, None]
    if cls == "scalar":
        return float(Q[0, 0])
    if cls == "string":
        return "0.1, 0.2"
    if cls == "strings":
        return [["a"] * nq]
    if cls == "ragged":
        return [[0.1] * nq, [0.2] * (nq + 1)]
    if cls in ("nan", "inf", "-inf"):
        Q[int(rng.integers(rows)), int(rng.integers(nq))] = {"nan": np.nan, "inf": np.inf, "-inf": -np.inf}[cls]
        return Q
    if cls == "complex":
        return Q + 1j
    if cls == "object":
        return np.array([[object()] * nq], dtype=object)
    if cls == "none":
        return None
    if cls == "dict":
        return {"q": Q}
    if cls == "bool":
        return np.ones((rows, nq), dtype=bool)
    if cls == "bytes":
        return b"\x00" * 8 * nq
    raise ValueError(cls)


# ============================================================================ model-file cases

FILE_CLASSES = ("not-npz", "npy", "empty", "text", "truncated", "no-meta", "bad-json", "json-list", "deep-json",
                "drop-entry", "alpha-nan", "alpha-inf", "alpha-short", "alpha-long", "alpha-2d", "alpha-nonpos",
                "support-nan", "support-cols", "support-empty", "labels-bad", "labels-short", "object-array",
                "string-array", "param-bad", "threshold-bad", "base-bad", "type-bad", "format-bad", "parts-bad",
                "robot-fp", "limits-fp", "scene-fp", "balls-fp", "features-bad",
                "flip", "alpha-scale", "threshold-ok", "valid")
FILE_EITHER = ("flip",)
FILE_ACCEPT = ("alpha-scale", "threshold-ok", "valid")


def file_cases(n: int, rng: np.random.Generator) -> list[dict]:
    out = []
    for i in range(n):
        cls = FILE_CLASSES[i % len(FILE_CLASSES)] if i < len(FILE_CLASSES) else _pick(rng, FILE_CLASSES)
        model = _pick(rng, ["fastron", "per_link", "workspace"])
        if cls == "balls-fp":
            model = "workspace"
        expect = "accept" if cls in FILE_ACCEPT else ("either" if cls in FILE_EITHER else "reject")
        out.append({"area": "model_files", "id": f"file-{i}", "class": cls, "model": model, "expect": expect,
                    "seed": int(rng.integers(2**31)), "what": f"{model} {cls}"})
    return out


def mutate_file(case, raw: bytes, rng) -> tuple[bytes, str]:
    """The bytes of the mutated model file and which scene to load it for ('same' / 'other')."""
    import io

    cls = case["class"]
    if cls == "not-npz":
        return rng.integers(0, 256, size=int(rng.integers(1, 2000))).astype(np.uint8).tobytes(), "same"
    if cls == "npy":
        b = io.BytesIO()
        np.save(b, rng.standard_normal(int(rng.integers(1, 20))))
        return b.getvalue(), "same"
    if cls == "empty":
        return b"", "same"
    if cls == "text":
        return b"support_0,alpha_0\n1,2\n", "same"
    if cls == "truncated":
        return raw[: int(rng.integers(0, int(len(raw) * 0.95)))], "same"
    if cls == "flip":
        b = bytearray(raw)
        for _ in range(int(rng.integers(1, 6))):
            b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
        return bytes(b), "same"
    with np.load(io.BytesIO(raw)) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(bytes(data["meta"]).decode())
    parts = [k.split("_", 1)[1] for k in data if k.startswith("alpha_")]
    key = _pick(rng, parts)
    scene = "same"
    if cls == "no-meta":
        del data["meta"]
        meta = None
    elif cls == "bad-json":
        data["meta"] = np.frombuffer(_pick(rng, [b"{", b"{'a': 1}", b"\xff\xfe", b"", b"[1, 2"]), dtype=np.uint8)
        meta = None
    elif cls == "json-list":
        data["meta"] = np.frombuffer(json.dumps(_pick(rng, [[1, 2], "x", 3, None])).encode(), dtype=np.uint8)
        meta = None
    elif cls == "deep-json":
        d = int(rng.integers(1000, 100000))
        data["meta"] = np.frombuffer(b"[" * d + b"]" * d, dtype=np.uint8)
        meta = None
    elif cls == "drop-entry":
        k = _pick(rng, [k for k in data if k not in ("meta", "ball_order")])
        del data[k]
    elif cls.startswith("alpha-"):
        a = data[f"alpha_{key}"].astype(float)
        if cls == "alpha-nan":
            a[int(rng.integers(len(a)))] = np.nan if len(a) else 0
            if not len(a):
                a = np.array([np.nan])
        elif cls == "alpha-inf":
            a = np.append(a, 0)
            a[int(rng.integers(len(a)))] = _pick(rng, [np.inf, -np.inf])
            a = a[:-1] if np.isfinite(a[-1]) else a
            if np.all(np.isfinite(a)):
                a[0] = np.inf
        elif cls == "alpha-short":
            a = a[: max(0, len(a) - int(rng.integers(1, max(2, len(a)))))]
        elif cls == "alpha-long":
            a = np.concatenate([a, rng.standard_normal(int(rng.integers(1, 50)))])
        elif cls == "alpha-2d":
            a = a[:, None]
        elif cls == "alpha-nonpos":
            for k in parts:
                data[f"alpha_{k}"] = -np.abs(data[f"alpha_{k}"])
            meta["base_collides"] = False if "base_collides" in meta else meta.get("base_collides", False)
            a = data[f"alpha_{key}"]
        elif cls == "alpha-scale":
            a = a * rng.uniform(0.5, 2.0)
        data[f"alpha_{key}"] = a
    elif cls.startswith("support-"):
        S = data[f"support_{key}"].astype(float)
        if cls == "support-nan":
            S = np.vstack([S, np.full((1, S.shape[1]), np.nan)])
            S[-1, 0] = np.nan
            S = S[1:] if len(S) > 1 else S
            S[int(rng.integers(len(S)))] = np.nan
        elif cls == "support-cols":
            S = S[:, : S.shape[1] - 1] if rng.random() < 0.5 else np.hstack([S, S[:, :1]])
        else:
            S = S[:0]
            for k in ("alpha", "labels"):
                data[f"{k}_{key}"] = data[f"{k}_{key}"][:0]
            for k in parts:                          # every part empty: nothing can collide
                for e in ("support", "alpha", "labels", "features"):
                    if f"{e}_{k}" in data:
                        data[f"{e}_{k}"] = data[f"{e}_{k}"][:0]
            meta["base_collides"] = False if "base_collides" in meta else None
            if meta.get("base_collides") is None:
                meta.pop("base_collides", None)
            S = data[f"support_{key}"]
        data[f"support_{key}"] = S
    elif cls == "labels-bad":
        lab = data[f"labels_{key}"].copy()
        if len(lab) == 0:
            data[f"labels_{key}"] = np.array([3], dtype=np.int8)
        else:
            lab[int(rng.integers(len(lab)))] = _pick(rng, [0, 2, -3, 7])
            data[f"labels_{key}"] = lab
    elif cls == "labels-short":
        data[f"labels_{key}"] = np.append(data[f"labels_{key}"], 1)[: -2 or None]
        if len(data[f"labels_{key}"]) == len(data[f"alpha_{key}"]):
            data[f"labels_{key}"] = np.append(data[f"labels_{key}"], [1, -1])
    elif cls == "object-array":
        data[f"alpha_{key}"] = np.array([object()] * max(1, len(data[f"alpha_{key}"])), dtype=object)
    elif cls == "string-array":
        data[f"alpha_{key}"] = np.array(["1.0"] * max(1, len(data[f"alpha_{key}"])))
    elif cls == "param-bad":
        p = meta["parts"][0]["params"] if meta["type"] == "Fastron" else \
            meta["per_link" if meta["type"] == "PerLinkFastron" else "workspace"]
        k = _pick(rng, ["gamma", "beta", "max_updates", "conflict_kernel", "kernel", "memory", "max_support_points"]
                  + (["ball_spacing", "grid_spacing", "max_points"] if meta["type"] == "WorkspaceFastron" else []))
        p[k] = _pick(rng, [float("nan"), 0, -1, 1e30, float("inf"), "wide", [1], {"a": 1}, None, True, 1e300, -1e-9]
                     if k != "kernel" else ["laplace", 3, None, ["rbf"], ""])
        if k == "gamma" and p[k] == -1e-9:
            p[k] = -1.0
    elif cls == "threshold-bad":
        meta["threshold"] = _pick(rng, [float("nan"), 2.0, -5.0, "x", True, [0.0], float("inf"), 1e300])
    elif cls == "threshold-ok":
        meta["threshold"] = float(rng.uniform(-0.9, 0.0))
    elif cls == "base-bad":
        meta["base_collides"] = _pick(rng, ["yes", 1, None, [True], 0.5])
        if meta["type"] == "Fastron":
            meta["base_collides"] = "yes"
            meta["threshold"] = "bad"      # a plain Fastron ignores base_collides: make the case bad anyway
    elif cls == "type-bad":
        meta["type"] = _pick(rng, ["Fastron2", "", None, ["Fastron"], 3, "ProbabilisticFastron", "SignedDistanceGP"])
    elif cls == "format-bad":
        meta["format"] = _pick(rng, [3, 0, "2", None, 2.5, -1, [2]])
    elif cls == "parts-bad":
        mode = _pick(rng, ["empty", "missing", "key", "dup", "not-dict"])
        if mode == "empty":
            meta["parts"] = []
        elif mode == "missing":
            del meta["parts"]
        elif mode == "key":
            meta["parts"][0]["key"] = _pick(rng, [99, -1, "0", None, 1.5])
        elif mode == "dup":
            meta["parts"].append(copy.deepcopy(meta["parts"][0]))
        else:
            meta["parts"][0] = "x"
    elif cls == "robot-fp":
        fp = meta["robot"]
        mode = _pick(rng, ["names", "drop", "type", "other"])
        if mode == "names":
            fp["joint_names"] = list(reversed(fp["joint_names"])) + ["extra"]
        elif mode == "drop":
            del meta["robot"]
        elif mode == "type":
            meta["robot"] = _pick(rng, ["planar", [1], None])
        else:
            fp["joint_names"] = [f"j{k}" for k in range(len(fp["joint_names"]))]
    elif cls == "limits-fp":
        fp = meta["robot"]
        which = _pick(rng, ["lower", "upper"])
        vals = list(fp[which])
        vals[int(rng.integers(len(vals)))] += float(_pick(rng, [0.1, -0.5, 1e-3]))
        fp[which] = _pick(rng, [vals, vals[:-1], "x"])
    elif cls == "scene-fp":
        scene = "other"        # load it for another scene of the same robot
    elif cls == "balls-fp":
        b = meta.get("balls", {})
        if rng.random() < 0.5:
            b["n_balls"] = int(b.get("n_balls", 0)) + 1
        else:
            b["digest"] = "0" * 16
        meta["balls"] = b
    elif cls == "features-bad":
        meta["parts"][0]["features"] = _pick(rng, ["workspace", "laplace", None, 3, ["fk"]])
        if meta["type"] != "Fastron":
            meta["per_link" if meta["type"] == "PerLinkFastron" else "workspace"]["features" if meta["type"] ==
                                                                                   "PerLinkFastron" else "kernel"] = "x"
    if meta is not None:
        data["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    b = io.BytesIO()
    np.savez(b, **data)
    return b.getvalue(), scene


# ============================================================================ tracker cases

def tracker_cases(n: int, rng: np.random.Generator) -> list[dict]:
    out = []
    for i in range(n):
        ops = []
        for _ in range(int(rng.integers(8, 40))):
            ops.append(_pick(rng, ["obs", "obs", "obs", "obs", "missing", "missing-run", "outlier", "outlier-run",
                                   "jump", "same-time", "backwards", "bad-t", "bad-z", "estimate", "estimate-far",
                                   "estimate-bad", "horizon", "horizon-bad"]))
        out.append({"area": "tracker", "id": f"tracker-{i}", "method": _pick(rng, ["ukf", "cv"]),
                    "heading": bool(rng.random() < 0.4), "ops": ops, "seed": int(rng.integers(2**31)),
                    "expect": "either", "what": f"{len(ops)} ops"})
    return out


# ============================================================================ running one case

class Context:
    """Fixtures of a worker, built once: robots, trained small models, saved model files, a tracker
    scene and a directory with the URDFs (scene files are written next to them)."""

    def __init__(self):
        from fastron_ompl.geometry.collision import GroundTruthChecker
        from fastron_ompl.models.fastron import Fastron
        from fastron_ompl.models.features import FKFeatures, JointFeatures
        from fastron_ompl.models.hybrid import HybridChecker
        from fastron_ompl.models.io import save_model
        from fastron_ompl.models.per_link import PerLinkFastron
        from fastron_ompl.models.workspace import WorkspaceFastron
        from fastron_ompl.planners.replanning import ModelHandle
        from fastron_ompl.planners.spacetime import HorizonModel
        from fastron_ompl.probabilistic.gp import SignedDistanceGP
        from fastron_ompl.probabilistic.laplace import ProbabilisticFastron
        from fastron_ompl.world.scene import load_scene, scenes_dir

        self.dir = Path(tempfile.mkdtemp(prefix="fuzz_"))
        for urdf in scenes_dir().glob("*.urdf"):
            (self.dir / urdf.name).write_bytes(urdf.read_bytes())
        self.scene = load_scene(scenes_dir() / "planar_2dof.yaml")
        self.other_scene = load_scene(scenes_dir() / "planar_2dof_crossing.yaml")
        self.robot = self.scene.build_robot()
        self.gt = GroundTruthChecker.from_scene(self.scene, self.robot)
        rng = np.random.default_rng(0)
        r, gt = self.robot, self.gt
        Q = r.sample_uniform(400, rng)
        y = gt.labels(Q)
        fk = Fastron(gamma=30.0, features=FKFeatures(r)).fit(Q, y)
        joint = Fastron(gamma=10.0, features=JointFeatures(r)).fit(Q, y)
        pl = PerLinkFastron(r, features="fk", gamma=30.0)
        pl.fit(Q, pl.labels_from_checker(gt, Q))
        ws = WorkspaceFastron(r, gamma=300.0, max_updates=2000)
        ws.fit(Q[:200], ws.labels_from_checker(gt, Q[:200]))
        pf = ProbabilisticFastron(fk).fit(Q[:200], y[:200])
        gp = SignedDistanceGP(FKFeatures(r), rng=np.random.default_rng(1), max_active=200, n_inducing=30).fit(
            Q[:200], gt.distances(Q[:200]).distance)
        handle = ModelHandle(clock=lambda: 0.0)
        handle.publish(HorizonModel([0.0], [pf]), 0.0)
        self.models = {"fastron_fk": fk, "fastron_joint": joint, "per_link": pl, "workspace": ws,
                       "probabilistic": pf, "gp": gp, "hybrid": HybridChecker(fk, gt, -0.1, 0.1),
                       "horizon": HorizonModel([0.0], [pf]), "handle": handle}
        self.files = {}
        for name, m in (("fastron", fk), ("per_link", pl), ("workspace", ws)):
            p = self.dir / f"{name}.npz"
            save_model(m, p, scene=self.scene)
            self.files[name] = p.read_bytes()
        self.Qcheck = r.sample_uniform(50, np.random.default_rng(2))

    def tracker(self, method, heading, seed):
        from fastron_ompl.tracking.ukf import SceneTracker
        from fastron_ompl.world.scene import scene_from_dict, scenes_dir
        from fastron_ompl.world.sensor import SimulatedSensor, sensor_rng

        sensor = {"rate": 10, "position_noise": 0.02, "dropout": 0.05, "outlier": 0.02}
        if heading:
            sensor["heading_noise"] = 0.05
        motion = {"type": "setpoint", "speed": 0.4, "heading": 0.3, "time_constant": 0.5, "speed_noise": 0.1,
                  "heading_noise": 0.6, "altitude_noise": 0.02, "speed_limits": [0.0, 1.5],
                  "yaw_follows_heading": heading}
        scene = scene_from_dict({"seed": seed % 1000, "robot": {"urdf": "planar_2dof.urdf"},
                                 "obstacles": [{"name": "obs", "shape": "sphere", "radius": 0.1,
                                                "position": [0.0, 0.0, 0.2], "motion": motion}],
                                 "problem": {"start": [0.0, 0.0], "goal": [1.0, 1.0]}, "sensor": sensor},
                                scenes_dir() / "fuzz.yaml")
        frames = SimulatedSensor.from_scene(scene, rng=sensor_rng(seed % 1000)).frames(2.0)
        return scene, SceneTracker(scene, method=method).run(frames).tracks["obs"]


def _answer_ok(out, n, method) -> bool:
    out = np.asarray(out)
    if method == "predict_proba":
        return out.shape == (n, 2) and np.all(np.isfinite(out)) and np.all((out >= 0) & (out <= 1))
    if out.shape != (n,) or not np.all(np.isfinite(out) | (method == "decision_function")):
        return False
    if method == "collision_probability":
        return bool(np.all((out >= 0) & (out <= 1)))
    if method == "predict":
        return bool(np.all((out == 1) | (out == -1)))
    return not np.any(np.isnan(out))


def run_scene(case, ctx) -> bool:
    from fastron_ompl.geometry.collision import GroundTruthChecker
    from fastron_ompl.models.training import make_model
    from fastron_ompl.tracking.ukf import SceneTracker
    from fastron_ompl.world.scene import load_scene
    from fastron_ompl.world.sensor import SimulatedSensor, sensor_rng

    path = ctx.dir / f"{case['id']}.yaml"
    raw = base64.b64decode(case["data"])
    if b"urdf: SELF" in raw:
        raw = raw.replace(b"urdf: SELF", f"urdf: {path.name}".encode())
    path.write_bytes(raw)
    try:
        scene = load_scene(path)
        robot = scene.build_robot()
        gt = GroundTruthChecker.from_scene(scene, robot)
        for t in (0.0, 0.7, 12.0, 300.0):
            P = scene.obstacle_poses(t)
            if not all(np.all(np.isfinite(p)) for p in P):
                return False
        gt.labels(np.vstack([scene.start, scene.goal]))
        if any(o.moving for o in scene.obstacles):
            frames = SimulatedSensor.from_scene(scene, rng=sensor_rng(scene.seed)).frames(1.0)
            st = SceneTracker(scene).run(frames)
            st.predict_horizon(1.0)
        make_model(scene.model, robot)
        return True
    finally:
        path.unlink(missing_ok=True)


def run_input(case, ctx) -> bool:
    rng = np.random.default_rng(case["seed"])
    r = ctx.robot
    if case["target"].startswith("ompl"):
        return _run_ompl(case, ctx, rng)
    m = ctx.models[case["target"]]
    X = build_input(case["class"], r.nq, rng)
    method = case["method"]
    fn = getattr(m, method, None) or m.collision_probability
    out = fn(X)
    n = 1 if case["class"] == "one-row" else (0 if case["class"] == "empty" else len(np.atleast_2d(np.asarray(X))))
    return _answer_ok(out, n, method if hasattr(m, method) else "collision_probability")


def _run_ompl(case, ctx, rng):
    from ompl import base as ob

    from fastron_ompl.ompl_adapters import BatchedMotionValidator, ProbabilisticValidityChecker, array_to_state
    from fastron_ompl.planners.setup import make_space

    r = ctx.robot
    cls = case["class"]
    q = r.sample_uniform(1, rng)[0]
    if cls == "out-of-bounds":
        j = int(rng.integers(r.nq))
        q[j] = (r.upper[j] + rng.uniform(1e-6, 10)) if rng.random() < 0.5 else (r.lower[j] - rng.uniform(1e-6, 10))
    elif cls in ("nan", "inf"):
        q[int(rng.integers(r.nq))] = np.nan if cls == "nan" else _pick(rng, [np.inf, -np.inf])
    elif cls == "huge":
        q[int(rng.integers(r.nq))] = _pick(rng, [1e308, -1e308, 1e30, 1e154])
    elif cls == "edge":
        q = np.where(rng.random(r.nq) < 0.5, r.lower, r.upper)
    space = make_space(r)
    si = ob.SpaceInformation(space)
    si.setStateValidityCheckingResolution(0.01)

    class Counting:
        def __init__(self, inner):
            self.inner, self.n = inner, 0

        def collision_probability(self, Q):
            self.n += len(Q)
            return self.inner.collision_probability(Q)

    model = Counting(ctx.models["fastron_fk"])
    chk = ProbabilisticValidityChecker(si, model, p_max=0.05)
    si.setStateValidityChecker(chk)
    mv = BatchedMotionValidator(si, model, p_max=0.05, stride=int(rng.integers(1, 9)))
    si.setMotionValidator(mv)
    si.setup()
    s = array_to_state(space, q)
    bad = cls not in ("in-bounds", "edge")
    if case["target"] == "ompl_state":
        v = chk.isValid(s)
        if bad:
            return "refused" if v is False else False
        return v == bool(ctx.models["fastron_fk"].collision_probability(q[None])[0] <= 0.05)
    a = array_to_state(space, r.sample_uniform(1, rng)[0])
    model.n = 0
    ok = mv.checkMotion(a, s) if rng.random() < 0.7 else mv.checkMotion(s, a)
    if bad:
        return "refused" if ok is False else False
    if ok:
        qa = np.array([a[i] for i in range(r.nq)])
        need = int(np.ceil(np.linalg.norm(q - qa) / space.getLongestValidSegmentLength() - 1e-9))
        return model.n >= need
    return True


def run_file(case, ctx) -> bool:
    from fastron_ompl.models.io import load_model

    rng = np.random.default_rng(case["seed"])
    raw, which = mutate_file(case, ctx.files[case["model"]], rng)
    path = ctx.dir / f"{case['id']}.npz"
    path.write_bytes(raw)
    try:
        scene = ctx.scene if which == "same" else ctx.other_scene
        m = load_model(path, ctx.robot, scene=scene)
        c = m.collides(ctx.Qcheck)
        p = m.collision_probability(ctx.Qcheck)
        return c.shape == (len(ctx.Qcheck),) and bool(np.all((p == 0) | (p == 1)))
    finally:
        path.unlink(missing_ok=True)


def run_tracker(case, ctx) -> tuple[bool, str]:
    """Returns (ok, detail); raises nothing but what the tracker raises outside an expected refusal."""
    from fastron_ompl.errors import InputError

    rng = np.random.default_rng(case["seed"])
    scene, tr = ctx.tracker(case["method"], case["heading"], case["seed"])
    truth = scene.obstacles[0]
    t = tr.t if tr.t is not None else 2.0
    nz = 4 if case["heading"] else 3

    def z_at(tt, noise=0.02):
        p = truth.pose(min(max(tt, 0.0), 30.0))     # the simulated truth is bounded in time (and cheap)
        z = p[:3, 3] + noise * rng.standard_normal(3)
        return np.append(z, np.arctan2(p[1, 0], p[0, 0])) if nz == 4 else z

    for k, op in enumerate(case["ops"]):
        expect_reject = op in ("backwards", "bad-t", "bad-z", "estimate-far", "estimate-bad", "horizon-bad")
        try:
            if op == "obs":
                t += float(_pick(rng, [0.1, 0.1, 0.05, 0.2]))
                tr.step(t, z_at(t))
            elif op == "missing":
                t += 0.1
                tr.step(t, None)
            elif op == "missing-run":
                for _ in range(int(rng.integers(20, 400))):
                    t += 0.1
                    tr.step(t, None)
            elif op == "outlier":
                t += 0.1
                u = rng.standard_normal(3)
                tr.step(t, z_at(t) + np.append(u / np.linalg.norm(u) * float(_pick(rng, [1.0, 100.0, 1e5])),
                                                [0.0] * (nz - 3)))
            elif op == "outlier-run":
                u = rng.standard_normal(3)
                off = np.append(u / np.linalg.norm(u) * float(_pick(rng, [5.0, 1e4, 9e5])), [0.0] * (nz - 3))
                for _ in range(int(rng.integers(3, 15))):
                    t += 0.1
                    tr.step(t, z_at(t) + off)
            elif op == "jump":
                t += float(_pick(rng, [3.0, 6.0, 100.0, 1e4, 1e6]))
                tr.step(t, z_at(t) if rng.random() < 0.5 else None)
            elif op == "same-time":
                tr.step(t, z_at(t))
            elif op == "backwards":
                last = tr._t_last if tr._t_last is not None else tr.t     # the last step the tracker took
                tr.step(last - float(_pick(rng, [0.5, 1e-3, 100.0])), z_at(t))
            elif op == "bad-t":
                tr.step(_pick(rng, [float("nan"), float("inf"), 1e300, "x", None, [t]]), z_at(t))
            elif op == "bad-z":
                t += 0.1
                z = z_at(t)
                bad = _pick(rng, ["nan", "inf", "huge", "short", "long", "string", "nested", "dict"])
                if bad in ("nan", "inf", "huge"):
                    z[int(rng.integers(nz))] = {"nan": np.nan, "inf": np.inf, "huge": 1e308}[bad]
                elif bad == "short":
                    z = z[:-1]
                elif bad == "long":
                    z = np.append(z, [0.0, 0.0])
                elif bad == "string":
                    z = "1 2 3"
                elif bad == "nested":
                    z = [z.tolist()]
                else:
                    z = {"x": 1}
                tr.step(t, z)
            elif op == "estimate":
                m, C = tr.estimate(t + float(_pick(rng, [0.0, 0.3, 2.0, 50.0])))
                if not (np.all(np.isfinite(m)) and np.all(np.isfinite(C))):
                    return False, f"op {k} {op}: non-finite estimate"
            elif op == "estimate-far":
                base = tr.t if tr.initialized else t
                tr.estimate(base + float(_pick(rng, [1e3, 1e9, 1e300])) if tr.initialized else float("nan"))
            elif op == "estimate-bad":
                tr.estimate(_pick(rng, [float("nan"), float("inf"), "x", None]))
            elif op == "horizon":
                h = tr.predict_horizon(float(_pick(rng, [0.5, 1.0, 3.0])), _pick(rng, [None, 0.1, 0.25]))
                if not (np.all(np.isfinite(h.means)) and np.all(np.isfinite(h.covs))):
                    return False, f"op {k} {op}: non-finite horizon"
            elif op == "horizon-bad":
                T, dt = _pick(rng, [(1.0, 0.0), (1.0, -0.1), (0.0, None), (-1.0, None), (1e9, None),
                                    (float("nan"), None), (1.0, float("nan")), (500.0, 1e-6), ("x", None)])
                tr.predict_horizon(T, dt)
            if expect_reject:
                return False, f"op {k} {op}: accepted"
        except InputError:
            if not expect_reject:
                if op in ("estimate", "horizon", "jump", "obs", "missing", "missing-run", "outlier", "outlier-run",
                          "same-time") and not tr.initialized and not tr._buffer and tr._last_seen is None:
                    pass                     # nothing observed yet: "no observation yet" is the right answer
                else:
                    raise _WronglyRejected(f"op {k} {op}") from None
        if tr.initialized:
            x, P = tr.x, tr.P
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
                return False, f"op {k} {op}: non-finite filter state"
            # numerically positive definite: the Cholesky factor the sigma points need exists (an
            # eigenvalue within rounding of 0 next to 1e10 is not a failure)
            asym = float(np.max(np.abs(P - P.T))) / max(float(np.max(np.abs(P))), 1e-300)
            w = np.linalg.eigvalsh(0.5 * (P + P.T))
            try:
                np.linalg.cholesky(P)
                np.linalg.cholesky(P.T)
                chol = True
            except np.linalg.LinAlgError:
                chol = False
            if asym > 1e-6 or not chol or w.min() < -1e-12 * w.max():
                return False, (f"op {k} {op}: covariance not symmetric positive definite (relative asymmetry "
                               f"{asym:.2g}, eigenvalues {w.min():.3g} .. {w.max():.3g})")
    return True, ""


class _WronglyRejected(Exception):
    pass


def _selfcheck(case, ctx):
    """The harness's own check (``--selfcheck``): a case that sleeps past the limit, one that kills
    its worker, one that allocates past the memory limit, one that answers."""
    kind = case["class"]
    if kind == "sleep":
        time.sleep(1e6)
    if kind == "die":
        os._exit(3)
    if kind == "memory":
        np.ones(1 << 40, dtype=np.uint8)
    return True


RUNNERS = {"scenes": run_scene, "model_inputs": run_input, "model_files": run_file, "tracker": run_tracker,
           "selfcheck": _selfcheck}


def execute(case, ctx) -> dict:
    """Run one case in this process: ``{"outcome", "detail"}``."""
    import warnings

    from fastron_ompl.errors import InputError, SceneError

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            got = RUNNERS[case["area"]](case, ctx)
            if got == "refused":                     # a safe refusal by answer (an OMPL state judged invalid)
                return {"outcome": "clean_error", "detail": "judged invalid"}
        except (InputError, SceneError) as e:
            msg = " ".join(str(e).split())[:300]
            return {"outcome": "wrongly_rejected" if case["expect"] == "accept" else "clean_error", "detail": msg}
        except _WronglyRejected as e:
            return {"outcome": "wrongly_rejected", "detail": str(e)}
        except MemoryError:
            return {"outcome": "crash", "detail": "MemoryError (memory limit)"}
        except Exception as e:  # noqa: BLE001 - this is what the fuzzer looks for
            tb = traceback.extract_tb(e.__traceback__)[-1]
            return {"outcome": "crash", "detail": f"{type(e).__name__}: {str(e)[:200]} at {Path(tb.filename).name}:{tb.lineno}"}
    ok, detail = got if isinstance(got, tuple) else (got, "")
    if not ok:
        return {"outcome": "wrongly_accepted", "detail": detail or "wrong answer"}
    if case["expect"] == "reject":
        return {"outcome": "wrongly_accepted", "detail": "no error"}
    return {"outcome": "accepted", "detail": ""}


def corpus(counts: dict, seed: int) -> list[dict]:
    """The whole corpus: each area from its own child generator of ``seed``."""
    seqs = np.random.SeedSequence(seed).spawn(4)
    gens = {"scenes": scene_cases, "model_inputs": input_cases, "model_files": file_cases, "tracker": tracker_cases}
    out = []
    for (area, fn), ss in zip(gens.items(), seqs):
        out += fn(counts[area], np.random.default_rng(ss))
    return out


# ============================================================================ worker pool

def worker_main(memory_mb: int) -> None:
    import resource

    limit = int(memory_mb) << 20
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    ctx = Context()
    out = sys.stdout
    out.write(json.dumps({"ready": True}) + "\n")
    out.flush()
    for line in sys.stdin:
        case = json.loads(line)
        res = execute(case, ctx)
        out.write(json.dumps(res) + "\n")
        out.flush()


class Worker:
    def __init__(self, memory_mb: int, startup: float = 180.0):
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--worker",
                                      "--memory-mb", str(memory_mb)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True, bufsize=1, cwd=str(ROOT))
        self.case = None
        self.started = None
        line = self._readline(startup)
        if not line or not json.loads(line).get("ready"):
            raise RuntimeError("fuzz worker failed to start")

    def _readline(self, timeout):
        r, _, _ = select.select([self.proc.stdout], [], [], timeout)
        return self.proc.stdout.readline() if r else None

    def send(self, case):
        self.case, self.started = case, time.perf_counter()
        self.proc.stdin.write(json.dumps(case) + "\n")
        self.proc.stdin.flush()

    def kill(self):
        try:
            self.proc.kill()
            self.proc.wait(timeout=10)
        except Exception:  # noqa: BLE001
            pass


def run_pool(cases, n_workers: int, timeout: float, memory_mb: int, progress=True) -> list[dict]:
    results = [None] * len(cases)
    todo = list(range(len(cases)))[::-1]
    workers = [Worker(memory_mb) for _ in range(n_workers)]
    busy = {}
    done = 0
    t0 = time.perf_counter()
    try:
        while todo or busy:
            for w in workers:
                if w not in busy and todo:
                    k = todo.pop()
                    w.send(cases[k])
                    busy[w] = k
            ready, _, _ = select.select([w.proc.stdout for w in busy], [], [], 0.2)
            for w in list(busy):
                k = busy[w]
                if w.proc.stdout in ready:
                    line = w.proc.stdout.readline()
                    if line:
                        res = json.loads(line)
                    else:                                   # the worker died: a crash (segfault, abort, OOM kill)
                        try:
                            code = w.proc.wait(timeout=5)
                        except subprocess.TimeoutExpired:
                            code = None
                        res = {"outcome": "crash", "detail": f"worker died (exit {code})"}
                elif time.perf_counter() - w.started > timeout:
                    res = {"outcome": "hang", "detail": f"no answer within {timeout:g} s"}
                else:
                    continue
                res["seconds"] = round(time.perf_counter() - w.started, 4)
                results[k] = res
                del busy[w]
                done += 1
                if res["outcome"] in ("crash", "hang"):
                    w.kill()
                    workers[workers.index(w)] = Worker(memory_mb)
                if progress and done % 200 == 0:
                    print(f"  {done}/{len(cases)} cases, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    finally:
        for w in workers:
            w.kill()
    return results


def summarise(cases, results) -> dict:
    table = {a: Counter() for a in AREAS}
    for c, r in zip(cases, results):
        table[c["area"]]["tried"] += 1
        table[c["area"]][r["outcome"]] += 1
    return {a: {k: int(table[a][k]) for k in ("tried",) + OUTCOMES} for a in AREAS}


def print_table(summary) -> None:
    cols = ("tried",) + OUTCOMES
    print(f"{'area':14s}" + "".join(f"{c:>18s}" for c in cols))
    for a, row in summary.items():
        print(f"{a:14s}" + "".join(f"{row[c]:>18d}" for c in cols))


def print_markdown(out, path) -> None:
    """The BENCHMARKS.md table of a results file."""
    load = out["load_average"]
    print(f"Source: `.venv/bin/{out['command'].strip()}` -> `{path}`, {out['date']}, load average "
          f"{load[0]:.1f}, {load[1]:.1f}, {load[2]:.1f} at the end ({out['cpus']} cores, {out['workers']} workers, "
          f"{out['seconds']:.0f} s).\n")
    print("| area | tried | clean error | accepted (valid, right answer) | wrongly accepted | wrongly rejected | "
          "crash | hang |")
    print("|---|---|---|---|---|---|---|---|")
    for a, row in out["summary"].items():
        print(f"| {a} | " + " | ".join(str(row[c]) for c in ("tried",) + OUTCOMES) + " |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=3000)
    ap.add_argument("--inputs", type=int, default=600)
    ap.add_argument("--files", type=int, default=400)
    ap.add_argument("--tracker", type=int, default=250)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=20.0, help="seconds per case before it counts as a hang")
    ap.add_argument("--memory-mb", type=int, default=3000, dest="memory_mb", help="address-space limit per worker")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "fuzz.json"))
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--selfcheck", action="store_true", help="check that hangs, crashes and the memory limit are caught")
    ap.add_argument("--table", metavar="JSON", default=None, help="print the BENCHMARKS.md table of a results file")
    args = ap.parse_args(argv)
    if args.table:
        print_markdown(json.loads(Path(args.table).read_text()), args.table)
        return 0
    if args.worker:
        worker_main(args.memory_mb)
        return 0
    if args.selfcheck:
        cases = [{"area": "selfcheck", "id": k, "class": k, "expect": "accept"} for k in ("ok", "sleep", "die", "memory")]
        res = run_pool(cases, 1, min(args.timeout, 5.0), args.memory_mb, progress=False)
        for c, r in zip(cases, res):
            print(f"{c['id']:8s} {r['outcome']:10s} {r['detail']}")
        want = ["accepted", "hang", "crash", "crash"]
        return 0 if [r["outcome"] for r in res] == want else 1
    counts = {"scenes": args.scenes, "model_inputs": args.inputs, "model_files": args.files, "tracker": args.tracker}
    t0 = time.perf_counter()
    cases = corpus(counts, args.seed)
    print(f"{len(cases)} cases; {args.workers} workers, {args.timeout:g} s and {args.memory_mb} MB per case",
          file=sys.stderr)
    results = run_pool(cases, args.workers, args.timeout, args.memory_mb)
    summary = summarise(cases, results)
    print_table(summary)
    bad = [dict(id=c["id"], area=c["area"], what=c.get("what"), expect=c["expect"], **r)
           for c, r in zip(cases, results) if r["outcome"] in ("wrongly_accepted", "wrongly_rejected", "crash", "hang")]
    classes = {}
    for c, r in zip(cases, results):
        key = f"{c['area']}:{c.get('class', c.get('target', ''))}"
        classes.setdefault(key, Counter())[r["outcome"]] += 1
    out = {"command": "python bench/fuzz.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), "seed": args.seed,
           "load_average": list(os.getloadavg()), "cpus": os.cpu_count(), "workers": args.workers,
           "timeout_s": args.timeout, "memory_mb": args.memory_mb, "seconds": round(time.perf_counter() - t0, 1),
           "summary": summary, "by_class": {k: dict(v) for k, v in sorted(classes.items())},
           "slowest": sorted(({"id": c["id"], "what": c.get("what"), "seconds": r["seconds"]} for c, r in
                              zip(cases, results)), key=lambda d: -d["seconds"])[:10],
           "problems": bad}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out} ({out['seconds']:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
