"""Quality of pseudo-labels (or any boxes) against ground truth (Sec. 3.3, 4.3: pseudo-label
precision and recall drive the self-training; this scores them where ground truth exists).

The project's one pseudo-label scorer: the pseudo-labelling report
(:mod:`fast3d.pseudo_labeling.quality`) and the self-training run's label scores
(:func:`fast3d.self_training.scoring.label_quality`) are thin views of
:func:`pseudo_label_quality`. It follows the Waymo protocol of :mod:`.waymo` wherever that
protocol says something:

- both sides restricted to the field of view ``|atan2(y, x)| <= fov_deg`` and to the 3-D centre
  distance ``sqrt(x^2 + y^2 + z^2) < max_range`` (sensor frame), when given;
- ground truth with fewer than ``min_gt_points`` LiDAR points removed (Waymo: zero points;
  ``num_points = -1``, unknown, is kept); a pseudo-label on such an object is a false positive;
- per frame and class, pseudo-labels and ground truth matched one-to-one by a maximum-IoU
  assignment among pairs with IoU >= the class threshold (no score cutoff; solved per connected
  component, :func:`fast3d.evaluation.matching.match_pairs`); exact IoU ties go to the
  pseudo-label with the higher score;
- range bins by the 3-D centre distance: a matched pair and a missed ground truth fall in the
  bin of the ground truth, an unmatched pseudo-label in its own.

Then per IoU set, class and range bin:

- ``tp`` matched pairs, ``fp`` unmatched pseudo-labels, ``fn`` unmatched ground truth,
  ``num_gt = tp + fn``, ``num_pred = tp + fp``;
- ``precision = tp / (tp + fp)``, ``recall = tp / (tp + fn)`` (``None`` where undefined);
- ``ap``: all-point interpolated average precision of the pseudo-labels ranked by score with
  their TP flags from the one matching above (``None`` without ground truth). This is *not*
  the Waymo per-cutoff AP of trained detectors (:func:`.waymo.waymo_metrics`); pseudo-labels
  are used without a score cutoff;
- over the matched pairs: ``translation_error`` mean 3-D centre distance (m), ``size_error``
  mean absolute ``l, w, h`` difference (m), ``size_error_rel`` mean ``|pred / gt - 1|`` of
  ``l, w, h``, ``heading_error`` mean ``|dyaw|`` wrapped to ``[0, pi]`` (rad),
  ``heading_flipped`` fraction with ``|dyaw| > pi / 2`` (IoU cannot see a flip), ``mean_iou``
  (``None`` without matches).
"""

from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..geometry import yaw_difference
from ..records import Boxes
from .matching import match_pairs
from .waymo import DEFAULT_RANGES, LOOSE_IOU, STRICT_IOU, _filter_mask, pair_ious, range_label

_ERRS = ("translation_error", "size_error", "size_error_rel", "heading_error", "heading_flipped",
         "mean_iou")


def _bin_of(boxes: np.ndarray, ranges) -> np.ndarray:
    d = np.linalg.norm(boxes[:, :3], axis=1)  # 3-D centre distance, as Waymo's RANGE breakdown
    out = np.full(len(boxes), -1)
    for k, (lo, hi) in enumerate(ranges):
        out[(d >= lo) & (d < hi)] = k
    return out


def _flatten(frames: list[Boxes]):
    cat = Boxes.concatenate(list(frames)) if frames else Boxes.empty()
    fid = np.repeat(np.arange(len(frames)), [len(b) for b in frames]).astype(np.int64)
    return cat, fid


def _ap(scores: np.ndarray, tp: np.ndarray, n_gt: int) -> float | None:
    """All-point interpolated AP of predictions ranked by score (``None`` without ground truth)."""
    if n_gt == 0:
        return None
    if scores.size == 0:
        return 0.0
    o = np.argsort(-scores, kind="stable")
    t = tp[o].astype(float)
    ctp, cfp = np.cumsum(t), np.cumsum(1 - t)
    rec, prec = ctp / n_gt, ctp / np.maximum(ctp + cfp, 1e-12)
    prec = np.maximum.accumulate(prec[::-1])[::-1]
    return float(np.sum(np.diff(np.concatenate([[0.0], rec])) * prec))


def _stats(tp_flags, scores, n_fn, err):
    tp, fp = int(tp_flags.sum()), int(tp_flags.size - tp_flags.sum())
    res = {"tp": tp, "fp": fp, "fn": int(n_fn), "num_gt": tp + int(n_fn), "num_pred": tp + fp,
           "precision": tp / (tp + fp) if tp + fp else None,
           "recall": tp / (tp + n_fn) if tp + n_fn else None,
           "ap": _ap(scores, tp_flags, tp + int(n_fn))}
    res.update({name: (float(err[:, j].mean()) if len(err) else None)
                for j, name in enumerate(_ERRS)})
    return res


def _errors(pa: np.ndarray, ga: np.ndarray, m_iou: np.ndarray) -> np.ndarray:
    dyaw = np.abs(yaw_difference(pa[:, 6], ga[:, 6]))
    return np.column_stack([np.linalg.norm(pa[:, :3] - ga[:, :3], axis=1),
                            np.abs(pa[:, 3:6] - ga[:, 3:6]).mean(axis=1),
                            np.abs(pa[:, 3:6] / ga[:, 3:6] - 1).mean(axis=1),
                            dyaw, (dyaw > np.pi / 2).astype(float), m_iou])  # (M, 6)


def _check(pred, gt, box_type):
    if len(pred) != len(gt):
        raise DataError(None, f"{len(pred)} frames of pseudo-labels but {len(gt)} of ground truth")
    if box_type not in ("3d", "bev"):
        raise DataError(None, f"box_type must be '3d' or 'bev', got {box_type!r}")
    for i, (p, g) in enumerate(zip(pred, gt)):
        if p.frame != g.frame:
            raise DataError(None, f"frame {i}: pseudo-labels in {p.frame} frame, ground truth in {g.frame}")


def pseudo_label_quality(pred: list[Boxes], gt: list[Boxes], iou_thresholds=None,
                         ranges=DEFAULT_RANGES, box_type: str = "3d", min_gt_points: int = 1,
                         fov_deg: float | None = None,
                         max_range: float | None = None) -> dict[str, dict]:
    """TP/FP/FN, precision, recall, AP and box errors of ``pred`` against ``gt``.

    Args:
        pred: per-frame pseudo-labels (scores used for ``ap`` and tie-breaks).
        gt: per-frame ground truth of the same frames, same coordinate frame (sensor frame for
            meaningful field of view and range).
        iou_thresholds: IoU set name -> class -> threshold, or one class -> threshold dict
            (named ``"custom"``); default both sets of Sec. 4 (strict, loose).
        ranges: range bins ``[lo, hi)`` in metres (3-D centre distance), or ``None`` for "all".
        box_type: ``"3d"`` or ``"bev"`` IoU.
        min_gt_points: ground truth with ``0 <= num_points <`` this is removed (Waymo: 1).
        fov_deg: half-angle field of view in degrees (both sides), ``None``: 360 deg.
        max_range: metres, 3-D centre distance limit (both sides), ``None``: none.
    Returns:
        ``{"<set>/<class>/<lo>-<hi>|all": {"tp", "fp", "fn", "num_gt", "num_pred", "precision",
        "recall", "ap", "translation_error", "size_error", "size_error_rel", "heading_error",
        "heading_flipped", "mean_iou"}}``.
    """
    _check(pred, gt, box_type)
    if iou_thresholds is None:
        iou_thresholds = {"strict": STRICT_IOU, "loose": LOOSE_IOU}
    elif all(isinstance(v, (int, float)) for v in iou_thresholds.values()):
        iou_thresholds = {"custom": dict(iou_thresholds)}
    ranges = tuple(ranges or ())
    shards = ["all"] + [range_label(a, b) for a, b in ranges]
    p, pf = _flatten(pred)
    g, gf = _flatten(gt)
    keep_g = _filter_mask(g.boxes, fov_deg, max_range)
    keep_g &= ~((g.num_points >= 0) & (g.num_points < min_gt_points))
    keep_p = _filter_mask(p.boxes, fov_deg, max_range)
    g, gf, p, pf = g.select(keep_g), gf[keep_g], p.select(keep_p), pf[keep_p]
    p_bin, g_bin = _bin_of(p.boxes, ranges), _bin_of(g.boxes, ranges)
    out: dict[str, dict] = {}
    for cls in sorted({c for thr in iou_thresholds.values() for c in thr}):
        ip, ig = np.flatnonzero(p.classes == cls), np.flatnonzero(g.classes == cls)
        pb, gb, ps = p.boxes[ip], g.boxes[ig], p.scores[ip].astype(np.float64)
        pi, gi, iou = pair_ious(pb, pf[ip], gb, gf[ig], box_type)  # computed once per class
        # quantised IoU (as the Waymo op) plus a score tie-break worth < 1 quantum in total
        weight = np.floor(iou * 1e6 + 0.5) + ps[pi] / (2.0 * max(ip.size, 1))
        for set_name, thr in iou_thresholds.items():
            if cls not in thr:
                continue
            cand = (iou >= float(thr[cls])) & (iou > 0)
            m = match_pairs(ip.size, ig.size, pi[cand], gi[cand], weight[cand])
            mp, mg, m_iou = pi[cand][m], gi[cand][m], iou[cand][m]
            is_tp = np.zeros(ip.size, bool)
            is_tp[mp] = True
            gt_bin = np.full(ip.size, -1)
            gt_bin[mp] = g_bin[ig][mg]
            pred_bin = np.where(is_tp, gt_bin, p_bin[ip])  # (P,) bin each prediction counts in
            fn = np.setdiff1d(np.arange(ig.size), mg)
            err = np.zeros((ip.size, len(_ERRS)))
            err[mp] = _errors(pb[mp], gb[mg], m_iou)
            fn_bin = g_bin[ig][fn]
            for k, s in enumerate(shards):
                sel = np.ones(ip.size, bool) if k == 0 else pred_bin == k - 1
                n_fn = fn.size if k == 0 else int((fn_bin == k - 1).sum())
                out[f"{set_name}/{cls}/{s}"] = _stats(is_tp[sel], ps[sel], n_fn, err[sel & is_tp])
    return out
