"""Track recovery by flow consistency (FAST3D, Sec. 3.3, "Track Recovery", Fig. 3a).

Filtering can remove true tracks that have few detections. A removed track is *recovered* when

- it has at least two detections that do not all overlap (the object moved), and
- its first detection, propagated through the sequence by scene flow alone (the mean flow of the
  points in the box, with the tracker's velocity/direction outlier gate), overlaps its later
  detections with IoU >= 0.3.

All candidate tracks are propagated together, one points-in-boxes call per frame.

Not in the paper (``RefinementConfig.recovery_tail``): the rows of a recovered track after its
last detection, which the test never checked, are cut where their flow stops agreeing with the
track's observed motion (:func:`trim_recovered_tails`).
"""

from __future__ import annotations

import numpy as np

from ..geometry import iou_pairs
from ..records import Flow, Frame
from ..tracking.motion import frame_dt, gate_velocity, mean_flow, points_in_world_boxes
from ..tracking.trackset import TrackSet
from .config import RefinementConfig


def _first_rows(group: np.ndarray, rows: np.ndarray, n: int) -> np.ndarray:
    """First row (in ``rows`` order) of each group, ``-1`` where none."""
    out = np.full(n, -1)
    g, i = np.unique(group[rows], return_index=True)
    out[g] = rows[i]
    return out


def propagate_by_flow(frames: list[Frame], flows: list[Flow | None], start_boxes: np.ndarray,
                      start_frames: np.ndarray, end_frames: np.ndarray,
                      cfg: RefinementConfig) -> np.ndarray:
    """Propagate boxes forward by flow alone.

    Args:
        start_boxes: ``(C, 7)`` world boxes at ``start_frames (C,)``.
        end_frames: ``(C,)`` last frame to propagate to (inclusive).
    Returns:
        ``float64 (C, F, 7)`` the box of each candidate at every frame (NaN outside
        ``start..end``), ``F = len(frames)``.
    """
    m = cfg.motion
    c, nf = start_boxes.shape[0], len(frames)
    out = np.full((c, nf, 7), np.nan)
    cur = start_boxes.copy()
    vel = np.zeros((c, 3))
    has_vel = np.zeros(c, bool)
    if c == 0:
        return out
    out[np.arange(c), start_frames] = cur
    for n in range(int(start_frames.min()), int(end_frames.max())):
        act = np.flatnonzero((start_frames <= n) & (end_frames > n))
        if act.size == 0:
            continue
        indptr, indices, _ = points_in_world_boxes(frames[n], cur[act])
        f = flows[n] if n < len(flows) else None
        disp, has = mean_flow(f, len(frames[n].points), indptr, indices,
                              ignore_ground=m.ignore_ground_flow)
        dt = frame_dt(frames, flows, n, m.default_dt)
        v, _ = gate_velocity(disp / dt, has, vel[act], has_vel[act], m.max_velocity_change,
                             m.max_flow_direction_change_deg, m.moving_speed)
        vel[act], has_vel[act] = v, has_vel[act] | has
        cur[act, :3] += v * dt
        out[act, n + 1] = cur[act]
    return out


def _reanchor(tracks: TrackSet, keep: np.ndarray, prop: np.ndarray, pos: np.ndarray,
              k: int | None, times: np.ndarray, bandwidth: float | None) -> TrackSet:
    """Boxes of the ``keep (T,)`` tracks re-placed on their flow-propagated trajectory
    ``prop (C, F, 7)`` (candidate ``pos[track]``), shifted by the mean offset from it of their
    detections (the ``k`` with the most points; ``None``: all), each detection weighted by a
    Gaussian of its time distance (``bandwidth`` seconds; ``None``: equal weights, one offset per
    track); rows after the trajectory keep the last shift. Sizes and headings are left to the
    correction step."""
    from .correction import top_k_detection_rows

    t = tracks.row_track
    rows = np.flatnonzero(keep[t])  # (R',) sorted by (track, frame)
    pb = prop[pos[t[rows]], tracks.frame_index[rows], :3]  # (R', 3), NaN outside the span
    inside = ~np.isnan(pb[:, 0])
    use = tracks.is_detection if k is None else top_k_detection_rows(tracks, k)
    anchor = use[rows] & inside
    w = anchor.astype(float)
    res = tracks.det_boxes[rows, :3] - np.where(inside[:, None], pb, 0.0)  # (R', 3)
    tw = np.bincount(t[rows], weights=w, minlength=tracks.num_tracks)
    off = np.stack([np.bincount(t[rows], weights=w * res[:, d], minlength=tracks.num_tracks)
                    for d in range(3)], 1) / np.maximum(tw, 1e-12)[:, None]  # (T, 3)
    off_row = off[t[rows]]  # (R', 3)
    if bandwidth is not None:  # time-local offsets: follow a drifting propagation
        tr = times[tracks.frame_index[rows]]
        bounds = np.searchsorted(t[rows], np.unique(t[rows]), side="left").tolist() + [rows.size]
        for a, b in zip(bounds[:-1], bounds[1:]):
            an = np.flatnonzero(anchor[a:b]) + a
            if an.size:
                wgt = np.exp(-0.5 * ((tr[a:b, None] - tr[None, an]) / bandwidth) ** 2)  # (Rg, Ag)
                off_row[a:b] = (wgt @ res[an]) / np.maximum(wgt.sum(1), 1e-300)[:, None]
    shift = np.where(inside[:, None], pb + off_row - tracks.boxes[rows, :3], np.nan)
    # rows after the propagated span (the tail) keep the track's last shift
    idx = np.where(inside, np.arange(rows.size), -1)
    idx = np.maximum.accumulate(idx)  # last inside row so far (same track: spans start at row 0)
    shift = np.where(inside[:, None], shift, shift[np.maximum(idx, 0)])
    shift = np.nan_to_num(shift)
    boxes = tracks.boxes.copy()
    boxes[rows, :3] += shift
    return tracks.with_rows(boxes=boxes)


def recover_tracks(removed: TrackSet, frames: list[Frame], flows: list[Flow | None],
                   cfg: RefinementConfig = RefinementConfig()):
    """Select the removed tracks that are flow-consistent with their detections.

    Returns:
        ``(recovered, candidate (T,), score (T,))``: the recovered tracks (rows marked
        ``origin = 1``), which removed tracks were candidates, and the fraction of later
        detections each candidate's propagated box reached (NaN for non-candidates).
    """
    n = removed.num_tracks
    score = np.full(n, np.nan)
    if n == 0:
        return removed, np.zeros(0, bool), score
    t = removed.row_track
    det_rows = np.flatnonzero(removed.is_detection)
    hits = np.bincount(t[det_rows], minlength=n)
    first = _first_rows(t, det_rows, n)
    fb = removed.det_boxes[np.maximum(first, 0)]  # (T, 7) first detection of each track
    # detections not overlapping the track's first detection
    later = det_rows[det_rows != first[t[det_rows]]]
    iou_first = iou_pairs(removed.det_boxes[later], fb[t[later]], cfg.recovery_iou_type)
    moved = np.bincount(t[later[iou_first <= 0]], minlength=n) > 0
    cand = (hits >= cfg.recovery_min_detections) & moved
    ci = np.flatnonzero(cand)
    if ci.size:
        last_frame = np.zeros(n, np.int64)
        np.maximum.at(last_frame, t[det_rows], removed.frame_index[det_rows])
        prop = propagate_by_flow(frames, flows, fb[ci], removed.frame_index[first[ci]],
                                 last_frame[ci], cfg)  # (C, F, 7)
        pos = np.full(n, -1)
        pos[ci] = np.arange(ci.size)
        lr = later[cand[t[later]]]
        pb = prop[pos[t[lr]], removed.frame_index[lr]]  # (L, 7)
        ok = ~np.isnan(pb[:, 0])
        iou = np.zeros(lr.size)
        iou[ok] = iou_pairs(pb[ok], removed.det_boxes[lr[ok]], cfg.recovery_iou_type)
        reached = np.bincount(t[lr], weights=(iou >= cfg.recovery_iou).astype(float), minlength=n)
        total = np.bincount(t[lr], minlength=n)
        score[ci] = reached[ci] / np.maximum(total[ci], 1)
    keep = cand & (np.nan_to_num(score, nan=0.0) >= cfg.recovery_match_fraction)
    if cfg.recovery_anchor == "detections" and keep.any():
        from .refine import frame_times
        removed = _reanchor(removed, keep, prop, pos, cfg.recovery_anchor_detections,
                            frame_times(frames, cfg.motion.default_dt), cfg.recovery_anchor_bandwidth)
    rec = removed.select_tracks(keep)
    return rec.with_rows(origin=np.ones(len(rec), np.int8)), cand, score


def inside_share(iou: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Share of each ``rows`` box's BEV area (``(R, 7)``) inside each ``cols`` box (``(C, 7)``),
    from their BEV IoU matrix ``(R, C)``: IoU = I / (A + B - I), so I = IoU (A + B) / (1 + IoU).
    ``(R, C)``, in [0, 1] up to rounding."""
    a_r, a_c = rows[:, 3] * rows[:, 4], cols[:, 3] * cols[:, 4]
    inter = iou * (a_r[:, None] + a_c[None, :]) / (1.0 + iou)
    return inter / np.maximum(a_r[:, None], 1e-12)


def drop_duplicate_rows(recovered: TrackSet, kept: TrackSet, iou: float | None,
                        inside: float | None = None) -> TrackSet:
    """Remove the recovered rows whose box overlaps a kept track's box in the same frame, with
    BEV IoU above ``iou`` or with more than ``inside`` of its own BEV area (``None``: that test
    off): the object already has a label there, a second one is a false positive at any IoU
    threshold (not in the paper; the IoU test is backward completion's ``backward_stop_iou``;
    the area test catches a small box on a large object, e.g. a "cyclist" on a car, whose IoU
    with it stays small)."""
    if len(recovered) == 0 or len(kept) == 0 or (iou is None and inside is None):
        return recovered
    from ..geometry import iou_bev

    drop = np.zeros(len(recovered), bool)
    k_order = np.argsort(kept.frame_index, kind="stable")
    kb = np.searchsorted(kept.frame_index[k_order], np.arange(kept.num_frames + 1))
    for f in np.unique(recovered.frame_index):
        r = np.flatnonzero(recovered.frame_index == f)
        k = k_order[kb[f]:kb[f + 1]]
        if not k.size:
            continue
        rb, kbx = recovered.boxes[r], kept.boxes[k]
        o = iou_bev(rb, kbx)  # (R_f, K_f)
        d = np.zeros(r.size, bool)
        if iou is not None:
            d |= (o > iou).any(axis=1)
        if inside is not None:
            d |= (inside_share(o, rb, kbx) > inside).any(axis=1)
        drop[r] = d
    return recovered if not drop.any() else recovered.rows(~drop)


def drop_rows_inside_larger(tracks: TrackSet, inside: float | None) -> TrackSet:
    """Remove the rows with more than ``inside`` of their BEV area inside a larger box of another
    track of ``tracks`` in the same frame (``None``: none removed; not in the paper). Among
    recovered tracks, a "cyclist" on a car that was itself recovered has no kept track to meet
    in :func:`drop_duplicate_rows`."""
    if inside is None or len(tracks) == 0:
        return tracks
    from ..geometry import iou_bev

    drop = np.zeros(len(tracks), bool)
    for f in np.unique(tracks.frame_index):
        r = np.flatnonzero(tracks.frame_index == f)
        if r.size < 2:
            continue
        b = tracks.boxes[r]
        a = b[:, 3] * b[:, 4]
        share = inside_share(iou_bev(b, b), b, b)  # (R_f, R_f)
        other = tracks.track_id[r][:, None] != tracks.track_id[r][None, :]
        drop[r] = ((share > inside) & (a[None, :] > a[:, None]) & other).any(axis=1)
    return tracks if not drop.any() else tracks.rows(~drop)


def _detection_bounds(tracks: TrackSet):
    t, n = tracks.row_track, tracks.num_tracks
    det = tracks.is_detection
    lo = np.full(n, np.iinfo(np.int64).max)
    hi = np.full(n, -1)
    np.minimum.at(lo, t[det], tracks.frame_index[det])
    np.maximum.at(hi, t[det], tracks.frame_index[det])
    return lo, hi


def trim_recovered_tails(tracks: TrackSet, times: np.ndarray, cfg: RefinementConfig) -> TrackSet:
    """Apply :attr:`RefinementConfig.recovery_tail` to recovered tracks: the rows after a
    track's last detection, which the flow-consistency test never checked.

    - ``"keep"``: the paper, the whole track is recovered;
    - ``"cut"``: only the verified span, first to last detection;
    - ``"motion"``: the tail up to (excluding) its first row whose flow velocity disagrees with
      the velocity the track's last detections show (the test of backward completion's
      ``backward_motion_check``, same tolerances), or that holds no object point.

    Not in the paper. On simulated tuning sequences (seeds 11-14) the recovered pedestrian boxes
    that missed were mostly such tails: tracks kept alive 10-54 frames after their last
    detection (slow tracks live while in view, Sec. 3.2) stayed where the pedestrian had left or
    slid along a structure, with the structure's (static) points in the box.
    """
    if len(tracks) == 0 or cfg.recovery_tail == "keep":
        return tracks
    from .backward import observed_velocity

    t = tracks.row_track
    _, hi = _detection_bounds(tracks)
    tail = tracks.frame_index > hi[t]
    if cfg.recovery_tail == "cut":
        bad = tail
    else:
        u, known = observed_velocity(tracks, times, cfg.backward_motion_window,
                                     cfg.backward_motion_min_span, at_end=True)
        tol = cfg.backward_motion_tolerance + cfg.backward_motion_rel_tolerance * np.linalg.norm(
            u[:, :2], axis=1)
        dv = np.linalg.norm(tracks.velocity[:, :2] - u[t, :2], axis=1)  # (R,)
        bad = tail & ((known[t] & (dv > tol[t])) | (tracks.object_point_counts() == 0))
    first_bad = np.full(tracks.num_tracks, np.iinfo(np.int64).max)
    np.minimum.at(first_bad, t[bad], tracks.frame_index[bad])
    keep = tracks.frame_index < first_bad[t]
    return tracks if keep.all() else tracks.rows(keep)
