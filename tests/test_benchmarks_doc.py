"""BENCHMARKS.md provenance: every table names the committed bench command that produces it, the
results file it wrote, the date and the machine load -- so a table cannot outlive its source.

A table's context is the text from the previous table or heading, whichever is nearer, to the
table, plus the paragraph right after it. That context must name an existing ``bench/*.py`` script and an existing
``bench/results/*.json`` (or ``.csv``: sweep tables) file, a date and the load. Every option a
documented bench command passes must exist in that script, and every results file the document
names must exist (JSON files must parse). The slow test runs ``bench/tables.py --check``: every
table is what its command prints from its results file, row for row.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from fastron_ompl.planners.sweep import read_rows

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "BENCHMARKS.md"

SCRIPT = re.compile(r"\bbench/([A-Za-z0-9_]+\.py)\b")
RESULT = re.compile(r"\bbench/results/([A-Za-z0-9_.\-]+\.(?:json|csv))\b")
DATE = re.compile(r"\b20\d\d-\d\d-\d\d\b")
LOAD = re.compile(r"\bload\b", re.IGNORECASE)
CODE = re.compile(r"`([^`]+)`")
FLAG = re.compile(r"(?<![\w-])--([a-z][a-z0-9-]*)")


def tables(lines: list[str]) -> list[tuple[int, int]]:
    """(first, end) line indices of each markdown table: a header row, then a |---| separator row."""
    out, i = [], 0
    while i < len(lines) - 1:
        if lines[i].lstrip().startswith("|") and re.match(r"^\s*\|(\s*:?-+:?\s*\|)+\s*$", lines[i + 1]):
            j = i + 2
            while j < len(lines) and lines[j].lstrip().startswith("|"):
                j += 1
            out.append((i, j))
            i = j
        else:
            i += 1
    return out


def context(lines: list[str], first: int, end: int) -> str:
    """From the previous table or heading, whichever is nearer, to the table, plus the paragraph
    right after it: each table states its own source, not one its section names for another."""
    k = first
    while k > 0 and not (lines[k - 1].startswith("#") or lines[k - 1].lstrip().startswith("|")):
        k -= 1
    after = []
    for line in lines[end:]:
        if not line.strip() or line.startswith("#") or line.lstrip().startswith("|"):
            break
        after.append(line)
    return "\n".join(lines[max(k - 1, 0):first] + after)


LINES = DOC.read_text(encoding="utf-8").splitlines()
TABLES = tables(LINES)


def test_the_document_has_tables():
    # the parser must see the document's tables, or every check below passes vacuously
    assert len(TABLES) >= 20


@pytest.mark.parametrize("first,end", TABLES, ids=[f"line{a + 1}" for a, _ in TABLES])
def test_every_table_names_its_command_results_date_and_load(first, end):
    ctx = context(LINES, first, end)
    where = f"BENCHMARKS.md table at line {first + 1} ({LINES[first].strip()[:60]})"
    scripts = [s for s in SCRIPT.findall(ctx) if (ROOT / "bench" / s).is_file()]
    assert scripts, f"{where}: no existing bench/*.py command before it"
    results = [r for r in RESULT.findall(ctx) if (ROOT / "bench" / "results" / r).is_file()]
    assert results, f"{where}: no existing bench/results/*.json or *.csv file in before it"
    assert DATE.search(ctx), f"{where}: no date (YYYY-MM-DD) before it"
    assert LOAD.search(ctx), f"{where}: the machine load is not stated before it"


def test_every_results_file_named_exists_and_json_parses():
    text = "\n".join(LINES)
    named = sorted(set(RESULT.findall(text)))
    assert named
    for name in named:
        path = ROOT / "bench" / "results" / name
        assert path.is_file(), f"BENCHMARKS.md names bench/results/{name}, which does not exist"
        if name.endswith(".json"):
            json.loads(path.read_text(encoding="utf-8"))
        else:   # a sweep CSV: the table tool must still read it (lock-step CSVs predate the `mode` column)
            assert read_rows(path), f"bench/results/{name}: no sweep rows readable by read_rows"


def test_every_bench_command_option_exists_in_its_script():
    """A documented command must still run: each ``--option`` it passes is defined by the script."""
    text = "\n".join(LINES)
    # indented code blocks and backticked spans; a command is one that names bench/<script>.py
    spans = CODE.findall(text) + [line for line in LINES if line.startswith("    ")]
    checked = 0
    for span in spans:
        m = SCRIPT.search(span)
        if not m or "/tmp/" in span:          # commands run from an exported old tree are history
            continue
        script = ROOT / "bench" / m.group(1)
        assert script.is_file(), f"BENCHMARKS.md runs bench/{m.group(1)}, which does not exist"
        source = script.read_text(encoding="utf-8")
        for flag in FLAG.findall(span[m.end():].split("#")[0]):
            assert f'"--{flag}"' in source or f"'--{flag}'" in source, \
                f"BENCHMARKS.md passes --{flag} to bench/{m.group(1)}, which has no such option: {span.strip()}"
        checked += 1
    assert checked >= 10


@pytest.mark.slow
def test_every_table_is_printed_row_for_row_by_its_command():
    """The tables are what the committed commands print from the committed results files (about a
    minute: each table command imports the package), so none is copied by hand or left stale."""
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "tables.py"), "--check"], cwd=ROOT,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
