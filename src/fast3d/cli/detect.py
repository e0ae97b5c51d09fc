"""``fast3d detect``: run a trained built-in detector over a dataset (optionally with Sec. 3.1's TTA)."""

from __future__ import annotations

import argparse

from ..errors import ConfigError
from .torch_args import add_torch_arguments, apply_threads
from .tta_args import add_tta_scaling_arguments, tta_scaling

HELP = "detect objects in every frame of a dataset with a trained model (optional 3-scale TTA)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, help="run folder written by 'fast3d train'")
    parser.add_argument("--data", required=True, help="dataset folder")
    parser.add_argument("--out", required=True,
                        help="folder for <sequence_id>.npz detection files (sensor frame)")
    parser.add_argument("--tta", action="store_true",
                        help="three-scale test-time augmentation (0.8, 1.0, 1.2), NMS merge, "
                             "keep score >= 0.8 (Sec. 3.1)")
    parser.add_argument("--tta-threshold", type=float, default=None,
                        help="score kept after TTA (default 0.8, Sec. 3.1)")
    add_tta_scaling_arguments(parser, "--tta")
    parser.add_argument("--sequences", nargs="+", help="only these sequence ids")
    parser.add_argument("--batch-size", type=int, default=4, help="frames per forward pass")
    add_torch_arguments(parser)
    parser.add_argument("--pcdet-pkl",
                        help="also write all detections as one OpenPCDet/ST3D pseudo-label pickle "
                             "(keys: the dataset's frame ids)")
    parser.add_argument("--overwrite", action="store_true", help="redo sequences already written")


def run(args: argparse.Namespace) -> int:
    import time
    from dataclasses import replace

    scaling = tta_scaling(args, "detect", "--tta", args.tta)
    if args.tta_threshold is not None and not args.tta:
        raise ConfigError("fast3d detect: --tta-threshold needs --tta")
    apply_threads(args)

    from tqdm import tqdm

    from ..artifacts import model_identity
    from ..data import open_dataset
    from ..detection import TTAConfig, load_detector
    from ..detection.infer import check_detection_folder, detect_dataset, detection_record

    tta = None
    if args.tta:
        tta = TTAConfig(**scaling)
        if args.tta_threshold is not None:
            tta = replace(tta, score_threshold=args.tta_threshold)
    settings = model_identity(args.model)
    ids = args.sequences or open_dataset(args.data).sequence_ids()
    # a folder of other settings is refused before the model is loaded
    check_detection_folder(args.out, ids, detection_record(tta, settings), args.overwrite)
    det = load_detector(args.model, device=args.device, batch_size=args.batch_size)
    bar = tqdm(desc="detect", unit="frame")
    t0 = time.perf_counter()
    paths = detect_dataset(det, args.data, args.out, tta=tta, sequences=args.sequences,
                           batch_size=args.batch_size, overwrite=args.overwrite,
                           progress=lambda sid, n: bar.update(n), settings=settings)
    bar.close()
    if args.pcdet_pkl:
        _write_pcdet(args.data, paths, args.pcdet_pkl)
    print(f"fast3d detect: {len(paths)} sequence files in {args.out} "
          f"({time.perf_counter() - t0:.0f} s)")
    return 0


def _write_pcdet(data, paths, out) -> None:
    from ..data import open_dataset
    from ..data.boxes_io import read_sequence_boxes
    from ..data.exports import pcdet_pseudo_labels, write_pcdet_pseudo_labels

    ds = open_dataset(data)
    labels: dict = {}
    for path in paths:
        sid, per_frame = read_sequence_boxes(path)
        seq = ds.sequence(sid)
        ids = [seq.frame(i).frame_id for i in range(len(per_frame))]
        labels.update(pcdet_pseudo_labels(per_frame, ids))
    write_pcdet_pseudo_labels(out, labels)
