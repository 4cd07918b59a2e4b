"""The suite's persistent compilation cache (conftest.py) changes no result and is safe with two
workers: ``cache_run.py`` in fresh processes on an empty cache folder, twice at once (as the
two pytest-xdist workers share it), then once more, when every executable comes from the
cache. The results must be bitwise those of a process without the cache."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))


def _start(cache: str | None) -> subprocess.Popen:
    env = dict(os.environ)
    for k in [k for k in env if k.startswith("JAX_COMPILATION_CACHE") or
              k.startswith("JAX_PERSISTENT_CACHE")]:
        del env[k]
    if cache is not None:  # as conftest.py sets it
        env.update(JAX_COMPILATION_CACHE_DIR=cache, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                   JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="-1")
    return subprocess.Popen([sys.executable, os.path.join(HERE, "cache_run.py")], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _report(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-3000:]
    line = [x for x in out.splitlines() if x.startswith("REPORT ")][-1]
    return json.loads(line[len("REPORT "):])


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    cache = str(tmp_path_factory.mktemp("jax-cache"))
    uncached = _start(None)
    first = [_start(cache), _start(cache)]  # two workers filling one empty cache at once
    reports = {"uncached": _report(uncached), "first": [_report(p) for p in first]}
    reports["second"] = _report(_start(cache))
    reports["entries"] = len(os.listdir(cache))
    return reports


def test_cached_results_are_bitwise_the_uncached_ones(reports):
    expected = reports["uncached"]["results"]
    assert len(expected) == 6
    for r in [*reports["first"], reports["second"]]:
        assert r["results"] == expected


def test_the_second_run_loads_every_executable(reports):
    assert reports["entries"] > 0
    second = reports["second"]
    assert second["compiles"] > 0 and second["cache_hits"] == second["compiles"], second


def test_two_processes_filling_one_cache_raise_no_warning(reports):
    for r in [*reports["first"], reports["second"]]:
        assert not [w for w in r["warnings"] if "cache" in w.lower()], r["warnings"]
