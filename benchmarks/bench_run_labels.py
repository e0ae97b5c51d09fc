"""Per-class pseudo-label quality and box errors of the methods of a ``fast3d run`` folder.

The run's report pools the classes (precision / recall per stage). This compares the methods'
label sets class by class, on the run's own target training split (the frames they label):
precision, recall and the mean box errors of the true positives, from
:func:`fast3d.evaluation.pseudo_label_quality` (Waymo protocol, +-60 deg, < 75 m, strict IoU:
0.7 vehicles, 0.5 pedestrians and cyclists). For example, "are FAST3D's pedestrian labels worse
than the Kalman tracker's?" (issue 9)::

    .venv/bin/python benchmarks/bench_run_labels.py --run /tmp/s10/t10 --cycle 1 \
        --methods fast3d kalman_tracker --stages thresholded completed

``--oracle`` adds, per method, stage and class, the matched labels' signed box errors (median;
centre along / across the true heading, and across signed *toward the sensor*, which shows a box
that hugs the face the sensor sees) and the share of matched labels at the strict IoU as labelled
and with one component taken from the ground truth (``bench_box_errors.py``'s oracles): the
component whose oracle gains most is the one the refinement should fix. Stages a method does not
write (naive self-training has only ``raw`` and ``thresholded``) are skipped.

``--breakdown`` adds, per method, stage and class, the labels in the same view and the ground
truth a label could hold (``bench_retrain.gt_labels``: with points, +-60 deg, < 75 m) by the
points in the box and by range. Each bin has its precision and recall at the loose one-to-one
match of ``bench_retrain.match_labels`` (BEV IoU above 0.25: the objects a label is *on*,
whatever its box quality). It also says what the labels on no object with at least
:data:`SOLID_POINTS` points lie on (the nearest ground-truth box of any class, by centre
distance). Together: which objects two methods' label sets differ in.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bench_box_errors import ORACLES, component_errors, matched_pairs, oracle_shares
from fast3d.data import open_dataset
from fast3d.data.boxes_io import read_sequence_boxes
from fast3d.evaluation import pseudo_label_quality
from fast3d.evaluation.waymo import STRICT_IOU

#: box error fields of pseudo_label_quality shown, with their column titles
ERRORS = {"translation_error": "centre err (m)", "size_error": "size err (m)",
          "heading_error": "heading err (rad)", "mean_iou": "mean IoU"}


def method_labels(run: Path, head: str, method: str, cycle: int, stage: str,
                  ids: list[str]) -> dict:
    """Sequence id -> per-frame labels of ``method`` at ``stage`` of ``cycle``."""
    folder = run / head / method / f"cycle{cycle}" / "labels" / stage
    return {sid: read_sequence_boxes(folder / f"{sid}.npz")[1] for sid in ids}


def toward_sensor_across(G: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Centre error across the true heading, positive toward the sensor (at the origin)."""
    c, s = np.cos(G[:, 6]), np.sin(G[:, 6])
    d = P[:, :2] - G[:, :2]
    to_sensor_across = G[:, 0] * s - G[:, 1] * c   # (-G) . (-sin, cos)
    return (-d[:, 0] * s + d[:, 1] * c) * np.sign(to_sensor_across)


def oracle_rows(gt_by_seq: dict, labels_by_seq: dict, cls: str) -> tuple[str, str] | None:
    """(errors row, oracle row) of one label set and class, or ``None`` when nothing matched."""
    G, P = matched_pairs(gt_by_seq, labels_by_seq, cls, 2.0 if cls != "Pedestrian" else 1.0,
                         fov_deg=60.0)
    if not len(G):
        return None
    e = component_errors(G, P)
    err = [f"{np.median(e[k]):+.3f}" for k in ("along", "across")]
    err.append(f"{np.median(toward_sensor_across(G, P)):+.3f}")
    err += [f"{np.median(e[k]):+.3f}" for k in ("z", "l", "w", "h", "yaw (deg)")]
    o = oracle_shares(G, P, STRICT_IOU[cls])
    return f"{len(G)} | " + " | ".join(err), " | ".join(f"{v:.1f}" for v in o.values())


#: bins of the --breakdown: points in the box (count) and range (m)
POINT_BINS = (0, 5, 10, 20, 50, np.inf)
RANGE_BINS = (0, 20, 35, 50, 75)
#: labels on no object with at least this many points are looked up (--breakdown)
SOLID_POINTS = 20


def breakdown(frames_by_seq: dict, gt_by_seq: dict, labels_by_seq: dict, cls: str) -> dict:
    """Labels and ground truth of ``cls`` by points and range, loosely matched (``--breakdown``;
    ``gt_by_seq``: ``bench_retrain.gt_labels`` of the frames)."""
    from bench_retrain import in_view, match_labels
    from fast3d.data.ops import count_points_fast
    lab_pts, lab_rng, lab_tp, gt_pts, gt_rng, gt_found, on = [], [], [], [], [], [], {}
    for sid, frames in frames_by_seq.items():
        for f, g, b in zip(frames, gt_by_seq[sid], labels_by_seq[sid]):
            li, gi = match_labels(b, g)
            sel = np.flatnonzero((b.classes == cls) & in_view(b.boxes))
            pts = count_points_fast(np.ascontiguousarray(f.points[:, :3], np.float32),
                                    b.boxes[sel].astype(np.float32)) if len(sel) else np.zeros(0)
            tp = np.isin(sel, li)
            lab_pts.append(pts)
            lab_rng.append(np.linalg.norm(b.boxes[sel, :2], axis=1))
            lab_tp.append(tp)
            gsel = g.classes == cls
            found = np.zeros(len(g), bool)
            found[gi] = True
            gt_pts.append(g.num_points[gsel])
            gt_rng.append(np.linalg.norm(g.boxes[gsel, :2], axis=1))
            gt_found.append(found[gsel])
            for k in sel[~tp & (pts >= SOLID_POINTS)]:
                d = (np.linalg.norm(f.boxes.boxes[:, :2] - b.boxes[k, :2], axis=1)
                     if len(f.boxes) else np.array([np.inf]))
                j = int(np.argmin(d))
                what = ("nothing within 1.5 m" if d[j] >= 1.5 else
                        f"{f.boxes.classes[j]} {'< 0.5' if d[j] < 0.5 else '0.5-1.5'} m")
                on[what] = on.get(what, 0) + 1
    cat = np.concatenate
    lp, lr, lt, gp, gr, gf = (cat(v) if v else np.zeros(0)
                              for v in (lab_pts, lab_rng, lab_tp, gt_pts, gt_rng, gt_found))
    lt, gf = lt.astype(bool), gf.astype(bool)
    rows = {}
    for name, bins, lv, gv in (("points", POINT_BINS, lp, gp), ("range (m)", RANGE_BINS, lr, gr)):
        n, ntp = np.histogram(lv, bins)[0], np.histogram(lv[lt], bins)[0]
        g, gfound = np.histogram(gv, bins)[0], np.histogram(gv[gf], bins)[0]
        rows[name] = [(f"{bins[i]:g}-{bins[i + 1]:g}", int(n[i]), 100 * ntp[i] / max(n[i], 1),
                       int(g[i]), 100 * gfound[i] / max(g[i], 1)) for i in range(len(n))]
    return {"labels": len(lt), "precision": 100 * lt.mean() if len(lt) else None,
            "recall": 100 * gf.mean() if len(gf) else None, "rows": rows, "on": on}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a fast3d run folder")
    ap.add_argument("--head", default="center")
    ap.add_argument("--cycle", type=int, default=1)
    ap.add_argument("--methods", nargs="+", default=["fast3d", "kalman_tracker"],
                    help="method folders under <run>/<head> (e.g. fast3d, kalman_tracker, naive_st)")
    ap.add_argument("--stages", nargs="+", default=["thresholded", "completed"])
    ap.add_argument("--classes", nargs="+", default=list(STRICT_IOU))
    ap.add_argument("--oracle", action="store_true",
                    help="also the matched labels' signed errors and oracle shares")
    ap.add_argument("--breakdown", action="store_true",
                    help="also the labels and ground truth by points and range, loosely matched, "
                         "and what the solid labels on no object lie on")
    args = ap.parse_args()
    ds = open_dataset(args.run / "data" / "target_train" / "dataset")
    ids = ds.sequence_ids()
    gt_by_seq = {}
    for sid in ids:
        seq = ds.sequence(sid)
        gt_by_seq[sid] = [seq.frame(i).boxes for i in range(len(seq))]
    gt = [b for sid in ids for b in gt_by_seq[sid]]
    print(f"{args.run}, {args.head}, cycle {args.cycle}: {len(ids)} sequences, {len(gt)} frames; "
          "strict IoU, +-60 deg, < 75 m\n")
    print("| method | stage | class | labels | precision | recall | "
          + " | ".join(ERRORS.values()) + " |")
    print("|---|---|---|---|---|---|" + "---|" * len(ERRORS))
    written = [(m, st) for m in args.methods for st in args.stages
               if (args.run / args.head / m / f"cycle{args.cycle}" / "labels" / st).is_dir()]
    sets = {(m, st): method_labels(args.run, args.head, m, args.cycle, st, ids)
            for m, st in written}
    for (method, stage), by_seq in sets.items():
        labels = [b for sid in ids for b in by_seq[sid]]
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
    if args.breakdown:
        print_breakdown(ds, ids, sets, args.classes)
    if not args.oracle:
        return
    print("\nMatched labels (nearest of the class within 2 m, pedestrians 1 m; +-60 deg): signed "
          "median errors (m, yaw deg; 'across to sensor' positive toward the sensor) and the share "
          "(%) at the strict IoU as labelled / with one component from the ground truth\n")
    print("| method | stage | class | matched | along | across | across to sensor | z | l | w | h "
          "| yaw | as labelled | " + " | ".join(ORACLES) + " |")
    print("|---|---|---|---|" + "---|" * (9 + len(ORACLES)))
    for (method, stage), by_seq in sets.items():
        for cls in args.classes:
            rows = oracle_rows(gt_by_seq, by_seq, cls)
            if rows:
                print(f"| {method} | {stage} | {cls} | {rows[0]} | {rows[1]} |")


def print_breakdown(ds, ids: list[str], sets: dict, classes: list[str]) -> None:
    from bench_retrain import gt_labels
    frames_by_seq = {}
    for sid in ids:
        seq = ds.sequence(sid)
        frames_by_seq[sid] = [seq.frame(i) for i in range(len(seq))]
    gt_by_seq = {sid: gt_labels(frames) for sid, frames in frames_by_seq.items()}
    print("\nBy points in the box and by range: labels, their precision (%), the ground truth a "
          "label could hold and its recall (%), one-to-one at BEV IoU > 0.25; +-60 deg, < 75 m\n")
    print("| method | stage | class | by | bin | labels | precision | ground truth | recall |")
    print("|---|---|---|---|---|---|---|---|---|")
    found = {}
    for (method, stage), by_seq in sets.items():
        for cls in classes:
            r = breakdown(frames_by_seq, gt_by_seq, by_seq, cls)
            found[(method, stage, cls)] = r
            for by, rows in r["rows"].items():
                for b, n, p, g, rec in rows:
                    print(f"| {method} | {stage} | {cls} | {by} | {b} | {n} | {p:.1f} | {g} | "
                          f"{rec:.1f} |")
    print(f"\nLabels on no object with >= {SOLID_POINTS} points: the nearest ground-truth box\n")
    for (method, stage, cls), r in found.items():
        p = "-" if r["precision"] is None else f"{r['precision']:.1f}"
        rc = "-" if r["recall"] is None else f"{r['recall']:.1f}"
        print(f"- {method} / {stage} / {cls}: {r['labels']} labels, precision {p} %, recall "
              f"{rc} %; on no object: {r['on'] or 'none'}")


if __name__ == "__main__":
    main()
