"""The class check between two tracking passes (fast3d.tracking.classes; not in the paper)."""

from dataclasses import replace

import numpy as np
import pytest

from fast3d.errors import ConfigError
from fast3d.geometry import transform_boxes
from fast3d.pseudo_labeling.synthetic import detections_from_gt, line_scene
from fast3d.records import Boxes
from fast3d.tracking import TrackerConfig, track_sequence, track_with_class_check, walking_cyclists
from fast3d.tracking.classes import pedestrian_size

CYC = (1.7, 0.6, 1.7)


def _world(frames, dets):
    return [d.with_(boxes=transform_boxes(d.boxes, f.pose), frame="world")
            for f, d in zip(frames, dets)]


def _scene(speed, n=15):
    frames, flows = line_scene(n, velocity=(speed, 0.0), cls="Cyclist", size=CYC, ego_speed=2.0)
    return frames, flows, _world(frames, detections_from_gt(frames, np.ones(n, bool)))


@pytest.mark.parametrize("speed, walking", [(1.4, True), (5.0, False), (0.0, False)])
def test_walking_pace_is_what_makes_a_cyclist_a_pedestrian(speed, walking):
    frames, flows, dets = _scene(speed)
    tracks = track_sequence(frames, dets, flows)
    assert tracks.num_tracks == 1
    assert walking_cyclists(tracks).tolist() == [walking]
    out, used = track_with_class_check(frames, dets, flows)
    assert out.classes.tolist() == ["Pedestrian" if walking else "Cyclist"]
    if not walking:
        assert used is dets  # nothing changed: one tracking pass
        return
    # relabelled boxes: the default pedestrian size (no pedestrian detection in the sequence),
    # the bottom kept on the ground, the centre and heading unchanged
    b = out.det_boxes[out.is_detection]
    np.testing.assert_allclose(b[:, 3:6], np.tile(TrackerConfig().pedestrian_size, (len(b), 1)))
    np.testing.assert_allclose(b[:, 2] - b[:, 5] / 2, 0.0, atol=1e-9)
    orig = np.concatenate([d.boxes for d in dets])
    np.testing.assert_allclose(b[:, [0, 1, 6]], orig[:, [0, 1, 6]])
    # switched off, or a short track: the detector's class stands
    off, _ = track_with_class_check(frames, dets, flows, TrackerConfig(walking_cyclists=False))
    assert off.classes.tolist() == ["Cyclist"]
    short = TrackerConfig(walking_min_rows=len(frames) + 1)
    assert track_with_class_check(frames, dets, flows, short)[0].classes.tolist() == ["Cyclist"]


def test_relabelled_detections_take_the_sequences_pedestrian_size_and_yield_to_its_boxes():
    frames, flows, dets = _scene(1.4)
    # a pedestrian elsewhere sets the size; in frames 3-5 the detector also reports the walking
    # object as a pedestrian (per-class NMS keeps both boxes)
    ped = np.array([[40.0, 10.0, 0.9, 0.9, 0.7, 1.8, 0.0]])
    dets = [d for d in dets]
    for i in range(len(dets)):
        extra = [ped]
        if 3 <= i <= 5:
            same = dets[i].boxes.copy()
            same[:, 3:6] = (0.92, 0.72, 1.82)  # the detector's own box, told apart by its size
            same[:, 2] = 0.91
            extra.append(same)
        b = np.concatenate([dets[i].boxes] + extra)
        cls = np.r_[dets[i].classes, ["Pedestrian"] * (len(b) - len(dets[i]))]
        dets[i] = Boxes(b, cls, np.full(len(b), 0.9), frame="world")
    assert np.allclose(pedestrian_size(dets, (1, 1, 1)), (0.9, 0.7, 1.8))
    tracks, used = track_with_class_check(frames, dets, flows)
    assert set(tracks.classes.tolist()) == {"Pedestrian"}
    # one track on the walking object (its pedestrian boxes of frames 3-5 join it), one far away
    assert tracks.num_tracks == 2
    assert [len(u) for u in used][2:7] == [2, 2, 2, 2, 2]
    for i in (3, 4, 5):  # where both were reported, the detector's pedestrian box stays
        assert sorted(used[i].boxes[:, 3].round(2).tolist()) == [0.9, 0.92]
    walker = int(np.argmin([abs(tracks.boxes[tracks.row_track == k][0, 1])
                            for k in range(tracks.num_tracks)]))
    rows = tracks.row_track == walker
    assert rows.sum() == len(frames)
    det = rows & tracks.is_detection
    want = np.where(np.isin(tracks.frame_index[det], [3, 4, 5])[:, None], (0.92, 0.72, 1.82),
                    (0.9, 0.7, 1.8))
    np.testing.assert_allclose(tracks.det_boxes[det][:, 3:6], want, atol=1e-6)


def test_class_check_config_is_validated():
    with pytest.raises(ConfigError, match="walking_speed"):
        TrackerConfig(walking_speed=0.5)
    with pytest.raises(ConfigError, match="pedestrian_size"):
        replace(TrackerConfig(), pedestrian_size=(0.8, 0.0, 1.7))


def test_detections_speed_stands_in_for_a_flow_that_missed_the_object():
    """A flow estimator that leaves a small walking object static (ICP did): the detections'
    own displacement still shows walking pace; a static detection stays a cyclist."""
    from fast3d.records import Flow
    frames, flows, dets = _scene(1.4)
    still = [Flow(np.zeros_like(f.flow), dt=f.dt, is_ground=f.is_ground) for f in flows]
    tracks = track_sequence(frames, dets, still, TrackerConfig(moving_speed=0.8))
    assert np.allclose(tracks.velocity, 0.0)  # the flow saw nothing move
    times = np.arange(len(frames)) * 0.1
    from fast3d.tracking.classes import track_speeds
    assert track_speeds(tracks, times)[0] == pytest.approx(1.4, abs=0.05)
    assert walking_cyclists(tracks, TrackerConfig(), times).all()
    frames0, flows0, dets0 = _scene(0.0)
    assert not walking_cyclists(track_sequence(frames0, dets0, flows0), TrackerConfig(),
                                times).any()


def test_a_relabelled_detection_is_counted_again_in_its_new_box():
    """The detector's point count belonged to the larger cyclist box: the relabelled detection
    gets the count of its pedestrian-sized box (the filter's 15 points and the size
    correction's top three read it)."""
    from fast3d.geometry import count_points_in_boxes
    frames, flows, dets = _scene(1.4)
    counted = [d.with_(num_points=count_points_in_boxes(
        f.points[:, :3], transform_boxes(d.boxes, np.linalg.inv(f.pose))).astype(np.int32))
        for f, d in zip(frames, dets)]
    tracks, used = track_with_class_check(frames, counted, flows)
    assert tracks.classes.tolist() == ["Pedestrian"]
    for f, u in zip(frames, used):
        own = count_points_in_boxes(f.points[:, :3], transform_boxes(u.boxes, np.linalg.inv(f.pose)))
        np.testing.assert_array_equal(tracks.det_num_points[tracks.frame_index == f.frame_index],
                                      own)
    assert (tracks.det_num_points < np.concatenate([d.num_points for d in counted])).all()
