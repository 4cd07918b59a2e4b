"""Where the test suite's time goes: runs it as ``make test`` (or ``make test-fast``) does, with
``timing.py`` recording every test, and writes the breakdown into docs/testing.md.

    .venv/bin/python tests/suite_times.py                 # make test, cold compilation cache
    .venv/bin/python tests/suite_times.py --fast          # make test-fast, cold cache
    .venv/bin/python tests/suite_times.py --fast --warm   # make test-fast on the cache as it is
    .venv/bin/python tests/suite_times.py --no-write      # print only

A cold run gets an empty persistent compilation cache of its own (what a fresh clone has);
a warm one uses the suite's (``.cache/jax``, filled by earlier runs). Each run's totals are kept
in ``tests/suite_times.json`` by mode, so the page shows every mode's latest measurement; the
per-file and slowest-test tables are those of the latest run of ``make test`` (cold), or of
this run with ``--tables``.
"""

from __future__ import annotations

import argparse
import collections
import datetime
import glob
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PAGE = os.path.join(ROOT, "docs", "testing.md")
RESULTS = os.path.join(HERE, "suite_times.json")
MARKERS = ("<!-- suite-times:start -->", "<!-- suite-times:end -->")
SWEEP_MARKERS = ("<!-- sweeps:start -->", "<!-- sweeps:end -->")

#: pytest's arguments per mode: the Makefile's targets (its lint step aside).
MODES = {
    "make test": ["-n", "2", "--dist", "loadgroup"],
    "make test-fast": ["-n", "2", "--dist", "loadgroup", "-m", "not slow",
                       "--ignore=tests/test_corpus.py"],
}


def machine() -> str:
    """CPU model, cores, SIMD flags that matter here, Python and jax versions."""
    model, flags = platform.processor() or "unknown CPU", set()
    try:
        with open("/proc/cpuinfo") as f:
            info = f.read()
        model = re.search(r"model name\s*:\s*(.*)", info).group(1).strip()
        flags = set(re.search(r"flags\s*:\s*(.*)", info).group(1).split())
    except (OSError, AttributeError):
        pass
    simd = "/".join(s for s in ("avx2", "avx512f", "fma") if s in flags) or "none listed"
    import jax

    return (f"{model}, {os.cpu_count()} cores ({simd}), Python {platform.python_version()}, "
            f"jax {jax.__version__}")


def run(mode: str, warm: bool, folder: str) -> dict:
    """Run the suite in ``mode``, recording into ``folder``; its totals."""
    env = dict(os.environ, JAXDYN_TEST_TIMES=folder)
    cache = None
    if not warm:
        cache = tempfile.mkdtemp(prefix="jaxdyn-cold-cache-")
        env["JAXDYN_TEST_CACHE"] = cache
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *MODES[mode]]
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    tail = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
    print(tail)
    if proc.returncode != 0:
        sys.exit(f"the suite failed (exit {proc.returncode}):\n{proc.stdout[-3000:]}")
    rows = read(folder)
    return {"mode": mode, "cache": "warm" if warm else "cold", "wall": round(wall, 1),
            "tests": len(rows), "summary": tail, **totals(rows),
            "date": datetime.date.today().isoformat(), "machine": machine()}


def read(folder: str) -> list[dict]:
    return [json.loads(line) for path in glob.glob(os.path.join(folder, "*.jsonl"))
            for line in open(path)]


def totals(rows: list[dict]) -> dict:
    keys = ("wall", "trace", "lower", "compile", "cache_load", "compiles", "cache_hits")
    return {f"sum_{k}": round(sum(r[k] for r in rows), 1) for k in keys
            if all(k in r for r in rows)}


def per_file(rows: list[dict]) -> list[tuple[str, dict]]:
    files = collections.defaultdict(list)
    for r in rows:
        files[r["test"].split("::")[0]].append(r)
    table = [(f, {"tests": len(rs), **totals(rs)}) for f, rs in files.items()]
    return sorted(table, key=lambda x: -x[1]["sum_wall"])


def programs(rows: list[dict], n: int = 12) -> list[dict]:
    """The programs that took the most XLA compile time (by JAX's name for them: the jitted
    function's), with how many executables of that name were compiled or loaded."""
    by_name = collections.defaultdict(lambda: [0, 0.0])
    for r in rows:
        for event, name, seconds in r.get("programs", []):
            if event == "compile":
                by_name[name][0] += 1
                by_name[name][1] += seconds
    top = sorted(by_name.items(), key=lambda x: -x[1][1])[:n]
    return [{"name": name, "executables": k, "compile": round(t, 1)} for name, (k, t) in top]


def breakdown(rows: list[dict]) -> dict:
    """Per-file totals and the slowest tests of one run (what the page's tables show)."""
    slowest = sorted(rows, key=lambda r: -r["wall"])[:15]
    return {"total_wall": round(sum(r["wall"] for r in rows), 1),
            "per_file": per_file(rows), "programs": programs(rows),
            "slowest": [{"test": r["test"], "wall": round(r["wall"], 1),
                         "trace": round(r["trace"] + r["lower"], 1),
                         "compile": round(r["compile"] - r["cache_load"], 1)} for r in slowest]}


def render(results: dict, tables: dict | None) -> str:
    """The page's section between the markers."""
    lines = ["| run | tests | wall | test time (both workers) | tracing + lowering | "
             "XLA compile | executables compiled / loaded from the cache | machine, date |",
             "|---|---|---|---|---|---|---|---|"]
    for key in sorted(results):
        r = results[key]
        where = f"{r['machine']}, {r['date']}" + (
            f"; calibration {r['calibration']}" if "calibration" in r else "")
        if "sum_wall" not in r:  # measured by wall clock only
            lines.append(f"| {key} | {r['tests']} | {r['wall']:.0f} s | - | - | - | - | "
                         f"{where} |")
            continue
        xla = r["sum_compile"] - r["sum_cache_load"]
        lines.append(
            f"| {key} | {r['tests']} | {r['wall']:.0f} s | "
            f"{r['sum_wall']:.0f} s | {r['sum_trace'] + r['sum_lower']:.0f} s | {xla:.0f} s | "
            + (f"{int(r['sum_compiles'] - r['sum_cache_hits'])} / {int(r['sum_cache_hits'])}"
               if "sum_compiles" in r else "-")
            + f" | {where} |")
    if not tables:
        return "\n".join(lines)
    total = tables["total_wall"]
    lines += ["", f"Per test file, in {tables['run']} (seconds summed over both workers; a "
              "subprocess's compiles count as wall time only):", "",
              "| file | tests | wall | share | tracing + lowering | XLA compile | executables |",
              "|---|---|---|---|---|---|---|"]
    for name, t in tables["per_file"]:
        lines.append(f"| {name} | {t['tests']} | {t['sum_wall']:.1f} s | "
                     f"{100 * t['sum_wall'] / total:.0f} % | "
                     f"{t['sum_trace'] + t['sum_lower']:.1f} s | "
                     f"{t['sum_compile'] - t['sum_cache_load']:.1f} s | {int(t['sum_compiles'])} |")
    lines += ["", "Its slowest tests:", "", "| test | wall | tracing + lowering | XLA compile |",
              "|---|---|---|---|"]
    for r in tables["slowest"]:
        lines.append(f"| `{r['test']}` | {r['wall']:.1f} s | {r['trace']:.1f} s | "
                     f"{r['compile']:.1f} s |")
    if tables.get("programs"):
        lines += ["", "The programs that took the most compile time (JAX's name: the jitted "
                  "function; loads from the cache included):", "",
                  "| program | executables | compile |", "|---|---|---|"]
        for r in tables["programs"]:
            lines.append(f"| `{r['name']}` | {r['executables']} | {r['compile']:.1f} s |")
    return "\n".join(lines)


def sweeps() -> list[tuple[tuple[str, ...], list[str], tuple[str, ...], tuple[str, ...]]]:
    """Every registry sweep of the test files (a ``robots(...)`` call): (capabilities, the files
    that use it, the robots make test-fast runs, the robots only make test runs)."""
    import ast

    sys.path.insert(0, HERE)
    from models import fast_sample, names

    found: dict[tuple[str, ...], set[str]] = collections.defaultdict(set)
    for path in sorted(glob.glob(os.path.join(HERE, "test_*.py"))):
        if os.path.basename(path) == "test_suite.py":  # the registry's own tests
            continue
        for node in ast.walk(ast.parse(open(path, encoding="utf-8").read())):
            if (isinstance(node, ast.Call) and getattr(node.func, "id", None) == "robots"
                    and all(isinstance(a, ast.Constant) for a in node.args)):
                found[tuple(a.value for a in node.args)].add(os.path.basename(path))
    out = []
    for caps, files in sorted(found.items()):
        selected = names(*caps)
        fast = fast_sample(selected)
        out.append((caps, sorted(files), fast, tuple(n for n in selected if n not in fast)))
    return out


def render_sweeps() -> str:
    lines = ["| sweep (`robots(...)`) | test files | `make test-fast` | `make test` adds |",
             "|---|---|---|---|"]
    for caps, files, fast, rest in sweeps():
        lines.append(f"| {', '.join(caps) or '(every robot)'} | {', '.join(files)} | "
                     f"{', '.join(fast)} | {', '.join(rest) or '-'} |")
    return "\n".join(lines)


def write_page(section: str, page: str = PAGE, markers: tuple[str, str] = MARKERS):
    with open(page, encoding="utf-8") as f:
        text = f.read()
    start, end = markers
    if start not in text or end not in text:
        raise SystemExit(f"{page} has no {start} ... {end} markers")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    with open(page, "w", encoding="utf-8") as f:
        f.write(f"{head}{start}\n{section}\n{end}{tail}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--fast", action="store_true", help="make test-fast instead of make test")
    p.add_argument("--warm", action="store_true", help="use the suite's compilation cache")
    p.add_argument("--tables", action="store_true",
                   help="per-file tables from this run (default: from a cold make test)")
    p.add_argument("--from", dest="folder", help="write the tables of a recorded run "
                   "(JAXDYN_TEST_TIMES folder) instead of running the suite")
    p.add_argument("--no-write", action="store_true", help="print, do not write")
    p.add_argument("--sweeps", action="store_true",
                   help="only rewrite the table of sweeps (no run)")
    a = p.parse_args(argv)
    if a.sweeps:
        print(render_sweeps())
        if not a.no_write:
            write_page(render_sweeps(), markers=SWEEP_MARKERS)
        return
    mode = "make test-fast" if a.fast else "make test"
    results = json.load(open(RESULTS)) if os.path.exists(RESULTS) else {}
    tables = results.pop("tables", None)
    if a.folder:
        tables = {"run": f"the recorded run {os.path.basename(a.folder)}",
                  **breakdown(read(a.folder))}
    else:
        folder = tempfile.mkdtemp(prefix="jaxdyn-times-")
        r = run(mode, a.warm, folder)
        key = f"`{mode}`, {r['cache']} cache"
        results[key] = r
        if a.tables or (mode == "make test" and not a.warm):
            tables = {"run": f"`{mode}` ({r['cache']} cache, {r['date']})",
                      **breakdown(read(folder))}
    section = render(results, tables)
    print(section)
    if not a.no_write:
        with open(RESULTS, "w") as f:
            json.dump({**results, "tables": tables}, f, indent=1)
        write_page(section)
        write_page(render_sweeps(), markers=SWEEP_MARKERS)


if __name__ == "__main__":
    main()
