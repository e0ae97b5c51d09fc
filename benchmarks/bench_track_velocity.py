"""How well the flow-aware tracker's velocities follow moving vehicles (issue 8 / 9 diagnosis).

Re-tracks the target training split of a finished ``fast3d run`` folder from its FAST3D cycle-1
raw detections and its ICP flow (the run's own inputs; no detector runs), once with the paper's
outlier gate alone and once with :attr:`fast3d.tracking.TrackerConfig.confirm_motion_change`, and
prints for each:

- for every tracked box on a ground-truth vehicle faster than 1 m/s (matched within 1.5 m, BEV
  centre, same frame): the track's speed against the true one, the share of *stuck* boxes (less
  than half the true speed), their median lag along the true heading, and on how many of them
  the flow of the object's own points (non-ground, inside its true box) was right (within 30 %
  of the true speed): there the tracker, not the flow estimator, lost the motion;
- the final (``completed``) pseudo-labels' precision / recall per class at the strict IoU
  (Waymo protocol, +-60 deg, < 75 m), as ``bench_run_labels.py`` scores them.

Usage::

    .venv/bin/python benchmarks/bench_track_velocity.py --run /tmp/s13/t13
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from fast3d.data import open_dataset
from fast3d.data.boxes_io import read_sequence_boxes
from fast3d.evaluation import pseudo_label_quality
from fast3d.evaluation.waymo import STRICT_IOU
from fast3d.geometry.points import points_in_boxes_mask
from fast3d.pseudo_labeling.pipeline import (PseudoLabelConfig, generate_tracks, stages_to_sensor,
                                             to_world)
from fast3d.self_training.steps import read_split_flows

MOVING = 1.0  # m/s: ground truth faster than this is "moving"
MATCH = 1.5  # m: BEV centre distance of a tracked box to its ground truth


def moving_vehicle_rows(frames, flows, tracks) -> np.ndarray:
    """``(N, 4)``: true speed, track speed, lag along the true heading (m), speed of the flow
    of the object's own points (NaN where none), one row per tracked box on a moving vehicle."""
    gtw = to_world(frames, [f.boxes for f in frames])
    track_cls = tracks.classes[np.searchsorted(tracks.ids, tracks.track_id)]
    out = []
    for i in range(len(frames) - 1):
        g, g2, fl = gtw[i], gtw[i + 1], flows[i]
        dt = frames[i + 1].timestamp - frames[i].timestamp
        r = np.flatnonzero((tracks.frame_index == i + 1) & (track_cls == "Vehicle"))
        if not r.size or fl is None:
            continue
        inside = points_in_boxes_mask(frames[i].points[:, :3], frames[i].boxes.boxes)
        ok_pts = fl.valid & (~fl.is_ground if fl.is_ground is not None else True)
        for k in np.flatnonzero(g.classes == "Vehicle"):
            m = np.flatnonzero(g2.track_ids == g.track_ids[k])
            if not m.size:
                continue
            true_v = (g2.boxes[m[0], :2] - g.boxes[k, :2]) / dt
            if np.linalg.norm(true_v) < MOVING:
                continue
            d = np.linalg.norm(tracks.boxes[r, :2] - g2.boxes[m[0], :2], axis=1)
            j = int(d.argmin())
            if d[j] > MATCH:
                continue
            h = g2.boxes[m[0], 6]
            delta = tracks.boxes[r[j], :2] - g2.boxes[m[0], :2]
            sel = inside[:, k] & ok_pts
            flow_speed = np.linalg.norm(fl.flow[sel, :2].mean(0)) / dt if sel.any() else np.nan
            out.append((np.linalg.norm(true_v), np.linalg.norm(tracks.velocity[r[j], :2]),
                        delta[0] * np.cos(h) + delta[1] * np.sin(h), flow_speed))
    return np.array(out).reshape(-1, 4)


def cycle1_inputs(run: Path, head: str = "center"):
    """Per target training sequence of a run folder: its frames, FAST3D's cycle-1 raw (TTA)
    detections and the ICP flow, the tracker's inputs as the run had them."""
    ds = open_dataset(run / "data" / "target_train" / "dataset")
    for sid in ds.sequence_ids():
        seq = ds.sequence(sid)
        frames = [seq.frame(i) for i in range(len(seq))]
        raw = read_sequence_boxes(run / head / "fast3d" / "cycle1" / "labels" / "raw"
                                  / f"{sid}.npz")[1]
        yield frames, raw, read_split_flows(run / "flow" / "icp" / "flows", seq, frames)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a finished fast3d run folder")
    ap.add_argument("--head", default="center")
    args = ap.parse_args()
    base = PseudoLabelConfig()
    for confirm in (False, True):
        cfg = replace(base, tracker=replace(base.tracker, confirm_motion_change=confirm))
        rows, labels, gts, t0 = [], [], [], time.perf_counter()
        for frames, raw, flows in cycle1_inputs(args.run, args.head):
            _, stages = generate_tracks(frames, raw, flows, cfg)
            rows.append(moving_vehicle_rows(frames, flows, stages["tracked"]))
            labels += stages_to_sensor(frames, {"completed": stages["completed"]})["completed"]
            gts += [f.boxes for f in frames]
        s = np.concatenate(rows)
        stuck = s[:, 1] < 0.5 * s[:, 0]
        flow_ok = np.abs(s[:, 3] - s[:, 0]) < 0.3 * s[:, 0]
        print(f"\n### confirm_motion_change={confirm} ({time.perf_counter() - t0:.0f} s)\n")
        print(f"tracked boxes on moving vehicles: {len(s)} (true speed median {np.median(s[:, 0]):.1f} m/s); "
              f"track / true speed quantiles 10/25/50 %: "
              + " / ".join(f"{v:.2f}" for v in np.percentile(s[:, 1] / s[:, 0], [10, 25, 50])))
        print(f"stuck (< half the true speed): {100 * stuck.mean():.1f} %, lag along the heading "
              f"median {np.median(s[stuck, 2]) if stuck.any() else float('nan'):+.2f} m; the object's own flow was "
              f"right on {100 * flow_ok[stuck].mean() if stuck.any() else float('nan'):.0f} % of them; "
              f"the others' lag median {np.median(s[~stuck, 2]):+.3f} m\n")
        q = pseudo_label_quality(labels, gts, {"strict": STRICT_IOU}, ranges=None, fov_deg=60.0,
                                 max_range=75.0)
        print("| class | labels | precision | recall |\n|---|---|---|---|")
        for cls in STRICT_IOU:
            r = q.get(f"strict/{cls}/all")
            if r and r["precision"] is not None:
                print(f"| {cls} | {r['num_pred']} | {100 * r['precision']:.1f} | {100 * r['recall']:.1f} |")


if __name__ == "__main__":
    main()
