"""Sphinx configuration of gcdeform's documentation site (``make docs``).

The API reference is generated from ``gcdeform.__all__`` at every build (see
:func:`write_api_groups`): adding or removing a public name needs no edit here.
"""

import inspect
import logging
import os
import re
import sys
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # the checkout's gcdeform, installed or not

from sphinx.util import logging as sphinx_logging  # noqa: E402

import gcdeform  # noqa: E402

project = "gcdeform"
author = "gcdeform contributors"
copyright = "gcdeform contributors"
version = release = gcdeform.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_parser",
    "sphinx_click",
    "sphinx-mathjax-offline",  # MathJax 3 copied into _static/: the math renders without the network
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "README.md", "api/_groups.rst"]  # _groups.rst: included by api/index.rst
templates_path = ["_templates"]
smartquotes = False  # keep "--json" as typed (not an en dash), in the CLI reference and the guides

# --- Markdown guides
myst_enable_extensions = ["dollarmath", "amsmath", "deflist"]
myst_heading_anchors = 3  # [text](file.md#a-heading) links, as on a git host

# --- API reference
autosummary_generate = ["api/_groups.rst"]  # the stubs of the public names, in api/generated/
autosummary_imported_members = True
autodoc_default_options = {"members": True, "undoc-members": False}
autodoc_typehints = "none"  # the numpydoc sections say the types
numpydoc_show_class_members = False  # the class template lists the members (no autosummary stubs per method)
numpydoc_class_members_toctree = False
numpydoc_validation_checks = set()  # the docstrings' content is the code's business; the build checks their syntax

# Known-bad docstrings, in modules this branch must not edit (the public API is being rewritten there):
# their Sphinx/docutils warnings are dropped so that ``make docs`` (warnings are errors) stays green meanwhile.
# Each entry: (a substring of the warning's location, a substring of its message, where it comes from).
# TO EMPTY: as these docstrings are fixed, delete their lines; when the list is empty the filter is off.
# GCDEFORM_DOCS_ALL_WARNINGS=1 make docs shows what the list still hides. An entry with an empty message hides
# every warning of that docstring (the four pipeline functions, whose docstrings are being rewritten whole).
KNOWN_BAD_DOCSTRINGS: list = [
]

# --- HTML
html_theme = "furo"
html_title = f"gcdeform {release}"
html_static_path = []
html_show_sourcelink = False


API_GROUPS = [  # (title, description, test) in page order; a name goes to the first group whose test accepts it
    ("Pipeline: files in, result objects out",
     "The commands as functions: paths in, a result object out (its ``as_dict()`` is the command's JSON).",
     lambda obj: inspect.isfunction(obj) and obj.__module__.startswith("gcdeform.pipeline")),
    ("Math: arrays in, arrays out",
     "Coordinates, deformation, Jacobians and distortion, and the cage tools, on numpy arrays.",
     lambda obj: callable(obj) and not inspect.isclass(obj)),
    ("Result classes",
     "What the pipeline functions return.",
     lambda obj: inspect.isclass(obj) and not issubclass(obj, BaseException)
     and obj.__module__.startswith("gcdeform.pipeline")),
    ("Classes",
     "The tables that the coordinates' entry points precompute for a cage, and other classes.",
     lambda obj: inspect.isclass(obj) and not issubclass(obj, BaseException)),
    ("Errors",
     "Every error is a :class:`~gcdeform.GcdeformError`; its message is one line in the library's terms.",
     lambda obj: inspect.isclass(obj) and issubclass(obj, BaseException)),
    ("Other names", "", lambda obj: True),
]


def api_groups(names=None):
    """``[(title, description, [name, ...]), ...]``: ``gcdeform.__all__`` by kind, empty groups left out."""
    groups = [(title, text, []) for title, text, _ in API_GROUPS]
    for name in sorted(gcdeform.__all__ if names is None else names):
        obj = getattr(gcdeform, name)
        for (_, _, members), (_, _, test) in zip(groups, API_GROUPS, strict=True):
            if test(obj):
                members.append(name)
                break
    return [g for g in groups if g[2]]


def write_api_groups(path=HERE / "api" / "_groups.rst"):
    """Write the autosummary tables of the public API (included by api/index.rst), if they changed."""
    lines = [".. This file is written by docs/conf.py from gcdeform.__all__ at every build: do not edit.", "",
             ".. currentmodule:: gcdeform", ""]
    for title, text, members in api_groups():
        lines += [title, "-" * len(title), ""]
        if text:
            lines += [text, ""]
        lines += [".. autosummary::", "   :toctree: generated", "   :nosignatures:", ""]
        lines += [f"   {name}" for name in members]
        lines.append("")
    text = "\n".join(lines)
    if not path.exists() or path.read_text() != text:  # an unchanged file keeps Sphinx's incremental build
        path.write_text(text)


write_api_groups()


class _KnownBadDocstrings(logging.Filter):
    """Drops the warnings that KNOWN_BAD_DOCSTRINGS lists (before they are counted or raised)."""

    def filter(self, record):
        where, message = str(getattr(record, "location", "") or ""), record.getMessage()
        return not any(loc in where and part in message for loc, part, _ in KNOWN_BAD_DOCSTRINGS)


_RST_INLINE = re.compile(r"([\\*|`])|(?<=\w)_(?=\W|$)")


def _plain_help(app, ctx, lines):
    """click's help is plain text, and sphinx-click reads it as reStructuredText: escape the inline markup
    (``|x|``, ``poses/*.obj``, backquotes, ``name_``), not the lines it made (``.. option::``, ``| `` blocks)."""
    for k, line in enumerate(lines):
        if line.lstrip().startswith(".. "):
            continue
        body = line.lstrip()
        lead = line[:len(line) - len(body)]
        if body.startswith("| "):
            lead, body = lead + "| ", body[2:]
        lines[k] = lead + _RST_INLINE.sub(lambda m: "\\" + m.group(0), body)


def _numpydoc_warnings():
    """numpydoc reports a docstring it cannot read (an unknown section, which it then drops) as a Python
    UserWarning, which ``-W`` does not see: log it as a Sphinx warning instead."""
    logger = sphinx_logging.getLogger("numpydoc")
    show = warnings.showwarning

    def showwarning(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, UserWarning) and "numpydoc" in filename:
            logger.warning("numpydoc: %s", message, type="numpydoc")
        else:
            show(message, category, filename, lineno, file, line)

    warnings.showwarning = showwarning


def setup(app):
    _numpydoc_warnings()
    if KNOWN_BAD_DOCSTRINGS and not os.environ.get("GCDEFORM_DOCS_ALL_WARNINGS"):  # =1: see what the list hides
        for handler in logging.getLogger("sphinx").handlers:
            if isinstance(handler, sphinx_logging.WarningStreamHandler):
                handler.filters.insert(0, _KnownBadDocstrings())
    for event in ("description", "options", "arguments", "epilog"):
        app.connect(f"sphinx-click-process-{event}", _plain_help)
