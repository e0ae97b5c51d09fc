"""``fast3d train``: train a built-in detector on ground truth or pseudo-labels (Sec. 3.1, 4.1)."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from .torch_args import add_torch_arguments, apply_threads

HELP = "train a built-in 3-D detector (center or anchor head) on a dataset's labels or pseudo-labels"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset folder (any supported format)")
    parser.add_argument("--labels", help="folder of <sequence_id>.npz box files (e.g. pseudo-labels) "
                                         "used instead of the dataset's ground truth")
    parser.add_argument("--config", default="quick",
                        help="preset (quick, full) or a YAML file (keys override the preset named "
                             "by its 'preset' key, default quick)")
    parser.add_argument("--out", required=True, help="run folder (checkpoint, config.yaml, log)")
    parser.add_argument("--head", choices=("center", "anchor"), help="override the config's head")
    parser.add_argument("--epochs", type=int, help="override the config's epochs")
    parser.add_argument("--seed", type=int, help="override the config's seed")
    parser.add_argument("--every", type=int, default=1, help="use every N-th frame (default 1)")
    parser.add_argument("--init-from", metavar="RUN",
                        help="start from this trained run folder's model (fine-tuning), with a "
                             "fresh optimiser and schedule; its detector (architecture, anchors) "
                             "replaces the config's, the training settings stay the config's "
                             "(a second stage the config enables is the config's where it can "
                             "start from the model's: added to a model without one, or of the "
                             "same channels without losing the IoU score; else the model's)")
    add_torch_arguments(parser)
    parser.add_argument("--no-resume", action="store_true",
                        help="start afresh even if the run folder holds a checkpoint")


def run(args: argparse.Namespace) -> int:
    import time

    apply_threads(args)

    from ..errors import ConfigError
    from ..detection import DatasetSamples, load_config, train_detector, with_head
    from ..detection.calibration import FILE as CALIBRATION
    from ..detection.checkpoint import read_run_config
    from ..detection.train import fine_tuned_refiner

    cfg = load_config(args.config)
    if args.head:
        cfg = with_head(cfg, args.head)
    if args.init_from:
        detector = read_run_config(args.init_from).detector
        if args.head and args.head != detector.head:
            raise ConfigError(f"--head {args.head}: the --init-from model {args.init_from} has "
                              f"the {detector.head} head")
        detector = replace(detector, refiner=fine_tuned_refiner(detector.refiner,
                                                                cfg.detector.refiner))
        cfg = replace(cfg, detector=detector)
    if args.epochs is not None:
        if args.epochs < 1:
            raise ConfigError(f"--epochs must be >= 1, got {args.epochs}")
        cfg = replace(cfg, epochs=args.epochs)
    if args.seed is not None:
        cfg = replace(cfg, seed=args.seed)
    samples = DatasetSamples(args.data, args.labels, every=args.every)
    start = f", from {args.init_from}" if args.init_from else ""
    more = f" + {cfg.refiner_epochs} of the second stage alone" if cfg.refiner_epochs else ""
    print(f"fast3d train: {len(samples)} frames, head {cfg.detector.head}, {cfg.epochs} epochs"
          f"{more}{start} -> {args.out}")
    t0 = time.perf_counter()
    out = train_detector(samples, cfg, args.out, device=args.device, resume=not args.no_resume,
                         init_from=args.init_from)
    print(f"fast3d train: done in {time.perf_counter() - t0:.0f} s; model in {out}")
    if args.init_from and (Path(args.init_from) / CALIBRATION).is_file() \
            and not (Path(out) / CALIBRATION).is_file():
        print(f"fast3d train: {args.init_from}'s score calibration is not carried over; "
              f"fit one with fast3d calibrate --model {out} --data <labelled frames>")
    return 0
