"""``fast3d calibrate``: fit a trained model's score calibration on labelled source frames (Sec. 3.1)."""

from __future__ import annotations

import argparse

from .torch_args import add_torch_arguments, apply_threads

HELP = ("calibrate a trained model's scores on held-out labelled source data, so that the 0.8 "
        "pseudo-label threshold (Sec. 3.1) means 80 %% hits")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, help="run folder written by 'fast3d train'")
    parser.add_argument("--data", required=True,
                        help="labelled dataset folder of the SOURCE domain, held out from training")
    parser.add_argument("--strict", action="store_true",
                        help="count a hit at the strict IoU set (0.7 / 0.5 / 0.5) instead of the "
                             "loose one (0.5 / 0.25 / 0.25)")
    parser.add_argument("--every", type=int, default=1, help="use every N-th frame (default 1)")
    add_torch_arguments(parser)


def run(args: argparse.Namespace) -> int:
    apply_threads(args)
    from ..detection import CalibrationConfig, DatasetSamples, calibrate_run
    from ..evaluation.waymo import STRICT_IOU

    cfg = CalibrationConfig()
    if args.strict:
        cfg = CalibrationConfig(iou=dict(STRICT_IOU))
    cal = calibrate_run(args.model, DatasetSamples(args.data, every=args.every), cfg,
                        device=args.device)
    for name, (h, n) in cal.counts.items():
        fit = cal.params.get(name)
        how = f"a {fit[0]:.3f}, b {fit[1]:+.3f}" if fit else "too few hits: scores unchanged"
        print(f"  {name}: {h} hits of {n} detections; {how}")
    print(f"fast3d calibrate: wrote {args.model}/calibration.json")
    return 0
