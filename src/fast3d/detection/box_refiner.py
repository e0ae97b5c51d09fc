"""Second stage: point-based box refinement (the RoI stage of the paper's two-stage detectors).

Both detectors of Sec. 4.1, PointRCNN and PV-RCNN, refine each first-stage proposal from the
raw points around it; the built-in pillar detectors regress the box from a 0.64 m bird's-eye-view
cell instead, and their sizes stay at the class mean (measured: predicted vehicle length std
0.06 m against 0.45 m in the labels, even on the training frames and within 15 m, where the
points' extent correlates 0.95 with the length; ``benchmarks/results/detection.md``, session 16).
This stage gives them what the paper's detectors have:

1. :func:`roi_points`: the points inside each box enlarged by ``margin`` on every side, in the
   box's frame (along the heading, across it, up), at most ``points`` per box;
2. :class:`BoxRefiner`: a PointNet (shared MLP, masked max-pool) over them, with the box's log
   size relative to the class mean, its class, range and point count, regresses the residuals
   ``[du / d, dv / d, dz / h, log l'/l, log w'/w, log h'/h, dyaw]`` in the box's frame
   (``d`` the box's BEV diagonal; ``dyaw`` modulo pi, so the heading direction stays the first
   stage's);
3. training needs no first-stage output: :func:`jitter_proposals` perturbs the training labels
   the way first-stage boxes err (centre, class-mean size, yaw), so the stage trains beside the
   first one in the same loop and re-trains with it on pseudo-labels (Sec. 3.4).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from ..geometry import iou_bev, iou_pairs, point_indices_in_boxes
from .config import RefinerConfig

#: regression outputs per box
N_OUT = 7


def _hash(x: np.ndarray) -> np.ndarray:
    """splitmix64 of ``x (uint64)``: a fixed pseudo-random key per value."""
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def roi_points(points: torch.Tensor, boxes: torch.Tensor, margin: float, k: int,
               generator: torch.Generator | None = None, host_xyz: np.ndarray | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """The points of ``points (N, 3+)`` inside each of ``boxes (P, 7)`` enlarged by ``margin`` m
    on every side, in the box frame: ``(P, k, 3)`` coordinates and a ``(P, k)`` validity mask.
    A box with more than ``k`` points keeps a random ``k`` of them: each point gets a key
    hashed from its index and one draw of ``generator`` (else of torch's global generator), and
    the ``k`` lowest keys stay, so under a seeded ``generator`` a box's points do not depend on
    the other boxes.

    Which points lie in which box is found by the compiled, x-sorted sweep of
    :func:`fast3d.geometry.point_indices_in_boxes` on the CPU (measured on a 32,000-point front
    view with 33 boxes: 13 ms against 79 ms for the dense ``(P, N)`` test in torch); only the
    chosen points are moved into the box frame, on ``points``' device. ``host_xyz``: the same
    points' ``(N, 3)`` coordinates already on the CPU (a caller that needs them several times
    per cloud copies them once)."""
    p, dev = boxes.shape[0], points.device
    loc = points.new_zeros(p, k, 3)
    valid = torch.zeros(p, k, dtype=torch.bool, device=dev)
    if p == 0 or points.shape[0] == 0:
        return loc, valid
    if host_xyz is None:
        host_xyz = points[:, :3].detach().cpu().numpy()
    indptr, indices = point_indices_in_boxes(host_xyz, boxes.detach().cpu().double().numpy(), margin)
    counts = np.diff(indptr)
    box_of = np.repeat(np.arange(p), counts)
    seed = int(torch.randint(2 ** 62, (1,), generator=generator))
    order = np.lexsort((_hash(indices.astype(np.uint64) + np.uint64(seed)), box_of))
    rank = np.arange(len(indices)) - indptr[box_of]  # box_of[order] == box_of: sorted by box
    keep = rank < k
    idx = torch.as_tensor(indices[order][keep], device=dev)
    bi = torch.as_tensor(box_of[keep], device=dev)
    slot = torch.as_tensor(rank[keep], device=dev)
    b = boxes[bi]
    d = points[idx, :3] - b[:, :3]
    c, s = torch.cos(b[:, 6]), torch.sin(b[:, 6])
    loc[bi, slot] = torch.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], -1)
    valid[bi, slot] = True
    return loc, valid


def encode_targets(proposals: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """``(P, 7)`` residuals that take ``proposals (P, 7)`` to ``boxes (P, 7)`` (module doc)."""
    d = boxes[:, :3] - proposals[:, :3]
    c, s = torch.cos(proposals[:, 6]), torch.sin(proposals[:, 6])
    diag = torch.linalg.norm(proposals[:, 3:5], dim=1)
    du = (c * d[:, 0] + s * d[:, 1]) / diag
    dv = (-s * d[:, 0] + c * d[:, 1]) / diag
    dz = d[:, 2] / proposals[:, 5]
    size = torch.log(boxes[:, 3:6] / proposals[:, 3:6])
    dyaw = torch.remainder(boxes[:, 6] - proposals[:, 6] + math.pi / 2, math.pi) - math.pi / 2
    return torch.cat([du[:, None], dv[:, None], dz[:, None], size, dyaw[:, None]], 1)


def decode(proposals: torch.Tensor, res: torch.Tensor) -> torch.Tensor:
    """The boxes ``res (P, 7)`` residuals make of ``proposals (P, 7)`` (inverse of
    :func:`encode_targets`)."""
    c, s = torch.cos(proposals[:, 6]), torch.sin(proposals[:, 6])
    diag = torch.linalg.norm(proposals[:, 3:5], dim=1)
    du, dv = res[:, 0] * diag, res[:, 1] * diag
    x = proposals[:, 0] + c * du - s * dv
    y = proposals[:, 1] + s * du + c * dv
    z = proposals[:, 2] + res[:, 2] * proposals[:, 5]
    lwh = proposals[:, 3:6] * torch.exp(res[:, 3:6].clamp(-1.0, 1.0))
    yaw = proposals[:, 6] + res[:, 6]
    return torch.cat([x[:, None], y[:, None], z[:, None], lwh, yaw[:, None]], 1)


def jitter_proposals(boxes: np.ndarray, cls: np.ndarray, prior: np.ndarray, n: int,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` first-stage-like proposals per box of ``boxes (B, 7)`` with class indices ``cls``:
    the centre moved by N(0, 10 %) of the box's length / width along / across its heading and
    N(0, 10 %) of its height up, the yaw by N(0, 0.1 rad) (flipped by pi with probability 0.1),
    and the size either the class mean ``prior (C, 3)`` or the box's own, each times
    exp(N(0, 0.1)) (a first stage that predicts the class mean, or one that measures).
    Returns the proposals ``(B n, 7)`` and the index of their box ``(B n,)``."""
    idx = np.repeat(np.arange(len(boxes)), n)
    b = boxes[idx]
    m = len(b)
    yaw = b[:, 6]
    du = rng.normal(0, 0.1, m) * b[:, 3]
    dv = rng.normal(0, 0.1, m) * b[:, 4]
    out = b.copy()
    out[:, 0] += np.cos(yaw) * du - np.sin(yaw) * dv
    out[:, 1] += np.sin(yaw) * du + np.cos(yaw) * dv
    out[:, 2] += rng.normal(0, 0.1, m) * b[:, 5]
    base = np.where(rng.random(m)[:, None] < 0.5, prior[cls[idx]], b[:, 3:6])
    out[:, 3:6] = base * np.exp(rng.normal(0, 0.1, (m, 3)))
    out[:, 6] = yaw + rng.normal(0, 0.1, m) + np.where(rng.random(m) < 0.1, np.pi, 0.0)
    return out, idx


def background_proposals(points: np.ndarray, boxes: np.ndarray, cls: np.ndarray,
                         prior: np.ndarray, n: int, rng: np.random.Generator
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``n`` boxes of the class mean size of a random class of ``cls``, centred on random
    points of ``points (N, 3)`` with a random yaw, that overlap none of ``boxes (B, 7)`` in BEV:
    proposals without an object, for the IoU score (their target is 0). Returns the boxes
    ``(M, 7)`` and their class indices ``(M,)``, ``M <= n``."""
    if n == 0 or len(points) == 0 or len(cls) == 0:
        return np.zeros((0, 7)), np.zeros(0, np.int64)
    c = cls[rng.integers(0, len(cls), n)]
    out = np.empty((n, 7))
    out[:, :3] = points[rng.integers(0, len(points), n)]
    out[:, 2] += prior[c, 2] / 2 - 0.2  # the point near the box's lower part, not its top
    out[:, 3:6] = prior[c]
    out[:, 6] = rng.uniform(-np.pi, np.pi, n)
    free = iou_bev(out, boxes).max(1) == 0 if len(boxes) else np.ones(n, bool)
    return out[free], c[free].astype(np.int64)


class BoxRefiner(nn.Module):
    """Boxes and their points -> refined boxes (module doc). Class-conditioned, one network."""

    def __init__(self, cfg: RefinerConfig, num_classes: int):
        super().__init__()
        self.cfg = cfg
        self.num_classes = num_classes
        c = cfg.channels
        self.point_mlp = nn.Sequential(nn.Linear(6, c), nn.ReLU(inplace=True),
                                       nn.Linear(c, 2 * c), nn.ReLU(inplace=True))
        self.box_mlp = nn.Sequential(nn.Linear(2 * c + 5 + num_classes, 2 * c), nn.ReLU(inplace=True),
                                     nn.Linear(2 * c, 2 * c), nn.ReLU(inplace=True),
                                     nn.Linear(2 * c, N_OUT))
        nn.init.zeros_(self.box_mlp[-1].weight)  # starts as the identity: residuals 0
        nn.init.zeros_(self.box_mlp[-1].bias)
        self.iou_point_mlp = self.iou_mlp = None
        if cfg.iou_score:
            # its own point network: trained through the box branch's, the score cost 3.9 of
            # 82.8 % vehicles matched at IoU 0.7 (kitti-like val, session 17); reading that
            # one's features detached, it learned too little (correlation with the IoU 0.28
            # against 0.59 in tests/detection/test_box_refiner.py)
            self.iou_point_mlp = nn.Sequential(nn.Linear(6, c), nn.ReLU(inplace=True),
                                               nn.Linear(c, 2 * c), nn.ReLU(inplace=True))
            self.iou_mlp = nn.Sequential(nn.Linear(2 * c + 5 + num_classes, 2 * c),
                                         nn.ReLU(inplace=True), nn.Linear(2 * c, 1))

    def forward(self, points: torch.Tensor, boxes: torch.Tensor, cls: torch.Tensor,
                log_prior: torch.Tensor, generator: torch.Generator | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(P, 7)`` residuals of ``boxes (P, 7)`` (classes ``cls (P,)``) from one cloud's
        ``points (N, 3+)``, and ``(P,)`` whether a box has any point; ``log_prior (C, 3)`` the
        classes' log mean sizes."""
        (g,), has = self.features(points, boxes, cls, log_prior, generator)
        return self.box_mlp(g), has

    def features(self, points: torch.Tensor, boxes: torch.Tensor, cls: torch.Tensor,
                 log_prior: torch.Tensor, generator: torch.Generator | None = None,
                 branches: tuple[str, ...] = ("box",), host_xyz: np.ndarray | None = None
                 ) -> tuple[list[torch.Tensor], torch.Tensor]:
        """The per-box features of each of ``branches`` (``box``: the residuals' point network,
        ``score``: the IoU score's) from the same points, and whether a box has any point
        (``host_xyz``: see :func:`roi_points`)."""
        cfg = self.cfg
        loc, valid = roi_points(points, boxes, cfg.margin, cfg.points, generator, host_xyz)
        half = boxes[:, None, 3:6] / 2 + cfg.margin
        feat = torch.cat([loc, loc / half], -1)  # (P, K, 6)
        n = valid.sum(1, keepdim=True).to(feat.dtype)
        rng = torch.linalg.norm(boxes[:, :2], dim=1, keepdim=True)
        onehot = torch.nn.functional.one_hot(cls, self.num_classes).to(feat.dtype)
        box = torch.cat([torch.log(boxes[:, 3:6]) - log_prior[cls], torch.log1p(n) / 5.0,
                         rng / 50.0, onehot], 1)
        out = []
        for name in branches:
            f = (self.point_mlp if name == "box" else self.iou_point_mlp)(feat)
            f = torch.where(valid[..., None], f, torch.zeros_like(f)).amax(1)  # (P, 2C), >= 0
            out.append(torch.cat([f, box], 1))
        return out, valid.any(1)

    def loss(self, clouds: list[torch.Tensor], boxes: list[np.ndarray], cls: list[np.ndarray],
             prior: np.ndarray, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """Smooth-L1 residual loss (``box``) of jittered proposals of the training boxes (per
        cloud: ``boxes (B, 7)`` sensor frame, class indices ``cls (B,)``), and with
        ``iou_score`` the score's binary cross-entropy (``score``) on those and on object-free
        boxes, each summed and divided by the number of proposals with at least one point."""
        dev = clouds[0].device if clouds else torch.device("cpu")
        log_prior = torch.as_tensor(np.log(prior), dtype=torch.float32, device=dev)
        total, score, count = torch.zeros((), device=dev), torch.zeros((), device=dev), 0
        for pts, b, c in zip(clouds, boxes, cls):
            if not len(b):
                continue
            props, idx = jitter_proposals(b, c, prior, self.cfg.proposals, rng)
            props_t = torch.as_tensor(props, dtype=torch.float32, device=dev)
            target = encode_targets(props_t, torch.as_tensor(b[idx], dtype=torch.float32, device=dev))
            cls_t = torch.as_tensor(c[idx], dtype=torch.long, device=dev)
            scored = self.iou_mlp is not None
            host = pts[:, :3].detach().cpu().numpy()  # once per cloud, for both point lookups
            gs, has = self.features(pts, props_t, cls_t, log_prior,
                                    branches=("box", "score") if scored else ("box",),
                                    host_xyz=host)
            g = gs[0]
            if not bool(has.any()):
                continue
            res = self.box_mlp(g)
            err = torch.nn.functional.smooth_l1_loss(res[has], target[has], reduction="none",
                                                     beta=1.0 / 9.0)
            total = total + err.sum()
            if scored:
                # what the refined box is worth: its 3-D IoU with the object, PV-RCNN's target
                # (IoU - 0.25) / 0.5 clipped to [0, 1]; background proposals (nothing within
                # them) teach the score what no object looks like
                bg, bg_cls = background_proposals(host, b, c, prior, len(props), rng)
                (gb,), hb = self.features(pts, torch.as_tensor(bg, dtype=torch.float32, device=dev),
                                          torch.as_tensor(bg_cls, device=dev), log_prior,
                                          branches=("score",), host_xyz=host)
                refined = decode(props_t, res).detach()[has].double().cpu().numpy()
                iou = iou_pairs(refined, b[idx][has.cpu().numpy()], "3d")
                target_iou = np.concatenate([np.clip((iou - 0.25) / 0.5, 0.0, 1.0),
                                             np.zeros(int(hb.sum()))])
                logit = torch.cat([self.iou_mlp(gs[1][has])[:, 0], self.iou_mlp(gb[hb])[:, 0]])
                score = score + torch.nn.functional.binary_cross_entropy_with_logits(
                    logit, torch.as_tensor(target_iou, dtype=logit.dtype, device=dev),
                    reduction="sum")
            count += int(has.sum())
        out = {"box": total / max(count, 1)}
        if self.iou_mlp is not None:
            out["score"] = score / max(count, 1)
        return out

    @torch.no_grad()
    def refine(self, points: torch.Tensor, boxes: torch.Tensor, cls: torch.Tensor,
               log_prior: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``boxes (P, 7)`` refined from ``points``; boxes without a point are kept as they are.
        With ``iou_score``, also each refined box's predicted 3-D IoU target in [0, 1] (0 for a
        box without a point), else ``None``. Deterministic (a fixed generator picks the points
        of crowded boxes)."""
        if boxes.shape[0] == 0:
            return boxes, (None if self.iou_mlp is None else boxes.new_zeros(0))
        gen = torch.Generator().manual_seed(0)  # on the CPU, where roi_points draws its keys
        scored = self.iou_mlp is not None
        gs, has = self.features(points, boxes, cls, log_prior, gen,
                                branches=("box", "score") if scored else ("box",))
        out = torch.where(has[:, None], decode(boxes, self.box_mlp(gs[0])), boxes)
        if not scored:
            return out, None
        quality = torch.sigmoid(self.iou_mlp(gs[1])[:, 0])
        return out, torch.where(has, quality, torch.zeros_like(quality))
