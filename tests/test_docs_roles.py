"""The API reference shows no raw Sphinx role (``:class:`Lane```): the site's Griffe extensions
(mkdocs.yml) turn every one into a cross-reference. Needs the docs extra (``pip install -e '.[docs]'``)."""

from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

griffe = pytest.importorskip("griffe", reason="the docs extra is not installed (pip install -e '.[docs]')")
yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[1]
RAW = re.compile(r":(?:py:)?(?:class|meth|func|mod|data|attr|exc|obj|const):`")


def _roles_module():
    spec = importlib.util.spec_from_file_location("griffe_roles", ROOT / "scripts" / "griffe_roles.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _site_extensions() -> list[str]:
    class Loader(yaml.SafeLoader):
        pass

    Loader.add_multi_constructor("tag:yaml.org,2002:python/", lambda loader, suffix, node: None)
    config = yaml.load((ROOT / "mkdocs.yml").read_text(), Loader=Loader)
    plugin = next(p["mkdocstrings"] for p in config["plugins"] if isinstance(p, dict) and "mkdocstrings" in p)
    return plugin["handlers"]["python"]["options"]["extensions"]


def test_convert_links_resolved_names_and_keeps_the_rest_as_code():
    convert = _roles_module().convert
    paths = {"Lane": "iql_torch.core.rng.Lane", "iql_torch.world.GridMap.height": "iql_torch.world.GridMap.height"}
    text = ("a :class:`Lane` and :attr:`~iql_torch.world.GridMap.height`, :py:func:`torch.nn.Module` and "
            ":meth:`the runner <Lane>`; :func:`go()`")
    out = convert(text, paths.get)
    assert out == ('a <autoref identifier="iql_torch.core.rng.Lane" optional><code>Lane</code></autoref> and '
                   '<autoref identifier="iql_torch.world.GridMap.height" optional><code>height</code></autoref>, '
                   '`torch.nn.Module` and <autoref identifier="iql_torch.core.rng.Lane" optional><code>the runner'
                   '</code></autoref>; `go()`')
    assert not RAW.search(out)


def test_every_docstring_of_the_package_is_left_without_a_raw_role():
    exts = _site_extensions()
    assert "scripts/griffe_roles.py:SphinxRoles" in exts
    loaded = griffe.load_extensions(*[str(ROOT / e.split(":")[0]) + ":" + e.split(":")[1] for e in exts])
    pkg = griffe.load("iql_torch", search_paths=[str(ROOT)], extensions=loaded, resolve_aliases=False)
    raw, linked, seen = [], 0, 0

    def walk(obj):
        nonlocal linked, seen
        if obj.is_alias:
            return
        if obj.docstring is not None:
            seen += 1
            if RAW.search(obj.docstring.value):
                raw.append(obj.path)
            linked += obj.docstring.value.count("<autoref identifier=\"iql_torch.")
        for member in obj.members.values():
            walk(member)

    walk(pkg)
    assert seen > 300 and not raw, raw[:10]
    assert linked > 800  # the roles became links (optional ones: plain code where no page exists)


@pytest.mark.slow
def test_the_built_reference_shows_no_raw_role(tmp_path):
    mkdocs = shutil.which("mkdocs", path=str(Path(sys.executable).parent))
    if mkdocs is None:
        pytest.skip("mkdocs is not installed (pip install -e '.[docs]')")
    site = tmp_path / "site"
    r = subprocess.run([mkdocs, "build", "--strict", "-d", str(site)], cwd=ROOT, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    pages = sorted((site / "api").rglob("*.html"))
    assert len(pages) >= 8
    left = {p.relative_to(site).as_posix(): len(RAW.findall(re.sub(r"<[^>]+>", "`", p.read_text())))
            for p in pages}
    assert not any(left.values()), left
    links = sum(p.read_text().count('class="autorefs autorefs-internal"') for p in pages)
    assert links > 800
