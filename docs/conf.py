"""Sphinx configuration of the rangefuse documentation.

Build it with ``python -m sphinx -W --keep-going docs build/html`` after installing the package
(``pip install -e '.[test]'``): the API pages are generated from the installed package's
docstrings, so the extension module must be built.
"""

from __future__ import annotations

import importlib.metadata

project = "rangefuse"
author = "The rangefuse developers"
copyright = "the rangefuse developers; MIT OR Apache-2.0"
try:
    release = importlib.metadata.version("rangefuse")
except importlib.metadata.PackageNotFoundError:  # building from a tree that is not installed
    release = "unknown"
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",  # NumPy-style docstrings
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]

exclude_patterns = ["build", "_build"]
root_doc = "index"

# Docstrings are NumPy style throughout (Parameters, Returns, Raises, Examples, Attributes).
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_ivar = True  # a dataclass's "Attributes" section must not repeat autodoc's fields
napoleon_use_rtype = False
# Parameter types stay text: a type such as "(width, depth, height)" or "ndarray, shape (N, 3)"
# names no object, and cross-referencing its words links them to unrelated attributes.
napoleon_use_param = False

autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the docstrings give every type, with shapes, dtypes and units
autodoc_default_options = {"members": True, "show-inheritance": True}
# The compiled core is private; the public modules wrap it.
autodoc_mock_imports: list[str] = []

html_theme = "alabaster"
html_title = f"rangefuse {release}"
html_static_path: list[str] = []


# Docstrings name objects by their public names (``rangefuse.fuse``, ``rangefuse.capture.X``);
# the API pages document each object once, where it is defined or re-exported by its package.
# A reference that finds no page under its own name is retried under the names the same Python
# object is documented by.
def _python_object(name: str):
    import importlib

    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        try:
            for attr in parts[i:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return None
        return obj
    return None


def _resolve_by_object(app, env, node, contnode):
    target = node.get("reftarget", "")
    if node.get("refdomain") != "py" or not target.startswith("rangefuse."):
        return None
    obj = _python_object(target)
    if obj is None:
        return None
    domain = env.get_domain("py")
    last = target.rsplit(".", 1)[-1]
    for name in sorted(domain.objects):
        if name != target and name.rsplit(".", 1)[-1] == last and _python_object(name) is obj:
            return domain.resolve_xref(
                env, node["refdoc"], app.builder, node["reftype"], name, node, contnode
            )
    return None


def _cli_reference_directive():
    """``.. rangefuse-cli::``: every command's description and options, from the parser itself
    (the one source of the command line's options, defaults and help)."""
    from docutils import nodes
    from docutils.parsers.rst import Directive

    class CliReference(Directive):
        has_content = False

        def run(self):
            import argparse

            import importlib

            from rangefuse.cli import COMMAND_MODULES, build_parser

            parser = build_parser()
            out = []
            actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
            for modname in COMMAND_MODULES:
                mod = importlib.import_module(modname)
                name, sub = mod.NAME, actions[0].choices[mod.NAME]
                section = nodes.section(ids=[f"cli-{name}"])
                section += nodes.title(text=f"rangefuse {name}")
                for para in getattr(mod, "DESCRIPTION", mod.HELP).strip().split("\n\n"):
                    section += nodes.paragraph(text=" ".join(para.split()))
                nested = [a for a in sub._actions if isinstance(a, argparse._SubParsersAction)]
                parsers = [(f"rangefuse {name}", sub)] + [
                    (f"rangefuse {name} {n}", s) for a in nested for n, s in a.choices.items()
                ]
                for _, sp in parsers:
                    text = sp.format_help()
                    section += nodes.literal_block(text, text)
                out.append(section)
            return out

    return CliReference


def setup(app):
    app.connect("missing-reference", _resolve_by_object)
    app.add_directive("rangefuse-cli", _cli_reference_directive())
