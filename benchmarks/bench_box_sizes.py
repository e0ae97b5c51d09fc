"""Do the detector's box sizes follow the objects, or stay at the class mean? (issues 6 and 9)

For each model, runs the detector (one scale, or the three-scale TTA with ``--tta``) on a
labelled dataset, matches every front-view ground-truth box with points to the nearest detection
of its class (``bench_box_errors.matched_pairs``) and prints per class and range band (0-15,
15-30, 30-75 m), for length, width and height: the spread (std) of the predicted and the true
sizes, their correlation, the mean absolute error and the error of the best constant (the
true median), which is what a detector that always outputs one size per class would reach.
Also the share of matched boxes at the class's strict 3-D IoU and AP_3D strict / loose (with
the model's score calibration unless ``--raw``; ``--iou-ablation`` scores a model with the second
stage's IoU score, ``RefinerConfig.iou_score``, a second time without it).

Usage::

    .venv/bin/python benchmarks/bench_box_sizes.py --data /tmp/s9/bench/kitti-like-val \
        --models /tmp/s11/so960 RUN2 --threads 2
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from bench_box_errors import matched_pairs
from bench_detection import ap_table, load_gt, run_detector, vehicle_recall
from fast3d.detection import TTAConfig, load_detector
from fast3d.evaluation import evaluate_sequences
from fast3d.evaluation.waymo import STRICT_IOU as STRICT
from fast3d.geometry import iou_pairs

BANDS = ((0.0, 15.0), (15.0, 30.0), (30.0, 75.0))
MATCH_M = {"Pedestrian": 1.0}


def size_rows(G: np.ndarray, P: np.ndarray) -> list[tuple]:
    """``(band, n, dim, pred std, true std, corr, bias, MAE, constant MAE)`` rows (bias: mean
    predicted minus true)."""
    rng = np.linalg.norm(G[:, :2], axis=1)
    rows = []
    for lo, hi in (*BANDS, (0.0, 75.0)):
        s = (rng >= lo) & (rng < hi)
        if s.sum() < 3:
            continue
        for k, dim in zip((3, 4, 5), "lwh"):
            g, p = G[s, k], P[s, k]
            corr = float(np.corrcoef(g, p)[0, 1]) if g.std() > 0 and p.std() > 0 else float("nan")
            rows.append((f"{lo:.0f}-{hi:.0f}", int(s.sum()), dim, p.std(), g.std(), corr,
                         (p - g).mean(), np.abs(p - g).mean(), np.abs(g - np.median(g)).mean()))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="labelled dataset")
    ap.add_argument("--models", type=Path, nargs="+", required=True)
    ap.add_argument("--classes", nargs="+", default=["Vehicle", "Pedestrian", "Cyclist"])
    ap.add_argument("--tta", action="store_true", help="three-scale TTA, score >= 0.8 (Sec. 3.1)")
    ap.add_argument("--raw", action="store_true",
                    help="the raw scores, not the model's calibration (calibration.json)")
    ap.add_argument("--iou-ablation", action="store_true",
                    help="also score each model with a second-stage IoU score without it")
    ap.add_argument("--first-stage", action="store_true",
                    help="also score each two-stage model with its second stage removed")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    frames, gt = load_gt(args.data)
    runs = []
    for m in args.models:
        det = load_detector(m, device=args.device, calibrated=not args.raw)
        runs.append((str(m), det))
        ref = det.model.refiner
        if args.iou_ablation and ref is not None and ref.iou_mlp is not None:
            plain = load_detector(m, device=args.device, calibrated=not args.raw)
            plain.model.refiner.iou_mlp = None  # the same boxes, the first stage's scores
            runs.append((f"{m} without its IoU score", plain))
        if args.first_stage and ref is not None:
            first = load_detector(m, device=args.device, calibrated=not args.raw)
            first.model.refiner = None  # the first stage's boxes and scores
            runs.append((f"{m}, first stage alone", first))
    for m, det in runs:
        pred, s_per_frame = run_detector(det, frames, TTAConfig() if args.tta else None)
        res = evaluate_sequences(gt, pred)
        strict, loose = ap_table(res), ap_table(res, "3d", "loose")
        cal = "raw scores" if args.raw or det.calibration is None else "calibrated scores"
        print(f"\n### {m}{' (TTA)' if args.tta else ''}, {cal}\n\n{s_per_frame:.3f} s/frame; AP_3D strict / "
              "loose: " + ", ".join(f"{c} {strict[c + '/all']:.1f} / {loose[c + '/all']:.1f}"
                                    for c in args.classes if c + "/all" in strict)
              + f"; Vehicle recall at IoU_3D 0.7, score >= 0.8: {100 * vehicle_recall(gt, pred):.1f} %")
        print("\n| class | range (m) | n | dim | predicted std | true std | corr | bias | MAE | "
              "best-constant MAE |\n|---|---|---|---|---|---|---|---|---|---|")
        shares = []
        for cls in args.classes:
            G, P = matched_pairs(gt, pred, cls, MATCH_M.get(cls, 2.0))
            if len(G) < 3:
                continue
            for band, n, dim, ps, gs, corr, bias, mae, cmae in size_rows(G, P):
                print(f"| {cls} | {band} | {n} | {dim} | {ps:.3f} | {gs:.3f} | {corr:.2f} | "
                      f"{bias:+.3f} | {mae:.3f} | {cmae:.3f} |")
            thr = STRICT.get(cls, 0.5)
            shares.append(f"{cls} {100 * np.mean(iou_pairs(G, P) >= thr):.1f} (IoU {thr})")
        print("\nmatched boxes at the strict 3-D IoU (%): " + ", ".join(shares))


if __name__ == "__main__":
    main()
