"""``fast3d``: one entry point, one subcommand per job.

Each subcommand lives in its own module of this package, named in :data:`COMMANDS`, and provides

- ``HELP``: a one-line description,
- ``add_arguments(parser)``: its options,
- ``run(args) -> int``: parse-free work, calling the library; returns the exit status.

The CLI stays thin: it parses, calls the library, shows progress, and turns a
:class:`~fast3d.errors.Fast3DError` into one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from .. import __version__
from ..errors import Fast3DError

#: subcommand -> module (in this package) that implements it, in the order of the pipeline
COMMANDS: dict[str, str] = {
    "info": "fast3d.cli.info",
    "simulate": "fast3d.cli.simulate",
    "train": "fast3d.cli.train",
    "detect": "fast3d.cli.detect",
    "calibrate": "fast3d.cli.calibrate",
    "flow": "fast3d.cli.flow",
    "pseudo-label": "fast3d.cli.pseudo_label",
    "evaluate": "fast3d.cli.evaluate",
    "run": "fast3d.cli.run",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fast3d",
        description="Flow-aware self-training (FAST3D) for LiDAR 3D object detection: adapt a "
                    "detector to a new domain without labels.")
    parser.add_argument("--version", action="version", version=f"fast3d {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        if importlib.util.find_spec(module_name) is None:  # subcommand not part of this build
            continue
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 0
    try:
        return int(args._run(args) or 0)
    except Fast3DError as exc:
        print(f"fast3d {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fast3d {args.command}: interrupted (completed outputs are kept)", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
