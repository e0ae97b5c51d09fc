"""Score the models of finished ``fast3d run`` folders on a larger held-out target set (issue 9).

A run's own validation split is small (the Table 1 / 3 harness: 3 x 20 frames, a handful of
objects per class), so one object can decide a column. This benchmark re-scores every model a
run left behind (source only, each method's last cycle, fully supervised) on a separate
simulated waymo-like set, with the run's protocol (no test-time augmentation, Waymo AP,
LEVEL_1, front view +-45 deg, 0-75 m), and prints Table 3 (methods by class and IoU set) and
Table 1's closed gap against that run's SO and FS.

Steps:

1. simulate ``--data`` (``--sequences`` x ``--frames`` waymo-like frames, ``--seed``) if absent;
2. for each run folder, each model (``<head>/so/train/model``, ``<head>/fs/train/model``,
   ``<head>/<method>/cycle<N>/train/model`` with the largest N): detect and evaluate;
3. print the tables; ``--json`` writes every figure.

``--models NAME=DIR ...`` adds model folders trained outside a run (e.g. ``bench_detection.py
--models SN``'s ``full-SN-center``) as rows ``<head>/NAME`` of every run's tables, closed gap
included.

Usage::

    .venv/bin/python benchmarks/bench_heldout.py --data /tmp/heldout --runs /tmp/t9 /tmp/t9s1 \
        --sequences 12 --frames 20 --seed 704 --threads 1
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
from pathlib import Path

import numpy as np
import torch
from bench_detection import load_gt, run_detector  # benchmarks/ is on the path as the script's folder

from fast3d.detection import load_detector
from fast3d.detection.voxelize import in_fov
from fast3d.evaluation import closed_gap, evaluate_sequences

CELLS = [("3d", "strict", "Vehicle"), ("3d", "strict", "Pedestrian"), ("3d", "strict", "Cyclist"),
         ("3d", "loose", "Vehicle"), ("3d", "loose", "Pedestrian"), ("3d", "loose", "Cyclist"),
         ("bev", "strict", "Vehicle")]
IOU = {"strict": {"Vehicle": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5},
       "loose": {"Vehicle": 0.5, "Pedestrian": 0.25, "Cyclist": 0.25}}


def cell_name(box_type: str, iou_set: str, cls: str) -> str:
    return f"{cls} {'AP_BEV' if box_type == 'bev' else 'AP_3D'}@{IOU[iou_set][cls]}"


def run_models(run: Path) -> dict[str, Path]:
    """Method name -> model folder of a run folder (SO, FS, each method's last cycle)."""
    models: dict[str, Path] = {}
    order = lambda p: (p.name != "so", p.name == "fs", p.name)  # SO, the methods, FS
    for head_dir in sorted(p for p in run.iterdir() if (p / "so").is_dir()):
        head = head_dir.name
        for d in sorted(head_dir.iterdir(), key=order):
            if (d / "train" / "model" / "checkpoint.pt").is_file():
                models[f"{head}/{d.name.upper()}"] = d / "train" / "model"
                continue
            cycles = sorted((int(m.group(1)), c) for c in d.glob("cycle*")
                            if (m := re.fullmatch(r"cycle(\d+)", c.name))
                            and (c / "train" / "model" / "checkpoint.pt").is_file())
            if cycles:
                models[f"{head}/{d.name}"] = cycles[-1][1] / "train" / "model"
    if not models:
        raise SystemExit(f"{run}: no trained model found (not a finished fast3d run folder?)")
    return models


def extra_model(spec: str) -> tuple[str, Path]:
    """``NAME=DIR`` -> (``<head>/NAME``, DIR) for a trained model folder outside a run."""
    from fast3d.detection.checkpoint import read_run_config
    name, sep, path = spec.partition("=")
    if not sep or not name or not path:
        raise SystemExit(f"--models {spec!r}: expected NAME=DIR")
    if not (Path(path) / "checkpoint.pt").is_file():
        raise SystemExit(f"{path}: no checkpoint.pt (not a trained model folder)")
    return f"{read_run_config(Path(path)).detector.head}/{name}", Path(path)


def count_gt(gt: dict, fov: float = 45.0, max_range: float = 75.0) -> dict[str, int]:
    counts: dict[str, int] = {}
    for per in gt.values():
        for g in per:
            sel = (g.num_points != 0) & in_fov(g.boxes[:, :2], fov) \
                & (np.linalg.norm(g.boxes[:, :2], axis=1) < max_range)
            for c in g.classes[sel]:
                counts[str(c)] = counts.get(str(c), 0) + 1
    return counts


def score(model: Path, frames: dict, gt: dict, counts: dict[str, int]) -> dict:
    pred, spf = run_detector(load_detector(model, device="cpu"), frames, None)
    res = evaluate_sequences(gt, pred)
    out = {"s_per_frame": spf}
    for box_type, iou_set, cls in CELLS:
        m = res["metrics"][box_type][iou_set].get(f"{cls}/all/L1")
        # a class without ground truth in view has no AP (the evaluator's 0 is not a score)
        out[cell_name(box_type, iou_set, cls)] = None if m is None or not counts.get(cls) \
            else 100 * m["ap"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="held-out waymo-like set (simulated if absent)")
    ap.add_argument("--runs", type=Path, nargs="+", required=True, help="finished fast3d run folders")
    ap.add_argument("--models", nargs="*", default=[], metavar="NAME=DIR",
                    help="more trained model folders, scored as rows <head>/NAME of every run")
    ap.add_argument("--sequences", type=int, default=12)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--seed", type=int, default=704)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    extra = dict(extra_model(spec) for spec in args.models)
    if not (args.data / "dataset.json").is_file():
        from fast3d.simulator import simulate_dataset
        simulate_dataset("waymo-like", args.data, sequences=args.sequences, frames=args.frames,
                         seed=args.seed)
    frames, gt = load_gt(args.data)
    counts = count_gt(gt)
    print(f"held-out set {args.data}: {sum(len(v) for v in frames.values())} frames; front-view "
          f"ground truth with points within 75 m: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    report: dict = {"data": str(args.data), "gt_counts": counts, "runs": {}}
    cache: dict[str, dict] = {}  # an imported model appears in every run that imports it
    names = [cell_name(*c) for c in CELLS]
    for run in args.runs:
        rows = {}
        own = run_models(run)
        if clash := sorted(set(own) & set(extra)):
            raise SystemExit(f"--models {clash}: the run {run} has rows of that name")
        for name, model in {**own, **extra}.items():
            key = hashlib.sha1((model / "checkpoint.pt").read_bytes()).hexdigest()
            if key not in cache:
                cache[key] = score(model, frames, gt, counts)
            rows[name] = cache[key]
        gaps_of: dict[str, dict] = {}
        report["runs"][str(run)] = {"models": rows, "closed_gap": gaps_of}
        print(f"\n### {run}\n")
        print("| model | " + " | ".join(names) + " |")
        print("|---|" + "---|" * len(names))
        for name, r in rows.items():
            print(f"| {name} | " + " | ".join("-" if r[n] is None else f"{r[n]:.1f}" for n in names) + " |")
        for head in sorted({n.split("/")[0] for n in rows}):
            so, fs = rows.get(f"{head}/SO"), rows.get(f"{head}/FS")
            if so is None or fs is None:
                continue
            print(f"\nclosed gap ({head}; '-' where FS is not 5 points above SO):\n")
            print("| method | " + " | ".join(names) + " |")
            print("|---|" + "---|" * len(names))
            for name, r in rows.items():
                if name in (f"{head}/SO", f"{head}/FS") or not name.startswith(head + "/"):
                    continue
                gaps = {n: closed_gap(r[n], so[n], fs[n])
                        if None not in (r[n], so[n], fs[n]) and fs[n] - so[n] >= 5.0 else None
                        for n in names}
                gaps_of[name] = gaps
                print(f"| {name} | " + " | ".join("-" if g is None else f"{100 * g:.1f} %"
                                                  for g in gaps.values()) + " |")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
