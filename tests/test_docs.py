"""The documentation: the Sphinx site in docs/ builds without a warning, and the docstrings'
examples run.

The build is the whole site (every page and the API reference from the docstrings) with
warnings as errors, into a temporary directory. The examples are every ``>>>`` block in the
package's docstrings, run by doctest with the module's namespace; an example that cannot run
in a test (hardware, a download) is marked ``# doctest: +SKIP`` where it is written.
"""

from __future__ import annotations

import doctest
import importlib
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest
import rangefuse

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_docs_build_without_warnings(tmp_path):
    pytest.importorskip("sphinx")
    out = tmp_path / "html"
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         "-d", str(tmp_path / "doctrees"), str(DOCS), str(out)],
        capture_output=True, text=True, check=False, timeout=240,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-6000:]
    # Every workflow page and the API reference were written, with the figures they show.
    for page in ("index", "fuse", "segment", "coreg", "capture", "segmentation_model",
                 "api/fusion", "api/segmentation"):  # fmt: skip
        assert (out / f"{page}.html").stat().st_size > 2000, page
    assert "rangefuse.fusion.fuse" in (out / "api" / "fusion.html").read_text(encoding="utf-8")
    assert (out / "_images" / "terrain_sim.png").exists()


def _public_modules() -> list[str]:
    names = ["rangefuse"]
    for info in pkgutil.walk_packages(rangefuse.__path__, "rangefuse."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return sorted(names)


def _examples(module_name: str) -> list[doctest.DocTest]:
    """The docstring examples of the objects defined in ``module_name`` (doctest's finder
    leaves out what the module imports from elsewhere)."""
    module = importlib.import_module(module_name)
    return [t for t in doctest.DocTestFinder().find(module, module_name) if t.examples]


EXAMPLES = {name: _examples(name) for name in _public_modules()}


def test_the_docstring_examples_are_found():
    # The core wrappers carry runnable examples; a finder that sees none is broken.
    for name in ("rangefuse.geometry", "rangefuse.registration", "rangefuse.neighbors"):
        assert EXAMPLES[name], name


@pytest.mark.parametrize("module_name", sorted(n for n, t in EXAMPLES.items() if t))
def test_docstring_examples_run(module_name):
    failures: list[str] = []
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in EXAMPLES[module_name]:
        runner.run(test, out=failures.append)
    assert runner.summarize(verbose=False).failed == 0, "".join(failures)
