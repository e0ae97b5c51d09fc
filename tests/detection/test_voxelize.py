"""Point cropping, field of view and pillarisation."""

import numpy as np
import pytest
import torch

from fast3d.detection import GridConfig
from fast3d.detection.encoder import PillarEncoder
from fast3d.detection.voxelize import crop_points, in_fov, pillarize

GRID = GridConfig(pillar_size=1.0, x_range=(0.0, 4.0), y_range=(-2.0, 2.0), z_range=(-3.0, 3.0))


def test_fov_known_values():
    xy = np.array([[1.0, 0.0], [1.0, 0.99], [1.0, 1.01], [1.0, -1.5], [-1.0, 0.0]])
    assert in_fov(xy, 45.0).tolist() == [True, True, False, False, False]
    assert in_fov(xy, 60.0).tolist() == [True, True, True, True, False]
    assert in_fov(xy, 180.0).all()


def test_crop_front_and_360():
    pts = np.array([[1, 0, 0], [1, 1.5, 0], [-1, 0, 0], [5, 0, 0], [1, 0, 4]], np.float32)
    assert crop_points(pts, GRID, 45.0).tolist() == [[1, 0, 0]]
    g360 = GridConfig(pillar_size=1.0, x_range=(-4.0, 4.0), y_range=(-2.0, 2.0), view="360")
    assert len(crop_points(pts, g360, 45.0)) == 3


def test_pillar_features_known_values():
    a = np.array([[0.2, 0.2, 0.0], [0.6, 0.4, 1.0], [2.5, -1.5, 0.5]], np.float32)
    b = np.array([[0.5, 0.5, 0.0]], np.float32)
    p = pillarize([a, b], GRID)
    assert p.batch_size == 2
    ny, nx = GRID.shape
    # pillars: cloud 0 cells (iy=2, ix=0) with 2 points and (iy=0, ix=2); cloud 1 cell (2, 0)
    assert p.pillar_flat.tolist() == [0 * nx + 2, 2 * nx + 0, ny * nx + 2 * nx]  # ascending
    f = p.features.numpy()
    assert f.shape == (4, 8)
    np.testing.assert_allclose(f[0, 3:6], [0.2 - 0.4, 0.2 - 0.3, -0.5], atol=1e-6)  # - mean
    np.testing.assert_allclose(f[0, 6:8], [0.2 - 0.5, 0.2 - 2.5 + 2.0], atol=1e-6)  # - centre
    assert p.point_pillar[0] == p.point_pillar[1] != p.point_pillar[3]


def test_encoder_scatter_shape_and_max_pool():
    torch.manual_seed(0)
    enc = PillarEncoder(GRID, 5).eval()
    a = np.array([[0.2, 0.2, 0.0], [0.6, 0.4, 1.0]], np.float32)
    bev = enc(pillarize([a, np.zeros((0, 3), np.float32)], GRID))
    assert bev.shape == (2, 5, 4, 4)
    nz = (bev.abs().sum(1) > 0).nonzero().tolist()
    assert all(b == 0 and iy == 2 and ix == 0 for b, iy, ix in nz)
    assert torch.all(bev[1] == 0)


def test_ground_height_map_known_values():
    from fast3d.detection.voxelize import ground_height_map
    grid = GridConfig(pillar_size=1.0, x_range=(0.0, 8.0), y_range=(-4.0, 4.0))
    pts = np.array([[0.5, -3.5, -2.0], [0.5, -3.5, 1.0], [7.5, 3.5, -1.0], [7.2, 3.2, 0.5]],
                   np.float32)
    m = ground_height_map(pillarize([pts], grid), grid, stride=2, window_m=2.0)
    assert m.shape == (1, 1, 4, 4)
    assert m[0, 0, 0, 0] == -2.0 and m[0, 0, 3, 3] == -1.0
    # cells without a point in reach: the frame's median of the covered cells
    assert m[0, 0, 1, 2] == -2.0


def test_height_feature_is_height_above_the_window_minimum_per_frame():
    from dataclasses import replace as _replace
    from fast3d.detection.voxelize import point_features_dim
    grid = GridConfig(pillar_size=1.0, x_range=(0.0, 8.0), y_range=(-4.0, 4.0),
                      height_feature=True, height_window=3.0)
    assert point_features_dim(grid) == point_features_dim(_replace(grid, height_feature=False)) + 1
    # frame 0: ground at -2 near (0.5, -3.5), a point 1.5 m up one pillar away, a far point alone;
    # frame 1: a lower point at the same place must not change frame 0's ground
    a = np.array([[0.5, -3.5, -2.0], [1.5, -3.5, -0.5], [7.5, 3.5, 0.25]], np.float32)
    b = np.array([[0.5, -3.5, -9.0]], np.float32)
    p = pillarize([a, b], grid)
    h = p.features[:, -1].numpy()
    assert p.features.shape[1] == point_features_dim(grid)
    np.testing.assert_allclose(h[:3], [0.0, 1.5, 0.0])  # 3 m window: +-1 pillar
    assert h[3] == 0.0


def test_absolute_z_off_drops_the_sensor_height_column_only():
    grid = GridConfig(pillar_size=1.0, x_range=(0.0, 8.0), y_range=(-4.0, 4.0),
                      height_feature=True, absolute_z=False)
    a = np.array([[0.5, -3.5, -2.0], [1.5, -3.5, -0.5]], np.float32)
    with_z = pillarize([a], GridConfig(pillar_size=1.0, x_range=(0.0, 8.0), y_range=(-4.0, 4.0),
                                       height_feature=True)).features
    p = pillarize([a], grid)
    np.testing.assert_allclose(p.features.numpy(), np.delete(with_z.numpy(), 2, axis=1))
    # a sensor mounted 0.5 m higher sees the same features
    b = a.copy()
    b[:, 2] -= 0.5
    np.testing.assert_allclose(pillarize([b], grid).features.numpy(), p.features.numpy(), atol=1e-6)
    np.testing.assert_allclose(p.z.numpy(), a[:, 2])


def test_run_saved_before_the_height_feature_reads_without_it(tmp_path):
    import yaml
    from fast3d.detection.checkpoint import read_run_config
    from fast3d.detection.config import PRESETS, config_to_dict
    assert PRESETS["quick"].detector.grid.height_feature and PRESETS["full"].detector.grid.height_feature
    data = config_to_dict(PRESETS["quick"])
    data["detector"]["grid"].pop("height_feature")
    data["detector"]["grid"].pop("absolute_z")
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(data))
    grid = read_run_config(tmp_path).detector.grid
    assert grid.height_feature is False and grid.absolute_z is True


def test_no_height_input_at_all_is_a_config_error():
    from fast3d.detection.model import check_config
    from fast3d.detection.config import DetectorConfig
    from fast3d.errors import ConfigError
    grid = GridConfig(pillar_size=0.32, x_range=(0.0, 69.12), y_range=(-39.68, 39.68),
                      absolute_z=False)
    with pytest.raises(ConfigError, match="height_feature"):
        check_config(DetectorConfig(grid=grid))
