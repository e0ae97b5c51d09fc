"""Refinement settings (Sec. 3.3 and the ones not in the paper) on a run's own inputs (issue 9).

Re-labels the target training split of a finished ``fast3d run`` folder from one method folder's
cycle-1 raw (TTA) detections and the run's ICP flow, through that method's label source
(``--labels fast3d`` or ``kalman``), once per ``--variants`` entry: a comma-separated list of
:class:`fast3d.refinement.RefinementConfig` fields over the defaults (``key=value``; a
``*_classes`` field takes ``+``-joined class names, empty for none; ``""`` is the defaults). No
detector runs. Prints per variant:

- final pseudo-label precision / recall per class (strict IoU: 0.7 vehicles, 0.5 others;
  +-60 deg, < 75 m; :func:`fast3d.evaluation.pseudo_label_quality`);
- for pedestrians matched to a ground-truth box with points (nearest within 1 m, +-60 deg;
  ``bench_box_errors.matched_pairs``): the median error of the
  box axis (deg, modulo 180) and the share at IoU 0.5 as labelled and with the true heading;
- the vehicle labels on no object (no one-to-one BEV IoU > 0.25 with a ground-truth vehicle,
  ``bench_retrain.py``'s match) and how many of those overlap a matched label (BEV IoU > 0.1):
  a second, smaller track on an object that has its own;
- the seconds of tracking + refinement over the split.

With ``--write NAME ...`` (one name per variant) each variant's final labels are also written
as the cycle-1 labels of a method folder ``<run>/<head>/NAME`` (``completed`` stage and its
``done.json``), which ``bench_retrain.py --labels NAME`` re-trains on.

Target labels are used here to *measure*; the pipeline never reads them.

Usage::

    .venv/bin/python benchmarks/bench_refine_variants.py --run /tmp/s23/anc --head anchor \\
        --method fast3d_tightest_tta_merge --variants "square_classes=" "" \\
        "duplicate_inside=0.5" "duplicate_inside=0.3"
    .venv/bin/python benchmarks/bench_refine_variants.py --run /tmp/s24/ctr --head center \
        --method fast3d_tightest_merge__square_pedestrians \
        --variants "footprint_all_classes=Pedestrian" --write x_fp_all
"""

from __future__ import annotations

import argparse
import time
import typing
from dataclasses import fields, replace

import numpy as np

from bench_box_errors import matched_pairs
from bench_retrain import gt_labels, match_labels
from bench_smoothing import add_run_arguments, read_run_inputs
from fast3d.artifacts import atomic_write_json
from fast3d.data.boxes_io import write_sequence_boxes
from fast3d.evaluation import pseudo_label_quality
from fast3d.evaluation.waymo import STRICT_IOU
from fast3d.geometry import iou_bev, iou_pairs
from fast3d.pseudo_labeling.pipeline import PseudoLabelConfig
from fast3d.refinement import RefinementConfig
from fast3d.self_training.config import MethodConfig
from fast3d.self_training.steps import pseudo_labels


def parse_variant(text: str) -> dict:
    """``"a=1,b_classes=Pedestrian+Cyclist"`` -> RefinementConfig changes, typed by the field."""
    hints = typing.get_type_hints(RefinementConfig)
    names = {f.name for f in fields(RefinementConfig)}
    out = {}
    for item in filter(None, text.split(",")):
        key, eq, val = item.partition("=")
        if not eq:
            raise SystemExit(f"--variants {text!r}: {item!r} is not key=value")
        if key not in names:
            raise SystemExit(f"--variants {text!r}: {key!r} is not a RefinementConfig field")
        tp = str(hints[key])
        if key.endswith("_classes"):
            out[key] = tuple(filter(None, val.split("+")))
        elif val in ("None", "none", "null"):
            out[key] = None
        elif "float" in tp or "int" in tp:
            try:
                out[key] = float(val) if "float" in tp else int(val)
            except ValueError:
                raise SystemExit(f"--variants {text!r}: {key} needs a number, got {val!r}") from None
        elif "bool" in tp:
            out[key] = val.lower() in ("1", "true", "yes")
        else:
            out[key] = val
    return out


def pedestrian_cells(gt_frames, labels) -> list[str]:
    """Median box-axis error (deg) and share at IoU 0.5 as labelled / with the true heading."""
    G, P = matched_pairs({0: gt_frames}, {0: labels}, "Pedestrian", 1.0, 60.0)
    if not len(G):
        return ["-"] * 3
    axis = np.abs(np.angle(np.exp(2j * (P[:, 6] - G[:, 6])))) / 2
    Q = P.copy()
    Q[:, 6] = G[:, 6]
    return [f"{np.degrees(np.median(axis)):.0f}", f"{100 * np.mean(iou_pairs(G, P) >= 0.5):.1f}",
            f"{100 * np.mean(iou_pairs(G, Q) >= 0.5):.1f}"]


def unmatched_vehicles(gt_frames, labels) -> tuple[int, int]:
    """Vehicle labels on no object, and those of them overlapping a matched label."""
    alone = dup = 0
    for g, lab in zip(gt_frames, labels):
        li, _ = match_labels(lab, g)
        un = np.setdiff1d(np.flatnonzero(lab.classes == "Vehicle"), li)
        if not len(un):
            continue
        alone += len(un)
        if len(li):
            dup += int((iou_bev(lab.boxes[un], lab.boxes[li]) > 0.1).any(axis=1).sum())
    return alone, dup


def write_method(run, head: str, name: str, per_sequence, text: str, source: str) -> Path:
    """``per_sequence`` (``(sequence id, per-frame Boxes)``) as the cycle-1 ``completed`` labels of
    the method folder ``run/head/name``."""
    out = run / head / name / "cycle1" / "labels"
    for sid, boxes in per_sequence:
        write_sequence_boxes(out / "completed" / f"{sid}.npz", sid, boxes)
    atomic_write_json(out / "done.json", {"result": {"final_stage": "completed"},
                                          "variant": text, "from": source})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(ap)
    ap.add_argument("--variants", nargs="+", default=["square_classes=", ""])
    ap.add_argument("--write", nargs="+", metavar="NAME",
                    help="write each variant's labels as the method folder NAME (one per variant)")
    args = ap.parse_args()
    variants = [(v, parse_variant(v)) for v in args.variants]
    if args.write and len(args.write) != len(variants):
        raise SystemExit(f"--write needs one name per variant ({len(variants)}), got {len(args.write)}")
    seqs = [(frames, raw, flows, gt_labels(frames))
            for frames, raw, flows in read_run_inputs(args.run, args.head, args.method)]
    gts = [f.boxes for frames, *_ in seqs for f in frames]
    view = [g for *_, gt in seqs for g in gt]
    print(f"{args.run}, {args.head}/{args.method}, labels {args.labels}: {len(seqs)} sequences, "
          f"{len(gts)} frames; strict IoU, +-60 deg, < 75 m\n")
    print("| variant | " + " | ".join(f"{c} P / R" for c in STRICT_IOU)
          + " | Pedestrian axis err (deg) | Pedestrian IoU>=0.5 / with true heading"
          " | Vehicle labels on no object / on a labelled object | track+refine (s) |")
    print("|---|" + "---|" * len(STRICT_IOU) + "---|---|---|---|")
    base = PseudoLabelConfig()
    written = []
    for k, (text, changes) in enumerate(variants):
        pl = replace(base, refinement=replace(base.refinement, **changes))
        method = MethodConfig("bench", labels=args.labels)
        final, per_seq, t0 = [], [], time.perf_counter()
        for frames, raw, flows, _ in seqs:
            per_seq.append((frames[0].sequence_id, pseudo_labels(frames, raw, flows, method, pl)["completed"]))
            final += per_seq[-1][1]
        sec = time.perf_counter() - t0
        if args.write:
            written.append(write_method(args.run, args.head, args.write[k], per_seq, text, args.method))
        q = pseudo_label_quality(final, gts, {"strict": STRICT_IOU}, ranges=None, fov_deg=60.0,
                                 max_range=75.0)
        pr = [f"{100 * q[f'strict/{c}/all']['precision']:.1f} / "
              f"{100 * q[f'strict/{c}/all']['recall']:.1f}" for c in STRICT_IOU]
        ped = pedestrian_cells(gts, final)
        alone, dup = unmatched_vehicles(view, final)
        print(f"| {text or 'defaults'} | " + " | ".join(pr) + f" | {ped[0]} | {ped[1]} / {ped[2]}"
              f" | {alone} / {dup} | {sec:.1f} |", flush=True)
    for out in written:
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
