"""Typed records handed between the pipeline's stages.

Every stage of fast3d takes and returns these frozen, struct-of-arrays records (CONVENTIONS.md,
rule 2). Each validates shapes and dtypes when it is built, so a malformed array fails at the
stage boundary with a one-line message, not deep inside a later stage.

Records
-------
``Boxes``      a set of 3-D boxes in one frame (detections, labels, pseudo-labels, track states)
``Frame``      one LiDAR sweep: points, sensor->world pose, timestamp, ids, optional labels
``Flow``       per-point scene flow of one frame, in the world frame

Boxes follow the single convention of :mod:`fast3d.geometry.boxes`: ``float64 (N, 7)`` rows
``[x, y, z, l, w, h, yaw]``.  The frame a record lives in (``"sensor"``, ``"ego"`` or ``"world"``)
is carried in its ``frame`` field wherever it matters.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

#: The three classes, with Waymo's names. Loaders map their dataset's names onto these.
CLASS_NAMES: tuple[str, ...] = ("Vehicle", "Pedestrian", "Cyclist")
#: Name -> integer id (the order of :data:`CLASS_NAMES`), for places that need integer labels.
CLASS_TO_ID: dict[str, int] = {name: i for i, name in enumerate(CLASS_NAMES)}


def check_class_names(names, what: str) -> None:
    """Refuse, with one line naming ``what``, class names not in :data:`CLASS_NAMES` (and a
    bare string, which is not a list of names)."""
    from .errors import ConfigError
    if isinstance(names, str):
        raise ConfigError(f"{what}: expected a list of class names, got the string {names!r}")
    unknown = sorted(set(names) - set(CLASS_NAMES))
    if unknown:
        raise ConfigError(f"{what}: unknown classes {unknown} (known: {', '.join(CLASS_NAMES)})")


CoordinateFrame = Literal["sensor", "ego", "world"]
_FRAMES = ("sensor", "ego", "world")


class RecordError(ValueError):
    """A record was built from arrays of the wrong shape, dtype or content."""


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise RecordError(msg)


def _as_float(a, name: str, dtype=np.float64) -> np.ndarray:
    arr = np.ascontiguousarray(a, dtype=dtype)
    return arr


def _freeze(*arrays: np.ndarray | None) -> None:
    for a in arrays:
        if a is not None:
            a.setflags(write=False)


@dataclass(frozen=True, eq=False)
class Boxes:
    """A set of ``N`` boxes of one frame, struct of arrays.

    Attributes:
        boxes: ``float64 (N, 7)`` ``[x, y, z, l, w, h, yaw]`` (see :mod:`fast3d.geometry.boxes`).
        classes: ``str (N,)`` class names from :data:`CLASS_NAMES`.
        scores: ``float32 (N,)`` confidences in ``[0, 1]``; 1 for ground truth.
        track_ids: ``int64 (N,)`` track / object ids, ``-1`` where unknown.
        num_points: ``int32 (N,)`` LiDAR points inside each box, ``-1`` where unknown.
        difficulty: ``int8 (N,)`` Waymo difficulty level (1 or 2), ``0`` where unknown.
        frame: coordinate frame of ``boxes``.
    """

    boxes: np.ndarray
    classes: np.ndarray
    scores: np.ndarray | None = None
    track_ids: np.ndarray | None = None
    num_points: np.ndarray | None = None
    difficulty: np.ndarray | None = None
    frame: CoordinateFrame = "sensor"

    def __post_init__(self) -> None:
        b = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 7) if np.size(self.boxes) == 0 \
            else np.ascontiguousarray(self.boxes, dtype=np.float64)
        _check(b.ndim == 2 and b.shape[1] == 7, f"Boxes.boxes must be (N, 7), got {b.shape}")
        _check(bool(np.isfinite(b).all()), "Boxes.boxes contains NaN or Inf")
        n = b.shape[0]
        c = np.asarray(self.classes, dtype=str).reshape(-1) if n else np.zeros(0, dtype="<U10")
        _check(c.shape == (n,), f"Boxes.classes must be ({n},), got {c.shape}")
        unknown = set(np.unique(c).tolist()) - set(CLASS_NAMES)
        _check(not unknown, f"Boxes.classes has unknown class names {sorted(unknown)}; "
                            f"expected {CLASS_NAMES}")
        s = np.ones(n, np.float32) if self.scores is None else \
            np.ascontiguousarray(self.scores, dtype=np.float32).reshape(-1)
        t = np.full(n, -1, np.int64) if self.track_ids is None else \
            np.ascontiguousarray(self.track_ids, dtype=np.int64).reshape(-1)
        p = np.full(n, -1, np.int32) if self.num_points is None else \
            np.ascontiguousarray(self.num_points, dtype=np.int32).reshape(-1)
        d = np.zeros(n, np.int8) if self.difficulty is None else \
            np.ascontiguousarray(self.difficulty, dtype=np.int8).reshape(-1)
        for name, arr in (("scores", s), ("track_ids", t), ("num_points", p), ("difficulty", d)):
            _check(arr.shape == (n,), f"Boxes.{name} must be ({n},), got {arr.shape}")
        _check(bool(np.isfinite(s).all()), "Boxes.scores contains NaN or Inf")
        _check(self.frame in _FRAMES, f"Boxes.frame must be one of {_FRAMES}, got {self.frame!r}")
        for name, arr in (("boxes", b), ("classes", c), ("scores", s), ("track_ids", t),
                          ("num_points", p), ("difficulty", d)):
            object.__setattr__(self, name, arr)
        _freeze(b, c, s, t, p, d)

    def __len__(self) -> int:
        return self.boxes.shape[0]

    @classmethod
    def empty(cls, frame: CoordinateFrame = "sensor") -> "Boxes":
        """A record with no boxes."""
        return cls(np.zeros((0, 7)), np.zeros(0, dtype="<U10"), frame=frame)

    def select(self, index) -> "Boxes":
        """Subset by boolean mask or integer indices."""
        return Boxes(self.boxes[index], self.classes[index], self.scores[index],
                     self.track_ids[index], self.num_points[index], self.difficulty[index],
                     frame=self.frame)

    def with_(self, **changes) -> "Boxes":
        """A copy with some fields replaced (validated again)."""
        return replace(self, **changes)

    @property
    def class_ids(self) -> np.ndarray:
        """``int64 (N,)`` index of each class in :data:`CLASS_NAMES`."""
        lut = {n: i for i, n in enumerate(CLASS_NAMES)}
        return np.fromiter((lut[c] for c in self.classes), dtype=np.int64, count=len(self))

    @staticmethod
    def concatenate(parts: "list[Boxes]") -> "Boxes":
        """Join box sets of the same coordinate frame."""
        if not parts:
            return Boxes.empty()
        frames = {p.frame for p in parts}
        _check(len(frames) == 1, f"cannot concatenate boxes of frames {sorted(frames)}")
        return Boxes(np.concatenate([p.boxes for p in parts]),
                     np.concatenate([p.classes.astype("<U10") for p in parts]),
                     np.concatenate([p.scores for p in parts]),
                     np.concatenate([p.track_ids for p in parts]),
                     np.concatenate([p.num_points for p in parts]),
                     np.concatenate([p.difficulty for p in parts]),
                     frame=parts[0].frame)


@dataclass(frozen=True, eq=False)
class Frame:
    """One LiDAR sweep.

    Attributes:
        points: ``float32 (N, C)``, ``C >= 3``; columns ``x, y, z`` in the sensor frame, then
            optional features named by ``point_features`` (e.g. intensity).
        pose: ``float64 (4, 4)`` rigid transform sensor -> world (``p_world = pose @ p_sensor``).
        timestamp: seconds (any epoch, monotonic within a sequence).
        sequence_id: id of the sequence the frame belongs to.
        frame_index: 0-based position of the frame within its sequence.
        frame_id: dataset-wide unique id (defaults to ``"<sequence_id>/<frame_index:06d>"``).
        boxes: ground-truth boxes in the sensor frame, where the dataset has labels.
        point_features: names of the columns after ``x, y, z``.
    """

    points: np.ndarray
    pose: np.ndarray
    timestamp: float
    sequence_id: str
    frame_index: int
    frame_id: str = ""
    boxes: Boxes | None = None
    point_features: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        pts = np.ascontiguousarray(self.points, dtype=np.float32)
        if pts.size == 0:
            pts = pts.reshape(0, max(3, 3 + len(self.point_features)))
        _check(pts.ndim == 2 and pts.shape[1] >= 3,
               f"Frame {self.sequence_id}/{self.frame_index}: points must be (N, >=3), got {pts.shape}")
        _check(bool(np.isfinite(pts[:, :3]).all()),
               f"Frame {self.sequence_id}/{self.frame_index}: points contain NaN or Inf")
        _check(pts.shape[1] == 3 + len(self.point_features),
               f"Frame {self.sequence_id}/{self.frame_index}: {pts.shape[1] - 3} feature columns "
               f"but point_features names {len(self.point_features)}")
        pose = np.ascontiguousarray(self.pose, dtype=np.float64)
        _check(pose.shape == (4, 4), f"Frame.pose must be (4, 4), got {pose.shape}")
        _check(bool(np.isfinite(pose).all()), "Frame.pose contains NaN or Inf")
        _check(np.allclose(pose[3], [0, 0, 0, 1]), "Frame.pose last row must be [0, 0, 0, 1]")
        r = pose[:3, :3]
        _check(np.allclose(r @ r.T, np.eye(3), atol=1e-5), "Frame.pose rotation is not orthonormal")
        _check(self.boxes is None or isinstance(self.boxes, Boxes), "Frame.boxes must be Boxes")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "pose", pose)
        object.__setattr__(self, "timestamp", float(self.timestamp))
        object.__setattr__(self, "sequence_id", str(self.sequence_id))
        object.__setattr__(self, "frame_index", int(self.frame_index))
        object.__setattr__(self, "point_features", tuple(self.point_features))
        if not self.frame_id:
            object.__setattr__(self, "frame_id", f"{self.sequence_id}/{self.frame_index:06d}")
        _freeze(pts, pose)

    @property
    def xyz(self) -> np.ndarray:
        """``float32 (N, 3)`` point coordinates in the sensor frame."""
        return self.points[:, :3]

    def __len__(self) -> int:
        return self.points.shape[0]


@dataclass(frozen=True, eq=False)
class Flow:
    """Per-point scene flow of one frame: where each point of frame ``t`` moves by ``t + 1``.

    Attributes:
        flow: ``float32 (N, 3)`` displacement of each point of the frame, in metres, expressed in
            the world frame (ego motion removed: the static world has zero flow).
        valid: ``bool (N,)`` where the estimate (or ground truth) is defined.
        dt: seconds between the two frames.
        instance_ids: ``int64 (N,)`` object id each point belongs to (``-1`` background), known
            for ground truth only.
        is_ground: ``bool (N,)`` ground points, where known.
        frame_id: id of frame ``t``.
    """

    flow: np.ndarray
    valid: np.ndarray | None = None
    dt: float = 0.1
    instance_ids: np.ndarray | None = None
    is_ground: np.ndarray | None = None
    frame_id: str = ""

    def __post_init__(self) -> None:
        f = np.ascontiguousarray(self.flow, dtype=np.float32)
        if f.size == 0:
            f = f.reshape(0, 3)
        _check(f.ndim == 2 and f.shape[1] == 3, f"Flow.flow must be (N, 3), got {f.shape}")
        n = f.shape[0]
        v = np.ones(n, bool) if self.valid is None else np.ascontiguousarray(self.valid, bool).reshape(-1)
        _check(v.shape == (n,), f"Flow.valid must be ({n},), got {v.shape}")
        _check(bool(np.isfinite(f[v]).all()), "Flow.flow contains NaN or Inf where valid")
        ids = None if self.instance_ids is None else \
            np.ascontiguousarray(self.instance_ids, np.int64).reshape(-1)
        g = None if self.is_ground is None else np.ascontiguousarray(self.is_ground, bool).reshape(-1)
        for name, arr in (("instance_ids", ids), ("is_ground", g)):
            _check(arr is None or arr.shape == (n,), f"Flow.{name} must be ({n},)")
        _check(self.dt > 0, f"Flow.dt must be > 0, got {self.dt}")
        object.__setattr__(self, "flow", f)
        object.__setattr__(self, "valid", v)
        object.__setattr__(self, "instance_ids", ids)
        object.__setattr__(self, "is_ground", g)
        object.__setattr__(self, "dt", float(self.dt))
        _freeze(f, v, ids, g)

    def __len__(self) -> int:
        return self.flow.shape[0]
