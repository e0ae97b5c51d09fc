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
