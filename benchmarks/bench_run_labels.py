"""Per-class pseudo-label quality and box errors of the methods of a ``fast3d run`` folder.

The run's report pools the classes (precision / recall per stage). This compares the methods'
label sets class by class, on the run's own target training split (the frames they label):
precision, recall and the mean box errors of the true positives, from
:func:`fast3d.evaluation.pseudo_label_quality` (Waymo protocol, +-60 deg, < 75 m, strict IoU:
0.7 vehicles, 0.5 pedestrians and cyclists). For example, "are FAST3D's pedestrian labels worse
than the Kalman tracker's?" (issue 9)::

    .venv/bin/python benchmarks/bench_run_labels.py --run /tmp/s10/t10 --cycle 1 \
        --methods fast3d kalman_tracker --stages thresholded completed
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fast3d.data import open_dataset
from fast3d.data.boxes_io import read_sequence_boxes
from fast3d.evaluation import pseudo_label_quality
from fast3d.evaluation.waymo import STRICT_IOU

#: box error fields of pseudo_label_quality shown, with their column titles
ERRORS = {"translation_error": "centre err (m)", "size_error": "size err (m)",
          "heading_error": "heading err (rad)", "mean_iou": "mean IoU"}


def method_labels(run: Path, head: str, method: str, cycle: int, stage: str, ids: list[str]):
    """Per-frame labels of every sequence of ``ids``, concatenated in that order."""
    folder = run / head / method / f"cycle{cycle}" / "labels" / stage
    out = []
    for sid in ids:
        _, per_frame = read_sequence_boxes(folder / f"{sid}.npz")
        out.extend(per_frame)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a fast3d run folder")
    ap.add_argument("--head", default="center")
    ap.add_argument("--cycle", type=int, default=1)
    ap.add_argument("--methods", nargs="+", default=["fast3d", "kalman_tracker"],
                    help="method folders under <run>/<head> (e.g. fast3d, kalman_tracker, naive_st)")
    ap.add_argument("--stages", nargs="+", default=["thresholded", "completed"])
    ap.add_argument("--classes", nargs="+", default=list(STRICT_IOU))
    args = ap.parse_args()
    ds = open_dataset(args.run / "data" / "target_train" / "dataset")
    ids = ds.sequence_ids()
    gt = []
    for sid in ids:
        seq = ds.sequence(sid)
        gt.extend(seq.frame(i).boxes for i in range(len(seq)))
    print(f"{args.run}, {args.head}, cycle {args.cycle}: {len(ids)} sequences, {len(gt)} frames; "
          "strict IoU, +-60 deg, < 75 m\n")
    print("| method | stage | class | labels | precision | recall | "
          + " | ".join(ERRORS.values()) + " |")
    print("|---|---|---|---|---|---|" + "---|" * len(ERRORS))
    for method in args.methods:
        for stage in args.stages:
            labels = method_labels(args.run, args.head, method, args.cycle, stage, ids)
            q = pseudo_label_quality(labels, gt, {"strict": STRICT_IOU}, ranges=None,
                                     fov_deg=60.0, max_range=75.0)
            for cls in args.classes:
                r = q.get(f"strict/{cls}/all")
                if r is None:
                    continue
                pct = [f"{100 * v:.1f}" if v is not None else "-"
                       for v in (r["precision"], r["recall"])]
                err = [f"{r[k]:.3f}" if r[k] is not None else "-" for k in ERRORS]
                print(f"| {method} | {stage} | {cls} | {r['num_pred']} | " + " | ".join(pct + err)
                      + " |")


if __name__ == "__main__":
    main()
