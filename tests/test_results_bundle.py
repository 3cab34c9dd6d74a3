"""``benchmarks/bundle.py``: a folder of result files as one compact summary (run as a command)."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "bundle.py"


def _run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=60)


def test_an_evaluation_keeps_its_summary_and_two_row_columns(tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    rows = [{"row": 0, "map": "m", "optimum": 2.414213562, "reached": True, "steps": 2},
            {"row": 1, "map": "m", "optimum": 7.0, "reached": False, "steps": 64},
            {"row": 2, "map": "m", "optimum": None, "reached": False, "steps": 0}]
    (runs / "b-eval.json").write_text(json.dumps({"settings": {"episodes": 3}, "overall": {"successes": 1},
                                                  "rows": rows}))
    run = {"runs": [{"size": 8, "variant": "v", "seed": 0, "curve": [[0, 0.5]]}]}
    (runs / "a-seed0.json").write_text(json.dumps(run))
    proc = _run(runs, "--json", tmp_path / "out" / "s.json")
    assert proc.returncode == 0, proc.stderr
    got = json.loads((tmp_path / "out" / "s.json").read_text())
    assert got["format"] == "iql_torch.bundle/1" and got["source"] == "runs"
    assert list(got["files"]) == ["a-seed0.json", "b-eval.json"] and got["files"]["a-seed0.json"] == run
    assert got["files"]["b-eval.json"] == {"settings": {"episodes": 3}, "overall": {"successes": 1},
                                           "rows_optimum": [2.414, 7.0, None], "rows_reached": "100",
                                           "rows_map": "m"}


def test_a_folder_without_results_or_a_broken_file_is_one_line(tmp_path):
    proc = _run(tmp_path, "--json", tmp_path / "s.json")
    assert proc.returncode == 1 and proc.stderr == f"bundle.py: error: {tmp_path}: no .json files there\n"
    (tmp_path / "x.json").write_text("{")
    proc = _run(tmp_path, "--json", tmp_path / "s.json")
    assert proc.returncode == 1 and "x.json: not JSON" in proc.stderr and not (tmp_path / "s.json").exists()


def test_the_committed_summaries_are_bundles_of_the_neural_planner_runs():
    for name in ("neural-planner-32k", "neural-planner-32x32", "neural-planner-bellman", "neural-planner-bellman-32k"):
        data = json.loads((ROOT / "benchmarks" / "results" / f"{name}.json").read_text())
        assert data["format"] == "iql_torch.bundle/1" and data["source"] == name
    files = json.loads((ROOT / "benchmarks" / "results" / "neural-planner-32k.json").read_text())["files"]
    assert len(files) == 149 and sum("runs" in f for f in files.values()) == 13
    ev = files["conv-dqn-s0-random32.json"]
    assert len(ev["rows_reached"]) == len(ev["rows_optimum"]) == ev["overall"]["rows"] == 200
    assert ev["rows_reached"].count("1") == ev["overall"]["successes"] == 9
