"""The site's pages in their Diataxis groups: every docs page sits in exactly one group of the nav
(Tutorial / How-to / Reference / Explanation / Results), and every results page names the summary
files its tables are drawn from and the command that regenerates them."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[1]
GROUPS = ["Tutorial", "How-to", "Reference", "Explanation", "Results"]


def _nav() -> list:
    class Loader(yaml.SafeLoader):
        pass

    Loader.add_multi_constructor("tag:yaml.org,2002:python/", lambda loader, suffix, node: None)
    return yaml.load((ROOT / "mkdocs.yml").read_text(), Loader=Loader)["nav"]


def _pages(entry) -> list[str]:
    """The .md files below a nav entry (a page, a titled page or a titled group)."""
    if isinstance(entry, str):
        return [entry]
    if isinstance(entry, list):
        return [p for e in entry for p in _pages(e)]
    return [p for v in entry.values() for p in _pages(v)]


def test_the_nav_is_home_then_the_five_groups():
    nav = _nav()
    assert nav[0] == {"Home": "index.md"}
    assert [next(iter(e)) for e in nav[1:]] == GROUPS


def test_every_docs_page_is_in_exactly_one_group():
    listed = _pages(_nav())
    on_disk = sorted(str(p.relative_to(ROOT / "docs")) for p in (ROOT / "docs").rglob("*.md"))
    assert sorted(listed) == on_disk, "pages missing from the nav, or listed twice"


def test_every_results_page_names_its_summaries_and_a_command():
    results = _pages(next(e for e in _nav()[1:] if "Results" in e)["Results"])
    assert len(results) >= 3
    for page in results:
        text = (ROOT / "docs" / page).read_text()
        assert re.search(r"benchmarks/results/[\w.*-]+\.json", text), f"{page} names no summary file"
        assert re.search(r"^```(sh|bash)$", text, re.M), f"{page} shows no command that regenerates its tables"
