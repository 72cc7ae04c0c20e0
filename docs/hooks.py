"""MkDocs hook: adds the generated pages (``tools/docs_reference.py``) to the build, made from this tree's code."""

from __future__ import annotations

import importlib.util
import logging
import re
import sys
from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parent.parent
UNIT_TARGET = re.compile(r"Could not find cross-reference target '[A-Za-z]{1,3}(?:[ /^][A-Za-z0-9^]{1,4})*'$")
"""A docstring's "[lower, upper] [m]" reads in Markdown as a reference link to "m": a unit, not a missing target."""


class _UnitsAreNotReferences(logging.Filter):
    def filter(self, record):
        return not UNIT_TARGET.search(record.getMessage())


def _reference():
    if str(ROOT / "src") not in sys.path:
        sys.path.insert(0, str(ROOT / "src"))  # document this tree's sphcloth, not another installed one
    spec = importlib.util.spec_from_file_location("docs_reference", ROOT / "tools" / "docs_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def on_config(config):
    log = logging.getLogger("mkdocs.plugins.mkdocs_autorefs._internal.plugin")
    if not any(isinstance(f, _UnitsAreNotReferences) for f in log.filters):
        log.addFilter(_UnitsAreNotReferences())
    return config


def on_files(files, config):
    for uri, make in _reference().PAGES.items():
        files.append(File.generated(config, uri, content=make()))
    return files
