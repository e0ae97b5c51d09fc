"""Three-scale test-time augmentation (Sec. 3.1).

The source model is run on the point cloud scaled about the sensor origin by 0.8, 1.0 and 1.2;
boxes found at scale ``s`` are mapped back by ``1 / s`` (:attr:`TTAConfig.vertical` off: x and y
only), the three sets are merged by per-class
rotated BEV NMS and only detections with confidence >= 0.8 are kept, the initial high-confidence
detections FAST3D propagates with scene flow. Shrinking the cloud lets a detector with a small
size prior (e.g. KITTI anchors) find larger target objects, and vice versa. Not in the paper:
:attr:`TTAConfig.merge` ``tightest`` keeps, of each group of overlapping boxes, the one that
holds the object's points best (:func:`tightest_in_clusters`) instead of the most confident.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import ConfigError
from ..geometry import count_points_in_boxes, iou_bev, nms_bev, scale_boxes
from ..records import Boxes, Frame, check_class_names
from .interface import Detector


@dataclass(frozen=True)
class TTAConfig:
    """Test-time scaling and merging."""

    scales: tuple[float, ...] = (0.8, 1.0, 1.2)
    """factors the point cloud is scaled by, about the sensor origin (Sec. 3.1)."""
    nms_iou: float = 0.25
    """per-class BEV IoU above which merged boxes suppress each other (the paper gives none)."""
    score_threshold: float = 0.8
    """confidence kept after merging (Sec. 3.1)."""
    vertical: bool = True
    """scale the points' height too: the paper's uniform scaling of the cloud (Sec. 3.1).
    ``False``: only x and y are scaled (not in the paper), and the boxes' z and height are kept;
    for a domain shift that changes objects' footprints more than their heights. The embedded
    target's pedestrians are 1.30 x as wide as the source's and as tall (0.86 / 0.66 m wide,
    1.73 / 1.76 m tall, :mod:`fast3d.simulator.presets`), its labelled vehicles 1.22 x as long,
    1.28 x as wide and 1.16 x as tall (measured means 4.73 x 2.08 x 1.76 against 3.87 x 1.63 x
    1.52 m, benchmarks/results/run.md, session 13). Measured there (session 21, `full` source
    model, one cycle, held-out sets 704 / 705): Pedestrian AP_3D@0.5 64.1 / 56.1 -> 65.1 / 62.1,
    Vehicle AP_3D@0.7 71.1 / 68.3 -> 68.0 / 68.5; vehicles scaled in x and y only keep their
    target height, and fewer pass the 0.8 threshold. So the paper's uniform scaling stays the
    default."""
    horizontal_classes: tuple[str, ...] = ()
    """classes whose boxes at the scales other than 1 come from the cloud scaled in x and y only,
    while the other classes' come from the uniformly scaled one (not in the paper; each such
    scale costs a second forward pass). With :attr:`vertical` off every class is horizontal.
    For a shift whose classes change differently: the embedded target's pedestrians gain from
    the horizontal scaling and its vehicles from the uniform one (:attr:`vertical`). Measured
    (benchmarks/results/run.md, sessions 21-22; ``("Pedestrian",)``, one cycle, held-out 704 /
    705, training seeds 0 and 1): Pedestrian AP_3D@0.5 +3.5 / +3.1 and +4.8 / +6.4, Vehicle
    AP_3D@0.7 -0.6 / -0.6 and +0.1 / -1.0. Chosen on this simulator and not in the paper, so not
    the default here; the `full` run preset has it as a row of its own
    (:data:`fast3d.self_training.config.FAST3D_XY_PEDESTRIANS`)."""

    merge: str = "nms"
    """how a class's overlapping boxes from the passes become one: ``nms``, the paper's
    score-ranked NMS (Sec. 3.1), or ``tightest`` (not in the paper): the boxes are grouped by the
    same NMS, and each group keeps, of its boxes with confidence >=
    :attr:`min_score_to_choose`, the smallest that holds at least :attr:`tight_share` of the
    points the fullest of them holds (:func:`tightest_in_clusters`; the frame's points above
    each box's lowest :attr:`tight_floor` metres, so ground points do not count). The passes' confidences barely
    differ, so score-ranked NMS keeps a box of a wrong scale about as often as the right one: a
    too-small box loses the object's points, a too-large one holds no more of them than the
    right one. Measured on the anchor head's passes (`full` data, seed 0, target training
    split, score >= 0.8, strict IoU; ``benchmarks/bench_run_passes.py``, session 24): Vehicle
    precision / recall 66.5 / 49.2 % (``nms``) -> 72.6 / 53.7 % (``tightest``), Pedestrian
    54.4 / 35.2 -> 55.3 / 35.8 %; the pass at 0.8 alone: 85.5 / 55.3 % vehicles."""
    tight_share: float = 1.0
    """``tightest``: share of the fullest box's points a box must hold to be kept (fraction).
    1: the boxes holding the most points, the smallest of them. Chosen on the target training
    split's labels (seed 0; Vehicle precision 69.3 / 72.3 / 72.6 % at 0.9 / 0.98 / 1), so
    weakly supervised, not label-free; the held-out sets judge it"""
    tight_floor: float = 0.3
    """``tightest``: metres at the bottom of each box whose points are not counted (ground; at
    most half the box's height)"""
    tight_min_score: float | None = None
    """``tightest``: the confidence a group's box needs to be chosen; ``None``:
    :attr:`score_threshold`. Where the merge keeps every score and a later stage thresholds (the
    pseudo-labelling's 0.8, Sec. 3.1), set it to that threshold, so that a chosen box is not
    dropped there. A group without such a box keeps its highest-scored one"""

    @property
    def min_score_to_choose(self) -> float:
        """:attr:`tight_min_score`, or :attr:`score_threshold` where it is ``None``."""
        return self.score_threshold if self.tight_min_score is None else self.tight_min_score

    def __post_init__(self) -> None:
        if self.merge not in ("nms", "tightest"):
            raise ConfigError(f"TTA merge must be 'nms' or 'tightest', got {self.merge!r}")
        if (not 0.0 < self.tight_share <= 1.0 or self.tight_floor < 0.0
                or not 0.0 <= self.min_score_to_choose <= 1.0):
            raise ConfigError("TTA tight_share must lie in (0, 1], tight_floor be >= 0 and "
                              "tight_min_score lie in [0, 1]")
        if not self.scales or any(s <= 0 for s in self.scales):
            raise ConfigError(f"TTA scales must be positive, got {self.scales}")
        if not 0.0 <= self.nms_iou <= 1.0 or not 0.0 <= self.score_threshold <= 1.0:
            raise ConfigError("TTA nms_iou and score_threshold must lie in [0, 1]")
        check_class_names(self.horizontal_classes, "TTA horizontal_classes")


def scale_frame(frame: Frame, factor: float, vertical: bool = True) -> Frame:
    """``frame`` with its points' x, y, z (``vertical=False``: x, y) scaled by ``factor`` about
    the sensor origin."""
    pts = frame.points.copy()
    pts[:, :3 if vertical else 2] *= np.float32(factor)
    return replace(frame, points=pts, boxes=None)


def tightest_in_clusters(boxes, scores, classes, points, iou_threshold: float, share: float,
                         floor: float, min_score: float) -> np.ndarray:
    """Indices of one box per group of overlapping boxes, by descending group score.

    Groups are those of greedy per-class BEV NMS (:func:`fast3d.geometry.nms_bev`): each kept
    box and the boxes it suppresses. Of a group's boxes with ``score >= min_score`` (none: its
    highest-scored box), the one kept is the smallest in volume that holds at least ``share`` of
    the points the fullest of them holds, points counted above each box's lowest ``floor``
    metres (at most half its height); where none of them holds a point, the highest-scored.
    The output is ordered by each group's highest score. ``points``: ``(P, >=3)`` in the boxes'
    frame.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    c = np.asarray(classes).reshape(-1)
    if not b.shape[0] == s.shape[0] == c.shape[0]:
        raise ValueError(f"tightest_in_clusters: {b.shape[0]} boxes, {s.shape[0]} scores and "
                         f"{c.shape[0]} classes")
    if b.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    points = np.asarray(points, dtype=np.float64)
    if points.size == 0:
        points = np.zeros((0, 3))
    lifted = b.copy()
    lift = np.minimum(floor, 0.5 * b[:, 5])
    lifted[:, 2] += 0.5 * lift
    lifted[:, 5] -= lift
    held = count_points_in_boxes(points[:, :3], lifted)
    volume = b[:, 3] * b[:, 4] * b[:, 5]
    out, first = [], []
    for cls in np.unique(c):
        idx = np.flatnonzero(c == cls)
        idx = idx[np.argsort(-s[idx], kind="stable")]
        iou = iou_bev(b[idx], b[idx])
        free = np.ones(len(idx), dtype=bool)
        for k in range(len(idx)):
            if not free[k]:
                continue
            group = np.flatnonzero(free & (iou[k] > iou_threshold))
            group = np.union1d(group, [k])
            free[group] = False
            members = idx[group]
            ok = members[s[members] >= min_score]
            if len(ok) == 0 or held[ok].max() == 0:
                pick = idx[k] if len(ok) == 0 else ok[0]  # ok is by descending score
            else:
                ok = ok[held[ok] >= share * held[ok].max()]
                pick = ok[np.argmin(volume[ok])]
            out.append(pick)
            first.append(s[idx[k]])
    order = np.argsort(-np.asarray(first), kind="stable")
    return np.asarray(out, dtype=np.int64)[order]


def merge_detections(per_scale: list[Boxes], cfg: TTAConfig, points=None) -> Boxes:
    """Concatenate boxes (already in original scale), merge overlapping ones per class
    (:attr:`TTAConfig.merge`; ``tightest`` needs the frame's ``points``), keep
    ``score >= threshold``."""
    cat = Boxes.concatenate(per_scale)
    cat = cat.select(cat.scores >= cfg.score_threshold)
    if len(cat) == 0:
        return cat
    if cfg.merge == "tightest":
        if points is None:
            raise ValueError("TTA merge 'tightest' needs the frame's points")
        keep = tightest_in_clusters(cat.boxes, cat.scores, cat.classes, points, cfg.nms_iou,
                                    cfg.tight_share, cfg.tight_floor, cfg.min_score_to_choose)
    else:
        keep = nms_bev(cat.boxes, cat.scores, cfg.nms_iou, classes=cat.classes)
    return cat.select(keep)


def detect_scaled(detector: Detector, frames: list[Frame], factor: float,
                  vertical: bool = True) -> list[Boxes]:
    """Detections of ``frames`` scaled by ``factor`` (:func:`scale_frame`), mapped back by
    ``1 / factor`` to the original scale."""
    if factor == 1.0:
        return detector.detect(frames)
    dets = detector.detect([scale_frame(f, factor, vertical) for f in frames])
    return [d.with_(boxes=scale_boxes(d.boxes, 1.0 / factor, vertical)) for d in dets]


def tta_passes(cfg: TTAConfig) -> list[tuple[float, bool]]:
    """The forward passes of ``cfg``, in order: ``(scale, vertical)``; the unscaled pass once, as
    ``(1.0, True)``. With :attr:`TTAConfig.horizontal_classes` every other scale has two passes,
    the uniformly scaled one first. Passes with the same key give the same detections for any
    config, so a run computes each once for all of its TTA variants."""
    split = cfg.vertical and bool(cfg.horizontal_classes)  # both scalings, each for its classes
    out: list[tuple[float, bool]] = []
    for s in cfg.scales:
        if s == 1.0:
            out.append((1.0, True))
            continue
        out += [(s, v) for v in ((True, False) if split else (cfg.vertical,))]
    return out


def merge_passes(per_pass: list[list[Boxes]], cfg: TTAConfig,
                 frames: list[Frame] | None = None) -> list[Boxes]:
    """Merge the detections of the passes of ``cfg`` (``per_pass[k]``: pass ``tta_passes(cfg)[k]``,
    per frame): where both scalings run, a scaled pass keeps only its classes (the horizontal
    classes from the x-y pass, the others from the uniform one); then :func:`merge_detections`
    (``frames``: the frames detected, whose points the ``tightest`` merge needs)."""
    passes = tta_passes(cfg)
    if len(per_pass) != len(passes):
        raise ValueError(f"{len(per_pass)} passes given for the {len(passes)} of {cfg}")
    split = cfg.vertical and bool(cfg.horizontal_classes)
    flat = np.asarray(cfg.horizontal_classes, dtype=object)
    kept = []
    for (s, vertical), dets in zip(passes, per_pass):
        if split and s != 1.0:
            dets = [d.select(np.isin(d.classes.astype(object), flat) != vertical) for d in dets]
        kept.append(dets)
    n = {len(k) for k in kept}
    if len(n) > 1:
        raise ValueError(f"the passes hold different numbers of frames: {sorted(n)}")
    count = n.pop() if n else 0
    if cfg.merge == "tightest" and (frames is None or len(frames) != count):
        raise ValueError(f"TTA merge 'tightest' needs the {count} frames' points, got "
                         f"{'none' if frames is None else len(frames)}")
    return [merge_detections([k[i] for k in kept], cfg,
                             frames[i].points if frames is not None else None)
            for i in range(count)]


def detect_tta(detector: Detector, frames: list[Frame], cfg: TTAConfig = TTAConfig()) -> list[Boxes]:
    """Detections of ``frames`` with multi-scale test-time augmentation (sensor frame)."""
    return merge_passes([detect_scaled(detector, frames, s, v) for s, v in tta_passes(cfg)], cfg,
                        frames)
