"""AB3DMOT-style constant-velocity 3-D Kalman tracker: the hand-crafted-motion baseline.

FAST3D (Sec. 3.2) replaces the hand-crafted motion model of standard multi-target trackers such
as AB3DMOT (Weng et al. 2020) by scene flow. This module is that standard tracker, used as the
baseline standing in for the probabilistic-tracking approach the paper compares against
(DREAMING, Table 3): its tracks are handed to the *same* refinement as the flow-aware tracker's.

State (AB3DMOT): ``[x, y, z, yaw, l, w, h, vx, vy, vz]`` in the world frame, constant-velocity
prediction over the time between frames, measurement ``[x, y, z, yaw, l, w, h]``. Association:
Hungarian on the 3-D IoU of predicted tracks and detections of the same class. Life cycle:
a track is born on every unmatched detection, reported once it has ``min_hits`` hits (or in the
sequence's first frames), and dies after ``max_age`` frames without a match; the coasted states
between two hits are kept (they fill detection gaps, as the flow tracker's propagation does),
the trailing ones after the last hit are dropped.

The core, :func:`track_kalman`, is pure: detections in, :class:`KalmanTracks` out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..geometry import iou_3d, wrap_yaw
from ..records import Boxes


@dataclass(frozen=True)
class KalmanTrackerConfig:
    """AB3DMOT's settings (Weng et al. 2020, official KITTI configuration)."""

    iou_threshold: float = 0.01
    """minimum 3-D IoU (unitless) of a detection and a predicted track to match (AB3DMOT: 0.01)"""
    min_hits: int = 3
    """hits (frames) before a track is reported (AB3DMOT: 3)"""
    max_age: int = 2
    """frames a track survives without a match (AB3DMOT: 2)"""
    init_position_var: float = 10.0
    """initial variance of the measured state entries, m^2 / rad^2 (AB3DMOT: 10)"""
    init_velocity_var: float = 1e4
    """initial variance of the unobserved velocity, (m/s)^2 (AB3DMOT: 10 * 1000)"""
    process_velocity_var: float = 0.01
    """process noise on the velocity per step, (m/s)^2 (AB3DMOT: 0.01)"""
    process_state_var: float = 1.0
    """process noise on the measured entries per step, m^2 (AB3DMOT: 1)"""
    measurement_var: float = 1.0
    """measurement noise, m^2 / rad^2 (AB3DMOT: identity)"""

    def __post_init__(self) -> None:
        if not 0.0 <= self.iou_threshold < 1.0:
            raise ValueError(f"iou_threshold must be in [0, 1), got {self.iou_threshold}")
        if self.min_hits < 1 or self.max_age < 0:
            raise ValueError("min_hits must be >= 1 and max_age >= 0")


@dataclass(frozen=True, eq=False)
class KalmanTracks:
    """Output of :func:`track_kalman`, one row per (track, frame) state, world frame.

    Attributes:
        track_id: ``int64 (R,)``; frame_index: ``int64 (R,)``.
        boxes: ``float64 (R, 7)`` filtered state (updated where a detection matched, predicted
            where the track coasted).
        scores: ``float32 (R,)`` the track's mean matched detection score.
        is_detection: ``bool (R,)`` a detection updated the state in that frame.
        det_boxes: ``float64 (R, 7)`` the matched detection (the state where none).
        det_num_points: ``int32 (R,)`` points of the matched detection, ``-1`` where none.
        velocity: ``float32 (R, 3)`` m/s, the filter's velocity estimate.
        classes: ``str (R,)`` class of each row's track.
        num_frames: frames of the sequence.
    """

    track_id: np.ndarray
    frame_index: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray
    is_detection: np.ndarray
    det_boxes: np.ndarray
    det_num_points: np.ndarray
    velocity: np.ndarray
    classes: np.ndarray
    num_frames: int

    @property
    def num_tracks(self) -> int:
        return int(np.unique(self.track_id).size)

    def per_frame(self) -> list[Boxes]:
        """Track states as per-frame world-frame :class:`Boxes` (``track_ids`` set)."""
        out = []
        for f in range(self.num_frames):
            m = self.frame_index == f
            out.append(Boxes(self.boxes[m], self.classes[m], self.scores[m], self.track_id[m],
                             self.det_num_points[m], frame="world"))
        return out

    def hits(self) -> list[np.ndarray]:
        """``bool`` per row of :meth:`per_frame`: observed (True) or coasted (False)."""
        return [self.is_detection[self.frame_index == f] for f in range(self.num_frames)]

    def to_trackset(self, frames=None, flows=None, upper_fraction: float | None = None):
        """The same tracks as a :class:`fast3d.tracking.trackset.TrackSet`, the flow tracker's
        output record, so they can go through the same refinement (Sec. 3.3).

        With ``frames`` (the sequence's :class:`~fast3d.records.Frame` list) the point counts are
        filled exactly as the flow tracker fills them (same points-in-boxes query): ``num_points``
        (points inside each state box), ``det_num_points`` (inside each matched detection) and
        ``object_points`` (points in the upper ``upper_fraction`` of each state box not flagged
        ground by ``flows[i].is_ground``; default the tracker's
        :attr:`~fast3d.tracking.config.TrackerConfig.termination_upper_fraction`). Without
        ``frames`` the detections' own counts are used and ``object_points`` stays unknown
        (``-1``).
        """
        from ..tracking.config import TrackerConfig
        from ..tracking.motion import count_object_points, points_in_world_boxes
        from ..tracking.trackset import TrackSet

        if upper_fraction is None:
            upper_fraction = TrackerConfig().termination_upper_fraction
        npts = np.where(self.is_detection, self.det_num_points, 0).astype(np.int32)
        det_npts = self.det_num_points.copy()
        obj = None
        if frames is not None:
            if len(frames) != self.num_frames:
                raise ValueError(f"{len(frames)} frames for tracks of {self.num_frames} frames")
            obj = np.full(len(self.track_id), -1, np.int64)
            for f, fr in enumerate(frames):
                rows = np.flatnonzero(self.frame_index == f)
                if rows.size == 0:
                    continue
                dr = rows[self.is_detection[rows]]
                indptr, idx, bs = points_in_world_boxes(
                    fr, np.concatenate([self.boxes[rows], self.det_boxes[dr]]))
                cnt = np.diff(indptr)
                npts[rows] = cnt[:rows.size]
                det_npts[dr] = cnt[rows.size:]
                flow = flows[f] if flows is not None and f < len(flows) else None
                obj[rows] = count_object_points(fr, flow, idx[:indptr[rows.size]],
                                                indptr[:rows.size + 1], bs[:rows.size],
                                                upper_fraction)
        ids, first = np.unique(self.track_id, return_index=True)
        return TrackSet(self.track_id, self.frame_index, self.boxes, self.scores,
                        self.is_detection, npts, self.det_boxes, det_npts,
                        self.velocity, np.zeros(len(self.track_id), np.int8), ids,
                        self.classes[first], self.num_frames, obj)


_N = 10  # state size
_H = np.hstack([np.eye(7), np.zeros((7, 3))])  # (7, 10) measurement model


def _to_state_order(boxes: np.ndarray) -> np.ndarray:
    """``[x, y, z, l, w, h, yaw]`` -> measurement ``[x, y, z, yaw, l, w, h]`` (N, 7)."""
    return boxes[:, [0, 1, 2, 6, 3, 4, 5]]


def _to_box_order(z: np.ndarray) -> np.ndarray:
    out = z[:, [0, 1, 2, 4, 5, 6, 3]].copy()
    out[:, 3:6] = np.maximum(out[:, 3:6], 1e-2)
    out[:, 6] = wrap_yaw(out[:, 6])
    return out


class _Track:
    __slots__ = ("tid", "cls", "x", "P", "hits", "age_since_hit", "states", "score_sum",
                 "n_scores", "born")

    def __init__(self, tid, cls, z, score, frame, cfg):
        self.tid, self.cls, self.born = tid, cls, frame
        self.x = np.concatenate([z, np.zeros(3)])
        self.P = np.diag([cfg.init_position_var] * 7 + [cfg.init_velocity_var] * 3)
        self.hits, self.age_since_hit = 1, 0
        self.score_sum, self.n_scores = float(score), 1
        self.states: list[tuple] = []  # (frame, state box7, hit, npts, det box7, velocity)


def _predict(t: _Track, dt: float, cfg: KalmanTrackerConfig) -> None:
    F = np.eye(_N)
    F[0, 7] = F[1, 8] = F[2, 9] = dt
    Q = np.diag([cfg.process_state_var] * 7 + [cfg.process_velocity_var] * 3)
    t.x = F @ t.x
    t.x[3] = wrap_yaw(t.x[3])
    t.P = F @ t.P @ F.T + Q


def _update(t: _Track, z: np.ndarray, cfg: KalmanTrackerConfig) -> None:
    z = z.copy()
    # AB3DMOT orientation correction: bring the measured yaw within 90 deg of the state's
    d = float(wrap_yaw(z[3] - t.x[3]))
    if abs(d) > np.pi / 2:
        z[3] = wrap_yaw(z[3] + np.pi)
        d = float(wrap_yaw(z[3] - t.x[3]))
    y = z - _H @ t.x
    y[3] = d
    S = _H @ t.P @ _H.T + cfg.measurement_var * np.eye(7)
    K = t.P @ _H.T @ np.linalg.inv(S)  # (10, 7)
    t.x = t.x + K @ y
    t.x[3] = wrap_yaw(t.x[3])
    t.P = (np.eye(_N) - K @ _H) @ t.P


def _associate(pred: np.ndarray, pred_cls: np.ndarray, det: np.ndarray, det_cls: np.ndarray,
               thr: float) -> list[tuple[int, int]]:
    if len(pred) == 0 or len(det) == 0:
        return []
    iou = iou_3d(pred, det)  # (T, D)
    iou[pred_cls[:, None] != det_cls[None, :]] = 0.0
    rows, cols = linear_sum_assignment(-iou)
    return [(int(r), int(c)) for r, c in zip(rows, cols) if iou[r, c] > thr]


def track_kalman(detections: list[Boxes], timestamps, cfg: KalmanTrackerConfig | None = None
                 ) -> KalmanTracks:
    """Track detections of one sequence with constant-velocity Kalman filters.

    Args:
        detections: per-frame detections in the **world** frame (``Boxes.frame == "world"``).
        timestamps: ``(F,)`` seconds of each frame, increasing.
        cfg: tracker settings.
    Returns:
        :class:`KalmanTracks` with ``F`` entries, world frame.
    """
    cfg = cfg or KalmanTrackerConfig()
    ts = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    if len(ts) != len(detections):
        raise ValueError(f"{len(detections)} frames of detections but {len(ts)} timestamps")
    if len(ts) > 1 and not np.all(np.diff(ts) > 0):
        raise ValueError("timestamps must be strictly increasing")
    for b in detections:
        if len(b) and b.frame != "world":
            raise ValueError(f"detections must be in the world frame, got {b.frame!r}")
    alive: list[_Track] = []
    finished: list[_Track] = []
    next_id = 0
    for n, det in enumerate(detections):
        dt = float(ts[n] - ts[n - 1]) if n else 0.0
        for t in alive:
            _predict(t, dt, cfg)
        pred = _to_box_order(np.stack([t.x[:7] for t in alive])) if alive else np.zeros((0, 7))
        pcls = np.array([t.cls for t in alive], dtype="<U10")
        pairs = _associate(pred, pcls, det.boxes, det.classes, cfg.iou_threshold)
        z_all = _to_state_order(det.boxes)
        matched_t, matched_d = {r for r, _ in pairs}, {c for _, c in pairs}
        for r, c in pairs:
            t = alive[r]
            _update(t, z_all[c], cfg)
            t.hits += 1
            t.age_since_hit = 0
            t.score_sum += float(det.scores[c])
            t.n_scores += 1
            t.states.append((n, _to_box_order(t.x[None, :7])[0], True, int(det.num_points[c]),
                             det.boxes[c].copy(), t.x[7:].copy()))
        for r, t in enumerate(alive):
            if r not in matched_t:
                t.age_since_hit += 1
                box = _to_box_order(t.x[None, :7])[0]
                t.states.append((n, box, False, -1, box, t.x[7:].copy()))
        for c in range(len(det)):
            if c not in matched_d:
                t = _Track(next_id, str(det.classes[c]), z_all[c], det.scores[c], n, cfg)
                t.states.append((n, det.boxes[c].copy(), True, int(det.num_points[c]),
                                 det.boxes[c].copy(), np.zeros(3)))
                alive.append(t)
                next_id += 1
        keep = []
        for t in alive:
            (finished if t.age_since_hit > cfg.max_age else keep).append(t)
        alive = keep
    finished.extend(alive)
    return _collect(finished, len(detections), cfg)


def _collect(tracks: list[_Track], num_frames: int, cfg: KalmanTrackerConfig) -> KalmanTracks:
    rows = []
    for t in tracks:
        if t.hits < cfg.min_hits and t.born >= cfg.min_hits:
            continue  # never confirmed (AB3DMOT reports young tracks only at the sequence start)
        last_hit = max(i for i, s in enumerate(t.states) if s[2])
        score = t.score_sum / t.n_scores
        rows.extend((t.tid, t.cls, score) + s for s in t.states[:last_hit + 1])
    rows.sort(key=lambda r: (r[0], r[3]))
    if not rows:
        z7 = np.zeros((0, 7))
        return KalmanTracks(np.zeros(0, np.int64), np.zeros(0, np.int64), z7,
                            np.zeros(0, np.float32), np.zeros(0, bool), z7, np.zeros(0, np.int32),
                            np.zeros((0, 3), np.float32), np.zeros(0, "<U10"), num_frames)
    col = list(zip(*rows))  # tid, cls, score, frame, box, hit, npts, det_box, velocity
    return KalmanTracks(np.array(col[0], np.int64), np.array(col[3], np.int64),
                        np.stack(col[4]), np.array(col[2], np.float32), np.array(col[5], bool),
                        np.stack(col[7]), np.array(col[6], np.int32),
                        np.stack(col[8]).astype(np.float32), np.array(col[1], "<U10"), num_frames)
