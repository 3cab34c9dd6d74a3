"""``benchmarks/large_maps.py`` (the evidence of docs/large-maps.md) on a tiny budget, run as a command:
its records are bench-maps' own numbers for the spread rows, and --report reads them."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from iql_torch.experiments import run_bench
from iql_torch.learn import AlgoConfig
from iql_torch.train import TrainSettings
from iql_torch.world import load_shipped, save_scenarios, spread_rows

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "large_maps.py"


def test_spread_rows_take_every_kth_row():
    _, rows = load_shipped("room-32-32-4")
    k = len(rows) // 4
    assert spread_rows(rows, 4) == [rows[0], rows[k], rows[2 * k], rows[3 * k]]
    _, small = load_shipped("empty-8-8")
    assert spread_rows(small, 10**6) == small and spread_rows(small, 1) == [small[0]]
    with pytest.raises(ValueError, match="n must be a positive integer, got 0"):
        spread_rows(small, 0)


@pytest.mark.slow  # the benchmark script as a subprocess: about 5 s
def test_a_tiny_run_is_bench_maps_numbers_and_reports(tmp_path):
    out = tmp_path / "r.json"
    label = "IQL + octile init"
    cmd = [sys.executable, str(SCRIPT), "--maps", "room-32-32-4", "--learners", label, "--rows", "3",
           "--max-env-steps", "4000", "--threads", "1", "--json", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    rec = data["results"][0]
    scen = save_scenarios(tmp_path / "spread.scen", spread_rows(load_shipped("room-32-32-4")[1], 3))
    kw = dict(data["learners"][label])
    want = run_bench(map_spec="room-32-32-4", scen=str(scen), rows=3, backend="native", algo=kw.pop("algo"),
                     learner=AlgoConfig(**kw), train=TrainSettings(max_env_steps=4000))
    assert rec["overall"]["successes"] == want["overall"]["successes"]
    assert rec["env_steps"] == sum(r["env_steps"] for r in want["rows"]) <= 3 * 4000
    assert len(rec["off_rows"]) == 3 - want["overall"]["within_1pct"]
    proc = subprocess.run([sys.executable, str(SCRIPT), "--report", str(out)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert f"| {label} | {want['overall']['within_1pct']}/3 |" in proc.stdout and "| env steps per row |" in proc.stdout
