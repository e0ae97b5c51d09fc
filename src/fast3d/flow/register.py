"""Registration of object candidates and its second passes (ICP-Flow, CVPR 2024).

- :func:`register`: histogram initialisation, batched ICP and the plausibility tests of a set
  of candidates (the core of :func:`fast3d.flow.icp_flow.rigid_flow`).
- :func:`retry`: candidates whose targets explain few of their points are registered again
  against every nearby frame-t+1 point.
- :func:`borrow_neighbour_motion`: fragments of one object take the motion of a larger moving
  neighbour where it explains them as well as their own fit (single scan lines: always).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .clusters import _group_bounds
from .config import ICPFlowConfig
from .rigid import (DOF_PLANAR, DOF_RIGID, DOF_XY, SharedTree, batched_icp, histogram_translation,
                    residuals, thin_candidates)


def _tilt_and_yaw(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Out-of-plane angle (between R e_z and e_z) and yaw of rotations ``(k, 3, 3)``, radians."""
    tilt = np.arccos(np.clip(r[:, 2, 2], -1.0, 1.0))
    yaw = np.abs(np.arctan2(r[:, 1, 0], r[:, 0, 0]))
    return tilt, yaw


def _motion_models(small: np.ndarray, cfg: ICPFlowConfig) -> np.ndarray:
    """``int (k,)`` ICP motion model of each candidate (see ``ICPFlowConfig.motion_model``)."""
    dof = np.full(len(small), DOF_PLANAR if cfg.motion_model == "planar" else DOF_RIGID)
    if cfg.small_planar:
        dof[small] = DOF_XY
    return dof


def register(x, o_s, y, o_d, k, dt, cfg: ICPFlowConfig, rng, workers):
    """Histogram initialisation, batched ICP and the plausibility tests of ``k`` candidates.

    ``x`` (sorted by ``o_s``) and ``y`` (sorted by ``o_d``) are the source and target points
    in each candidate's local coordinates. Returns ``R, t, accepted, inlier ratio, rms,
    rms of no motion, the shared tree, source points per candidate``.
    """
    radius = cfg.max_speed * dt
    t_hist = histogram_translation(x, o_s, y, o_d, k, radius, cfg.hist_bin, cfg.hist_points,
                                   rng, cfg.hist_peaks)
    tree = SharedTree(y, o_d)
    # hypotheses per candidate: the histogram peaks, the centroid shift and no motion; the
    # best survives pruning
    t_cen = np.stack([np.bincount(o_d, y[:, c], k) for c in range(3)], 1)
    t_cen /= np.maximum(np.bincount(o_d, minlength=k), 1)[:, None]      # target centroid shift
    t_cen[:, 2] = 0.0
    t0 = np.concatenate([t_hist, t_cen[None], np.zeros((1, k, 3))])
    lo, hi = _group_bounds(np.ascontiguousarray(x[:, :2]), o_s, k)
    small = (hi - lo).max(1) <= cfg.small_extent             # pedestrian-sized
    r, t = batched_icp(x, o_s, tree, t0, cfg.icp_iterations, cfg.icp_max_dist,
                       cfg.icp_min_dist, cfg.prune_after, workers, cfg.icp_trim,
                       _motion_models(small, cfg))
    npts = np.bincount(o_s, minlength=k)
    cap = cfg.icp_max_dist

    def rms_res(rr, tt):
        return residuals(x, o_s, tree, rr, tt, cap, workers)

    # plausibility: inliers, gain over the identity, speed, tilt, yaw rate
    eye, zero = np.repeat(np.eye(3)[None], k, 0), np.zeros((k, 3))
    rms0 = np.sqrt(np.bincount(o_s, rms_res(eye, zero) ** 2, k) / npts)
    tilt, yaw = _tilt_and_yaw(r)
    bad_rot = (tilt > np.radians(cfg.max_tilt_deg)) | (yaw > np.radians(cfg.max_yaw_rate_deg) * dt)
    r[bad_rot] = np.eye(3)              # implausible rotation (e.g. articulated pedestrians):
    thin, normal = thin_candidates(x, o_s, npts, k, cfg.thin_extent)     # keep translation
    res = rms_res(r, t)
    if thin.any():
        # flat walls slide along themselves under ICP (their visible part changes with the
        # ego's view): keep the motion along the plane only if it makes clearly more points
        # coincide than the motion along the normal alone does
        t_n = t.copy()                                   # the motion along the normal only
        t_n[:, :2] = normal * np.einsum("ki,ki->k", t[:, :2], normal)[:, None]
        inl_n = np.bincount(o_s, rms_res(eye, t_n) < cfg.inlier_dist, k) / npts
        inl1 = np.bincount(o_s, res < cfg.inlier_dist, k) / npts
        slide = thin & (inl1 - inl_n < cfg.thin_inlier_gain)
        r[slide] = np.eye(3)
        t[slide] = t_n[slide]
        if slide.any():
            res = rms_res(r, t)
    speed = np.linalg.norm(t[:, :2], axis=1) / dt
    z_max = cfg.max_grade * speed * dt + cfg.z_tolerance
    inl = np.bincount(o_s, res < cfg.inlier_dist, k) / npts
    rms = np.sqrt(np.bincount(o_s, res ** 2, k) / npts)
    gain = np.full(k, 1.0 - cfg.min_improvement)
    gain[small] = 1.0 - cfg.small_min_improvement
    accepted = ((inl >= cfg.min_inlier_ratio)
                & (rms <= gain * rms0)
                & (speed <= cfg.max_speed) & (speed >= cfg.static_speed)
                & (np.abs(t[:, 2]) <= z_max + 1e-9))
    return r, t, accepted, inl, rms, rms0, tree, npts


def retry(ids, x, o_s, centre, dst, dt, cfg: ICPFlowConfig, rng, workers, out) -> None:
    """Register candidates ``ids`` again with every t + 1 point within their x-y bounds grown
    by ``retry_margin``; accepted retries overwrite ``out = (R, t, accepted, inl, rms, rms0)``."""
    remap = np.full(len(centre), -1, np.int64)
    remap[ids] = np.arange(len(ids))
    sel = remap[o_s] >= 0
    xr, orr = x[sel], remap[o_s[sel]]
    wxy = xr[:, :2] + centre[ids[orr], :2]
    lo = np.full((len(ids), 2), np.inf)
    hi = np.full((len(ids), 2), -np.inf)
    np.minimum.at(lo, orr, wxy)
    np.maximum.at(hi, orr, wxy)
    margin = min(cfg.retry_margin, cfg.max_speed * dt)
    lo, hi = lo - margin, hi + margin
    near = cKDTree(dst[:, :2]).query_ball_point(0.5 * (lo + hi),
                                                0.5 * np.linalg.norm(hi - lo, axis=1))
    idx, own = [], []
    for j, cand in enumerate(near):
        cand = np.asarray(cand, dtype=np.int64)
        cand = cand[((dst[cand, :2] >= lo[j]) & (dst[cand, :2] <= hi[j])).all(1)]
        idx.append(cand)
        own.append(np.full(len(cand), j))
    idx, own = np.concatenate(idx), np.concatenate(own)
    ok = np.bincount(own, minlength=len(ids)) > 0
    if not ok.all():                                     # keep candidates that have targets
        ids, keep_rows = ids[ok], ok[orr]
        new = np.cumsum(ok) - 1
        xr, orr = xr[keep_rows], new[orr[keep_rows]]
        keep_t = ok[own]
        idx, own = idx[keep_t], new[own[keep_t]]
    if len(ids) == 0:
        return
    yr = dst[idx] - centre[ids[own]]
    r2, t2, acc2, inl2, rms2, rms02, _, _ = register(xr, orr, yr, own, len(ids), dt, cfg, rng,
                                                     workers)
    good = ids[acc2]
    for arr, new_vals in zip(out, (r2, t2, acc2, inl2, rms2, rms02)):
        arr[good] = new_vals[acc2]


def _line_like(x: np.ndarray, owner: np.ndarray, npts: np.ndarray, extent: float) -> np.ndarray:
    """``bool (k,)`` candidates whose points lie along a line (the middle of the three
    principal sides, ``sqrt(12 var)``, below ``extent``): one scan line across an object, whose
    hit positions are set by the beam rather than by the object, so its own fit is meaningless.
    """
    k = len(npts)
    mu = np.stack([np.bincount(owner, x[:, c], k) for c in range(3)], 1) / np.maximum(npts, 1)[:, None]
    d = x - mu[owner]
    cov = np.zeros((k, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[:, i, j] = cov[:, j, i] = np.bincount(owner, d[:, i] * d[:, j], k)
    lam = np.linalg.eigvalsh(cov / np.maximum(npts, 1)[:, None, None])          # ascending
    return np.sqrt(12.0 * np.maximum(lam[:, 1], 0.0)) < extent


def borrow_neighbour_motion(x, o_s, centre, npts, dst, r, t, accepted, cfg: ICPFlowConfig):
    """Fragments of one object (sparse beams break far vehicles apart) take the motion of a
    larger moving candidate next to them where that motion explains their points at least as
    well as their own fit does (and clearly better than no motion). Updates ``r, t, accepted``.
    """
    k = len(centre)
    anchor = accepted & (npts >= cfg.retry_min_points)
    if not anchor.any():
        return
    world = x + centre[o_s]
    am = anchor[o_s]
    line = _line_like(x, o_s, npts, cfg.line_extent) if cfg.line_distance > 0 else np.zeros(k, bool)
    reach = max(cfg.neighbour_distance, cfg.line_distance)
    dist, idx = cKDTree(world[am]).query(world[~am], distance_upper_bound=reach)
    hit = (dist <= cfg.neighbour_distance) | (np.isfinite(dist) & line[o_s[~am]])
    if not hit.any():
        return
    rows = np.nonzero(~am)[0][hit]
    nb_of_row = o_s[np.nonzero(am)[0][idx[hit]]]
    # the nearest anchor of each candidate: the one its points touch most often
    pair = np.unique(o_s[rows] * k + nb_of_row, return_counts=True)
    cand, nb = np.divmod(pair[0], k)
    order = np.lexsort((-pair[1], cand))
    first = np.r_[True, cand[order][1:] != cand[order][:-1]]
    cand, nb = cand[order][first], nb[order][first]
    cand_ok = npts[cand] < npts[nb]
    cand, nb = cand[cand_ok], nb[cand_ok]
    if len(cand) == 0:
        return
    # inlier ratios of each such candidate's points under its own, the anchor's, no motion
    tree = cKDTree(dst)
    sel = np.isin(o_s, cand)
    xs, os_ = x[sel], o_s[sel]
    amap = np.full(k, -1, np.int64)
    amap[cand] = nb
    a = amap[os_]
    ta = np.einsum("mij,mj->mi", r[a], centre[os_] - centre[a]) + centre[a] + t[a]   # anchor

    def inliers(pts):
        d, _ = tree.query(pts, distance_upper_bound=cfg.inlier_dist)
        return np.bincount(os_, np.isfinite(d), k)[cand] / npts[cand]

    own_pts = np.einsum("mij,mj->mi", r[os_], xs) + t[os_] + centre[os_]
    inl_own = np.where(accepted[cand], inliers(own_pts), 0.0)
    inl_nb = inliers(np.einsum("mij,mj->mi", r[a], xs) + ta)
    inl_0 = inliers(xs + centre[os_])
    take = ((inl_nb >= cfg.min_inlier_ratio) & (inl_nb >= inl_own - 0.05)
            & (inl_nb >= inl_0 + cfg.thin_inlier_gain)) | line[cand]
    c, n_ = cand[take], nb[take]
    r[c] = r[n_]
    t[c] = np.einsum("kij,kj->ki", r[n_], centre[c] - centre[n_]) + centre[n_] - centre[c] + t[n_]
    accepted[c] = True
