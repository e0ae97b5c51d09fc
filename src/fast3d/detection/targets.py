"""Training targets of both heads: CenterPoint heatmaps and PointPillars/SECOND anchors.

Center head (CenterPoint): per class a heatmap on the output grid with a Gaussian at each box
centre (radius from CenterNet's ``gaussian_radius``), and at the centre cell and its neighbours
(``regression_radius``) the regression target ``[dx, dy, z, log l, log w, log h, sin 2yaw,
cos 2yaw]`` (``dx, dy`` the offset from the cell in cells) with a 2-bin heading direction
(``yaw_encoding="double_angle"``; ``"sincos"``: CenterPoint's ``sin yaw, cos yaw``).

Anchor head (SECOND): per output cell, per class, two anchors (yaw 0 and pi/2) of the class mean
size; residuals ``[(x-xa)/d, (y-ya)/d, (z-za)/ha, log(l/la), log(w/wa), log(h/ha), yaw - yaw_a]``
with ``d`` the anchor's BEV diagonal, and a 2-bin direction target.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..errors import ConfigError
from ..records import Boxes
from .config import DetectorConfig


def gaussian_radius(l: np.ndarray, w: np.ndarray, overlap: float) -> np.ndarray:
    """CenterNet's radius (cells) so that a box shifted by it keeps IoU >= ``overlap``."""
    h, wd = l, w
    b1 = h + wd
    c1 = wd * h * (1 - overlap) / (1 + overlap)
    r1 = (b1 + np.sqrt(b1 ** 2 - 4 * c1)) / 2
    b2 = 2 * (h + wd)
    c2 = (1 - overlap) * wd * h
    r2 = (b2 + np.sqrt(b2 ** 2 - 16 * c2)) / 2
    a3 = 4 * overlap
    b3 = -2 * overlap * (h + wd)
    c3 = (overlap - 1) * wd * h
    r3 = (b3 + np.sqrt(b3 ** 2 - 4 * a3 * c3)) / 2
    return np.minimum(np.minimum(r1, r2), r3)


def _draw_gaussian(hm: np.ndarray, cx: int, cy: int, radius: int) -> None:
    """Max-paste a Gaussian of ``radius`` cells centred at ``(cx, cy)`` into ``hm (H, W)``."""
    sigma = (2 * radius + 1) / 6.0
    ys, xs = np.ogrid[-radius:radius + 1, -radius:radius + 1]
    g = np.exp(-(xs * xs + ys * ys) / (2 * sigma * sigma))  # (2r+1, 2r+1)
    h, w = hm.shape
    x0, x1 = max(0, cx - radius), min(w, cx + radius + 1)
    y0, y1 = max(0, cy - radius), min(h, cy + radius + 1)
    patch = g[y0 - cy + radius:y1 - cy + radius, x0 - cx + radius:x1 - cx + radius]
    np.maximum(hm[y0:y1, x0:x1], patch, out=hm[y0:y1, x0:x1])


def yaw_code(yaw: np.ndarray, encoding: str) -> tuple[np.ndarray, np.ndarray]:
    """Center head yaw targets of ``yaw (N,)``: ``(code (N, 2), direction bin (N,))``.

    ``double_angle``: ``code = (sin 2yaw, cos 2yaw)`` (the axis, mod pi) and ``bin = 1`` where
    the heading is the axis angle ``0.5 atan2(sin 2yaw, cos 2yaw)`` + pi; ``sincos``:
    ``(sin yaw, cos yaw)`` and bin 0. Inverse: :func:`yaw_decode`.
    """
    yaw = np.asarray(yaw, np.float64)
    if encoding == "sincos":
        return np.stack([np.sin(yaw), np.cos(yaw)], -1), np.zeros(len(yaw), np.int64)
    code = np.stack([np.sin(2 * yaw), np.cos(2 * yaw)], -1)  # (N, 2)
    axis = 0.5 * np.arctan2(code[:, 0], code[:, 1])  # [-pi/2, pi/2]
    return code, (np.cos(yaw - axis) < 0).astype(np.int64)


def yaw_decode(code: torch.Tensor, direction: torch.Tensor, encoding: str) -> torch.Tensor:
    """Yaw in ``[-pi, pi)`` of ``code (N, 2)`` and ``direction (N,)`` bins (see :func:`yaw_code`)."""
    if encoding == "sincos":
        yaw = torch.atan2(code[:, 0], code[:, 1])
    else:
        yaw = 0.5 * torch.atan2(code[:, 0], code[:, 1]) + math.pi * direction.to(code.dtype)
    return torch.remainder(yaw + math.pi, 2 * math.pi) - math.pi


def size_prior(cfg: DetectorConfig) -> np.ndarray:
    """``float64 (C, 3)``: the center head's per-class size prior ``(l, w, h)``, the class mean
    sizes of ``cfg.anchor_sizes`` with ``cfg.size_prior``, ones (no prior) otherwise."""
    if not cfg.size_prior:
        return np.ones((len(cfg.classes), 3))
    if cfg.anchor_sizes is None:
        raise ConfigError("center head: size_prior needs anchor_sizes (train fills them in from "
                          "the labels' mean sizes)")
    return np.asarray(cfg.anchor_sizes, np.float64).reshape(len(cfg.classes), 3)


def center_targets(boxes_list: list[Boxes], cfg: DetectorConfig, out_shape: tuple[int, int],
                   max_objects: int = 128) -> dict[str, torch.Tensor]:
    """Heatmaps and regression targets of a batch.

    Regression targets are written at the centre cell of each box and, with
    ``cfg.regression_radius`` r > 0, at the other cells of its ``(2r+1)^2`` neighbourhood that
    are no other box's centre (offsets relative to each cell, so every one decodes to the box).

    Returns ``heatmap (B, C, H, W)``, ``index (B, K)`` flat cell, ``mask (B, K)``,
    ``target (B, K, 8)`` ``[dx, dy, z, log l, log w, log h, yaw code (2)]`` (the log sizes
    relative to the class's mean size with ``cfg.size_prior``: :func:`size_prior`) and
    ``direction (B, K)`` heading bins and ``cls (B, K)`` class indices,
    ``K = max_objects (2r+1)^2``.
    """
    h, w = out_shape
    res = cfg.grid.pillar_size * (cfg.grid.shape[1] / w)
    x0, y0 = cfg.grid.x_range[0], cfg.grid.y_range[0]
    nb, nc = len(boxes_list), len(cfg.classes)
    r = cfg.regression_radius
    nk = max_objects * (2 * r + 1) ** 2
    hm = np.zeros((nb, nc, h, w), np.float32)
    index = np.zeros((nb, nk), np.int64)
    mask = np.zeros((nb, nk), bool)
    target = np.zeros((nb, nk, 8), np.float32)
    direction = np.zeros((nb, nk), np.int64)
    cls = np.zeros((nb, nk), np.int64)
    lut = {c: i for i, c in enumerate(cfg.classes)}
    prior = np.log(size_prior(cfg)).astype(np.float32)  # (C, 3), zeros without a prior
    # centre cell first, then its neighbours (a cell keeps the first box written to it)
    shifts = sorted(((dx, dy) for dy in range(-r, r + 1) for dx in range(-r, r + 1)),
                    key=lambda d: d[0] ** 2 + d[1] ** 2)
    for b, boxes in enumerate(boxes_list):
        bx = boxes.boxes
        fx, fy = (bx[:, 0] - x0) / res, (bx[:, 1] - y0) / res
        ix, iy = np.floor(fx).astype(int), np.floor(fy).astype(int)
        rad = gaussian_radius(bx[:, 3] / res, bx[:, 4] / res, cfg.gaussian_overlap)
        rad = np.maximum(cfg.min_radius, rad.astype(int))
        code, bins = yaw_code(bx[:, 6], cfg.yaw_encoding)
        keep = []
        for j in range(len(boxes)):
            c = lut.get(boxes.classes[j])
            if c is None or not (0 <= ix[j] < w and 0 <= iy[j] < h) or len(keep) >= max_objects:
                continue
            _draw_gaussian(hm[b, c], ix[j], iy[j], int(rad[j]))
            keep.append(j)
        taken: set[int] = set()
        k = 0
        for dx, dy in shifts:
            for j in keep:
                cx, cy = ix[j] + dx, iy[j] + dy
                cell = cy * w + cx
                if not (0 <= cx < w and 0 <= cy < h) or cell in taken:
                    continue
                taken.add(cell)
                index[b, k] = cell
                mask[b, k] = True
                size = np.log(bx[j, 3:6]) - prior[lut[boxes.classes[j]]]
                target[b, k] = [fx[j] - cx, fy[j] - cy, bx[j, 2], *size, *code[j]]
                direction[b, k] = bins[j]
                cls[b, k] = lut[boxes.classes[j]]
                k += 1
    return {"heatmap": torch.from_numpy(hm), "index": torch.from_numpy(index),
            "mask": torch.from_numpy(mask), "target": torch.from_numpy(target),
            "direction": torch.from_numpy(direction), "cls": torch.from_numpy(cls)}


def make_anchors(cfg: DetectorConfig, out_shape: tuple[int, int]) -> torch.Tensor:
    """``float32 (C, 2, H, W, 7)`` anchors: class, rotation (0, pi/2), cell."""
    h, w = out_shape
    res = cfg.grid.pillar_size * (cfg.grid.shape[1] / w)
    xs = cfg.grid.x_range[0] + (torch.arange(w) + 0.5) * res
    ys = cfg.grid.y_range[0] + (torch.arange(h) + 0.5) * res
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")  # (H, W)
    out = torch.zeros(len(cfg.classes), 2, h, w, 7)
    for c in range(len(cfg.classes)):
        for r, yaw in enumerate((0.0, math.pi / 2)):
            out[c, r, ..., 0], out[c, r, ..., 1] = gx, gy
            out[c, r, ..., 2] = cfg.anchor_z[c]
            out[c, r, ..., 3:6] = torch.tensor(cfg.anchor_sizes[c])
            out[c, r, ..., 6] = yaw
    return out


def encode_boxes(gt: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """SECOND residuals of ``gt (N, 7)`` w.r.t. ``anchors (N, 7)``."""
    diag = torch.sqrt(anchors[:, 3] ** 2 + anchors[:, 4] ** 2)
    return torch.stack([(gt[:, 0] - anchors[:, 0]) / diag, (gt[:, 1] - anchors[:, 1]) / diag,
                        (gt[:, 2] - anchors[:, 2]) / anchors[:, 5],
                        torch.log(gt[:, 3] / anchors[:, 3]), torch.log(gt[:, 4] / anchors[:, 4]),
                        torch.log(gt[:, 5] / anchors[:, 5]), gt[:, 6] - anchors[:, 6]], 1)


def decode_boxes(res: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`encode_boxes`."""
    diag = torch.sqrt(anchors[:, 3] ** 2 + anchors[:, 4] ** 2)
    return torch.stack([res[:, 0] * diag + anchors[:, 0], res[:, 1] * diag + anchors[:, 1],
                        res[:, 2] * anchors[:, 5] + anchors[:, 2],
                        torch.exp(res[:, 3].clamp(max=4)) * anchors[:, 3],
                        torch.exp(res[:, 4].clamp(max=4)) * anchors[:, 4],
                        torch.exp(res[:, 5].clamp(max=4)) * anchors[:, 5],
                        res[:, 6] + anchors[:, 6]], 1)


def _standup_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Axis-aligned BEV IoU of the bounding rectangles of ``a (N, 7)`` and ``b (M, 7)``: (N, M)."""
    def rect(x):
        c, s = torch.cos(x[:, 6]).abs(), torch.sin(x[:, 6]).abs()
        hx = (x[:, 3] * c + x[:, 4] * s) / 2
        hy = (x[:, 3] * s + x[:, 4] * c) / 2
        return x[:, 0] - hx, x[:, 1] - hy, x[:, 0] + hx, x[:, 1] + hy
    ax0, ay0, ax1, ay1 = rect(a)
    bx0, by0, bx1, by1 = rect(b)
    iw = (torch.minimum(ax1[:, None], bx1[None]) - torch.maximum(ax0[:, None], bx0[None])).clamp_min(0)
    ih = (torch.minimum(ay1[:, None], by1[None]) - torch.maximum(ay0[:, None], by0[None])).clamp_min(0)
    inter = iw * ih  # (N, M)
    area_a = (ax1 - ax0) * (ay1 - ay0)
    area_b = (bx1 - bx0) * (by1 - by0)
    return inter / (area_a[:, None] + area_b[None] - inter).clamp_min(1e-6)


def anchor_targets(boxes_list: list[Boxes], cfg: DetectorConfig,
                   anchors: torch.Tensor) -> dict[str, torch.Tensor]:
    """Label every anchor of a batch (SECOND's assigner with standup-box BEV IoU).

    Returns ``labels (B, C, 2, H, W)`` (1 positive, 0 negative, -1 ignored), ``target
    (B, C, 2, H, W, 7)`` residuals and ``direction (B, C, 2, H, W)`` bins (valid where positive).
    """
    nc = anchors.shape[0]
    flat = anchors.reshape(nc, -1, 7)  # (C, A, 7)
    na = flat.shape[1]
    nb = len(boxes_list)
    labels = torch.zeros(nb, nc, na)
    target = torch.zeros(nb, nc, na, 7)
    direction = torch.zeros(nb, nc, na, dtype=torch.long)
    for b, boxes in enumerate(boxes_list):
        for c, name in enumerate(cfg.classes):
            gt = torch.from_numpy(boxes.boxes[boxes.classes == name]).float()
            if gt.shape[0] == 0:
                continue
            iou = _standup_iou(flat[c], gt)  # (A, G)
            best, arg = iou.max(1)
            lab = torch.full((na,), -1.0)
            lab[best < cfg.neg_iou[c]] = 0.0
            pos = best >= cfg.pos_iou[c]
            forced = iou.argmax(0)  # best anchor of each box
            ok = iou[forced, torch.arange(gt.shape[0])] > 0
            pos[forced[ok]] = True
            arg[forced[ok]] = torch.arange(gt.shape[0])[ok]
            lab[pos] = 1.0
            labels[b, c] = lab
            idx = pos.nonzero()[:, 0]
            matched = gt[arg[idx]]
            target[b, c, idx] = encode_boxes(matched, flat[c, idx])
            rot = torch.remainder(matched[:, 6] - math.pi / 4, 2 * math.pi)
            direction[b, c, idx] = (rot >= math.pi).long()
    shape = anchors.shape[:4]
    return {"labels": labels.view(nb, *shape), "target": target.view(nb, *shape, 7),
            "direction": direction.view(nb, *shape)}
