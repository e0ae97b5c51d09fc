"""Three-scale test-time augmentation (Sec. 3.1) with a scale-aware fake detector."""

import numpy as np
import pytest

from fast3d.detection import TTAConfig, detect_tta
from fast3d.detection.tta import merge_detections, scale_frame
from fast3d.errors import ConfigError
from fast3d.records import Boxes, Frame


class SizePriorDetector:
    """Finds the one object only when it appears 4 m long (a detector with a size bias): the
    object's true length is 5 m, so only the 0.8-scaled cloud reveals it."""

    def detect(self, frames):
        out = []
        for f in frames:
            length = f.points[:, 0].max() - f.points[:, 0].min()
            cx = f.points[:, 0].mean()
            if abs(length - 4.0) < 0.1:
                out.append(Boxes(np.array([[cx, 0, 0, 4.0, 1.6, 1.2, 0.0]]), np.array(["Vehicle"]),
                                 scores=np.array([0.9])))
            else:
                out.append(Boxes(np.array([[cx, 0, 0, length, 1.6, 1.2, 0.0]]),
                                 np.array(["Vehicle"]), scores=np.array([0.5])))
        return out


def _frame():
    x = np.linspace(10.0, 15.0, 50)
    pts = np.column_stack([x, np.zeros(50), np.zeros(50), np.ones(50)]).astype(np.float32)
    return Frame(pts, np.eye(4), 0.0, "s", 0, point_features=("intensity",))


def test_scale_frame_scales_xyz_only():
    f = scale_frame(_frame(), 0.8)
    np.testing.assert_allclose(f.points[:, :3], _frame().points[:, :3] * 0.8, rtol=1e-6)
    np.testing.assert_array_equal(f.points[:, 3], 1.0)


def test_tta_recovers_large_object_and_maps_back():
    (plain,) = SizePriorDetector().detect([_frame()])
    assert plain.scores.max() < 0.8  # missed at the confidence threshold without TTA
    (merged,) = detect_tta(SizePriorDetector(), [_frame()], TTAConfig())
    assert len(merged) == 1 and merged.scores[0] == pytest.approx(0.9)
    np.testing.assert_allclose(merged.boxes[0, 3], 5.0, rtol=1e-6)  # 4 m / 0.8
    np.testing.assert_allclose(merged.boxes[0, 0], 12.5, rtol=1e-6)


def test_merge_nms_and_threshold():
    a = Boxes(np.array([[10, 0, 0, 4, 2, 1.5, 0], [30, 0, 0, 4, 2, 1.5, 0]]),
              np.array(["Vehicle", "Vehicle"]), scores=np.array([0.85, 0.5]))
    b = Boxes(np.array([[10.2, 0, 0, 4, 2, 1.5, 0], [10.2, 0, 0, 0.8, 0.6, 1.7, 0]]),
              np.array(["Vehicle", "Pedestrian"]), scores=np.array([0.95, 0.81]))
    m = merge_detections([a, b], TTAConfig())
    assert sorted(m.classes.tolist()) == ["Pedestrian", "Vehicle"]
    assert m.scores[m.classes == "Vehicle"].tolist() == [pytest.approx(0.95)]
    assert len(merge_detections([Boxes.empty()], TTAConfig())) == 0


def test_tta_config_checks():
    assert TTAConfig().scales == (0.8, 1.0, 1.2) and TTAConfig().score_threshold == 0.8
    with pytest.raises(ConfigError):
        TTAConfig(scales=(0.0, 1.0))
    with pytest.raises(ConfigError):
        TTAConfig(score_threshold=1.5)


class HeightPriorDetector:
    """Sees the object's extent along x and its height (z), and reports a box of them: a 1.5 m
    tall object is only found (score 0.9) when it still looks 1.5 m tall."""

    def detect(self, frames):
        out = []
        for f in frames:
            p = f.points
            length, height = np.ptp(p[:, 0]), np.ptp(p[:, 2])
            score = 0.9 if abs(height - 1.5) < 0.05 and abs(length - 4.0) < 0.1 else 0.5
            out.append(Boxes(np.array([[p[:, 0].mean(), 0, p[:, 2].mean(), length, 1.6, height, 0.0]]),
                             np.array(["Vehicle"]), scores=np.array([score])))
        return out


def _tall_frame():
    """A 5 m long, 1.5 m tall column of points from x = 10 to 15, z = -1.5 to 0."""
    x, z = np.meshgrid(np.linspace(10.0, 15.0, 20), np.linspace(-1.5, 0.0, 6))
    pts = np.column_stack([x.ravel(), np.zeros(x.size), z.ravel(), np.ones(x.size)]).astype(np.float32)
    return Frame(pts, np.eye(4), 0.0, "s", 0, point_features=("intensity",))


def test_scale_frame_horizontal_keeps_height():
    f = scale_frame(_tall_frame(), 0.8, vertical=False)
    np.testing.assert_allclose(f.points[:, :2], _tall_frame().points[:, :2] * 0.8, rtol=1e-6)
    np.testing.assert_array_equal(f.points[:, 2:], _tall_frame().points[:, 2:])


def test_tta_horizontal_finds_object_a_uniform_scaling_shrinks():
    # uniform 0.8 makes the object 4 m long but 1.2 m tall: the height prior rejects it
    (uniform,) = detect_tta(HeightPriorDetector(), [_tall_frame()], TTAConfig())
    assert len(uniform) == 0
    (flat,) = detect_tta(HeightPriorDetector(), [_tall_frame()], TTAConfig(vertical=False))
    assert len(flat) == 1 and flat.scores[0] == pytest.approx(0.9)
    b = flat.boxes[0]
    np.testing.assert_allclose([b[0], b[3]], [12.5, 5.0], rtol=1e-6)  # x and length back by 1 / 0.8
    np.testing.assert_allclose([b[2], b[5]], [-0.75, 1.5], rtol=1e-6)  # z and height unchanged


class TwoClassDetector(HeightPriorDetector):
    """:class:`HeightPriorDetector`'s box, reported as a Vehicle and as a Pedestrian."""

    def detect(self, frames):
        return [Boxes.concatenate([b, b.with_(classes=np.array(["Pedestrian"]),
                                               boxes=b.boxes + [0, 50, 0, 0, 0, 0, 0])])
                for b in super().detect(frames)]


def test_tta_horizontal_for_some_classes_only():
    cfg = TTAConfig(horizontal_classes=("Pedestrian",))
    (m,) = detect_tta(TwoClassDetector(), [_tall_frame()], cfg)
    # only the pedestrian comes from the x-y scaling, where the height prior finds the object
    assert m.classes.tolist() == ["Pedestrian"]
    np.testing.assert_allclose(m.boxes[0, [3, 5]], [5.0, 1.5], rtol=1e-6)
    (both,) = detect_tta(TwoClassDetector(), [_tall_frame()], TTAConfig(vertical=False))
    assert sorted(both.classes.tolist()) == ["Pedestrian", "Vehicle"]


def test_tta_passes_list_each_forward_pass_once():
    from fast3d.detection import tta_passes
    assert tta_passes(TTAConfig()) == [(0.8, True), (1.0, True), (1.2, True)]
    assert tta_passes(TTAConfig(vertical=False)) == [(0.8, False), (1.0, True), (1.2, False)]
    assert tta_passes(TTAConfig(horizontal_classes=("Pedestrian",))) == [
        (0.8, True), (0.8, False), (1.0, True), (1.2, True), (1.2, False)]
    assert tta_passes(TTAConfig(scales=(1.0,))) == [(1.0, True)]


def _old_detect_tta(detector, frames, cfg):
    """detect_tta as it was before the passes were split out (commit c46bb57): the reference."""
    from fast3d.detection.tta import detect_scaled, merge_detections
    per_scale = []
    split = cfg.vertical and bool(cfg.horizontal_classes)
    flat = np.asarray(cfg.horizontal_classes, dtype=object)
    for s in cfg.scales:
        if s == 1.0:
            per_scale.append(detector.detect(frames))
            continue
        for vertical in ((True, False) if split else (cfg.vertical,)):
            dets = detect_scaled(detector, frames, s, vertical)
            if split:
                dets = [d.select(np.isin(d.classes.astype(object), flat) != vertical) for d in dets]
            per_scale.append(dets)
    return [merge_detections([p[i] for p in per_scale], cfg) for i in range(len(frames))]


@pytest.mark.parametrize("cfg", [
    TTAConfig(), TTAConfig(vertical=False), TTAConfig(horizontal_classes=("Pedestrian",)),
    TTAConfig(horizontal_classes=("Pedestrian",), score_threshold=0.0),
    TTAConfig(scales=(1.0,), score_threshold=0.0), TTAConfig(scales=(0.8, 1.2)),
    TTAConfig(scales=(0.8, 0.8, 1.0, 1.0), horizontal_classes=("Vehicle",))])
def test_detect_tta_from_passes_matches_the_single_loop(tmp_path, cfg):
    """Passes written to disk and merged (as a run does) give the single loop's boxes."""
    from fast3d.data.boxes_io import read_sequence_boxes, write_sequence_boxes
    from fast3d.detection import merge_passes, tta_passes
    from fast3d.detection.tta import detect_scaled
    frames = [_tall_frame(), _frame()]
    stored = []
    for k, (s, v) in enumerate(tta_passes(cfg)):
        path = write_sequence_boxes(tmp_path / f"{k}.npz", "s", detect_scaled(TwoClassDetector(), frames, s, v))
        stored.append(read_sequence_boxes(path)[1])
    want = _old_detect_tta(TwoClassDetector(), frames, cfg)
    for got in (merge_passes(stored, cfg), detect_tta(TwoClassDetector(), frames, cfg)):
        assert len(got) == len(want)
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g.boxes, w.boxes)
            np.testing.assert_array_equal(g.scores, w.scores)
            assert g.classes.tolist() == w.classes.tolist()
    assert detect_tta(TwoClassDetector(), [], cfg) == []
    with pytest.raises(ValueError, match="passes given for the"):
        merge_passes([[]] * (len(tta_passes(cfg)) + 1), cfg)


def _car_points(length=4.6, width=2.0, height=1.6, x0=20.0, n=12, ground=True):
    """A car's surface points (its box at x0, 0, height / 2) and, optionally, flat ground."""
    a, b = 0.48 * length, 0.48 * width  # inside the box, not on its faces
    gx, gy, gz = np.meshgrid(np.linspace(-a, a, n), np.linspace(-b, b, n),
                             np.linspace(0.35, 0.98 * height, n), indexing="ij")
    car = np.column_stack([gx.ravel() + x0, gy.ravel(), gz.ravel()])
    parts = [car]
    if ground:
        ux, uy = np.meshgrid(np.linspace(x0 - 6, x0 + 6, 60), np.linspace(-4, 4, 40), indexing="ij")
        parts.append(np.column_stack([ux.ravel(), uy.ravel(), np.full(ux.size, 0.05)]))
    return np.concatenate(parts).astype(np.float32)


def _scaled_candidates(x0=20.0):
    """The same car as three passes see it: too small (1 / 1.2 of the size), right, too large
    (1 / 0.8), the too-small one most confident (as the anchor head's passes, session 24)."""
    sizes = [(3.83, 1.67, 1.33), (4.6, 2.0, 1.6), (5.75, 2.5, 2.0)]
    boxes = np.array([[x0, 0, h / 2, l, w, h, 0.0] for l, w, h in sizes])
    return boxes, np.array([0.95, 0.9, 0.93])


def test_tightest_merge_keeps_the_box_that_fits_the_points_not_the_most_confident():
    from fast3d.detection.tta import tightest_in_clusters
    boxes, scores = _scaled_candidates()
    cls = np.array(["Vehicle"] * 3)
    cfg = dict(iou_threshold=0.25, share=1.0, floor=0.3, min_score=0.8)
    assert tightest_in_clusters(boxes, scores, cls, _car_points(), **cfg).tolist() == [1]
    # a smaller object: the smallest box now holds all of its points (either shift direction)
    small = _car_points(3.8, 1.6, 1.3)
    assert tightest_in_clusters(boxes, scores, cls, small, **cfg).tolist() == [0]
    # without the floor the ground under the large box outweighs the car's points
    assert tightest_in_clusters(boxes, scores, cls, _car_points(), **{**cfg, "floor": 0.0}).tolist() == [2]
    # the NMS merge keeps the most confident box
    pb = [Boxes(boxes[[k]], cls[[k]], scores=scores[[k]]) for k in range(3)]
    nms = merge_detections(pb, TTAConfig())
    tight = merge_detections(pb, TTAConfig(merge="tightest"), _car_points())
    assert nms.boxes[0, 3] == pytest.approx(3.83) and tight.boxes[0, 3] == pytest.approx(4.6)
    assert tight.scores.tolist() == [pytest.approx(0.9)]  # the kept box keeps its own score


def test_tightest_merge_groups_classes_and_scores():
    from fast3d.detection.tta import tightest_in_clusters
    boxes, scores = _scaled_candidates()
    far = boxes + np.array([30.0, 0, 0, 0, 0, 0, 0])
    pts = np.concatenate([_car_points(), _car_points(x0=50.0)])
    allb = np.concatenate([boxes, far, boxes[[1]]])
    alls = np.concatenate([scores * 0.9, scores, [0.99]])
    cls = np.array(["Vehicle"] * 6 + ["Cyclist"])
    keep = tightest_in_clusters(allb, alls, cls, pts, 0.25, 0.9, 0.3, 0.8)
    # one box per group and class, by descending group score: the cyclist, the far car, the near car
    assert keep.tolist() == [6, 4, 1]
    # a right-sized box below the confidence threshold is not chosen; a group with no box
    # above it keeps its most confident one (dropped later by the threshold)
    low = np.array([0.95, 0.5, 0.93])
    assert tightest_in_clusters(boxes, low, cls[:3], _car_points(), 0.25, 0.9, 0.3, 0.8).tolist() == [2]
    assert tightest_in_clusters(boxes, low * 0.5, cls[:3], _car_points(), 0.25, 0.9, 0.3, 0.8).tolist() == [0]
    assert tightest_in_clusters(np.zeros((0, 7)), np.zeros(0), cls[:0], pts, 0.25, 0.9, 0.3, 0.8).size == 0
    # a group none of whose boxes holds a point keeps its most confident box, not the smallest
    assert tightest_in_clusters(boxes, scores, cls[:3], np.zeros((0, 3)), 0.25, 1.0, 0.3, 0.8).tolist() == [0]
    assert tightest_in_clusters(boxes, [0.9, 0.95, 0.93], cls[:3], [], 0.25, 1.0, 0.3, 0.8).tolist() == [1]
    with pytest.raises(ValueError, match="3 boxes, 2 scores"):
        tightest_in_clusters(boxes, scores[:2], cls[:3], pts, 0.25, 1.0, 0.3, 0.8)


def test_tightest_merge_needs_points_and_valid_settings():
    from fast3d.detection import merge_passes
    cfg = TTAConfig(merge="tightest")
    b = Boxes(np.array([[10, 0, 0.8, 4, 2, 1.6, 0]]), np.array(["Vehicle"]), scores=np.array([0.9]))
    with pytest.raises(ValueError, match="needs the frame's points"):
        merge_detections([b], cfg)
    with pytest.raises(ValueError, match="needs the 1 frames' points, got none"):
        merge_passes([[b]] * 3, cfg)
    with pytest.raises(ConfigError, match="merge must be"):
        TTAConfig(merge="wbf")
    with pytest.raises(ConfigError, match="tight_share"):
        TTAConfig(merge="tightest", tight_share=0.0)
    # the score a chosen box needs: the output's threshold, unless set (a later threshold)
    assert TTAConfig(merge="tightest", score_threshold=0.9).min_score_to_choose == 0.9
    assert TTAConfig(score_threshold=0.0, tight_min_score=0.8).min_score_to_choose == 0.8


class SourceSizedCarDetector:
    """Reports a source-sized car (4.6 x 2.0 x 1.6 m) at the points' centre, more confident the
    larger the cloud looks: the 1.2 pass's box (3.83 m once mapped back) wins the NMS."""

    def detect(self, frames):
        out = []
        for f in frames:
            car = f.points[f.points[:, 2] > 0.3 * (f.points[:, 2].max() / 1.6)]
            cx, cy = car[:, 0].mean(), car[:, 1].mean()
            ext = float(np.ptp(car[:, 0]))
            out.append(Boxes(np.array([[cx, cy, 0.8, 4.6, 2.0, 1.6, 0.0]]), np.array(["Vehicle"]),
                             scores=np.array([min(0.99, 0.85 + 0.02 * ext)])))
        return out


def test_tightest_merge_from_stored_passes_matches_detect_tta(tmp_path):
    """A run's merge of stored passes (with the frames' points) equals detect_tta, and keeps the
    right-sized box where the NMS keeps the most confident, too-small one."""
    from fast3d.data.boxes_io import read_sequence_boxes, write_sequence_boxes
    from fast3d.detection import merge_passes, tta_passes
    from fast3d.detection.tta import detect_scaled
    cfg = TTAConfig(merge="tightest", score_threshold=0.0, tight_min_score=0.8)
    pts = np.column_stack([_car_points(), np.ones(len(_car_points()))]).astype(np.float32)
    frames = [Frame(pts, np.eye(4), 0.0, "s", i, point_features=("intensity",)) for i in range(2)]
    det = SourceSizedCarDetector()
    stored = [read_sequence_boxes(write_sequence_boxes(
        tmp_path / f"{k}.npz", "s", detect_scaled(det, frames, s, v)))[1]
        for k, (s, v) in enumerate(tta_passes(cfg))]
    want = detect_tta(det, frames, cfg)
    got = merge_passes(stored, cfg, frames)
    assert [len(w) for w in want] == [len(g) for g in got] == [1, 1]
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g.boxes, w.boxes)
        np.testing.assert_array_equal(g.scores, w.scores)
    assert got[0].boxes[0, 3] == pytest.approx(4.6)  # the unscaled pass's box fits the car
    nms = detect_tta(det, frames, TTAConfig(score_threshold=0.0))
    assert nms[0].boxes[0, 3] == pytest.approx(4.6 / 1.2)  # NMS: the most confident, too small
