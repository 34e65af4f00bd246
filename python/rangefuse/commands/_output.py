"""What every command shares on its output: the -q/-v/--json options, and how it ends on stdout
(a few lines for a person, or with ``--json`` one JSON object)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Callable, Mapping, Optional


def common_options() -> argparse.ArgumentParser:
    """The options every command takes (added to each command's parser as a parent).

    ``-q/--quiet``: no progress bar, no summary; ``-v/--verbose``: the log messages of the
    stages too (``-vv``: their debug messages); ``--json``: the summary on stdout as one JSON
    object (the command's report: inputs, parameters, timings, results, trust, warnings).
    A command that defines one of these itself keeps its own (the parsers resolve conflicts).
    """
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("output")
    g.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no summary")
    g.add_argument(
        "-v", "--verbose", action="count", default=0, help="log each stage's messages (-vv: more)"
    )
    g.add_argument(
        "--json", action="store_true", help="print the summary as one JSON object on stdout"
    )
    return common


def emit_summary(
    args: argparse.Namespace,
    report: Any,
    text: Callable[[], None],
    out: Optional[Path] = None,
) -> None:
    """Print the command's summary.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options (``json``, ``quiet``).
    report : rangefuse.report.Report or mapping
        The command's report; with ``--json`` it is printed (as ``report.json`` holds it, plus
        ``"outputs"``, the output directory), whatever ``--quiet`` says.
    text : callable
        Prints the person-readable summary (skipped with ``--quiet`` or ``--json``).
    out : pathlib.Path, optional
        The output directory.
    """
    from ..report import to_jsonable

    if getattr(args, "json", False):
        data = dict(report) if isinstance(report, Mapping) else report.to_dict()
        if out is not None:
            data["outputs"] = str(out)
        sys.stdout.write(json.dumps(to_jsonable(data), indent=2, allow_nan=False) + "\n")
    elif not getattr(args, "quiet", False):
        text()
