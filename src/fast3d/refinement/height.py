"""Box height and centre height from the points (not in the paper; ``RefinementConfig.height_from_points``).

Sec. 3.3 gives every box of a track the mean size of its three detections with the most points.
On the target domain those sizes carry the source detector's height bias, and the three-scale
test-time augmentation adds its own: a box found at scale 0.8 is scaled back by 1 / 0.8, so the
corrected vehicles came out 0.16 m too tall (median, measured on a ``fast3d run``'s cycle-1
labels; see ``RefinementConfig.height_from_points`` for what this step changed there). The points measure what the boxes guess: for every box of a track of
``height_classes``,

- the *ground* is the mean height of the lowest points (within ``height_ground_band`` of their
  5th percentile, lower rank) in a ring of ``height_ground_margin`` m around the box footprint
  (``pedestrian_ground_margin`` for pedestrians), taking only
  points the flow flags as ground where the flow knows it; not measured where the ring holds
  fewer than ``height_min_points`` such points or where a point of the footprint lies more than
  the band below it;
- the *top* is the highest non-ground point over the inner 90 % of the footprint (at least
  ``height_min_points`` of them above ``ground + 0.3`` m) reached from below without a vertical
  gap wider than ``height_max_gap``.

The track's height is the largest ``top - ground`` over its boxes (a far car's roof may fall
between two beams; the nearest frame sees it), limited to ``height_max_change`` relative to the
corrected height, and every box is set on its own ground (``z = ground + h / 2``; the box keeps
its bottom where its ground is unknown or more than ``height_max_shift`` away). Rows are handled one frame at a time, with one
points-in-boxes call per frame and one compiled pass (:func:`_ground_and_top_rows`) over its
rows (the tests hold it to a NumPy version of the rule, box by box).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ..records import Flow, Frame
from ..tracking.motion import points_in_world_boxes
from ..tracking.trackset import TrackSet
from .config import RefinementConfig

#: height above the ground below which footprint points are not the object's, m
_CLEARANCE = 0.3


@nb.njit(cache=True)
def _ground_and_top_rows(pts, flag, has_flag, indptr, idx, boxes, ring_width, min_points, band,
                         max_gap, clearance):
    """``(ground z, top z)`` of every sensor-frame box of one frame (the module docstring's
    rule), NaN where not measurable: ``pts (N, >=3)`` sensor points, ``flag (N,)`` ground flags
    (read where ``has_flag``), CSR ``(indptr, idx)`` of each box's enlarged query box's points,
    ``boxes (B, 7)``, ``ring_width (B,)`` m, the ground ring's reach beyond the footprint."""
    n = boxes.shape[0]
    ground = np.full(n, np.nan)
    top = np.full(n, np.nan)
    for k in range(n):
        a, b = indptr[k], indptr[k + 1]
        c, s = np.cos(boxes[k, 6]), np.sin(boxes[k, 6])
        hl, hw, rw = boxes[k, 3] / 2, boxes[k, 4] / 2, ring_width[k]
        il, iw = 0.45 * boxes[k, 3], 0.45 * boxes[k, 4]
        zr = np.empty(b - a)
        zi = np.empty(b - a)
        nr = 0
        ni = 0
        for q in range(a, b):
            p = idx[q]
            dx, dy = pts[p, 0] - boxes[k, 0], pts[p, 1] - boxes[k, 1]
            lx, ly = abs(dx * c + dy * s), abs(-dx * s + dy * c)
            is_ground = has_flag and flag[p]
            if ((lx > hl + 0.2) or (ly > hw + 0.2)) and lx <= hl + rw and ly <= hw + rw \
                    and (is_ground or not has_flag):
                zr[nr] = pts[p, 2]
                nr += 1
            if lx < il and ly < iw and not is_ground:
                zi[ni] = pts[p, 2]
                ni += 1
        if nr < min_points:
            continue
        low = np.partition(zr[:nr], int(0.05 * (nr - 1)))[int(0.05 * (nr - 1))] + band
        tot = 0.0
        cnt = 0
        for q in range(nr):
            if zr[q] <= low:
                tot += zr[q]
                cnt += 1
        g = tot / cnt
        # the object stands on its ground: none of its points may lie well below it (else the
        # ring saw something else, e.g. a far car whose road is hidden behind it)
        if ni and zi[:ni].min() < g - band:
            continue
        ground[k] = g
        inner = zi[:ni]
        above = np.sort(inner[inner > g + clearance])
        if above.size < min_points:
            continue
        # the object's top: the highest point reached from below without a vertical gap wider
        # than max_gap (a branch or sign above the roof is not the roof)
        t = above[-1]
        for q in range(above.size - 1):
            if above[q + 1] - above[q] > max_gap:
                t = above[q]
                break
        top[k] = t
    return ground, top


def _measure(parts: list[TrackSet], frames: list[Frame], flows: list[Flow | None],
             cfg: RefinementConfig) -> list[tuple[np.ndarray, ...]]:
    """Per part, ``(selected, ground, top, bottom)`` per row (sensor-frame heights; NaN where not
    measured), with one points-in-boxes call per frame for all parts together."""
    sels = [np.isin(p.classes, cfg.height_classes)[p.row_track] if len(p) else np.zeros(0, bool)
            for p in parts]
    boxes = np.concatenate([p.boxes for p in parts])
    frame_index = np.concatenate([p.frame_index for p in parts])
    sel = np.concatenate(sels)
    ring_width = np.concatenate([np.where(p.classes[p.row_track] == "Pedestrian",
                                          cfg.pedestrian_ground_margin, cfg.height_ground_margin)
                                 for p in parts])
    n_rows = boxes.shape[0]
    ground, top, bottom = np.full(n_rows, np.nan), np.full(n_rows, np.nan), np.zeros(n_rows)
    margin = 2.0 * max(cfg.height_ground_margin, cfg.pedestrian_ground_margin)
    rows_all = np.flatnonzero(sel)
    order = rows_all[np.argsort(frame_index[rows_all], kind="stable")]
    bounds = np.flatnonzero(np.diff(frame_index[order])) + 1
    for rows in np.split(order, bounds) if order.size else []:
        i = int(frame_index[rows[0]])
        frame = frames[i]
        q = boxes[rows].copy()
        q[:, 3:5] += margin
        q[:, 5] += 3.0  # from 2 m below the bottom (sloped ground) to 1 m above the top
        q[:, 2] -= 0.5
        indptr, idx, bs = points_in_world_boxes(frame, q)
        f = flows[i] if i < len(flows) else None
        flag = f.is_ground if f is not None and f.is_ground is not None \
            and len(f.is_ground) == len(frame.points) else None
        bs[:, 2] += 0.5  # back to the boxes themselves, in the sensor frame
        bs[:, 3:5] -= margin
        bs[:, 5] -= 3.0
        bottom[rows] = bs[:, 2] - bs[:, 5] / 2
        ground[rows], top[rows] = _ground_and_top_rows(
            frame.points, np.zeros(1, np.bool_) if flag is None else np.asarray(flag, np.bool_),
            flag is not None, indptr, idx, np.ascontiguousarray(bs),
            np.ascontiguousarray(ring_width[rows]),
            int(cfg.height_min_points), float(cfg.height_ground_band), float(cfg.height_max_gap),
            _CLEARANCE)
    out, start = [], 0
    for p, sp in zip(parts, sels):
        end = start + len(p)
        out.append((sp, ground[start:end], top[start:end], bottom[start:end]))
        start = end
    return out


def height_from_points(parts: list[TrackSet], frames: list[Frame], flows: list[Flow | None],
                       cfg: RefinementConfig = RefinementConfig()) -> list[TrackSet]:
    """Track sets (of one sequence) with the tracks of ``cfg.height_classes`` given their height
    and centre heights measured from the points (see the module docstring); other tracks
    unchanged."""
    if not cfg.height_from_points or not any(len(p) for p in parts):
        return list(parts)
    out = []
    for p, (sel, ground, top, bottom) in zip(parts, _measure(parts, frames, flows, cfg)):
        if not sel.any():
            out.append(p)
            continue
        t = p.row_track
        h_old = p.boxes[:, 5]
        h_track = _kth_largest(top - ground, t, p.num_tracks, cfg.height_rank)[t]
        has = sel & np.isfinite(h_track)
        h_new = np.where(has, np.clip(h_track, h_old * (1 - cfg.height_max_change),
                                      h_old * (1 + cfg.height_max_change)), h_old)
        # the ground is measured in the sensor frame; the box bottom moves by as much in the
        # world frame (exact for level sensors; the poses' roll and pitch are tenths of a degree)
        shift = np.where(np.isfinite(ground) & has, ground - bottom, 0.0)
        shift = np.where(np.abs(shift) <= cfg.height_max_shift, shift, 0.0)
        boxes = p.boxes.copy()
        boxes[:, 5] = h_new
        boxes[:, 2] = p.boxes[:, 2] - h_old / 2 + shift + h_new / 2
        out.append(p.with_rows(boxes=boxes))
    return out


def _kth_largest(values: np.ndarray, group: np.ndarray, n: int, k: int) -> np.ndarray:
    """``(n,)`` the ``k``-th largest finite value of each group (its smallest where it has fewer;
    ``-inf`` where none)."""
    ok = np.isfinite(values)
    out = np.full(n, -np.inf)
    if not ok.any():
        return out
    v, g = values[ok], group[ok]
    order = np.lexsort((-v, g))  # by group, largest first
    g, v = g[order], v[order]
    start = np.searchsorted(g, g, side="left")
    count = np.bincount(g, minlength=n)
    rank = np.arange(g.size) - start
    pick = rank == np.minimum(k, count[g]) - 1
    out[g[pick]] = v[pick]
    return out
