"""The estimators behind one interface: shapes, world frame, accuracy on a synthetic street."""

import numpy as np
import pytest

from fast3d.errors import ConfigError, DataError
from fast3d.evaluation.flow_metrics import box_mean_flow_errors, three_way_epe
from fast3d.flow import (ESTIMATORS, FlowEstimator, ICPFlowConfig, NNFlowConfig, make_estimator)
from fast3d.geometry import pose_from_xyz_yaw
from fast3d.records import Frame


def _shift_world(frame, offset):
    """The same sweep with the world frame moved: a rigid change of the world frame."""
    return Frame(frame.points, offset @ frame.pose, frame.timestamp, frame.sequence_id,
                 frame.frame_index)


def test_every_estimator_returns_flow_of_all_points(scene_pair):
    ft, fn, gt, _ = scene_pair
    for name in ESTIMATORS:
        est = make_estimator(name)
        assert isinstance(est, FlowEstimator)
        flow = est.estimate(ft, fn)
        assert flow.flow.shape == (len(ft), 3) and flow.frame_id == ft.frame_id
        assert flow.dt == pytest.approx(0.1)


def test_zero_and_nn_baselines(scene_pair):
    ft, fn, gt, _ = scene_pair
    assert not make_estimator("zero").estimate(ft, fn).flow.any()
    nn = make_estimator("nn", NNFlowConfig(max_distance=1.0)).estimate(ft, fn)
    assert np.linalg.norm(nn.flow, axis=1).max() <= 1.0 + 1e-5
    assert not nn.flow[nn.is_ground].any()


def test_icp_is_accurate_on_synthetic_street(scene_pair):
    ft, fn, gt, _ = scene_pair
    flow = make_estimator("icp").estimate(ft, fn)
    fg = gt.instance_ids >= 0
    epe = three_way_epe(flow, gt, fg)             # background = the ground here
    zero = three_way_epe(np.zeros_like(gt.flow), gt, fg, dt=0.1)
    assert epe["bs"] < 0.01 and epe["fs"] < 0.02
    assert epe["fd"] < 0.35 * zero["fd"]
    boxes = box_mean_flow_errors(flow, gt)
    s = boxes.summary(threshold=0.15)
    assert s["num_moving_boxes"] >= 5 and s["frac_below"] >= 0.8


def test_icp_flow_does_not_depend_on_the_world_frame(scene_pair):
    """The estimator sees the world frame only through the alignment of its grids (voxels,
    ground tiles, floor cells, all anchored at the world origin): a shift by whole cells of every
    grid gives the same flow, far from the origin too; any other shift moves points across cell
    borders, which changes single objects' fits by centimetres but not the accuracy."""
    ft, fn, gt, _ = scene_pair
    cfg = ICPFlowConfig()
    a = make_estimator("icp").estimate(ft, fn)
    assert (np.linalg.norm(a.flow, axis=1) > 0.05).sum() > 100
    whole = 112.0  # 320 x 0.35 (voxel), 560 x 0.2 (fine_voxel), 112 x 1 (floor_cell), 7 x 16 (ground tiles)
    for cell in (cfg.voxel, cfg.fine_voxel, cfg.floor_cell, 16.0):
        assert abs(whole / cell - round(whole / cell)) < 1e-9
    off = pose_from_xyz_yaw(-3 * whole, whole, 5.0, 0.0)
    b = make_estimator("icp", workers=2).estimate(_shift_world(ft, off), _shift_world(fn, off))
    np.testing.assert_allclose(b.flow, a.flow, atol=1e-4)
    np.testing.assert_array_equal(b.is_ground, a.is_ground)
    off = pose_from_xyz_yaw(-300.0, 40.0, 5.0, 0.0)  # not whole cells
    c = make_estimator("icp", workers=2).estimate(_shift_world(ft, off), _shift_world(fn, off))
    acc = [float((np.linalg.norm(f.flow - gt.flow, axis=1) < 0.05).mean()) for f in (a, c)]
    assert min(acc) > 0.93 and abs(acc[0] - acc[1]) < 0.03
    assert (np.linalg.norm(a.flow - c.flow, axis=1) < 0.15).mean() > 0.99  # objects move ~1.1 m


def test_static_world_gives_zero_flow(scene_pair):
    ft, _, _, _ = scene_pair
    # the same sweep seen again from a pose 1 m ahead: everything static
    ego = pose_from_xyz_yaw(1.0, 0.0, 0.0, 0.0)
    pts = (ft.xyz.astype(np.float64) - ego[:3, 3]) @ ego[:3, :3]
    fn = Frame(pts.astype(np.float32), ft.pose @ ego, ft.timestamp + 0.1, "synth", 1)
    flow = make_estimator("icp").estimate(ft, fn)
    assert np.abs(flow.flow).max() < 1e-3


def test_bad_input():
    with pytest.raises(ConfigError):
        make_estimator("pointpwc")
    with pytest.raises(ConfigError):
        make_estimator("icp", NNFlowConfig())
    with pytest.raises(ConfigError):
        ICPFlowConfig(voxel=-1)
    f = Frame(np.zeros((5, 3), np.float32), np.eye(4), 1.0, "s", 0)
    with pytest.raises(DataError, match="same timestamp"):
        make_estimator("icp").estimate(f, f)


def test_empty_frames():
    f0 = Frame(np.zeros((0, 3), np.float32), np.eye(4), 0.0, "s", 0)
    f1 = Frame(np.zeros((0, 3), np.float32), np.eye(4), 0.1, "s", 1)
    for name in ESTIMATORS:
        assert len(make_estimator(name).estimate(f0, f1)) == 0
