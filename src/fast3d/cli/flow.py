"""``fast3d flow``: scene flow of every frame of a dataset into a flow folder (Sec. 3.2).

Writes ``<out>/<sequence_id>/<frame_index:06d>.npz`` (format: :mod:`fast3d.flow.io`) with a
progress bar; frames already written are skipped, so an interrupted run resumes. The estimator
and its resolved config are saved as ``<out>/flow_config.json``.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

HELP = "estimate scene flow (world frame, ego motion removed) for whole sequences"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset folder")
    parser.add_argument("--out", required=True, help="flow folder to write")
    parser.add_argument("--estimator", default="icp", choices=["icp", "nn", "zero"],
                        help="icp: rigid clusters (ICP-Flow, default); nn: nearest neighbour; "
                             "zero: static world")
    parser.add_argument("--format", default="auto", help="dataset format (default: detect)")
    parser.add_argument("--sequences", nargs="+", help="only these sequence ids")
    parser.add_argument("--ground", choices=["local", "global", "none"],
                        help="ground removal (default: the estimator's, local RANSAC)")
    parser.add_argument("--backward", action="store_true",
                        help="also write backward flow (frame i towards i - 1) to "
                             "<out>/<sequence>/backward/")
    parser.add_argument("--workers", type=int, default=1, help="KD-tree query threads")
    parser.add_argument("--processes", type=int, default=1,
                        help="frames estimated in parallel processes (one core each; the same "
                             "files as one process; default 1)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _config(name: str, ground: str | None):
    from ..flow import ESTIMATORS, GROUND_PRESETS
    cfg = ESTIMATORS[name][1]()
    if ground is not None and hasattr(cfg, "ground"):
        cfg = replace(cfg, ground=GROUND_PRESETS[ground])
    return cfg


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..data import open_dataset
    from ..errors import ConfigError
    from ..flow import config_to_dict, make_estimator, open_flow_folder
    from ..flow.interface import write_flows
    from ..flow.io import write_config

    if args.processes < 1:
        raise ConfigError(f"--processes must be >= 1, got {args.processes}")
    ds = open_dataset(args.data, args.format)
    folder = open_flow_folder(args.out)
    cfg = _config(args.estimator, args.ground)
    info = {"estimator": args.estimator, "config": config_to_dict(cfg)}
    old = folder.config()
    if old is not None and (old.get("estimator"), old.get("config")) != tuple(info.values()):
        raise ConfigError(f"{folder.root}: holds flow of estimator {old.get('estimator')!r} with "
                          "another config; use a new --out folder")
    write_config(folder.root, info)
    estimator = make_estimator(args.estimator, cfg, workers=args.workers)
    ids = ds.sequence_ids()
    if args.sequences:
        unknown = sorted(set(args.sequences) - set(ids))
        if unknown:
            raise ConfigError(f"{args.data}: unknown sequence ids {unknown}")
        ids = [s for s in ids if s in set(args.sequences)]
    directions = ("forward", "backward") if args.backward else ("forward",)
    todo = []
    for sid in ids:
        seq = ds.sequence(sid)
        n = len(seq)
        for d in directions:
            valid = range(0, n - 1) if d == "forward" else range(1, n)
            missing = [i for i in valid if not folder.has(sid, i, d)]
            if missing:
                todo.append((seq, d, missing))
    total = sum(len(m) for _, _, m in todo)
    done_before = sum(len(range(0, len(ds.sequence(s)) - 1)) for s in ids) * len(directions) - total
    with tqdm(total=total, unit="frame", desc="flow", disable=args.no_progress) as bar:
        write_flows(folder, todo, estimator, args.processes, bar.update)
    print(f"flow: {total} frames written, {done_before} already present -> {folder.root}")
    return 0
