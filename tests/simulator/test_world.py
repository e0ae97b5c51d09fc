"""The static world: sidewalks follow the graded road, agents stand on what the sensor sees."""

import numpy as np
import pytest

from fast3d.simulator.shapes import BOX
from fast3d.simulator.sequence import build_sequence
from fast3d.simulator.world import CURB, SIDEWALK_TILE, World, _tile_centre, sidewalk_tiles


def _world(gx=0.012, gy=-0.01, ring=6.0):
    xs, ys = np.array([-120.0, 0.0, 130.0]), np.array([-90.0, 0.0, 100.0])
    ground = np.array([0.04, 2 * np.pi / 40, 2 * np.pi / 60, 0.3, 1.1, gx, gy])
    return World(xs, ys, 8.0, ground, np.zeros((0, 9)), np.zeros(0), np.zeros(0, bool), ring)


def test_sidewalk_tiles_partition_the_ring():
    x0, x1, y0, y1, ring = 8.0, 122.0, 8.0, 92.0, 6.0
    tiles = sidewalk_tiles(x0, x1, y0, y1, ring)
    assert (tiles[:, 2:] <= SIDEWALK_TILE + 1e-9).any(axis=1).all()  # short along the curb
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(x0, x1, 4000), rng.uniform(y0, y1, 4000)])
    cx, cy, in_ring = _tile_centre(pts[:, 0], pts[:, 1], x0, x1, y0, y1, ring)
    inside = ((np.abs(pts[:, None, 0] - tiles[None, :, 0]) < tiles[None, :, 2] / 2)
              & (np.abs(pts[:, None, 1] - tiles[None, :, 1]) < tiles[None, :, 3] / 2))  # (P, K)
    # every ring point lies in exactly one slab, the one _tile_centre names; others in none
    assert np.array_equal(inside.sum(1), in_ring.astype(int))
    k = inside[in_ring].argmax(1)
    np.testing.assert_allclose(cx[in_ring], tiles[k, 0])
    np.testing.assert_allclose(cy[in_ring], tiles[k, 1])
    edge = np.minimum.reduce([pts[:, 0] - x0, x1 - pts[:, 0], pts[:, 1] - y0, y1 - pts[:, 1]])
    assert np.array_equal(in_ring, edge < ring)


def test_sidewalk_stands_a_curb_above_the_road_everywhere():
    w = _world()
    rng = np.random.default_rng(1)
    # points on the sidewalks of block (1, 1) (curbs at x 8..122, y 8..92), all along its edges
    along = rng.uniform(8.0, 122.0, 500)
    pts = np.column_stack([along, np.full(500, 8.0 + 2.0)])
    h = w.surface_height(pts[:, 0], pts[:, 1]) - w.road_height(pts[:, 0], pts[:, 1])
    # one flat slab at the block centre's height was up to 0.6 m off on this 1 % grade
    assert h.min() > CURB - 0.06 and h.max() < CURB + 0.06
    # the block's open inside and the roads are at road height
    np.testing.assert_allclose(w.surface_height(60.0, 50.0), w.road_height(60.0, 50.0))
    np.testing.assert_allclose(w.surface_height(0.0, 50.0), w.road_height(0.0, 50.0))


@pytest.mark.parametrize("preset", ["kitti-like", "waymo-like"])
def test_pedestrians_stand_on_the_slab_the_sensor_sees(preset):
    r = build_sequence(preset, 10, 3, 0)
    w = r.world
    slabs = w.prims[w.is_ground & (w.prims[:, 8] == BOX)]
    assert len(slabs) > 4
    ped = r.cls == 1
    st = r.states[:, ped].reshape(-1, 4)
    bottom = st[:, 2] - r.lwh[ped, 2][None].repeat(r.states.shape[0], 0).reshape(-1) / 2
    _, _, on_block = w.block_of(st[:, 0], st[:, 1])
    assert on_block.any()
    # the top of the slab under each pedestrian on a block is where its feet are
    p = st[on_block]
    lx = np.abs(p[:, None, 0] - slabs[None, :, 0]) <= slabs[None, :, 3]
    ly = np.abs(p[:, None, 1] - slabs[None, :, 1]) <= slabs[None, :, 4]
    under = lx & ly  # (N, S)
    assert under.any(1).all()
    top = np.where(under, slabs[None, :, 2] + slabs[None, :, 5], -np.inf).max(1)
    np.testing.assert_allclose(bottom[on_block], np.maximum(top, w.road_height(p[:, 0], p[:, 1])),
                               atol=1e-9)
    rise = bottom[on_block] - w.road_height(p[:, 0], p[:, 1])
    assert rise.min() > CURB - 0.08 and rise.max() < CURB + 0.08


def test_blocks_too_small_for_their_sidewalk_rings_are_a_config_error():
    from dataclasses import replace

    from fast3d.errors import ConfigError
    from fast3d.simulator.sequence import get_preset
    from fast3d.simulator.world import make_grid
    scene = get_preset("kitti-like").scene
    make_grid(scene, 100.0, np.random.default_rng(0))  # the presets' blocks are ~46 m and more
    with pytest.raises(ConfigError, match="curb to curb"):
        make_grid(replace(scene, block=(20.0, 30.0)), 100.0, np.random.default_rng(0))
