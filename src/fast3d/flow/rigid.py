"""Batched rigid registration of many object candidates at once (ICP-Flow, CVPR 2024).

Each candidate ``k`` has source points (frame t) and target points (frame t + 1), both in the
world frame and centred on the source centroid ``c_k``. Its motion is ``x -> R_k x + t_k`` in
those local coordinates, i.e. ``q = R_k (p - c_k) + c_k + t_k`` in the world.

- :func:`histogram_translation`: the mode of the x-y histogram of all source->target point
  displacements (ICP-Flow's initialisation), one bincount for all candidates.
- :func:`batched_icp`: point-to-point ICP (Besl & McKay) with SVD (Kabsch) updates for all
  candidates together: the targets of every candidate sit in one ``scipy.spatial.cKDTree``, each
  candidate shifted far along x so that correspondences never cross candidates.
- :func:`thin_candidates`: flat vertical candidates (walls), on which ICP slides.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

_SPACING = 1000.0  # m, x shift between candidates inside the shared KD-tree (>> object size)


def _segments(owner: np.ndarray, k: int) -> np.ndarray:
    """Start offsets of the contiguous runs of ``owner`` (sorted ``0..k-1``, all present)."""
    return np.searchsorted(owner, np.arange(k))


def histogram_translation(src: np.ndarray, src_owner: np.ndarray, dst: np.ndarray,
                          dst_owner: np.ndarray, k: int, radius: float, bin_size: float,
                          per_object: int, rng: np.random.Generator, peaks: int = 2) -> np.ndarray:
    """Initial translations of each candidate: the peaks of its displacement histogram.

    Args:
        src, dst: ``(Ms, 3)``, ``(Md, 3)`` points sorted by owner ``0..k-1`` (every owner present
            in both).
        radius: largest displacement considered (m), per axis.
        bin_size: histogram bin (m) in x and y (smoothed by a 3 x 3 box filter).
        per_object: points drawn per frame and candidate (``per_object**2`` displacements).
        peaks: number of peaks returned; each later peak is the best bin at least two bins
            from the earlier ones.
    Returns:
        ``(peaks, k, 3)`` translations (z = 0; ICP recovers the small vertical motion).
    """
    def draw(owner, n_pts):
        start = _segments(owner, k)
        count = np.diff(np.append(start, n_pts))
        u = rng.random((k, per_object))
        return start[:, None] + (u * count[:, None]).astype(np.int64)         # k x P

    s = src[draw(src_owner, len(src)), :2].astype(np.float32)                 # k x P x 2
    d = dst[draw(dst_owner, len(dst)), :2].astype(np.float32)
    nb = int(np.ceil(2 * radius / bin_size))
    bx = np.floor((d[:, None, :, 0] - s[:, :, None, 0] + radius) / bin_size).astype(np.int32)
    by = np.floor((d[:, None, :, 1] - s[:, :, None, 1] + radius) / bin_size).astype(np.int32)
    inside = (bx >= 0) & (bx < nb) & (by >= 0) & (by < nb)                      # k x P x P
    flat = (np.arange(k, dtype=np.int64)[:, None, None] * nb + bx) * nb + by
    counts = np.bincount(flat[inside], minlength=k * nb * nb).reshape(k, nb, nb)
    sm = counts.copy()                                                          # 3 x 3 box filter
    sm[:, 1:] += counts[:, :-1]
    sm[:, :-1] += counts[:, 1:]
    sm2 = sm.copy()
    sm2[:, :, 1:] += sm[:, :, :-1]
    sm2[:, :, :-1] += sm[:, :, 1:]
    score = (sm2 + 1e-3 * counts).reshape(k, nb * nb).astype(np.float64)
    cx, cy = np.divmod(np.arange(nb * nb), nb)
    out = np.zeros((peaks, k, 3))
    for i in range(peaks):
        pk = score.argmax(1)
        out[i, :, 0] = (pk // nb + 0.5) * bin_size - radius
        out[i, :, 1] = (pk % nb + 0.5) * bin_size - radius
        near = ((np.abs(cx[None] - (pk // nb)[:, None]) <= 2)
                & (np.abs(cy[None] - (pk % nb)[:, None]) <= 2))
        score[near] = -1.0
    return out


def _kabsch(x: np.ndarray, y: np.ndarray, w: np.ndarray, owner: np.ndarray, k: int):
    """Weighted least-squares rigid fits ``y ~ R x + t`` per owner; returns R, t, weight sums."""
    start = _segments(owner, k)
    sw = np.add.reduceat(w, start)                                              # k
    safe = np.maximum(sw, 1e-12)[:, None]
    mx = np.add.reduceat(x * w[:, None], start) / safe                          # k x 3
    my = np.add.reduceat(y * w[:, None], start) / safe
    xc = x - mx[owner]
    yc = y - my[owner]
    outer = (xc[:, :, None] * yc[:, None, :] * w[:, None, None]).reshape(-1, 9)
    h = np.add.reduceat(outer, start).reshape(k, 3, 3)                          # k x 3 x 3
    u, _, vt = np.linalg.svd(h)
    det = np.linalg.det(np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2))
    dfix = np.ones((k, 3))
    dfix[:, 2] = np.sign(det) + (det == 0)
    r = np.swapaxes(vt, 1, 2) @ (dfix[:, :, None] * np.swapaxes(u, 1, 2))
    t = my - np.einsum("kij,kj->ki", r, mx)
    return r, t, sw


DOF_RIGID, DOF_PLANAR, DOF_XY = 0, 1, 2   # motion models of batched_icp


def _planar_fit(x: np.ndarray, y: np.ndarray, w: np.ndarray, owner: np.ndarray, k: int,
                no_yaw: np.ndarray):
    """Weighted least-squares ``y ~ R_z(theta) x + (tx, ty, 0)`` per owner (2-D Kabsch);
    ``theta = 0`` where ``no_yaw``. Returns ``R (k, 3, 3)``, ``t (k, 3)``."""
    sw = np.maximum(np.bincount(owner, w, k), 1e-12)
    mx = np.stack([np.bincount(owner, w * x[:, c], k) for c in range(2)], 1) / sw[:, None]
    my = np.stack([np.bincount(owner, w * y[:, c], k) for c in range(2)], 1) / sw[:, None]
    xc, yc = x[:, :2] - mx[owner], y[:, :2] - my[owner]
    cross = np.bincount(owner, w * (xc[:, 0] * yc[:, 1] - xc[:, 1] * yc[:, 0]), k)
    dot = np.bincount(owner, w * (xc[:, 0] * yc[:, 0] + xc[:, 1] * yc[:, 1]), k)
    theta = np.where(no_yaw, 0.0, np.arctan2(cross, dot))
    c, s = np.cos(theta), np.sin(theta)
    r = np.zeros((k, 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    t = np.zeros((k, 3))
    t[:, 0] = my[:, 0] - (c * mx[:, 0] - s * mx[:, 1])
    t[:, 1] = my[:, 1] - (s * mx[:, 0] + c * mx[:, 1])
    return r, t


class SharedTree:
    """One KD-tree holding the targets of all candidates, each shifted by ``k * 1000`` m in x."""

    def __init__(self, dst: np.ndarray, dst_owner: np.ndarray):
        self.dst = dst
        self.shift = np.zeros((int(dst_owner.max()) + 1 if len(dst_owner) else 0, 3))
        self.shift[:, 0] = np.arange(len(self.shift)) * _SPACING
        self.tree = cKDTree(dst + self.shift[dst_owner], balanced_tree=False, compact_nodes=True, leafsize=8)

    def query(self, y: np.ndarray, owner: np.ndarray, gate: float, workers: int = 1):
        """Nearest target of each query point of its own candidate; ``(dist, index)``."""
        dist, idx = self.tree.query(y + self.shift[owner], k=1, distance_upper_bound=gate,
                                    workers=workers)
        return dist, idx


def _trim_mask(dist: np.ndarray, owner: np.ndarray, k: int, keep: float) -> np.ndarray:
    """``(M,)`` 1 for the ``keep`` fraction of each owner's smallest distances, else 0."""
    order = np.lexsort((dist, owner))
    start = _segments(owner[order], k)
    count = np.bincount(owner, minlength=k)
    rank = np.empty(len(dist), np.int64)
    rank[order] = np.arange(len(dist)) - start[owner[order]]
    return (rank < np.ceil(keep * count[owner])).astype(np.float64)


def batched_icp(src: np.ndarray, owner: np.ndarray, tree: SharedTree, t0: np.ndarray,
                iterations: int, max_dist: float, min_dist: float, prune_after: int = 4,
                workers: int = 1, trim: float = 1.0, dof: np.ndarray | None = None):
    """Point-to-point ICP of all candidates and all their initial hypotheses together.

    Args:
        src: ``(M, 3)`` source points in local coordinates, sorted by ``owner`` (``0..k-1``).
        tree: targets of the same candidates, same local coordinates.
        t0: ``(H, k, 3)`` initial translations of ``H`` hypotheses per candidate (rotation
            starts at identity).
        iterations: ICP iterations; the correspondence gate shrinks linearly from ``max_dist``
            to ``min_dist``.
        prune_after: after this many iterations only the best hypothesis of each candidate
            (lowest gated residual) is refined further.
        trim: after pruning, only this fraction of each candidate's closest correspondences
            is used (trimmed ICP: robust to a few foreign points in a candidate).
        dof: ``int (k,)`` motion model of each candidate: :data:`DOF_RIGID` (full 3-D),
            :data:`DOF_PLANAR` (yaw and x-y translation) or :data:`DOF_XY` (x-y translation);
            ``None``: all rigid.
    Returns:
        ``R (k, 3, 3)``, ``t (k, 3)``.
    """
    h, k = t0.shape[:2]
    xs = np.tile(src, (h, 1))                                   # (H M, 3), grouped by h then owner
    q_owner = np.tile(owner, h)                                  # candidate of each row (tree)
    g_owner = (np.arange(h)[:, None] * k + owner[None]).ravel()  # hypothesis-candidate group
    r = np.repeat(np.eye(3)[None], h * k, 0)
    t = np.array(t0, dtype=np.float64).reshape(h * k, 3)
    for it, gate in enumerate(np.linspace(max_dist, min_dist, iterations)):
        if it == prune_after and h > 1:
            y = np.einsum("mij,mj->mi", r[g_owner], xs) + t[g_owner]
            dist, _ = tree.query(y, q_owner, gate, workers)
            cost = np.bincount(g_owner, np.minimum(dist, gate) ** 2, h * k).reshape(h, k)
            best = cost.argmin(0)
            r = r.reshape(h, k, 3, 3)[best, np.arange(k)]
            t = t.reshape(h, k, 3)[best, np.arange(k)]
            xs, q_owner, g_owner, h = src, owner, owner, 1
        y = np.einsum("mij,mj->mi", r[g_owner], xs) + t[g_owner]
        dist, idx = tree.query(y, q_owner, gate, workers)
        w = np.isfinite(dist).astype(np.float64)
        if trim < 1.0 and h == 1:
            w *= _trim_mask(dist, g_owner, k, trim)
        tgt = tree.dst[np.minimum(idx, len(tree.dst) - 1)]
        mode = np.tile(dof, h) if dof is not None else np.zeros(h * k, np.int64)  # (H k,)
        pl = mode != DOF_RIGID
        if pl.all():                                             # no SVD needed
            r_new, t_new = _planar_fit(xs, tgt, w, g_owner, h * k, mode == DOF_XY)
            sw = np.bincount(g_owner, w, h * k)
        else:
            r_new, t_new, sw = _kabsch(xs, tgt, w, g_owner, h * k)
            if pl.any():
                r_p, t_p = _planar_fit(xs, tgt, w, g_owner, h * k, mode == DOF_XY)
                r_new[pl], t_new[pl] = r_p[pl], t_p[pl]
        upd = sw >= 3
        r[upd] = r_new[upd]
        t[upd] = t_new[upd]
    if h > 1:                                                    # never pruned: pick the best
        y = np.einsum("mij,mj->mi", r[g_owner], xs) + t[g_owner]
        dist, _ = tree.query(y, q_owner, min_dist, workers)
        cost = np.bincount(g_owner, np.minimum(dist, min_dist) ** 2, h * k).reshape(h, k)
        best = cost.argmin(0)
        r = r.reshape(h, k, 3, 3)[best, np.arange(k)]
        t = t.reshape(h, k, 3)[best, np.arange(k)]
    return r, t


def residuals(src: np.ndarray, owner: np.ndarray, tree: SharedTree, r: np.ndarray,
              t: np.ndarray, cap: float, workers: int = 1) -> np.ndarray:
    """Distance of each transformed source point to its candidate's targets, capped at ``cap``."""
    y = np.einsum("mij,mj->mi", r[owner], src) + t[owner]
    dist, _ = tree.query(y, owner, cap, workers)
    return np.minimum(dist, cap)


def thin_candidates(x: np.ndarray, owner: np.ndarray, npts: np.ndarray, k: int,
                     thin: float) -> tuple[np.ndarray, np.ndarray]:
    """Flat, vertical candidates (walls, fences, the side of a tall vehicle), x-y normals.

    Their motion along themselves is ill-posed for ICP (it slides along a plane).  Thickness
    and length are ``sqrt(12 var)`` along the principal x-y axes (the side of a uniform
    distribution).
    Returns ``thin (k,)`` and ``normal (k, 2)``.
    """
    mu = np.stack([np.bincount(owner, x[:, c], k) for c in range(2)], 1) / npts[:, None]
    d = x[:, :2] - mu[owner]
    cov = np.zeros((k, 2, 2))
    cov[:, 0, 0] = np.bincount(owner, d[:, 0] ** 2, k)
    cov[:, 1, 1] = np.bincount(owner, d[:, 1] ** 2, k)
    cov[:, 0, 1] = cov[:, 1, 0] = np.bincount(owner, d[:, 0] * d[:, 1], k)
    w, v = np.linalg.eigh(cov / npts[:, None, None])                      # ascending
    side = np.sqrt(12.0 * np.maximum(w, 0.0))                              # k x 2
    return (side[:, 0] < thin) & (side[:, 1] > 3.0 * thin), v[:, :, 0]
