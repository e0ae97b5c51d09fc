import numpy as np
import pytest

from fast3d.baselines import KalmanTrackerConfig, track_kalman
from fast3d.records import Boxes


def _moving(n_frames, v=1.0, y=0.0, cls="Vehicle", skip=(), size=(4.0, 1.8, 1.5), x0=0.0):
    out = []
    for n in range(n_frames):
        if n in skip:
            out.append(None)
            continue
        out.append((np.array([[x0 + v * n, y, 1.0, *size, 0.0]]), cls))
    return out


def _frames(*objs):
    n = len(objs[0])
    per = []
    for i in range(n):
        rows = [o[i] for o in objs if o[i] is not None]
        if not rows:
            per.append(Boxes.empty("world"))
            continue
        per.append(Boxes(np.concatenate([r[0] for r in rows]), np.array([r[1] for r in rows]),
                         np.full(len(rows), 0.9), num_points=np.full(len(rows), 50),
                         frame="world"))
    return per


def test_single_object_one_track_and_velocity():
    dets = _frames(_moving(10, v=0.5))
    out = track_kalman(dets, np.arange(10) * 0.1)
    assert out.num_tracks == 1
    assert all(len(b) == 1 for b in out.per_frame())
    assert all(h.all() for h in out.hits())
    np.testing.assert_allclose(out.per_frame()[-1].boxes[0, 0], 4.5, atol=0.3)


def test_gap_is_filled_by_prediction():
    dets = _frames(_moving(12, v=0.5, skip=(6,)))
    out = track_kalman(dets, np.arange(12) * 0.1)
    assert out.num_tracks == 1
    assert len(out.per_frame()[6]) == 1 and not out.hits()[6][0]
    # constant-velocity prediction lands near the true position 3.0
    assert abs(out.per_frame()[6].boxes[0, 0] - 3.0) < 0.5
    assert out.per_frame()[6].num_points[0] == -1


def test_two_objects_and_classes_kept_apart():
    a = _moving(8, v=0.5, y=0.0)
    b = _moving(8, v=-0.2, y=0.5, cls="Pedestrian", size=(0.8, 0.8, 1.7), x0=2.0)
    out = track_kalman(_frames(a, b), np.arange(8) * 0.1)
    assert out.num_tracks == 2
    for boxes in out.per_frame():
        for c in ("Vehicle", "Pedestrian"):
            assert len(np.unique(boxes.track_ids[boxes.classes == c])) == 1


def test_unconfirmed_late_false_positive_dropped_and_trailing_coasts_trimmed():
    obj = _moving(10, v=0.5)
    fp = [None] * 10
    fp[6] = (np.array([[30.0, 30.0, 1.0, 4.0, 1.8, 1.5, 0.0]]), "Vehicle")
    ending = _moving(10, v=0.0, y=-10.0, skip=(5, 6, 7, 8, 9))
    out = track_kalman(_frames(obj, fp, ending), np.arange(10) * 0.1)
    assert not any((b.boxes[:, 0] > 20).any() for b in out.per_frame())
    # the object that vanished after frame 4 has no states after its last hit
    assert not any((b.boxes[:, 1] < -5).any() for b in out.per_frame()[5:])
    assert all((b.boxes[:, 1] < -5).sum() == 1 for b in out.per_frame()[:5])


def test_empty_and_bad_input():
    out = track_kalman([Boxes.empty("world")] * 3, [0.0, 0.1, 0.2])
    assert out.num_tracks == 0 and len(out.per_frame()) == 3
    with pytest.raises(ValueError, match="world"):
        track_kalman([Boxes(np.zeros((1, 7)) + 1, ["Vehicle"])], [0.0])
    with pytest.raises(ValueError, match="timestamps"):
        track_kalman(_frames(_moving(3)), [0.0, 0.1])
    with pytest.raises(ValueError, match="increasing"):
        track_kalman(_frames(_moving(3)), [0.0, 0.2, 0.1])
    with pytest.raises(ValueError):
        KalmanTrackerConfig(iou_threshold=1.5)


def test_velocity_estimate_and_trackset():
    dets = _frames(_moving(10, v=0.5))
    out = track_kalman(dets, np.arange(10) * 0.1)
    # 0.5 m per 0.1 s = 5 m/s along x
    assert out.velocity[-1, 0] == pytest.approx(5.0, abs=0.5)
    ts = pytest.importorskip("fast3d.tracking.trackset")
    tset = out.to_trackset()
    assert isinstance(tset, ts.TrackSet)
    assert tset.num_tracks == 1 and len(tset) == 10 and tset.is_detection.all()
    assert tset.to_boxes()[3].boxes[0, 0] == pytest.approx(out.per_frame()[3].boxes[0, 0])


def test_trackset_point_counts_match_the_flow_trackers():
    """to_trackset(frames, flows) fills num_points / object_points as the flow-aware tracker does
    (same boxes -> same counts; object points exclude ground and the box's bottom 30 %)."""
    from fast3d.geometry import transform_boxes
    from fast3d.pseudo_labeling.synthetic import detections_from_gt, line_scene
    from fast3d.tracking import track_sequence
    frames, flows = line_scene(12, velocity=(0.0, 0.0), points=200)
    dets = [d.with_(boxes=transform_boxes(d.boxes, f.pose), frame="world")
            for f, d in zip(frames, detections_from_gt(frames, np.ones(12, bool)))]
    ref = track_sequence(frames, dets, flows)  # exact detections of a static car: state = GT
    kal = track_kalman(dets, [f.timestamp for f in frames])
    # same boxes as the flow tracker's, so the counts must agree row by row
    kal = type(kal)(kal.track_id, kal.frame_index, ref.boxes.copy(), kal.scores, kal.is_detection,
                    kal.det_boxes, kal.det_num_points, kal.velocity, kal.classes, kal.num_frames)
    ts = kal.to_trackset(frames, flows)
    np.testing.assert_array_equal(ts.num_points, ref.num_points)
    np.testing.assert_array_equal(ts.object_points, ref.object_points)
    assert (ts.object_points > 0).all() and (ts.object_points < ts.num_points).all()  # ground out
    np.testing.assert_array_equal(ts.det_num_points, ref.det_num_points)
    # without flows the ground flags are unknown: only the upper-70 % rule applies
    no_flow = kal.to_trackset(frames)
    assert (no_flow.object_points >= ts.object_points).all()
    assert (kal.to_trackset().object_points == -1).all()  # no frames: unknown
    with pytest.raises(ValueError):
        kal.to_trackset(frames[:3])
