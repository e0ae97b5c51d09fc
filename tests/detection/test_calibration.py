"""Score calibration (Platt scaling on labelled source frames): fit, hits, file, detector use."""

import json

import numpy as np
import pytest

from conftest import tiny_config
from fast3d.detection import (CalibrationConfig, ScoreCalibration, calibrate_run, detect_tta,
                              fit_calibration, load_calibration, load_detector, train_detector)
from fast3d.detection.calibration import hits, save_calibration
from fast3d.errors import DataError
from fast3d.records import Boxes
from synthetic import make_samples


def _boxes(rows, classes, scores=None):
    rows = np.asarray(rows, float).reshape(-1, 7)
    return Boxes(rows, np.asarray(classes), scores=None if scores is None else np.asarray(scores, float))


CAR = [20.0, 0.0, -0.9, 4.0, 1.8, 1.6, 0.0]


def test_hits_greedy_one_to_one_and_view():
    gt = _boxes([CAR], ["Vehicle"])
    shifted = [20.3, 0.0, -0.9, 4.0, 1.8, 1.6, 0.0]  # IoU 0.86
    behind = [-20.0, 0.0, -0.9, 4.0, 1.8, 1.6, 0.0]   # outside the +-45 deg view
    pred = _boxes([shifted, CAR, behind], ["Vehicle"] * 3, [0.5, 0.9, 0.99])
    used, hit = hits(pred, gt, CalibrationConfig())
    assert used.tolist() == [True, True, False]
    assert hit.tolist() == [False, True, False]  # the higher score takes the only object
    # another class never hits a vehicle
    used, hit = hits(_boxes([CAR], ["Cyclist"], [0.9]), gt, CalibrationConfig())
    assert used.tolist() == [True] and not hit.any()


def test_platt_fit_recovers_known_parameters():
    rng = np.random.default_rng(0)
    n = 4000
    logit = rng.normal(0.0, 1.5, n)
    s = 1 / (1 + np.exp(-logit))
    y = rng.random(n) < 1 / (1 + np.exp(-(2.0 * logit - 0.5)))
    # one frame per detection: a hit is a detection sitting on its own ground-truth box
    pred, gt = [], []
    for k in range(n):
        pred.append(_boxes([CAR], ["Vehicle"], [s[k]]))
        gt.append(_boxes([CAR], ["Vehicle"]) if y[k] else Boxes.empty())
    cal = fit_calibration(pred, gt)
    a, b = cal.params["Vehicle"]
    assert a == pytest.approx(2.0, abs=0.2) and b == pytest.approx(-0.5, abs=0.15)
    assert cal.counts["Vehicle"] == (int(y.sum()), n)
    assert "Pedestrian" not in cal.params  # no detections: scores unchanged
    # monotone per class, identity for classes without a fit
    out = cal.apply(np.array([0.2, 0.5, 0.8, 0.5]), np.array(["Vehicle"] * 3 + ["Pedestrian"]))
    assert np.all(np.diff(out[:3]) > 0) and out[3] == 0.5


def test_fit_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="2 detection frames vs 1"):
        fit_calibration([Boxes.empty(), Boxes.empty()], [Boxes.empty()])


def test_file_round_trip_and_bad_file(tmp_path):
    cal = ScoreCalibration({"Vehicle": (2.5, -0.4)}, {"Vehicle": (30, 100)})
    save_calibration(cal, tmp_path)
    back = load_calibration(tmp_path)
    assert back.params == cal.params and back.counts == cal.counts
    assert load_calibration(tmp_path / "none") is None
    (tmp_path / "calibration.json").write_text(json.dumps({"schema": "other"}))
    with pytest.raises(DataError, match="calibration.json: not a fast3d.calibration"):
        load_calibration(tmp_path)
    (tmp_path / "calibration.json").write_text("{broken")
    with pytest.raises(DataError, match="not a valid calibration file"):
        load_calibration(tmp_path)


def test_calibrate_run_changes_scores_not_boxes(tmp_path):
    samples = make_samples(6, seed=3, x_max=22.0)
    run = train_detector(samples, tiny_config("center", epochs=2), tmp_path / "run", progress=False)
    frames = [f for f, _ in samples[:2]]
    raw = load_detector(run).detect(frames)
    calibrate_run(run, samples, CalibrationConfig(min_positives=1))
    cal = load_calibration(run)
    assert (run / "calibration.json").is_file() and cal is not None
    det = load_detector(run)
    assert det.calibration is not None
    new = det.detect(frames)
    for r, n in zip(raw, new):
        np.testing.assert_allclose(r.boxes, n.boxes, atol=1e-5)
        np.testing.assert_allclose(n.scores, cal.apply(r.scores, r.classes), atol=1e-5)
    assert load_detector(run, calibrated=False).calibration is None
    # TTA thresholds the calibrated scores
    assert all((b.scores >= 0.8).all() for b in detect_tta(det, frames))
