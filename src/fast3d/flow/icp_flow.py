"""Training-free scene flow from the rigid motion of clustered objects (ICP-Flow, CVPR 2024).

Replaces the paper's PointPWC-Net (Sec. 4.1) behind the same interface: FAST3D only consumes the
mean flow of the points in a box (Sec. 3.2), which rigid object motion gives directly.

Steps (all in the world frame, ego motion removed by the poses):

1. ground removal by RANSAC in both frames, plus raised ground levels (sidewalk slabs) kept out
   of the clustering (:mod:`fast3d.flow.prepare`);
2. object candidates (:func:`fast3d.flow.clusters.object_candidates`): two-frame voxel
   clusters, the frame-t components inside them, components of over-large clusters (their
   floor layer taken off, then split with a finer voxel: pedestrians on a kept sidewalk),
   clusters seen at t only (paired across frames by the Hungarian method or matched against
   nearby t + 1 points);
3. per candidate: translation hypotheses from the displacement histogram, the centroid shift and
   no motion, then batched point-to-point ICP (:mod:`fast3d.flow.rigid`,
   ``scipy.spatial.cKDTree``) keeping the best hypothesis; by default planar (yaw and x-y
   translation), pedestrian-sized candidates x-y translation only;
4. rejection of implausible transforms (too fast, climbing too steeply, too few inliers, no
   gain over the identity) and of too slow ones (snapped to static); an implausible rotation
   (out of plane, or too fast a turn) is dropped and the translation alone is judged; flat
   candidates (walls) keep motion along themselves only with clear evidence; candidates whose
   targets explain few of their points are retried against all nearby t + 1 points;
5. a frame-t component keeps its own motion only if clearly better than its cluster's; small
   candidates next to a larger moving one take its motion where it explains them as well,
   single scan lines next to one take it always;
6. per-point flow ``R (p - c) + c + t - p`` for the source points of accepted candidates, the
   ground points inside their footprint and the raised-ground points touching a moving
   vehicle-sized one; all other points (ground, unmatched, static) get zero flow.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scipy.spatial import cKDTree

from .clusters import _group_bounds, object_candidates
from .config import ICPFlowConfig
from .prepare import PreparedFrame
from .register import borrow_neighbour_motion, register, retry
from .rigid import residuals



@dataclass(frozen=True, eq=False)
class RigidResult:
    """Per-point flow and per-candidate diagnostics of one frame pair.

    Attributes:
        flow: ``float32 (N, 3)`` world-frame flow of every point of frame t.
        cluster: ``int64 (N,)`` candidate index of each point of frame t, ``-1`` if none.
        rotation: ``(K, 3, 3)``, translation ``(K, 3)``: fitted motions (local coordinates).
        accepted: ``bool (K,)`` candidates whose motion was kept (moving).
        inlier_ratio: ``(K,)`` fraction of source points within ``inlier_dist`` after the fit.
        rms, rms_identity: ``(K,)`` RMS residual (capped at ``icp_max_dist``) of the fit and of
            no motion.
    """

    flow: np.ndarray
    cluster: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    accepted: np.ndarray
    inlier_ratio: np.ndarray
    rms: np.ndarray
    rms_identity: np.ndarray


def _fit_subset(rows: np.ndarray, owner: np.ndarray, k: int, cap: int,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """At most ``cap`` random ``(row, owner)`` pairs per owner, sorted by owner."""
    order = np.lexsort((rng.random(len(rows)), owner))
    rows, owner = rows[order], owner[order]
    start = np.searchsorted(owner, np.arange(k))
    rank = np.arange(len(rows)) - start[owner]
    keep = rank < cap
    return rows[keep], owner[keep]


def _attach_ground(prep: PreparedFrame, cluster: np.ndarray, moving: np.ndarray) -> None:
    """Give ground points (and raised ground) inside the x-y footprint of a moving candidate
    to it.

    The road under a vehicle is occluded, so "ground" points inside its footprint are its
    wheels and lower body; without them the box's mean flow (Sec. 3.2) would be pulled to zero.
    Updates ``cluster`` and ``moving`` in place.
    """
    ground = np.nonzero(prep.excluded)[0]
    movers = np.nonzero(moving)[0]
    if len(ground) == 0 or len(movers) == 0:
        return
    # coarse prefilter: ground points in 2 m cells touched by moving points (no KD-tree)
    cell = 2.0
    base = prep.world[movers, :2]
    mk = np.unique(np.concatenate([_cell_keys(base + [dx * cell, dy * cell], cell)
                                   for dx in (-1, 0, 1) for dy in (-1, 0, 1)]))
    gk = _cell_keys(prep.world[ground, :2], cell)
    pos = np.minimum(np.searchsorted(mk, gk), len(mk) - 1)
    ground = ground[mk[pos] == gk]
    if len(ground) == 0:
        return
    # each moving candidate's footprint: the bounds of its points along its principal axes
    lab, inv = np.unique(cluster[movers], return_inverse=True)
    inv = inv.reshape(-1)
    kc = len(lab)
    cnt = np.bincount(inv, minlength=kc).astype(np.float64)
    mu = np.stack([np.bincount(inv, base[:, i], kc) for i in range(2)], 1) / cnt[:, None]
    d = base - mu[inv]
    cov = np.zeros((kc, 2, 2))                                                  # kc x 2 x 2
    for i in range(2):
        for j in range(2):
            cov[:, i, j] = np.bincount(inv, d[:, i] * d[:, j], kc) / cnt
    _, vec = np.linalg.eigh(cov)                                                # principal axes
    uv = np.einsum("mi,mij->mj", d, vec[inv])
    lo, hi = _group_bounds(uv, inv, kc)
    # a ground point belongs to the candidate of its nearest moving point, if inside its box
    gxy = prep.world[ground, :2]
    _, near = cKDTree(base).query(gxy)
    c = inv[near]
    q = np.einsum("mi,mij->mj", gxy - mu[c], vec[c])
    inside = ((q >= lo[c]) & (q <= hi[c])).all(1) & (cnt[c] >= 3) & (cluster[ground] < 0)
    cluster[ground[inside]] = lab[c[inside]]
    moving[ground[inside]] = True


def _attach_raised(prep: PreparedFrame, cluster: np.ndarray, moving: np.ndarray,
                   cfg: ICPFlowConfig) -> None:
    """Give raised-ground points (kept out of the clustering, not ground) that touch a moving
    vehicle-sized candidate its motion, growing ``raised_attach_steps`` times by
    ``raised_attach_distance``: a car's sill and bumpers at the height of a nearby slab were
    taken for the slab and lie outside the footprint of the car's visible part. Updates
    ``cluster`` and ``moving`` in place."""
    if prep.raised is None or cfg.raised_attach_distance <= 0:
        return
    free = np.nonzero(prep.raised & (cluster < 0))[0]
    movers = np.nonzero(moving)[0]
    if len(free) == 0 or len(movers) == 0:
        return
    lab, inv = np.unique(cluster[movers], return_inverse=True)
    lo, hi = _group_bounds(prep.world[movers, :2], inv.reshape(-1), len(lab))
    big = lab[(hi - lo).max(1) > cfg.small_extent]          # vehicle-sized movers only
    seeds = movers[np.isin(cluster[movers], big)]
    for _ in range(cfg.raised_attach_steps):
        if len(seeds) == 0 or len(free) == 0:
            break
        d, j = cKDTree(prep.world[seeds]).query(prep.world[free],
                                                 distance_upper_bound=cfg.raised_attach_distance)
        hit = np.isfinite(d)
        got = free[hit]
        cluster[got] = cluster[seeds[j[hit]]]
        moving[got] = True
        seeds, free = got, free[~hit]


def _cell_keys(xy: np.ndarray, cell: float) -> np.ndarray:
    """int64 key of the ``cell``-sized x-y square of each point."""
    c = np.floor(xy / cell).astype(np.int64) + (1 << 20)
    return (c[:, 0] << 21) + c[:, 1]


def rigid_flow(prep_t: PreparedFrame, prep_n: PreparedFrame, dt: float, cfg: ICPFlowConfig,
               rng: np.random.Generator, workers: int = 1) -> RigidResult:
    """ICP-Flow on two prepared frames.

    Args:
        prep_t, prep_n: frames ``t`` and ``t + 1`` (world points and ground masks).
        dt: seconds from ``t`` to ``t + 1`` (> 0).
        cfg: estimator settings.
        rng: random generator (subsampling).
        workers: KD-tree query threads.
    Returns:
        :class:`RigidResult` with the flow of every point of frame ``t``.
    """
    n = len(prep_t.world)
    flow = np.zeros((n, 3), np.float32)
    sel_t = ~prep_t.excluded & (np.linalg.norm(prep_t.world[:, :2] - prep_t.origin[:2], axis=1)
                                  <= cfg.max_range)
    sel_n = ~prep_n.excluded & (np.linalg.norm(prep_n.world[:, :2] - prep_n.origin[:2], axis=1)
                                  <= cfg.max_range)
    it, in_ = np.nonzero(sel_t)[0], np.nonzero(sel_n)[0]
    src_all, dst_all = prep_t.world[it], prep_n.world[in_]
    if len(src_all) == 0 or len(dst_all) == 0:
        return RigidResult(flow, np.full(n, -1, np.int64), np.zeros((0, 3, 3)), np.zeros((0, 3)),
                           np.zeros(0, bool), *(np.zeros(0),) * 3)
    joint, comp, parent, d_index, o_d, k = object_candidates(src_all, dst_all, cfg, dt)
    final = np.where(comp >= 0, comp, joint)                        # finest candidate per point
    cluster = np.full(n, -1, np.int64)
    cluster[it] = final
    empty = np.zeros((0,))
    if k == 0:
        return RigidResult(flow, cluster, np.zeros((0, 3, 3)), np.zeros((0, 3)),
                           np.zeros(0, bool), empty, empty, empty)
    rows = np.concatenate([np.nonzero(joint >= 0)[0], np.nonzero(comp >= 0)[0]])
    owners = np.concatenate([joint[joint >= 0], comp[comp >= 0]])
    fs, o_s = _fit_subset(rows, owners, k, cfg.icp_points, rng)   # fitting points of frame t
    centre = np.stack([np.bincount(o_s, src_all[fs, c], k) for c in range(3)], 1)
    centre /= np.bincount(o_s, minlength=k)[:, None]
    x = src_all[fs] - centre[o_s]                                   # local coordinates
    y = dst_all[d_index] - centre[o_d]
    r, t, accepted, inl, rms, rms0, tree, npts = register(x, o_s, y, o_d, k, dt, cfg, rng,
                                                           workers)
    # retry: candidates whose targets missed most of their points (an object broken into
    # several clusters at t + 1) are registered again against every nearby t + 1 point
    again = ~accepted & (inl < cfg.min_inlier_ratio) & (npts >= cfg.retry_min_points)
    if cfg.retry_margin > 0 and again.any():
        retry(np.nonzero(again)[0], x, o_s, centre, dst_all, dt, cfg, rng, workers,
               (r, t, accepted, inl, rms, rms0))
    cap = cfg.icp_max_dist

    def rms_of(rr, tt):
        res_ = residuals(x, o_s, tree, rr, tt, cap, workers)
        return np.sqrt(np.bincount(o_s, res_ ** 2, k) / npts)

    # level 2: each component keeps its own motion only where clearly better than its parent's
    lv2 = np.nonzero(parent != np.arange(k))[0]
    if len(lv2):
        pj = parent[lv2]
        r_p, t_p = r.copy(), t.copy()          # parent motion in each component's coordinates
        r_p[lv2] = r[pj]
        t_p[lv2] = np.einsum("kij,kj->ki", r[pj], centre[lv2] - centre[pj]) + centre[pj] \
            - centre[lv2] + t[pj]
        rms_p = rms_of(r_p, t_p)
        own = accepted[lv2] & (~accepted[pj] | (rms[lv2] < cfg.split_gain * rms_p[lv2]))
        use_p = ~own & accepted[pj]
        r[lv2[use_p]], t[lv2[use_p]] = r_p[lv2[use_p]], t_p[lv2[use_p]]
        accepted[lv2] = own | use_p
    if cfg.neighbour_distance > 0 and accepted.any():
        borrow_neighbour_motion(x, o_s, centre, npts, dst_all, r, t, accepted, cfg)
    # per-point flow of all source points of accepted candidates
    m = cluster >= 0
    m[m] = accepted[cluster[m]]
    if cfg.attach_ground and accepted.any():
        _attach_ground(prep_t, cluster, m)
        _attach_raised(prep_t, cluster, m, cfg)
    pi = np.nonzero(m)[0]
    ci = cluster[pi]
    p = prep_t.world[pi] - centre[ci]
    moved = np.einsum("mij,mj->mi", r[ci], p) + t[ci]
    flow[pi] = (moved - p).astype(np.float32)
    return RigidResult(flow, cluster, r, t, accepted, inl, rms, rms0)
