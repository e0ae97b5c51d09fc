"""Track filtering and correction (Sec. 3.3)."""

from dataclasses import replace

import numpy as np
import pytest

from fast3d.errors import ConfigError
from fast3d.refinement import (FEW_POINTS, LOW_HIT_RATIO, TOO_SHORT, RefinementConfig,
                               correct_tracks, filter_reasons, filter_tracks, track_stats)


def _track(k, n, hits, pts=50, cls="Vehicle"):
    return [{"track": k, "frame": f, "det": f < hits, "pts": pts, "cls": cls} for f in range(n)]


def test_filter_rules_at_their_thresholds(make_tracks):
    ts = make_tracks(_track(0, 10, 2) + _track(1, 10, 3) + _track(2, 4, 4) + _track(3, 5, 5)
                     + _track(4, 6, 6, pts=15) + _track(5, 6, 6, pts=16))
    st = track_stats(ts)
    np.testing.assert_allclose(st["hit_ratio"], [0.2, 0.3, 1, 1, 1, 1])
    r = filter_reasons(ts)
    assert r.tolist() == [LOW_HIT_RATIO, 0, TOO_SHORT, 0, FEW_POINTS, 0]
    kept, removed = filter_tracks(ts)
    assert kept.ids.tolist() == [1, 3, 5] and removed.ids.tolist() == [0, 2, 4]
    relaxed = RefinementConfig(min_hit_ratio=0.1, min_track_frames=1, min_detection_points=0)
    assert (filter_reasons(ts, relaxed) == 0).all()


def test_size_from_top3_detections_by_points(make_tracks):
    rows = []
    for f, (pts, l) in enumerate([(10, 1.0), (50, 2.0), (40, 3.0), (30, 4.0), (5, 5.0)]):
        rows.append({"track": 0, "frame": f, "pts": pts, "box": [f * 1.0, 0, 0, l, 2, 1.5, 0],
                     "vel": [10.0, 0, 0]})
    rows.append({"track": 0, "frame": 5, "det": False, "box": [5.0, 0, 0, 9, 9, 9, 0],
                 "vel": [10.0, 0, 0]})
    ts = make_tracks(rows)
    out, static = correct_tracks(ts, np.arange(20) * 0.1)
    assert not static[0]
    np.testing.assert_allclose(out.boxes[:, 3], 3.0)  # mean of l at 50, 40, 30 points
    np.testing.assert_allclose(out.boxes[:, 4:6], [[2, 1.5]] * 6)
    np.testing.assert_allclose(out.boxes[:, 0], ts.boxes[:, 0])  # moving: positions kept


@pytest.mark.parametrize("cls", ["Pedestrian", "Vehicle"])
def test_pedestrian_height_is_the_mean_of_all_its_detections(make_tracks, cls):
    """``height_all_classes``: a pedestrian's height comes from every detection, its length and
    width still from the three with the most points; other classes keep the top three."""
    rows = [{"track": 0, "frame": f, "pts": pts, "cls": cls, "vel": [1.4, 0, 0],
             "box": [0.14 * f, 0, 0, l, 0.7, h, 0]}
            for f, (pts, l, h) in enumerate([(10, 0.6, 1.6), (50, 1.0, 2.1), (40, 0.9, 2.0),
                                             (30, 0.8, 1.9), (5, 0.5, 1.4)])]
    sizes = RefinementConfig(square_classes=())  # length and width as detected
    out, _ = correct_tracks(make_tracks(rows), np.arange(20) * 0.1, sizes)
    np.testing.assert_allclose(out.boxes[:, 3], 0.9)  # l: top three by points either way
    np.testing.assert_allclose(out.boxes[:, 5], 1.8 if cls == "Pedestrian" else 2.0)
    paper, _ = correct_tracks(make_tracks(rows), np.arange(20) * 0.1,
                              RefinementConfig(height_all_classes=(), square_classes=()))
    np.testing.assert_allclose(paper.boxes[:, 5], 2.0)


def test_footprint_all_classes_take_length_and_width_from_every_detection(make_tracks):
    """``footprint_all_classes``: the listed classes' length and width are the mean over all
    their detections (not the top three by points); with ``square_classes`` the square's side
    is the mean of those two; other classes keep the top three."""
    rows = []
    for k, cls in enumerate(("Pedestrian", "Vehicle")):
        rows += [{"track": k, "frame": f, "pts": pts, "cls": cls, "vel": [1.4, 0, 0],
                  "box": [0.14 * f, 5.0 * k, 0, l, w, 1.7, 0.0]}
                 for f, (pts, l, w) in enumerate([(10, 0.6, 0.4), (50, 1.1, 0.7), (40, 1.0, 0.6),
                                                  (30, 0.9, 0.5), (5, 0.4, 0.3)])]
    ts = make_tracks(rows)
    ped, veh = ts.row_track == 0, ts.row_track == 1
    cfg = RefinementConfig(footprint_all_classes=("Pedestrian",), square_classes=(),
                           height_all_classes=())
    out, _ = correct_tracks(ts, np.arange(20) * 0.1, cfg)
    np.testing.assert_allclose(out.boxes[ped, 3:5], [[0.8, 0.5]] * 5)   # all five detections
    np.testing.assert_allclose(out.boxes[veh, 3:5], [[1.0, 0.6]] * 5)   # top three by points
    sq, _ = correct_tracks(ts, np.arange(20) * 0.1, replace(cfg, square_classes=("Pedestrian",)))
    np.testing.assert_allclose(sq.boxes[ped, 3:5], [[0.65, 0.65]] * 5)
    assert RefinementConfig().footprint_all_classes == ()             # off by default
    with pytest.raises(ConfigError, match="footprint_all_classes"):
        RefinementConfig(footprint_all_classes=("pedestrian",))


def test_square_classes_get_a_square_footprint_of_their_mean_length_and_width(make_tracks):
    """``square_classes``: the listed classes' corrected length and width are both the mean of
    the top-3 length and width, so the footprint does not depend on the (unreliable) heading;
    other classes and the height are untouched."""
    rows = []
    for k, cls in enumerate(("Pedestrian", "Vehicle")):
        rows += [{"track": k, "frame": f, "pts": pts, "cls": cls, "vel": [1.4, 0, 0],
                  "box": [0.14 * f, 5.0 * k, 0, l, w, 1.7, 0.3 * f]}
                 for f, (pts, l, w) in enumerate([(10, 0.6, 0.4), (50, 1.1, 0.7), (40, 1.0, 0.6),
                                                  (30, 0.9, 0.5)])]
    ts = make_tracks(rows)
    cfg = RefinementConfig(square_classes=("Pedestrian",), height_all_classes=())
    out, _ = correct_tracks(ts, np.arange(20) * 0.1, cfg)
    ped, veh = out.row_track == 0, out.row_track == 1
    np.testing.assert_allclose(out.boxes[ped, 3:6], [[0.8, 0.8, 1.7]] * 4)  # (1.0 + 0.6) / 2
    np.testing.assert_allclose(out.boxes[veh, 3:5], [[1.0, 0.6]] * 4)
    np.testing.assert_allclose(out.boxes[:, 6], ts.boxes[:, 6])  # headings kept
    paper, _ = correct_tracks(ts, np.arange(20) * 0.1,
                              RefinementConfig(height_all_classes=(), square_classes=()))
    np.testing.assert_allclose(paper.boxes[ped, 3:5], [[1.0, 0.6]] * 4)
    assert RefinementConfig().square_classes == ("Pedestrian",)  # the default (session 26)
    with pytest.raises(ConfigError, match="square_classes"):
        RefinementConfig(square_classes=("Pedestrians",))


def test_static_vehicle_gets_mean_position_and_heading(make_tracks):
    yaws = [0.1, 0.1 + np.pi, 0.1, 0.1]  # one flipped detection
    rows = [{"track": 0, "frame": f, "pts": 40 + f, "box": [10 + 0.1 * (-1) ** f, 5, 0.8, 4, 2,
                                                              1.5, yaws[f]]} for f in range(4)]
    rows += [{"track": 1, "frame": f, "cls": "Pedestrian", "box": [3 + 0.02 * f, 1, 0.9, .8, .8,
                                                                    1.7, 0.5 * f]}
             for f in range(4)]
    ts = make_tracks(rows)
    out, static = correct_tracks(ts, np.arange(20) * 0.1)
    assert static.tolist() == [True, False]  # pedestrians are not position-corrected
    veh = out.row_track == 0
    np.testing.assert_allclose(out.boxes[veh, :3], [[10, 5, 0.8]] * 4, atol=1e-9)
    np.testing.assert_allclose(np.cos(out.boxes[veh, 6] - 0.1), 1.0, atol=1e-9)
    ped = out.row_track == 1
    np.testing.assert_allclose(out.boxes[ped, 0], ts.boxes[ped, 0])


def test_vehicle_that_waits_then_drives_off_is_not_static(make_tracks):
    # parked for 9 s, then 5 m/s for 1 s: net speed 0.5 m/s (< 0.8) but it clearly moved
    xs = [10.0] * 90 + [10.0 + 0.5 * k for k in range(1, 11)]
    rows = [{"track": 0, "frame": f, "box": [x, 5, 0.8, 4, 2, 1.5, 0]} for f, x in enumerate(xs)]
    ts = make_tracks(rows, num_frames=100)
    out, static = correct_tracks(ts, np.arange(100) * 0.1)
    assert not static[0]
    np.testing.assert_allclose(out.boxes[-1, 0], 15.0)  # the driving boxes keep their positions
    parked = make_tracks([{"track": 0, "frame": f, "box": [10 + 0.05 * (-1) ** f, 5, 0.8, 4, 2,
                                                            1.5, 0]} for f in range(100)], 100)
    assert correct_tracks(parked, np.arange(100) * 0.1)[1].tolist() == [True]


def test_config_validation():
    with pytest.raises(ConfigError, match="min_hit_ratio"):
        RefinementConfig(min_hit_ratio=1.5)
    with pytest.raises(ConfigError, match="recovery_min_detections"):
        RefinementConfig(recovery_min_detections=1)
    with pytest.raises(ConfigError, match="height_all_classes"):
        RefinementConfig(height_all_classes=("pedestrian",))  # misspelt: would switch it off
    RefinementConfig(height_all_classes=(), static_classes=("Vehicle", "Cyclist"))


def test_trim_empty_tails(make_tracks):
    from fast3d.refinement.correction import trim_empty_tails
    rows = [{"track": 0, "frame": f, "det": f in (0, 2), "pts": p}
            for f, p in enumerate([30, 20, 25, 8, 0, 0])]          # empty after frame 3
    rows += [{"track": 1, "frame": f, "det": f == 0, "pts": 0} for f in range(3)]  # det, then empty
    rows += [{"track": 2, "frame": f, "det": f == 0, "pts": 5} for f in range(3)]  # never empty
    out = trim_empty_tails(make_tracks(rows))
    assert out.per_track_count().tolist() == [4, 1, 3]


def test_trim_empty_tails_counts_object_points_not_ground(make_tracks):
    """Review bug: a box resting on the ground always holds ground points (and points in its
    bottom 30 %), so a tail counted by ``num_points`` was never trimmed."""
    from fast3d.refinement.correction import trim_empty_tails
    ts = make_tracks([{"track": k, "frame": f, "det": f < 4, "pts": 6} for k in range(3)
                      for f in range(8)])
    obj = np.full(len(ts), 40)
    obj[(ts.track_id == 0) & (ts.frame_index >= 4)] = 0            # tail: ground points only
    obj[(ts.track_id == 1) & (ts.frame_index >= 4)] = [3, 0, 0, 0]  # one real point, then ground
    ts = ts.with_rows(object_points=obj)
    out = trim_empty_tails(ts)
    assert out.per_track_count().tolist() == [4, 5, 8]
    # unknown object points (-1, e.g. a Kalman-baseline TrackSet) fall back to num_points
    assert len(trim_empty_tails(ts.with_rows(object_points=np.full(len(ts), -1)))) == len(ts)


def test_trim_empty_tails_of_a_tracked_static_car_on_the_ground():
    """End to end (the reviewer's repro): a static car seen in frames 0-11 and detected in 0-9;
    its boxes in 12-29 hold only ground points and are trimmed; 10-11 hold the car's points and
    stay."""
    from fast3d.geometry import transform_boxes
    from fast3d.pseudo_labeling.synthetic import detections_from_gt, line_scene
    from fast3d.refinement.correction import trim_empty_tails
    from fast3d.tracking import track_sequence
    vis = np.arange(30) < 12
    frames, flows = line_scene(30, velocity=(0.0, 0.0), visible=vis)
    dets = [d.with_(boxes=transform_boxes(d.boxes, f.pose), frame="world")
            for f, d in zip(frames, detections_from_gt(frames, np.arange(30) < 10))]
    ts = track_sequence(frames, dets, flows)
    assert ts.num_tracks == 1 and len(ts) == 30
    # the last box holds (ground) points, so counting num_points would keep all 30 rows
    assert ts.num_points[-1] > 0 and (ts.object_points[12:] == 0).all()
    assert (ts.object_points[:12] > 0).all()
    out = trim_empty_tails(ts)
    assert out.frame_index.tolist() == list(range(12))


def test_heading_follows_motion_and_static_majority(make_tracks):
    rows = [{"track": 0, "frame": f, "box": [2.0 * f, 0, 0, 4, 2, 1.5, np.pi - 0.05],
             "vel": [20.0, 0, 0]} for f in range(5)]  # moving +x, heading flipped
    yaws = [0.2, 0.2 + np.pi, 0.2, 0.2]  # static: the best detection (most points) is flipped
    rows += [{"track": 1, "frame": f, "pts": 100 if f == 1 else 30,
              "box": [10, 5, 0.8, 4, 2, 1.5, yaws[f]]} for f in range(4)]
    out, static = correct_tracks(make_tracks(rows), np.arange(20) * 0.1)
    assert static.tolist() == [False, True]
    np.testing.assert_allclose(np.cos(out.boxes[out.row_track == 0, 6] - (-0.05)), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.cos(out.boxes[out.row_track == 1, 6] - 0.2), 1.0, atol=1e-9)
    off = RefinementConfig(heading_from_motion=False)
    out, _ = correct_tracks(make_tracks(rows), np.arange(20) * 0.1, off)
    assert np.cos(out.boxes[0, 6]) < 0


def test_sideways_moving_track_takes_its_flow_direction_with_a_tolerance(make_tracks):
    # moving along +y at 10 m/s; the first detection (kept by the 30 deg gate) points along +x
    rows = [{"track": 0, "frame": f, "box": [0, 1.0 * f, 0, 4, 2, 1.5, 0.05],
             "vel": [0.0, 10.0, 0]} for f in range(5)]
    # a track within the tolerance keeps its own heading (0.3 rad off its course)
    rows += [{"track": 1, "frame": f, "box": [20, 1.0 * f, 0, 4, 2, 1.5, np.pi / 2 - 0.3],
              "vel": [0.0, 10.0, 0]} for f in range(5)]
    ts = make_tracks(rows)
    off = RefinementConfig(motion_heading_tolerance_deg=None)  # only the 180 deg turn
    out, _ = correct_tracks(ts, np.arange(20) * 0.1, off)
    np.testing.assert_allclose(out.boxes[out.row_track == 0, 6], 0.05)
    tol = RefinementConfig()  # 30 deg
    out, _ = correct_tracks(ts, np.arange(20) * 0.1, tol)
    np.testing.assert_allclose(out.boxes[out.row_track == 0, 6], np.pi / 2, atol=1e-9)
    np.testing.assert_allclose(out.boxes[out.row_track == 1, 6], np.pi / 2 - 0.3, atol=1e-9)
    # driving backwards along the box axis is not sideways: the 180 deg rule alone applies
    back = make_tracks([{"track": 0, "frame": f, "box": [0, 1.0 * f, 0, 4, 2, 1.5, -np.pi / 2],
                         "vel": [0.0, 10.0, 0]} for f in range(5)])
    out, _ = correct_tracks(back, np.arange(20) * 0.1, tol)
    np.testing.assert_allclose(np.cos(out.boxes[:, 6] - np.pi / 2), 1.0, atol=1e-9)
    # pedestrians are not turned (motion_heading_classes)
    ped = make_tracks([{**r, "cls": "Pedestrian"} for r in rows[:5]])
    out, _ = correct_tracks(ped, np.arange(20) * 0.1, tol)
    np.testing.assert_allclose(out.boxes[:, 6], 0.05)
    with pytest.raises(ConfigError, match="motion_heading_tolerance_deg"):
        RefinementConfig(motion_heading_tolerance_deg=95.0)
