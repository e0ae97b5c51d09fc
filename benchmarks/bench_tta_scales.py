"""What each scale of the three-scale TTA contributes to the pseudo-labels (Sec. 3.1; issues 6, 9).

Runs a detector on a labelled (target) dataset at each TTA scale separately, maps the boxes back
by ``1 / s`` as :func:`fast3d.detection.tta.detect_tta` does, and merges them with the same
:func:`~fast3d.detection.tta.merge_detections` (per-class NMS, confidence >= 0.8). Per class and
scale it prints, for the front-view (+-45 deg) ground-truth boxes with at least ``--min-points``
points, the nearest detection of the class (BEV centre within 1 m for vehicles and cyclists,
0.4 m for pedestrians): how many are found, how many of those at confidence >= 0.8, the
median confidence and the median predicted length / width / height next to the matched ground
truth's; and, for the merged boxes, which scale each kept box came from. It shows whether the
scale that undoes the source size bias is the one the NMS keeps, and whether the bias is the
same in all three dimensions (a uniform scaling can only undo a uniform bias).

Target labels are used here to *measure*; the pipeline never reads them.

Usage::

    .venv/bin/python benchmarks/bench_tta_scales.py --model /tmp/s11/so960 \\
        --data /tmp/s14/t14/data/target_train/dataset --sequences 3 --stride 2 --threads 2
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from fast3d.data import open_dataset
from fast3d.detection import load_detector
from fast3d.detection.tta import TTAConfig, detect_scaled, merge_detections
from fast3d.detection.voxelize import in_fov
from fast3d.records import Boxes

#: BEV centre distance (m) within which a detection is the ground-truth box's
MATCH_M = {"Vehicle": 1.0, "Pedestrian": 0.4, "Cyclist": 1.0}


def nearest(gt: np.ndarray, det: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """``(gt_index, det_index)`` of the ground-truth boxes whose nearest detection (BEV centre)
    lies within ``tol`` metres."""
    if not len(gt) or not len(det):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    d = np.linalg.norm(gt[:, None, :2] - det[None, :, :2], axis=-1)
    j = d.argmin(1)
    ok = np.flatnonzero(d[np.arange(len(gt)), j] < tol)
    return ok, j[ok]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, required=True, help="a trained built-in detector's run folder")
    ap.add_argument("--data", type=Path, required=True, help="a labelled dataset (target domain)")
    ap.add_argument("--sequences", type=int, default=3, help="first N sequences of --data")
    ap.add_argument("--stride", type=int, default=2, help="every N-th frame")
    ap.add_argument("--min-points", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--horizontal", action="store_true",
                    help="scale x and y only (TTAConfig.vertical off), not the paper's uniform scaling")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = TTAConfig(vertical=not args.horizontal)
    det = load_detector(args.model, "cpu")
    ds = open_dataset(args.data)
    rows: dict[tuple[str, str], list] = {}
    kept_from: dict[str, list] = {}
    n_frames = 0
    for sid in ds.sequence_ids()[:args.sequences]:
        seq = ds.sequence(sid)
        frames = [seq.frame(i) for i in range(0, len(seq), args.stride)]
        n_frames += len(frames)
        per_scale = []
        for s in cfg.scales:
            per_scale.append(detect_scaled(det, frames, s, cfg.vertical))
        for i, f in enumerate(frames):
            g = f.boxes
            tagged = [p[i].with_(track_ids=np.full(len(p[i]), k))  # the scale index as a tag
                      for k, p in enumerate(per_scale)]
            sets: dict[str, Boxes] = {f"x{s:g}": p[i] for s, p in zip(cfg.scales, per_scale)}
            sets["merged"] = merge_detections(tagged, cfg)
            for cls, tol in MATCH_M.items():
                sel = (g.classes == cls) & (g.num_points >= args.min_points) \
                    & in_fov(g.boxes[:, :2], 45.0)
                gb = g.boxes[sel]
                for name, b in sets.items():
                    m = b.classes == cls
                    gi, di = nearest(gb, b.boxes[m], tol)
                    for a, c in zip(gi, di):
                        rows.setdefault((cls, name), []).append(
                            (b.scores[m][c], *b.boxes[m][c, 3:6], *gb[a, 3:6]))
                    if name == "merged":
                        kept_from.setdefault(cls, []).extend(b.track_ids[m][di].tolist())
    print(f"{args.model} on {args.data}: {n_frames} frames; front-view ground truth with >= "
          f"{args.min_points} points; nearest detection of the class\n")
    print("| class | scale | matched | >= 0.8 | median score | predicted l / w / h (m) | "
          "ground truth l / w / h (m) |")
    print("|---|---|---|---|---|---|---|")
    for (cls, name), v in sorted(rows.items()):
        v = np.asarray(v, float)
        med = np.median(v, axis=0)
        print(f"| {cls} | {name} | {len(v)} | {int((v[:, 0] >= cfg.score_threshold).sum())} | "
              f"{med[0]:.2f} | {med[1]:.2f} / {med[2]:.2f} / {med[3]:.2f} | "
              f"{med[4]:.2f} / {med[5]:.2f} / {med[6]:.2f} |")
    print("\nmerged boxes on those objects, by the scale they came from (%):\n")
    print("| class | " + " | ".join(f"x{s:g}" for s in cfg.scales) + " |")
    print("|---|" + "---|" * len(cfg.scales))
    for cls, src in sorted(kept_from.items()):
        src = np.asarray(src)
        print(f"| {cls} | " + " | ".join(f"{100 * np.mean(src == k):.0f}" for k in range(len(cfg.scales)))
              + " |")


if __name__ == "__main__":
    main()
