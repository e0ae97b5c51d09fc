"""``fast3d run``: the main job (simulate, train source, self-train, baselines, evaluate, report)."""

from __future__ import annotations

import argparse

from .torch_args import add_torch_arguments, apply_threads

HELP = "run the whole benchmark: source only, FAST3D self-training, baselines, report (resumable)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default="quick", choices=("quick", "full"),
                        help="quick: SO / FAST3D / FS in minutes on a CPU; full: every baseline "
                             "and ablation (default: quick)")
    parser.add_argument("--config", default=None,
                        help="YAML file whose keys override the preset named by its 'preset' key "
                             "(e.g. 'simulation: {source_train_sequences: 24}')")
    parser.add_argument("--out", default=None, help="run folder (default: runs/<preset>); an "
                        "existing one is resumed where it stopped")
    add_torch_arguments(parser)
    parser.add_argument("--workers", type=int, default=None,
                        help="processes for the simulation and the scene flow (the same files "
                             "as one process; default: the config's 'workers', 0 = one per core)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars (log lines only)")


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace
    from pathlib import Path

    from ..config_io import load_preset_file
    from ..self_training.config import PRESETS, RunConfig, get_preset
    from ..self_training.run import run_main

    apply_threads(args)
    cfg = get_preset(args.preset)
    if args.config:
        cfg = load_preset_file(args.config, RunConfig, PRESETS, args.preset)
    cfg = replace(cfg, device=args.device)
    if args.workers is not None:
        cfg = replace(cfg, workers=args.workers)
    out = Path(args.out) if args.out else Path("runs") / args.preset
    report = run_main(cfg, out, log=lambda m: print(m, flush=True), progress=not args.quiet)
    print(f"report written to {report}")
    return 0
