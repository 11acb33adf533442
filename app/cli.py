"""``floorlp``: the command line. Each subcommand lives in its own module, imported on use.

A command module provides ``configure_parser(parser)`` and ``main(args) -> int``. Errors reach the
user as one line on stderr and a non-zero exit, never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings
from collections.abc import Sequence

from .errors import FloorlpError

COMMANDS: dict[str, tuple[str, str]] = {
    "view": ("app.viewer", "open the browser labelling session (viser) on a scene"),
    "detect": ("app.detect", "find the floor of RGB-D frames or point clouds"),
    "segment": ("app.segment", "segment the objects standing on the floor"),
    "compare": ("app.compare", "compare floor detectors against ground truth"),
    "simulate": ("app.simulate", "ray cast synthetic indoor scenes with ground truth"),
    "bench": ("app.bench", "benchmark the LP solvers against Open3D segment_plane"),
    "register": ("app.register", "register two images by one LP (the registration paper)"),
    "compare-registration": ("app.register_compare", "reproduce the registration tables"),
    "track": ("app.track", "follow the floor through an RGB-D sequence"),
    "batch": ("app.batch", "run detection over many inputs (process pool or Dask)"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="floorlp", description=__doc__.splitlines()[0] if __doc__ else None)
    from . import __version__

    parser.add_argument("--version", action="version", version=f"floorlp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module_name, help_text) in COMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue
        command = sub.add_parser(name, help=help_text, description=help_text,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
        module.configure_parser(command)
        command.set_defaults(_main=module.main)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    warnings.simplefilter("default")
    try:
        return int(args._main(args) or 0)
    except FloorlpError as exc:
        print(f"floorlp {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"floorlp {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
