"""The documentation runs as written: every ```python block of README.md and docs/*.md.

One test per page (pages found by glob, so a new page is covered). A page's blocks run in
order in one namespace, in a fresh Python process (JAX's defaults: float32 unless a block
enables x64; nothing leaks from the test process, which enables x64). A block fenced
```` ```python no-run: REASON ```` is not run; the reason is required. Other fences (bash,
text) are never run.

Also: every relative link of those pages points at an existing file (and, for a link into a
markdown page, at an existing heading), README.md stays short, the bad-input table of
docs/errors.md names tests that exist, and the writers of the generated tables
(``benchmarks/run.py --docs``, ``tests/corpus.py``) write where the pages expect them.

    .venv/bin/python -m pytest -q tests/test_docs.py
    .venv/bin/python tests/test_docs.py docs/dynamics.md  # run one page's blocks, verbosely
"""

from __future__ import annotations

import glob
import importlib
import json
import os
import re
import subprocess
import sys
import time
import traceback

import pytest

#: Every page runs in a fresh process (about 2.5 minutes): skipped by `make test-fast`
#: (-m "not slow"),
#: run by `make test`.
pytestmark = pytest.mark.slow

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), os.pardir))
PAGES = sorted([os.path.join(ROOT, "README.md"),
                *glob.glob(os.path.join(ROOT, "docs", "*.md"))])
README_LIMIT = 10 * 1024  # bytes
#: Seconds one page's blocks may take (all pages together run in a few minutes).
PAGE_TIMEOUT = 600

_FENCE = re.compile(r"^(\s*)(`{3,}|~{3,})\s*([^\s`]*)\s*(.*)$")


def rel(path: str) -> str:
    return os.path.relpath(path, ROOT)


def code_blocks(text: str) -> list[tuple[int, str, str, str]]:
    """(first line number of the code, language, the rest of the info string, code) of every
    fenced block."""
    blocks, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence, lang, info = m.groups()
        body, j = [], i + 1
        while j < len(lines) and not lines[j].strip().startswith(fence):
            line = lines[j]
            body.append(line[len(indent):] if line.startswith(indent) else line)
            j += 1
        blocks.append((i + 2, lang.lower(), info.strip(), "\n".join(body) + "\n"))
        i = j + 1
    return blocks


def python_blocks(path: str) -> tuple[list[tuple[int, str]], list[tuple[int, str]]]:
    """(blocks to run, blocks marked no-run with their reasons) of a page."""
    run, skipped = [], []
    for line, lang, info, code in code_blocks(open(path, encoding="utf-8").read()):
        if lang not in ("python", "py"):
            continue
        if info.startswith("no-run"):
            skipped.append((line, info[len("no-run"):].lstrip(" :").strip()))
        else:
            run.append((line, code))
    return run, skipped


def run_page(path: str, verbose: bool = True) -> int:
    """Run a page's python blocks in order in one namespace; 1 (with the traceback) if one
    raises."""
    os.chdir(ROOT)
    namespace = {"__name__": "__docs__"}
    blocks, _ = python_blocks(path)
    for line, code in blocks:
        where = f"{rel(path)}:{line}"
        if verbose:
            print(f"--- {where}", flush=True)
        start = time.perf_counter()
        try:
            exec(compile(code, where, "exec"), namespace)
        except BaseException:  # noqa: BLE001 - reported, then the page fails
            traceback.print_exc()
            print(f"FAILED: the block at {where}", flush=True)
            return 1
        if verbose:
            print(f"    ({time.perf_counter() - start:.1f} s)", flush=True)
    return 0


# ---- the tests ---------------------------------------------------------------------------


def _ids(paths):
    return [rel(p) for p in paths]


def test_pages_are_found():
    names = _ids(PAGES)
    assert "README.md" in names and "docs/kernels.md" in names, names


@pytest.mark.parametrize("page", PAGES, ids=_ids(PAGES))
def test_python_blocks_run(page):
    """Every python block of the page runs as written (in order, one namespace)."""
    blocks, skipped = python_blocks(page)
    for line, reason in skipped:
        assert reason, f"{rel(page)}:{line}: a no-run block needs a reason in its fence"
    if not blocks:
        return
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    env["MPLBACKEND"] = "Agg"
    proc = subprocess.run([sys.executable, os.path.abspath(__file__), page], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=PAGE_TIMEOUT)
    assert proc.returncode == 0, (f"a python block of {rel(page)} failed:\n"
                                  + (proc.stdout + proc.stderr)[-6000:])

@pytest.mark.parametrize("page", PAGES, ids=_ids(PAGES))
def test_relative_links_exist(page):
    """Every relative link (and image) points at a file that exists; a link to a heading
    of a markdown page (``page.md#anchor``, ``#anchor``) at a heading that exists."""
    text = open(page, encoding="utf-8").read()
    bad = []
    for target in links(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        file, _, anchor = target.partition("#")
        path = os.path.normpath(os.path.join(os.path.dirname(page), file)) if file else page
        if not os.path.exists(path):
            bad.append(f"{target} (no file {rel(path)})")
        elif anchor and path.endswith(".md") and anchor not in anchors(path):
            bad.append(f"{target} (no heading #{anchor} in {rel(path)})")
    assert not bad, f"broken links in {rel(page)}: {bad}"


def links(text: str) -> list[str]:
    """The targets of markdown links and images, and of HTML src/href attributes, outside
    code blocks and code spans."""
    text = re.sub(r"^(`{3,}|~{3,}).*?^\1", "", text, flags=re.S | re.M)
    text = re.sub(r"`[^`\n]*`", "", text)
    found = re.findall(r"\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)", text)
    found += re.findall(r"^\s*\[[^\]]+\]:\s*(\S+)", text, flags=re.M)
    found += re.findall(r"(?:src|href)=\"([^\"]+)\"", text)
    return found


def anchors(path: str) -> set[str]:
    """GitHub's heading anchors of a markdown page."""
    text = re.sub(r"^(`{3,}|~{3,}).*?^\1", "", open(path, encoding="utf-8").read(),
                  flags=re.S | re.M)
    out, seen = set(), {}
    for heading in re.findall(r"^#{1,6}\s+(.+?)\s*#*\s*$", text, flags=re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def test_a_raising_block_fails_its_page(tmp_path):
    """The runner fails a page whose block raises, and reads no-run fences and their reasons."""
    page = tmp_path / "page.md"
    page.write_text("```python\nx = 1\n```\n\n```python no-run: needs a GPU\nraise SystemExit(3)\n"
                    "```\n\n```bash\nexit 1\n```\n\n```python\nassert x == 2, 'x is 1'\n```\n",
                    encoding="utf-8")
    blocks, skipped = python_blocks(str(page))
    assert [line for line, _ in blocks] == [2, 14] and skipped == [(6, "needs a GPU")]
    proc = subprocess.run([sys.executable, os.path.abspath(__file__), str(page)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and "x is 1" in proc.stderr and "FAILED" in proc.stdout, proc


def test_readme_is_short():
    size = os.path.getsize(os.path.join(ROOT, "README.md"))
    assert size <= README_LIMIT, f"README.md is {size} bytes (at most {README_LIMIT})"


def test_error_table_names_existing_tests():
    """Every row of docs/errors.md's bad-input table names ``tests/FILE.py::test_NAME``
    tests that exist (so every documented behaviour is tested)."""
    text = open(os.path.join(ROOT, "docs", "errors.md"), encoding="utf-8").read()
    section = text.split("### Bad input", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| ") and "::" in line]
    assert len(rows) >= 15, f"the bad-input table has only {len(rows)} rows"
    sys.path.insert(0, os.path.dirname(__file__))
    for row in rows:
        refs = re.findall(r"`tests/(\w+)\.py::(\w+)`", row)
        assert refs, f"row without a test reference: {row}"
        for module, name in refs:
            assert hasattr(importlib.import_module(module), name), f"{module}.{name} missing"


def _block(text: str, start: str, end: str) -> str:
    assert text.count(start) == 1 and text.count(end) == 1, f"need one {start} ... {end}"
    return text.split(start, 1)[1].split(end, 1)[0]


def test_benchmark_block_is_what_the_writer_writes(tmp_path):
    """docs/performance.md's bench:cpu block is what ``benchmarks.run --docs cpu`` writes from
    benchmarks/results/cpu.json, and the writer replaces only that block."""
    sys.path.insert(0, ROOT)
    from benchmarks import run

    results = json.load(open(os.path.join(ROOT, "benchmarks", "results", "cpu.json")))
    rows = [r for r in results["rows"] if "error" not in r]
    record = results.get("machine")
    page = os.path.join(ROOT, "docs", "performance.md")
    text = open(page, encoding="utf-8").read()
    start, end = "<!-- bench:cpu:start -->", "<!-- bench:cpu:end -->"
    assert _block(text, start, end) == "\n" + run.docs_block(rows, 4096, record) + "\n"
    assert run.DOCS_PAGE == page
    copy = tmp_path / "performance.md"
    copy.write_text(text.replace(_block(text, start, end), "\nold\n"), encoding="utf-8")
    run.update_docs(run.docs_block(rows, 4096, record), "cpu", str(copy))
    assert copy.read_text(encoding="utf-8") == text
    parser_help = subprocess.run([sys.executable, "-m", "benchmarks.run", "--help"], cwd=ROOT,
                                 capture_output=True, text=True, timeout=120).stdout
    assert "--docs" in parser_help and "--readme" in parser_help, parser_help


def test_corpus_writer_writes_the_testing_page(tmp_path):
    """``tests/corpus.py`` writes its tables between docs/testing.md's corpus markers and
    nothing else (checked on made-up rows; the sweep itself is not rerun here)."""
    sys.path.insert(0, os.path.dirname(__file__))
    import corpus

    assert os.path.normpath(corpus.DOCS_PAGE) == os.path.join(ROOT, "docs", "testing.md")
    text = open(corpus.DOCS_PAGE, encoding="utf-8").read()
    for start, end in (corpus.DOCS_MARKERS, corpus.FLOAT32_MARKERS):
        _block(text, start, end)
    errs = {"inverse_dynamics": 1e-16, "mass_matrix": 2e-16, "forward_dynamics": 3e-16}
    rows = [{"file": "a/a.urdf", "floating": fl, "options": {}, "nq": 2 + 7 * fl,
             "nv": 2 + 6 * fl, "nbodies": 2 + fl, "pinocchio": errs,
             "float32": {w: [1e-7, 2e-7] if fl else [] for w in corpus.QUANTITIES}}
            for fl in (False, True)]
    failures = [("b/b.urdf", False, {}, "<robot> misses its 'name'")]
    copy = tmp_path / "testing.md"
    copy.write_text(text, encoding="utf-8")
    corpus.write_docs(corpus.docs_blocks(rows, failures), str(copy))
    new = copy.read_text(encoding="utf-8")
    block = _block(new, *corpus.DOCS_MARKERS)
    assert "| a/a.urdf | floating | - | 9 | 8 | 3 | 1.0e-16 / 2.0e-16 / 3.0e-16 |" in block
    assert "| b/b.urdf | fixed | - | <robot> misses its 'name' |" in block
    assert "The 2 configurations that load" in block
    assert "| inverse_dynamics | 2 | 1.5e-07 |" in _block(new, *corpus.FLOAT32_MARKERS)
    outside = [part for i, part in enumerate(re.split(r"<!-- corpus[\w-]*:(?:start|end) -->",
                                                      new)) if i % 2 == 0]
    assert outside == [part for i, part in enumerate(
        re.split(r"<!-- corpus[\w-]*:(?:start|end) -->", text)) if i % 2 == 0]


if __name__ == "__main__":
    sys.exit(run_page(os.path.abspath(sys.argv[1])))
