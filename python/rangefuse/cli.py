"""The `rangefuse` command line: one module per subcommand, registered in COMMAND_MODULES.

A subcommand module (``rangefuse/commands/<name>.py``) defines ``NAME`` (the word on the
command line), ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``; it imports
heavy dependencies inside ``run`` so that ``rangefuse --help`` stays fast. To add one, append its
module to :data:`COMMAND_MODULES`. Every command gets ``-q``, ``-v`` and ``--json``
(:func:`rangefuse.commands._output.common_options`) and ends with
:func:`~rangefuse.commands._output.emit_summary`; an option that sets a pipeline setting is a row
of an :class:`~rangefuse.commands._settings.Option` table, generated from the setting's own type,
choices, default and documentation.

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


EPILOG = """\
Each command's options: rangefuse COMMAND --help. Their settings, with every default and its
documentation: rangefuse dump-config COMMAND. The full reference is in the documentation
(Command line).
"""


def short_description(mod) -> str:
    """The first paragraph of a command's ``DESCRIPTION`` (its ``--help`` stays short; the whole
    text is on the documentation's Command line page)."""
    text = getattr(mod, "DESCRIPTION", mod.HELP).strip()
    first = text.split("\n\n", 1)[0]
    return first + ("\n\nMore: the documentation's Command line page." if first != text else "")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand."""
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="rangefuse",
        description="Fuse range-sensor data (Kinect, laser scanners) into one accurate surface.\n"
        "Run `rangefuse demo` first: it simulates a scene and runs the whole pipeline.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"rangefuse {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    subs = parser.add_subparsers(dest="command", metavar="COMMAND")
    from .commands._output import common_options

    common = common_options()
    for modname in COMMAND_MODULES:
        mod = importlib.import_module(modname)
        sp = subs.add_parser(
            mod.NAME,
            help=mod.HELP,
            description=short_description(mod),
            formatter_class=argparse.RawDescriptionHelpFormatter,
            parents=[common],
            conflict_handler="resolve",
        )
        mod.add_arguments(sp)
        sp.set_defaults(_run=mod.run)
    return parser


def _configure_logging(verbose: int) -> None:
    """-v: the rangefuse loggers' INFO messages on stderr; -vv: DEBUG too."""
    import logging

    if verbose <= 0:
        return
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("rangefuse: %(name)s: %(message)s"))
    log = logging.getLogger("rangefuse")
    log.addHandler(handler)
    log.setLevel(logging.INFO if verbose == 1 else logging.DEBUG)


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
    _configure_logging(getattr(args, "verbose", 0))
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
