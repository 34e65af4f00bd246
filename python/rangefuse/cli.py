"""The `rangefuse` command line: one module per subcommand, registered in COMMAND_MODULES.

A subcommand module (``rangefuse/commands/<name>.py``) defines ``NAME`` (the word on the
command line), ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``; it imports
heavy dependencies inside ``run`` so that ``rangefuse --help`` stays fast. To add one, append its
module to :data:`COMMAND_MODULES`.

Errors exit with one line on stderr (``rangefuse: error: ...``) and a non-zero code: 2 for bad
input or usage, 3 for an alignment that cannot be trusted, 1 for other rangefuse errors, 130 on
Ctrl-C, 70 for an unexpected internal error (``--debug`` shows its traceback).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings
from typing import List, Optional, Sequence

#: The subcommand modules, in the order ``--help`` lists them.
COMMAND_MODULES: List[str] = [
    "rangefuse.commands.demo",
    "rangefuse.commands.fuse",
    "rangefuse.commands.coreg",
    "rangefuse.commands.evaluate",
    "rangefuse.commands.capture",
    "rangefuse.commands.segment",
    "rangefuse.commands.survey",
    "rangefuse.commands.dump_config",
]

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_UNTRUSTED, EXIT_INTERNAL = 0, 1, 2, 3, 70


class _FullHelp(argparse.Action):
    """``--help`` at the top level: the overview, then every subcommand's options."""

    def __init__(
        self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None
    ):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        parts = [parser.format_help()]
        for name, sub in getattr(parser, "_rangefuse_subparsers", {}).items():
            parts.append("\n" + "=" * 78 + f"\nrangefuse {name}\n" + "=" * 78 + "\n")
            parts.append(sub.format_help())
        sys.stdout.write("".join(parts))
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand."""
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="rangefuse",
        description="Fuse range-sensor data (Kinect, laser scanners) into one accurate surface.\n"
        "Run `rangefuse demo` first: it simulates a scene and runs the whole pipeline.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        add_help=False,
    )
    parser.add_argument(
        "-h", "--help", action=_FullHelp, help="show this help (every command's options) and exit"
    )
    parser.add_argument("--version", action="version", version=f"rangefuse {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    subs = parser.add_subparsers(dest="command", metavar="COMMAND")
    parser._rangefuse_subparsers = {}  # type: ignore[attr-defined]
    for modname in COMMAND_MODULES:
        mod = importlib.import_module(modname)
        sp = subs.add_parser(
            mod.NAME,
            help=mod.HELP,
            description=getattr(mod, "DESCRIPTION", mod.HELP),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        mod.add_arguments(sp)
        sp.set_defaults(_run=mod.run)
        parser._rangefuse_subparsers[mod.NAME] = sp  # type: ignore[attr-defined]
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    sys.stderr.write(f"rangefuse: warning: {message}\n")


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the command line; returns the exit code (see the module docstring)."""
    from .errors import InvalidInputError, RangefuseError, RegistrationError

    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_run", None) is None:
        parser.print_usage(sys.stderr)
        sys.stderr.write("rangefuse: error: a command is required (see rangefuse --help)\n")
        return EXIT_USAGE
    old = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        sys.stderr.write("rangefuse: interrupted\n")
        return 130
    except (RangefuseError, OSError) as exc:
        if args.debug:
            raise
        # The whole message: a hint may follow on further lines (the udev rule of `capture`).
        msg = str(exc).rstrip("\n") if str(exc) else type(exc).__name__
        if isinstance(exc, OSError) and getattr(exc, "filename", None):
            msg = f"{exc.filename}: {exc.strerror}"
        sys.stderr.write(f"rangefuse: error: {msg}\n")
        if isinstance(exc, RegistrationError):
            return EXIT_UNTRUSTED
        return EXIT_USAGE if isinstance(exc, (InvalidInputError, TypeError)) else EXIT_ERROR
    except Exception as exc:
        if args.debug:
            raise
        sys.stderr.write(
            f"rangefuse: internal error: {type(exc).__name__}: {exc} (rerun with --debug)\n"
        )
        return EXIT_INTERNAL
    finally:
        warnings.showwarning = old


if __name__ == "__main__":
    sys.exit(main())
