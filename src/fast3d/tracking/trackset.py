"""``TrackSet``: the tracks of one sequence, struct of arrays (FAST3D, Sec. 3.2-3.3).

One row per (track, frame) box, sorted by ``(track_id, frame_index)``, plus per-track arrays
(``ids``, ``classes``). Boxes are in the world frame. Rows carry where they came from
(:data:`ORIGINS`) so the refinement stages and the quality report can tell what each step added.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..geometry import invert, transform_boxes
from ..records import Boxes, CLASS_NAMES, RecordError

#: row origin codes: 0 = forward tracker, 1 = recovered by flow consistency, 2 = backward completion
ORIGINS: tuple[str, ...] = ("tracker", "recovered", "backward")


def _arr(a, dtype, shape_tail=()):
    out = np.ascontiguousarray(a, dtype=dtype)
    if out.size == 0:
        out = out.reshape((0,) + shape_tail)
    return out


@dataclass(frozen=True, eq=False)
class TrackSet:
    """Tracks of one sequence.

    Row attributes (``R`` rows, one per box):
        track_id: ``int64 (R,)`` id of the row's track (a value of ``ids``).
        frame_index: ``int64 (R,)`` frame of the box.
        boxes: ``float64 (R, 7)`` track state (box) in the world frame.
        scores: ``float32 (R,)`` track confidence at that frame.
        is_detection: ``bool (R,)`` a detection was assigned to the track at that frame.
        num_points: ``int32 (R,)`` LiDAR points of that frame inside ``boxes``.
        det_boxes: ``float64 (R, 7)`` the assigned detection (world); equals ``boxes`` elsewhere.
        det_num_points: ``int32 (R,)`` points inside the assigned detection, ``-1`` elsewhere.
        velocity: ``float32 (R, 3)`` m/s, world frame, the track's accepted flow velocity at
            that frame (the one that moved it there from the previous frame; zero on the first
            box of a tracker track).
        origin: ``int8 (R,)`` index into :data:`ORIGINS`.
        object_points: ``int32 (R,)`` points of that frame inside ``boxes`` that count as the
            object's: not flagged ground (``Flow.is_ground``) and in the upper 70 % of the box
            (the tracker's termination count, :attr:`TrackerConfig.termination_upper_fraction`;
            backward rows use ``RefinementConfig.backward_upper_fraction``). ``-1`` where unknown
            (the default for track sets built without it, e.g. the Kalman baseline's): users
            then fall back to ``num_points`` (:meth:`object_point_counts`).
    Per-track attributes (``T`` tracks):
        ids: ``int64 (T,)`` track ids, ascending, unique.
        classes: ``str (T,)`` class of each track.
    num_frames: frames in the sequence.
    """

    track_id: np.ndarray
    frame_index: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray
    is_detection: np.ndarray
    num_points: np.ndarray
    det_boxes: np.ndarray
    det_num_points: np.ndarray
    velocity: np.ndarray
    origin: np.ndarray
    ids: np.ndarray
    classes: np.ndarray
    num_frames: int
    object_points: np.ndarray | None = None  # last, with a default: positional callers keep working

    def __post_init__(self) -> None:
        tid = _arr(self.track_id, np.int64)
        r = tid.shape[0]
        fields = dict(track_id=tid, frame_index=_arr(self.frame_index, np.int64),
                      boxes=_arr(self.boxes, np.float64, (7,)), scores=_arr(self.scores, np.float32),
                      is_detection=_arr(self.is_detection, bool),
                      num_points=_arr(self.num_points, np.int32),
                      det_boxes=_arr(self.det_boxes, np.float64, (7,)),
                      det_num_points=_arr(self.det_num_points, np.int32),
                      velocity=_arr(self.velocity, np.float32, (3,)), origin=_arr(self.origin, np.int8),
                      object_points=(np.full(r, -1, np.int32) if self.object_points is None
                                     else _arr(self.object_points, np.int32)))
        for name, a in fields.items():
            if a.shape[0] != r:
                raise RecordError(f"TrackSet.{name} has {a.shape[0]} rows, expected {r}")
        for name in ("boxes", "det_boxes"):
            if fields[name].shape != (r, 7):
                raise RecordError(f"TrackSet.{name} must be ({r}, 7), got {fields[name].shape}")
        ids = _arr(self.ids, np.int64)
        cls = np.asarray(self.classes, dtype="<U10").reshape(-1)
        if cls.shape != ids.shape:
            raise RecordError(f"TrackSet.classes must be {ids.shape}, got {cls.shape}")
        if ids.size and np.any(np.diff(ids) <= 0):
            raise RecordError("TrackSet.ids must be ascending and unique")
        if set(cls.tolist()) - set(CLASS_NAMES):
            raise RecordError(f"TrackSet.classes has unknown names {sorted(set(cls) - set(CLASS_NAMES))}")
        if r and not np.isin(tid, ids).all():
            raise RecordError("TrackSet.track_id has ids missing from TrackSet.ids")
        if r:
            order = np.lexsort((fields["frame_index"], tid))
            if np.any(order != np.arange(r)):
                fields = {k: v[order] for k, v in fields.items()}
        for k, v in fields.items():
            v.setflags(write=False)
            object.__setattr__(self, k, v)
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "classes", cls)
        object.__setattr__(self, "num_frames", int(self.num_frames))

    # ---------------------------------------------------------------- construction / selection
    @classmethod
    def empty(cls, num_frames: int) -> "TrackSet":
        z7 = np.zeros((0, 7))
        return cls(np.zeros(0, np.int64), np.zeros(0, np.int64), z7, np.zeros(0), np.zeros(0, bool),
                   np.zeros(0), z7, np.zeros(0), np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64),
                   np.zeros(0, "<U10"), num_frames)

    ROW_FIELDS = ("track_id", "frame_index", "boxes", "scores", "is_detection", "num_points",
                  "det_boxes", "det_num_points", "velocity", "origin", "object_points")

    def __len__(self) -> int:
        return self.track_id.shape[0]

    @property
    def num_tracks(self) -> int:
        return self.ids.shape[0]

    def object_point_counts(self) -> np.ndarray:
        """``int64 (R,)`` ``object_points`` where known, ``num_points`` where it is ``-1``."""
        op = self.object_points.astype(np.int64)
        return np.where(op >= 0, op, self.num_points.astype(np.int64))

    @property
    def row_track(self) -> np.ndarray:
        """``int64 (R,)`` position in ``ids`` of each row's track."""
        return np.searchsorted(self.ids, self.track_id)

    @property
    def row_classes(self) -> np.ndarray:
        """``str (R,)`` class of each row."""
        return self.classes[self.row_track]

    def rows(self, index) -> "TrackSet":
        """Keep rows (mask or indices); per-track arrays are kept for tracks that still have rows."""
        kw = {k: getattr(self, k)[index] for k in self.ROW_FIELDS}
        keep = np.isin(self.ids, kw["track_id"])
        return TrackSet(**kw, ids=self.ids[keep], classes=self.classes[keep], num_frames=self.num_frames)

    def select_tracks(self, track_mask: np.ndarray) -> "TrackSet":
        """Keep whole tracks by a ``bool (T,)`` mask over ``ids``."""
        return self.rows(np.asarray(track_mask, bool)[self.row_track])

    def with_rows(self, **changes) -> "TrackSet":
        """A copy with row arrays replaced (same rows)."""
        return replace(self, **changes)

    @staticmethod
    def concatenate(parts: "list[TrackSet]") -> "TrackSet":
        """Join track sets of one sequence with disjoint track ids."""
        parts = [p for p in parts]
        if not parts:
            raise RecordError("TrackSet.concatenate needs at least one part")
        ids = np.concatenate([p.ids for p in parts])
        cls = np.concatenate([p.classes for p in parts])
        order = np.argsort(ids, kind="stable")
        if ids.size and np.any(np.diff(ids[order]) == 0):
            raise RecordError("TrackSet.concatenate: track ids overlap")
        kw = {k: np.concatenate([getattr(p, k) for p in parts]) for k in TrackSet.ROW_FIELDS}
        return TrackSet(**kw, ids=ids[order], classes=cls[order], num_frames=parts[0].num_frames)

    # ---------------------------------------------------------------- per-track summaries
    def track_bounds(self) -> np.ndarray:
        """``int64 (T + 1,)`` row offsets: rows of track ``k`` are ``bounds[k]:bounds[k + 1]``."""
        return np.searchsorted(self.track_id, np.concatenate([self.ids, [np.iinfo(np.int64).max]]))

    def per_track_count(self, row_mask=None) -> np.ndarray:
        """``int64 (T,)`` rows per track (optionally only rows where ``row_mask``)."""
        w = None if row_mask is None else np.asarray(row_mask, np.float64)
        return np.bincount(self.row_track, weights=w, minlength=self.num_tracks).astype(np.int64)

    def detection_speed(self, times: np.ndarray) -> np.ndarray:
        """``float64 (T,)`` m/s: BEV distance from each track's first to its last detection over
        the time between them (``times`` per frame, s); NaN with no detection or no time span."""
        n, t, det = self.num_tracks, self.row_track, self.is_detection
        rows = np.flatnonzero(det)  # rows are sorted by (track, frame)
        first, last = np.full(n, -1), np.full(n, -1)
        g, i_first = np.unique(t[rows], return_index=True)
        first[g] = rows[i_first]
        g, i_last = np.unique(t[rows][::-1], return_index=True)
        last[g] = rows[::-1][i_last]
        out = np.full(n, np.nan)
        ok = first >= 0
        span = times[self.frame_index[last[ok]]] - times[self.frame_index[first[ok]]]
        dist = np.linalg.norm(self.det_boxes[last[ok], :2] - self.det_boxes[first[ok], :2], axis=1)
        out[ok] = np.where(span > 0, dist / np.where(span > 0, span, 1.0), np.nan)
        return out

    def to_boxes(self, poses: list[np.ndarray] | None = None) -> list[Boxes]:
        """Per-frame :class:`Boxes`; with ``poses`` (sensor -> world, one per frame) in the sensor
        frame, otherwise in the world frame. Scores are track confidences, ``track_ids`` set."""
        out = []
        order = np.argsort(self.frame_index, kind="stable")
        bounds = np.searchsorted(self.frame_index[order], np.arange(self.num_frames + 1))
        cls = self.row_classes
        for f in range(self.num_frames):
            idx = order[bounds[f]:bounds[f + 1]]
            b = self.boxes[idx]
            if poses is not None:
                b = transform_boxes(b, invert(poses[f]))
            out.append(Boxes(b, cls[idx], self.scores[idx], self.track_id[idx], self.num_points[idx],
                             frame="world" if poses is None else "sensor"))
        return out
