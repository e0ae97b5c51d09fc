"""Per-stage quality scores: known values, ignored ground truth, ranges, rendering."""

import numpy as np

from fast3d.pseudo_labeling.quality import QualityConfig, quality, quality_markdown, stage_quality
from fast3d.records import Boxes


def _gt():
    b = np.array([[10.0, 0, 0, 4, 2, 1.5, 0], [40, 5, 0, 4, 2, 1.5, 0], [20, 1, 0, .8, .8, 1.7, 0]])
    return Boxes(b, ["Vehicle", "Vehicle", "Pedestrian"], num_points=[100, 20, 30])


def test_perfect_and_shifted():
    gt = [_gt(), _gt()]
    q = quality(gt, gt)
    v = q["Vehicle"]["all"]
    assert (v["tp"], v["fp"], v["fn"], v["precision"], v["recall"], v["ap"]) == (4, 0, 0, 1, 1, 1)
    assert v["center_err_m"] == 0
    assert q["Vehicle"]["0-30m"]["num_gt"] == 2 and q["Vehicle"]["30-50m"]["num_gt"] == 2
    shifted = [g.with_(boxes=g.boxes + [1.0, 0, 0, 0, 0, 0, 0]) for g in gt]
    q = quality(shifted, gt)
    assert q["Vehicle"]["all"]["tp"] == 0 and q["Vehicle"]["all"]["recall"] == 0
    bev = quality(shifted, gt, QualityConfig(iou_thresholds=(("Vehicle", 0.5),)))
    assert bev["Vehicle"]["all"]["tp"] == 4  # IoU 3/5 = 0.6 >= 0.5


def test_ap_orders_by_score_and_duplicates_are_fp():
    gt = _gt().select(np.array([True, False, False]))
    dup = Boxes(np.repeat(gt.boxes, 2, axis=0), ["Vehicle"] * 2, [0.9, 0.3])
    v = quality([dup], [gt])["Vehicle"]["all"]
    assert (v["tp"], v["fp"], v["ap"]) == (1, 1, 1.0)
    low_first = Boxes(np.vstack([gt.boxes + [0, 9, 0, 0, 0, 0, 0], gt.boxes]), ["Vehicle"] * 2, [0.9, 0.3])
    assert quality([low_first], [gt])["Vehicle"]["all"]["ap"] == 0.5


def test_ground_truth_without_points_is_removed_waymo_protocol():
    gt = _gt().with_(num_points=[100, 0, 30])
    q = quality([_gt()], [gt])["Vehicle"]["all"]
    # the label on the empty car is a false positive (Waymo: empty ground truth is removed)
    assert (q["tp"], q["fp"], q["num_gt"]) == (1, 1, 1)


def test_range_bins_use_3d_distance():
    # BEV distance 29.9 m, 3-D distance 30.05 m: the 30-50 m bin (Waymo's RANGE breakdown)
    gt = Boxes(np.array([[29.9, 0, 3.0, 4, 2, 1.5, 0]]), ["Vehicle"], num_points=[10])
    q = quality([gt], [gt])["Vehicle"]
    assert q["0-30m"]["num_gt"] == 0 and q["30-50m"]["tp"] == 1


def test_outside_fov_and_range_not_scored():
    gt = Boxes(np.array([[0.0, 20, 0, 4, 2, 1.5, 0], [90, 0, 0, 4, 2, 1.5, 0]]), ["Vehicle"] * 2)
    q = quality([gt], [gt])["Vehicle"]["all"]
    assert q["num_gt"] == 0 and q["tp"] + q["fp"] == 0


def test_report_and_markdown():
    gt = [_gt()]
    rep = stage_quality({"thresholded": gt, "completed": gt}, gt)
    assert rep["schema"] == "fast3d.pseudo_label_quality"
    md = quality_markdown(rep)
    assert "| completed | Vehicle | 100.0 | 100.0 |" in md and md.rstrip().endswith("| 0.0 |")
    assert "| Cyclist |" not in md  # no ground truth and no boxes: row omitted


def test_is_a_view_of_the_evaluation_scorer():
    from fast3d.evaluation import pseudo_label_quality
    rng = np.random.default_rng(0)
    gt, pred = [], []
    for _ in range(5):
        g = Boxes(np.column_stack([rng.uniform(5, 60, 6), rng.uniform(-8, 8, 6), np.zeros(6),
                                   np.full(6, 4.5), np.full(6, 1.9), np.full(6, 1.6), np.zeros(6)]),
                  ["Vehicle"] * 6, num_points=np.full(6, 50))
        p = g.with_(boxes=g.boxes + np.column_stack([rng.normal(0, 0.3, (6, 2)), np.zeros((6, 5))]),
                    scores=rng.uniform(0.5, 1, 6))
        gt.append(g)
        pred.append(p)
    mine = quality(pred, gt)["Vehicle"]
    theirs = pseudo_label_quality(pred, gt, {"Vehicle": 0.7}, fov_deg=60.0, max_range=75.0)
    assert 0 < mine["all"]["tp"] < 30
    for name, key in (("all", "all"), ("30-50m", "30-50")):
        t = theirs[f"custom/Vehicle/{key}"]
        assert (mine[name]["tp"], mine[name]["fp"], mine[name]["fn"]) == (t["tp"], t["fp"], t["fn"])
        assert mine[name]["ap"] == t["ap"] and mine[name]["center_err_m"] == t["translation_error"]
