"""Preparation of two sweeps for scene-flow estimation (Sec. 4.1).

As in the paper: both frames are brought into the common world frame with the ego poses, ground
points are removed by RANSAC plane fitting (here with a piecewise, per-tile variant for uneven
ground), and the larger cloud can be randomly subsampled to the size of the smaller one for
estimators that need equal sizes.

RANSAC is batched: the hypotheses of every tile are scored at once with numpy, so the local
variant costs about as much as one global fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..records import Frame
from .config import GroundConfig


def world_points(frame: Frame) -> np.ndarray:
    """``float64 (N, 3)`` points of ``frame`` in the world frame (``pose @ p_sensor``)."""
    xyz = frame.xyz.astype(np.float64)
    r = frame.pose[:3, :3]
    return (xyz[:, 0:1] * r[:, 0] + xyz[:, 1:2] * r[:, 1] + xyz[:, 2:3] * r[:, 2]
            + frame.pose[:3, 3])


def _ransac_batched(samples: np.ndarray, cfg: GroundConfig, iterations: int,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fit one plane per group of sample points.

    Args:
        samples: ``(T, S, 3)`` sample points of ``T`` groups (tiles).
    Returns:
        normals ``(T, 3)`` (unit, ``n_z > 0``), offsets ``(T,)`` (plane ``n . p + d = 0``) and
        ``ok (T,)``: a plane within the slope limit was found.
    """
    t, s, _ = samples.shape
    cos_max = np.cos(np.radians(cfg.max_slope_deg))
    pick = rng.integers(0, s, size=(t, iterations, 3))                      # T x H x 3
    tri = np.take_along_axis(samples[:, None, :, :], pick[..., None], axis=2)  # T x H x 3 x 3
    n = np.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])   # T x H x 3
    norm = np.linalg.norm(n, axis=-1)
    good = norm > 1e-9
    n = n / np.where(good, norm, 1.0)[..., None]
    n *= np.where(n[..., 2:3] < 0, -1.0, 1.0)
    good &= n[..., 2] >= cos_max
    d = -np.einsum("thk,thk->th", n, tri[:, :, 0])                           # T x H
    dist = np.abs(samples @ np.swapaxes(n, 1, 2) + d[:, None, :])            # T x S x H
    score = np.where(good, (dist < cfg.fit_distance).sum(1), -1)            # T x H
    best = score.argmax(1)
    ok = score[np.arange(t), best] >= 3
    inl = dist[np.arange(t), :, best] < cfg.fit_distance                     # T x S
    # least-squares refinement on the inliers of the best hypothesis (weighted PCA)
    w = inl.astype(np.float64)
    cnt = np.maximum(w.sum(1), 1.0)
    c = (w[:, None, :] @ samples)[:, 0] / cnt[:, None]                        # T x 3
    q = samples - c[:, None]
    cov = np.swapaxes(q * w[..., None], 1, 2) @ q                            # T x 3 x 3
    _, vec = np.linalg.eigh(cov)
    nr = vec[:, :, 0]
    nr *= np.where(nr[:, 2:3] < 0, -1.0, 1.0)
    refined_ok = (nr[:, 2] >= cos_max) & (w.sum(1) >= 3)
    nb = n[np.arange(t), best]
    normal = np.where(refined_ok[:, None], nr, nb)
    offset = np.where(refined_ok, -np.einsum("tk,tk->t", nr, c), d[np.arange(t), best])
    return normal, offset, ok


def _group_samples(points: np.ndarray, inv: np.ndarray | None, n_groups: int,
                   cfg: GroundConfig, per_group: int, rng: np.random.Generator) -> np.ndarray:
    """``(T, S, 3)`` low sample points per group: of ``S / low_fraction`` random members of each
    group (with replacement), the ``S`` lowest (ground lies low)."""
    m = int(np.ceil(per_group / cfg.low_fraction))
    if inv is None:                                     # a single group: all points
        idx = rng.integers(0, len(points), size=(1, m))
    else:
        small = inv.astype(np.int16) if n_groups < 2 ** 15 else inv
        order = np.argsort(small, kind="stable")          # radix sort for 16-bit keys
        counts = np.bincount(inv, minlength=n_groups)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        idx = order[starts[:, None] + (rng.random((n_groups, m)) * counts[:, None]).astype(np.int64)]
    z = points[idx, 2]                                                       # T x m
    low = np.argpartition(z, per_group - 1, axis=1)[:, :per_group] if m > per_group else \
        np.broadcast_to(np.arange(m), z.shape)
    return points[np.take_along_axis(idx, low, 1)]


def ground_mask(points: np.ndarray, cfg: GroundConfig, rng: np.random.Generator,
                raised: bool = False):
    """RANSAC ground segmentation of world-frame points.

    Args:
        points: ``(N, 3)`` world-frame points (z up).
        cfg: ground-removal settings (``method`` global, local or none).
        rng: random generator (hypotheses and samples).
        raised: also return the raised ground levels (see :func:`_second_level`).
    Returns:
        ``bool (N,)``, True for ground points; with ``raised``, ``(ground, raised_ground)``.
    """
    pts = np.asarray(points, dtype=np.float64)
    n = pts.shape[0]
    none = np.zeros(n, bool)
    if cfg.method == "none" or n < 3:
        return (none, none) if raised else none
    gs = _group_samples(pts, None, 1, cfg, cfg.sample_points, rng)
    gn, gd, gok = _ransac_batched(gs, cfg, cfg.iterations, rng)
    if not gok[0]:
        return (none, none) if raised else none
    signed = pts @ gn[0] + gd[0]                                             # N
    if cfg.method == "global":
        return (signed < cfg.distance, none) if raised else signed < cfg.distance
    tile = np.floor(pts[:, :2] / cfg.tile_size).astype(np.int64)
    tile -= tile.min(0)
    dense = tile[:, 0] * (int(tile[:, 1].max()) + 1) + tile[:, 1]          # small dense keys
    occupied = np.bincount(dense)
    remap = np.cumsum(occupied > 0) - 1
    inv = remap[dense]
    counts = occupied[occupied > 0]
    uniq = np.arange(len(counts))
    ts = _group_samples(pts, inv, len(uniq), cfg, cfg.tile_sample_points, rng)
    ln, ld, lok = _ransac_batched(ts, cfg, cfg.iterations, rng)
    lsigned = np.einsum("nk,nk->n", pts, ln[inv]) + ld[inv]                  # N
    below = np.bincount(inv, weights=(lsigned < -2 * cfg.distance).astype(np.float64),
                        minlength=len(uniq)) / counts
    use_local = lok & (counts >= cfg.min_tile_points) & (below <= cfg.max_below_fraction)
    final = np.where(use_local[inv], lsigned, signed)
    ground = final < cfg.distance
    if not raised:
        return ground
    return ground, _second_level(pts, inv, len(uniq), ground, final, cfg, rng)


def _second_level(pts, inv, n_tiles, ground, height, cfg: GroundConfig, rng) -> np.ndarray:
    """A second, raised ground level per tile: sidewalk slabs, terraces, ramps.

    Among a tile's non-ground points, RANSAC finds the best near-horizontal plane; it counts if
    it holds at least ``raised_min_fraction`` of them (and ``min_tile_points``) and, within the
    1 m cells it covers, almost nothing lies below it.  Flat parts of objects can pass (a car
    bonnet), so this level only keeps such surfaces from gluing objects together in the
    clustering; it is not reported as ground.  Returns ``bool (N,)``.
    """
    rest = np.nonzero(~ground)[0]
    extra = np.zeros(len(pts), bool)
    cnt = np.bincount(inv[rest], minlength=n_tiles)
    tiles = np.nonzero(cnt >= cfg.min_tile_points)[0]
    if len(tiles) == 0:
        return extra
    rest = rest[np.isin(inv[rest], tiles)]
    tmap = np.full(n_tiles, -1, np.int64)
    tmap[tiles] = np.arange(len(tiles))
    rt = tmap[inv[rest]]
    samples = _group_samples(pts[rest], rt, len(tiles), cfg, cfg.tile_sample_points, rng)
    n2, d2, ok2 = _ransac_batched(samples, cfg, cfg.iterations, rng)
    s2 = np.einsum("nk,nk->n", pts[rest], n2[rt]) + d2[rt]                   # R
    on = np.abs(s2) < 2 * cfg.fit_distance
    n_on = np.bincount(rt, on.astype(np.float64), len(tiles))
    big = ok2 & (n_on >= np.maximum(cfg.min_tile_points, cfg.raised_min_fraction * cnt[tiles]))
    if cfg.raised_max_height > 0:
        # a slab, not a car roof or a row of heads: its points lie low above the ground plane
        lift = np.bincount(rt, np.where(on, height[rest], 0.0), len(tiles)) / np.maximum(n_on, 1)
        big &= lift <= cfg.raised_max_height
    # footprint test: the 1 m cells holding plane points must have (almost) nothing below it
    c = np.floor(pts[rest, :2]).astype(np.int64)
    key = ((c[:, 0] + (1 << 20)) << 21) + (c[:, 1] + (1 << 20))
    inside = np.isin(key, np.unique(key[on]))
    below = inside & (s2 < -2 * cfg.distance)
    frac = np.bincount(rt, below.astype(np.float64), len(tiles)) / np.maximum(
        np.bincount(rt, inside.astype(np.float64), len(tiles)), 1)
    good = big & (frac <= cfg.max_below_fraction)
    extra[rest[good[rt] & (np.abs(s2) < cfg.distance)]] = True
    return extra


def subsample_to_match(a: np.ndarray, b: np.ndarray, rng: np.random.Generator
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Randomly subsample the larger of two clouds to the size of the smaller (Sec. 4.1).

    Returns:
        ``(index_a, index_b)``: sorted row indices into ``a`` and ``b`` of equal length.
    """
    na, nb = len(a), len(b)
    m = min(na, nb)
    ia = np.sort(rng.choice(na, m, replace=False)) if na > m else np.arange(na)
    ib = np.sort(rng.choice(nb, m, replace=False)) if nb > m else np.arange(nb)
    return ia, ib


@dataclass(frozen=True, eq=False)
class PreparedFrame:
    """A frame ready for flow estimation.

    Attributes:
        world: ``float64 (N, 3)`` all points in the world frame.
        is_ground: ``bool (N,)`` ground points (RANSAC).
        origin: ``float64 (3,)`` sensor position in the world frame.
        raised: ``bool (N,)`` raised ground levels (sidewalk slabs; not in ``is_ground``),
            kept out of the clustering with the ground.
    """

    world: np.ndarray
    is_ground: np.ndarray
    origin: np.ndarray
    raised: np.ndarray | None = None

    @property
    def excluded(self) -> np.ndarray:
        """Points kept out of clustering: ground and raised ground."""
        return self.is_ground if self.raised is None else self.is_ground | self.raised


def prepare_frame(frame: Frame, cfg: GroundConfig, rng: np.random.Generator) -> PreparedFrame:
    """World-frame points, ground mask and raised-ground mask of one frame."""
    w = world_points(frame)
    if cfg.raised_level and cfg.method == "local":
        g, r = ground_mask(w, cfg, rng, raised=True)
        return PreparedFrame(w, g, frame.pose[:3, 3].copy(), r)
    return PreparedFrame(w, ground_mask(w, cfg, rng), frame.pose[:3, 3].copy())
