"""``python -m rangefuse`` runs the command line."""

from __future__ import annotations

import subprocess
import sys


def test_python_dash_m_runs_the_cli():
    ok = subprocess.run([sys.executable, "-m", "rangefuse", "--help"], capture_output=True,
                        text=True, timeout=120, check=False)  # fmt: skip
    assert ok.returncode == 0 and "usage: rangefuse" in ok.stdout
    bad = subprocess.run([sys.executable, "-m", "rangefuse"], capture_output=True, text=True,
                         timeout=120, check=False)  # fmt: skip
    assert bad.returncode == 2 and "a command is required" in bad.stderr
