"""Anchor-free center head (CenterPoint, one of the two vanilla detectors of Sec. 3.1).

Per class a heatmap of object centres; at each cell the offset, height, log size and yaw as
``(sin 2yaw, cos 2yaw)`` with 2 heading-direction logits (``yaw_encoding="double_angle"``; or
CenterPoint's ``(sin yaw, cos yaw)``). Decoding keeps 3x3 local maxima of the heatmaps
(CenterPoint's max-pool NMS), the ``pre_nms`` best, then a per-class rotated NMS.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..records import Boxes
from .config import DetectorConfig
from .losses import center_focal_loss
from .targets import center_targets, size_prior, yaw_decode

#: regression outputs and their channels (one shared regression branch, split in this order);
#: L1-regressed, in the order of :func:`center_targets`' ``target``
_REG = {"offset": 2, "z": 1, "size": 3, "rot": 2}
#: heading-direction logits (``yaw_encoding="double_angle"`` only), after ``_REG``
_DIR = {"dir": 2}


def _branch(cin: int, mid: int, cout: int, bias: float = 0.0) -> nn.Sequential:
    last = nn.Conv2d(mid, cout, 1)
    nn.init.constant_(last.bias, bias)
    return nn.Sequential(nn.Conv2d(cin, mid, 3, padding=1, bias=False), nn.BatchNorm2d(mid),
                         nn.ReLU(inplace=True), last)


class CenterHead(nn.Module):
    """``(B, C_in, H, W)`` -> dict of ``heatmap (B, K, H, W)`` logits and regression maps."""

    def __init__(self, cfg: DetectorConfig, in_channels: int):
        super().__init__()
        self.cfg = cfg
        m = cfg.head_channels
        self.shared = nn.Sequential(nn.Conv2d(in_channels, m, 3, padding=1, bias=False),
                                    nn.BatchNorm2d(m), nn.ReLU(inplace=True))
        self.heatmap = _branch(m, m, len(cfg.classes), bias=-2.19)  # prior 0.1 (CenterPoint)
        self.outputs = {**_REG, **(_DIR if cfg.yaw_encoding == "double_angle" else {})}
        # one branch (CPU cost) rather than CenterPoint's four
        self.reg = _branch(m, m, sum(self.outputs.values()))

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        x = self.shared(x)
        out = {"heatmap": self.heatmap(x)}
        out.update(zip(self.outputs, torch.split(self.reg(x), list(self.outputs.values()), 1)))
        return out

    def loss(self, out: dict[str, torch.Tensor], boxes: list[Boxes]) -> dict[str, torch.Tensor]:
        """Focal heatmap loss + ``regression_weight`` x L1 regression at the object centres and
        their neighbours (CenterPoint: 0.25, centres only) + ``direction_weight`` x heading
        direction cross entropy there."""
        t = center_targets(boxes, self.cfg, tuple(out["heatmap"].shape[-2:]))
        dev = out["heatmap"].device
        t = {k: v.to(dev) for k, v in t.items()}
        hm = center_focal_loss(out["heatmap"], t["heatmap"])
        reg = torch.cat([out[k] for k in _REG], 1)  # (B, 8, H, W)
        b, c = reg.shape[:2]
        reg = reg.view(b, c, -1).gather(2, t["index"][:, None].expand(-1, c, -1))  # (B, 8, K)
        reg = reg.permute(0, 2, 1)
        target = t["target"]
        if "z_ref" in out:  # height above the local ground (one map, or one per class)
            zmap = out["z_ref"]
            zr = zmap.view(b, zmap.shape[1], -1).gather(
                2, t["index"][:, None].expand(-1, zmap.shape[1], -1))  # (B, 1 | C, K)
            zr = zr[:, 0] if zmap.shape[1] == 1 else zr.gather(1, t["cls"][:, None])[:, 0]
            target = torch.cat([target[..., :2], target[..., 2:3] - zr[..., None], target[..., 3:]], -1)
        mask = t["mask"].float()[..., None]
        l1 = ((reg - target).abs() * mask).sum() / mask.sum().clamp_min(1.0)
        w = self.cfg.regression_weight
        losses = {"heatmap": hm, "regression": w * l1, "total": hm + w * l1}
        if "dir" in out:
            d = out["dir"].reshape(b, 2, -1).gather(2, t["index"][:, None].expand(-1, 2, -1))
            ce = F.cross_entropy(d, t["direction"], reduction="none")  # (B, K)
            ce = (ce * t["mask"].float()).sum() / t["mask"].sum().clamp_min(1)
            losses["direction"] = self.cfg.direction_weight * ce
            losses["total"] = losses["total"] + losses["direction"]
        return losses

    @torch.no_grad()
    def decode(self, out: dict[str, torch.Tensor]) -> list[tuple[torch.Tensor, ...]]:
        """Per frame ``(boxes (N, 7), scores (N,), class ids (N,))`` before rotated NMS."""
        cfg = self.cfg
        heat = torch.sigmoid(out["heatmap"])
        b, nc, h, w = heat.shape
        peaks = heat * (F.max_pool2d(heat, 3, stride=1, padding=1) == heat)
        res = cfg.grid.pillar_size * (cfg.grid.shape[1] / w)
        k = min(cfg.pre_nms, nc * h * w)
        scores, idx = peaks.view(b, -1).topk(k)
        cls = idx // (h * w)
        cell = idx % (h * w)
        iy, ix = (cell // w).float(), (cell % w).float()
        prior = torch.as_tensor(size_prior(cfg), dtype=heat.dtype, device=heat.device)  # (C, 3)
        results = []
        for i in range(b):
            def at(name):
                m = out[name][i].view(out[name].shape[1], -1)
                return m[:, cell[i]]
            off, z, size, rot = at("offset"), at("z"), at("size"), at("rot")
            if "z_ref" in out:
                zr = at("z_ref")  # (1 | C, N)
                z = z + (zr if zr.shape[0] == 1 else zr.gather(0, cls[i][None]))
            x = cfg.grid.x_range[0] + (ix[i] + off[0]) * res
            y = cfg.grid.y_range[0] + (iy[i] + off[1]) * res
            lwh = torch.exp(size.clamp(max=4)).T * prior[cls[i]]
            dirs = at("dir").argmax(0) if "dir" in out else torch.zeros_like(rot[0], dtype=torch.long)
            yaw = yaw_decode(rot.T, dirs, cfg.yaw_encoding)
            boxes = torch.cat([x[:, None], y[:, None], z.T, lwh, yaw[:, None]], 1)
            keep = scores[i] >= cfg.score_threshold
            results.append((boxes[keep], scores[i][keep], cls[i][keep]))
        return results
