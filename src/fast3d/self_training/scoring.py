"""Scores of the run: Waymo AP in the report's layout, and pseudo-label precision / recall (Sec. 4.1).

:func:`detection_metrics` turns per-frame predictions and ground truth of the held-out target
sequences into the report's metrics dict ``M`` (see :mod:`.report`) with the Waymo protocol of
:func:`fast3d.evaluation.waymo.waymo_metrics`: both IoU sets, AP_3D and AP_BEV, all ranges and
0-30 / 30-50 / 50-75 m, front view +-45 deg, percent.

:func:`label_quality` scores pseudo-labels against the target training ground truth (used for the
report only, never by the pipeline) with the project's one pseudo-label scorer,
:func:`fast3d.evaluation.pseudo_label_quality`: precision = matches / labels, recall = matches /
ground truth.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..records import CLASS_NAMES, Boxes
from .report import IOU_SETS, RANGES

#: range bins of the report, metres (Sec. 4.1)
RANGE_BINS = ((0.0, 30.0), (30.0, 50.0), (50.0, 75.0))


def _flatten(per_frame: Sequence[Boxes]):
    boxes = [b.boxes for b in per_frame]
    frame_ids = np.repeat(np.arange(len(per_frame)), [len(b) for b in per_frame])
    cat = Boxes.concatenate(list(per_frame)) if per_frame else Boxes.empty()
    return (np.concatenate(boxes) if boxes else np.zeros((0, 7))), cat, frame_ids


def detection_metrics(gt: Sequence[Boxes], pred: Sequence[Boxes], fov_deg: float = 45.0,
                      level: str = "L1", max_range: float = 75.0) -> dict:
    """The report's metrics dict of predictions against ground truth (same frames, sensor frame).

    Args:
        gt: per-frame ground truth (``difficulty`` and ``num_points`` used where set).
        pred: per-frame predictions with scores.
        fov_deg: evaluated half-angle of the front view, degrees (Sec. 4.1: +-45).
        level: Waymo difficulty level ``L1`` or ``L2``.
    Returns:
        ``{"AP_3D"|"AP_BEV": {"strict"|"loose": {class: {"all"|range: percent or None}}}}``;
        ``None`` where the class has no ground truth in that shard.
    """
    from ..evaluation.waymo import waymo_metrics

    if len(gt) != len(pred):
        raise ValueError(f"{len(gt)} frames of ground truth but {len(pred)} of predictions")
    _, g, gf = _flatten(gt)
    _, p, pf = _flatten(pred)
    out: dict = {}
    for kind, box_type in (("AP_3D", "3d"), ("AP_BEV", "bev")):
        out[kind] = {}
        for iou_name, thr in IOU_SETS.items():
            res = waymo_metrics(p.boxes, p.classes, p.scores, pf, g.boxes, g.classes, gf,
                                g.difficulty, iou_thresholds=thr, box_type=box_type,
                                ranges=RANGE_BINS, gt_num_points=g.num_points,
                                fov_half_angle_deg=fov_deg, max_range=max_range)
            per_cls = {}
            for cls in CLASS_NAMES:
                per_cls[cls] = {}
                for shard in ("all",) + RANGES:
                    r = res.get(f"{cls}/{shard}/{level}")
                    per_cls[cls][shard] = None if r is None or r["num_gt"] == 0 else 100.0 * r["ap"]
            out[kind][iou_name] = per_cls
    return out


def label_quality(gt: Sequence[Sequence[Boxes]], labels: Sequence[Sequence[Boxes]],
                  iou_set: str = "loose", fov_deg: float | None = 60.0, max_range: float = 75.0,
                  box_type: str = "3d") -> dict:
    """Precision and recall (percent) of pseudo-labels against ground truth, all classes pooled:
    a view of :func:`fast3d.evaluation.pseudo_label_quality` (Waymo protocol: ground truth
    without points removed, field of view and the 3-D centre distance ``< max_range`` on both
    sides, one-to-one maximum-IoU same-class matching).

    Args:
        gt, labels: per sequence, per frame boxes (sensor frame) of the same frames.
        iou_set: ``strict`` or ``loose`` class IoU thresholds.
        box_type: ``3d`` or ``bev`` IoU.
        fov_deg: half-angle (degrees) of the region scored (the pseudo-labelling FOV, Sec. 4.1).
        max_range: metres, 3-D centre distance limit.
    Returns:
        ``{"precision": %, "recall": %, "count": labels, "num_gt": ground truth}``; precision is
        ``None`` without labels, recall ``None`` without ground truth.
    """
    from ..evaluation.pseudo_labels import pseudo_label_quality

    flat_gt, flat_lab = [], []
    for gs, ls in zip(gt, labels, strict=True):
        if len(gs) != len(ls):
            raise ValueError(f"{len(ls)} frames of labels but {len(gs)} of ground truth")
        flat_gt.extend(gs)
        flat_lab.extend(ls)
    res = pseudo_label_quality(flat_lab, flat_gt, {iou_set: IOU_SETS[iou_set]}, ranges=None,
                               box_type=box_type, fov_deg=fov_deg, max_range=max_range)
    tp = sum(r["tp"] for r in res.values())
    n_lab = sum(r["num_pred"] for r in res.values())
    n_gt = sum(r["num_gt"] for r in res.values())
    return {"precision": None if n_lab == 0 else 100.0 * tp / n_lab,
            "recall": None if n_gt == 0 else 100.0 * tp / n_gt, "count": n_lab, "num_gt": n_gt}


def stage_quality(gt: Sequence[Sequence[Boxes]], stages: dict) -> dict:
    """Per pseudo-label stage: 3-D and BEV precision / recall (loose IoU set).

    ``stages``: stage -> per sequence, per frame boxes. Returns stage -> ``{"precision",
    "recall", "precision_bev", "recall_bev", "count", "num_gt"}``.
    """
    out = {}
    for st, per in stages.items():
        q = label_quality(gt, per)
        b = label_quality(gt, per, box_type="bev")
        out[st] = {**q, "precision_bev": b["precision"], "recall_bev": b["recall"]}
    return out
