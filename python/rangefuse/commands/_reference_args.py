"""Options shared by the commands that read a reference scan: which scan, and its grid's order."""

from __future__ import annotations

import argparse
from typing import Any, Dict, Optional


def add_reference_arguments(p: argparse.ArgumentParser) -> None:
    """``--scan``, ``--rows``, ``--columns``."""
    p.add_argument(
        "--scan",
        type=int,
        metavar="N",
        help="which scan of a multi-scan PTX/E57 (0-based; a file of several without it is an "
        "error that lists them)",
    )
    p.add_argument(
        "--rows",
        choices=("auto", "bottom-up", "top-down"),
        default="auto",
        help="order of the points along a scan column (default: read from the points)",
    )
    p.add_argument(
        "--columns",
        choices=("auto", "left-to-right", "right-to-left"),
        default="auto",
        help="order of the scan columns seen from the scanner (default: read from the points)",
    )


def reference_options(args: argparse.Namespace) -> Dict[str, Any]:
    """The keyword arguments of :func:`rangefuse.ptx.read_reference` the options give."""
    rows: Optional[bool] = None if args.rows == "auto" else args.rows == "bottom-up"
    cols: Optional[bool] = None if args.columns == "auto" else args.columns == "right-to-left"
    return {"scan": args.scan, "rows_bottom_up": rows, "columns_right_to_left": cols}
