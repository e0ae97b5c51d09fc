"""Box height and centre height from the points (refinement.height; not in the paper)."""

import numpy as np
import pytest

from fast3d.errors import ConfigError
from fast3d.geometry import transform_boxes
from fast3d.pseudo_labeling.synthetic import line_scene
from fast3d.records import Frame
from fast3d.refinement import RefinementConfig
from fast3d.refinement.height import height_from_points
from fast3d.tracking import TrackSet


def _track(frames, cls="Vehicle", dz=0.15, h=2.0):
    """One track on the scene's object: the true boxes (world), too tall and too high."""
    b = np.array([transform_boxes(f.boxes.boxes, f.pose)[0] for f in frames])
    b[:, 5] = h
    b[:, 2] += dz + (h - 1.6) / 2  # the box bottom 0.15 m above the ground
    n = len(frames)
    return TrackSet(np.zeros(n, np.int64), np.arange(n), b, np.full(n, 0.9), np.ones(n, bool),
                    np.full(n, 100), b, np.full(n, 100), np.zeros((n, 3)), np.zeros(n),
                    np.array([0]), np.array([cls]), n)


def test_height_and_bottom_come_from_the_points():
    frames, flows = line_scene(10, velocity=(5.0, 0.0), points=400)
    ts = _track(frames)
    out, = height_from_points([ts], frames, flows)
    np.testing.assert_allclose(out.boxes[:, 5], 1.6, atol=0.02)  # the roof's points
    np.testing.assert_allclose(out.boxes[:, 2] - out.boxes[:, 5] / 2, 0.0, atol=0.02)  # on the ground
    np.testing.assert_array_equal(out.boxes[:, [0, 1, 3, 4, 6]], ts.boxes[:, [0, 1, 3, 4, 6]])
    # classes outside height_classes are not measured; the step can be switched off
    cfg = RefinementConfig(height_classes=("Vehicle", "Cyclist"))
    ped, = height_from_points([_track(frames, "Pedestrian")], frames, flows, cfg)
    np.testing.assert_array_equal(ped.boxes, _track(frames, "Pedestrian").boxes)
    off, = height_from_points([ts], frames, flows, RefinementConfig(height_from_points=False))
    assert off is ts


def test_a_branch_above_the_roof_is_not_the_roof_and_height_change_is_limited():
    frames, flows = line_scene(10, velocity=(5.0, 0.0), points=400)
    branched = []
    for f in frames:  # a few points 1.2 m above the roof, over the car's middle
        c = f.boxes.boxes[0]
        extra = np.column_stack([np.full(6, c[0]), np.linspace(-0.3, 0.3, 6) + c[1],
                                 np.full(6, c[2] + 0.8 + 1.2)]).astype(np.float32)
        branched.append(Frame(np.concatenate([f.points, extra]), f.pose, f.timestamp,
                              f.sequence_id, f.frame_index, boxes=f.boxes))
    out, = height_from_points([_track(branched)], branched, [None] * 10)
    np.testing.assert_allclose(out.boxes[:, 5], 1.6, atol=0.02)
    # a box whose measured height differs by more than height_max_change only moves that far
    lim, = height_from_points([_track(frames, h=3.0)], frames, flows)
    np.testing.assert_allclose(lim.boxes[:, 5], 3.0 * 0.7)


def test_without_ground_around_the_box_it_is_left_alone():
    frames, flows = line_scene(5, velocity=(5.0, 0.0), points=400)
    bare = []
    for f in frames:
        pts = f.points[f.points[:, 2] > -1.7]  # no ground returns (sensor 1.8 m up)
        bare.append(Frame(pts, f.pose, f.timestamp, f.sequence_id, f.frame_index, boxes=f.boxes))
    ts = _track(bare)
    out, = height_from_points([ts], bare, [None] * 5)
    np.testing.assert_array_equal(out.boxes, ts.boxes)
    with pytest.raises(ConfigError, match="height_max_change"):
        RefinementConfig(height_max_change=1.5)


def _sidewalk_frame(curb_offset=2.3, slab=0.15):
    """One frame (identity pose): a pedestrian standing on a sidewalk slab ``slab`` m above the
    road, ``curb_offset`` m from the curb (the road at y < -curb_offset)."""
    g = np.stack(np.meshgrid(np.arange(-6, 6, 0.1), np.arange(-6, 6, 0.1)), -1).reshape(-1, 2)
    g = g[(np.abs(g[:, 0]) > 0.5) | (np.abs(g[:, 1]) > 0.5)]
    z = np.where(g[:, 1] > -curb_offset, slab, 0.0)
    body = np.stack(np.meshgrid(np.linspace(-0.2, 0.2, 5), np.linspace(-0.2, 0.2, 5),
                                np.linspace(slab + 0.35, slab + 1.7, 12)), -1).reshape(-1, 3)
    pts = np.concatenate([np.column_stack([g, z]), body]).astype(np.float32)
    return Frame(pts, np.eye(4), 0.0, "s", 0)


def test_a_pedestrian_near_the_curb_stands_on_the_sidewalk_with_a_narrow_ring():
    frame = _sidewalk_frame()
    box = np.array([[0.0, 0.0, 0.05 + 0.85, 0.8, 0.8, 1.7, 0.0]])  # bottom 0.1 m under the slab

    def bottom(cfg, cls="Pedestrian"):
        ts = TrackSet(np.zeros(1, np.int64), np.zeros(1, np.int64), box, np.full(1, 0.9),
                      np.ones(1, bool), np.full(1, 100), box, np.full(1, 100), np.zeros((1, 3)),
                      np.zeros(1), np.array([0]), np.array([cls]), 1)
        out, = height_from_points([ts], [frame], [None], cfg)
        return float(out.boxes[0, 2] - out.boxes[0, 5] / 2)
    # a 4 m ring reaches the road one curb lower: the ground is a mix of road and slab
    assert bottom(RefinementConfig(pedestrian_ground_margin=4.0)) < 0.12
    # a ring that stays on the slab finds the slab
    assert bottom(RefinementConfig(pedestrian_ground_margin=1.5)) == pytest.approx(0.15, abs=0.01)
    # other classes keep height_ground_margin
    cfg = RefinementConfig(pedestrian_ground_margin=1.5, height_ground_margin=4.0)
    assert bottom(cfg, "Cyclist") < 0.12
    with pytest.raises(ConfigError):
        RefinementConfig(pedestrian_ground_margin=0.1)


def _ground_and_top_numpy(pts, ground_flag, box, cfg, ring_width):
    """The rule of fast3d.refinement.height for one box, in NumPy (the code it had before the
    compiled pass): ``(ground z, top z)``, NaN where not measurable."""
    c, s = np.cos(box[6]), np.sin(box[6])
    dx, dy = pts[:, 0] - box[0], pts[:, 1] - box[1]
    lx, ly = np.abs(dx * c + dy * s), np.abs(-dx * s + dy * c)
    hl, hw = box[3] / 2, box[4] / 2
    ring = ((lx > hl + 0.2) | (ly > hw + 0.2)) & (lx <= hl + ring_width) & (ly <= hw + ring_width)
    if ground_flag is not None:
        ring &= ground_flag
    if ring.sum() < cfg.height_min_points:
        return np.nan, np.nan
    z = pts[ring, 2]
    k = int(0.05 * (z.size - 1))
    ground = float(z[z <= np.partition(z, k)[k] + cfg.height_ground_band].mean())
    inner = (lx < 0.45 * box[3]) & (ly < 0.45 * box[4])
    if ground_flag is not None:
        inner &= ~ground_flag
    zin = pts[inner, 2]
    # the object stands on its ground: none of its points may lie well below it (else the ring
    # saw something else, e.g. a far car whose road is hidden behind it)
    if zin.size and zin.min() < ground - cfg.height_ground_band:
        return np.nan, np.nan
    above = np.sort(zin[zin > ground + 0.3])
    if above.size < cfg.height_min_points:
        return ground, np.nan
    # the object's top: the highest point reached from below without a vertical gap wider than
    # height_max_gap (a branch or sign above the roof is not the roof)
    gap = np.flatnonzero(np.diff(above) > cfg.height_max_gap)
    return ground, float(above[gap[0]] if gap.size else above[-1])


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("with_flags", [True, False])
def test_the_compiled_pass_matches_the_numpy_rule_box_by_box(with_flags, dtype):
    """_ground_and_top_rows (one compiled pass per frame) against _ground_and_top_numpy (one
    box): random boxes over a random scene with ground, objects, pits below some boxes (no
    ground then), mis-flagged object points, boxes with few or no points."""
    from fast3d.refinement.height import _CLEARANCE, _ground_and_top_rows
    rng = np.random.default_rng(4)
    cfg = RefinementConfig()
    n = 20000
    pts = np.c_[rng.uniform(-30, 30, (n, 2)), rng.normal(0.0, 0.05, n), np.zeros(n)]
    obj = rng.random(n) < 0.3
    pts[obj, 2] = rng.uniform(0.0, 2.5, obj.sum())
    flag = pts[:, 2] < 0.15
    flag[obj & (rng.random(n) < 0.1)] = True  # flow flags some object points as ground
    pit = np.hypot(pts[:, 0] - 10, pts[:, 1] - 10) < 1.2  # object points well below the ground
    pts[pit & obj, 2], flag[pit & obj] = -1.0, False
    sparse = np.array([[52.0, 50.0, 0.0, 0.0], [48.0, 50.0, 0.01, 0.0], [50.0, 52.0, 0.0, 0.0]])
    pts, flag = np.r_[pts, sparse].astype(dtype), np.r_[flag, [True] * 3]  # 3 < height_min_points
    flag = flag if with_flags else None
    m = 60
    boxes = np.c_[rng.uniform(-25, 25, (m, 2)), np.full(m, 0.8), rng.uniform(0.5, 5.0, (m, 2)),
                  rng.uniform(1.0, 2.0, m), rng.uniform(-np.pi, np.pi, m)]
    boxes[:6, :2], boxes[:6, 3:5] = [10, 10], 4.0  # over the pit, which the ring does not reach
    boxes[6:9, :2] = [[40, 0], [31, 31], [50, 50]]  # beyond the cloud: no or few points
    ring = np.where(rng.random(m) < 0.5, cfg.pedestrian_ground_margin, cfg.height_ground_margin)
    idx_all, indptr = [], [0]
    for b, r in zip(boxes, ring):  # every point within the query reach (a superset is fine)
        sel = np.flatnonzero(np.hypot(*(pts[:, :2] - b[:2]).T) < np.hypot(*b[3:5]) / 2 + r * 1.5)
        idx_all.append(sel)
        indptr.append(indptr[-1] + sel.size)
    idx = np.concatenate(idx_all)
    g, t = _ground_and_top_rows(pts, np.zeros(1, np.bool_) if flag is None else flag, flag is not None,
                                np.asarray(indptr), idx, boxes, ring, cfg.height_min_points,
                                cfg.height_ground_band, cfg.height_max_gap, _CLEARANCE)
    ref = np.array([_ground_and_top_numpy(pts[s, :3], None if flag is None else flag[s], b, cfg, r)
                    for s, b, r in zip(idx_all, boxes, ring)])
    # NaN where NaN; float32 points: the reference's mean is float32, the kernel's float64
    np.testing.assert_allclose(np.c_[g, t], ref, rtol=0, atol=1e-9 if dtype == np.float64 else 1e-5)
    assert np.isfinite(ref).all(axis=1).sum() >= 10  # ground and top
    assert (np.isfinite(ref[:, 0]) & np.isnan(ref[:, 1])).any()  # ground, no top
    assert np.isnan(ref[:6, 0]).all() and np.isnan(ref[6:9, 0]).any()  # no ground: pit, no points
