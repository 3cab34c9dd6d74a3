"""A Griffe extension for the documentation site (mkdocs.yml loads it): the package's docstrings
title their doctests ``Example:``, which Google style reads as an admonition of Markdown text;
this renames the heading to ``Examples:`` so the ``>>>`` lines are rendered as code."""

import re

import griffe

_EXAMPLE = re.compile(r"^(\s*)Example:\s*$", re.MULTILINE)


class DoctestExamples(griffe.Extension):
    """Rename every ``Example:`` section heading of a docstring to ``Examples:``."""

    def on_instance(self, *, obj, **kwargs) -> None:  # noqa: D102 -- Griffe's hook
        doc = obj.docstring
        if doc is not None and "Example:" in doc.value:
            doc.value = _EXAMPLE.sub(r"\1Examples:", doc.value)
