"""``fast3d pseudo-label``: flow-aware pseudo-labels of a dataset (FAST3D, Sec. 3.1-3.3).

Thresholds the detections, tracks them with scene flow, refines the tracks, and writes every
stage per sequence (resumable); with ground truth, prints and writes the per-stage quality report.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import replace

from .tta_args import add_tta_scaling_arguments, tta_scaling

HELP = "flow-aware pseudo-labels (track, filter, correct, recover, complete) with a quality report"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset folder (any supported format)")
    parser.add_argument("--format", default="auto", help="dataset format (default: detect)")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--detections", help="folder of detection files of the sequences")
    src.add_argument("--model", help="training run folder of a built-in detector (three-scale TTA)")
    add_tta_scaling_arguments(parser, "--model")
    parser.add_argument("--detections-format", default="fast3d", choices=("fast3d", "ab3dmot"),
                        help="format of --detections: project .npz files, or AB3DMOT's KITTI "
                             "tracking files (default fast3d)")
    parser.add_argument("--flow", default="icp",
                        help="flow source: gt | icp | nn | zero | a flow folder (default icp)")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="parallel sequences (default: all cores)")
    parser.add_argument("--sequences", nargs="*", help="only these sequence ids")
    parser.add_argument("--config", default=None,
                        help="YAML file of pseudo-labelling settings over the paper's defaults, e.g. "
                             "'refinement: {size_top_k: 6}' (fields of fast3d.pseudo_labeling."
                             "PseudoLabelConfig: score_threshold, fov_deg, tracker, refinement)")
    parser.add_argument("--score-threshold", type=float, default=None,
                        help="detection confidence threshold (Sec. 3.1, default 0.8; overrides --config)")
    parser.add_argument("--fov", type=float, default=None,
                        help="half-angle field of view in degrees (Sec. 4.1, default 60; 180 = all; "
                             "overrides --config)")
    parser.add_argument("--smooth-window", type=float, default=None,
                        help="seconds: each box's centre from a line fitted to its track's "
                             "detections within +- this window (not in the paper; default 0, "
                             "off; 0.5 was measured; overrides --config)")
    parser.add_argument("--square-classes", nargs="*", default=None, metavar="CLASS",
                        help="classes whose pseudo-labels get a square footprint, length and "
                             "width both their mean (not in the paper; default Pedestrian, "
                             "whose heading is unreliable; none given: the paper's sizes; "
                             "overrides --config)")
    parser.add_argument("--export", nargs="*", default=[], choices=("kitti-tracking", "pcdet"),
                        help="also write KITTI tracking label files and/or the ST3D pickle")
    parser.add_argument("--no-report", action="store_true", help="skip the quality report")
    parser.add_argument("--device", default="cpu", help="device of --model (default cpu)")


def run(args: argparse.Namespace) -> int:
    from ..errors import ConfigError
    from ..pseudo_labeling import PseudoLabelConfig
    from ..pseudo_labeling.quality import quality_markdown
    from ..pseudo_labeling.report import write_quality_report
    from ..pseudo_labeling.runner import pseudo_label_dataset
    from ..pseudo_labeling.sources import DetectionSource

    if args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    scaling = tta_scaling(args, "pseudo-label", "--model", bool(args.model))
    cfg = PseudoLabelConfig()
    if args.config:
        from ..config_io import load_preset_file
        cfg = load_preset_file(args.config, PseudoLabelConfig, {"paper": cfg}, "paper")
    if args.score_threshold is not None:
        cfg = replace(cfg, score_threshold=args.score_threshold)
    if args.fov is not None:
        cfg = replace(cfg, fov_deg=None if args.fov >= 180 else args.fov)
    if args.smooth_window is not None:
        cfg = replace(cfg, refinement=replace(cfg.refinement, smooth_window=args.smooth_window))
    if args.square_classes is not None:
        square = tuple(args.square_classes)
        cfg = replace(cfg, refinement=replace(cfg.refinement, square_classes=square))
    # the tightest merge chooses only boxes the pseudo-labels' threshold keeps (with NMS the
    # field keeps its default, as folders written before it record)
    tight = scaling["merge"] == "tightest"
    dets = (DetectionSource(args.model, "model", args.device, tta_vertical=scaling["vertical"],
                            tta_horizontal_classes=scaling["horizontal_classes"],
                            tta_merge=scaling["merge"],
                            tta_min_score=cfg.score_threshold if tight else 0.8)
            if args.model else DetectionSource(args.detections, args.detections_format))

    def progress(summary: dict) -> None:
        b = summary["boxes"]
        print(f"  {summary['sequence_id']}: {summary['frames']} frames, "
              f"thresholded {b['thresholded']} -> final {b['completed']} boxes "
              f"({summary['seconds_track_refine']:.2f} s tracking+refinement)", flush=True)

    print(f"pseudo-labelling {args.data} -> {args.out} ({args.workers} workers)", flush=True)
    done = pseudo_label_dataset(args.data, dets, args.flow, args.out, cfg, workers=args.workers,
                                dataset_format=args.format, sequences=args.sequences,
                                progress=progress, exports=tuple(args.export))
    print(f"{len(done)} sequences processed (finished ones are skipped on re-runs)")
    if not args.no_report:
        rep = write_quality_report(args.out)
        if rep is None:
            print("no ground truth: quality report skipped")
        else:
            print(quality_markdown(rep))
            print(f"report: {args.out}/quality.md, {args.out}/quality.json")
    return 0
