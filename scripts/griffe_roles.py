"""A Griffe extension for the documentation site (mkdocs.yml loads it): the package's docstrings
name other objects with Sphinx roles (``:class:`Lane```, ``:meth:`~iql_torch.x.Y.z```), which
mkdocstrings would print as they are. This turns each into a cross-reference: the name is
resolved in the docstring's scope (Griffe's own name resolution, then the object's canonical
path), and written as an *optional* autorefs link, which links where the object has a page
and is plain code where it has none (an object outside the reference, a torch class), so no
role is ever left raw and no link can break the strict build.

``convert(text, resolve)`` is the rewrite itself (tests/test_docs_roles.py checks every
docstring of the package with it).
"""

from __future__ import annotations

import html
import re
from typing import Callable

import griffe

#: a Sphinx role of the Python domain: ``:class:`X```, ``:py:meth:`~a.b.c```, ``:func:`title <a.b>```
ROLE = re.compile(r":(?:py:)?(?P<role>class|meth|func|mod|data|attr|exc|obj|const|type):`(?P<body>[^`]+)`")
_TITLED = re.compile(r"(?P<title>.*?)\s*<(?P<target>[^<>]+)>")


def convert(text: str, resolve: Callable[[str], "str | None"]) -> str:
    """Every Sphinx role in ``text`` as an optional autorefs link (``resolve``: name -> full path, or None: code only).

    ``~a.b.c`` shows ``c``; ``title <a.b>`` shows ``title``; a trailing ``()`` is kept in
    the text and dropped from the target.

    Example:
        >>> paths = {"Lane": "iql_torch.core.rng.Lane"}
        >>> convert("a :class:`Lane`, :meth:`~x.Y.run`, :func:`f()`.", paths.get)
        'a <autoref identifier="iql_torch.core.rng.Lane" optional><code>Lane</code></autoref>, `run`, `f()`.'
    """
    def one(m: re.Match) -> str:
        body = m["body"].strip()
        titled = _TITLED.fullmatch(body)
        title, body = (titled["title"], titled["target"].strip()) if titled else (None, body)
        short = body.startswith("~")
        target = body.lstrip("~!")
        call = target.endswith("()")
        target = target[:-2] if call else target
        shown = title or ((target.rsplit(".", 1)[-1] if short else target) + ("()" if call else ""))
        full = resolve(target) if target else None
        if full is None:
            return f"`{shown}`"
        return f'<autoref identifier="{html.escape(full)}" optional><code>{html.escape(shown)}</code></autoref>'

    return ROLE.sub(one, text)


def resolver(obj, collection=None) -> Callable[[str], "str | None"]:
    """Resolve a role's target in ``obj``'s scope to a full dotted path (its canonical one where
    ``collection``, the loaded modules, holds it); None where it does not resolve."""
    def resolve(target: str) -> "str | None":
        head, _, rest = target.partition(".")
        if head == "iql_torch":
            full = target
        else:
            try:
                full = obj.resolve(head)
            except Exception:  # noqa: BLE001 -- any resolution failure: no link
                return None
            full = f"{full}.{rest}" if rest else full
        if collection is not None:
            try:
                found = collection[full]
                full = found.final_target.path if getattr(found, "is_alias", False) else found.path
            except Exception:  # noqa: BLE001 -- not loaded (another package) or a dangling alias
                pass
        return full

    return resolve


class SphinxRoles(griffe.Extension):
    """Rewrite the Sphinx roles of every docstring as optional cross-references, once the tree is complete."""

    def on_object(self, *, obj, loader, **kwargs) -> None:  # noqa: D102 -- Griffe's hook
        doc = obj.docstring
        if doc is not None and ROLE.search(doc.value):
            doc.value = convert(doc.value, resolver(obj, loader.modules_collection))
