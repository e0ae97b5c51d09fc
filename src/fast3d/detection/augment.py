"""Training augmentations (Sec. 4.1): ground-truth sampling, random flipping, rotation, world scaling.

Each transform takes a cloud ``float32 (N, C)`` (x, y, z first), its ``Boxes`` (same frame) and a
``numpy.random.Generator``, and returns a new ``(cloud, boxes)``; nothing is modified in place.

:class:`GTDatabase` (SECOND / PV-RCNN ground-truth sampling) holds the points of every labelled
object of the training set with at least ``min_points`` points; :func:`gt_sample` pastes random
database objects that do not overlap (BEV) any box of the frame, after removing the frame's
points inside them. With a ``ground`` (``AugmentConfig.ground_aligned``) a pasted object is
moved vertically so that it keeps the height above the local ground it had in its own frame (the
detector's own ground, :func:`ground_function`; a number: the lowest point within that window,
:func:`local_ground`): SECOND pastes at the original z, which on
sloped streets leaves objects floating or buried (OpenPCDet's KITTI road-plane option fixes the
same thing with fitted planes).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Callable, Union

import numba as nb
import numpy as np

from ..geometry import point_indices_in_boxes, wrap_yaw
from ..records import Boxes
from .config import AugmentConfig, DetectorConfig
from .voxelize import ground_grid, ground_lookup

#: ``ground(cloud (N, C), xy (K, 2), classes (K,)) -> float64 (K,)`` local ground heights (NaN:
#: unknown), or a window side in m (the lowest point within it, :func:`local_ground`)
Ground = Union[Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray], float]


def _window_ground(cloud, xy, classes, window):
    return local_ground(cloud, xy, window)


def _frame_map(cloud, det: DetectorConfig):
    """The detector's ground map of one cloud (:func:`~fast3d.detection.voxelize.ground_grid`)."""
    return ground_grid(cloud, det.grid, det.ground_window, det.ground_method, det.ground_band,
                       det.ground_flat)


def _mapped_ground(cloud, xy, classes, gmap, det: DetectorConfig):
    """``gmap`` under ``xy``; classes of ``det.ground_min_classes`` on the window minimum."""
    out = ground_lookup(gmap, xy, det.grid)
    low = np.isin(classes, det.ground_min_classes)
    if low.any():
        out[low] = local_ground(cloud, xy[low], det.grid.height_window)
    return out


def _detector_ground(cloud, xy, classes, det: DetectorConfig):
    return _mapped_ground(cloud, xy, classes, _frame_map(cloud, det), det)


def ground_function(det: DetectorConfig) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """The local ground of ``det``'s center head (``ground_method``, ``ground_window``,
    ``ground_min_classes``) as a function of a cloud inside the grid, query points and their
    classes, for ground-aligned GT sampling."""
    if det.ground_method == "min":
        return partial(_window_ground, window=det.ground_window)
    return partial(_detector_ground, det=det)


class FrameGrounds:
    """:func:`ground_function` for the training frames, with each frame's ``flat_mean`` map
    computed once and kept (GT sampling asks for it every epoch; about 25 ms per map on a
    31k-point cloud). A frame's map is that of the frame as prepared, before GT sampling removes
    the points inside the boxes it pastes; the ``min`` ground and ``ground_min_classes`` are
    computed on the cloud as given, as by :func:`ground_function`. Checked on 118 pastes into
    12 kitti-like frames: the cached ground differs from the one of the cloud after removal by
    0.005 m on average (median 0)."""

    def __init__(self, det: DetectorConfig):
        self.det = det
        self._plain = ground_function(det)
        self._maps: dict[int, np.ndarray | None] = {}

    def for_frame(self, index: int, cloud: np.ndarray):
        """The ground function of training frame ``index`` (whose prepared cloud is ``cloud``)."""
        if self.det.ground_method == "min":
            return self._plain
        if index not in self._maps:
            self._maps[index] = _frame_map(cloud, self.det)
        return partial(_mapped_ground, gmap=self._maps[index], det=self.det)


def _ground_fn(ground: Ground | None):
    if ground is None or callable(ground):
        return ground
    return partial(_window_ground, window=float(ground))


@dataclass(frozen=True)
class GTDatabase:
    """Objects cut out of the training frames.

    Attributes:
        boxes: ``float64 (D, 7)`` object boxes (frame they were cut from).
        classes: ``str (D,)``.
        points: ``float32 (Q, C)`` their points, concatenated.
        indptr: ``int64 (D + 1,)`` object ``k`` owns ``points[indptr[k]:indptr[k + 1]]``.
        ground: ``float64 (D,)`` local ground height under each object in its own frame (NaN:
            not measured or no point in reach).
    """

    boxes: np.ndarray
    classes: np.ndarray
    points: np.ndarray
    indptr: np.ndarray
    ground: np.ndarray | None = None

    def __len__(self) -> int:
        return self.boxes.shape[0]

    @staticmethod
    def build(samples, min_points: int = 5, ground: Ground | None = None) -> "GTDatabase":
        """From ``(cloud (N, C), Boxes)`` pairs; with ``ground`` also record each object's local
        ground height (a function or a window side, see :data:`Ground`)."""
        ground_fn = _ground_fn(ground)
        boxes, classes, pts, counts, heights = [], [], [], [], []
        ncol = 3
        for cloud, b in samples:
            ncol = cloud.shape[1]
            if len(b) == 0:
                continue
            indptr, idx = point_indices_in_boxes(cloud, b.boxes)
            n = np.diff(indptr)
            keep = np.flatnonzero(n >= min_points)
            if ground_fn is not None and len(keep):
                heights.append(ground_fn(cloud, b.boxes[keep, :2], b.classes[keep]))
            for k in keep:
                boxes.append(b.boxes[k])
                classes.append(b.classes[k])
                pts.append(cloud[idx[indptr[k]:indptr[k + 1]]])
                counts.append(n[k])
        indptr = np.zeros(len(counts) + 1, np.int64)
        np.cumsum(counts, out=indptr[1:])
        g = None
        if ground_fn is not None:
            g = np.concatenate(heights) if heights else np.zeros(0)
        return GTDatabase(np.asarray(boxes, np.float64).reshape(-1, 7),
                          np.asarray(classes, "<U10"),
                          np.concatenate(pts).astype(np.float32) if pts else np.zeros((0, ncol), np.float32),
                          indptr, g)


def local_ground(cloud: np.ndarray, xy: np.ndarray, window: float) -> np.ndarray:
    """``float64 (K,)`` lowest point z of ``cloud`` within the ``window`` m square around each of
    ``xy (K, 2)`` (the detector's local ground with ``DetectorConfig.ground_method="min"``);
    NaN where no point is in reach."""
    out = np.full(len(xy), np.nan)
    if len(cloud) == 0:
        return out
    h = window / 2
    for k, (x, y) in enumerate(np.asarray(xy, np.float64)):
        m = (np.abs(cloud[:, 0] - x) <= h) & (np.abs(cloud[:, 1] - y) <= h)
        if m.any():
            out[k] = float(cloud[m, 2].min())
    return out


def _standup_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``bool (N, M)`` whether the axis-aligned BEV bounding rectangles of the boxes intersect
    (conservative: rotated boxes that touch always do)."""
    def half(x):
        c, s = np.abs(np.cos(x[:, 6])), np.abs(np.sin(x[:, 6]))
        return (x[:, 3] * c + x[:, 4] * s) / 2, (x[:, 3] * s + x[:, 4] * c) / 2
    ahx, ahy = half(a)
    bhx, bhy = half(b)
    return ((np.abs(a[:, None, 0] - b[None, :, 0]) < ahx[:, None] + bhx[None])
            & (np.abs(a[:, None, 1] - b[None, :, 1]) < ahy[:, None] + bhy[None]))  # (N, M)


@nb.njit(cache=True)
def _inside_any_kernel(pts, centre, cos, sin, half, out):  # pragma: no cover - numba
    for i in range(pts.shape[0]):
        for j in range(centre.shape[0]):
            dz = pts[i, 2] - centre[j, 2]
            if not abs(dz) <= half[j, 2]:
                continue
            dx = pts[i, 0] - centre[j, 0]
            dy = pts[i, 1] - centre[j, 1]
            if not abs(dx * cos[j] + dy * sin[j]) <= half[j, 0]:
                continue
            if not abs(-dx * sin[j] + dy * cos[j]) <= half[j, 1]:
                continue
            out[i] = True
            break


def inside_any(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``bool (N,)`` points inside any of ``boxes (K, 7)`` (closed boxes; NaN is outside).

    The arithmetic is that of the points' precision, float32 for the clouds of this module
    (float64 points stay float64), with the box centres, cos / sin of the yaw and the half
    extents rounded to float32, in this order: a point on a face is decided the same way every
    time. A numba loop that stops at a point's first box. It replaced a broadcast ``(N, K, 3)``
    NumPy version that made the same decisions, bit for bit, and cost more: a frame's
    augmentation took 14.6 ms with it and takes 2.6 ms now (median, the `quick` source frames;
    3-5 % of a training epoch, ``benchmarks/bench_train_step.py --augment``)."""
    out = np.zeros(points.shape[0], np.bool_)
    if points.shape[0] == 0 or boxes.shape[0] == 0:
        return out
    dtype = np.float64 if points.dtype == np.float64 else np.float32
    _inside_any_kernel(np.ascontiguousarray(points[:, :3], dtype=dtype),
                       np.ascontiguousarray(boxes[:, :3], dtype=np.float32),
                       np.cos(boxes[:, 6]).astype(np.float32), np.sin(boxes[:, 6]).astype(np.float32),
                       np.ascontiguousarray(boxes[:, 3:6] / 2, dtype=np.float32), out)
    return out


def gt_sample(cloud: np.ndarray, boxes: Boxes, db: GTDatabase, classes: tuple[str, ...],
              counts: tuple[int, ...], rng: np.random.Generator,
              ground: Ground | None = None) -> tuple[np.ndarray, Boxes]:
    """Fill the frame up to ``counts[c]`` objects of class ``classes[c]`` from ``db``; with
    ``ground`` (and ``db.ground``) each keeps its height above the local ground."""
    if len(db) == 0:
        return cloud, boxes
    picks = []
    for name, want in zip(classes, counts):
        have = int((boxes.classes == name).sum())
        pool = np.flatnonzero(db.classes == name)
        n = min(max(0, want - have), len(pool))
        if n:
            picks.append(rng.choice(pool, n, replace=False))
    if not picks:
        return cloud, boxes
    cand = np.concatenate(picks)
    cb = db.boxes[cand]
    # reject candidates overlapping the frame's boxes or an earlier accepted candidate
    overlap_gt = _standup_overlap(cb, boxes.boxes).any(1) if len(boxes) else np.zeros(len(cand), bool)
    self_ov = _standup_overlap(cb, cb)
    accepted = []
    for i in range(len(cand)):
        if overlap_gt[i] or self_ov[i, accepted].any():
            continue
        accepted.append(i)
    if not accepted:
        return cloud, boxes
    acc = cand[accepted]
    new_boxes = db.boxes[acc].copy()
    inside = inside_any(cloud, new_boxes)
    cloud = cloud[~inside]
    new_pts = [db.points[db.indptr[k]:db.indptr[k + 1]] for k in acc]
    ground_fn = _ground_fn(ground)
    if ground_fn is not None and db.ground is not None:
        dz = ground_fn(cloud, new_boxes[:, :2], db.classes[acc]) - db.ground[acc]
        dz = np.where(np.isfinite(dz), dz, 0.0)
        new_boxes[:, 2] += dz
        new_pts = [p.copy() for p in new_pts]
        for p, d in zip(new_pts, dz):
            p[:, 2] += np.float32(d)
    cloud = np.concatenate([cloud] + new_pts, 0)
    added = Boxes(new_boxes, db.classes[acc], num_points=np.diff(db.indptr)[acc],
                  frame=boxes.frame)
    return cloud, Boxes.concatenate([boxes, added])


def _apply(cloud: np.ndarray, boxes: Boxes, rot: float, flip: bool, scale: float):
    c, s = np.cos(rot), np.sin(rot)
    r = np.array([[c, -s], [s, c]])
    pts = cloud.copy()
    b = boxes.boxes.copy()
    if flip:  # mirror about the x axis
        pts[:, 1] *= -1
        b[:, 1] *= -1
        b[:, 6] = -b[:, 6]
    pts[:, :2] = pts[:, :2] @ r.T.astype(np.float32)
    b[:, :2] = b[:, :2] @ r.T
    b[:, 6] = wrap_yaw(b[:, 6] + rot)
    pts[:, :3] *= np.float32(scale)
    b[:, :6] *= scale
    return pts, boxes.with_(boxes=b)


def global_augment(cloud: np.ndarray, boxes: Boxes, cfg: AugmentConfig,
                   rng: np.random.Generator) -> tuple[np.ndarray, Boxes]:
    """Random flip (p = 0.5), rotation in ``+-cfg.rotation`` and scaling in ``cfg.scale``."""
    flip = bool(cfg.flip and rng.random() < 0.5)
    rot = float(rng.uniform(-cfg.rotation, cfg.rotation)) if cfg.rotation > 0 else 0.0
    scale = float(rng.uniform(*cfg.scale))
    return _apply(cloud, boxes, rot, flip, scale)


def augment(cloud: np.ndarray, boxes: Boxes, cfg: AugmentConfig, db: GTDatabase | None,
            classes: tuple[str, ...], rng: np.random.Generator,
            ground: Ground | None = None) -> tuple[np.ndarray, Boxes]:
    """GT sampling (when ``db`` is given and enabled; ground-aligned with ``ground`` when
    ``cfg.ground_aligned``) then the global transforms."""
    if cfg.gt_sampling and db is not None:
        g = ground if cfg.ground_aligned else None
        cloud, boxes = gt_sample(cloud, boxes, db, classes, cfg.sample_counts, rng, g)
    return global_augment(cloud, boxes, cfg, rng)
