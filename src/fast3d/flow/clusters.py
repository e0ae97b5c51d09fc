"""Joint clustering of two sweeps and pairing of clusters across frames (ICP-Flow, CVPR 2024).

The non-ground points of frames ``t`` and ``t + 1`` (world frame) are clustered together with a
voxel connected-components pass (26-neighbourhood; ``scipy.sparse.csgraph``), which is much faster
than DBSCAN on 10^5 points and gives the same grouping at a density-independent radius. A cluster
holding points of both frames is one object candidate; clusters seen in one frame only (an object
that moved farther than its own length) are paired across frames by the Hungarian algorithm on
their centroid distance. :func:`object_candidates` turns all this into the object candidates
that :mod:`fast3d.flow.icp_flow` registers.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .config import ICPFlowConfig

# the 13 "forward" offsets of the 26-neighbourhood (the other 13 are their negatives)
_OFFSETS = np.array([(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)
                     if (dx, dy, dz) > (0, 0, 0)], dtype=np.int64)


def voxel_clusters(points: np.ndarray, voxel: float) -> np.ndarray:
    """Connected components of occupied voxels.

    Args:
        points: ``(M, 3)`` points.
        voxel: voxel side (m); points in touching voxels (26-neighbourhood) share a cluster.
    Returns:
        ``int64 (M,)`` cluster label of each point, ``0 .. C-1``.
    """
    m = len(points)
    if m == 0:
        return np.zeros(0, np.int64)
    v = np.floor(points / voxel).astype(np.int64)
    v -= v.min(0) - 1                                   # >= 1 so that neighbours stay >= 0
    dims = v.max(0) + 2
    key = (v[:, 0] * dims[1] + v[:, 1]) * dims[2] + v[:, 2]
    uniq, inv = np.unique(key, return_inverse=True)
    vz = uniq % dims[2]
    vy = (uniq // dims[2]) % dims[1]
    vx = uniq // (dims[1] * dims[2])
    rows, cols = [], []
    for dx, dy, dz in _OFFSETS:
        nk = ((vx + dx) * dims[1] + (vy + dy)) * dims[2] + (vz + dz)
        pos = np.searchsorted(uniq, nk)
        pos[pos >= len(uniq)] = 0
        hit = uniq[pos] == nk
        rows.append(np.nonzero(hit)[0])
        cols.append(pos[hit])
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    g = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(len(uniq), len(uniq)))
    _, lab = connected_components(g, directed=False)
    return lab[inv].astype(np.int64)


def split_off_floor(points: np.ndarray, voxel: float, cell: float, band: float,
                    return_floor: bool = False):
    """Connected components of an over-large cluster after taking off its floor layer.

    A pedestrian standing on a sidewalk that RANSAC kept (uneven ground, or a slab too narrow
    for its tile) is connected through it to every hedge and wall nearby. The floor layer,
    points within ``band`` (m) of the lowest point of their ``cell``-sized x-y square, is
    taken off; the rest is clustered with ``voxel``; the floor points form one extra label
    (static: too large to be an object). ``band <= 0`` clusters all points as they are.

    Returns:
        ``int64 (M,)`` labels ``0 .. C-1`` (with ``return_floor`` also the ``bool (M,)``
        floor mask).
    """
    if band <= 0 or len(points) == 0:
        lab = voxel_clusters(points, voxel)
        return (lab, np.zeros(len(points), bool)) if return_floor else lab
    c = np.floor(points[:, :2] / cell).astype(np.int64)
    _, inv = np.unique(c[:, 0] * (1 << 32) + c[:, 1], return_inverse=True)
    inv = inv.reshape(-1)
    zmin = np.full(int(inv.max()) + 1, np.inf)
    np.minimum.at(zmin, inv, points[:, 2])
    floor = points[:, 2] - zmin[inv] < band
    lab = np.empty(len(points), np.int64)
    rest = np.nonzero(~floor)[0]
    sub = voxel_clusters(points[rest], voxel)
    lab[rest] = sub
    lab[floor] = int(sub.max()) + 1 if len(sub) else 0
    return (lab, floor) if return_floor else lab


def _split_off_people(src, sub, nsub, cfg: ICPFlowConfig):
    """Pedestrian-sized pieces (at most ``small_extent`` long, ``person_min_height`` tall,
    ``2 min_cluster_points`` points) of frame-t components between ``person_split_extent`` and ``fine_extent`` long,
    found like :func:`split_off_floor`, become components of their own; the rest of each
    component stays whole (a vehicle is not broken up). Returns ``(sub, nsub)``."""
    _, _, e0 = cluster_stats(src, sub, nsub)
    top = cfg.fine_extent or cfg.max_cluster_extent
    mid = np.nonzero((e0[sub] > cfg.person_split_extent) & (e0[sub] <= top))[0]
    if len(mid) == 0:
        return sub, nsub
    piece, floor = split_off_floor(src[mid], cfg.fine_voxel, cfg.floor_cell, cfg.floor_band,
                                   return_floor=True)
    npc = int(piece.max()) + 1
    cnt, _, ext = cluster_stats(src[mid], piece, npc)
    zlo = np.full(npc, np.inf)
    zhi = np.full(npc, -np.inf)
    np.minimum.at(zlo, piece, src[mid, 2])
    np.maximum.at(zhi, piece, src[mid, 2])
    person = ((ext <= cfg.small_extent) & (cnt >= 2 * cfg.min_cluster_points)
              & (zhi - zlo >= cfg.person_min_height))
    pick = person[piece] & ~floor                                # never the floor layer
    if not pick.any():
        return sub, nsub
    sub = sub.copy()
    sub[mid[pick]] = nsub + piece[pick]
    _, sub = np.unique(sub, return_inverse=True)
    return sub.reshape(-1), int(sub.max()) + 1


@njit(cache=True)
def _group_bounds(xy, labels, n):  # pragma: no cover - compiled
    lo = np.full((n, 2), np.inf)
    hi = np.full((n, 2), -np.inf)
    for i in range(len(labels)):
        g = labels[i]
        for c in range(2):
            v = xy[i, c]
            if v < lo[g, c]:
                lo[g, c] = v
            if v > hi[g, c]:
                hi[g, c] = v
    return lo, hi


def cluster_stats(points: np.ndarray, labels: np.ndarray, n_labels: int):
    """Per-cluster count, centroid ``(C, 3)`` and x-y extent ``(C,)`` (max of the two sides)."""
    cnt = np.bincount(labels, minlength=n_labels)
    cen = np.stack([np.bincount(labels, points[:, k], n_labels) for k in range(3)], 1)
    cen /= np.maximum(cnt, 1)[:, None]
    lo, hi = _group_bounds(np.ascontiguousarray(points[:, :2], dtype=np.float64),
                           labels.astype(np.int64), n_labels)
    ext = np.where(cnt > 0, (hi - lo).max(1), 0.0)
    return cnt, cen, ext


def pair_single_frame_clusters(cen_src: np.ndarray, n_src: np.ndarray, cen_dst: np.ndarray,
                               n_dst: np.ndarray, max_dist: float, max_ratio: float
                               ) -> tuple[np.ndarray, np.ndarray]:
    """Hungarian pairing of clusters seen only in frame t with clusters seen only in t + 1.

    Args:
        cen_src, cen_dst: ``(A, 3)``, ``(B, 3)`` centroids; ``n_src``, ``n_dst`` point counts.
        max_dist: largest centroid displacement of a pair (m).
        max_ratio: largest ratio between the two point counts.
    Returns:
        ``(ia, ib)`` indices of the paired clusters.
    """
    if len(cen_src) == 0 or len(cen_dst) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    d = np.linalg.norm(cen_src[:, None, :2] - cen_dst[None, :, :2], axis=-1)      # A x B
    ratio = np.maximum(n_src[:, None], n_dst[None]) / np.maximum(
        np.minimum(n_src[:, None], n_dst[None]), 1)
    ok = (d <= max_dist) & (ratio <= max_ratio)
    if not ok.any():
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    cost = np.where(ok, d, 1e6)
    ia, ib = linear_sum_assignment(cost)
    keep = ok[ia, ib]
    return ia[keep].astype(np.int64), ib[keep].astype(np.int64)


def object_candidates(src: np.ndarray, dst: np.ndarray, cfg: ICPFlowConfig, dt: float):
    """Object candidates at two levels and their target points.

    Level 1: the two-frame (joint) clusters that have frame-t+1 points, or are paired with a
    frame-t+1-only cluster. Level 2: where a joint cluster holds several connected components of
    the frame-t points alone (objects that touch only after moving, or one object broken up by
    sparse beams), each component is a candidate too; :func:`rigid_flow` keeps, per component,
    the better of its own motion and its joint cluster's. A candidate's targets are the frame
    t+1 points of its joint cluster (or of the paired cluster).

    Returns:
        ``joint (Ms,)`` level-1 candidate of each source point and ``comp (Ms,)`` its level-2
        candidate (``-1`` none), ``parent (k,)`` level-1 candidate of each candidate (itself
        for level 1), ``dst_index (D,)`` and ``dst_owner (D,)``: target points (indices into
        ``dst``, repeated where candidates share a joint cluster) sorted by owner, and ``k``.
    """
    ns = len(src)
    both = np.concatenate([src, dst])
    lab = voxel_clusters(both, cfg.voxel)
    nl = int(lab.max()) + 1 if len(lab) else 0
    ls, ld = lab[:ns], lab[ns:]
    cnt_s = np.bincount(ls, minlength=nl)
    cnt_d = np.bincount(ld, minlength=nl)
    _, _, ext = cluster_stats(both, lab, nl)
    big_enough = (cnt_s + cnt_d >= cfg.min_cluster_points) & (ext <= cfg.max_cluster_extent)
    # joint clusters seen in one frame only: pair them across frames (moved > their length)
    target = np.where(big_enough & (cnt_d > 0), np.arange(nl), -1)          # joint -> target
    only_s = np.nonzero(big_enough & (cnt_d == 0))[0]
    only_d = np.nonzero(big_enough & (cnt_s == 0))[0]
    if len(only_s) and len(only_d):
        _, cen_s, _ = cluster_stats(src, ls, nl)
        _, cen_d, _ = cluster_stats(dst, ld, nl)
        ia, ib = pair_single_frame_clusters(cen_s[only_s], cnt_s[only_s], cen_d[only_d],
                                            cnt_d[only_d], cfg.max_speed * dt,
                                            cfg.pair_max_size_ratio)
        target[only_s[ia]] = only_d[ib]
    target[cnt_s < cfg.min_source_points] = -1
    # unpaired clusters seen at t only (a part that moved away from itself, e.g. the back of
    # a fast vehicle) are candidates too; their targets come from the nearby points only
    lone = big_enough & (cnt_d == 0) & (target < 0) & (cnt_s >= cfg.lone_min_points)
    lone &= cfg.spatial_targets != "none"
    target[lone] = nl                                    # an empty target cluster
    # level 1
    lv1 = np.nonzero(target >= 0)[0]
    kj = len(lv1)
    jid = np.full(nl, -1, np.int64)
    jid[lv1] = np.arange(kj)
    # level 2: components of the source points alone inside multi-component joint clusters
    sub = voxel_clusters(src, cfg.voxel)
    nsub = int(sub.max()) + 1 if len(sub) else 0
    if cfg.fine_voxel > 0 and nsub:
        # components too large to be one object (a pedestrian brushing a hedge) are split
        # again with a finer voxel
        _, _, e0 = cluster_stats(src, sub, nsub)
        big = np.nonzero(e0[sub] > (cfg.fine_extent or cfg.max_cluster_extent))[0]
        if len(big):
            fine = split_off_floor(src[big], cfg.fine_voxel, cfg.floor_cell, cfg.floor_band)
            sub = sub.copy()
            sub[big] = nsub + fine
            _, sub = np.unique(sub, return_inverse=True)
            nsub = int(sub.max()) + 1
        if cfg.person_split_extent > 0:
            sub, nsub = _split_off_people(src, sub, nsub, cfg)
    sub_joint = np.zeros(nsub, np.int64)
    sub_joint[sub] = ls                                  # every component lies in one joint cluster
    sub_cnt = np.bincount(sub, minlength=nsub)
    n_comp = np.bincount(sub_joint, minlength=nl)
    keep = (jid[sub_joint] >= 0) & (n_comp[sub_joint] >= 2) & (sub_cnt >= cfg.min_source_points)
    # components inside joint clusters too large to be one object (an object touching a
    # hedge or a row of parked cars) are candidates of their own, with the nearby targets
    _, _, sub_ext = cluster_stats(src, sub, nsub)
    huge = (ext > cfg.max_cluster_extent) & (cnt_d > 0)
    alone = (huge[sub_joint] & (sub_cnt >= 2 * cfg.min_cluster_points)
             & (sub_ext <= cfg.max_cluster_extent))
    n2, n3 = int(keep.sum()), int(alone.sum())
    cid = np.full(nsub, -1, np.int64)
    cid[keep] = kj + np.arange(n2)
    cid[alone] = kj + n2 + np.arange(n3)
    k = kj + n2 + n3
    parent = np.concatenate([np.arange(kj), jid[sub_joint[keep]], kj + n2 + np.arange(n3)])
    cand_target = target[lv1[parent[:kj + n2]]]          # label of each candidate's target set
    # target points: the dst points of each candidate's target cluster (segments of sorted ld)
    order = np.argsort(ld, kind="stable")
    starts = np.searchsorted(ld[order], np.arange(nl + 2))     # label nl: empty
    lo, hi = starts[cand_target], starts[cand_target + 1]
    length = hi - lo
    dst_owner = [np.repeat(np.arange(kj + n2), length)]
    pos = np.arange(int(length.sum())) - np.repeat(np.cumsum(length) - length, length)
    dst_index = [order[np.repeat(lo, length) + pos]]
    if n3:
        margin = min(cfg.max_speed * dt, cfg.huge_margin)
        s_order = np.argsort(sub, kind="stable")
        s_starts = np.searchsorted(sub[s_order], np.arange(nsub + 1))
        for j, c in enumerate(np.nonzero(alone)[0]):
            sp = src[s_order[s_starts[c]:s_starts[c + 1]], :2]
            seg = order[starts[sub_joint[c]]:starts[sub_joint[c] + 1]]
            q = dst[seg, :2]
            inside = ((q >= sp.min(0) - margin) & (q <= sp.max(0) + margin)).all(1)
            dst_index.append(seg[inside])
            dst_owner.append(np.full(int(inside.sum()), kj + n2 + j))
    if cfg.spatial_targets != "none" and kj + n2:
        # plus every frame-t+1 point near the candidate's frame-t points: parts of an object
        # that broke away from its two-frame cluster (sparse beams) still count as targets
        margin = np.full((kj + n2, 1), min(cfg.max_speed * dt, cfg.huge_margin))
        margin[:kj][lone[lv1]] = cfg.max_speed * dt                # moved beyond itself
        own = np.concatenate([jid[ls], cid[sub]])
        pts = np.concatenate([src[:, :2], src[:, :2]])
        use = (own >= 0) & (own < kj + n2)
        if cfg.spatial_targets == "lone":
            use &= np.concatenate([lone[ls], np.zeros(len(sub), bool)])
        lo_b, hi_b = _group_bounds(pts[use], own[use], kj + n2)
        lo_b -= margin
        hi_b += margin
        todo = np.nonzero(np.isfinite(lo_b[:, 0]))[0]                 # candidates to extend
        tree = cKDTree(dst[:, :2])
        near = tree.query_ball_point(0.5 * (lo_b[todo] + hi_b[todo]),
                                     0.5 * np.linalg.norm(hi_b[todo] - lo_b[todo], axis=1))
        for c, idx in zip(todo, near):
            idx = np.asarray(idx, dtype=np.int64)
            q = dst[idx, :2]
            idx = idx[((q >= lo_b[c]) & (q <= hi_b[c])).all(1)]
            dst_index.append(idx)
            dst_owner.append(np.full(len(idx), c))
    dst_index, dst_owner = np.concatenate(dst_index), np.concatenate(dst_owner)
    key = np.unique(dst_owner * len(dst) + dst_index)              # union, sorted by owner
    dst_owner, dst_index = np.divmod(key, len(dst))
    # drop candidates without targets (renumber the rest; parents always have targets)
    joint, comp = jid[ls], cid[sub]
    if k == 0:
        return joint, comp, parent, dst_index, dst_owner, 0
    has = np.bincount(dst_owner, minlength=k) > 0
    new_id = np.where(has, np.cumsum(has) - 1, -1)
    joint = np.where(joint >= 0, new_id[np.maximum(joint, 0)], -1)
    comp = np.where(comp >= 0, new_id[np.maximum(comp, 0)], -1)
    keep_t = has[dst_owner]
    return (joint, comp, new_id[parent[has]], dst_index[keep_t], new_id[dst_owner[keep_t]],
            int(has.sum()))
