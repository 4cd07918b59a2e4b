"""Test set-up: float64 is enabled so that both dtype suites run in one process; models are
built with an explicit dtype and every kernel then computes in that dtype.

Fixtures and hooks only: what the test files share is in ``helpers.py`` (comparisons,
derivative checks), ``models.py`` (the test robots), ``kernel_registry.py`` (the kernels) and
``reference.py`` (the reference libraries); no test file imports this one."""

import gc
import os

# Tests are compile-bound: XLA's backend optimisation level 0 halves compile time and does
# not change what is computed. (test_cli runs the demo without it, at XLA's defaults.)
FAST_COMPILE_FLAGS = ("--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true "
                      "--xla_cpu_use_fusion_emitters=false")
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + FAST_COMPILE_FLAGS).strip()

# JAX's persistent compilation cache: an executable compiled once (by either pytest-xdist
# worker, or by the subprocesses that inherit these variables: docs pages, the sharded run)
# is loaded from disk when another test, module or run lowers the same program (same
# StableHLO, XLA flags, jax version and device), instead of being compiled again. Loading
# gives the same machine code, so the same numbers (test_compilation_cache.py checks it).
# JAXDYN_TEST_CACHE=<folder> puts it elsewhere; JAXDYN_TEST_CACHE=off turns it off.
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CACHE_DIR = os.environ.get("JAXDYN_TEST_CACHE", os.path.join(ROOT, ".cache", "jax"))
if CACHE_DIR != "off":
    os.environ["JAX_COMPILATION_CACHE_DIR"] = CACHE_DIR
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"  # default: only >= 1 s
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "-1"  # every size

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from timing import pytest_runtest_protocol  # noqa: E402, F401  (JAXDYN_TEST_TIMES=<folder>)

jax.config.update("jax_enable_x64", True)

# The suite is compile-bound, and the CPU's column-sum products (jaxdyn.compute) compile ~1.5x
# slower than XLA dots. Tests therefore trace with dots (JAXDYN_PRODUCTS, read when jaxdyn is
# imported); test_products.py checks that every kernel gives the same numbers with columns
# (JAXDYN_TEST_PRODUCTS=columns runs the whole suite with them).
os.environ["JAXDYN_PRODUCTS"] = os.environ.get("JAXDYN_TEST_PRODUCTS", "dot")

# XLA's CPU JIT gives each compiled kernel memory mappings of its own: the VJP of every kernel
# (test_gradients.py) holds about 3,500, and a worker that kept every executable alive reached
# Linux's vm.max_map_count (65,530). mmap then failed inside LLVM ("Cannot allocate memory"),
# and throwing that error crashed the worker (docs/design.md, "Memory mappings of compiled
# programs"). The compiled executables are therefore freed after a test that leaves the worker
# holding more than MAX_MAPPINGS; until then they are shared by every test and module the
# worker runs (jit caches live as long as their functions). JAXDYN_TEST_MAPS_LOG=<file>
# records the mappings held after every test.
MAX_MAPPINGS = 25_000


def pytest_runtest_teardown(item):
    from helpers import memory_mappings

    held = memory_mappings()
    log = os.environ.get("JAXDYN_TEST_MAPS_LOG")
    if log:
        with open(log, "a") as f:
            f.write(f"{os.getpid()} {held} {item.nodeid}\n")
    if held > MAX_MAPPINGS:
        jax.clear_caches()
        gc.collect()


@pytest.fixture(params=[np.float32, np.float64], ids=["float32", "float64"])
def dtype(request):
    return request.param


# --------------------------------------------------------------------------------------------
# pytest-xdist (make test: -n 2 --dist loadgroup): keep each module on one worker (its
# module-scoped fixtures and jit caches are compiled once), except the corpus, whose robots
# are independent and spread over the workers.


def pytest_collection_modifyitems(items):
    for item in items:
        module = item.module.__name__
        if module != "test_corpus":
            item.add_marker(pytest.mark.xdist_group(module))


# --------------------------------------------------------------------------------------------
# The corpus summary (test_corpus.py records one row per robot; works under pytest-xdist).

_CORPUS_ROWS: list[dict] = []


def pytest_runtest_logreport(report):
    if report.when == "call":
        _CORPUS_ROWS.extend(v for k, v in report.user_properties if k == "corpus_row")


def pytest_terminal_summary(terminalreporter):
    if not _CORPUS_ROWS:
        return
    import corpus

    rows = sorted(_CORPUS_ROWS, key=lambda r: (r["file"], r["floating"]))
    tr = terminalreporter
    tr.section(f"example-robot-data corpus: {len(rows)} configurations vs Pinocchio")
    tr.write_line(f"{'robot':34s} {'base':8s} {'nq':>4s} {'nv':>4s} {'bodies':>6s}  "
                  "max rel. error vs Pinocchio: ID / M / FD")
    for r in rows:
        e = r["pinocchio"]
        tr.write_line(f"{corpus.robot_name(r['file']):34s} "
                      f"{'floating' if r['floating'] else 'fixed':8s} {r['nq']:4d} {r['nv']:4d} "
                      f"{r['nbodies']:6d}  " + " / ".join(f"{e[w]:.1e}" for w in corpus.QUANTITIES))
    measured = [r for r in rows if r["float32"]["inverse_dynamics"]]
    if measured:
        tr.write_line("float32 vs float64 relative error (states, median, p99, max):")
        for what, (n, med, p99, mx) in corpus.float32_envelope(measured).items():
            tr.write_line(f"  {what:18s} {n:5d}  {med:.1e}  {p99:.1e}  {mx:.1e}")
