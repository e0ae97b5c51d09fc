"""Score a ``fast3d run`` folder's stored test-time passes one by one, and merges of subsets of
the scales (Sec. 3.1; issue 9).

Each pass of the source model is a stage of the run (``<head>/so/passes/<name>``, all scores).
This keeps each pass's boxes at confidence >= 0.8 and scores them against the target training
split's ground truth with :func:`fast3d.evaluation.pseudo_label_quality` (strict IoU: 0.7
vehicles, 0.5 pedestrians and cyclists; +-60 deg, < 75 m, as the pipeline's labels), then the
same for the uniform TTA merged (:func:`fast3d.detection.merge_passes`, per-class NMS) from every
subset of the scales given by ``--subsets``, with each merge of ``--merges``
(:attr:`fast3d.detection.TTAConfig.merge`: ``nms``, the paper's, or ``tightest``, the smallest
box holding the object's points). The full set with ``nms`` reproduces the run's
``so/detect_tta`` stage at the 0.8 threshold. It shows whether the merge keeps the scale that
undoes the source size bias (session 23: score-ranked NMS does not, for the anchor head's
vehicles; session 24: the tightest merge, compared).

Target labels are used here to *measure*; the pipeline never reads them.

Usage::

    .venv/bin/python benchmarks/bench_run_passes.py --run /tmp/s23/anc --head anchor
    # each pass's box errors too (session 26), without the merges:
    .venv/bin/python benchmarks/bench_run_passes.py --run /tmp/s23/anc --head anchor --errors --subsets
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bench_box_errors import component_errors, matched_pairs, oracle_shares
from fast3d.data import open_dataset
from fast3d.data.boxes_io import read_sequence_boxes
from fast3d.detection import TTAConfig, merge_passes, tta_passes
from fast3d.evaluation import pseudo_label_quality
from fast3d.evaluation.waymo import STRICT_IOU
from fast3d.self_training.run import pass_name


def quality(labels, gt, classes) -> str:
    q = pseudo_label_quality(labels, gt, {"strict": STRICT_IOU}, ranges=None, fov_deg=60.0,
                             max_range=75.0)
    cells = []
    for cls in classes:
        r = q.get(f"strict/{cls}/all")
        if r is None:
            cells += ["-"] * 3
            continue
        p = "-" if r["precision"] is None else f"{100 * r['precision']:.1f}"
        cells += [str(r["num_pred"]), p, f"{100 * r['recall']:.1f}"]
    return " | ".join(cells)


def pass_errors(passes: Path, ds, ids: list[str], classes: list[str], threshold: float) -> None:
    """Per stored pass and class: the median signed errors of its boxes at >= ``threshold``
    matched to the ground truth (along / across the true heading, sizes; m) and the share at
    the strict IoU as detected."""
    gt = {s: [f.boxes for f in ds.sequence(s)] for s in ids}
    print("\n| pass | class | matched | along | across | l | w | h | at strict IoU (%) |\n"
          "|---|---|---|---|---|---|---|---|---|")
    for d in sorted(p for p in passes.iterdir() if (p / "done.json").is_file()):
        pred = {s: [b.select(b.scores >= threshold) for b in
                    read_sequence_boxes(d / "detections" / f"{s}.npz")[1]] for s in ids}
        for cls in classes:
            G, P = matched_pairs(gt, pred, cls, 1.0 if cls == "Pedestrian" else 2.0, 60.0)
            if not len(G):
                continue
            e = component_errors(G, P)
            share = oracle_shares(G, P, STRICT_IOU[cls])["as detected"]
            print(f"| {d.name} | {cls} | {len(G)} | " + " | ".join(
                f"{np.median(e[k]):+.3f}" for k in ("along", "across", "l", "w", "h"))
                + f" | {share:.1f} |")
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a fast3d run folder")
    ap.add_argument("--head", default="center")
    ap.add_argument("--classes", nargs="+", default=["Vehicle", "Pedestrian"])
    ap.add_argument("--subsets", nargs="*", default=["0.8,1.0,1.2", "0.8,1.0", "0.8", "1.0"],
                    help="comma-separated scale sets to merge (uniform scaling)")
    ap.add_argument("--merges", nargs="+", default=["nms", "tightest"], choices=("nms", "tightest"))
    ap.add_argument("--threshold", type=float, default=0.8)
    ap.add_argument("--errors", action="store_true",
                    help="also each pass's matched boxes' median signed errors per class "
                         "(bench_box_errors.component_errors; nearest within 2 m, pedestrians 1 m)")
    args = ap.parse_args()
    passes = args.run / args.head / "so" / "passes"
    if not passes.is_dir():
        raise SystemExit(f"{passes}: no stored passes (a run made before session 23?)")
    ds = open_dataset(args.run / "data" / "target_train" / "dataset")
    ids = ds.sequence_ids()
    gt = [ds.sequence(s).frame(i).boxes for s in ids for i in range(len(ds.sequence(s)))]

    def read(name: str) -> list:
        return [read_sequence_boxes(passes / name / "detections" / f"{s}.npz")[1] for s in ids]

    head = " | ".join(f"{c} labels | {c} precision | {c} recall" for c in args.classes)
    print(f"{args.run}, {args.head}: {len(ids)} sequences, {len(gt)} frames; score >= "
          f"{args.threshold}, strict IoU, +-60 deg, < 75 m\n")
    print(f"| boxes | {head} |\n|---|" + "---|" * (3 * len(args.classes)))
    for d in sorted(p for p in passes.iterdir() if (p / "done.json").is_file()):
        boxes = [b.select(b.scores >= args.threshold) for per in read(d.name) for b in per]
        print(f"| pass {d.name} | {quality(boxes, gt, args.classes)} |")
    if args.errors:
        pass_errors(passes, ds, ids, args.classes, args.threshold)
    for sub in args.subsets:
        for merge in args.merges:
            cfg = TTAConfig(scales=tuple(float(x) for x in sub.split(",")),
                            score_threshold=args.threshold, merge=merge)
            stored = [read(pass_name(s, v)) for s, v in tta_passes(cfg)]
            merged = []
            for k, sid in enumerate(ids):  # one sequence's points in memory at a time
                frames = list(ds.sequence(sid)) if merge == "tightest" else None
                merged += merge_passes([p[k] for p in stored], cfg, frames)
            print(f"| merged {sub}, {merge} | {quality(merged, gt, args.classes)} |")


if __name__ == "__main__":
    main()
