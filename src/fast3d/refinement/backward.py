"""Backward completion (FAST3D, Sec. 3.3, "Backward Completion", Fig. 3b).

Tracking by detection starts tracks late when the first detections are missing. From each
track's first box we step back in time with the scene flow reversed:

- the points of frame ``n`` whose flow carries them into the box at ``n + 1`` are the object's
  points at ``n``; their mean flow ``v`` gives the box at ``n``: centre ``- v`` (size and heading
  kept);
- we continue while the flow stays consistent (the tracker's velocity and direction gates,
  Sec. 3.2, step to step and, by default, against the track's own velocity at its first box, so
  that a slow drift onto a static structure cannot pass gate by gate), the predicted box holds points in its upper 70 % (so ground points do not count),
  it stays in the field of view, and (not in the paper) it does not run into another track's box;
- (not in the paper, ``RefinementConfig.backward_motion_check``) the mean flow of the box's points
  agrees with the velocity the track's own first detections show (their least-squares slope over
  the first second): a pedestrian walking along a wall has a box full of the wall's points, whose
  flow (~0 m/s) passes the gates step by step and the point test forever, while its detections
  move at walking speed.

All tracks step back together, one frame at a time, from the end of the sequence to its start.
"""

from __future__ import annotations

import numpy as np

from ..errors import Fast3DError
from ..geometry import invert, iou_bev, point_indices_in_boxes, transform_boxes
from ..records import Flow, Frame
from ..tracking.motion import frame_dt, gate_velocity, in_fov, mean_flow, near_boxes, upper_mask
from ..tracking.trackset import TrackSet
from .config import RefinementConfig
from .recovery import _first_rows


def _blocked(cand: np.ndarray, cand_ids: np.ndarray, others: np.ndarray, other_ids: np.ndarray,
             thr: float) -> np.ndarray:
    """``bool (C,)``: candidate boxes overlapping (BEV IoU > thr) a box of a different track."""
    if cand.shape[0] == 0 or others.shape[0] == 0:
        return np.zeros(cand.shape[0], bool)
    iou = iou_bev(cand, others)  # (C, O)
    iou[cand_ids[:, None] == other_ids[None, :]] = 0.0
    return (iou > thr).any(axis=1)


def observed_velocity(tracks: TrackSet, times: np.ndarray, window: float, min_span: float,
                      at_end: bool = False):
    """The velocity the detections show at the start (or, with ``at_end``, the end) of each
    track: the least-squares slope of the detection centres (``det_boxes``) against time over
    the detections within ``window`` seconds of the track's first (last) detection.

    Returns:
        ``velocity (T, 3)`` m/s (world frame) and ``known (T,)``: at least two detections
        spanning ``min_span`` seconds or more.
    """
    n = tracks.num_tracks
    det = np.flatnonzero(tracks.is_detection)
    t_row = times[tracks.frame_index[det]]  # (D,)
    if at_end:
        t_row = -t_row  # time backwards from the end; the slope's sign is fixed below
    g = tracks.row_track[det]
    t0 = np.full(n, np.inf)
    np.minimum.at(t0, g, t_row)
    use = t_row - t0[g] <= window
    det, t_row, g = det[use], t_row[use], g[use]
    cnt = np.bincount(g, minlength=n).astype(float)
    span = np.zeros(n)
    np.maximum.at(span, g, t_row - t0[g])
    known = (cnt >= 2) & (span >= min_span)
    c = np.maximum(cnt, 1)
    tm = np.bincount(g, weights=t_row, minlength=n) / c  # (T,)
    dt = t_row - tm[g]
    sxx = np.bincount(g, weights=dt * dt, minlength=n)
    xyz = tracks.det_boxes[det, :3]
    xm = np.stack([np.bincount(g, weights=xyz[:, d], minlength=n) for d in range(3)], 1) / c[:, None]
    sxy = np.stack([np.bincount(g, weights=dt * (xyz[:, d] - xm[g, d]), minlength=n)
                    for d in range(3)], 1)  # (T, 3)
    vel = np.where(known[:, None], sxy / np.where(sxx > 0, sxx, 1.0)[:, None], 0.0)
    return (-vel if at_end else vel), known


def backward_complete(tracks: TrackSet, frames: list[Frame], flows: list[Flow | None],
                      cfg: RefinementConfig = RefinementConfig()) -> TrackSet:
    """Extend every track backwards in time. Returns the tracks with the new rows added
    (``origin = 2``, ``is_detection = False``)."""
    from .refine import frame_times

    m = cfg.motion
    n = tracks.num_tracks
    if n == 0 or len(frames) < 2:
        return tracks
    if cfg.backward_motion_check:  # the motion the track's own detections show
        obs_vel, obs_known = observed_velocity(tracks, frame_times(frames, m.default_dt),
                                               cfg.backward_motion_window,
                                               cfg.backward_motion_min_span)
        obs_tol = (cfg.backward_motion_tolerance
                   + cfg.backward_motion_rel_tolerance * np.linalg.norm(obs_vel[:, :2], axis=1))
    t = tracks.row_track
    first = _first_rows(t, np.arange(len(tracks)), n)
    second = np.where((first + 1 < len(tracks)) & (t[np.minimum(first + 1, len(tracks) - 1)] ==
                                                   np.arange(n)), first + 1, first)
    start_frame = tracks.frame_index[first]
    cur = tracks.boxes[first].copy()  # (T, 7)
    vel = tracks.velocity[second].astype(np.float64)  # velocity that moved the first box onwards
    ref_vel = vel.copy()
    alive = start_frame > 0
    steps = np.zeros(n, np.int64)
    frame_order = np.argsort(tracks.frame_index, kind="stable")
    fbounds = np.searchsorted(tracks.frame_index[frame_order], np.arange(len(frames) + 1))
    new_rows: list[tuple] = []
    for fi in range(int(start_frame.max()) - 1, -1, -1):
        act = np.flatnonzero(alive & (start_frame > fi))
        if cfg.backward_max_frames is not None:
            act = act[steps[act] < cfg.backward_max_frames]
        if act.size == 0:
            continue
        frame, f = frames[fi], flows[fi] if fi < len(flows) else None
        if f is None:
            alive[act] = False
            continue
        if len(f) != len(frame.points):
            raise Fast3DError(f"flow {f.frame_id!r} has {len(f)} vectors for {len(frame.points)} points")
        inv = invert(frame.pose)
        # frame fi's points carried by their flow to fi + 1, in frame fi's sensor coordinates
        # (only points that can reach the boxes: within max_flow_m of their bounding rectangle)
        cur_s = transform_boxes(cur[act], inv)
        near = near_boxes(frame.points, cur_s, cfg.backward_max_flow_m)
        warped = frame.xyz[near].astype(np.float64) + f.flow[near].astype(np.float64) @ inv[:3, :3].T
        ptr, idx = point_indices_in_boxes(warped, cur_s)
        idx = near[idx]
        disp, has = mean_flow(f, len(frame.points), ptr, idx, ignore_ground=m.ignore_ground_flow)
        dt = frame_dt(frames, flows, fi, m.default_dt)
        v, accepted = gate_velocity(disp / dt, has, vel[act], np.ones(act.size, bool),
                                    m.max_velocity_change, m.max_flow_direction_change_deg,
                                    m.moving_speed)
        if cfg.backward_gate_reference:  # also within the gates of the track's own velocity
            _, ref_ok = gate_velocity(v, np.ones(act.size, bool), ref_vel[act],
                                      np.ones(act.size, bool), m.max_velocity_change,
                                      m.max_flow_direction_change_deg, m.moving_speed)
            accepted &= ref_ok
        pred = cur[act].copy()
        pred[:, :3] -= v * dt
        bs = transform_boxes(pred, inv)  # moved by <= max_flow_m: their points are in `near`
        ptr2, idx2 = point_indices_in_boxes(frame.points[near], bs)
        idx2 = near[idx2]
        upper = upper_mask(frame.points[idx2, 2], ptr2, bs, cfg.backward_upper_fraction)
        box_of = np.repeat(np.arange(act.size), np.diff(ptr2))
        n_upper = np.bincount(box_of[upper], minlength=act.size)
        obj = upper if f.is_ground is None else upper & ~f.is_ground[idx2]
        n_obj = np.bincount(box_of[obj], minlength=act.size)  # the rows' object_points
        existing = frame_order[fbounds[fi]:fbounds[fi + 1]]
        blocked = _blocked(pred, tracks.ids[act], tracks.boxes[existing], tracks.track_id[existing],
                           cfg.backward_stop_iou)
        ok = ((accepted | (~has & (not cfg.backward_gate_reference))) & (n_upper >= cfg.backward_min_points) & ~blocked
              & in_fov(bs, m.fov_deg, m.max_range))
        if cfg.backward_motion_check:  # the box's points must move as the track's detections do
            dv = np.linalg.norm(v[:, :2] - obs_vel[act, :2], axis=1)
            ok &= ~obs_known[act] | (dv <= obs_tol[act])
        alive[act[~ok]] = False
        a = act[ok]
        cur[a], vel[a] = pred[ok], v[ok]
        steps[a] += 1
        if a.size:
            new_rows.append((tracks.ids[a], np.full(a.size, fi), pred[ok], tracks.scores[first[a]],
                             np.diff(ptr2)[ok], v[ok], n_obj[ok]))
    if not new_rows:
        return tracks
    ids, fr, bx, sc, npts, vv, nobj = (np.concatenate([r[j] for r in new_rows]) for j in range(7))
    k = ids.size
    return TrackSet(np.concatenate([tracks.track_id, ids]), np.concatenate([tracks.frame_index, fr]),
                    np.concatenate([tracks.boxes, bx]), np.concatenate([tracks.scores, sc]),
                    np.concatenate([tracks.is_detection, np.zeros(k, bool)]),
                    np.concatenate([tracks.num_points, npts]),
                    np.concatenate([tracks.det_boxes, bx]),
                    np.concatenate([tracks.det_num_points, np.full(k, -1)]),
                    np.concatenate([tracks.velocity, vv]),
                    np.concatenate([tracks.origin, np.full(k, 2, np.int8)]),
                    tracks.ids, tracks.classes, tracks.num_frames,
                    np.concatenate([tracks.object_points, nobj]))
