"""Anchor-based head (PointPillars/SECOND, the other vanilla detector of Sec. 3.1).

Per output cell, per class, two anchors (yaw 0 and pi/2) at the source domain's mean object size
and height: the design whose size bias the paper's three-scale test-time augmentation is meant to
overcome without retraining (Sec. 3.1). Each anchor has one logit (its class), 7 SECOND residuals
and a 2-bin direction classifier. With ``anchor_ground`` the anchors stand on the head's local
ground map (``z_ref``, the center head's height reference) rather than at one fixed height.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import ConfigError
from ..records import Boxes
from .config import DetectorConfig
from .losses import sigmoid_focal_loss, sin_difference, smooth_l1
from .targets import anchor_targets, decode_boxes, make_anchors


class AnchorHead(nn.Module):
    """``(B, C_in, H, W)`` -> ``cls (B, K, 2, H, W)``, ``box (B, K, 2, 7, H, W)``,
    ``dir (B, K, 2, 2, H, W)`` for ``K`` classes."""

    def __init__(self, cfg: DetectorConfig, in_channels: int):
        super().__init__()
        if cfg.anchor_sizes is None or cfg.anchor_z is None:
            raise ConfigError("anchor head: anchor_sizes / anchor_z unresolved (train sets them "
                              "from the labels' mean sizes)")
        if len(cfg.anchor_sizes) != len(cfg.classes) or len(cfg.anchor_z) != len(cfg.classes):
            raise ConfigError("anchor head: one anchor size and height per class expected")
        self.cfg = cfg
        na = 2 * len(cfg.classes)
        self.cls = nn.Conv2d(in_channels, na, 1)
        nn.init.constant_(self.cls.bias, -math.log((1 - 0.01) / 0.01))  # prior 0.01 (RetinaNet)
        self.box = nn.Conv2d(in_channels, na * 7, 1)
        self.dir = nn.Conv2d(in_channels, na * 2, 1)
        self._anchors: dict[tuple, torch.Tensor] = {}

    def anchors(self, shape: tuple[int, int], device) -> torch.Tensor:
        """Cached ``(K, 2, H, W, 7)`` anchors."""
        key = (shape, str(device))
        if key not in self._anchors:
            self._anchors[key] = make_anchors(self.cfg, shape).to(device)
        return self._anchors[key]

    def ground_z(self, z_ref: torch.Tensor) -> torch.Tensor:
        """``(B, K, 2, H, W)`` anchor centre heights on the ground map ``z_ref (B, 1 | K, H, W)``:
        the ground plus half of each class's anchor height."""
        half = torch.tensor([s[2] / 2 for s in self.cfg.anchor_sizes], dtype=z_ref.dtype,
                            device=z_ref.device)
        b, _, h, w = z_ref.shape
        z = z_ref.expand(b, len(self.cfg.classes), h, w) + half[None, :, None, None]
        return z[:, :, None].expand(-1, -1, 2, -1, -1)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        b, _, h, w = x.shape
        k = len(self.cfg.classes)
        return {"cls": self.cls(x).view(b, k, 2, h, w),
                "box": self.box(x).view(b, k, 2, 7, h, w),
                "dir": self.dir(x).view(b, k, 2, 2, h, w)}

    def targets(self, out: dict[str, torch.Tensor], boxes: list[Boxes]) -> tuple[torch.Tensor, ...]:
        """``labels``, ``target`` residuals and ``direction`` bins of :func:`anchor_targets` on
        the outputs' device; with a ground map the z residual is taken against anchors on it."""
        anchors = self.anchors(tuple(out["cls"].shape[-2:]), "cpu")
        t = anchor_targets(boxes, self.cfg, anchors)
        dev = out["cls"].device
        labels, target, direction = (t[k].to(dev) for k in ("labels", "target", "direction"))
        if "z_ref" in out:  # assigned in BEV, so only the z residual changes
            h_a = anchors[..., 5].to(dev)  # (K, 2, H, W)
            shift = (anchors[..., 2].to(dev) - self.ground_z(out["z_ref"])) / h_a
            target = torch.cat([target[..., :2], target[..., 2:3] + shift[..., None],
                                target[..., 3:]], -1)
        return labels, target, direction

    def loss(self, out: dict[str, torch.Tensor], boxes: list[Boxes]) -> dict[str, torch.Tensor]:
        """Focal classification + 2 x smooth-L1 residuals + 0.2 x direction CE (PointPillars)."""
        labels, target, direction = self.targets(out, boxes)
        pos = labels > 0  # (B, K, 2, H, W)
        num_pos = pos.sum().clamp_min(1).float()
        cls = sigmoid_focal_loss(out["cls"], labels) / num_pos
        box = out["box"].permute(0, 1, 2, 4, 5, 3)[pos]  # (P, 7)
        p, tt = sin_difference(box, target[pos])
        reg = smooth_l1(p, tt).sum() / num_pos
        d = out["dir"].permute(0, 1, 2, 4, 5, 3)[pos]  # (P, 2)
        dir_loss = F.cross_entropy(d, direction[pos], reduction="sum") / num_pos
        total = cls + 2.0 * reg + 0.2 * dir_loss
        return {"cls": cls, "regression": 2.0 * reg, "direction": 0.2 * dir_loss, "total": total}

    @torch.no_grad()
    def decode(self, out: dict[str, torch.Tensor]) -> list[tuple[torch.Tensor, ...]]:
        """Per frame ``(boxes (N, 7), scores (N,), class ids (N,))`` before rotated NMS."""
        cfg = self.cfg
        b, k, _, h, w = out["cls"].shape
        anchors = self.anchors((h, w), out["cls"].device).reshape(-1, 7)
        ground = self.ground_z(out["z_ref"]).reshape(b, -1) if "z_ref" in out else None
        cls_id = torch.arange(k, device=anchors.device).repeat_interleave(2 * h * w)
        scores = torch.sigmoid(out["cls"]).reshape(b, -1)
        box = out["box"].permute(0, 1, 2, 4, 5, 3).reshape(b, -1, 7)
        dirs = out["dir"].permute(0, 1, 2, 4, 5, 3).reshape(b, -1, 2).argmax(-1)
        results = []
        n = min(cfg.pre_nms, scores.shape[1])
        for i in range(b):
            s, idx = scores[i].topk(n)
            keep = s >= cfg.score_threshold
            s, idx = s[keep], idx[keep]
            anc = anchors[idx]
            if ground is not None:
                anc = torch.cat([anc[:, :2], ground[i, idx, None], anc[:, 3:]], 1)
            dec = decode_boxes(box[i, idx], anc)
            rot = torch.remainder(dec[:, 6] - math.pi / 4, math.pi)
            dec[:, 6] = rot + math.pi / 4 + math.pi * dirs[i, idx].float()
            results.append((dec, s, cls_id[idx]))
        return results
