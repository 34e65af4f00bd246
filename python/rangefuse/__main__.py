"""``python -m rangefuse``: the ``rangefuse`` command, for environments without the script on
``PATH`` (a venv that is not activated, a wheel installed with ``--target``)."""

from __future__ import annotations

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
