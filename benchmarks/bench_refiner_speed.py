"""What the second stage costs at inference (issue 6's speed goal): s/frame of one model with and
without its second stage (``RefinerConfig``), one scale and three-scale TTA, on a dataset's
frames, in batches of 4 as ``bench_detection.py``, after a warm-up batch; two rounds each,
alternating, so that load drifts hit both alike.

Usage::

    .venv/bin/python benchmarks/bench_refiner_speed.py --model RUN --data DIR --threads 2
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

import torch

from bench_detection import load_gt, run_detector
from fast3d.detection import TTAConfig, load_detector


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, required=True, help="a run folder with a second stage")
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    frames, _ = load_gt(args.data)
    two = load_detector(args.model, device=args.device)
    one = load_detector(args.model, device=args.device)
    if two.model.refiner is None:
        raise SystemExit(f"{args.model}: no second stage to time")
    one.model.refiner = None
    first = next(iter(frames.values()))[:4]
    rows = {}
    for det in (one, two):
        det.detect(first)  # warm-up
    for _ in range(2):
        for name, det in (("first stage", one), ("two stages", two)):
            for tta in (None, TTAConfig()):
                _, spf = run_detector(det, frames, tta)
                rows.setdefault((name, tta is not None), []).append(spf)
    n = sum(len(v) for v in frames.values())
    print(f"{n} frames of {args.data}, {args.threads} threads; "
          + subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    print("\n| model | one scale s/frame | TTA s/frame |\n|---|---|---|")
    for name in ("first stage", "two stages"):
        a, b = rows[(name, False)], rows[(name, True)]
        print(f"| {name} | {min(a):.3f} ({max(a):.3f}) | {min(b):.3f} ({max(b):.3f}) |")


if __name__ == "__main__":
    main()
