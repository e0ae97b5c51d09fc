"""Benchmark of the label-free re-calibration of re-trained models (issue 9, ``recalibrate``).

Reads a finished ``fast3d run`` folder (no training): the cycle-2 detections of a method's
cycle-1 model on the target training frames, and the cycle-1 pseudo-labels that model was
trained on. It undoes the calibration those detections were written with (inherited from the
source model, or refitted), then compares three maps at Sec. 3.1's 0.8 threshold:

- ``inherited``: the source model's Platt scaling (fitted on labelled source frames);
- ``refit on pseudo-labels``: :func:`fast3d.self_training.steps.refit_calibration`, the fit
  ``self_calibrate`` applies in the run (label-free);
- ``oracle``: the same fit against the target ground truth (not available to FAST3D; a bound).

For each it prints the boxes kept and their precision / recall against the target training
ground truth (Vehicle / Pedestrian, loose and strict 3-D IoU, pseudo-labelling view +-60 deg).

Usage::

    .venv/bin/python benchmarks/bench_recalibration.py --run runs/x --method fast3d
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from fast3d.data import open_dataset
from fast3d.detection.calibration import (CalibrationConfig, ScoreCalibration, fit_calibration,
                                          load_calibration)
from fast3d.detection.checkpoint import read_run_config
from fast3d.evaluation import pseudo_label_quality
from fast3d.self_training.artifacts import read_box_folder
from fast3d.self_training.steps import refit_calibration


def uncalibrate(boxes, cal: ScoreCalibration):
    """``boxes`` with the Platt map ``cal`` inverted (raw detector scores)."""
    if len(boxes) == 0:
        return boxes
    s = np.clip(boxes.scores.astype(np.float64), 1e-9, 1 - 1e-9)
    out = s.copy()
    for name, (a, b) in cal.params.items():
        m = boxes.classes == name
        out[m] = 1.0 / (1.0 + np.exp(-((np.log(s[m] / (1 - s[m])) - b) / a)))
    return boxes.with_(scores=out.astype(np.float32))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a finished fast3d run folder")
    ap.add_argument("--method", default="fast3d", help="method folder (slug), e.g. fast3d, naive_st")
    ap.add_argument("--head", default="center")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    base = args.run / args.head / args.method
    ds = open_dataset(args.run / "data/target_train/dataset")
    ids = ds.sequence_ids()
    gt = [ds.sequence(s).frame(i).boxes for s in ids for i in range(len(ds.sequence(s)))]
    det_stage = json.loads((base / "cycle2/detect/done.json").read_text())["result"]
    raw_dir = base / "cycle2/detect/raw"
    if raw_dir.is_dir():  # written by a run with recalibrate=True
        raw = [b for seq in read_box_folder(raw_dir, ids) for b in seq]
    else:  # detections carry the inherited calibration: undo it
        written_with = load_calibration(base / "cycle1/train/model")
        dets = [b for seq in read_box_folder(base / "cycle2/detect/detections", ids) for b in seq]
        raw = [uncalibrate(b, written_with) for b in dets]
    inherited = load_calibration(args.run / args.head / "so/train/model")
    labels_res = json.loads((base / "cycle1/labels/done.json").read_text())["result"]
    labels = [b for seq in read_box_folder(base / "cycle1/labels" / labels_res["final_stage"], ids)
              for b in seq]
    fov = read_run_config(base / "cycle1/train/model").detector.grid.detect_fov_deg
    refit, _ = refit_calibration(raw, labels, inherited, fov)
    oracle = fit_calibration(raw, gt, CalibrationConfig(fov_deg=fov))
    rows = {}
    print(f"run {args.run}, method {args.method}; cycle-2 detection stage: {det_stage.get('boxes')} boxes")
    print("| calibration | kept >= 0.8 | Vehicle P / R loose | Vehicle P / R strict | "
          "Pedestrian P / R loose | Pedestrian P / R strict |")
    print("|---|---|---|---|---|---|")
    for name, cal in (("inherited (source)", inherited), ("refit on pseudo-labels", refit),
                      ("oracle (target GT)", oracle)):
        kept = [b.select(b.scores >= 0.8) for b in (cal.apply_boxes(x) for x in raw)]
        q = pseudo_label_quality(kept, gt, fov_deg=60.0)
        pr = {k: (100 * q[k]["precision"], 100 * q[k]["recall"]) for k in
              ("loose/Vehicle/all", "strict/Vehicle/all", "loose/Pedestrian/all", "strict/Pedestrian/all")}
        rows[name] = {"kept": int(sum(len(b) for b in kept)), **{k: list(v) for k, v in pr.items()},
                      "params": {k: list(v) for k, v in cal.params.items()}}
        print(f"| {name} | {rows[name]['kept']} | " + " | ".join(f"{p:.1f} / {r:.1f}" for p, r in pr.values()) + " |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
