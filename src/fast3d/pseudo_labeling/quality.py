"""Pseudo-label quality per stage against ground truth (FAST3D, Sec. 4.1 thresholds and ranges).

For every stage, class and range: precision, recall and average precision of the pseudo-labels
at the paper's IoU thresholds (Vehicle 0.7, Pedestrian and Cyclist 0.5, Sec. 4.1), with the box
errors of the matches (centre distance, relative size error, heading error).

The scoring itself is :func:`fast3d.evaluation.pseudo_label_quality` (the project's one
pseudo-label scorer, Waymo protocol: maximum-IoU one-to-one matching, ground truth without points
removed, 3-D centre distance for range bins and the 75 m limit); this module holds the report's
configuration, its per-stage JSON layout (schema ``fast3d.pseudo_label_quality``) and the
markdown table. Until 2026-12-12 it had its own scorer (greedy matching by confidence, BEV
distance, pseudo-labels on empty ground truth ignored rather than counted false).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import Fast3DError
from ..evaluation.pseudo_labels import pseudo_label_quality
from ..evaluation.waymo import range_label
from ..records import Boxes, CLASS_NAMES
from ..tracking.threads import single_threaded

SCHEMA = "fast3d.pseudo_label_quality"
SCHEMA_VERSION = 2  # 2: scored by fast3d.evaluation.pseudo_label_quality (Waymo protocol)


@dataclass(frozen=True)
class QualityConfig:
    """How pseudo-labels are scored against ground truth."""

    iou_thresholds: tuple[tuple[str, float], ...] = (("Vehicle", 0.7), ("Pedestrian", 0.5),
                                                       ("Cyclist", 0.5))
    """IoU needed for a match, per class (Sec. 4.1: 0.7 vehicles, 0.5 pedestrians/cyclists)."""
    ranges: tuple[tuple[float, float], ...] = ((0.0, 30.0), (30.0, 50.0), (50.0, 75.0))
    """Metres (3-D centre distance from the sensor, as Waymo's range breakdown), the paper's
    range bins (Sec. 4.1); "all" spans them (0-75 m): boxes beyond are not scored."""
    box_type: str = "3d"
    """``"3d"`` or ``"bev"`` IoU."""
    fov_deg: float | None = 60.0
    """Degrees, only boxes inside this half-angle field of view are scored (Sec. 4.1)."""
    min_gt_points: int = 1
    """Ground truth with fewer LiDAR points is removed (where counts are known, Waymo protocol:
    1); a pseudo-label on such an object counts as a false positive."""


def _legacy(r: dict) -> dict:
    """The report's field names (and units) for one shard of the evaluation scorer's output."""
    def num(v, scale=1.0):
        return float("nan") if v is None else scale * v
    return {"tp": r["tp"], "fp": r["fp"], "fn": r["fn"], "num_gt": r["num_gt"],
            "precision": num(r["precision"]), "recall": num(r["recall"]), "ap": num(r["ap"]),
            "center_err_m": num(r["translation_error"]), "size_err_rel": num(r["size_error_rel"]),
            "yaw_err_deg": num(r["heading_error"], 180.0 / np.pi),
            "heading_flipped": num(r["heading_flipped"])}


@single_threaded
def quality(pred: list[Boxes], gt: list[Boxes], cfg: QualityConfig = QualityConfig()) -> dict:
    """Scores of one stage: ``{class: {range_name: {tp, fp, fn, num_gt, precision, recall, ap,
    center_err_m, size_err_rel, yaw_err_deg, heading_flipped}}}`` over all frames given
    (``heading_flipped``: fraction of matches whose heading is off by more than 90 deg, which
    IoU cannot see). A view of :func:`fast3d.evaluation.pseudo_label_quality` (``NaN`` where
    that returns ``None``)."""
    if len(pred) != len(gt):
        raise Fast3DError(f"{len(pred)} predicted frames for {len(gt)} ground-truth frames")
    res = pseudo_label_quality(pred, gt, {"custom": dict(cfg.iou_thresholds)}, ranges=cfg.ranges,
                               box_type=cfg.box_type, min_gt_points=cfg.min_gt_points,
                               fov_deg=cfg.fov_deg, max_range=max(r[1] for r in cfg.ranges))
    out: dict = {}
    for cls, _ in cfg.iou_thresholds:
        out[cls] = {f"{a:g}-{b:g}m": _legacy(res[f"custom/{cls}/{range_label(a, b)}"])
                    for a, b in cfg.ranges}
        out[cls]["all"] = _legacy(res[f"custom/{cls}/all"])
    return out


def stage_quality(stages: dict[str, list[Boxes]], gt: list[Boxes],
                  cfg: QualityConfig = QualityConfig()) -> dict:
    """The quality report of every stage: a JSON-ready dict with schema and config."""
    return {"schema": SCHEMA, "schema_version": SCHEMA_VERSION,
            "iou_thresholds": dict(cfg.iou_thresholds), "box_type": cfg.box_type,
            "fov_deg": cfg.fov_deg, "num_frames": len(gt),
            "stages": {name: quality(b, gt, cfg) for name, b in stages.items()}}


def _fmt(v, pct=True) -> str:
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "-"
    return f"{100 * v:.1f}" if pct else f"{v:.2f}"


def quality_markdown(report: dict, range_name: str = "all") -> str:
    """A markdown table: one row per stage and class (precision, recall, AP in %, box errors)."""
    lines = [f"IoU thresholds {report['iou_thresholds']} ({report['box_type']}), range {range_name}",
             "", "| stage | class | P % | R % | AP % | TP | FP | FN | centre m | size rel | yaw deg "
             "| flipped % |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for stage, per_cls in report["stages"].items():
        for cls in CLASS_NAMES:
            if cls not in per_cls:
                continue
            q = per_cls[cls][range_name]
            if q["num_gt"] == 0 and q["tp"] + q["fp"] == 0:
                continue
            lines.append(f"| {stage} | {cls} | {_fmt(q['precision'])} | {_fmt(q['recall'])} | "
                         f"{_fmt(q['ap'])} | {q['tp']} | {q['fp']} | {q['fn']} | "
                         f"{_fmt(q['center_err_m'], False)} | {_fmt(q['size_err_rel'], False)} | "
                         f"{_fmt(q['yaw_err_deg'], False)} | {_fmt(q['heading_flipped'])} |")
    return "\n".join(lines)
