"""What one training step of a built-in detector costs: its BEV scatter, its augmentation.

Times forward + backward of ``PillarDetector.loss`` (the training step without the optimiser)
on batches of 4 augmentation-free frames of a dataset, with the shipped pillar encoder and with
the canvas filled as ``(B*ny*nx, C)`` and then permuted to ``(B, C, ny, nx)`` (session 26's
encoder, the reference the test suite compares it with). The two alternate batch by batch, so
that load drifts hit both alike; the same seed gives both the same weights, and their losses
must agree to the bit.

With ``--augment`` it times the training augmentation of each frame instead (GT sampling with
the ground-aligned paste, flip, rotation, scaling, as ``train_detector`` draws them), with the
shipped ``inside_any`` (a numba loop) and with the broadcast ``(N, K, 3)`` NumPy version it
replaced, alternating frame by frame from the same random state; the augmented clouds must be
identical.

Usage::

    .venv/bin/python benchmarks/bench_train_step.py --data DIR --preset quick --head center \
        --threads 2 --steps 12
    .venv/bin/python benchmarks/bench_train_step.py --data DIR --augment --steps 64
    .venv/bin/python benchmarks/bench_train_step.py --data DIR --augment --epochs 2

``--augment --epochs N`` times whole ``train_detector`` epochs over every frame of ``DIR``
instead (N runs of one epoch per variant, alternating; the trained weights must be the same);
``--only shipped|broadcast`` runs one variant, so that the process holds only its allocations
(the broadcast version's large temporaries slow the other variant's epochs in the same process).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import time
import warnings
from pathlib import Path

import torch

import numpy as np

import fast3d.detection.augment as augment_module
from fast3d.detection import DatasetSamples, load_config, with_head
from fast3d.detection.augment import FrameGrounds, GTDatabase, augment, ground_function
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


def broadcast_inside_any(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``inside_any`` before session 28: float32 offsets of every point to every box (reference)."""
    d = points[:, None, :3] - boxes[None, :, :3].astype(np.float32)  # (N, K, 3)
    c, s = np.cos(boxes[:, 6]).astype(np.float32), np.sin(boxes[:, 6]).astype(np.float32)
    lx = d[..., 0] * c + d[..., 1] * s
    ly = -d[..., 0] * s + d[..., 1] * c
    half = (boxes[:, 3:6] / 2).astype(np.float32)
    return ((np.abs(lx) <= half[:, 0]) & (np.abs(ly) <= half[:, 1])
            & (np.abs(d[..., 2]) <= half[:, 2])).any(1)


def _load() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def print_times(heading: str, what: str, unit: str, times: dict[str, list[float]],
                scale: float = 1.0, digits: int = 3) -> None:
    """``heading`` with the machine's load, then a median / min table of ``times`` (seconds,
    shown times ``scale`` in ``unit``)."""
    print(f"{heading}; {_load()}")
    print(f"| {what} | median {unit} | min {unit} |")
    print("|---|---|---|")
    for name, ts in times.items():
        print(f"| {name} | {scale * statistics.median(ts):.{digits}f} | {scale * min(ts):.{digits}f} |")


def time_augmentation(samples, train_cfg) -> None:
    """Median time of one frame's augmentation with either ``inside_any``; identical clouds."""
    det, aug = train_cfg.detector, train_cfg.augment
    grounds = FrameGrounds(det) if aug.ground_aligned else None
    db = GTDatabase.build(samples, aug.min_points, ground_function(det) if grounds else None)
    shipped = augment_module.inside_any
    times: dict[str, list[float]] = {"shipped (numba)": [], "broadcast (before)": []}
    for i, (cloud, boxes) in enumerate(samples):
        g = grounds.for_frame(i, cloud) if grounds else None
        out = {}
        for name, fn in zip(times, (shipped, broadcast_inside_any)):
            augment_module.inside_any = fn
            rng = np.random.default_rng([0, i])
            t = time.perf_counter()
            out[name] = augment(cloud, boxes, aug, db, det.classes, rng, g)
            times[name].append(time.perf_counter() - t)
        augment_module.inside_any = shipped
        a, b = out.values()
        if not (np.array_equal(a[0], b[0]) and np.array_equal(a[1].boxes, b[1].boxes)):
            raise SystemExit(f"frame {i}: the augmented clouds differ")
    print_times(f"augmentation of {len(samples)} frames ({len(db)} database objects)",
                "inside_any", "ms / frame", times, 1e3, 1)
    med = [statistics.median(ts) for ts in times.values()]
    print(f"saved per batch of 4 frames: {4e3 * (med[1] - med[0]):.0f} ms; clouds identical")


def time_epochs(data: Path, train_cfg, runs: int, only: str | None = None) -> None:
    """Wall time of one ``train_detector`` epoch with either ``inside_any`` (or ``only`` one of
    them, so that a process holds just that one's allocations); identical weights."""
    import tempfile
    from dataclasses import replace

    from fast3d.detection import train_detector
    from fast3d.detection.checkpoint import load_checkpoint
    from fast3d.detection.train import weights_digest
    samples = list(DatasetSamples(data))
    cfg = replace(train_cfg, epochs=1, refiner_epochs=0)
    shipped = augment_module.inside_any
    times: dict[str, list[float]] = {"shipped (numba)": [], "broadcast (before)": []}
    digests = set()
    for _ in range(runs):
        for name, fn in zip(list(times), (shipped, broadcast_inside_any)):
            if only and not name.startswith(only):
                times.pop(name, None)
                continue
            augment_module.inside_any = fn
            with tempfile.TemporaryDirectory() as d:
                t = time.perf_counter()
                train_detector(samples, cfg, d, device="cpu", progress=False)
                times[name].append(time.perf_counter() - t)
                digests.add(weights_digest(load_checkpoint(Path(d))["model"]))
            augment_module.inside_any = shipped
    if len(digests) != 1:
        raise SystemExit("the trained weights differ")
    print(f"one epoch over {len(samples)} frames of {data}, {torch.get_num_threads()} threads; {_load()}")
    print("| inside_any | s / epoch (each run) |")
    print("|---|---|")
    for name, ts in times.items():
        print(f"| {name} | {' / '.join(f'{t:.1f}' for t in ts)} |")
    print(f"weights digest {digests.pop()}")
    if len(times) == 2:
        a, b = (statistics.median(ts) for ts in times.values())
        print(f"saved: {100 * (1 - a / b):.1f} % of an epoch; weights identical")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--head", default="center")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=12,
                    help="timed batches per variant (with --augment: frames)")
    ap.add_argument("--augment", action="store_true",
                    help="time the augmentation of a frame (inside_any) instead of a step")
    ap.add_argument("--epochs", type=int, default=0,
                    help="with --augment: time this many whole epochs per variant instead")
    ap.add_argument("--only", choices=("shipped", "broadcast"),
                    help="with --augment --epochs: time one variant only (one per process)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    train_cfg = with_head(load_config(args.preset), args.head)
    if args.augment and args.epochs:
        return time_epochs(args.data, train_cfg, args.epochs, args.only)
    cfg = train_cfg.detector
    n = args.steps if args.augment else 4 * (args.steps + 1)
    samples = [prepare_sample(f, b, cfg) for f, b in list(DatasetSamples(args.data, every=2))[:n]]
    if args.augment:
        return time_augmentation(samples, train_cfg)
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
    print_times(f"{args.preset} / {args.head}, {args.threads} threads, {len(times['shipped'])} "
                f"batches of 4 frames from {args.data}", "encoder canvas", "s / step", times)
    med = {n: statistics.median(ts) for n, ts in times.items()}
    print(f"saved per step: {med['permuted'] - med['shipped']:.3f} s "
          f"({100 * (1 - med['shipped'] / med['permuted']):.1f} % of the step); losses identical")


if __name__ == "__main__":
    main()
