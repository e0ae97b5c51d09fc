"""Where a detector loses its strict IoU: matched-box errors and oracle substitutions (issue 6).

For each model, runs the detector (one scale) on a labelled dataset, matches every front-view
(+-45 deg) ground-truth box that has points to the nearest detection of its class (BEV centre
distance < ``--match-m``), and prints per class:

- the median and mean absolute error of each box component: centre along / across the true
  heading, z, length, width, height, and the axis error of the yaw (mod pi);
- the share of matched boxes reaching the class's strict 3-D IoU (0.7 vehicles, 0.5 others) and
  what it would be if one component were exact ("oracle xy": the detection's centre replaced by
  the true one, and so on). The component whose oracle gains the most is the one to fix;
- AP_3D strict / loose over the whole set (Waymo protocol, as ``bench_detection.py``).

Usage::

    .venv/bin/python benchmarks/bench_box_errors.py --data /tmp/bench/kitti-like-val \
        --models runs/a runs/b --threads 1
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from bench_detection import ap_table, load_gt, run_detector
from fast3d.detection import load_detector
from fast3d.detection.voxelize import in_fov
from fast3d.evaluation import evaluate_sequences
from fast3d.evaluation.waymo import STRICT_IOU as STRICT
from fast3d.geometry import iou_pairs

#: oracle name -> box columns copied from the ground truth
ORACLES = {"xy": [0, 1], "z": [2], "l": [3], "w": [4], "h": [5], "lwh": [3, 4, 5], "z+h": [2, 5],
           "yaw": [6]}


def matched_pairs(gt: dict, pred: dict, cls: str, match_m: float, fov_deg: float = 45.0):
    """``(G (M, 7), P (M, 7))``: front-view ground truth of ``cls`` with points and the nearest
    detection of ``cls`` within ``match_m`` (BEV centre distance)."""
    gs, ps = [], []
    for sid in gt:
        for g, p in zip(gt[sid], pred[sid]):
            gb = g.boxes[(g.classes == cls) & (g.num_points != 0) & in_fov(g.boxes[:, :2], fov_deg)]
            pb = p.boxes[p.classes == cls]
            if not len(gb) or not len(pb):
                continue
            d = np.linalg.norm(gb[:, None, :2] - pb[None, :, :2], axis=-1)
            j = d.argmin(1)
            ok = d[np.arange(len(gb)), j] < match_m
            gs.append(gb[ok])
            ps.append(pb[j[ok]])
    if not gs:
        return np.zeros((0, 7)), np.zeros((0, 7))
    return np.concatenate(gs), np.concatenate(ps)


def component_errors(G: np.ndarray, P: np.ndarray) -> dict[str, np.ndarray]:
    """Signed errors per matched pair: centre along / across the true heading, z, l, w, h (m),
    yaw axis (deg, mod 180)."""
    c, s = np.cos(G[:, 6]), np.sin(G[:, 6])
    d = P[:, :2] - G[:, :2]
    axis = np.angle(np.exp(2j * (P[:, 6] - G[:, 6]))) / 2
    return {"along": d[:, 0] * c + d[:, 1] * s, "across": -d[:, 0] * s + d[:, 1] * c,
            "z": P[:, 2] - G[:, 2], "l": P[:, 3] - G[:, 3], "w": P[:, 4] - G[:, 4],
            "h": P[:, 5] - G[:, 5], "yaw (deg)": np.degrees(axis)}


def oracle_shares(G: np.ndarray, P: np.ndarray, thr: float) -> dict[str, float]:
    """Share (%) of pairs with 3-D IoU >= ``thr`` as detected and with each oracle component."""
    out = {"as detected": 100 * float(np.mean(iou_pairs(G, P) >= thr))}
    for name, cols in ORACLES.items():
        Q = P.copy()
        Q[:, cols] = G[:, cols]
        out[name] = 100 * float(np.mean(iou_pairs(G, Q) >= thr))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="labelled dataset (e.g. kitti-like val)")
    ap.add_argument("--models", type=Path, nargs="+", required=True)
    ap.add_argument("--classes", nargs="+", default=list(STRICT))
    ap.add_argument("--match-m", type=float, default=1.5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    frames, gt = load_gt(args.data)
    for m in args.models:
        pred, _ = run_detector(load_detector(m, device=args.device), frames, None)
        res = evaluate_sequences(gt, pred)
        strict, loose = ap_table(res), ap_table(res, "3d", "loose")
        print(f"\n### {m}\n\nAP_3D strict / loose: "
              + ", ".join(f"{c} {strict[c + '/all']:.1f} / {loose[c + '/all']:.1f}" for c in args.classes
                         if c + "/all" in strict))
        for cls in args.classes:
            G, P = matched_pairs(gt, pred, cls, args.match_m)
            if not len(G):
                print(f"\n{cls}: no matched box")
                continue
            err = component_errors(G, P)
            print(f"\n{cls}: {len(G)} matched boxes\n\n| error | "
                  + " | ".join(err) + " |\n|---|" + "---|" * len(err))
            print("| median | " + " | ".join(f"{np.median(v):+.3f}" for v in err.values()) + " |")
            print("| mean abs | " + " | ".join(f"{np.mean(np.abs(v)):.3f}" for v in err.values()) + " |")
            sh = oracle_shares(G, P, STRICT.get(cls, 0.5))
            print(f"\nshare with 3-D IoU >= {STRICT.get(cls, 0.5)} (%): "
                  + ", ".join(f"{k} {v:.1f}" for k, v in sh.items()))


if __name__ == "__main__":
    main()
