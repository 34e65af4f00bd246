"""`rangefuse dump-config`: write a command's default settings, every key commented."""

from __future__ import annotations

import argparse
import sys

NAME = "dump-config"
HELP = "write the default settings of a command as commented TOML"
DESCRIPTION = """\
Write the default settings of a command (default: fuse) as TOML, each key preceded by a comment
saying what it does, its units and its allowed values. Edit the file and pass it back with
--config FILE; unknown keys and out-of-range values are refused with a message naming them.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "for_command",
        nargs="?",
        default="fuse",
        metavar="COMMAND",
        help="the command whose settings to write (default: fuse)",
    )
    p.add_argument("--out", metavar="FILE", help="write to FILE (atomically) instead of stdout")


def run(args: argparse.Namespace) -> int:
    from .. import config, fusion  # noqa: F401  (fusion registers its config)
    from ..errors import InvalidInputError
    from ..io import write_text_atomic

    known = config.registered()
    if args.for_command not in known:
        raise InvalidInputError(
            f"no settings for command {args.for_command!r} (known: {', '.join(sorted(known))})"
        )
    cfg = known[args.for_command]()
    if args.json:  # the defaults as one JSON object (the TOML's tables as nested objects)
        import json

        text = json.dumps(config.to_dict(cfg), indent=2) + "\n"
    else:
        text = config.dump_toml(cfg, title=f"rangefuse {args.for_command} settings (defaults)")
    if args.out:
        write_text_atomic(args.out, text)
    else:
        sys.stdout.write(text)
    return 0
