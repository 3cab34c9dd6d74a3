"""A benchmark's ``--json`` never overwrites a measurement record (``record_target``; ``benchmarks/throughput.py``)."""

import subprocess
import sys
from pathlib import Path

import pytest

from iql_torch.experiments.targets import record_target

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "benchmarks" / "results" / "cpu-2core.json"  # tracked: the record docs/performance.md shows


def test_json_alone_picks_a_new_file_under_results(tmp_path):
    first = record_target("", results=tmp_path, now=86400 * 365)
    assert first == tmp_path / "throughput-19710101-000000.json"
    first.write_text("{}")
    second = record_target("", results=tmp_path, now=86400 * 365)
    assert second == tmp_path / "throughput-19710101-000000-2.json"
    assert record_target("", results=tmp_path, now=0, stem="neural").name == "neural-19700101-000000.json"
    assert record_target(None, results=tmp_path) is None


def test_an_existing_record_or_a_tracked_file_is_refused(tmp_path):
    (tmp_path / "old.json").write_text("{}")
    with pytest.raises(FileExistsError, match="old.json is a measurement record"):
        record_target(str(tmp_path / "old.json"), results=tmp_path)
    tracked = ROOT / "pyproject.toml"  # tracked by git, outside results/
    if subprocess.run(["git", "ls-files", "--error-unmatch", tracked.name], cwd=ROOT, capture_output=True).returncode:
        pytest.skip("not a git checkout")
    with pytest.raises(FileExistsError, match="cpu-2core.json is a measurement record"):
        record_target(str(RECORD), results=tmp_path)
    with pytest.raises(FileExistsError, match="pyproject.toml is a measurement record"):
        record_target(str(tracked), results=tmp_path)
    # a new file, or an untracked one elsewhere, is fine
    assert record_target(str(tmp_path / "new.json"), results=tmp_path / "r") == tmp_path / "new.json"
    assert record_target(str(tmp_path / "old.json"), results=tmp_path / "r") == tmp_path / "old.json"


@pytest.mark.slow  # a subprocess importing torch: about 5 s
def test_the_command_refuses_before_measuring():
    if subprocess.run(["git", "ls-files", "--error-unmatch", RECORD.name], cwd=RECORD.parent,
                      capture_output=True).returncode:
        pytest.skip("not a git checkout")
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "throughput.py"), "--json", str(RECORD),
                           "--sections", "plain"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr == ("--json: cpu-2core.json is a measurement record (under results/ or tracked by git); "
                           "write a new file\n")
