"""Recovery by flow consistency and backward completion (Sec. 3.3), and the stage pipeline."""

import numpy as np
import pytest

from fast3d.errors import ConfigError
from fast3d.geometry import iou_bev, transform_boxes
from fast3d.pseudo_labeling.synthetic import detections_from_gt, line_scene
from fast3d.records import Flow
from fast3d.refinement import (STAGES, RefinementConfig, backward_complete, propagate_by_flow,
                               recover_tracks, refine)
from fast3d.tracking import track_sequence


def _gt_world(frames):
    return np.array([transform_boxes(f.boxes.boxes, f.pose)[0] for f in frames])


def _removed_track(frames, det_frames, make_tracks, offset=0.0):
    gw = _gt_world(frames)
    rows = []
    for f in range(det_frames[0], det_frames[-1] + 1):
        b = gw[f].copy()
        b[1] += offset
        rows.append({"track": 7, "frame": f, "det": f in det_frames, "box": b, "pts": 60})
    return make_tracks(rows, num_frames=len(frames))


def test_propagation_by_exact_flow_follows_the_object():
    frames, flows = line_scene(12, velocity=(6.0, 1.0), ego_speed=4.0)
    gw = _gt_world(frames)
    out = propagate_by_flow(frames, flows, gw[2:3], np.array([2]), np.array([10]), RefinementConfig())
    assert np.isnan(out[0, :2, 0]).all() and np.isnan(out[0, 11, 0])
    np.testing.assert_allclose(out[0, 2:11, :3], gw[2:11, :3], atol=1e-4)


def test_moving_track_recovered_only_when_flow_consistent(make_tracks):
    frames, flows = line_scene(12, velocity=(6.0, 0.0))
    removed = _removed_track(frames, [0, 10], make_tracks)  # hit ratio 2 / 11: filtered out
    rec, cand, score = recover_tracks(removed, frames, flows)
    assert cand.tolist() == [True] and score[0] == 1.0
    assert rec.ids.tolist() == [7] and (rec.origin == 1).all()
    zero = [Flow(np.zeros((len(f.points), 3))) for f in frames]
    rec, cand, score = recover_tracks(removed, frames, zero)  # flow says "static": inconsistent
    assert cand.tolist() == [True] and score[0] == 0.0 and rec.num_tracks == 0


def test_overlapping_detections_are_not_recovery_candidates(make_tracks):
    frames, flows = line_scene(12, velocity=(0.5, 0.0))  # moves 0.5 m: detections overlap
    removed = _removed_track(frames, [0, 10], make_tracks)
    rec, cand, _ = recover_tracks(removed, frames, flows)
    assert cand.tolist() == [False] and rec.num_tracks == 0


def test_backward_completion_extends_to_where_points_start():
    vis = np.ones(15, bool)
    vis[:3] = False  # the object has no points in frames 0-2 (ground points remain in its box)
    frames, flows = line_scene(15, velocity=(7.0, 0.0), ego_speed=3.0, visible=vis)
    keep = np.zeros(15, bool)
    keep[8:] = True  # detected late
    dets = [d.with_(boxes=transform_boxes(d.boxes, f.pose), frame="world")
            for f, d in zip(frames, detections_from_gt(frames, keep))]
    ts = track_sequence(frames, dets, flows)
    assert ts.frame_index.min() == 8
    done = backward_complete(ts, frames, flows)
    assert done.frame_index.min() == 3
    new = done.origin == 2
    assert new.sum() == 5 and not done.is_detection[new].any()
    gw = _gt_world(frames)
    np.testing.assert_allclose(done.boxes[new, :3], gw[3:8, :3], atol=1e-3)
    # backward rows count their object points (upper 70 %, no ground) like the tracker's rows
    assert (done.object_points[new] > 0).all()
    assert (done.object_points[new] <= done.num_points[new]).all()
    np.testing.assert_array_equal(done.object_points[~new], ts.object_points)
    capped = backward_complete(ts, frames, flows, RefinementConfig(backward_max_frames=2))
    assert capped.frame_index.min() == 6


def test_backward_stops_at_another_tracks_box(make_tracks):
    frames, flows = line_scene(10, velocity=(5.0, 0.0))
    gw = _gt_world(frames)
    rows = [{"track": 1, "frame": f, "box": gw[f], "vel": [5.0, 0, 0]} for f in range(5, 10)]
    rows += [{"track": 0, "frame": f, "box": gw[f]} for f in range(0, 3)]  # earlier duplicate
    ts = make_tracks(rows, num_frames=10)
    done = backward_complete(ts, frames, flows)
    t1 = done.frame_index[done.track_id == 1]
    assert t1.min() == 3  # frames 4, 3 added; frame 2 holds track 0's box


def test_refine_stages_on_a_scene():
    frames, flows = line_scene(20, velocity=(6.0, 0.0), ego_speed=2.0)
    keep = np.zeros(20, bool)
    keep[[6, 8, 9, 12, 15, 16, 18]] = True
    dets = [d.with_(boxes=transform_boxes(d.boxes, f.pose), frame="world")
            for f, d in zip(frames, detections_from_gt(frames, keep))]
    stages = refine(track_sequence(frames, dets, flows), frames, flows)
    assert tuple(stages) == STAGES
    assert len(stages["completed"]) == 20  # backward completion adds frames 0-5
    gw = _gt_world(frames)
    iou = np.diag(iou_bev(stages["completed"].boxes, gw[stages["completed"].frame_index]))
    assert iou.min() > 0.9


# ---- departures from the paper for precision (RefinementConfig docs): motion check, tails, anchor

def test_observed_velocity_is_the_slope_of_the_first_or_last_detections(make_tracks):
    from fast3d.refinement.backward import observed_velocity
    rows = [{"track": 1, "frame": f, "box": [2.0 * f if f < 10 else 20.0, 0, 0, 4, 2, 1.5, 0]}
            for f in range(15)]
    rows += [{"track": 2, "frame": f, "det": f in (3, 4)} for f in range(3, 6)]
    ts = make_tracks(rows)
    times = np.arange(20) * 0.1
    v, known = observed_velocity(ts, times, window=0.5, min_span=0.3)
    np.testing.assert_allclose(v[0], [20.0, 0, 0])  # 2 m per 0.1 s over frames 0-5
    assert known.tolist() == [True, False]  # track 2: detections span 0.1 s only
    v, known = observed_velocity(ts, times, window=0.5, min_span=0.3, at_end=True)
    np.testing.assert_allclose(v[0], [0.0, 0, 0], atol=1e-9)  # parked from frame 10 on


def test_backward_motion_check_stops_on_a_static_structure(make_tracks):
    """A track whose detections move at 1.5 m/s starts on a static object's points (flow 0):
    the paper's gates (1.5 m/s change allowed) and point test let it grow backwards over the
    structure; the motion check does not."""
    frames, flows = line_scene(16, velocity=(0.0, 0.0))  # the "structure": a static object
    gw = _gt_world(frames)
    rows = []
    for f in range(10, 16):
        b = gw[f].copy()
        b[0] += 0.15 * (f - 10)  # detections walk away at 1.5 m/s
        rows.append({"track": 3, "frame": f, "box": b, "vel": [1.5, 0, 0]})
    ts = make_tracks(rows, num_frames=16)
    paper = backward_complete(ts, frames, flows, RefinementConfig(backward_motion_check=False))
    assert paper.frame_index.min() == 0
    assert backward_complete(ts, frames, flows).frame_index.min() == 10


def test_recovered_tails_cut_where_motion_disagrees(make_tracks):
    from fast3d.refinement.recovery import trim_recovered_tails
    rows = [{"track": 1, "frame": f, "box": [0.5 * f, 0, 0, 4, 2, 1.5, 0], "vel": [5.0, 0, 0],
             "det": f <= 5} for f in range(8)]
    rows += [{"track": 1, "frame": f, "box": [3.5, 0, 0, 4, 2, 1.5, 0], "det": False}
             for f in range(8, 12)]  # stopped (flow 0) where the object went on
    ts = make_tracks(rows)
    times = np.arange(20) * 0.1
    frames_kept = lambda mode: trim_recovered_tails(  # noqa: E731
        ts, times, RefinementConfig(recovery_tail=mode)).frame_index.tolist()
    assert frames_kept("keep") == list(range(12))
    assert frames_kept("cut") == list(range(6))
    assert frames_kept("motion") == list(range(8))


def test_recovered_track_reanchored_on_its_detections(make_tracks):
    """First detection 0.3 m off, the others exact: the tracker's states keep the offset, the
    re-anchored boxes keep a third of it (mean offset over the three detections)."""
    frames, flows = line_scene(12, velocity=(6.0, 0.0))
    gw = _gt_world(frames)
    ts = _removed_track(frames, [0, 5, 10], make_tracks, offset=0.3)  # states 0.3 m off
    det = gw[np.arange(11)].copy()
    det[0, 1] += 0.3
    ts = ts.with_rows(det_boxes=det)
    old, _, _ = recover_tracks(ts, frames, flows, RefinementConfig(recovery_anchor="tracker"))
    np.testing.assert_allclose(old.boxes[:, 1] - gw[:11, 1], 0.3)
    new, _, _ = recover_tracks(ts, frames, flows, RefinementConfig(recovery_anchor_bandwidth=None))
    np.testing.assert_allclose(new.boxes[:, 1] - gw[:11, 1], 0.1, atol=1e-4)
    np.testing.assert_allclose(new.boxes[:, 3:], old.boxes[:, 3:])  # size, heading untouched


def test_reanchoring_bandwidth_follows_a_drifting_flow(make_tracks):
    """Flow 10 % too slow: the propagated trajectory falls 0.6 m behind in 1 s. One offset per
    track (the mean of 0, 0.3, 0.6 m) leaves 0.3 m at the end; time-local offsets follow."""
    frames, flows = line_scene(12, velocity=(6.0, 0.0))
    slow = [f.__class__(f.flow * 0.9, dt=f.dt, is_ground=f.is_ground) for f in flows]
    gw = _gt_world(frames)
    ts = _removed_track(frames, [0, 5, 10], make_tracks)
    one, _, _ = recover_tracks(ts, frames, slow, RefinementConfig(recovery_anchor_bandwidth=None))
    np.testing.assert_allclose(one.boxes[-1, 0] - gw[10, 0], -0.3, atol=1e-3)
    local, _, _ = recover_tracks(ts, frames, slow, RefinementConfig(recovery_anchor_bandwidth=0.05))
    np.testing.assert_allclose(local.boxes[[0, 5, 10], 0], gw[[0, 5, 10], 0], atol=1e-3)


def test_new_fields_validated():
    for bad in (dict(recovery_tail="drop"), dict(recovery_anchor="best"),
                dict(recovery_anchor_detections=0), dict(backward_motion_window=0.0),
                dict(backward_motion_tolerance=-1.0)):
        with pytest.raises(ConfigError):
            RefinementConfig(**bad)


def test_recovered_rows_on_a_kept_tracks_object_are_dropped(make_tracks):
    from fast3d.refinement.recovery import drop_duplicate_rows
    kept = make_tracks([{"track": 1, "frame": f, "box": [0.5 * f, 0, 0, 4, 2, 1.5, 0]}
                        for f in range(6)])
    rec = make_tracks([{"track": 9, "frame": f, "box": [0.5 * f + 0.3, 0.2, 0, 4, 2, 1.5, 0]}
                       for f in range(4, 10)])  # frames 4-5 overlap track 1, 6-9 do not
    out = drop_duplicate_rows(rec, kept, 0.1)
    assert out.frame_index.tolist() == [6, 7, 8, 9]
    assert len(drop_duplicate_rows(rec, kept, 0.99)) == len(rec)  # nearly identical boxes only



def test_a_small_recovered_box_inside_a_kept_box_is_dropped(make_tracks):
    """A "cyclist" riding on a car: IoU with the car's box stays small, its own area is inside."""
    from fast3d.refinement.recovery import drop_duplicate_rows
    car = make_tracks([{"track": 1, "frame": f, "box": [0.5 * f, 0, 0, 4.4, 2.0, 1.6, 0]}
                       for f in range(5)])
    # frames 0-2 on the car's front half (all of its area inside, IoU ~0.08); 3-4 beside it
    rec = make_tracks([{"track": 9, "frame": f, "cls": "Cyclist",
                        "box": [0.5 * f + 1.2, 0.0 if f < 3 else 2.5, 0, 1.5, 0.5, 1.2, 0]}
                       for f in range(5)])
    assert len(drop_duplicate_rows(rec, car, 0.1)) == 5  # the IoU test alone keeps them
    out = drop_duplicate_rows(rec, car, 0.1, inside=0.5)
    assert out.frame_index.tolist() == [3, 4]
    assert len(drop_duplicate_rows(rec, car, None, None)) == 5
    for bad in (0.0, 1.0, 1.5):  # 1: nothing is more than all inside (a no-op)
        with pytest.raises(ConfigError):
            RefinementConfig(recovery_duplicate_inside=bad)
        with pytest.raises(ConfigError, match="duplicate_inside"):
            RefinementConfig(duplicate_inside=bad)


def test_inside_share_partial_and_rotated(make_tracks):
    from fast3d.refinement.recovery import drop_duplicate_rows, inside_share
    kept_box = np.array([[0.0, 0, 0, 4, 2, 1.5, 0]])  # x in [-2, 2], y in [-1, 1]
    rows = np.array([[2.2, 0, 0, 2, 0.5, 1, 0],          # x in [1.2, 3.2]: 40 % inside
                     [1.8, 0, 0, 2, 0.5, 1, 0],          # x in [0.8, 2.8]: 60 % inside
                     [0.0, 0, 0, 1.5, 0.5, 1, np.pi / 2],  # rotated, all inside
                     [5.0, 0, 0, 1.5, 0.5, 1, 0]])       # apart
    share = inside_share(iou_bev(rows, kept_box), rows, kept_box)[:, 0]
    np.testing.assert_allclose(share, [0.4, 0.6, 1.0, 0.0], atol=1e-9)
    kept = make_tracks([{"track": 1, "frame": f, "box": kept_box[0]} for f in range(4)])
    rec = make_tracks([{"track": 9, "frame": f, "cls": "Cyclist", "box": rows[f]} for f in range(4)])
    out = drop_duplicate_rows(rec, kept, None, inside=0.5)
    assert out.frame_index.tolist() == [0, 3]  # 40 % and apart kept; 60 % and rotated dropped


def test_a_row_inside_a_larger_box_of_another_recovered_track_is_dropped(make_tracks):
    from fast3d.refinement.recovery import drop_rows_inside_larger
    ts = make_tracks([{"track": 1, "frame": f, "box": [0.5 * f, 0, 0, 4.4, 2.0, 1.6, 0]}
                      for f in range(4)]
                     + [{"track": 2, "frame": f, "cls": "Cyclist",
                         "box": [0.5 * f + 1.2, 0.0 if f < 2 else 2.5, 0, 1.5, 0.5, 1.2, 0]}
                        for f in range(4)])
    out = drop_rows_inside_larger(ts, 0.5)
    # the cyclist's rows on the car (frames 0-1) go; the car keeps all its rows
    assert sorted(zip(out.track_id.tolist(), out.frame_index.tolist())) == \
        [(1, 0), (1, 1), (1, 2), (1, 3), (2, 2), (2, 3)]
    assert drop_rows_inside_larger(ts, None) is ts


def test_rows_inside_a_box_of_the_same_size_are_kept(make_tracks):
    """Only a strictly larger box swallows a row: two equal or equally sized overlapping boxes
    are two objects side by side (or one duplicate the IoU test handles), not a rider."""
    from fast3d.refinement.recovery import drop_rows_inside_larger
    same = make_tracks([{"track": 1, "frame": 0, "box": [0, 0, 0, 4, 2, 1.5, 0]},
                        {"track": 2, "frame": 0, "box": [0, 0, 0, 4, 2, 1.5, 0]},   # identical
                        {"track": 3, "frame": 1, "box": [0, 0, 0, 4, 2, 1.5, 0]},
                        {"track": 4, "frame": 1, "box": [0.8, 0, 0, 4, 2, 1.5, 0]}])  # 80 % inside
    assert len(drop_rows_inside_larger(same, 0.5)) == 4
    bigger = make_tracks([{"track": 3, "frame": 0, "box": [0, 0, 0, 4.2, 2.1, 1.5, 0]},
                          {"track": 4, "frame": 0, "box": [0.8, 0, 0, 4, 2, 1.5, 0]}])
    out = drop_rows_inside_larger(bigger, 0.5)
    assert out.track_id.tolist() == [3]  # slightly larger is larger


def test_refine_applies_both_inside_rules_with_the_configured_share(monkeypatch):
    import importlib
    R = importlib.import_module("fast3d.refinement.refine")  # the module; the package's `refine` is the function
    calls = []
    real_dup, real_larger = R.drop_duplicate_rows, R.drop_rows_inside_larger
    monkeypatch.setattr(R, "drop_duplicate_rows", lambda rec, kept, iou, inside: (
        calls.append(("dup", iou, inside)), real_dup(rec, kept, iou, inside))[1])
    monkeypatch.setattr(R, "drop_rows_inside_larger", lambda ts, inside: (
        calls.append(("larger", inside)), real_larger(ts, inside))[1])
    frames, flows = line_scene(8, velocity=(6.0, 0.0), ego_speed=2.0)
    dets = [d.with_(boxes=transform_boxes(d.boxes, f.pose), frame="world")
            for f, d in zip(frames, detections_from_gt(frames, np.ones(8, bool)))]
    tracks = track_sequence(frames, dets, flows)
    for iou, inside, kept in ((0.1, 0.5, None), (None, None, 0.5), (0.2, 0.7, 0.3)):
        calls.clear()
        refine(tracks, frames, flows, RefinementConfig(recovery_duplicate_iou=iou,
                                                       recovery_duplicate_inside=inside,
                                                       duplicate_inside=kept))
        # the kept tracks' own rule first (``duplicate_inside``), then the recovered rows'
        assert calls == [("larger", kept), ("dup", iou, inside), ("larger", inside)]
