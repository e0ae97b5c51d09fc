import numpy as np
import pytest

from fast3d.records import Boxes
from fast3d.self_training.scoring import detection_metrics, label_quality


def _gt():
    return [Boxes(np.array([[10.0, 1, 0, 4, 2, 1.5, 0], [40.0, -3, 0, 0.8, 0.8, 1.8, 0]]),
                  ["Vehicle", "Pedestrian"], num_points=[100, 30]),
            Boxes(np.array([[12.0, 1, 0, 4, 2, 1.5, 0], [5.0, 20, 0, 4, 2, 1.5, 0]]),
                  ["Vehicle", "Vehicle"], num_points=[100, 50])]  # second is outside +-45 deg


def test_perfect_predictions_score_100_and_missing_class_none():
    gt = _gt()
    pred = [g.with_(scores=np.full(len(g), 0.9)) for g in gt]
    m = detection_metrics(gt, pred)
    assert m["AP_3D"]["strict"]["Vehicle"]["all"] == pytest.approx(100.0)
    assert m["AP_BEV"]["loose"]["Pedestrian"]["30-50"] == pytest.approx(100.0)
    assert m["AP_3D"]["strict"]["Cyclist"]["all"] is None
    assert m["AP_3D"]["strict"]["Vehicle"]["50-75"] is None


def test_shifted_predictions_fail_strict_pass_loose():
    gt = _gt()
    pred = [Boxes(g.boxes + np.array([0.8, 0, 0, 0, 0, 0, 0]), g.classes, np.full(len(g), 0.9)) for g in gt]
    m = detection_metrics(gt, pred)
    # 0.8 m along a 4 m car: IoU = 3.2 / 4.8 = 0.667 -> fails 0.7, passes 0.5
    assert m["AP_3D"]["strict"]["Vehicle"]["all"] == pytest.approx(0.0)
    assert m["AP_3D"]["loose"]["Vehicle"]["all"] == pytest.approx(100.0)
    with pytest.raises(ValueError):
        detection_metrics(gt, pred[:1])


def test_label_quality_known_values():
    gt = _gt()
    labels = [Boxes(gt[0].boxes[:1], ["Vehicle"]),  # one TP, pedestrian missed
              Boxes(np.array([[30.0, 0, 0, 4, 2, 1.5, 0]]), ["Vehicle"])]  # one FP
    q = label_quality([gt], [labels], fov_deg=None)
    assert q["count"] == 2 and q["num_gt"] == 4
    assert q["precision"] == pytest.approx(50.0) and q["recall"] == pytest.approx(25.0)
    empty = label_quality([[Boxes.empty()]], [[Boxes.empty()]])
    assert empty["precision"] is None and empty["recall"] is None


def test_label_quality_is_the_evaluation_scorer_pooled():
    from fast3d.evaluation import pseudo_label_quality
    gt = _gt()
    labels = [Boxes(gt[0].boxes + [0.3, 0, 0, 0, 0, 0, 0], gt[0].classes),
              Boxes(gt[1].boxes[:1], ["Vehicle"])]
    q = label_quality([gt], [labels], iou_set="strict")
    ref = pseudo_label_quality(labels, gt, {"Vehicle": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5},
                               ranges=None, fov_deg=60.0, max_range=75.0)
    tp = sum(r["tp"] for r in ref.values())
    assert q["num_gt"] == sum(r["num_gt"] for r in ref.values()) == 3  # one car outside +-60 deg
    assert q["precision"] == pytest.approx(100.0 * tp / 3) and tp == 2  # pedestrian: IoU 0.45
