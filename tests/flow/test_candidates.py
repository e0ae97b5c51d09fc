"""Object candidates (two-frame clusters, frame-t components, lone parts) and the guards of
the rigid fit (walls, raised ground)."""

import numpy as np

from fast3d.flow import GroundConfig, ICPFlowConfig
from fast3d.flow.clusters import object_candidates
from fast3d.flow.icp_flow import rigid_flow
from fast3d.flow.prepare import PreparedFrame, ground_mask


def _blob(rng, centre, n=300, size=(1.5, 1.5, 1.5)):
    return rng.uniform(-0.5, 0.5, (n, 3)) * size + centre


def test_objects_touching_only_after_moving_are_separate_candidates():
    rng = np.random.default_rng(0)
    # two objects 1.2 m apart at t; at t+1 the gap is closed (one joint cluster)
    a0, b0 = _blob(rng, [0, 0, 1]), _blob(rng, [2.7, 0, 1])
    a1, b1 = _blob(rng, [0.6, 0, 1]), _blob(rng, [2.1, 0, 1])
    src, dst = np.concatenate([a0, b0]), np.concatenate([a1, b1])
    joint, comp, parent, di, do, k = object_candidates(src, dst, ICPFlowConfig(), 0.1)
    assert len(np.unique(joint)) == 1                       # one two-frame cluster
    assert comp[0] != comp[-1] and comp.min() >= 0          # two frame-t components
    assert parent[comp[0]] == joint[0] == parent[comp[-1]]
    for c in (comp[0], comp[-1]):                           # both see all t+1 points
        assert np.isin(np.arange(len(dst)), di[do == c]).all()


def test_lone_cluster_gets_nearby_targets():
    rng = np.random.default_rng(1)
    src = _blob(rng, [0, 0, 1], size=(0.3, 1.5, 1.5))       # the back of a vehicle...
    part = _blob(rng, [2.0, 0, 1], size=(0.3, 1.5, 1.5))    # ...moved 2 m, now joined to
    body = _blob(rng, [4.0, 0, 1], n=2000, size=(3.5, 1.5, 1.5))   # a body seen at t+1 only
    far = _blob(rng, [30.0, 0, 1])
    dst = np.concatenate([part, body, far])
    joint, comp, parent, di, do, k = object_candidates(src, dst, ICPFlowConfig(), 0.1)
    assert (joint >= 0).all()
    tg = di[do == joint[0]]
    assert np.isin(np.arange(len(part)), tg).all()          # its own points at t+1
    assert not np.isin(np.arange(len(part) + len(body), len(dst)), tg).any()   # not far ones
    none = object_candidates(src, dst, ICPFlowConfig(spatial_targets="none"), 0.1)
    assert (none[0] < 0).all()                              # too unlike the t+1 cluster to pair
    # a look-alike cluster at t+1 is paired by the Hungarian step instead
    paired = object_candidates(src, part, ICPFlowConfig(spatial_targets="none"), 0.1)
    assert (paired[0] >= 0).all() and len(paired[3]) == len(part)


def _prepared(world, ground):
    return PreparedFrame(world, ground, np.zeros(3))


def test_static_wall_with_shifting_samples_stays_static():
    rng = np.random.default_rng(2)

    def wall(offset):     # 12 m x 3 m wall, sampled on rows that move with the "ego"
        x = np.arange(-6, 6, 0.08) + offset
        z = np.arange(0.2, 3.0, 0.25)
        xx, zz = np.meshgrid(x, z)
        return np.c_[xx.ravel(), np.full(xx.size, 8.0), zz.ravel()] + rng.normal(0, 0.01, (xx.size, 3))

    w0, w1 = wall(0.0), wall(0.05)
    w0 = w0[np.abs(w0[:, 0] + 1) > 0.8]              # an occlusion shadow that moves with the ego
    w1 = w1[np.abs(w1[:, 0] + 2) > 0.8]
    res = rigid_flow(_prepared(w0, np.zeros(len(w0), bool)), _prepared(w1, np.zeros(len(w1), bool)),
                     0.1, ICPFlowConfig(), np.random.default_rng(0))
    assert np.abs(res.flow).max() < 0.06


def test_raised_slab_is_found_but_not_reported_as_ground():
    rng = np.random.default_rng(3)
    road = np.c_[rng.uniform(-30, 30, (20000, 2)), rng.normal(0, 0.02, 20000)]
    road = road[road[:, 1] < 5]
    slab = np.c_[rng.uniform(-30, 30, 8000), rng.uniform(5, 14, 8000), 0.4 + rng.normal(0, 0.02, 8000)]
    person = _blob(rng, [0, 9, 1.5], n=200, size=(0.5, 0.5, 1.7))
    pts = np.concatenate([road, slab, person])
    g, raised = ground_mask(pts, GroundConfig(), np.random.default_rng(0), raised=True)
    nr, ns = len(road), len(slab)
    assert g[:nr].mean() > 0.98
    assert (g | raised)[nr:nr + ns].mean() > 0.9
    assert not (g | raised)[nr + ns:][person[:, 2] > 1.0].any()


def test_high_flat_surfaces_are_not_a_raised_level():
    """Car roofs (~1.5 m above the road) pass the plane test but lie too high for a slab."""
    rng = np.random.default_rng(4)
    road = np.c_[rng.uniform(-30, 30, (20000, 2)), rng.normal(0, 0.02, 20000)]
    roofs = np.c_[rng.uniform(-30, 30, 8000), rng.uniform(5, 14, 8000),
                  1.5 + rng.normal(0, 0.02, 8000)]
    pts = np.concatenate([road, roofs])
    _, raised = ground_mask(pts, GroundConfig(), np.random.default_rng(0), raised=True)
    assert raised[len(road):].mean() < 0.05
    _, raised = ground_mask(pts, GroundConfig(raised_max_height=0.0), np.random.default_rng(0),
                            raised=True)
    assert raised[len(road):].mean() > 0.9              # the old behaviour, for contrast
