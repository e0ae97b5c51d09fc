"""Static world of a simulated sequence: street grid, ground, sidewalks, buildings, vegetation, poles.

The city is an irregular Manhattan grid: roads along x at ``ys[j]`` and along y at ``xs[i]``
(right-hand traffic), each ``half_width`` wide from its centre line to the curb.  Every block is
ringed by a raised (0.15 m curb) sidewalk holding street trees, lamp posts, signs, buildings set back
from it, walls and bushes; the block's inside is open ground.  The road surface is a gentle height
field with a grade of about 1 % (see :mod:`fast3d.simulator.raycast`), so the sidewalk follows it:
it is made of ``SIDEWALK_TILE``-long slabs along each curb, each one ``CURB`` above the road at its
centre (a 5 m slab on a 1 % grade steps by 5 cm).  One flat slab per block, as before, lay up to
0.7 m under the road at one end of a 100 m block and as far above it at the other: about 40 % of
the pedestrians on sidewalks stood below the visible ground and another 40 % on curbs over 0.3 m
(measured on 8 sequences of each preset).  Everything is returned as primitive rows in the world
frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .presets import SceneConfig

CURB = 0.15             # sidewalk height above the road, metres
SIDEWALK_TILE = 5.0     # longest sidewalk slab along a curb, metres
SETBACK_MAX = 2.5       # largest gap between the sidewalk and a building front, metres
PARKING_WIDTH = 2.2     # parking lane width, metres


@dataclass(frozen=True)
class World:
    """Static scene of one sequence.

    Attributes:
        xs: ``(I,)`` x of the roads running along y, metres (sorted).
        ys: ``(J,)`` y of the roads running along x, metres (sorted).
        half_width: centre line to curb, metres.
        ground: ``(7,)`` height field ``[amp, kx, ky, px, py, gx, gy]`` (see raycast).
        prims: ``float64 (P, 9)`` primitive rows in the world frame (raycast layout).
        reflectivity: ``float64 (P,)`` surface reflectivity in [0, 1].
        is_ground: ``bool (P,)`` sidewalk slabs (count as ground for flow scoring).
        ring_width: width of the raised ring along each block's curbs (the sidewalk and the
            building setback), metres; 0: no sidewalks (a planning-only world).
    """

    xs: np.ndarray
    ys: np.ndarray
    half_width: float
    ground: np.ndarray
    prims: np.ndarray
    reflectivity: np.ndarray
    is_ground: np.ndarray
    ring_width: float = 0.0

    def road_height(self, x, y) -> np.ndarray:
        """Height of the road surface at world ``(x, y)``."""
        amp, kx, ky, px, py, gx, gy = self.ground
        x, y = np.asarray(x), np.asarray(y)
        return gx * x + gy * y + amp * np.sin(kx * x + px) * np.cos(ky * y + py)

    def block_of(self, x, y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(i, j, inside)``: block index of each point and whether it is on a block (off-road)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        i = np.clip(np.searchsorted(self.xs, x) - 1, 0, len(self.xs) - 2)
        j = np.clip(np.searchsorted(self.ys, y) - 1, 0, len(self.ys) - 2)
        w = self.half_width
        inside = ((x > self.xs[i] + w) & (x < self.xs[i + 1] - w)
                  & (y > self.ys[j] + w) & (y < self.ys[j + 1] - w))
        return i, j, inside

    def block_bounds(self, i, j) -> tuple[np.ndarray, ...]:
        """``(x0, x1, y0, y1)``: the curb lines of block ``(i, j)``."""
        w = self.half_width
        return self.xs[i] + w, self.xs[i + 1] - w, self.ys[j] + w, self.ys[j + 1] - w

    def surface_height(self, x, y) -> np.ndarray:
        """Height of whatever an agent stands on at ``(x, y)``: the road, a sidewalk slab (the
        one :func:`sidewalk_tiles` puts there) or a block's open inside (road height field)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        road = self.road_height(x, y)
        if self.ring_width <= 0:
            return road
        i, j, inside = self.block_of(x, y)
        cx, cy, ring = _tile_centre(x, y, *self.block_bounds(i, j), self.ring_width)
        top = self.road_height(cx, cy) + CURB
        return np.where(inside & ring, np.maximum(top, road), road)


def make_grid(scene: SceneConfig, extent: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Road positions covering ``[-extent, extent]`` on both axes, with a road at ``y = 0``.

    Raises:
        ConfigError: the smallest block is not wider, curb to curb, than the raised rings along
            its two opposite curbs (the sidewalk slabs of :func:`sidewalk_tiles` would overlap).
    """
    side = scene.block[0] - 2 * half_width(scene)
    if not side > 2 * (scene.sidewalk + SETBACK_MAX):
        raise ConfigError(f"SceneConfig.block: the smallest block, {scene.block[0]} m between road "
                          f"centres, is {side:.1f} m curb to curb; it must exceed two sidewalk "
                          f"rings, {2 * (scene.sidewalk + SETBACK_MAX):.1f} m")

    def axis():
        lo, hi = scene.block
        right = np.cumsum(rng.uniform(lo, hi, int(extent / lo) + 2))
        left = -np.cumsum(rng.uniform(lo, hi, int(extent / lo) + 2))
        off = rng.uniform(0.3, 0.7) * lo   # start mid-block
        return np.sort(np.concatenate([left, [0.0], right])) + off
    xs = axis()
    ys = axis()
    ys = ys - ys[np.argmin(np.abs(ys))]   # a road along x through the origin
    return xs, ys


def half_width(scene: SceneConfig) -> float:
    """Centre line to curb: traffic lanes, bike lane, parking lane."""
    return (scene.lanes * scene.lane_width + scene.bike_lane
            + (PARKING_WIDTH if scene.parking_lane else 0.0))


def _tile_count(length, tile=SIDEWALK_TILE):
    """Slabs along a run of ``length`` m: the fewest of at most ``tile`` m each."""
    return np.maximum(np.ceil(np.asarray(length, float) / tile), 1.0)


def _tile_centre(x, y, x0, x1, y0, y1, ring):
    """``(cx, cy, in_ring)``: centre of the sidewalk slab under ``(x, y)`` in the block with curbs
    ``x0..x1, y0..y1``. The slabs along the x-running curbs span the block's whole length, those
    along the y-running curbs lie between them, so every point of the ring is in one slab."""
    dy0, dy1, dx0, dx1 = y - y0, y1 - y, x - x0, x1 - x
    along_x = (dy0 < ring) | (dy1 < ring)
    along_y = ~along_x & ((dx0 < ring) | (dx1 < ring))
    # slabs along x: equal parts of x0..x1; across: the ring's middle
    nx = _tile_count(x1 - x0)
    sx = (x1 - x0) / nx
    cx_a = x0 + (np.clip(np.floor(dx0 / sx), 0, nx - 1) + 0.5) * sx
    cy_a = np.where(dy0 < ring, y0 + ring / 2, y1 - ring / 2)
    # slabs along y: equal parts of y0 + ring .. y1 - ring
    span = np.maximum(y1 - y0 - 2 * ring, 1e-9)
    ny = _tile_count(span)
    sy = span / ny
    cy_b = y0 + ring + (np.clip(np.floor((dy0 - ring) / sy), 0, ny - 1) + 0.5) * sy
    cx_b = np.where(dx0 < ring, x0 + ring / 2, x1 - ring / 2)
    cx = np.where(along_x, cx_a, np.where(along_y, cx_b, x))
    cy = np.where(along_x, cy_a, np.where(along_y, cy_b, y))
    return cx, cy, along_x | along_y


def sidewalk_tiles(x0, x1, y0, y1, ring) -> np.ndarray:
    """``(K, 4)`` ``(cx, cy, length_x, length_y)`` of the sidewalk slabs of one block (the
    partition :func:`_tile_centre` looks up)."""
    nx = int(_tile_count(x1 - x0))
    sx = (x1 - x0) / nx
    cx = x0 + (np.arange(nx) + 0.5) * sx
    rows = [np.stack([cx, np.full(nx, yc), np.full(nx, sx), np.full(nx, ring)], 1)
            for yc in (y0 + ring / 2, y1 - ring / 2)]
    span = y1 - y0 - 2 * ring
    if span > 0:  # (make_grid refuses blocks under two ring widths; kept for direct calls)
        ny = int(_tile_count(span))
        sy = span / ny
        cy = y0 + ring + (np.arange(ny) + 0.5) * sy
        rows += [np.stack([np.full(ny, xc), cy, np.full(ny, ring), np.full(ny, sy)], 1)
                 for xc in (x0 + ring / 2, x1 - ring / 2)]
    return np.concatenate(rows)


def _box(cx, cy, cz, l, w, h, yaw=0.0):
    return [cx, cy, cz, l / 2, w / 2, h / 2, np.cos(yaw), np.sin(yaw), 0.0]


def _cyl(cx, cy, z0, z1, r):
    return [cx, cy, 0.5 * (z0 + z1), r, r, 0.5 * (z1 - z0), 1.0, 0.0, 1.0]


def _sphere(cx, cy, cz, r):
    return [cx, cy, cz, r, r, r, 1.0, 0.0, 2.0]


def _edge_items(rows, refl, gflag, p0, p1, inward, surface, scene, rng):
    """Buildings, walls, trees and poles along one block edge from ``p0`` to ``p1``, each standing
    on ``surface(xy)`` (the sidewalk height at its front)."""
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    yaw = np.arctan2(d[1], d[0])
    length = np.linalg.norm(p1 - p0)
    # frontage: buildings, walls and gaps
    u = rng.uniform(0, 4)
    while u < length - 4:
        seg = min(rng.uniform(8, 30), length - u)
        kind = rng.random()
        setback = scene.sidewalk + rng.uniform(0.0, 2.5)
        mid = p0 + d * (u + seg / 2)
        if kind < 0.75:
            depth = rng.uniform(8, 20)
            h = rng.uniform(*scene.building_height)
            c = mid + inward * (setback + depth / 2)
            z0 = surface(mid + inward * setback)
            rows.append(_box(c[0], c[1], z0 + h / 2 - 0.5, seg, depth, h + 1.0, yaw))
            refl.append(rng.uniform(0.2, 0.6)); gflag.append(False)
        elif kind < 0.88:
            h = rng.uniform(1.0, 2.5)
            c = mid + inward * (setback + 0.15)
            z0 = surface(c)
            rows.append(_box(c[0], c[1], z0 + h / 2, seg, 0.3, h, yaw))
            refl.append(rng.uniform(0.2, 0.5)); gflag.append(False)
        else:
            for _ in range(int(seg / 3)):
                c = p0 + d * (u + rng.uniform(0, seg)) + inward * (setback + rng.uniform(0.5, 3))
                r = rng.uniform(0.4, 1.1)
                rows.append(_sphere(c[0], c[1], surface(c) + 0.6 * r, r))
                refl.append(rng.uniform(0.3, 0.6)); gflag.append(False)
        u += seg + (rng.uniform(1, 6) if rng.random() < 0.5 else 0.0)
    # street trees near the curb
    if scene.tree_spacing > 0:
        u = 6 + rng.exponential(scene.tree_spacing)
        while u < length - 6:
            c = p0 + d * u + inward * 0.7
            r_t, h_t, r_c = rng.uniform(0.12, 0.3), rng.uniform(2.5, 4.0), rng.uniform(1.3, 3.0)
            z0 = surface(c)
            rows.append(_cyl(c[0], c[1], z0, z0 + h_t, r_t)); refl.append(0.4); gflag.append(False)
            rows.append(_sphere(c[0], c[1], z0 + h_t + 0.8 * r_c, r_c))
            refl.append(rng.uniform(0.3, 0.6)); gflag.append(False)
            u += 4 + rng.exponential(scene.tree_spacing)
    # lamp posts and signs at the curb
    u = 5 + rng.uniform(0, 25)
    while u < length - 5:
        c = p0 + d * u + inward * 0.35
        z0 = surface(c)
        if rng.random() < 0.7:
            rows.append(_cyl(c[0], c[1], z0, z0 + rng.uniform(6, 9), 0.1))
            refl.append(0.5); gflag.append(False)
        else:
            rows.append(_cyl(c[0], c[1], z0, z0 + 2.6, 0.04)); refl.append(0.5); gflag.append(False)
            rows.append(_box(c[0], c[1], z0 + 2.3, 0.05, 0.6, 0.6, yaw + np.pi / 2))
            refl.append(0.95); gflag.append(False)
        u += rng.uniform(20, 40)


def build_world(scene: SceneConfig, xs: np.ndarray, ys: np.ndarray, roi: np.ndarray,
                rng: np.random.Generator, near=None) -> World:
    """Static scene of the blocks that intersect ``roi = [xmin, ymin, xmax, ymax]`` (and, if
    given, whose nearest point satisfies ``near(xy)``)."""
    hw = half_width(scene)
    amp = rng.uniform(0.02, 0.06)                       # bumps, metres
    ground = np.array([amp, 2 * np.pi / rng.uniform(30, 80), 2 * np.pi / rng.uniform(30, 80),
                       rng.uniform(0, 2 * np.pi), rng.uniform(0, 2 * np.pi),
                       *rng.normal(0, 0.012, 2)])           # road grade ~1 %
    ring = scene.sidewalk + SETBACK_MAX
    w0 = World(xs, ys, hw, ground, np.zeros((0, 9)), np.zeros(0), np.zeros(0, bool), ring)

    def surface(xy):
        return float(w0.surface_height(xy[0], xy[1]))

    rows: list = []
    refl: list = []
    gflag: list = []
    for i in range(len(xs) - 1):
        for j in range(len(ys) - 1):
            x0, x1, y0, y1 = xs[i] + hw, xs[i + 1] - hw, ys[j] + hw, ys[j + 1] - hw
            if x1 < roi[0] or x0 > roi[2] or y1 < roi[1] or y0 > roi[3]:
                continue
            cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
            if near is not None and not near(np.array([cx, cy]), 0.5 * np.hypot(x1 - x0, y1 - y0)):
                continue
            tiles = sidewalk_tiles(x0, x1, y0, y1, ring)
            top = w0.road_height(tiles[:, 0], tiles[:, 1]) + CURB
            r_slab = rng.uniform(0.2, 0.35)
            for (tx, ty, lx, ly), z0 in zip(tiles, top):   # slabs, tops at z0
                rows.append(_box(tx, ty, z0 - 1.0, lx, ly, 2.0))
                refl.append(r_slab); gflag.append(True)
            corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
            for k in range(4):
                p0, p1 = corners[k], corners[(k + 1) % 4]
                d = (p1 - p0) / np.linalg.norm(p1 - p0)
                inward = np.array([-d[1], d[0]])    # counter-clockwise corners: left is inside
                _edge_items(rows, refl, gflag, p0, p1, inward, surface, scene, rng)
    prims = np.array(rows, dtype=np.float64).reshape(-1, 9)
    return World(xs, ys, hw, ground, prims, np.array(refl, float), np.array(gflag, bool), ring)
