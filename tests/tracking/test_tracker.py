"""Flow-aware tracker (Sec. 3.2): update formulas, gates, termination, end-to-end, bad input."""

import numpy as np
import pytest

from fast3d.errors import ConfigError
from fast3d.geometry import transform_boxes
from fast3d.pseudo_labeling.synthetic import detections_from_gt, line_scene
from fast3d.records import Boxes, Flow
from fast3d.tracking import TrackerConfig, gate_velocity, track_sequence, weighted_update
from fast3d.tracking.motion import confirm_velocity, in_fov, mean_flow


def _world(frames, dets):
    return [d.with_(boxes=transform_boxes(d.boxes, f.pose), frame="world")
            for f, d in zip(frames, dets)]


def test_weighted_update_known_values():
    pred = np.array([[0.0, 0, 0, 4, 2, 1.5, 0.0]])
    det = np.array([[1.0, 2, 0, 5, 2, 1.5, np.radians(10)]])
    new, conf = weighted_update(pred, np.array([0.6]), det, np.array([0.9]), 30.0)
    # (0.6 * pred + 0.9 * det) / 1.5
    np.testing.assert_allclose(new[0, :6], [0.6, 1.2, 0, 4.6, 2, 1.5])
    np.testing.assert_allclose(new[0, 6], np.radians(6.0))
    np.testing.assert_allclose(conf, [(0.36 + 0.81) / 1.5])


def test_heading_kept_when_change_too_large():
    pred = np.array([[0.0, 0, 0, 4, 2, 1.5, 0.0]])
    det = np.array([[0.0, 0, 0, 4, 2, 1.5, np.radians(40)]])
    new, _ = weighted_update(pred, np.array([0.8]), det, np.array([0.8]), 30.0)
    assert new[0, 6] == 0.0
    flipped = det.copy()
    flipped[0, 6] = np.pi
    new, _ = weighted_update(pred, np.array([0.8]), flipped, np.array([0.8]), 30.0)
    assert new[0, 6] == 0.0


def test_velocity_gate():
    prev = np.array([[5.0, 0, 0], [5.0, 0, 0], [5.0, 0, 0], [0.1, 0, 0], [0.0, 0, 0]])
    has_prev = np.array([True, True, True, True, False])
    new = np.array([[6.0, 0, 0],          # +1 m/s: accepted
                    [7.0, 0, 0],          # +2 m/s: outlier
                    [5 * np.cos(0.7), 5 * np.sin(0.7), 0],  # 40 deg turn: outlier
                    [0.0, 0.5, 0],        # slow: direction not tested
                    [9.0, 9.0, 0]])       # no previous estimate: accepted
    v, acc = gate_velocity(new, np.ones(5, bool), prev, has_prev, 1.5, 30.0, 0.8)
    np.testing.assert_array_equal(acc, [True, False, False, True, True])
    np.testing.assert_allclose(v[1], prev[1])
    np.testing.assert_allclose(v[2], prev[2])
    v, acc = gate_velocity(new, np.zeros(5, bool), prev, has_prev, 1.5, 30.0, 0.8)
    assert not acc.any() and np.allclose(v[4], 0) and np.allclose(v[:4], prev[:4])


def test_confirm_velocity_starts_a_standing_track_seen_moving_twice():
    cur = np.array([[0.0, 0, 0], [0.0, 0, 0], [0.0, 0, 0], [5.0, 0, 0], [5.0, 0, 0]])
    new = np.array([[8.0, 0, 0], [8.0, 0, 0], [8.0, 0, 0], [5.5, 0, 0], [8.0, 0, 0]])
    has = np.ones(5, bool)
    _, acc = gate_velocity(new, has, cur, has, 1.5, 30.0, 0.8)
    assert acc.tolist() == [False, False, False, True, False]
    pending = np.array([[7.5, 0, 0], [3.0, 0, 0], [0.0, 0, 0], [9.0, 0, 0], [8.2, 0, 0]])
    has_pending = np.array([True, True, False, True, True])
    take, pend, has_pend = confirm_velocity(new, has, acc, cur, pending, has_pending,
                                            1.5, 30.0, 0.8)
    # standing, 8 agrees with the 7.5 rejected before: taken. 8 against 3, or with nothing
    # pending: the next pending estimate. An accepted estimate clears its pending one. A moving
    # track keeps the paper's gate (8 twice against 5 m/s: still rejected)
    assert take.tolist() == [True, False, False, False, False]
    assert has_pend.tolist() == [False, True, True, False, True]
    np.testing.assert_allclose(pend[[1, 2, 4]], new[[1, 2, 4]])
    np.testing.assert_allclose(pend[[0, 3]], 0.0)
    # no estimate this frame: nothing taken, nothing pending
    take, _, has_pend = confirm_velocity(new, np.zeros(5, bool), acc & False, cur, pending,
                                         has_pending, 1.5, 30.0, 0.8)
    assert not take.any() and not has_pend.any()


def test_a_wrong_first_flow_does_not_lock_the_track():
    # the flow misses the object in its first frame (zero), then is exact; detections only in
    # the first two frames. The paper's gate keeps the zero velocity for ever (every later
    # 8 m/s estimate changes it by more than 1.5 m/s) and the box stays behind; with the
    # confirmation the track moves again from the third frame on
    frames, flows = line_scene(15, velocity=(8.0, 0.0), ego_speed=3.0)
    flows[0] = Flow(np.zeros_like(flows[0].flow), dt=flows[0].dt, is_ground=flows[0].is_ground,
                    frame_id=flows[0].frame_id)
    keep = np.zeros(15, bool)
    keep[:2] = True
    dets = _world(frames, detections_from_gt(frames, keep))
    gt = np.array([transform_boxes(f.boxes.boxes, f.pose)[0] for f in frames])
    paper = track_sequence(frames, dets, flows, TrackerConfig(confirm_motion_change=False))
    assert np.allclose(paper.velocity[2:], 0.0)
    ts = track_sequence(frames, dets, flows)
    assert ts.num_tracks == 1 and len(ts) == 15 and len(paper) == 15
    np.testing.assert_allclose(ts.velocity[3:, 0], 8.0, atol=1e-3)
    # behind by half the first frame's 0.8 m (the detection's average), plus the one frame
    # whose estimate waited for its confirmation; from then on the box follows
    lag = gt[:len(ts), 0] - ts.boxes[:, 0]
    np.testing.assert_allclose(lag[2:], 1.2, atol=1e-3)
    assert gt[len(paper) - 1, 0] - paper.boxes[-1, 0] > 5.0


def test_mean_flow_and_fov():
    indptr = np.array([0, 2, 2, 3])
    indices = np.array([0, 1, 2])
    fl = Flow(np.array([[1.0, 0, 0], [3.0, 0, 0], [0, 2.0, 0]]), is_ground=np.array([0, 0, 1], bool))
    m, has = mean_flow(fl, 3, indptr, indices)
    np.testing.assert_allclose(m[0], [2, 0, 0])
    assert has.tolist() == [True, False, False]  # the third box holds only a ground point
    b = np.array([[10.0, 0, 0, 1, 1, 1, 0], [1.0, 5, 0, 1, 1, 1, 0], [-5.0, 0, 0, 1, 1, 1, 0]])
    assert in_fov(b, 60.0).tolist() == [True, False, False]
    assert in_fov(b, None).all()
    with pytest.raises(ValueError, match="vectors"):
        mean_flow(fl, 4, indptr, indices)


def test_flow_propagates_a_track_without_detections():
    frames, flows = line_scene(15, velocity=(8.0, 0.0), ego_speed=3.0)
    keep = np.zeros(15, bool)
    keep[:2] = True  # detected in the first two frames only
    ts = track_sequence(frames, _world(frames, detections_from_gt(frames, keep)), flows)
    assert ts.num_tracks == 1 and len(ts) == 15
    gt = np.array([transform_boxes(f.boxes.boxes, f.pose)[0] for f in frames])
    np.testing.assert_allclose(ts.boxes[:, :3], gt[:, :3], atol=1e-4)
    assert ts.is_detection.sum() == 2
    np.testing.assert_allclose(ts.velocity[2:, 0], 8.0, atol=1e-3)


def test_moving_track_ends_without_points_static_track_lives():
    vis = np.ones(12, bool)
    vis[6:] = False
    keep = np.zeros(12, bool)
    keep[:3] = True
    frames, flows = line_scene(12, velocity=(6.0, 0.0), visible=vis)
    ts = track_sequence(frames, _world(frames, detections_from_gt(frames, keep)), flows)
    assert ts.frame_index.max() == 5  # ended at the first frame without points
    frames, flows = line_scene(12, velocity=(0.0, 0.0), visible=vis)
    ts = track_sequence(frames, _world(frames, detections_from_gt(frames, keep)), flows)
    assert ts.frame_index.max() == 11  # static: kept while in the field of view


def test_static_track_ends_outside_fov():
    # ego drives past a parked object at x = 12: it leaves the +-60 deg FOV
    frames, flows = line_scene(40, start=(12.0, 4.0), velocity=(0.0, 0.0), ego_speed=8.0)
    keep = np.zeros(40, bool)
    keep[0] = True
    ts = track_sequence(frames, _world(frames, detections_from_gt(frames, keep)), flows)
    last = ts.frame_index.max()
    sensor = transform_boxes(ts.boxes[-1:], np.linalg.inv(frames[last].pose))
    nxt = transform_boxes(ts.boxes[-1:], np.linalg.inv(frames[last + 1].pose))
    assert in_fov(sensor, 60.0)[0] and not in_fov(nxt, 60.0)[0]


def test_unassigned_detections_start_tracks_and_classes_do_not_mix():
    frames, flows = line_scene(6)
    d = frames[0].boxes
    ped = Boxes(d.boxes, ["Pedestrian"], [0.85])
    dets = [Boxes.concatenate([Boxes(d.boxes, d.classes, [0.9]), ped])] + \
        [Boxes(f.boxes.boxes, f.boxes.classes, [0.9]) for f in frames[1:]]
    ts = track_sequence(frames, _world(frames, dets), flows)
    assert ts.num_tracks == 2
    assert sorted(ts.classes.tolist()) == ["Pedestrian", "Vehicle"]
    veh = ts.select_tracks(ts.classes == "Vehicle")
    assert veh.is_detection.all() and len(veh) == 6
    np.testing.assert_allclose(ts.scores[ts.row_classes == "Pedestrian"][0], 0.85)


def test_bad_input():
    frames, flows = line_scene(4)
    dets = detections_from_gt(frames, np.ones(4, bool))
    with pytest.raises(ValueError, match="world"):
        track_sequence(frames, dets, flows)  # sensor-frame boxes
    with pytest.raises(ValueError, match="detection sets"):
        track_sequence(frames, _world(frames, dets)[:3], flows)
    with pytest.raises(ValueError, match="flows"):
        track_sequence(frames, _world(frames, dets), flows[:2])
    with pytest.raises(ConfigError):
        TrackerConfig(association_iou="giou")
    with pytest.raises(ConfigError):
        TrackerConfig(moving_speed=0)


def test_empty_sequence_and_no_detections():
    frames, flows = line_scene(3)
    ts = track_sequence(frames, [Boxes.empty("world")] * 3, flows)
    assert len(ts) == 0 and ts.num_frames == 3
    assert [len(b) for b in ts.to_boxes()] == [0, 0, 0]
    assert len(track_sequence([], [], [])) == 0


def test_grid_points_in_boxes_equals_geometry():
    from fast3d.geometry import point_indices_in_boxes
    from fast3d.tracking.motion import points_in_boxes_grid
    from fast3d.tracking.threads import kernel_threads
    rng = np.random.default_rng(0)
    with kernel_threads():
        _compare_grid_with_geometry(rng, point_indices_in_boxes, points_in_boxes_grid)


def _compare_grid_with_geometry(rng, point_indices_in_boxes, points_in_boxes_grid):
    for trial in range(15):
        n, nb = int(rng.integers(0, 3000)), int(rng.integers(0, 25))
        pts = rng.uniform(-20, 20, (n, 4)).astype(np.float32)
        pts[:, 2] = rng.uniform(-2, 2, n)
        boxes = np.column_stack([rng.uniform(-20, 20, (nb, 2)), rng.uniform(-1, 1, nb),
                                 rng.uniform(0.3, 8, (nb, 3)), rng.uniform(-np.pi, np.pi, nb)])
        a = point_indices_in_boxes(pts, boxes)
        b = points_in_boxes_grid(pts, boxes, cell=float(rng.uniform(0.5, 4)))
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
