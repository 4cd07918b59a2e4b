"""Per-test wall and compile time, for the suite's breakdown in docs/testing.md.

A pytest plugin (``conftest.py`` loads it): with ``JAXDYN_TEST_TIMES=<folder>`` set, every
process (each xdist worker) appends one JSON line per test to ``<folder>/<pid>.jsonl``:
its node id, wall seconds (setup + call + teardown, so a module fixture's first use is charged
to the test that builds it), the seconds JAX spent in that time tracing to jaxprs, lowering
to StableHLO, compiling (XLA, or a load from the persistent compilation cache: ``compile``
includes ``cache_load``), how many executables it asked for and the cache gave back, and
``programs``: each trace, lowering and compile as ``[event, program name, seconds]``.
Subprocesses (the docs pages, the sharded run, the CLI) count as wall time only.
``python tests/suite_times.py`` runs the suite this way and writes the tables."""

from __future__ import annotations

import json
import os
import time

import jax.monitoring
import pytest

#: JAX's duration events, by the name the tables give them.
EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/core/compile/backend_compile_duration": "compile",
    "/jax/compilation_cache/cache_retrieval_time_sec": "cache_load",
}

#: JAX's counted events: the compilations that the persistent cache answered.
COUNTS = {"/jax/compilation_cache/cache_hits": "cache_hits"}

_totals = dict.fromkeys([*EVENTS.values(), "compiles", *COUNTS.values()], 0.0)

#: This test's events by program: [event name, program name, seconds].
_programs: list[list] = []


def _listen_duration(event: str, duration: float, fun_name: str = "", **_):
    name = EVENTS.get(event)
    if name is not None:
        _totals[name] += duration
        _totals["compiles"] += name == "compile"  # one event per executable asked of XLA
        if name in ("trace", "lower", "compile"):
            _programs.append([name, fun_name, round(duration, 4)])


def _listen_count(event: str, **_):
    name = COUNTS.get(event)
    if name is not None:
        _totals[name] += 1


jax.monitoring.register_event_duration_secs_listener(_listen_duration)
jax.monitoring.register_event_listener(_listen_count)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    folder = os.environ.get("JAXDYN_TEST_TIMES")
    if not folder:
        yield
        return
    before = dict(_totals)
    _programs.clear()
    start = time.perf_counter()
    yield
    row = {"test": item.nodeid, "wall": time.perf_counter() - start, "worker": os.getpid(),
           "start": start}
    row.update({k: _totals[k] - before[k] for k in _totals})
    row["programs"] = list(_programs)
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, f"{os.getpid()}.jsonl"), "a") as f:
        f.write(json.dumps(row) + "\n")
