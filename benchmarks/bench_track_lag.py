"""Where the flow-aware tracker's boxes lag behind moving vehicles (issue 8 / 9 diagnosis).

Re-tracks the target training split of a finished ``fast3d run`` folder from its FAST3D cycle-1
raw detections and ICP flow with the default pseudo-label config (no detector runs), and for
every tracked box on a ground-truth vehicle that moves more than 0.1 m to the next frame
(matched within 1.5 m, BEV centre, same frame) prints the error of its centre along the true
heading (negative: behind the object):

- of the tracker's state (the confidence-weighted update of Sec. 3.2) against the detection
  assigned to it in that frame, and of the boxes with no detection (predicted by flow alone);
- split by the track's speed over the true one, so that the share of the lag due to a wrong
  velocity shows (a track's first box has no velocity yet and is left out of this split); for
  the tracks slower than half the true speed, their age and the flow of the object's own points
  (inside its true box, ground removed) the frame before, along the true motion, over the true
  step then.

A second table scores the flow itself: the mean flow of a moving vehicle's own points along its
true displacement, over that displacement, by the number of points. Matching is nearest box,
not one-to-one; the FAST3D folder, ICP flow and the default config are fixed.

Usage::

    .venv/bin/python benchmarks/bench_track_lag.py --run /tmp/s14/t14
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bench_track_velocity import cycle1_inputs
from fast3d.geometry.points import points_in_boxes_mask
from fast3d.pseudo_labeling.pipeline import PseudoLabelConfig, generate_tracks, to_world

MOVING = 0.1  # m per frame: a ground-truth vehicle moving more than this is "moving"
MATCH = 1.5  # m: BEV centre distance of a tracked box to its ground truth


def own_flows(frame, flow) -> list:
    """Per ground-truth box of ``frame``: the mean BEV flow of its non-ground points (``None``
    without any) and their count; one points-in-boxes pass per frame."""
    if flow is None:
        return [(None, 0)] * len(frame.boxes)
    ok = flow.valid if flow.is_ground is None else flow.valid & ~flow.is_ground
    inside = points_in_boxes_mask(frame.points[:, :3], frame.boxes.boxes) & ok[:, None]
    return [(flow.flow[inside[:, k], :2].mean(0) if inside[:, k].any() else None,
             int(inside[:, k].sum())) for k in range(inside.shape[1])]


def sequence_rows(frames, flows, tracks):
    """Per tracked box on a moving vehicle: (has detection, state error, detection error,
    track / true speed, age, own-flow / true speed); and per moving vehicle with points:
    (true displacement, own flow along it, points)."""
    tcls = tracks.classes[np.searchsorted(tracks.ids, tracks.track_id)]
    first = {t: tracks.frame_index[tracks.track_id == t].min() for t in tracks.ids}
    gtw = to_world(frames, [f.boxes for f in frames])
    own = [own_flows(f, fl) for f, fl in zip(frames[:-1], flows)]
    rows, flow_rows = [], []
    for i in range(len(frames) - 1):
        g, g2 = gtw[i], gtw[i + 1]
        r = np.flatnonzero((tracks.frame_index == i) & (tcls == "Vehicle"))
        for k in np.flatnonzero(g.classes == "Vehicle"):
            m = np.flatnonzero(g2.track_ids == g.track_ids[k])
            if not m.size:
                continue
            step = np.linalg.norm(g2.boxes[m[0], :2] - g.boxes[k, :2])
            if step < MOVING:
                continue
            f, n = own[i][k]
            if f is not None:
                u_true = (g2.boxes[m[0], :2] - g.boxes[k, :2]) / step
                flow_rows.append((step, f @ u_true, n))
            if i == 0 or not r.size:
                continue
            d = np.linalg.norm(tracks.boxes[r, :2] - g.boxes[k, :2], axis=1)
            j = int(d.argmin())
            if d[j] > MATCH:
                continue
            row = r[j]
            u = np.array([np.cos(g.boxes[k, 6]), np.sin(g.boxes[k, 6])])
            prev = np.flatnonzero(gtw[i - 1].track_ids == g.track_ids[k])
            ratio = np.nan
            if prev.size:
                d_prev = g.boxes[k, :2] - gtw[i - 1].boxes[prev[0], :2]
                fp = own[i - 1][prev[0]][0]
                if fp is not None and np.linalg.norm(d_prev) > 0:
                    ratio = (fp @ d_prev) / (d_prev @ d_prev)
            dt = frames[i + 1].timestamp - frames[i].timestamp
            rows.append((tracks.is_detection[row], (tracks.boxes[row, :2] - g.boxes[k, :2]) @ u,
                         (tracks.det_boxes[row, :2] - g.boxes[k, :2]) @ u,
                         np.linalg.norm(tracks.velocity[row, :2]) * dt / step,
                         i - first[tracks.track_id[row]], ratio))
    return rows, flow_rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a finished fast3d run folder")
    ap.add_argument("--head", default="center")
    args = ap.parse_args()
    rows, flow_rows = [], []
    for frames, raw, flows in cycle1_inputs(args.run, args.head):
        _, stages = generate_tracks(frames, raw, flows, PseudoLabelConfig())
        a, b = sequence_rows(frames, flows, stages["tracked"])
        rows += a
        flow_rows += b
    R = np.array(rows, float).reshape(-1, 6)
    det = R[:, 0] > 0
    cell = lambda v: f"{np.median(v):+.3f} / {np.mean(np.abs(v)):.3f}"
    print(f"tracked boxes on moving vehicles: {len(R)}, {det.sum()} with a detection\n")
    print("| boxes | n | state error along the heading, median / mean abs (m) | their detection's |")
    print("|---|---|---|---|")
    print(f"| with a detection | {det.sum()} | {cell(R[det, 1])} | {cell(R[det, 2])} |")
    print(f"| predicted by flow only | {(~det).sum()} | {cell(R[~det, 1])} | - |")
    born = det & (R[:, 4] == 0)
    print(f"| with a detection, a track's first box | {born.sum()} | {cell(R[born, 1])} | "
          f"{cell(R[born, 2])} |")
    for name, lo, hi in (("track speed < 0.5 x true", -1, 0.5), ("0.5-0.9 x", 0.5, 0.9),
                         ("0.9-1.1 x", 0.9, 1.1), ("> 1.1 x", 1.1, np.inf)):
        s = det & (R[:, 4] > 0) & (R[:, 3] >= lo) & (R[:, 3] < hi)
        if s.any():
            print(f"| with a detection, {name} | {s.sum()} | {cell(R[s, 1])} | {cell(R[s, 2])} |")
    slow = det & (R[:, 4] > 0) & (R[:, 3] < 0.5)
    if slow.any():
        print(f"\nslower than half the true speed: age (frames) 25 / 50 / 75 % "
              + " / ".join(f"{v:.0f}" for v in np.percentile(R[slow, 4], [25, 50, 75]))
              + "; own-point flow / true speed the frame before 25 / 50 / 75 % "
              + " / ".join(f"{v:.2f}" for v in np.nanpercentile(R[slow, 5], [25, 50, 75])))
    F = np.array(flow_rows, float).reshape(-1, 3)
    print("\n| own points | moving vehicles | own-point flow along / true displacement, 25 / 50 / 75 % | "
          "error median (m) |\n|---|---|---|---|")
    for lo, hi in ((1, 10), (10, 30), (30, 100), (100, np.inf)):
        s = (F[:, 2] >= lo) & (F[:, 2] < hi)
        if s.any():
            q = np.percentile(F[s, 1] / F[s, 0], [25, 50, 75])
            print(f"| {lo}-{hi if np.isfinite(hi) else ''} | {s.sum()} | "
                  + " / ".join(f"{v:.2f}" for v in q) + f" | {np.median(F[s, 1] - F[s, 0]):+.3f} |")


if __name__ == "__main__":
    main()
