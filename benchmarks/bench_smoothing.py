"""Track smoothing (``RefinementConfig.smooth_window``, not in the paper) on a run's own inputs.

Re-labels the target training split of a finished ``fast3d run`` folder from one method folder's
cycle-1 raw (TTA) detections and the run's ICP flow, with the default pseudo-label config and
each ``--windows`` value (seconds; 0 is the paper's refinement), through that method's label
source (``--labels fast3d`` or ``kalman``). No detector runs. Prints per window:

- final pseudo-label precision / recall per class (strict IoU: 0.7 vehicles, 0.5 others;
  +-60 deg, < 75 m; :func:`fast3d.evaluation.pseudo_label_quality`);
- for vehicles matched to a ground-truth box (nearest within 2 m), split by the true speed
  (static: < 0.5 m/s; moving: >= 2 m/s, from the ground truth's own track in the next frame):
  the median centre error along the true heading (negative: behind the object) and the share at
  3-D IoU >= 0.7, at the ``tracked`` stage (the tracker's state) and the final one;
- the seconds of tracking + refinement over the split, and of the smoothing alone.

Usage::

    .venv/bin/python benchmarks/bench_smoothing.py --run /tmp/s23/anc --head anchor \\
        --method fast3d_tightest_tta_merge --windows 0 0.2 0.5 0.8 2
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from fast3d.data import open_dataset
from fast3d.data.boxes_io import read_sequence_boxes
from fast3d.evaluation import pseudo_label_quality
from fast3d.evaluation.waymo import STRICT_IOU
from fast3d.geometry import iou_pairs
from fast3d.pseudo_labeling.pipeline import PseudoLabelConfig
from fast3d.refinement import smooth_centres
from fast3d.self_training.config import MethodConfig
from fast3d.self_training.steps import pseudo_labels, read_split_flows
from fast3d.tracking.motion import frame_times, in_fov


def vehicle_truth(frames) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per frame: the front-view (+-60 deg) ground-truth vehicles with points and their speed
    (m/s, world frame, from the same track in the next frame; the previous one for the last)."""
    out = []
    for i, f in enumerate(frames):
        b = f.boxes
        m = (b.classes == "Vehicle") & (b.num_points != 0) & in_fov(b.boxes, 60.0)
        j = i + 1 if i + 1 < len(frames) else i - 1
        nb = frames[j].boxes
        rel = np.linalg.inv(f.pose) @ frames[j].pose  # frame j's sensor -> frame i's
        dt = abs(frames[j].timestamp - f.timestamp)
        speed = np.full(int(m.sum()), np.nan)
        for k, tid in enumerate(b.track_ids[m]):
            q = np.flatnonzero(nb.track_ids == tid)
            if q.size and dt > 0:
                c = rel[:3, :3] @ nb.boxes[q[0], :3] + rel[:3, 3]
                speed[k] = np.linalg.norm(c[:2] - b.boxes[m][k, :2]) / dt
        out.append((b.boxes[m], speed))
    return out


def matched(truth, labels) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(G, P, speed)``: each ground-truth vehicle and its nearest vehicle label within 2 m."""
    gs, ps, ss = [], [], []
    for (gb, sp), lab in zip(truth, labels):
        pb = lab.boxes[lab.classes == "Vehicle"]
        if not len(gb) or not len(pb):
            continue
        d = np.linalg.norm(gb[:, None, :2] - pb[None, :, :2], axis=-1)
        j = d.argmin(1)
        ok = d[np.arange(len(gb)), j] < 2.0
        gs.append(gb[ok])
        ps.append(pb[j[ok]])
        ss.append(sp[ok])
    if not gs:
        return np.zeros((0, 7)), np.zeros((0, 7)), np.zeros(0)
    return np.concatenate(gs), np.concatenate(ps), np.concatenate(ss)


def error_cells(G: np.ndarray, P: np.ndarray, speed: np.ndarray) -> list[str]:
    """Along-heading error median (m) and share at IoU 0.7 (%), static then moving."""
    along = (P[:, 0] - G[:, 0]) * np.cos(G[:, 6]) + (P[:, 1] - G[:, 1]) * np.sin(G[:, 6])
    good = iou_pairs(G, P) >= 0.7
    cells = []
    for m in (speed < 0.5, speed >= 2.0):
        cells += ([f"{np.median(along[m]):+.3f}", f"{100 * good[m].mean():.1f}"] if m.any()
                  else ["-", "-"])
    return cells


def add_run_arguments(ap: argparse.ArgumentParser) -> None:
    """``--run``, ``--head``, ``--method``, ``--labels``: whose stored inputs are re-labelled."""
    ap.add_argument("--run", type=Path, required=True, help="a finished fast3d run folder")
    ap.add_argument("--head", default="anchor")
    ap.add_argument("--method", default="fast3d_tightest_tta_merge",
                    help="method folder under <run>/<head> whose cycle-1 raw detections are used")
    ap.add_argument("--labels", default="fast3d", choices=("fast3d", "kalman"))


def read_run_inputs(run: Path, head: str, method: str) -> list[tuple[list, list, list]]:
    """Per target training sequence of a run: its frames, the method's cycle-1 raw detections
    and the run's ICP flow."""
    ds = open_dataset(run / "data" / "target_train" / "dataset")
    out = []
    for sid in ds.sequence_ids():
        seq = ds.sequence(sid)
        frames = [seq.frame(i) for i in range(len(seq))]
        path = run / head / method / "cycle1" / "labels" / "raw" / f"{sid}.npz"
        if not path.is_file():
            raise SystemExit(f"{path}: no cycle-1 raw detections of {method!r} in this run")
        raw = read_sequence_boxes(path)[1]
        out.append((frames, raw, read_split_flows(run / "flow" / "icp" / "flows", seq, frames)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(ap)
    ap.add_argument("--windows", nargs="+", type=float, default=[0.0, 0.2, 0.5, 0.8, 2.0])
    args = ap.parse_args()
    seqs = [(frames, raw, flows, vehicle_truth(frames))
            for frames, raw, flows in read_run_inputs(args.run, args.head, args.method)]
    gts = [f.boxes for frames, *_ in seqs for f in frames]
    print(f"{args.run}, {args.head}/{args.method}, labels {args.labels}: {len(seqs)} sequences, "
          f"{len(gts)} frames; strict IoU, +-60 deg, < 75 m\n")
    print("| window (s) | " + " | ".join(f"{c} P / R" for c in STRICT_IOU)
          + " | tracked: static along / IoU>=0.7 | moving along / IoU>=0.7"
          " | final: static along / IoU>=0.7 | moving along / IoU>=0.7 | track+refine (s) |")
    print("|---|" + "---|" * len(STRICT_IOU) + "---|---|---|---|---|")
    for w in args.windows:
        method = MethodConfig("bench", labels=args.labels, smooth_window=w)
        final, tracked, cells, t0 = [], [], [], time.perf_counter()
        for frames, raw, flows, _ in seqs:
            st = pseudo_labels(frames, raw, flows, method)
            final.append(st["completed"])
            tracked.append(st["tracked"])
        sec = time.perf_counter() - t0
        q = pseudo_label_quality([b for f in final for b in f], gts, {"strict": STRICT_IOU},
                                 ranges=None, fov_deg=60.0, max_range=75.0)
        for stage in (tracked, final):
            G, P, S = (np.concatenate(x) for x in zip(*[matched(s[3], lab)
                                                        for s, lab in zip(seqs, stage)]))
            cells += error_cells(G, P, S)
        pr = [f"{100 * q[f'strict/{c}/all']['precision']:.1f} / "
              f"{100 * q[f'strict/{c}/all']['recall']:.1f}" for c in STRICT_IOU]
        print(f"| {w:g} | " + " | ".join(pr) + " | " + " | ".join(
            f"{cells[i]} / {cells[i + 1]}" for i in range(0, 8, 2)) + f" | {sec:.1f} |")
    # the smoothing step alone, on the tracker's output of every sequence
    from fast3d.pseudo_labeling.pipeline import threshold_detections, to_world
    from fast3d.tracking import track_with_class_check
    pl = PseudoLabelConfig()
    tr_cfg, _ = pl.resolved()
    tracks = [(track_with_class_check(frames, to_world(frames, threshold_detections(frames, raw, pl)),
                                      flows, tr_cfg)[0], frame_times(frames, 0.1))
              for frames, raw, flows, _ in seqs]
    t0 = time.perf_counter()
    rows = sum(len(smooth_centres(ts, times, 0.5)) for ts, times in tracks)
    print(f"\nsmoothing alone (0.5 s): {rows} tracked boxes in {time.perf_counter() - t0:.3f} s")


if __name__ == "__main__":
    main()
