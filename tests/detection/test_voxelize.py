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


def test_encoder_canvas_matches_the_channels_last_scatter_and_its_gradient():
    """Each pillar's pooled feature lands at (b, :, iy, ix) of every cloud, as a (B*ny*nx, C)
    scatter permuted to (B, C, ny, nx) would put it, and the gradient reaches the same pillars."""
    torch.manual_seed(0)
    enc = PillarEncoder(GRID, 5).train()
    a = np.array([[0.2, 0.2, 0.0], [0.6, 0.4, 1.0], [1.7, 1.1, 0.3]], np.float32)
    b = np.array([[1.3, 0.5, 0.2], [0.2, 0.2, -0.4]], np.float32)
    pillars = pillarize([a, b], GRID)
    bev = enc(pillars)
    ny, nx = GRID.shape
    x = torch.relu(enc.norm(enc.linear(pillars.features)))
    pooled = x.new_zeros(len(pillars.pillar_flat), 5).index_reduce(
        0, pillars.point_pillar, x, "amax", include_self=True)
    ref = x.new_zeros(2 * ny * nx, 5).index_put((pillars.pillar_flat,), pooled)
    ref = ref.view(2, ny, nx, 5).permute(0, 3, 1, 2)
    assert torch.equal(bev, ref)
    assert {tuple(v) for v in (bev.abs().sum(1) > 0).nonzero().tolist()} == {
        (int(f) // (ny * nx), int(f) % (ny * nx) // nx, int(f) % nx) for f in pillars.pillar_flat}
    w = torch.rand(bev.shape)
    g1, = torch.autograd.grad((bev * w).sum(), enc.linear.weight)
    g2, = torch.autograd.grad((ref * w).sum(), enc.linear.weight)
    assert torch.equal(g1, g2) and g1.abs().sum() > 0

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


def _noisy_street_with_car(seed=0, ground=-1.7, sigma=0.03):
    """A flat street with range-like noise and a car (1.5 m tall box of surface points) at x=20."""
    rng = np.random.default_rng(seed)
    g = np.column_stack([rng.uniform(10, 30, 20000), rng.uniform(-8, 8, 20000),
                         ground + rng.normal(0, sigma, 20000)])
    car = (np.abs(g[:, 0] - 20) < 2.2) & (np.abs(g[:, 1]) < 1.0)  # the car hides its ground
    roof = np.column_stack([rng.uniform(18, 22, 800), rng.uniform(-0.9, 0.9, 800),
                            np.full(800, ground + 1.5)])
    side = np.column_stack([rng.uniform(18, 22, 800), np.full(800, -0.9),
                            rng.uniform(ground + 0.3, ground + 1.5, 800)])
    return np.concatenate([g[~car], roof, side]).astype(np.float32)


def test_flat_mean_ground_is_unbiased_where_the_window_minimum_is_not():
    from fast3d.detection.voxelize import ground_grid, ground_height_map, ground_lookup
    grid = GridConfig(pillar_size=0.32, x_range=(0.0, 40.96), y_range=(-10.24, 10.24))
    pts = _noisy_street_with_car()
    pil = pillarize([pts], grid)
    lo = ground_height_map(pil, grid, 2, 12.0, "min")
    fm = ground_height_map(pil, grid, 2, 12.0, "flat_mean")
    iy, ix = int((0.0 + 10.24) / 0.64), int(20.0 / 0.64)  # output cell under the car
    assert float(lo[0, 0, iy, ix]) < -1.7 - 0.08  # the lowest of thousands of noisy returns
    assert float(fm[0, 0, iy, ix]) == pytest.approx(-1.7, abs=0.01)  # roof and sides not counted
    g = ground_lookup(ground_grid(pts, grid, 12.0), np.array([[20.0, 0.0], [100.0, 0.0]]), grid)
    assert g[0] == pytest.approx(-1.7, abs=0.01) and np.isnan(g[1])
    with pytest.raises(ValueError, match="ground method"):
        ground_height_map(pil, grid, 2, 12.0, "median")


def test_flat_mean_ground_falls_back_to_the_window_minimum_without_flat_pillars():
    from fast3d.detection.voxelize import ground_height_map
    grid = GridConfig(pillar_size=1.0, x_range=(0.0, 8.0), y_range=(-4.0, 4.0))
    # one pillar whose points span 1 m (not flat): the minimum stands for the ground
    pts = np.array([[0.5, -3.5, -2.0], [0.5, -3.5, -1.0]], np.float32)
    m = ground_height_map(pillarize([pts], grid), grid, 2, 2.0, "flat_mean")
    assert m[0, 0, 0, 0] == -2.0


def test_run_saved_before_the_ground_method_keeps_the_window_minimum(tmp_path):
    import yaml
    from fast3d.detection.checkpoint import read_run_config
    from fast3d.detection.config import PRESETS, config_to_dict
    from fast3d.detection.model import check_config
    from fast3d.errors import ConfigError
    assert all(PRESETS[p].detector.ground_method == "flat_mean" for p in ("quick", "full"))
    data = config_to_dict(PRESETS["quick"])
    for k in ("ground_method", "ground_band", "ground_flat"):
        data["detector"].pop(k)
    data["detector"]["ground_window"] = 5.0
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(data))
    det = read_run_config(tmp_path).detector
    assert det.ground_method == "min" and det.ground_window == 5.0
    from dataclasses import replace
    with pytest.raises(ConfigError, match="ground_method"):
        check_config(replace(det, ground_method="median"))


@pytest.mark.parametrize("shape", [(2, 1, 62, 54), (1, 1, 5, 7), (3, 1, 40, 1)])
@pytest.mark.parametrize("k", [1, 3, 19, 37])
def test_window_min_and_box_sum_match_pooling(shape, k):
    import torch.nn.functional as F
    from fast3d.detection.voxelize import _box_sum, _window_min
    g = torch.Generator().manual_seed(k)
    x = torch.randn(shape, generator=g)
    x[x > 1.5] = float("inf")  # empty cells
    pool_min = -F.max_pool2d(F.max_pool2d(-x, (k, 1), 1, (k // 2, 0)), (1, k), 1, (0, k // 2))
    assert torch.equal(_window_min(x, k), pool_min)
    y = torch.where(torch.isinf(x), torch.zeros_like(x), x)
    pool_sum = F.avg_pool2d(F.avg_pool2d(y, (k, 1), 1, (k // 2, 0)) * k, (1, k), 1, (0, k // 2)) * k
    torch.testing.assert_close(_box_sum(y, k), pool_sum, atol=1e-4, rtol=1e-5)
