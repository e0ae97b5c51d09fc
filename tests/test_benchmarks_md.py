"""BENCHMARKS.md is built from benchmarks/results/ (benchmarks/make_benchmarks_md.py)."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _builder():
    spec = importlib.util.spec_from_file_location("make_benchmarks_md",
                                                  ROOT / "benchmarks" / "make_benchmarks_md.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_benchmarks_md_is_rebuilt_from_the_results():
    assert (ROOT / "BENCHMARKS.md").read_text() == _builder().build(), \
        "BENCHMARKS.md is out of date: run benchmarks/make_benchmarks_md.py"


def test_headings_shift_outside_code_fences_only():
    m = _builder()
    assert m.shifted("# A\ntext\n```\n# comment\n```\n## B\n") == "## A\ntext\n```\n# comment\n```\n### B\n"
