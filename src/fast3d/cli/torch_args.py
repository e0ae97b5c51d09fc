"""The ``--device`` / ``--threads`` options shared by the subcommands that run a built-in detector."""

from __future__ import annotations

import argparse


def add_torch_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--device auto|cpu|cuda`` and ``--threads N``."""
    parser.add_argument("--device", default="auto", help="auto (cuda if available), cpu or cuda")
    parser.add_argument("--threads", type=int,
                        help="CPU threads for torch (default: torch's choice, the core count; "
                             "1 is faster on a machine shared with other jobs)")


def apply_threads(args: argparse.Namespace) -> None:
    """Set torch's CPU thread count when ``--threads`` was given."""
    if args.threads:
        import torch
        torch.set_num_threads(args.threads)
