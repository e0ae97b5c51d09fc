"""Point preparation and pillarisation (PointPillars' input stage, Sec. 3.1's vanilla detector).

``select_input`` picks the columns a model reads and crops to the grid and field of view (numpy);
``pillarize`` groups a batch of clouds into pillars in pure PyTorch (no compiled extensions): a
dense occupancy table over flat pillar ids gives each point its pillar, ``index_add_`` gives pillar means, and
each point gets PointPillars' decorated features
``[x, y, z, (i), x - x_mean, y - y_mean, z - z_mean, x - x_pillar, y - y_pillar]`` and, with
``GridConfig.height_feature``, its height above the local ground ``z - z_ground`` (the lowest
point within ``height_window`` m, a separable min-pool of the pillar minima).
"""

from __future__ import annotations

from dataclasses import dataclass

import warnings

import numpy as np
import torch
import torch.nn.functional as F

from ..records import Boxes, Frame
from .config import GridConfig


def input_columns(grid: GridConfig) -> int:
    """Columns of the prepared cloud: ``x, y, z`` (+ intensity)."""
    return 4 if grid.use_intensity else 3


def point_features_dim(grid: GridConfig) -> int:
    """Width of the decorated per-point feature."""
    return input_columns(grid) + 5 + int(grid.height_feature) - int(not grid.absolute_z)


def frame_points(frame: Frame, grid: GridConfig) -> np.ndarray:
    """``float32 (N, 3|4)`` the columns the model reads (intensity zero where absent)."""
    if not grid.use_intensity:
        return np.ascontiguousarray(frame.points[:, :3])
    out = np.zeros((len(frame), 4), np.float32)
    out[:, :3] = frame.points[:, :3]
    if "intensity" in frame.point_features:
        out[:, 3] = frame.points[:, 3 + frame.point_features.index("intensity")]
    return out


def in_fov(xy: np.ndarray, half_angle_deg: float) -> np.ndarray:
    """``bool (N,)`` points/centres within ``+-half_angle_deg`` of the +x axis."""
    if half_angle_deg >= 180.0:
        return np.ones(xy.shape[0], bool)
    ang = np.abs(np.arctan2(xy[:, 1], xy[:, 0]))
    return ang <= np.deg2rad(half_angle_deg)


def crop_points(points: np.ndarray, grid: GridConfig, fov_deg: float | None) -> np.ndarray:
    """Keep points inside the grid (x, y, z ranges) and, in front view, the field of view."""
    p = points
    keep = ((p[:, 0] >= grid.x_range[0]) & (p[:, 0] < grid.x_range[1])
            & (p[:, 1] >= grid.y_range[0]) & (p[:, 1] < grid.y_range[1])
            & (p[:, 2] >= grid.z_range[0]) & (p[:, 2] < grid.z_range[1]))
    if grid.view == "front" and fov_deg is not None:
        keep &= in_fov(p[:, :2], fov_deg)
    return p[keep]


def crop_boxes(boxes: Boxes, grid: GridConfig, fov_deg: float | None) -> Boxes:
    """Keep boxes whose centre lies in the grid's x-y range and, in front view, the FOV."""
    c = boxes.boxes
    keep = ((c[:, 0] >= grid.x_range[0]) & (c[:, 0] < grid.x_range[1])
            & (c[:, 1] >= grid.y_range[0]) & (c[:, 1] < grid.y_range[1]))
    if grid.view == "front" and fov_deg is not None:
        keep &= in_fov(c[:, :2], fov_deg)
    return boxes.select(keep)


@dataclass(frozen=True)
class Pillars:
    """A batch of clouds grouped into pillars.

    Attributes:
        features: ``float32 (M, F)`` decorated features of the ``M`` points of the batch.
        point_pillar: ``int64 (M,)`` pillar of each point, ``0..P-1``.
        pillar_flat: ``int64 (P,)`` flat canvas index ``b * ny * nx + iy * nx + ix``.
        batch_size: ``B`` clouds.
        z: ``float32 (M,)`` sensor-frame height of each point (a feature column only with
            ``GridConfig.absolute_z``).
    """

    features: torch.Tensor
    point_pillar: torch.Tensor
    pillar_flat: torch.Tensor
    batch_size: int
    z: torch.Tensor


def pillarize(clouds: list[np.ndarray], grid: GridConfig, device: torch.device | str = "cpu") -> Pillars:
    """Group cropped clouds (``float32 (N_b, 3|4)`` each, inside the grid) into pillars."""
    ny, nx = grid.shape
    size = grid.pillar_size
    counts = [c.shape[0] for c in clouds]
    pts = torch.from_numpy(np.concatenate(clouds, 0) if clouds else np.zeros((0, 3), np.float32))
    pts = pts.to(device=device, dtype=torch.float32)
    bidx = torch.repeat_interleave(torch.arange(len(clouds), device=device),
                                   torch.tensor(counts, device=device))
    ix = ((pts[:, 0] - grid.x_range[0]) / size).floor().long().clamp_(0, nx - 1)
    iy = ((pts[:, 1] - grid.y_range[0]) / size).floor().long().clamp_(0, ny - 1)
    flat = bidx * (ny * nx) + iy * nx + ix  # (M,)
    # occupied cells and each point's pillar via a dense lookup table (O(M), no sort as in unique)
    occupied = torch.zeros(len(clouds) * ny * nx, dtype=torch.bool, device=device)
    occupied[flat] = True
    pillar_flat = occupied.nonzero()[:, 0]  # (P,) ascending
    lut = torch.cumsum(occupied, 0) - 1
    inverse = lut[flat]  # (M,)
    n_p = pillar_flat.shape[0]
    cnt = torch.zeros(n_p, device=device).index_add_(0, inverse, torch.ones_like(pts[:, 0]))
    mean = torch.zeros(n_p, 3, device=device).index_add_(0, inverse, pts[:, :3])
    mean = mean / cnt.clamp_min(1)[:, None]
    cx = (ix.float() + 0.5) * size + grid.x_range[0]
    cy = (iy.float() + 0.5) * size + grid.y_range[0]
    raw = pts if grid.absolute_z else torch.cat([pts[:, :2], pts[:, 3:]], 1)
    cols = [raw, pts[:, :3] - mean[inverse], (pts[:, 0] - cx)[:, None], (pts[:, 1] - cy)[:, None]]
    if grid.height_feature:
        ground = _window_min(_pillar_min(pts[:, 2], inverse, pillar_flat, len(clouds), grid),
                             _odd_cells(grid.height_window, size)).reshape(-1)
        cols.append((pts[:, 2] - ground[flat])[:, None])
    return Pillars(torch.cat(cols, 1), inverse, pillar_flat, len(clouds), pts[:, 2])


def _pillar_min(z: torch.Tensor, point_pillar: torch.Tensor, pillar_flat: torch.Tensor,
                batch_size: int, grid: GridConfig) -> torch.Tensor:
    """``(B, 1, ny, nx)`` lowest point ``z`` of each pillar, ``+inf`` where a cell is empty."""
    ny, nx = grid.shape
    z = z.detach()
    with warnings.catch_warnings():  # index_reduce is "beta" in torch 2.x
        warnings.simplefilter("ignore", UserWarning)
        zmin = z.new_full((pillar_flat.shape[0],), float("inf")).index_reduce(
            0, point_pillar, z, "amin")
    canvas = z.new_full((batch_size * ny * nx,), float("inf"))
    canvas[pillar_flat] = zmin
    return canvas.view(batch_size, 1, ny, nx)


def _window_min(m: torch.Tensor, k: int) -> torch.Tensor:
    """Minimum of ``m (B, 1, H, W)`` over the ``k x k`` window (odd ``k``) around each cell,
    stride 1, ``+inf`` outside; separable (a column then a row pass)."""
    return _sliding_min(_sliding_min(m, k, 2), k, 3)


def _sliding_min(v: torch.Tensor, k: int, dim: int) -> torch.Tensor:
    """Centred sliding minimum of width ``k`` (odd) along ``dim``, ``+inf`` outside: van Herk /
    Gil-Werman, two running minima per block of ``k`` (cost independent of ``k``; a max-pool
    of width 37 cost 29 ms per batch of four 248 x 216 maps)."""
    if k == 1:
        return v
    v = v.movedim(dim, -1)
    n, r = v.shape[-1], k // 2
    blocks = -(-(n + 2 * r) // k)
    p = F.pad(v, (r, blocks * k - n - r), value=float("inf"))
    p = p.reshape(*v.shape[:-1], blocks, k)
    pre = p.cummin(-1).values.flatten(-2)  # min from its block's start
    suf = p.flip(-1).cummin(-1).values.flip(-1).flatten(-2)  # min to its block's end
    out = torch.minimum(suf[..., :n], pre[..., k - 1:k - 1 + n])
    return out.movedim(-1, dim)


def _odd_cells(window_m: float, cell_m: float) -> int:
    """Odd number of ``cell_m`` cells spanning about ``window_m``."""
    return max(1, int(round(window_m / cell_m))) | 1


def ground_height_map(pillars: Pillars, grid: GridConfig, stride: int, window_m: float,
                      method: str = "min", band: float = 0.2, flat: float = 0.15) -> torch.Tensor:
    """``(B, 1, ny / stride, nx / stride)`` local ground height around each output cell; cells
    with no point in reach get their frame's median.

    ``method="min"``: the lowest point within a ``window_m`` square (min-pooling of the per-pillar
    minima). ``"flat_mean"``: the mean height of the *ground pillars* within the window, pillars
    whose points span at most ``flat`` m and whose lowest point lies at most ``band`` m above
    the lowest point within ``window_m`` of that pillar (a box filter; separable); the lowest point
    where the window holds no ground pillar. The lowest point of a window is the lowest of
    hundreds of noisy returns, and a car hides the ground under and behind it, so that minimum
    scatters (see ``DetectorConfig.ground_method``).
    """
    m = _pillar_min(pillars.z, pillars.point_pillar, pillars.pillar_flat, pillars.batch_size, grid)
    if method == "flat_mean":
        k = _odd_cells(window_m, grid.pillar_size)
        lowest = _window_min(m, k)
        zmean, zmax = _pillar_mean_max(pillars, grid)
        ground = torch.isfinite(m) & (m <= lowest + band) & (zmax - m <= flat)
        num = _box_sum(torch.where(ground, zmean, torch.zeros_like(zmean)), k)
        den = _box_sum(ground.to(zmean.dtype), k)
        m = torch.where(den > 0.5, num / den.clamp_min(1.0), lowest)
        m = -F.max_pool2d(-m, stride, stride)
    elif method == "min":
        m = -F.max_pool2d(-m, stride, stride)
        m = _window_min(m, _odd_cells(window_m, grid.pillar_size * stride))
    else:
        raise ValueError(f"ground method must be 'min' or 'flat_mean', got {method!r}")
    m = torch.where(torch.isinf(m), torch.full_like(m, float("nan")), m)
    fill = torch.nan_to_num(m.flatten(1).nanmedian(1).values, nan=0.0)  # (B,)
    return torch.where(torch.isnan(m), fill[:, None, None, None], m)


def _pillar_mean_max(pillars: Pillars, grid: GridConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """``(B, 1, ny, nx)`` mean and highest point height of each pillar (``-inf`` highest where a
    cell is empty)."""
    ny, nx = grid.shape
    z, inv = pillars.z.detach(), pillars.point_pillar
    n_p = pillars.pillar_flat.shape[0]
    cnt = z.new_zeros(n_p).index_add_(0, inv, torch.ones_like(z))
    mean = z.new_zeros(n_p).index_add_(0, inv, z) / cnt.clamp_min(1.0)
    with warnings.catch_warnings():  # index_reduce is "beta" in torch 2.x
        warnings.simplefilter("ignore", UserWarning)
        zmax = z.new_full((n_p,), -float("inf")).index_reduce(0, inv, z, "amax")
    size = pillars.batch_size * ny * nx
    mean_c = z.new_zeros(size)
    mean_c[pillars.pillar_flat] = mean
    max_c = z.new_full((size,), -float("inf"))
    max_c[pillars.pillar_flat] = zmax
    shape = (pillars.batch_size, 1, ny, nx)
    return mean_c.view(shape), max_c.view(shape)


def _box_sum(v: torch.Tensor, k: int) -> torch.Tensor:
    """Sum of ``v (B, 1, H, W)`` over the ``k x k`` window around each cell (odd ``k``, zero
    outside), separable, by differences of running sums (in float64)."""
    r = k // 2
    out = v.double()
    for dim in (2, 3):
        n = out.shape[dim]
        pad = (0, 0, r + 1, r) if dim == 2 else (r + 1, r)
        c = F.pad(out, pad).cumsum(dim)
        out = c.narrow(dim, k, n) - c.narrow(dim, 0, n)
    return out.to(v.dtype)


def ground_grid(cloud: np.ndarray, grid: GridConfig, window_m: float, method: str = "flat_mean",
                band: float = 0.2, flat: float = 0.15) -> np.ndarray | None:
    """``float32 (ny, nx)`` the ground of :func:`ground_height_map` at pillar resolution of one
    cloud (inside the grid); ``None`` for an empty cloud."""
    if len(cloud) == 0:
        return None
    pil = pillarize([np.ascontiguousarray(cloud[:, :input_columns(grid)], dtype=np.float32)], grid)
    return ground_height_map(pil, grid, 1, window_m, method, band, flat)[0, 0].numpy()


def ground_lookup(gmap: np.ndarray | None, xy: np.ndarray, grid: GridConfig) -> np.ndarray:
    """``float64 (K,)`` a :func:`ground_grid` map under each of ``xy (K, 2)``; NaN off the grid or
    without a map."""
    out = np.full(len(xy), np.nan)
    if gmap is None or len(xy) == 0:
        return out
    ny, nx = grid.shape
    ix = np.floor((xy[:, 0] - grid.x_range[0]) / grid.pillar_size).astype(np.int64)
    iy = np.floor((xy[:, 1] - grid.y_range[0]) / grid.pillar_size).astype(np.int64)
    ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    out[ok] = gmap[iy[ok], ix[ok]]
    return out
