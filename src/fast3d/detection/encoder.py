"""Pillar feature net and BEV scatter (PointPillars), pure PyTorch.

Each point's decorated feature goes through a shared linear layer + batch norm + ReLU; a
``index_reduce(amax)`` pools the points of each pillar (10x faster than ``scatter_reduce`` on a
CPU, measured: 11 ms vs 104 ms for 25k points, 32 channels); ``index_put_`` places the pillar features
on a dense ``(B, C, ny, nx)`` bird's-eye-view canvas for the 2-D backbone, written in that layout.
"""

from __future__ import annotations

import warnings

import torch
from torch import nn

from .config import GridConfig
from .voxelize import Pillars, point_features_dim


class PillarEncoder(nn.Module):
    """Points -> pillar features -> BEV pseudo-image.

    Input: :class:`Pillars` (``M`` points, ``P`` pillars). Output: ``float (B, C, ny, nx)``.
    """

    def __init__(self, grid: GridConfig, channels: int):
        super().__init__()
        self.grid = grid
        self.channels = channels
        self.linear = nn.Linear(point_features_dim(grid), channels, bias=False)
        self.norm = nn.BatchNorm1d(channels, eps=1e-3)

    def forward(self, pillars: Pillars) -> torch.Tensor:
        ny, nx = self.grid.shape
        b, c = pillars.batch_size, self.channels
        x = pillars.features
        if x.shape[0] > 1 or not self.training:
            x = self.norm(self.linear(x))
        else:  # batch norm needs two values in training
            x = self.linear(x)
        x = torch.relu(x)  # (M, C), >= 0
        n_p = pillars.pillar_flat.shape[0]
        with warnings.catch_warnings():  # index_reduce is "beta" in torch 2.x
            warnings.simplefilter("ignore", UserWarning)
            pooled = x.new_zeros(n_p, c).index_reduce(0, pillars.point_pillar, x, "amax",
                                                      include_self=True)  # (P, C)
        # written straight into the (B, C, ny*nx) layout the backbone reads: the same values as
        # filling (B*ny*nx, C) and permuting, without the dense transposed copy (and its
        # gradient's) of the whole canvas. Measured (benchmarks/bench_train_step.py, quick
        # preset, 4 frames): 0-5 % of a training step's forward + backward, identical losses
        cells = ny * nx
        canvas = x.new_zeros(b, c, cells)
        canvas[pillars.pillar_flat // cells, :, pillars.pillar_flat % cells] = pooled
        return canvas.view(b, c, ny, nx)
