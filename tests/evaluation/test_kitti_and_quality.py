"""KITTI AP R40 and pseudo-label quality: known values, properties, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from fast3d.errors import Fast3DError
from fast3d.evaluation import kitti_ap_r40, kitti_r40_average_precision, pseudo_label_quality
from fast3d.geometry import iou_bev
from fast3d.records import Boxes


def _scene(n, rng, cls="Vehicle"):
    x = np.arange(n) * 8.0 + 5.0
    b = np.column_stack([x, rng.uniform(-5, 5, n), np.full(n, 0.8), np.full(n, 4.0),
                         np.full(n, 1.8), np.full(n, 1.5), rng.uniform(-3, 3, n)])
    return b, np.array([cls] * n)


def test_r40_known_values():
    assert kitti_r40_average_precision([1.0] * 41) == pytest.approx(1.0)
    assert kitti_r40_average_precision([1.0] * 21) == pytest.approx(0.5)
    assert kitti_r40_average_precision([]) == 0.0


def test_kitti_perfect_half_and_identical_boxes():
    rng = np.random.default_rng(0)
    gt, cls = _scene(200, rng)
    fid = np.arange(200) % 10
    # identical boxes must overlap 1.0 (the common CUDA kernel gives 0.333)
    r = kitti_ap_r40(gt, cls, rng.uniform(0.5, 1, 200), fid, gt, cls, fid)
    assert r["Vehicle/all"] == pytest.approx(1.0)
    half = slice(0, 100)
    r = kitti_ap_r40(gt[half], cls[half], rng.uniform(0.5, 1, 100), fid[half], gt, cls, fid)
    assert r["Vehicle/all"] == pytest.approx(0.5)
    assert r["Pedestrian/all"] == 0.0


def test_kitti_false_positives_and_strict_overlap():
    rng = np.random.default_rng(1)
    gt, cls = _scene(100, rng)
    fid = np.zeros(100, int)
    score = rng.uniform(0.5, 1, 100)
    fp = gt.copy()
    fp[:, 1] += 20.0  # far from everything
    both = np.r_[gt, fp]
    high = kitti_ap_r40(both, np.r_[cls, cls], np.r_[score, score + 0.01], np.r_[fid, fid], gt, cls, fid)
    low = kitti_ap_r40(both, np.r_[cls, cls], np.r_[score, score - 0.5], np.r_[fid, fid], gt, cls, fid)
    assert high["Vehicle/all"] < 0.6 and low["Vehicle/all"] == pytest.approx(1.0)
    # overlap exactly equal to the threshold is no match (strict >); the same pair in 50 frames
    g1 = np.repeat(gt[:1], 50, axis=0)
    shifted = g1.copy()
    shifted[:, 0] += 1.0
    thr = float(iou_bev(shifted[:1], g1[:1])[0, 0])
    f50, c50, s50 = np.arange(50), cls[:50], np.linspace(0.5, 1, 50)
    r_eq = kitti_ap_r40(shifted, c50, s50, f50, g1, c50, f50, box_type="bev",
                        iou_thresholds={"Vehicle": thr})
    r_lt = kitti_ap_r40(shifted, c50, s50, f50, g1, c50, f50, box_type="bev",
                        iou_thresholds={"Vehicle": thr - 1e-9})
    assert r_eq["Vehicle/all"] == 0.0 and r_lt["Vehicle/all"] > 0.9


def test_kitti_difficulty_ignores_harder_objects():
    rng = np.random.default_rng(2)
    gt, cls = _scene(120, rng)
    fid = np.zeros(120, int)
    diff = np.repeat([0, 1, 2], 40)
    det = np.r_[0:40, 80:120]  # easy ones and hard ones found, moderate missed
    r = kitti_ap_r40(gt[det], cls[det], rng.uniform(0.3, 1, 80), fid[det], gt, cls, fid, diff)
    # detections on hard objects are ignored at "easy": all 40 easy found, no FP. KITTI's sampling
    # gives 40 thresholds (recall 1/40 .. 1) for 40 objects, and R40 skips the first: 39/40
    assert r["Vehicle/easy"] == pytest.approx(39 / 40)
    assert r["Vehicle/hard"] < r["Vehicle/easy"]
    with pytest.raises(Fast3DError):
        kitti_ap_r40(gt, cls, np.ones(120), fid, gt, cls, fid, box_type="2d")


def _boxes(arr, cls, **kw):
    return Boxes(np.asarray(arr, float).reshape(-1, 7), np.asarray(cls), **kw)


def test_pseudo_label_quality_counts_and_errors():
    g = _boxes([[10, 0, 0.8, 4, 1.8, 1.5, 0], [40, 0, 0.8, 4, 1.8, 1.5, 0],
                [5, 5, 0.9, 0.8, 0.8, 1.7, 0]], ["Vehicle", "Vehicle", "Pedestrian"],
               num_points=[50, 20, 0])
    p = _boxes([[10.2, 0, 0.8, 4.2, 1.8, 1.5, 0.1], [60, 0, 0.8, 4, 1.8, 1.5, 0]],
               ["Vehicle", "Vehicle"])
    q = pseudo_label_quality([p], [g])
    v = q["loose/Vehicle/all"]
    assert (v["tp"], v["fp"], v["fn"]) == (1, 1, 1)
    assert v["precision"] == 0.5 and v["recall"] == 0.5
    assert v["translation_error"] == pytest.approx(0.2)
    assert v["size_error"] == pytest.approx(0.2 / 3)
    assert v["heading_error"] == pytest.approx(0.1)
    assert q["loose/Vehicle/0-30"]["tp"] == 1 and q["loose/Vehicle/30-50"]["fn"] == 1
    assert q["loose/Vehicle/50-75"]["fp"] == 1
    # the zero-point pedestrian is removed: nothing to find, nothing found
    ped = q["strict/Pedestrian/all"]
    assert (ped["tp"], ped["fp"], ped["fn"], ped["precision"], ped["recall"]) == (0, 0, 0, None, None)


def test_pseudo_label_quality_bad_input():
    with pytest.raises(Fast3DError):
        pseudo_label_quality([Boxes.empty()], [])
    with pytest.raises(Fast3DError):
        pseudo_label_quality([Boxes.empty("world")], [Boxes.empty()])
    q = pseudo_label_quality([Boxes.empty()], [Boxes.empty()], {"Vehicle": 0.5}, ranges=None)
    assert set(q) == {"custom/Vehicle/all"}


def test_pseudo_label_quality_view_ties_ap_and_flips():
    g = _boxes([[10, 0, 0.8, 4, 1.8, 1.5, 0], [0, 20, 0.8, 4, 1.8, 1.5, 0],
                [80, 0, 0.8, 4, 1.8, 1.5, 0]], ["Vehicle"] * 3, num_points=[50, 50, 50])
    # two identical labels on the first car: the higher score wins the tie, the other is FP;
    # a flipped label on the second car (outside +-60 deg) and one on the 80 m car are not scored
    p = _boxes([[10, 0, 0.8, 4, 1.8, 1.5, 0], [10, 0, 0.8, 4, 1.8, 1.5, 0],
                [0, 20, 0.8, 4, 1.8, 1.5, 3.1416], [80, 0, 0.8, 4, 1.8, 1.5, 0]],
               ["Vehicle"] * 4, scores=[0.3, 0.9, 0.9, 0.9])
    q = pseudo_label_quality([p], [g], {"Vehicle": 0.7}, fov_deg=60.0, max_range=75.0)["custom/Vehicle/all"]
    assert (q["tp"], q["fp"], q["fn"], q["num_pred"]) == (1, 1, 0, 2)
    assert q["ap"] == 1.0  # the TP has the higher score
    q = pseudo_label_quality([p], [g], {"Vehicle": 0.7}, ranges=None)["custom/Vehicle/all"]
    assert (q["tp"], q["fp"], q["fn"]) == (3, 1, 0)
    assert q["heading_flipped"] == pytest.approx(1 / 3) and q["size_error_rel"] == 0.0
