"""Pseudo-label quality per size-correction setting (Sec. 3.3, ``RefinementConfig.size_top_k``).

Reads a finished ``fast3d run`` folder (its target training frames, the source model's TTA
detections and the ICP flow), recomputes FAST3D's pseudo-labels with each ``--top-k`` and prints
the vehicle boxes' signed size errors (median, against the nearest ground-truth centre within
1 m) and the precision / recall per class at the strict and loose IoU sets (pseudo-labelling view
+-60 deg). No training; the target labels are read for the scores only. (Run folders made before
2026-12-12 17:50 UTC keep their flow in an older per-sequence file the current code no longer
reads; the figures in benchmarks/results/run.md were taken on such a folder with the same
computation.)

Usage::

    .venv/bin/python benchmarks/bench_size_correction.py --run runs/x --top-k 3 6 1000 \
        [--detections so/detect_tta_xy]
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from fast3d.data import open_dataset
from fast3d.evaluation import pseudo_label_quality
from fast3d.pseudo_labeling.pipeline import PseudoLabelConfig
from fast3d.refinement import RefinementConfig
from fast3d.self_training import steps as S
from fast3d.self_training.config import FAST3D


def size_errors(labels, gt) -> np.ndarray:
    """``(N, 4)`` signed ``dz, dl, dw, dh`` of vehicle labels against the nearest GT centre < 1 m."""
    out = []
    for g, p in zip(gt, labels):
        gv, pv = g.boxes[g.classes == "Vehicle"], p.boxes[p.classes == "Vehicle"]
        if len(gv) == 0 or len(pv) == 0:
            continue
        d = np.linalg.norm(pv[:, None, :2] - gv[None, :, :2], axis=-1)
        j = d.argmin(1)
        ok = d[np.arange(len(pv)), j] < 1.0
        out.append(pv[ok, 2:6] - gv[j[ok], 2:6])
    return np.concatenate(out) if out else np.zeros((0, 4))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True)
    ap.add_argument("--head", default="center")
    ap.add_argument("--top-k", type=int, nargs="+", default=[3, 6, 1000])
    ap.add_argument("--detections", default="so/detect_tta",
                    help="the run's detection stage under <head>/ (so/detect_tta_xy: a method "
                         "with MethodConfig.tta_vertical off)")
    args = ap.parse_args()
    ds = open_dataset(args.run / "data/target_train/dataset")
    ids = ds.sequence_ids()
    frames = [S.frames_of(ds.sequence(s)) for s in ids]
    dets = S.read_box_folder(args.run / args.head / args.detections / "detections", ids)
    flows = [S.read_split_flows(args.run / "flow/icp/flows", ds.sequence(s), fr)
             for s, fr in zip(ids, frames)]
    gt = [f.boxes for fr in frames for f in fr]
    print("| size_top_k | Vehicle median dl / dw / dh (m) | strict P / R: Vehicle, Pedestrian, Cyclist | "
          "loose P / R: Vehicle, Pedestrian, Cyclist |")
    print("|---|---|---|---|")
    for k in args.top_k:
        cfg = PseudoLabelConfig(refinement=replace(RefinementConfig(), size_top_k=k))
        labels = [b for s in range(len(ids))
                  for b in S.pseudo_labels(frames[s], dets[s], flows[s], FAST3D, cfg)["completed"]]
        e = size_errors(labels, gt)
        q = pseudo_label_quality(labels, gt, fov_deg=60.0)
        pct = lambda v: "-" if v is None else f"{100 * v:.1f}"  # None: no boxes of the class
        pr = {st: ", ".join(f"{pct(q[f'{st}/{c}/all']['precision'])} / {pct(q[f'{st}/{c}/all']['recall'])}"
                            for c in ("Vehicle", "Pedestrian", "Cyclist")) for st in ("strict", "loose")}
        med = np.median(e, axis=0) if len(e) else np.full(4, np.nan)
        print(f"| {k} | {med[1]:+.3f} / {med[2]:+.3f} / {med[3]:+.3f} | {pr['strict']} | {pr['loose']} |")


if __name__ == "__main__":
    main()
