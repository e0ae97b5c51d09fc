"""What one training step of a built-in detector costs, and the share of its BEV scatter.

Times forward + backward of ``PillarDetector.loss`` (the training step without the optimiser)
on batches of 4 augmentation-free frames of a dataset, with the shipped pillar encoder and with
the canvas filled as ``(B*ny*nx, C)`` and then permuted to ``(B, C, ny, nx)`` (session 26's
encoder, the reference the test suite compares it with). The two alternate batch by batch, so
that load drifts hit both alike; the same seed gives both the same weights, and their losses
must agree to the bit.

Usage::

    .venv/bin/python benchmarks/bench_train_step.py --data DIR --preset quick --head center \
        --threads 2 --steps 12
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import time
import warnings
from pathlib import Path

import torch

from fast3d.detection import DatasetSamples, load_config, with_head
from fast3d.detection.encoder import PillarEncoder
from fast3d.detection.model import PillarDetector
from fast3d.detection.train import prepare_sample, resolve_anchors
from fast3d.detection.voxelize import crop_boxes, crop_points


def permuted_scatter(self: PillarEncoder, pillars) -> torch.Tensor:
    """The encoder's forward with the canvas filled channels-last, then permuted (reference)."""
    ny, nx = self.grid.shape
    x = torch.relu(self.norm(self.linear(pillars.features)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        pooled = x.new_zeros(pillars.pillar_flat.shape[0], self.channels).index_reduce(
            0, pillars.point_pillar, x, "amax", include_self=True)
    canvas = x.new_zeros(pillars.batch_size * ny * nx, self.channels)
    canvas = canvas.index_put((pillars.pillar_flat,), pooled)
    return canvas.view(pillars.batch_size, ny, nx, self.channels).permute(0, 3, 1, 2).contiguous()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--head", default="center")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=12, help="timed batches per variant")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = with_head(load_config(args.preset), args.head).detector
    samples = [prepare_sample(f, b, cfg) for f, b in
               list(DatasetSamples(args.data, every=2))[:4 * (args.steps + 1)]]
    cfg = resolve_anchors(cfg, [b for _, b in samples], None)
    grid = cfg.grid
    batches = [([crop_points(c, grid, None) for c, _ in samples[i:i + 4]],
                [crop_boxes(b, grid, None) for _, b in samples[i:i + 4]])
               for i in range(0, len(samples) - 3, 4)]
    models = {}
    for name in ("shipped", "permuted"):
        torch.manual_seed(0)
        models[name] = PillarDetector(cfg).train()
    models["permuted"].encoder.forward = permuted_scatter.__get__(models["permuted"].encoder)
    times = {name: [] for name in models}
    for k, (clouds, boxes) in enumerate(batches):
        losses = {}
        for name, model in models.items():
            torch.manual_seed(k)
            t = time.perf_counter()
            loss = model.loss(clouds, boxes)["total"]
            loss.backward()
            if k:  # the first batch warms up
                times[name].append(time.perf_counter() - t)
            model.zero_grad(set_to_none=True)
            losses[name] = float(loss.detach())
        if losses["shipped"] != losses["permuted"]:
            raise SystemExit(f"batch {k}: losses differ ({losses})")
    load = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print(f"{args.preset} / {args.head}, {args.threads} threads, {len(times['shipped'])} batches "
          f"of 4 frames from {args.data}; {load}")
    print("| encoder canvas | median s / step | min s / step |")
    print("|---|---|---|")
    for name, ts in times.items():
        print(f"| {name} | {statistics.median(ts):.3f} | {min(ts):.3f} |")
    med = {n: statistics.median(ts) for n, ts in times.items()}
    print(f"saved per step: {med['permuted'] - med['shipped']:.3f} s "
          f"({100 * (1 - med['shipped'] / med['permuted']):.1f} % of the step); losses identical")


if __name__ == "__main__":
    main()
