"""``benchmarks/throughput.py --json`` never overwrites a measurement record."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from throughput import RESULTS, json_target  # noqa: E402


def test_json_alone_picks_a_new_file_under_results(tmp_path):
    first = json_target("", results=tmp_path, now=86400 * 365)
    assert first == tmp_path / "throughput-19710101-000000.json"
    first.write_text("{}")
    second = json_target("", results=tmp_path, now=86400 * 365)
    assert second == tmp_path / "throughput-19710101-000000-2.json"
    assert json_target(None) is None


def test_an_existing_record_or_a_tracked_file_is_refused(tmp_path):
    (tmp_path / "old.json").write_text("{}")
    with pytest.raises(SystemExit, match="old.json is a measurement record"):
        json_target(str(tmp_path / "old.json"), results=tmp_path)
    with pytest.raises(SystemExit, match="cpu-2core.json is a measurement record"):
        json_target(str(RESULTS / "cpu-2core.json"))
    tracked = ROOT / "pyproject.toml"  # tracked by git, outside results/
    if subprocess.run(["git", "ls-files", "--error-unmatch", tracked.name], cwd=ROOT, capture_output=True).returncode:
        pytest.skip("not a git checkout")
    with pytest.raises(SystemExit, match="pyproject.toml is a measurement record"):
        json_target(str(tracked), results=tmp_path)
    # a new file, or an untracked one elsewhere, is fine
    assert json_target(str(tmp_path / "new.json"), results=tmp_path / "r") == tmp_path / "new.json"
    assert json_target(str(tmp_path / "old.json"), results=tmp_path / "r") == tmp_path / "old.json"


def test_the_command_refuses_before_measuring():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "throughput.py"), "--json",
                           str(RESULTS / "cpu-2core.json"), "--sections", "plain"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and "measurement record" in proc.stderr and proc.stdout == ""
