"""Track correction (FAST3D, Sec. 3.3, "Track Filtering and Correction").

- Size: a track's assigned detections are sorted by their number of points; the mean size of the
  top three is applied to every box of the track (detections with more points are the most
  accurate; confidence is unreliable across domains).
- Static vehicles: mean position and heading of their detections applied to every box, since
  a rigid static object cannot move (heading: the axis most detections agree on).
- Not in the paper (``RefinementConfig.heading_from_motion``): a moving track whose heading points
  against its flow velocity is turned by 180 deg; a moving vehicle or cyclist track whose box
  axis lies more than 30 deg off its flow direction takes that direction
  (``motion_heading_tolerance_deg``).

All tracks are corrected at once with grouped (per-track) numpy reductions.
"""

from __future__ import annotations

import numpy as np

from ..geometry import wrap_yaw, yaw_difference
from ..tracking.trackset import TrackSet
from .config import RefinementConfig


def _group_mean(values: np.ndarray, group: np.ndarray, weights: np.ndarray, n: int) -> np.ndarray:
    """Weighted mean of ``values (R, D)`` per group, ``(n, D)`` (NaN where no weight)."""
    w = np.bincount(group, weights=weights, minlength=n)
    s = np.stack([np.bincount(group, weights=weights * values[:, d], minlength=n)
                  for d in range(values.shape[1])], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return s / w[:, None]


def top_k_detection_rows(tracks: TrackSet, k: int) -> np.ndarray:
    """``bool (R,)``: each track's ``k`` detection rows with the most points (ties: higher
    confidence first)."""
    det = tracks.is_detection
    key_pts = np.where(det, tracks.det_num_points, -(2 ** 30))
    order = np.lexsort((-tracks.scores, -key_pts, tracks.row_track))
    rt = tracks.row_track[order]
    starts = np.searchsorted(rt, rt, side="left")
    rank = np.arange(order.size) - starts
    out = np.zeros(len(tracks), bool)
    out[order] = rank < k
    return out & det


def static_tracks(tracks: TrackSet, times: np.ndarray, cfg: RefinementConfig) -> np.ndarray:
    """``bool (T,)``: tracks whose detections move slower than ``cfg.static_speed`` on average
    (first to last detection centre; tracks with one detection use their flow velocity) and whose
    detection centres all stay within ``cfg.static_max_spread`` of their mean."""
    t, det = tracks.row_track, tracks.is_detection
    n = tracks.num_tracks
    has_det = tracks.per_track_count(det) > 0
    speed = np.where(has_det, tracks.detection_speed(times), np.inf)
    flow_speed = _group_mean(np.linalg.norm(tracks.velocity[:, :2], axis=1)[:, None].astype(float),
                             t, np.ones(len(tracks)), n)[:, 0]
    speed = np.where(np.isnan(speed), flow_speed, speed)
    # a track that waits, then drives off (or comes back) has a low net speed but a wide spread
    w = det.astype(float)
    mean_c = _group_mean(tracks.det_boxes[:, :2], t, w, n)  # (T, 2)
    dev = np.linalg.norm(tracks.det_boxes[:, :2] - mean_c[t], axis=1)  # (R,)
    spread = np.zeros(n)
    np.maximum.at(spread, t[det], dev[det])
    return (speed < cfg.static_speed) & (spread < cfg.static_max_spread)


def correct_tracks(tracks: TrackSet, times: np.ndarray, cfg: RefinementConfig = RefinementConfig()):
    """Apply the size correction to all tracks and the position/heading correction to static
    tracks of ``cfg.static_classes``. Returns ``(corrected, is_static (T,))``."""
    if len(tracks) == 0:
        return tracks, np.zeros(tracks.num_tracks, bool)
    n, t = tracks.num_tracks, tracks.row_track
    top = top_k_detection_rows(tracks, cfg.size_top_k)
    size = _group_mean(tracks.det_boxes[:, 3:6], t, top.astype(float), n)  # (T, 3)
    if cfg.height_all_classes:  # these classes' height: the mean over all their detections
        every = np.isin(tracks.classes, cfg.height_all_classes)[t] & tracks.is_detection
        h_all = _group_mean(tracks.det_boxes[:, 5:6], t, every.astype(float), n)[:, 0]
        size[:, 2] = np.where(np.isnan(h_all), size[:, 2], h_all)
    if cfg.footprint_all_classes:  # these classes' length and width: over all detections
        every = np.isin(tracks.classes, cfg.footprint_all_classes)[t] & tracks.is_detection
        lw_all = _group_mean(tracks.det_boxes[:, 3:5], t, every.astype(float), n)
        size[:, :2] = np.where(np.isnan(lw_all), size[:, :2], lw_all)
    if cfg.square_classes:  # a footprint that does not depend on the heading
        sq = np.isin(tracks.classes, cfg.square_classes)
        size[sq, :2] = size[sq, :2].mean(axis=1, keepdims=True)
    boxes = tracks.boxes.copy()
    has = ~np.isnan(size[:, 0])
    boxes[has[t], 3:6] = size[t[has[t]]]
    static = static_tracks(tracks, times, cfg) & np.isin(tracks.classes, cfg.static_classes) & has
    if static.any():
        det = tracks.is_detection.astype(float)
        pos = _group_mean(tracks.det_boxes[:, :3], t, det, n)  # (T, 3)
        # heading: align each detection's heading with the top detection's (180 deg flips), then
        # average the offsets
        best = np.full(n, -1)
        rows = np.flatnonzero(top)
        pts = tracks.det_num_points[rows]
        order = rows[np.lexsort((-pts, t[rows]))]  # by track, most points first
        g, i0 = np.unique(t[order], return_index=True)
        best[g] = order[i0]
        ref = tracks.det_boxes[np.maximum(best, 0), 6][t]  # (R,)
        d = yaw_difference(tracks.det_boxes[:, 6], ref)
        # the direction most detections agree with (the best one may itself be flipped)
        agree = _group_mean((np.abs(d) <= np.pi / 2).astype(float)[:, None], t, det, n)[:, 0]
        ref = np.where(agree[t] < 0.5, wrap_yaw(ref + np.pi), ref)
        d = yaw_difference(tracks.det_boxes[:, 6], ref)
        d = np.where(np.abs(d) > np.pi / 2, wrap_yaw(d + np.pi), d)
        mean_d = _group_mean(d[:, None], t, det, n)[:, 0]
        yaw = wrap_yaw(_first_of(ref, t, n) + mean_d)
        sr = static[t]
        boxes[sr, :3] = pos[t[sr]]
        boxes[sr, 6] = yaw[t[sr]]
    if cfg.heading_from_motion:
        sideways = np.isin(tracks.classes, cfg.motion_heading_classes)
        boxes[:, 6] = _heading_from_motion(tracks, boxes[:, 6], ~static, cfg.static_speed,
                                           cfg.motion_heading_tolerance_deg, sideways)
    return tracks.with_rows(boxes=boxes), static


def _first_of(values: np.ndarray, group: np.ndarray, n: int) -> np.ndarray:
    """``values`` of the first row of each group (rows sorted by group)."""
    out = np.zeros(n)
    g, i = np.unique(group, return_index=True)
    out[g] = values[i]
    return out


def _heading_from_motion(tracks: TrackSet, yaw: np.ndarray, moving: np.ndarray,
                         min_speed: float, tolerance_deg: float | None = None,
                         turnable: np.ndarray | None = None) -> np.ndarray:
    """Turn a moving track's headings by 180 deg where most of its moving rows point against
    their flow velocity (a flipped first detection otherwise stays flipped, since the tracker
    only accepts heading changes < 30 deg). With ``tolerance_deg``, a moving track (of those
    flagged in ``turnable (T,)``, default all) whose box axis differs from its flow direction by
    more than that in most of its moving rows gets the flow direction as heading in those rows
    (a first detection turned sideways stays so too)."""
    t, n = tracks.row_track, tracks.num_tracks
    v = tracks.velocity[:, :2].astype(np.float64)
    fast = np.hypot(v[:, 0], v[:, 1]) > min_speed
    course = np.arctan2(v[:, 1], v[:, 0])
    votes = np.bincount(t, weights=fast.astype(float), minlength=n)
    if tolerance_deg is not None:
        off = np.abs(yaw_difference(yaw, course))
        axis_off = np.minimum(off, np.pi - off) > np.radians(tolerance_deg)  # mod 180 deg
        bad = np.bincount(t, weights=(axis_off & fast).astype(float), minlength=n)
        turn = moving & (votes > 0) & (bad > 0.5 * votes)  # (T,)
        if turnable is not None:
            turn &= turnable
        yaw = np.where(turn[t] & fast, course, yaw)
    against = (np.cos(yaw - course) < 0) & fast
    bad = np.bincount(t, weights=against.astype(float), minlength=n)
    flip = moving & (votes > 0) & (bad > 0.5 * votes)  # (T,)
    return np.where(flip[t], wrap_yaw(yaw + np.pi), yaw)


def trim_empty_tails(tracks: TrackSet) -> TrackSet:
    """Drop each track's trailing rows after its last detection whose box holds no object points.

    Object points are :attr:`TrackSet.object_points` (not ground, upper 70 % of the box, the
    tracker's termination count), falling back to ``num_points`` where unknown (``-1``): a box
    resting on the ground always holds some ground points, so counting every point would never
    trim a tail.

    Not in the paper: Sec. 3.2 keeps static tracks alive while in the field of view so that
    occluded objects "eventually contain points or are removed during refinement"; a tail that
    never again holds a point is such a case, but filtering only removes whole tracks. On the
    simulated benchmark these tails were a walking pedestrian's track that had slowed below the
    moving speed and stayed behind with an empty box for 40 frames.
    """
    if len(tracks) == 0:
        return tracks
    t = tracks.row_track
    n = tracks.num_tracks
    last_det = np.full(n, -1)
    last_pts = np.full(n, -1)
    rows = np.arange(len(tracks))
    np.maximum.at(last_det, t[tracks.is_detection], rows[tracks.is_detection])
    has_pts = tracks.object_point_counts() > 0
    np.maximum.at(last_pts, t[has_pts], rows[has_pts])
    end = np.maximum(last_det, last_pts)  # (T,) last row kept
    keep = rows <= end[t]
    return tracks if keep.all() else tracks.rows(keep)
