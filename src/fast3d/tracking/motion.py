"""Flow-based motion of boxes, shared by the tracker and the refinement (FAST3D, Sec. 3.2-3.3).

- :func:`points_in_world_boxes`: the points of a frame inside many world-frame boxes at once
  (the boxes are moved into the sensor frame, which is cheaper than moving the points).
- :func:`mean_flow`: a box's mean flow, the average flow vector of the points inside it.
- :func:`gate_velocity`: the flow outlier gate (velocity and direction change limits);
- :func:`confirm_velocity`: a standing track takes two consecutive agreeing moving estimates.
- :func:`in_fov`: whether box centres are inside the pseudo-labelling field of view.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ..errors import Fast3DError
from ..geometry import invert, transform_boxes
from ..records import Flow, Frame


def frame_times(frames: list[Frame], default_dt: float) -> np.ndarray:
    """``float64 (F,)`` timestamps, replaced by ``index * default_dt`` when not increasing."""
    t = np.array([f.timestamp for f in frames], np.float64)
    if t.size > 1 and not np.all(np.diff(t) > 0):
        t = np.arange(t.size) * default_dt
    return t


@nb.njit(cache=True)
def _box_grid(boxes, margin, cell):
    """The BEV grid over the boxes' bounding squares (half side: bounding-circle radius plus
    ``margin``): its origin, extent, shape and each box's inclusive cell ranges ``(B,)``."""
    nbx = boxes.shape[0]
    rad = 0.5 * np.sqrt(boxes[:, 3] ** 2 + boxes[:, 4] ** 2) + margin
    x0 = np.min(boxes[:, 0] - rad)
    x1 = np.max(boxes[:, 0] + rad)
    y0 = np.min(boxes[:, 1] - rad)
    y1 = np.max(boxes[:, 1] + rad)
    nx = int((x1 - x0) / cell) + 1
    ny = int((y1 - y0) / cell) + 1
    i0 = np.empty(nbx, np.int64)
    i1 = np.empty(nbx, np.int64)
    j0 = np.empty(nbx, np.int64)
    j1 = np.empty(nbx, np.int64)
    for b in range(nbx):
        i0[b] = int((boxes[b, 0] - rad[b] - x0) / cell)
        i1[b] = min(int((boxes[b, 0] + rad[b] - x0) / cell), nx - 1)
        j0[b] = int((boxes[b, 1] - rad[b] - y0) / cell)
        j1[b] = min(int((boxes[b, 1] + rad[b] - y0) / cell), ny - 1)
    return x0, x1, y0, y1, nx, ny, i0, i1, j0, j1


@nb.njit(cache=True)
def _grid_select(xy, boxes, margin, cell):
    """Indices of points whose BEV grid cell is touched by a box's bounding square."""
    x0, x1, y0, y1, nx, ny, i0, i1, j0, j1 = _box_grid(boxes, margin, cell)
    grid = np.zeros((nx, ny), np.bool_)
    for b in range(boxes.shape[0]):
        for i in range(i0[b], i1[b] + 1):
            for j in range(j0[b], j1[b] + 1):
                grid[i, j] = True
    out = np.empty(xy.shape[0], np.int64)
    k = 0
    for p in range(xy.shape[0]):
        x, y = xy[p, 0], xy[p, 1]
        if x < x0 or x > x1 or y < y0 or y > y1:
            continue
        i = min(int((x - x0) / cell), nx - 1)
        j = min(int((y - y0) / cell), ny - 1)
        if grid[i, j]:
            out[k] = p
            k += 1
    return out[:k]


def near_boxes(xy: np.ndarray, boxes: np.ndarray, margin: float = 0.0, cell: float = 2.0) -> np.ndarray:
    """Indices (ascending) of the points near any of ``boxes`` (BEV, within ``margin`` metres of
    the box's bounding circle, rounded out to ``cell``-metre grid cells): a cheap pre-filter before
    the exact points-in-boxes test, which sorts its points (a sweep has ~10^5 points; the tracks
    of a frame cover a few per cent of them)."""
    if boxes.shape[0] == 0 or xy.shape[0] == 0:
        return np.zeros(0, np.int64)
    pts = xy if xy.flags.c_contiguous else np.ascontiguousarray(xy)  # (N, >=2), read in place
    return _grid_select(pts, np.ascontiguousarray(boxes, np.float64), float(margin), float(cell))


@nb.njit(cache=True)
def _grid_points_in_boxes(pts, boxes, cell):
    """One pass over the points: a BEV grid over the boxes lists the boxes touching each cell;
    each point in a listed cell is tested exactly against those boxes (closed box, as in
    :func:`fast3d.geometry.point_indices_in_boxes`). Returns CSR ``(indptr, indices)``."""
    nbx = boxes.shape[0]
    x0, x1, y0, y1, nx, ny, i0, i1, j0, j1 = _box_grid(boxes, 0.0, cell)
    cnt = np.zeros(nx * ny + 1, np.int64)
    for pass_ in range(2):  # count, then fill the cell -> boxes CSR
        if pass_ == 1:
            for c in range(nx * ny):
                cnt[c + 1] += cnt[c]
            fill = cnt[:-1].copy()
            cell_boxes = np.empty(cnt[-1], np.int64)
        for b in range(nbx):
            for i in range(i0[b], i1[b] + 1):
                for j in range(j0[b], j1[b] + 1):
                    if pass_ == 0:
                        cnt[i * ny + j + 1] += 1
                    else:
                        cell_boxes[fill[i * ny + j]] = b
                        fill[i * ny + j] += 1
    cs = np.cos(boxes[:, 6])
    sn = np.sin(boxes[:, 6])
    cap = 1024
    pb = np.empty(cap, np.int64)
    pp = np.empty(cap, np.int64)
    k = 0
    for p in range(pts.shape[0]):
        x, y = pts[p, 0], pts[p, 1]
        if x < x0 or x > x1 or y < y0 or y > y1:
            continue
        c = min(int((x - x0) / cell), nx - 1) * ny + min(int((y - y0) / cell), ny - 1)
        for q in range(cnt[c], cnt[c + 1]):
            b = cell_boxes[q]
            dz = pts[p, 2] - boxes[b, 2]
            if dz > 0.5 * boxes[b, 5] or dz < -0.5 * boxes[b, 5]:
                continue
            dx = x - boxes[b, 0]
            dy = y - boxes[b, 1]
            u = dx * cs[b] + dy * sn[b]
            if u > 0.5 * boxes[b, 3] or u < -0.5 * boxes[b, 3]:
                continue
            v = -dx * sn[b] + dy * cs[b]
            if v > 0.5 * boxes[b, 4] or v < -0.5 * boxes[b, 4]:
                continue
            if k == cap:
                cap *= 2
                pb = np.concatenate((pb, np.empty(cap - k, np.int64)))
                pp = np.concatenate((pp, np.empty(cap - k, np.int64)))
            pb[k] = b
            pp[k] = p
            k += 1
    indptr = np.zeros(nbx + 1, np.int64)
    for q in range(k):
        indptr[pb[q] + 1] += 1
    for b in range(nbx):
        indptr[b + 1] += indptr[b]
    pos = indptr[:-1].copy()
    indices = np.empty(k, np.int64)
    for q in range(k):  # points were visited in ascending order: stays ascending per box
        indices[pos[pb[q]]] = pp[q]
        pos[pb[q]] += 1
    return indptr, indices


def points_in_boxes_grid(points: np.ndarray, boxes: np.ndarray, cell: float = 2.0):
    """Same result as :func:`fast3d.geometry.point_indices_in_boxes` (CSR, ascending per box),
    in one O(points) pass without sorting: faster when the boxes cover a small part of a large
    sweep, the tracker's case (a ~10^5-point sweep, tens of boxes)."""
    b = np.ascontiguousarray(boxes, np.float64).reshape(-1, 7)
    if b.shape[0] == 0 or len(points) == 0:
        return np.zeros(b.shape[0] + 1, np.int64), np.zeros(0, np.int64)
    pts = points if points.flags.c_contiguous else np.ascontiguousarray(points)
    return _grid_points_in_boxes(pts, b, float(cell))


def points_in_world_boxes(frame: Frame, boxes_world: np.ndarray):
    """Points of ``frame`` inside each world box.

    Returns:
        ``(indptr (B + 1,), indices (K,), boxes_sensor (B, 7))``: CSR point indices per box
        (see :func:`fast3d.geometry.point_indices_in_boxes`) and the boxes in the sensor frame.
    """
    bs = transform_boxes(boxes_world, invert(frame.pose))
    indptr, indices = points_in_boxes_grid(frame.points, bs)
    return indptr, indices, bs


def upper_mask(points_z: np.ndarray, indptr: np.ndarray, boxes_sensor: np.ndarray,
               upper_fraction: float) -> np.ndarray:
    """``bool (K,)``: which CSR entries lie in the upper ``upper_fraction`` of their box's height
    (all when the fraction is 1)."""
    if upper_fraction >= 1.0:
        return np.ones(points_z.shape[0], bool)
    box_of = np.repeat(np.arange(boxes_sensor.shape[0]), np.diff(indptr))
    floor = boxes_sensor[:, 2] + boxes_sensor[:, 5] * (0.5 - upper_fraction)  # (B,)
    return points_z >= floor[box_of]


def count_object_points(frame: Frame, flow: Flow | None, idx: np.ndarray, indptr: np.ndarray,
                        boxes_sensor: np.ndarray, upper_fraction: float) -> np.ndarray:
    """``int64 (B,)`` the object points of each box: CSR entries ``idx`` (points of ``frame``
    per box, ``indptr``) in the upper ``upper_fraction`` of the box that ``flow`` does not flag
    as ground (all non-ground when ``flow`` or its ground flags are unknown). The count behind
    ``TrackSet.object_points`` (tracker termination, trimming, backward completion)."""
    keep = upper_mask(frame.points[idx, 2], indptr, boxes_sensor, upper_fraction)
    if flow is not None and flow.is_ground is not None and len(flow) == len(frame.points):
        keep &= ~flow.is_ground[idx]
    box_of = np.repeat(np.arange(boxes_sensor.shape[0]), np.diff(indptr))
    return np.bincount(box_of[keep], minlength=boxes_sensor.shape[0])


def mean_flow(flow: Flow | None, num_points: int, indptr: np.ndarray, indices: np.ndarray,
              keep: np.ndarray | None = None, ignore_ground: bool = True):
    """Mean flow of the points inside each box.

    Args:
        flow: flow of the frame whose points ``indices`` index (``None``: unknown).
        num_points: points in that frame (checked against the flow).
        indptr, indices: CSR points per box (``B`` boxes).
        keep: optional ``bool (K,)`` mask over ``indices`` (e.g. :func:`upper_mask`).
        ignore_ground: skip points flagged ``flow.is_ground``.
    Returns:
        ``mean (B, 3)`` metres over ``flow.dt`` and ``has (B,)`` where at least one valid point.
    """
    b = indptr.shape[0] - 1
    if flow is None or b == 0:
        return np.zeros((b, 3)), np.zeros(b, bool)
    if len(flow) != num_points:
        raise Fast3DError(f"flow {flow.frame_id!r} has {len(flow)} vectors for {num_points} points")
    box_of = np.repeat(np.arange(b), np.diff(indptr))  # (K,)
    ok = flow.valid[indices]
    if ignore_ground and flow.is_ground is not None:
        ok &= ~flow.is_ground[indices]
    if keep is not None:
        ok &= keep
    f = flow.flow[indices[ok]].astype(np.float64)  # (K', 3)
    bo = box_of[ok]
    cnt = np.bincount(bo, minlength=b).astype(np.float64)  # (B,)
    s = np.stack([np.bincount(bo, weights=f[:, d], minlength=b) for d in range(3)],
                 axis=1).astype(np.float64)  # (B, 3); bincount of nothing is int
    has = cnt > 0
    s[has] /= cnt[has, None]
    return s, has


def gate_velocity(new: np.ndarray, has_new: np.ndarray, prev: np.ndarray, has_prev: np.ndarray,
                  max_change: float, max_direction_deg: float, moving_speed: float):
    """The flow outlier gate of Sec. 3.2.

    A new velocity estimate (m/s, ``(B, 3)``) is accepted when there is no previous one, or when
    its speed changes by at most ``max_change`` and (both being faster than ``moving_speed``) its
    BEV direction by at most ``max_direction_deg``; otherwise the previous estimate is kept. Boxes
    without a new estimate keep the previous one (zero if none).

    Returns:
        ``velocity (B, 3)`` and ``accepted (B,)`` (the new estimate was used).
    """
    sp_new = np.linalg.norm(new[:, :2], axis=1)
    sp_old = np.linalg.norm(prev[:, :2], axis=1)
    dot = (new[:, :2] * prev[:, :2]).sum(axis=1)
    cosang = dot / np.maximum(sp_new * sp_old, 1e-12)
    both_moving = (sp_new > moving_speed) & (sp_old > moving_speed)
    turn_bad = both_moving & (cosang < np.cos(np.radians(max_direction_deg)))
    speed_bad = np.abs(sp_new - sp_old) > max_change
    accepted = has_new & (~has_prev | ~(turn_bad | speed_bad))
    out = np.where(accepted[:, None], new, np.where(has_prev[:, None], prev, 0.0))
    return out, accepted


def confirm_velocity(new: np.ndarray, has_new: np.ndarray, accepted: np.ndarray,
                     current: np.ndarray, pending: np.ndarray, has_pending: np.ndarray,
                     max_change: float, max_direction_deg: float, moving_speed: float):
    """A standing track starts moving when two consecutive estimates agree that it moves (not in
    the paper; :attr:`~fast3d.tracking.config.TrackerConfig.confirm_motion_change`).

    :func:`gate_velocity` compares a new estimate with the track's current velocity only, so a
    track whose first estimate was zero (the flow estimator missed the object in its first
    frame) rejects every correct estimate after it and never moves. Here an estimate the gate
    rejected for a track at most ``moving_speed`` fast is taken when it passes the same gate
    against the estimate rejected in the frame before (``pending``); otherwise it becomes the
    new ``pending``. Moving tracks keep the paper's gate as it is.

    Args:
        new, has_new: this frame's estimates ``(B, 3)`` m/s and where there is one.
        accepted: where :func:`gate_velocity` took ``new``.
        current: the tracks' velocities before this frame ``(B, 3)`` m/s.
        pending, has_pending: the previous frame's rejected estimates.
    Returns:
        ``take (B,)`` (rejected, but confirmed: use ``new``), and the next ``pending`` /
        ``has_pending``: this frame's rejected and unconfirmed estimates.
    """
    rejected = has_new & ~accepted
    _, agrees = gate_velocity(new, rejected, pending, has_pending, max_change, max_direction_deg,
                              moving_speed)
    standing = np.linalg.norm(current[:, :2], axis=1) <= moving_speed
    take = rejected & has_pending & agrees & standing
    left = rejected & ~take
    return take, np.where(left[:, None], new, 0.0), left


def in_fov(boxes_sensor: np.ndarray, fov_deg: float | None, max_range: float | None = None):
    """``bool (B,)``: box centre within ``+-fov_deg`` of the sensor's +x axis and ``max_range``."""
    ok = np.ones(boxes_sensor.shape[0], bool)
    if fov_deg is not None and fov_deg < 180:
        az = np.degrees(np.abs(np.arctan2(boxes_sensor[:, 1], boxes_sensor[:, 0])))
        ok &= az <= fov_deg
    if max_range is not None:
        ok &= np.hypot(boxes_sensor[:, 0], boxes_sensor[:, 1]) <= max_range
    return ok


def frame_dt(frames: list[Frame], flows: list[Flow | None], i: int, default: float) -> float:
    """Seconds from frame ``i`` to ``i + 1``: timestamps, else the flow's ``dt``, else default."""
    if i + 1 < len(frames):
        d = frames[i + 1].timestamp - frames[i].timestamp
        if d > 0:
            return float(d)
    if i < len(flows) and flows[i] is not None:
        return flows[i].dt
    return default
