"""Guards added for the per-box goal: floor split of over-large clusters, planar ICP,
pedestrian-sized candidates, single-scan-line fragments and raised points of moving cars."""

import numpy as np
import pytest

from fast3d.errors import ConfigError
from fast3d.flow import ICPFlowConfig
from fast3d.flow.clusters import split_off_floor, voxel_clusters
from fast3d.flow.icp_flow import rigid_flow
from fast3d.flow.prepare import PreparedFrame
from fast3d.flow.register import _line_like
from fast3d.flow.rigid import DOF_PLANAR, DOF_XY, SharedTree, _planar_fit, batched_icp
from fast3d.geometry import rotation_z


def _person(rng, centre, n=300):
    """A 0.5 x 0.5 x 1.7 m column standing on ``centre`` (its feet at ``centre[2]``)."""
    return rng.uniform([-0.25, -0.25, 0.0], [0.25, 0.25, 1.7], (n, 3)) + centre


def _sidewalk(rng, n=6000):
    """A 25 x 3 m flat slab kept by ground removal, plus a hedge on its far edge."""
    slab = np.c_[rng.uniform(-12.5, 12.5, n), rng.uniform(0, 3, n), rng.normal(0, 0.01, n)]
    hedge = np.c_[rng.uniform(-12.5, 12.5, n), rng.uniform(3, 3.6, n), rng.uniform(0, 1.2, n)]
    return np.concatenate([slab, hedge])


def test_floor_split_separates_a_person_from_the_sidewalk():
    rng = np.random.default_rng(0)
    person = _person(rng, [0, 1.5, 0.0])
    pts = np.concatenate([person, _sidewalk(rng)])
    assert len(np.unique(voxel_clusters(pts, 0.2))) == 1          # all glued together
    lab = split_off_floor(pts, 0.2, 1.0, 0.2)
    body = lab[:len(person)][person[:, 2] > 0.25]
    assert len(np.unique(body)) == 1                                 # the person is one piece
    assert not np.isin(body, lab[len(person):]).any()               # apart from slab and hedge
    np.testing.assert_array_equal(split_off_floor(pts, 0.2, 1.0, 0.0), voxel_clusters(pts, 0.2))


def test_walking_person_on_a_kept_sidewalk_gets_its_motion():
    rng = np.random.default_rng(1)
    walk = np.array([0.13, 0.0, 0.0])                               # 1.3 m/s over 0.1 s
    ground = np.c_[rng.uniform(-20, 20, (4000, 2)), np.full(4000, -0.5)]
    side0, side1 = _sidewalk(rng), _sidewalk(rng)                   # fresh samples
    t0 = np.concatenate([_person(rng, [0, 1.5, 0.0]), side0, ground])
    t1 = np.concatenate([_person(rng, [0, 1.5, 0.0]) + walk, side1, ground])
    n0 = len(t0)
    g0 = np.arange(n0) >= n0 - len(ground)
    prep = [PreparedFrame(p, g, np.zeros(3)) for p, g in ((t0, g0), (t1, g0))]
    res = rigid_flow(prep[0], prep[1], 0.1, ICPFlowConfig(), np.random.default_rng(0))
    body = np.arange(300)[t0[:300, 2] > 0.25]
    np.testing.assert_allclose(res.flow[body].mean(0), walk, atol=0.04)
    assert np.abs(res.flow[300:n0 - len(ground)]).max() < 1e-6       # slab and hedge static
    old = ICPFlowConfig(floor_band=0.0)
    res0 = rigid_flow(prep[0], prep[1], 0.1, old, np.random.default_rng(0))
    assert np.abs(res0.flow[body]).max() < 1e-6                      # glued: left static


def test_planar_fit_known_values():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(200, 3))
    yaw, t = 0.2, np.array([0.5, -1.0, 0.0])
    y = x @ rotation_z(yaw).T + t + [0, 0, 0.3]                       # plus a vertical shift
    own = np.zeros(200, np.int64)
    r, tt = _planar_fit(x, y, np.ones(200), own, 1, np.array([False]))
    np.testing.assert_allclose(r[0], rotation_z(yaw), atol=1e-9)
    np.testing.assert_allclose(tt[0], t, atol=1e-9)                 # z motion is not fitted
    r, tt = _planar_fit(x, x + [0.1, 0.2, 0.3], np.ones(200), own, 1, np.array([True]))
    np.testing.assert_allclose(r[0], np.eye(3))
    np.testing.assert_allclose(tt[0], [0.1, 0.2, 0.0], atol=1e-9)


def test_planar_icp_keeps_scan_lines_from_jumping_to_the_next_beam():
    """Horizontal scan lines on a car side, 0.5 m apart; the car moves 0.7 m along them. A
    vertical jump to the next line fits as well as the truth for full 3-D ICP started with
    a wrong vertical guess; the planar model cannot make it."""
    rng = np.random.default_rng(3)
    rows = np.array([0.0, 0.5, 1.0])
    src = np.c_[rng.uniform(-2, 2, 240), np.zeros(240), np.repeat(rows, 80)]
    dst = np.c_[rng.uniform(-2, 2, 240) + 0.7, np.zeros(240), np.repeat(rows, 80)]
    own = np.zeros(240, np.int64)
    tree = SharedTree(dst, own)
    t0 = np.array([[[0.7, 0.0, 0.5]]])                              # a vertical jump guess
    _, t_rigid = batched_icp(src, own, tree, t0, 10, 0.6, 0.25)
    _, t_plan = batched_icp(src, own, tree, t0, 10, 0.6, 0.25, dof=np.array([DOF_PLANAR]))
    assert abs(t_rigid[0, 2]) > 0.3                                   # stuck on the next row
    assert abs(t_plan[0, 2]) < 1e-9 and abs(t_plan[0, 0] - 0.7) < 0.1
    r_xy, t_xy = batched_icp(src, own, tree, t0, 10, 0.6, 0.25, dof=np.array([DOF_XY]))
    np.testing.assert_allclose(r_xy[0], np.eye(3))


def test_line_like_candidates():
    rng = np.random.default_rng(4)
    line = np.c_[rng.uniform(-1, 1, 50), rng.normal(0, 0.01, 50), np.zeros(50)]
    box = rng.uniform(-1, 1, (50, 3))
    x = np.concatenate([line, box])
    own = np.repeat([0, 1], 50)
    np.testing.assert_array_equal(_line_like(x, own, np.array([50, 50]), 0.3), [True, False])


def test_motion_model_must_be_known():
    with pytest.raises(ConfigError, match="motion_model"):
        ICPFlowConfig(motion_model="affine")


def _car_side(rng, x0, n=600):
    """The sensor-facing side (y = 0 plane) of a 4.5 m x 1.5 m car, bottom at z = 0."""
    return np.c_[rng.uniform(x0 - 2.25, x0 + 2.25, n), rng.normal(0, 0.02, n),
                 rng.uniform(0.0, 1.5, n)]


def test_raised_points_touching_a_moving_car_take_its_motion():
    rng = np.random.default_rng(5)
    move = np.array([0.8, 0.0, 0.0])
    def car():                                          # the side and the rear, fresh samples
        rear = np.c_[np.full(300, -2.25), rng.uniform(0, 1.9, 300), rng.uniform(0, 1.5, 300)]
        return np.concatenate([_car_side(rng, 0.0), rear])
    c0, c1 = car(), car() + move
    ground = np.c_[rng.uniform(-20, 20, (3000, 2)), np.full(3000, -0.3)]
    p0, p1 = np.concatenate([c0, ground]), np.concatenate([c1, ground])
    g = np.arange(len(p0)) >= len(c0)
    low = np.zeros(len(p0), bool)
    low[:len(c0)] = c0[:, 0] > 1.6           # the front of the side taken for a raised slab
    prep0 = PreparedFrame(p0, g, np.array([0.0, -15.0, 0.0]), low)
    prep1 = PreparedFrame(p1, g, np.array([0.0, -15.0, 0.0]), np.zeros(len(p1), bool))
    for dist in (0.3, 0.0):
        res = rigid_flow(prep0, prep1, 0.1, ICPFlowConfig(raised_attach_distance=dist),
                         np.random.default_rng(0))
        body = res.flow[:len(c0)][~low[:len(c0)]].mean(0)
        np.testing.assert_allclose(body, move, atol=0.1)                # the car itself
        sill = res.flow[low].mean(0)
        if dist > 0:                                                     # moves with the car
            np.testing.assert_allclose(sill, move, atol=0.2)
        else:
            np.testing.assert_allclose(sill, 0.0, atol=1e-6)             # left behind


def test_person_beside_a_parked_car_becomes_its_own_candidate():
    from fast3d.flow.clusters import object_candidates
    rng = np.random.default_rng(6)

    def scene(shift):
        car = rng.uniform([-3.0, -1.0, 0.0], [3.0, 1.0, 1.5], (3000, 3))     # a van, 6 m
        floor = np.c_[rng.uniform(-4, 4, 2000), rng.uniform(1.0, 2.5, 2000), np.zeros(2000)]
        return np.concatenate([_person(rng, [1.0 + shift, 1.75, 0.0]), car, floor])

    src, dst = scene(0.0), scene(0.13)
    person = np.arange(300)[src[:300, 2] > 0.25]
    body = np.arange(300, 3300)
    for split, apart in ((6.0, True), (0.0, False)):
        cfg = ICPFlowConfig(person_split_extent=split)
        joint, comp, *_ = object_candidates(src, dst, cfg, 0.1)
        assert len(np.unique(joint[np.r_[person, body]])) == 1           # one two-frame cluster
        own = np.unique(comp[person])
        if apart:
            assert len(own) == 1 and own[0] >= 0 and not np.isin(own, comp[body]).any()
        else:
            assert np.isin(own, comp[body]).all()                        # glued to the van
