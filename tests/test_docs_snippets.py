"""Every code block of README.md and docs/*.md runs as written, each on its own.

A ```python block runs with this interpreter in an empty temporary folder (it may need only
the installed package). A ```sh / ```bash block runs with ``bash -e`` in a temporary
workspace laid out like the checkout's root: ``.venv`` (this interpreter's environment),
``envs/`` (linked, read only), copies of ``benchmarks/`` and ``examples/``; whatever a command
writes (``results/``, checkpoints, JSON files) lands in that workspace, never in the checkout.

An HTML comment on the line right above a block marks it: ``<!-- not run: REASON -->`` (the
set-up, a GPU command, a measurement that takes many minutes) skips it, ``<!-- slow -->``
makes it a slow test (over ~10 s here; ``--run-slow`` runs it). Any other block must exit
with status 0. Synopses that are not commands (``[--x]`` option lists) are ```text blocks.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]  # the site's pages, subfolders too
RUN = {"python", "sh", "bash"}
KNOWN = RUN | {"text", "toml"}
FENCE = re.compile(r"^```(\S*)\s*$")
MARK = re.compile(r"^<!--\s*(not run:\s*\S.*?|slow)\s*-->$")
TIMEOUT = 900


@dataclass
class Block:
    file: Path
    line: int  # 1-based line of the opening fence
    lang: str
    code: str
    marks: tuple[str, ...]

    @property
    def name(self) -> str:
        return f"{self.file.relative_to(ROOT)}:{self.line}"


def parse(text: str, file: Path = ROOT / "README.md") -> list[Block]:
    """The fenced blocks of a Markdown text, with the marker comments right above them.

    Example:
        >>> md = "x\\n<!-- slow -->\\n```sh\\necho hi\\n```\\n"
        >>> [(b.line, b.lang, b.code, b.marks) for b in parse(md)]
        [(3, 'sh', 'echo hi\\n', ('slow',))]
    """
    lines = text.splitlines()
    blocks, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start, body = i, []
        i += 1
        while i < len(lines) and lines[i].rstrip() != "```":
            body.append(lines[i])
            i += 1
        if i == len(lines):
            raise ValueError(f"{file.name}:{start + 1}: code block never closed")
        marks, j = [], start - 1
        while j >= 0 and MARK.match(lines[j].strip()):
            marks.append(MARK.match(lines[j].strip()).group(1))
            j -= 1
        blocks.append(Block(file, start + 1, m.group(1), "\n".join(body) + "\n", tuple(marks)))
        i += 1
    return blocks


def all_blocks() -> list[Block]:
    return [b for f in DOCS for b in parse(f.read_text(), f)]


def _params():
    out = []
    for b in all_blocks():
        if b.lang not in RUN:
            continue
        marks = []
        if any(m.startswith("not run") for m in b.marks):
            marks.append(pytest.mark.skip(reason=next(m for m in b.marks if m.startswith("not run"))))
        if "slow" in b.marks:
            marks.append(pytest.mark.slow)
        out.append(pytest.param(b, id=b.name, marks=marks))
    return out


def _workspace(tmp: Path) -> Path:
    ws = tmp / "checkout"
    ws.mkdir()
    (ws / ".venv").symlink_to(Path(sys.prefix))
    (ws / "envs").symlink_to(ROOT / "envs")
    for d in ("benchmarks", "examples"):
        shutil.copytree(ROOT / d, ws / d)
    return ws


def _env() -> dict:
    env = dict(os.environ)
    # this checkout's code, also where the environment has another checkout installed
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


def test_parse_finds_marks_and_rejects_an_open_block():
    md = "<!-- not run: needs a GPU -->\n```sh\ngpu\n```\n\n```python\nx = 1\n```\n```sh\n"
    with pytest.raises(ValueError, match="never closed"):
        parse(md)
    a, b = parse(md[: md.rindex("```sh")])
    assert (a.line, a.lang, a.marks, a.code) == (2, "sh", ("not run: needs a GPU",), "gpu\n")
    assert (b.line, b.lang, b.marks, b.code) == (6, "python", (), "x = 1\n")


def test_every_block_has_a_known_language_and_runnable_ones_exist():
    blocks = all_blocks()
    unknown = [f"{b.name} ({b.lang or 'no language'})" for b in blocks if b.lang not in KNOWN]
    assert not unknown, f"code blocks without a known language: {unknown}"
    # a synopsis with [--options] is not a command: it must be a ```text block
    synopses = [b.name for b in blocks if b.lang in RUN - {"python"} and re.search(r"\[--", b.code)]
    assert not synopses, f"option synopses marked as shell commands: {synopses}"
    assert sum(b.lang in RUN for b in blocks) >= 10


def test_markers_sit_right_above_a_block():
    for f in DOCS:
        lines = f.read_text().splitlines()
        for i, line in enumerate(lines):
            if MARK.match(line.strip()):
                k = i + 1
                while k < len(lines) and MARK.match(lines[k].strip()):
                    k += 1
                assert k < len(lines) and FENCE.match(lines[k]), f"{f.name}:{i + 1}: marker not above a block"


@pytest.mark.parametrize("block", _params())
def test_block_runs(block: Block, tmp_path: Path):
    if block.lang == "python":
        script = tmp_path / "snippet.py"
        script.write_text(block.code)
        cmd, cwd = [sys.executable, str(script)], tmp_path
    else:
        cwd = _workspace(tmp_path)
        cmd = ["bash", "-e", "-o", "pipefail", "-c", block.code]
    proc = subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, (
        f"{block.name} exited with {proc.returncode}\n--- code\n{block.code}--- stdout\n"
        f"{proc.stdout[-3000:]}\n--- stderr\n{proc.stderr[-3000:]}")


def test_the_site_lists_every_page_and_has_an_api_page_per_room():
    """mkdocs.yml's nav names every page of docs/ (a page left out is a --strict warning in CI),
    and each room of the package has its API reference page."""
    nav = set(re.findall(r"^\s*-\s*[^:]+:\s*(\S+\.md)\s*$", (ROOT / "mkdocs.yml").read_text(), re.MULTILINE))
    pages = {str(p.relative_to(ROOT / "docs")) for p in (ROOT / "docs").rglob("*.md")}
    assert nav == pages, f"in docs/ but not in the nav: {sorted(pages - nav)}; in the nav only: {sorted(nav - pages)}"
    rooms = sorted(p.parent.name for p in (ROOT / "iql_torch").glob("*/__init__.py"))
    for room in rooms:
        page = ROOT / "docs" / "api" / f"{room}.md"
        assert page.is_file() and f"::: iql_torch.{room}" in page.read_text(), f"no API page for iql_torch.{room}"
