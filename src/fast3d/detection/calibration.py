"""Score calibration of a trained detector on labelled *source* data (for Sec. 3.1's 0.8 threshold).

FAST3D keeps the detections of confidence >= 0.8 (Sec. 3.1). That number is a probability-like
operating point of the paper's detectors (PointRCNN, PV-RCNN). A CenterPoint-style heatmap peak is
not calibrated that way: the penalty-reduced focal loss on Gaussian targets leaves correct boxes at
scores around 0.6 (measured on the built-in center head, kitti-like val: median score of boxes
that hit a ground-truth object 0.65, 10 % of them >= 0.8), so the paper's threshold keeps almost
nothing. Platt scaling fixes the meaning of the number instead of the number:

    p = sigmoid(a_c * logit(s) + b_c)        (per class c, a_c > 0: order-preserving)

fitted by logistic regression of "this detection hits a ground-truth object of its class" on held-out
labelled **source** frames (the labels the source model was trained with exist there; no target
data or labels are used, so self-training stays unsupervised on the target). A detection hits when a
greedy, score-ordered one-to-one match gives it 3-D IoU >= the class's threshold (default: the loose
set of Sec. 4.1, 0.5 / 0.25 / 0.25, "the right object", whose box the tracker then refines; the
strict set is a config choice). A calibrated score of 0.8 therefore means: on source data, 80 % of
detections at that score were such hits. AP is unchanged (per class the map is monotone).

``<run>/calibration.json`` (schema ``fast3d.calibration``, version 1): ``classes`` -> ``{"a", "b",
"positives", "detections"}`` plus the config used. :func:`~fast3d.detection.infer.load_detector`
applies it when present.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.special import expit

from ..artifacts import atomic_write_json
from ..errors import DataError
from ..evaluation.waymo import LOOSE_IOU
from ..geometry import iou_3d
from ..records import CLASS_NAMES, Boxes

SCHEMA = "fast3d.calibration"
SCHEMA_VERSION = 1
FILE = "calibration.json"


@dataclass(frozen=True)
class CalibrationConfig:
    """How hits are counted when fitting the calibration."""

    iou: dict[str, float] = field(default_factory=lambda: dict(LOOSE_IOU))
    """per-class 3-D IoU a detection needs to count as a hit (the loose IoU set of Sec. 4.1)."""
    fov_deg: float = 45.0
    """half-angle of the frontal field of view in which source labels exist, deg (Sec. 4.1);
    detections outside it are not used for the fit (they have no labels to hit)."""
    max_range: float = 75.0
    """detections farther than this (BEV, m) are not used (the evaluation range)."""
    min_positives: int = 5
    """fewest hits (and misses) of a class for a fit (count); fewer: identity map for the class."""


@dataclass(frozen=True)
class ScoreCalibration:
    """Per-class Platt scaling ``sigmoid(a logit(s) + b)``; classes without a fit are unchanged."""

    params: dict[str, tuple[float, float]]
    """class -> ``(a, b)``"""
    counts: dict[str, tuple[int, int]] = field(default_factory=dict)
    """class -> ``(hits, detections)`` the fit used"""
    config: CalibrationConfig = field(default_factory=CalibrationConfig)
    """how hits were counted"""

    def apply(self, scores: np.ndarray, classes: np.ndarray) -> np.ndarray:
        """Calibrated ``scores`` (same shape) of detections of ``classes``."""
        s = np.clip(np.asarray(scores, np.float64), 1e-6, 1 - 1e-6)
        out = np.asarray(scores, np.float64).copy()
        for name, (a, b) in self.params.items():
            m = np.asarray(classes) == name
            if m.any():
                z = a * np.log(s[m] / (1 - s[m])) + b
                out[m] = expit(z)  # the logistic function, without overflow for large |z|
        return out

    def apply_boxes(self, boxes: Boxes) -> Boxes:
        """``boxes`` with calibrated scores."""
        if len(boxes) == 0 or boxes.scores is None:
            return boxes
        return boxes.with_(scores=self.apply(boxes.scores, boxes.classes).astype(boxes.scores.dtype))


def hits(pred: Boxes, gt: Boxes, cfg: CalibrationConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(used (N,) bool, hit (N,) bool)`` of one frame's detections: used = inside the labelled
    view and range; hit = matched one-to-one (greedy by score) at the class's 3-D IoU."""
    n = len(pred)
    used = np.zeros(n, bool)
    hit = np.zeros(n, bool)
    if n == 0:
        return used, hit
    xy = pred.boxes[:, :2]
    ang = np.degrees(np.abs(np.arctan2(xy[:, 1], xy[:, 0])))
    used = (ang <= cfg.fov_deg) & (np.linalg.norm(xy, axis=1) <= cfg.max_range)
    for name, thr in cfg.iou.items():
        p = np.flatnonzero(used & (pred.classes == name))
        g = np.flatnonzero(gt.classes == name) if len(gt) else np.zeros(0, int)
        if len(p) == 0 or len(g) == 0:
            continue
        iou = iou_3d(pred.boxes[p], gt.boxes[g])
        taken = np.zeros(len(g), bool)
        for k in np.argsort(-pred.scores[p], kind="stable"):
            cand = np.where(taken, -1.0, iou[k])
            j = int(np.argmax(cand))
            if cand[j] >= thr:
                taken[j] = True
                hit[p[k]] = True
    return used, hit


def _platt(scores: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Logistic regression of ``y`` on ``logit(scores)`` (Newton steps, tiny ridge on ``a, b``)."""
    s = np.clip(scores, 1e-6, 1 - 1e-6)
    x = np.log(s / (1 - s))
    w = np.zeros(2)  # a, b starts at the identity's neighbourhood below
    w[0] = 1.0
    X = np.stack([x, np.ones_like(x)], 1)
    for _ in range(50):
        p = expit(X @ w)
        grad = X.T @ (p - y) + 1e-3 * (w - np.array([1.0, 0.0]))
        hess = (X * (p * (1 - p))[:, None]).T @ X + 1e-3 * np.eye(2)
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return float(w[0]), float(w[1])


def fit_calibration(pred: list[Boxes], gt: list[Boxes],
                    cfg: CalibrationConfig | None = None) -> ScoreCalibration:
    """Fit per-class Platt scaling of detections ``pred`` against ground truth ``gt`` (same frames,
    sensor frame, with scores). A class with fewer than ``min_positives`` hits or misses, or whose
    fit is not increasing, keeps its scores (no entry)."""
    cfg = cfg or CalibrationConfig()
    if len(pred) != len(gt):
        raise ValueError(f"fit_calibration: {len(pred)} detection frames vs {len(gt)} label frames")
    scores, classes, ys = [], [], []
    for p, g in zip(pred, gt):
        used, hit = hits(p, g, cfg)
        scores.append(p.scores[used] if len(p) else np.zeros(0))
        classes.append(p.classes[used] if len(p) else np.zeros(0, "<U10"))
        ys.append(hit[used])
    s, c, y = (np.concatenate(v) if v else np.zeros(0) for v in (scores, classes, ys))
    params, counts = {}, {}
    for name in CLASS_NAMES:
        m = c == name
        pos = int(y[m].sum())
        counts[name] = (pos, int(m.sum()))
        if pos < cfg.min_positives or int(m.sum()) - pos < cfg.min_positives:
            continue
        a, b = _platt(s[m], y[m].astype(np.float64))
        if a > 0:
            params[name] = (a, b)
    return ScoreCalibration(params, counts, cfg)


def save_calibration(cal: ScoreCalibration, run_dir: str | Path) -> Path:
    """Write ``<run>/calibration.json`` atomically."""
    doc = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION,
           "classes": {k: {"a": a, "b": b} for k, (a, b) in cal.params.items()},
           "counts": {k: {"hits": h, "detections": n} for k, (h, n) in cal.counts.items()},
           "config": asdict(cal.config)}
    return atomic_write_json(Path(run_dir) / FILE, doc)


def load_calibration(run_dir: str | Path) -> ScoreCalibration | None:
    """The calibration of a run folder, or ``None`` when it has none."""
    path = Path(run_dir) / FILE
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text())
        if doc.get("schema") != SCHEMA:
            raise DataError(path, f"not a {SCHEMA} file")
        if int(doc.get("schema_version", 0)) > SCHEMA_VERSION:
            raise DataError(path, f"schema {doc['schema_version']} is newer than this fast3d reads")
        params = {k: (float(v["a"]), float(v["b"])) for k, v in doc["classes"].items()}
        counts = {k: (int(v["hits"]), int(v["detections"])) for k, v in doc.get("counts", {}).items()}
        cfg = CalibrationConfig(**doc.get("config", {}))
    except DataError:
        raise
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise DataError(path, f"not a valid calibration file ({type(exc).__name__}: {exc})") from None
    return ScoreCalibration(params, counts, cfg)
