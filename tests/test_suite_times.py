"""The suite's own timing: ``timing.py`` records every test when ``JAXDYN_TEST_TIMES`` is set,
``suite_times.py`` writes its tables between docs/testing.md's markers and nothing else, and
the page's table of what ``make test-fast`` leaves to ``make test`` is the registry's."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import suite_times

HERE = os.path.dirname(os.path.abspath(__file__))


def _row(test, wall, compile_=1.0, hits=0):
    return {"test": test, "wall": wall, "trace": 0.5, "lower": 0.3, "compile": compile_,
            "cache_load": 0.1 * hits, "compiles": 3, "cache_hits": hits, "worker": 1,
            "start": 0.0,
            "programs": [["trace", "f", 0.5], ["compile", f"jit({test[-1]})", compile_]]}


def test_the_plugin_records_each_test(tmp_path):
    folder = tmp_path / "times"
    env = dict(os.environ, JAXDYN_TEST_TIMES=str(folder), JAXDYN_TEST_CACHE="off")
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           os.path.join(HERE, "test_spatial.py")], env=env, cwd=HERE,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:]
    rows = suite_times.read(str(folder))
    ran = int(re.search(r"(\d+) passed", proc.stdout).group(1))
    assert len(rows) == ran > 0
    assert {"test", "wall", "trace", "lower", "compile", "cache_load", "compiles",
            "cache_hits"} <= set(rows[0])
    assert all(r["test"].split("::")[0].endswith("test_spatial.py") and r["wall"] > 0
               for r in rows)
    assert sum(r["compiles"] for r in rows) > 0 and sum(r["compile"] for r in rows) > 0
    compiled = [p for r in rows for p in r["programs"] if p[0] == "compile"]
    assert len(compiled) == sum(r["compiles"] for r in rows)
    assert all(name.startswith("jit(") for _, name, _ in compiled)


def test_tables_and_the_writer(tmp_path):
    rows = [_row("tests/test_a.py::x", 2.0), _row("tests/test_a.py::y", 1.0, hits=3),
            _row("tests/test_b.py::z", 5.0)]
    result = {"mode": "make test", "cache": "cold", "wall": 9.0, "tests": 3,
              **suite_times.totals(rows), "date": "2026-01-01", "machine": "a CPU"}
    tables = {"run": "a run", **suite_times.breakdown(rows)}
    section = suite_times.render({"`make test`, cold cache": result}, tables)
    assert "| `make test`, cold cache | 3 | 9 s | 8 s | 2 s | 3 s | 6 / 3 | a CPU, 2026-01-01 |" \
        in section
    assert "| tests/test_b.py | 1 | 5.0 s | 62 % | 0.8 s | 1.0 s | 3 |" in section
    assert section.index("tests/test_b.py") < section.index("tests/test_a.py")  # by wall
    assert "| `jit(z)` | 1 | 1.0 s |" in section
    text = open(suite_times.PAGE, encoding="utf-8").read()
    copy = tmp_path / "testing.md"
    copy.write_text(text, encoding="utf-8")
    suite_times.write_page(section, str(copy))
    new = copy.read_text(encoding="utf-8")
    start, end = suite_times.MARKERS
    assert new.split(start)[1].split(end)[0].strip() == section
    assert new.split(start)[0] == text.split(start)[0]
    assert new.split(end)[1] == text.split(end)[1]


def test_the_page_lists_the_registry_sweeps():
    """docs/testing.md's sweep table is the registry's (rerun ``python tests/suite_times.py
    --sweeps`` after changing tests/models.py or a sweep)."""
    text = open(suite_times.PAGE, encoding="utf-8").read()
    start, end = suite_times.SWEEP_MARKERS
    assert text.split(start)[1].split(end)[0].strip() == suite_times.render_sweeps()
    caps = {c for c, *_ in suite_times.sweeps()}
    assert ("mujoco",) in caps and ("chain_paths",) in caps


def test_recorded_results_are_complete():
    """Every recorded mode names its machine and has the totals the page shows."""
    with open(suite_times.RESULTS) as f:
        results = json.load(f)
    runs = {k: v for k, v in results.items() if k != "tables"}
    assert runs
    for r in runs.values():
        assert r["machine"] and r["date"] and r["tests"] > 0 and r["wall"] > 0
