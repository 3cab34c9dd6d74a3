"""Every code name, repository path and command that README.md, docs/*.md and envs/README.md name exists.

Prose and inline code included: an ``iql_torch.x.y`` dotted name imports (a module, or an attribute
of the longest importable module prefix), a path under one of the checkout's top-level folders is
present (a glob matches at least one file), and an ``iql-torch COMMAND`` is a command the CLI knows.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

from iql_torch.cli import COMMANDS

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")), ROOT / "envs" / "README.md"]
TOP = ("benchmarks", "docs", "envs", "examples", "iql_torch", "scripts", "tests")

# a dotted name not glued to more name characters (``iql_torch.bench-maps-multi/1`` is a format id)
NAME = re.compile(r"(?<![\w.])iql_torch(?:\.[A-Za-z_]\w*)+(?![\w-])")
PATH = re.compile(r"(?<![\w./-])((?:" + "|".join(TOP) + r")/(?:[\w./*-]|\{[\w.,-]*\})*[\w*}])")
COMMAND = re.compile(r"(?<![\w-])iql-torch\s+([a-z][\w-]*)")


def find_names(text: str) -> tuple[set[str], set[str], set[str]]:
    """The dotted names, repository paths and commands a Markdown text names.

    Example:
        >>> n, p, c = find_names("Use `iql_torch.world.load_shipped` on `envs/x.map`; run `iql-torch train`.")
        >>> sorted(n), sorted(p), sorted(c)
        (['iql_torch.world.load_shipped'], ['envs/x.map'], ['train'])
    """
    names = set(NAME.findall(text))
    paths = {p.rstrip(".,") for p in PATH.findall(text)}
    return names, paths, set(COMMAND.findall(text))


def name_exists(dotted: str) -> bool:
    """Whether a dotted name imports: a module, or attributes below its longest importable module.

    Example:
        >>> name_exists("iql_torch.world.load_shipped"), name_exists("iql_torch.maps.load_shipped")
        (True, False)
    """
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for attr in parts[cut:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def path_exists(path: str) -> bool:
    """Whether a repository path (or a glob, ``{a,b}`` alternatives allowed) names a file or folder here.

    Example:
        >>> path_exists("envs/*.map"), path_exists("envs/{empty-8-8,paper-25-25}.map"), path_exists("envs/nope.map")
        (True, True, False)
    """
    m = re.search(r"\{([^{}]*)\}", path)
    if m:
        return all(path_exists(path[: m.start()] + alt + path[m.end():]) for alt in m.group(1).split(","))
    if any(ch in path for ch in "*?["):
        return any(ROOT.glob(path))
    return (ROOT / path).exists()


def _found(kind: int) -> list:
    out = []
    for page in PAGES:
        for item in sorted(find_names(page.read_text())[kind]):
            out.append(pytest.param(item, id=f"{page.relative_to(ROOT)}:{item}"))
    return out


def test_the_scan_sees_inline_names_paths_and_commands():
    n, p, c = find_names("see `iql_torch.maps.shipped_path` and examples/gone.py, then `iql-torch sweep --x`.\n"
                         "format `iql_torch.bench-maps-multi/1`; envs/a.map, and iql-torchx")
    assert (n, p, c) == ({"iql_torch.maps.shipped_path"}, {"examples/gone.py", "envs/a.map"}, {"sweep"})
    assert not name_exists("iql_torch.maps.shipped_path") and not path_exists("examples/gone.py")
    assert name_exists("iql_torch.world.shipped_path") and path_exists("examples/sweep_small.toml")


def test_every_page_is_scanned_and_names_something():
    assert (ROOT / "envs" / "README.md") in PAGES and (ROOT / "docs" / "recipes.md") in PAGES
    assert len(_found(0)) > 20 and len(_found(1)) > 20 and len(_found(2)) > 5


@pytest.mark.parametrize("dotted", _found(0))
def test_named_code_exists(dotted):
    assert name_exists(dotted), f"{dotted} does not import"


@pytest.mark.parametrize("path", _found(1))
def test_named_path_exists(path):
    assert path_exists(path), f"{path} is not in the checkout"


@pytest.mark.parametrize("command", _found(2))
def test_named_command_exists(command):
    assert command in COMMANDS, f"iql-torch {command} is not a command ({', '.join(COMMANDS)})"
