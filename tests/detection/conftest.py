"""Shared fixtures of the detection tests: a tiny grid and config that train in seconds."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fast3d.detection import PRESETS, AugmentConfig, GridConfig  # noqa: E402
from fast3d.detection.config import RefinerConfig  # noqa: E402


def tiny_config(head: str = "center", epochs: int = 2, **train):
    grid = GridConfig(pillar_size=0.4, x_range=(0.0, 25.6), y_range=(-12.8, 12.8))
    base = PRESETS["quick"]
    det = replace(base.detector, head=head, grid=grid, pillar_channels=16, layer_nums=(1, 1),
                  layer_channels=(16, 32), upsample_channels=(16, 16), head_channels=16,
                  refiner=RefinerConfig())  # one stage; the second-stage tests add theirs
    aug = AugmentConfig(sample_counts=(4, 3, 3))
    return replace(base, detector=det, augment=aug, epochs=epochs, batch_size=4, **train)


@pytest.fixture(autouse=True)
def _threads():
    # tiny models: one thread avoids OpenMP barrier stalls on a shared 2-core machine (measured
    # 3-8x faster than two threads under load)
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
