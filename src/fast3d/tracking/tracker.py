"""The flow-aware tracker of FAST3D (Sec. 3.2): tracking by detection with scene-flow prediction.

For each frame ``n`` (all in the world frame):

1. every active track's *mean flow* is the average flow of the points of frame ``n-1`` inside its
   box; the flow outlier gate keeps the previous estimate when the velocity changes by more than
   1.5 m/s or its direction by more than 30 deg (a standing track starts moving when two
   consecutive estimates agree, :attr:`TrackerConfig.confirm_motion_change`; not in the paper);
2. predicted centre = previous centre + mean flow (size and heading are kept);
3. detections are assigned to predictions by the Hungarian algorithm on IoU (> 0);
4. assigned pairs: ``x = (c_t * x_pred + c_d * b) / (c_t + c_d)``, ``c_t <- (c_t^2 + c_d^2) /
   (c_t + c_d)``; the heading only moves if the detection's differs by < 30 deg;
5. every unassigned detection starts a track with the detection's confidence;
6. moving tracks (> 0.8 m/s) end when no point of frame ``n`` lies in their box (unless a
   detection was assigned this frame; ground points and the bottom 30 % of the box do not count,
   see :attr:`TrackerConfig.termination_upper_fraction`); every track ends when it leaves the
   field of view.

All tracks of a frame are handled at once: one points-in-boxes call per frame serves the
termination test, the detections' point counts and the next frame's mean flow.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..errors import Fast3DError
from ..geometry import iou_3d, iou_bev, wrap_yaw, yaw_difference
from ..records import Boxes, Flow, Frame
from .config import TrackerConfig
from .motion import (confirm_velocity, count_object_points, frame_dt, gate_velocity, in_fov,
                     mean_flow, points_in_world_boxes, upper_mask)
from .threads import single_threaded
from .trackset import TrackSet

_IOU = {"bev": iou_bev, "3d": iou_3d}


def _check_inputs(frames, detections_world, flows) -> None:
    if len(detections_world) != len(frames):
        raise Fast3DError(f"{len(detections_world)} detection sets for {len(frames)} frames")
    if len(flows) not in (len(frames), len(frames) - 1) and len(frames):
        raise Fast3DError(f"{len(flows)} flows for {len(frames)} frames (need one per frame or "
                         "one per frame pair)")
    for i, d in enumerate(detections_world):
        if len(d) and d.frame != "world":
            raise Fast3DError(f"detections of frame {i} are in the {d.frame} frame; the tracker "
                             "needs world-frame boxes")


def associate(pred: np.ndarray, pred_cls: np.ndarray, det: Boxes, cfg: TrackerConfig):
    """Hungarian assignment on IoU. Returns ``(track_index, det_index)`` of pairs with
    IoU > ``cfg.min_iou`` (and equal classes when ``cfg.class_aware``)."""
    if pred.shape[0] == 0 or len(det) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    iou = _IOU[cfg.association_iou](pred, det.boxes)  # (K, M)
    if cfg.class_aware:
        iou[pred_cls[:, None] != det.classes[None, :]] = 0.0
    r, c = linear_sum_assignment(-iou)
    ok = iou[r, c] > cfg.min_iou
    return r[ok].astype(np.int64), c[ok].astype(np.int64)


def weighted_update(pred: np.ndarray, conf: np.ndarray, det: np.ndarray, det_conf: np.ndarray,
                    max_heading_change_deg: float):
    """The confidence-weighted state and confidence update of Sec. 3.2 (``(P, 7)`` pairs)."""
    ct = conf.astype(np.float64)[:, None]
    cd = det_conf.astype(np.float64)[:, None]
    new = pred.copy()
    new[:, :6] = (ct * pred[:, :6] + cd * det[:, :6]) / (ct + cd)
    dyaw = yaw_difference(det[:, 6], pred[:, 6])
    turn = np.abs(dyaw) < np.radians(max_heading_change_deg)
    new[:, 6] = np.where(turn, wrap_yaw(pred[:, 6] + (cd[:, 0] / (ct[:, 0] + cd[:, 0])) * dyaw),
                         pred[:, 6])
    new_conf = (ct[:, 0] ** 2 + cd[:, 0] ** 2) / (ct[:, 0] + cd[:, 0])
    return new, new_conf


@single_threaded
def track_sequence(frames: list[Frame], detections_world: list[Boxes], flows: list[Flow | None],
                   cfg: TrackerConfig = TrackerConfig()) -> TrackSet:
    """Track the detections of one sequence with scene flow (Sec. 3.2).

    Args:
        frames: the sequence's frames (points in the sensor frame, sensor -> world poses).
        detections_world: per frame, the (thresholded) detections in the world frame.
        flows: per frame ``i``, the world-frame flow of frame ``i``'s points towards ``i + 1``
            (``None`` where unknown: the track keeps its previous velocity). Length ``len(frames)``
            or ``len(frames) - 1``.
        cfg: tracker configuration.
    Returns:
        the tracks, world frame, every row with ``origin = 0``; ``object_points`` holds the
        termination count (upper ``cfg.termination_upper_fraction`` of the box, no ground).
    """
    _check_inputs(frames, detections_world, flows)
    n = len(frames)
    rows: list[tuple] = []
    ids_all: list[np.ndarray] = []
    cls_all: list[np.ndarray] = []
    next_id = 0
    # active-track state
    ids = np.zeros(0, np.int64)
    cls = np.zeros(0, "<U10")
    boxes = np.zeros((0, 7))
    conf = np.zeros(0)
    vel = np.zeros((0, 3))
    has_vel = np.zeros(0, bool)
    pend = np.zeros((0, 3))  # rejected velocity estimates awaiting confirmation
    has_pend = np.zeros(0, bool)
    csr = (np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0, bool))
    for i in range(n):
        frame, det = frames[i], detections_world[i]
        if ids.size:  # 1-2. mean flow of the previous frame's points, gate, predict
            dt = frame_dt(frames, flows, i - 1, cfg.default_dt)
            f = flows[i - 1] if i - 1 < len(flows) else None
            disp, has = mean_flow(f, len(frames[i - 1].points), csr[0], csr[1], csr[2],
                                  cfg.ignore_ground_flow)
            new_vel, before = disp / dt, vel
            vel, took = gate_velocity(new_vel, has, vel, has_vel, cfg.max_velocity_change,
                                      cfg.max_flow_direction_change_deg, cfg.moving_speed)
            if cfg.confirm_motion_change:
                take, pend, has_pend = confirm_velocity(
                    new_vel, has, took, before, pend, has_pend, cfg.max_velocity_change,
                    cfg.max_flow_direction_change_deg, cfg.moving_speed)
                vel[take] = new_vel[take]
            has_vel = has_vel | has
            boxes = boxes.copy()
            boxes[:, :3] += vel * dt
        # 3-4. associate and update
        ti, di = associate(boxes, cls, det, cfg)
        assigned = np.full(ids.size, -1, np.int64)
        assigned[ti] = di
        if ti.size:
            boxes[ti], conf[ti] = weighted_update(boxes[ti], conf[ti], det.boxes[di],
                                                  det.scores[di], cfg.max_heading_change_deg)
        # 5. new tracks
        free = np.setdiff1d(np.arange(len(det)), di)
        k_new = free.size
        new_ids = np.arange(next_id, next_id + k_new, dtype=np.int64)
        next_id += k_new
        ids_all.append(new_ids)
        cls_all.append(det.classes[free])
        ids = np.concatenate([ids, new_ids])
        cls = np.concatenate([cls, det.classes[free]])
        boxes = np.concatenate([boxes, det.boxes[free]])
        conf = np.concatenate([conf, det.scores[free].astype(np.float64)])
        vel = np.concatenate([vel, np.zeros((k_new, 3))])
        has_vel = np.concatenate([has_vel, np.zeros(k_new, bool)])
        pend = np.concatenate([pend, np.zeros((k_new, 3))])
        has_pend = np.concatenate([has_pend, np.zeros(k_new, bool)])
        assigned = np.concatenate([assigned, free])
        k = ids.size
        # one points-in-boxes call: track boxes, then the detection boxes
        indptr, indices, bs = points_in_world_boxes(frame, np.concatenate([boxes, det.boxes]))
        counts = np.diff(indptr)
        det_np = np.where(det.num_points >= 0, det.num_points, counts[k:]) if len(det) else \
            np.zeros(0, np.int64)
        # 6. termination
        track_idx = indices[:indptr[k]]
        obj = count_object_points(frame, flows[i] if i < len(flows) else None, track_idx,
                             indptr[:k + 1], bs[:k], cfg.termination_upper_fraction)
        moving = has_vel & (np.linalg.norm(vel[:, :2], axis=1) > cfg.moving_speed)
        is_det = assigned >= 0
        alive = in_fov(bs[:k], cfg.fov_deg, cfg.max_range) & ~(moving & ~is_det & (obj == 0))
        a = np.flatnonzero(alive)
        dbox = boxes.copy()
        dbox[is_det] = det.boxes[assigned[is_det]]
        dnp = np.full(k, -1, np.int64)
        dnp[is_det] = det_np[assigned[is_det]]
        rows.append((ids[a], np.full(a.size, i), boxes[a], conf[a], is_det[a], counts[a],
                     dbox[a], dnp[a], vel[a], obj[a]))
        # keep survivors and their points for the next frame's mean flow
        ids, cls, boxes, conf, vel, has_vel = ids[a], cls[a], boxes[a], conf[a], vel[a], has_vel[a]
        pend, has_pend = pend[a], has_pend[a]
        box_of = np.repeat(np.arange(k), counts[:k])
        sel = alive[box_of]
        sub_ptr = np.concatenate([[0], np.cumsum(counts[a])])
        sub_idx = track_idx[sel]
        keep = upper_mask(frame.points[sub_idx, 2], sub_ptr, bs[a], cfg.flow_upper_fraction)
        csr = (sub_ptr, sub_idx, keep)
    if not rows or not sum(r[0].size for r in rows):
        return TrackSet.empty(n)
    cat = [np.concatenate([r[j] for r in rows]) for j in range(10)]
    all_ids = np.concatenate(ids_all)
    all_cls = np.concatenate(cls_all)
    used = np.isin(all_ids, cat[0])
    return TrackSet(*cat[:9], origin=np.zeros(cat[0].size, np.int8), ids=all_ids[used],
                    classes=all_cls[used], num_frames=n, object_points=cat[9])
