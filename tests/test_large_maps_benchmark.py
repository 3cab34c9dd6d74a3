"""``benchmarks/large_maps.py`` (the evidence of docs/large-maps.md) on a tiny budget: its
records are bench-maps' own numbers for the spread rows, and --report / --plot-only read them."""

import json
import sys
from pathlib import Path

import torch

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import large_maps  # noqa: E402
from iql_torch.experiments import run_bench  # noqa: E402
from iql_torch.world import load_scenarios, load_shipped  # noqa: E402


def test_spread_rows_take_every_kth_row(tmp_path):
    _, rows = load_shipped("room-32-32-4")
    path, n = large_maps.spread_rows("room-32-32-4", 4, tmp_path)
    k = len(rows) // 4
    assert n == 4 and load_scenarios(path) == [rows[0], rows[k], rows[2 * k], rows[3 * k]]
    _, n_all = large_maps.spread_rows("empty-8-8", 10**6, tmp_path)
    assert n_all == len(load_shipped("empty-8-8")[1])


def test_a_tiny_run_is_bench_maps_numbers_and_reports(tmp_path, capsys):
    out = tmp_path / "r.json"
    label = "IQL + octile init"
    assert large_maps.main(["--maps", "room-32-32-4", "--learners", label, "--rows", "3",
                            "--max-env-steps", "4000", "--json", str(out)]) == 0
    rec = json.loads(out.read_text())["results"][0]
    scen, _ = large_maps.spread_rows("room-32-32-4", 3, tmp_path)
    want = run_bench(map_spec="room-32-32-4", scen=str(scen), rows=3, backend="native", max_env_steps=4000,
                     **large_maps.LEARNERS[label])
    assert rec["overall"]["successes"] == want["overall"]["successes"]
    assert rec["env_steps"] == sum(r["env_steps"] for r in want["rows"]) <= 3 * 4000
    assert len(rec["off_rows"]) == 3 - want["overall"]["within_1pct"]
    capsys.readouterr()
    assert large_maps.main(["--report", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"| {label} | {want['overall']['within_1pct']}/3 |" in text and "| env steps per row |" in text
