"""Rebuild ``BENCHMARKS.md`` from ``benchmarks/results/``: the summary (``_summary.md``: the
machine and the goals at a glance) and then each area's report, in the order of the issues.

A report whose first line is a level-1 heading has all its headings moved one level down, so that
each area is a level-2 section of the one file. Edit the files under ``benchmarks/results/``, not
``BENCHMARKS.md``.

Usage::

    .venv/bin/python benchmarks/make_benchmarks_md.py [--check]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
#: the areas' reports, in the order of the issues (2-9)
ORDER = ("geometry", "simulator", "evaluation", "data", "detection", "flow", "pseudo_labels", "run")


def shifted(text: str) -> str:
    """``text`` with every Markdown heading outside code fences one level deeper."""
    out, fence = [], False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fence = not fence
        out.append("#" + line if not fence and line.startswith("#") else line)
    return "\n".join(out) + "\n"


def build() -> str:
    parts = [(RESULTS / "_summary.md").read_text().rstrip("\n") + "\n"]
    for name in ORDER:
        text = (RESULTS / f"{name}.md").read_text()
        parts.append(shifted(text) if text.startswith("# ") else text)
    return "\n".join(p.rstrip("\n") + "\n" for p in parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if BENCHMARKS.md is out of date")
    args = ap.parse_args()
    text, target = build(), ROOT / "BENCHMARKS.md"
    if args.check:
        sys.exit(0 if target.read_text() == text else 1)
    tmp = target.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(target)


if __name__ == "__main__":
    main()
