"""The TTA options (``--tta-horizontal``, ``--tta-horizontal-classes``, ``--tta-merge``) shared
by the subcommands that run a built-in detector with three-scale TTA (not in the paper:
:attr:`fast3d.detection.TTAConfig.vertical`, :attr:`~fast3d.detection.TTAConfig.horizontal_classes`
and :attr:`~fast3d.detection.TTAConfig.merge`)."""

from __future__ import annotations

import argparse

from ..errors import ConfigError


def add_tta_scaling_arguments(parser: argparse.ArgumentParser, needs: str) -> None:
    """Add both options; ``needs`` names the option they only apply with (e.g. ``--tta``)."""
    parser.add_argument("--tta-horizontal", action="store_true",
                        help=f"with {needs}: TTA scales x and y only, keeping z and the boxes' "
                             "heights (not in the paper)")
    parser.add_argument("--tta-horizontal-classes", nargs="+", metavar="CLASS",
                        help=f"with {needs}: x-y TTA for these classes' boxes, uniform for the "
                             "others (two more forward passes; not in the paper)")
    parser.add_argument("--tta-merge", choices=("nms", "tightest"), default="nms",
                        help=f"with {needs}: how the scales' overlapping boxes merge: nms (the "
                             "paper's score-ranked NMS) or tightest (the smallest box holding "
                             "the object's points; not in the paper)")


def tta_scaling(args: argparse.Namespace, command: str, needs: str, given: bool) -> dict:
    """``{"vertical", "horizontal_classes", "merge"}`` of the options (classes as a sorted set),
    refusing them where ``needs`` was not ``given`` and refusing both scalings together."""
    merge = getattr(args, "tta_merge", "nms")
    if (args.tta_horizontal or args.tta_horizontal_classes or merge != "nms") and not given:
        flag = ("--tta-horizontal" if args.tta_horizontal else "--tta-horizontal-classes"
                if args.tta_horizontal_classes else "--tta-merge")
        raise ConfigError(f"fast3d {command}: {flag} needs {needs}")
    if args.tta_horizontal and args.tta_horizontal_classes:
        raise ConfigError(f"fast3d {command}: --tta-horizontal scales every class in x and y; "
                          "give it or --tta-horizontal-classes, not both")
    return {"vertical": not args.tta_horizontal,
            "horizontal_classes": tuple(sorted(set(args.tta_horizontal_classes or ()))),
            "merge": merge}
