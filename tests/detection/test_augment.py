"""Augmentations: boxes and their points move together; GT sampling pastes non-overlapping objects."""

import numpy as np
import pytest

from fast3d.detection import AugmentConfig
from fast3d.detection.augment import GTDatabase, global_augment, gt_sample, inside_any
from fast3d.geometry import count_points_in_boxes, iou_bev, points_in_boxes_mask
from fast3d.records import Boxes
from synthetic import make_samples


def test_inside_any_matches_geometry():
    (frame, boxes), = make_samples(1, seed=3)
    ref = points_in_boxes_mask(frame.xyz, boxes.boxes).any(1)
    assert (inside_any(frame.xyz, boxes.boxes) == ref).mean() > 0.999


def _broadcast_inside_any(points, boxes):
    """The NumPy ``(N, K, 3)`` float32 version ``inside_any`` replaced (reference)."""
    d = points[:, None, :3] - boxes[None, :, :3].astype(np.float32)
    c, s = np.cos(boxes[:, 6]).astype(np.float32), np.sin(boxes[:, 6]).astype(np.float32)
    lx = d[..., 0] * c + d[..., 1] * s
    ly = -d[..., 0] * s + d[..., 1] * c
    half = (boxes[:, 3:6] / 2).astype(np.float32)
    return ((np.abs(lx) <= half[:, 0]) & (np.abs(ly) <= half[:, 1])
            & (np.abs(d[..., 2]) <= half[:, 2])).any(1)


def test_inside_any_decides_every_point_as_the_float32_broadcast_did():
    rng = np.random.default_rng(7)
    for k in (1, 3, 25):
        boxes = np.column_stack([rng.uniform(0, 20, k), rng.uniform(-10, 10, k),
                                 rng.uniform(-2, 0, k), rng.uniform(0.3, 5, k),
                                 rng.uniform(0.3, 2, k), rng.uniform(1, 2, k),
                                 rng.uniform(-np.pi, np.pi, k)])
        pts = np.column_stack([rng.uniform(-1, 21, 4000), rng.uniform(-11, 11, 4000),
                               rng.uniform(-3, 1, 4000)]).astype(np.float32)
        # points on the faces and corners of axis-aligned boxes, where rounding decides
        boxes[0, 6] = 0.0
        face = boxes[0, :3] + np.array([[0.5, 0, 0], [0, -0.5, 0], [0, 0, 0.5], [0.5, 0.5, -0.5]]) \
            * boxes[0, 3:6]
        near = boxes[0, :3] + 0.49 * (face - boxes[0, :3]) / 0.5  # just inside those faces
        pts = np.concatenate([pts, face, near, [[np.nan, 0, 0]]]).astype(np.float32)
        got = inside_any(pts, boxes)
        assert got.dtype == bool and got.shape == (len(pts),)
        assert np.array_equal(got, _broadcast_inside_any(pts, boxes))
        assert got[-5:-1].all() and not got[-1]  # (the faces themselves: as rounded)
    assert not inside_any(pts[:0], boxes).size and not inside_any(pts, boxes[:0]).any()
    # float64 points are decided in float64, as the broadcast did (boxes still rounded)
    edge = np.array([[boxes[0, 0] + boxes[0, 3] / 2 + 1e-8, boxes[0, 1], boxes[0, 2]]])
    assert np.array_equal(inside_any(edge, boxes), _broadcast_inside_any(edge, boxes))
    p64 = pts[:-1].astype(np.float64) + 1e-7
    assert np.array_equal(inside_any(p64, boxes), _broadcast_inside_any(p64, boxes))


def test_global_augment_keeps_points_in_their_boxes():
    (frame, boxes), = make_samples(1, seed=1)
    before = count_points_in_boxes(frame.xyz, boxes.boxes)
    rng = np.random.default_rng(0)
    for _ in range(5):
        pts, b = global_augment(frame.points, boxes, AugmentConfig(), rng)
        after = count_points_in_boxes(pts, b.boxes, margin=1e-3)
        assert np.all(after >= before)
        assert np.all(np.abs(b.boxes[:, 6]) <= np.pi)
    assert not np.shares_memory(pts, frame.points)


def test_flip_known_values():
    (frame, boxes), = make_samples(1, seed=2)
    cfg = AugmentConfig(flip=True, rotation=0.0, scale=(2.0, 2.0))
    rng = np.random.default_rng(4)
    flipped = None
    for _ in range(10):
        pts, b = global_augment(frame.points, boxes, cfg, rng)
        if np.allclose(b.boxes[:, 1], -2 * boxes.boxes[:, 1]):
            flipped = b
    assert flipped is not None
    np.testing.assert_allclose(flipped.boxes[:, 3:6], 2 * boxes.boxes[:, 3:6])


def test_gt_sampling_adds_non_overlapping_objects_with_points():
    samples = [(f.points, b) for f, b in make_samples(6, seed=5)]
    db = GTDatabase.build(samples, min_points=5)
    assert len(db) == sum(len(b) for _, b in samples)
    cloud, boxes = samples[0]
    rng = np.random.default_rng(0)
    out_pts, out = gt_sample(cloud, boxes, db, ("Vehicle", "Pedestrian", "Cyclist"), (6, 5, 5), rng)
    assert len(out) > len(boxes)
    iou = iou_bev(out.boxes, out.boxes)
    np.fill_diagonal(iou, 0)
    assert iou.max() == 0
    n = count_points_in_boxes(out_pts, out.boxes[len(boxes):])
    assert np.all(n >= 5)
    assert GTDatabase.build([], 5).points.shape == (0, 3)


def _flat_scene(ground_z, box=None, seed=0):
    rng = np.random.default_rng(seed)
    g = np.column_stack([rng.uniform(0, 40, 4000), rng.uniform(-20, 20, 4000),
                         np.full(4000, ground_z)]).astype(np.float32)
    if box is None:
        return g, Boxes.empty()
    from synthetic import box_surface_points
    b = np.array(box, float)
    return (np.concatenate([g, box_surface_points(b, rng, 200)]),
            Boxes(b[None], np.array(["Vehicle"])))


def test_ground_aligned_sampling_keeps_height_above_local_ground():
    from fast3d.detection.augment import local_ground
    src = _flat_scene(-1.7, [20.0, 5.0, -0.9, 4.0, 1.8, 1.6, 0.3])
    db = GTDatabase.build([src], min_points=5, ground=5.0)
    assert db.ground == pytest.approx([-1.7])
    cloud, none = _flat_scene(-0.7, seed=1)  # a street 1 m higher where the object lands
    assert local_ground(cloud, np.array([[20.0, 5.0], [100.0, 0.0]]), 5.0)[0] == pytest.approx(-0.7)
    assert np.isnan(local_ground(cloud, np.array([[100.0, 0.0]]), 5.0)[0])
    rng = np.random.default_rng(0)
    pts, out = gt_sample(cloud, none, db, ("Vehicle",), (1,), rng, ground=5.0)
    assert out.boxes[0, 2] == pytest.approx(0.1)  # -0.9 + 1.0: 0.8 m above the new ground
    added = pts[len(cloud):]
    assert added[:, 2].min() == pytest.approx(-0.7 + 0.8 - 0.8 * 0.98, abs=0.02)
    # SECOND's paste (no window) keeps the original height, buried in the higher street
    pts, out = gt_sample(cloud, none, db, ("Vehicle",), (1,), np.random.default_rng(0))
    assert out.boxes[0, 2] == pytest.approx(-0.9)


def test_ground_aligned_sampling_uses_the_detectors_flat_mean_ground():
    from dataclasses import replace
    from fast3d.detection.augment import ground_function
    from fast3d.detection.config import PRESETS
    det = PRESETS["full"].detector
    rng = np.random.default_rng(3)
    def street(z, n=20000):  # noisy returns: their minimum lies ~0.1 m below the street
        return np.column_stack([rng.uniform(5, 40, n), rng.uniform(-15, 15, n),
                                z + rng.normal(0, 0.03, n)]).astype(np.float32)
    from synthetic import box_surface_points
    box = np.array([20.0, 5.0, -0.9, 4.0, 1.8, 1.6, 0.3])
    src = (np.concatenate([street(-1.7), box_surface_points(box, rng, 200).astype(np.float32)]),
           Boxes(box[None], np.array(["Vehicle"])))
    g_flat = GTDatabase.build([src], 5, ground_function(det)).ground
    g_min = GTDatabase.build([src], 5, ground_function(replace(det, ground_method="min"))).ground
    assert g_flat[0] == pytest.approx(-1.7, abs=0.01)
    assert g_min[0] < -1.7 - 0.08


def test_frame_grounds_compute_each_training_frame_once():
    from dataclasses import replace
    from fast3d.detection.augment import FrameGrounds, ground_function
    from fast3d.detection.config import PRESETS
    import fast3d.detection.augment as aug
    det = PRESETS["full"].detector
    rng = np.random.default_rng(5)
    cloud = np.column_stack([rng.uniform(5, 40, 20000), rng.uniform(-15, 15, 20000),
                             -1.7 + rng.normal(0, 0.03, 20000)]).astype(np.float32)
    xy, cls = np.array([[20.0, 3.0], [30.0, -4.0]]), np.array(["Vehicle", "Pedestrian"])
    grounds = FrameGrounds(det)
    calls = []
    real = aug.ground_grid
    aug.ground_grid = lambda *a, **k: calls.append(1) or real(*a, **k)
    try:
        f0 = grounds.for_frame(0, cloud)
        f0b = grounds.for_frame(0, cloud)
    finally:
        aug.ground_grid = real
    assert len(calls) == 1  # one map per frame, however often it is asked for
    np.testing.assert_allclose(f0(cloud, xy, cls), ground_function(det)(cloud, xy, cls))
    np.testing.assert_allclose(f0b(cloud[::2], xy[:1], cls[:1]), f0(cloud, xy[:1], cls[:1]))
    # the window-minimum method is the plain one (the lowest of the noisy returns)
    plain = FrameGrounds(replace(det, ground_method="min")).for_frame(0, cloud)
    assert plain(cloud, xy[:1], cls[:1])[0] < f0(cloud, xy[:1], cls[:1])[0] - 0.05
