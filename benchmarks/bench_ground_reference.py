"""How well the lowest point in a window stands for the ground under an object (issue 6).

No model involved: for every front-view (+-45 deg) ground-truth box with points of a labelled
dataset, the box bottom (``z - h / 2``) is compared with the local ground the detector uses
(:func:`fast3d.detection.voxelize.ground_height_map`: the lowest point within a square window
around the box's output cell, the ``full`` preset's grid; ``--methods``: ``min``, the lowest point,
and ``flat_mean``, the mean of the flat pillars near the bottom). Per class, method and window it prints the
median offset and the mean / 90th-percentile absolute deviation from that median: a constant
offset the network can learn, the deviation it must read from the points.

Usage::

    .venv/bin/python benchmarks/bench_ground_reference.py --data /tmp/bench/kitti-like-val \
        --windows 5.0 12.0 --methods min flat_mean
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bench_detection import load_gt
from fast3d.detection import load_config
from fast3d.detection.voxelize import (crop_points, frame_points, ground_height_map, in_fov,
                                      pillarize)
from fast3d.records import CLASS_NAMES


def bottom_offsets(frames: dict, refs: list[tuple[str, float]], stride: int = 2) -> dict[str, np.ndarray]:
    """Class -> ``(N, len(refs))`` box bottom minus the ground ``(method, window)`` at its
    output cell."""
    grid = load_config("full").detector.grid
    res = grid.pillar_size * stride
    ny, nx = grid.shape[0] // stride, grid.shape[1] // stride
    rows: dict[str, list] = {c: [] for c in CLASS_NAMES}
    for seq in frames.values():
        for f in seq:
            pil = pillarize([crop_points(frame_points(f, grid), grid, grid.detect_fov_deg)], grid)
            maps = [ground_height_map(pil, grid, stride, w, m)[0, 0].numpy() for m, w in refs]
            b = f.boxes
            sel = (b.num_points > 0) & in_fov(b.boxes[:, :2], 45.0)
            bx, cl = b.boxes[sel], b.classes[sel]
            ix = np.floor((bx[:, 0] - grid.x_range[0]) / res).astype(int)
            iy = np.floor((bx[:, 1] - grid.y_range[0]) / res).astype(int)
            ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
            bottom = bx[:, 2] - bx[:, 5] / 2
            for j in np.flatnonzero(ok):
                rows[cl[j]].append([bottom[j] - r[iy[j], ix[j]] for r in maps])
    return {c: np.asarray(r, float).reshape(-1, len(refs)) for c, r in rows.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="labelled dataset folder")
    ap.add_argument("--windows", type=float, nargs="+", default=[5.0, 12.0],
                    help="window sides, m (the presets' ground_window is 12.0)")
    ap.add_argument("--methods", nargs="+", default=["min", "flat_mean"],
                    choices=["min", "flat_mean"], help="ground methods (DetectorConfig.ground_method)")
    args = ap.parse_args()
    frames, _ = load_gt(args.data)
    refs = [(m, w) for m in args.methods for w in args.windows]
    out = bottom_offsets(frames, refs)
    print(f"{args.data}: box bottom minus the local ground (m)")
    print("| class | boxes | method | window (m) | median | mean abs. deviation | 90 % abs. deviation |")
    print("|---|---|---|---|---|---|---|")
    for cls, d in out.items():
        for k, (m, w) in enumerate(refs):
            if not len(d):
                continue
            med = np.median(d[:, k])
            dev = np.abs(d[:, k] - med)
            print(f"| {cls} | {len(d)} | {m} | {w:g} | {med:+.3f} | {dev.mean():.3f} | "
                  f"{np.percentile(dev, 90):.3f} |")


if __name__ == "__main__":
    main()
