"""Box helpers, SE(3) round trips and rotated NMS."""

import numpy as np
import pytest

from fast3d.geometry import (bev_corners, compose, corners, invert, make_pose, nms_bev,
                             pose_from_xyz_yaw, relative_pose, rotation_z, scale_boxes,
                             transform_boxes,
                             transform_points, wrap_yaw, yaw_difference, yaw_of)


def test_wrap_yaw_range_and_values():
    y = np.linspace(-20, 20, 1001)
    w = wrap_yaw(y)
    assert w.min() >= -np.pi and w.max() < np.pi
    np.testing.assert_allclose(np.sin(w), np.sin(y), atol=1e-12)
    assert wrap_yaw(np.pi) == -np.pi
    assert yaw_difference(np.pi - 0.1, -np.pi + 0.1) == pytest.approx(-0.2)


def test_corners_known_values():
    b = np.array([[1.0, 2.0, 3.0, 4.0, 2.0, 1.0, np.pi / 2]])
    c = corners(b)[0]
    np.testing.assert_allclose(c[0], [1 - 1, 2 + 2, 2.5], atol=1e-12)   # (+l/2, +w/2) rotated 90
    np.testing.assert_allclose(c[4], [0, 4, 3.5], atol=1e-12)
    bc = bev_corners(b)[0]
    x, y = bc[:, 0], bc[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) == pytest.approx(8.0)  # CCW


def test_se3_round_trips():
    rng = np.random.default_rng(0)
    a = pose_from_xyz_yaw(*rng.normal(size=3), 0.4)
    b = make_pose(rotation_z(-1.2), rng.normal(size=3))
    np.testing.assert_allclose(compose(a, invert(a)), np.eye(4), atol=1e-12)
    pts = rng.normal(size=(50, 4)).astype(np.float32)
    back = transform_points(invert(a), transform_points(a, pts))
    np.testing.assert_allclose(back, pts, atol=1e-5)
    assert transform_points(a, pts).dtype == np.float32
    np.testing.assert_allclose(back[:, 3], pts[:, 3])  # features pass through
    rel = relative_pose(a, b)  # frame a -> frame b
    p_world = transform_points(a, pts)
    np.testing.assert_allclose(transform_points(b, transform_points(rel, pts)), p_world, atol=1e-5)
    assert yaw_of(a) == pytest.approx(0.4)


def test_transform_boxes_moves_centre_and_yaw():
    pose = pose_from_xyz_yaw(10.0, -5.0, 1.0, np.pi / 2)
    b = np.array([[1.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]])
    t = transform_boxes(b, pose)
    np.testing.assert_allclose(t[0, :3], [10.0, -4.0, 1.0], atol=1e-12)
    assert t[0, 6] == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(transform_boxes(t, invert(pose)), b, atol=1e-12)
    # corners transform consistently
    np.testing.assert_allclose(corners(t)[0], transform_points(pose, corners(b)[0]), atol=1e-9)


def test_nms_keeps_best_and_respects_classes():
    boxes = np.array([[0, 0, 0, 4, 2, 1.5, 0.0], [0.2, 0, 0, 4, 2, 1.5, 0.05],
                      [10, 0, 0, 4, 2, 1.5, 0.0], [0.1, 0, 0, 4, 2, 1.5, 0.0]])
    scores = np.array([0.5, 0.9, 0.3, 0.8])
    assert nms_bev(boxes, scores, 0.5).tolist() == [1, 2]
    classes = np.array(["Vehicle", "Vehicle", "Vehicle", "Cyclist"])
    assert nms_bev(boxes, scores, 0.5, classes=classes).tolist() == [1, 3, 2]
    assert nms_bev(boxes, scores, 0.5, max_out=1).tolist() == [1]
    assert nms_bev(np.zeros((0, 7)), np.zeros(0), 0.5).size == 0
    with pytest.raises(ValueError, match="scores"):
        nms_bev(boxes, scores[:2], 0.5)


def test_scale_boxes_uniform_and_horizontal():
    b = np.array([[10.0, -4.0, -1.0, 4.0, 2.0, 1.5, 0.3]])
    np.testing.assert_allclose(scale_boxes(b, 1.25), [[12.5, -5.0, -1.25, 5.0, 2.5, 1.875, 0.3]])
    np.testing.assert_allclose(scale_boxes(b, 1.25, vertical=False),
                               [[12.5, -5.0, -1.0, 5.0, 2.5, 1.5, 0.3]])
    np.testing.assert_array_equal(b, [[10.0, -4.0, -1.0, 4.0, 2.0, 1.5, 0.3]])  # input untouched
