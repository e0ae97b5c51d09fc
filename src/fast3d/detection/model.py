"""The built-in detector network: pillars -> BEV backbone -> center or anchor head (Sec. 3.1).

:class:`PillarDetector` is one readable module shared by both detectors; :data:`HEADS` is the one
table from the config's ``head`` name to its implementation.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..errors import ConfigError
from ..geometry import nms_bev, wrap_yaw
from ..records import Boxes
from .anchor_head import AnchorHead
from .backbone import BEVBackbone
from .box_refiner import BoxRefiner
from .center_head import CenterHead
from .config import DetectorConfig
from .encoder import PillarEncoder
from .voxelize import ground_height_map, pillarize

#: config ``head`` -> head module
HEADS: dict[str, type[nn.Module]] = {"center": CenterHead, "anchor": AnchorHead}


def check_config(cfg: DetectorConfig) -> None:
    """Raise :class:`ConfigError` for configs the network cannot be built from."""
    ny, nx = cfg.grid.shape
    total = int(np.prod(cfg.layer_strides))
    if ny % total or nx % total:
        raise ConfigError(f"detector: grid {ny}x{nx} pillars is not divisible by the backbone's "
                          f"total stride {total}; adjust x_range/y_range/pillar_size")
    if cfg.head not in HEADS:
        raise ConfigError(f"detector: unknown head {cfg.head!r}; known: {sorted(HEADS)}")
    if cfg.grid.pillar_size <= 0:
        raise ConfigError("detector: pillar_size must be > 0")
    if cfg.ground_method not in ("min", "flat_mean"):
        raise ConfigError(f"detector: ground_method must be 'min' or 'flat_mean', got "
                          f"{cfg.ground_method!r}")
    if cfg.head == "anchor" and cfg.anchor_ground and not cfg.z_reference:
        raise ConfigError("detector: anchor_ground: true needs z_reference: true (the ground map "
                          "the anchors stand on); set anchor_ground: false for fixed anchor heights")
    if not cfg.grid.absolute_z and not cfg.grid.height_feature:
        raise ConfigError("detector: absolute_z: false needs height_feature: true (no input "
                          "would tell the network how high a point is)")


class PillarDetector(nn.Module):
    """Cropped clouds (list of ``float32 (N_b, 3|4)``) -> head outputs."""

    def __init__(self, cfg: DetectorConfig):
        super().__init__()
        check_config(cfg)
        self.cfg = cfg
        self.encoder = PillarEncoder(cfg.grid, cfg.pillar_channels)
        self.backbone = BEVBackbone(cfg, cfg.pillar_channels)
        self.head = HEADS[cfg.head](cfg, self.backbone.out_channels)
        self.refiner = BoxRefiner(cfg.refiner, len(cfg.classes)) if cfg.refiner.enabled else None

    def forward(self, clouds: list[np.ndarray]) -> dict[str, torch.Tensor]:
        dev = next(self.parameters()).device
        pillars = pillarize(clouds, self.cfg.grid, dev)
        out = self.head(self.backbone(self.encoder(pillars)))
        if self.cfg.z_reference and (self.cfg.head == "center" or self.cfg.anchor_ground):
            out["z_ref"] = self.ground_reference(pillars)
        return out

    def ground_reference(self, pillars) -> torch.Tensor:
        """``(B, 1 | C, H, W)`` the head's local ground: one map, or one per class when
        ``ground_min_classes`` keeps some classes on the window minimum."""
        c, stride = self.cfg, self.backbone.stride
        main = ground_height_map(pillars, c.grid, stride, c.ground_window, c.ground_method,
                                 c.ground_band, c.ground_flat)
        if not c.ground_min_classes or c.ground_method == "min":
            return main
        low = ground_height_map(pillars, c.grid, stride, c.grid.height_window, "min")
        return torch.cat([low if name in c.ground_min_classes else main for name in c.classes], 1)

    def loss(self, clouds: list[np.ndarray], boxes: list[Boxes],
             first_stage: bool = True) -> dict[str, torch.Tensor]:
        """Training losses of a batch (``boxes`` in the clouds' frame, cropped to the grid); with
        the second stage, its ``refine`` loss (and with the IoU score ``refine_score``) is
        added to the total (``first_stage=False``: only those, the first stage is not run)."""
        dev = next(self.parameters()).device
        losses = (self.head.loss(self(clouds), boxes) if first_stage
                  else {"total": torch.zeros((), device=dev)})
        if self.refiner is not None:
            lut = {c: i for i, c in enumerate(self.cfg.classes)}
            keep = [np.isin(b.classes, self.cfg.classes) for b in boxes]
            rng = np.random.default_rng(int(torch.randint(2 ** 31 - 1, (1,))))
            ref = self.refiner.loss(
                [torch.as_tensor(c[:, :3], dtype=torch.float32, device=dev) for c in clouds],
                [b.boxes[k] for b, k in zip(boxes, keep)],
                [np.array([lut[n] for n in b.classes[k]], dtype=np.int64) for b, k in zip(boxes, keep)],
                self._prior(), rng)
            for key, name in (("box", "refine"), ("score", "refine_score")):
                if key in ref:
                    losses[name] = self.cfg.refiner.weight * ref[key]
                    losses["total"] = losses["total"] + losses[name]
        return losses

    def _prior(self) -> np.ndarray:
        """``(C, 3)`` the classes' mean sizes (the resolved ``anchor_sizes``)."""
        if self.cfg.anchor_sizes is None:
            raise ConfigError("detector: the box refiner needs anchor_sizes (train fills them "
                              "in from the labels' mean sizes)")
        return np.asarray(self.cfg.anchor_sizes, np.float64).reshape(len(self.cfg.classes), 3)

    def fuse_for_inference(self) -> "PillarDetector":
        """Fold every batch norm that follows a convolution into it (eval mode; same outputs)."""
        from torch.nn.utils.fusion import fuse_conv_bn_eval
        self.eval()
        for seq in self.modules():
            if not isinstance(seq, nn.Sequential):
                continue
            for i in range(len(seq) - 1):
                conv, bn = seq[i], seq[i + 1]
                if isinstance(conv, (nn.Conv2d, nn.ConvTranspose2d)) and isinstance(bn, nn.BatchNorm2d):
                    seq[i] = fuse_conv_bn_eval(conv, bn, transpose=isinstance(conv, nn.ConvTranspose2d))
                    seq[i + 1] = nn.Identity()
        return self

    @torch.inference_mode()
    def predict(self, clouds: list[np.ndarray]) -> list[Boxes]:
        """Detections of each cloud (sensor frame), after per-class rotated BEV NMS."""
        out = []
        dev = next(self.parameters()).device
        if self.refiner is not None:
            log_prior = torch.as_tensor(np.log(self._prior()), dtype=torch.float32, device=dev)
        for i, (boxes, scores, cls) in enumerate(self.head.decode(self(clouds))):
            b = boxes.double().cpu().numpy()
            s = scores.float().cpu().numpy()
            c = cls.cpu().numpy()
            b[:, 3:6] = np.maximum(b[:, 3:6], 1e-2)
            b[:, 6] = wrap_yaw(b[:, 6])
            names = np.asarray(self.cfg.classes)[c] if len(c) else np.zeros(0, "<U10")
            keep = nms_bev(b, s, self.cfg.nms_iou, classes=names, max_out=self.cfg.max_detections)
            b = b[keep]
            sel = np.isin(names[keep], self.cfg.refiner.classes) if self.refiner is not None else []
            sk = np.clip(s[keep], 0, 1)
            if np.any(sel):
                pts = torch.as_tensor(clouds[i][:, :3], dtype=torch.float32, device=dev)
                ref, quality = self.refiner.refine(
                    pts, torch.as_tensor(b[sel], dtype=torch.float32, device=dev),
                    torch.as_tensor(c[keep][sel], device=dev), log_prior)
                ref = ref.double().cpu().numpy()
                ref[:, 3:6] = np.maximum(ref[:, 3:6], 1e-2)
                ref[:, 6] = wrap_yaw(ref[:, 6])
                moved = np.isin(names[keep][sel], self.cfg.refiner.center_only)
                ref[moved, 3:7] = b[sel][moved, 3:7]  # RefinerConfig.center_only
                b = b.copy()
                b[sel] = ref
                if quality is not None:  # RefinerConfig.iou_score (of a whole refined box)
                    q = np.sqrt(sk[sel] * quality.double().cpu().numpy())
                    sk[sel] = np.where(moved, sk[sel], q)
            out.append(Boxes(b, names[keep], sk, frame="sensor"))
        return out
