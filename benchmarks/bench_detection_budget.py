"""Detector accuracy per training budget (issue 6: which config is a good `quick` preset).

Trains one config (a preset name or a partial YAML over ``quick``) for ``--epochs`` on the
detection benchmark's kitti-like training set (``bench_detection.SPLITS``: 96 x 10 frames since
session 12, 48 x 10 before, so one epoch is now twice the steps of the earlier budget rows in
``results/detection.md``; simulated into ``--work`` when absent) and scores it like ``bench_detection.py``: kitti-like val (in domain)
and waymo-like val (source only), AP_3D strict / loose and AP_BEV loose, Waymo LEVEL_1, front view
+-45 deg. Prints one JSON line with the training time and frames/s, and appends it to
``--results``.

Usage::

    .venv/bin/python benchmarks/bench_detection_budget.py --name quick8 --config quick --epochs 8 \
        --work /tmp/bench_det --threads 1
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from bench_detection import ap_table, load_gt, run_detector, simulate  # noqa: E402

from fast3d.detection import DatasetSamples, load_config, load_detector, train_detector  # noqa: E402
from fast3d.evaluation import evaluate_sequences  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--name", required=True)
    ap.add_argument("--config", default="quick", help="preset name or YAML file")
    ap.add_argument("--epochs", type=int, required=True)
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_det"))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--results", type=Path, help="append the JSON line here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    data = simulate(args.work)
    cfg = replace(load_config(args.config), epochs=args.epochs)
    out = args.work / "budget" / args.name
    t0 = time.perf_counter()
    train_detector(DatasetSamples(data["kitti-like-train"]), cfg, out, device=args.device, progress=False)
    hist = json.loads((out / "train_log.json").read_text())["history"]
    res = {"name": args.name, "config": str(args.config), "epochs": args.epochs,
           "threads": args.threads, "train_s": round(time.perf_counter() - t0, 1),
           "frames_per_s": [round(h["frames_per_s"], 2) for h in hist],
           "load": subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()}
    det = load_detector(out, device=args.device)
    for label in ("kitti-like-val", "waymo-like-val"):
        frames, gt = load_gt(data[label])
        pred, spf = run_detector(det, frames, None)
        r = evaluate_sequences(gt, pred)
        res[label] = {"ap3d_strict": ap_table(r), "ap3d_loose": ap_table(r, "3d", "loose"),
                      "apbev_loose": ap_table(r, "bev", "loose"), "s_per_frame": spf}
    line = json.dumps(res)
    print(line)
    if args.results:
        with args.results.open("a") as f:
            f.write(line + "\n")


if __name__ == "__main__":
    main()
