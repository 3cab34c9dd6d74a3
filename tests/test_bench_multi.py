"""``bench-maps --maps``: many maps at once, per-map records and totals."""

import json
import shutil

import pytest
import torch

torch.set_num_threads(1)

from iql_torch.cli import main  # noqa: E402
from iql_torch.experiments import expand_maps, run_bench, run_bench_maps  # noqa: E402
from iql_torch.train import TrainSettings  # noqa: E402
from iql_torch.world import shipped_path  # noqa: E402


@pytest.fixture()
def maps_dir(tmp_path):
    """Two shipped maps with their .scen files, and one map without a .scen in a second folder."""
    for name in ("empty-8-8", "empty-16-16"):
        shutil.copy(shipped_path(f"{name}.map"), tmp_path / f"{name}.map")
    for scen in ("empty-8-8-even-1.scen", "empty-16-16-random-1.scen"):
        shutil.copy(shipped_path(scen), tmp_path / scen)
    (tmp_path / "notes.txt").write_text("not a map")
    lone = tmp_path / "lone"
    lone.mkdir()
    shutil.copy(shipped_path("empty-8-8.map"), lone / "alone.map")
    return tmp_path


def test_the_glob_takes_the_map_files_sorted_and_once(maps_dir):
    got = expand_maps(f"{maps_dir}/*.map, {maps_dir}/empty-8*")
    assert [p.split("/")[-1] for p in got] == ["empty-16-16.map", "empty-8-8.map"]
    assert expand_maps("empty-8-8") == ["empty-8-8"]
    with pytest.raises(ValueError, match=r"--maps: no \.map file matches"):
        expand_maps(f"{maps_dir}/*.png")
    with pytest.raises(ValueError, match="an empty entry"):
        expand_maps("empty-8-8,,empty-16-16")


def test_a_map_without_a_scen_is_a_clear_error_before_any_training(maps_dir, capsys):
    with pytest.raises(ValueError, match=r"alone\.map: map 'alone' has no scenario file beside it; with --maps"):
        run_bench_maps(f"{maps_dir}/*.map,{maps_dir}/lone/*.map", rows=2, train=TrainSettings(max_episodes=5))
    assert main(["bench-maps", "--maps", f"{maps_dir}/lone/*.map", "--quiet"]) == 2
    assert "has no scenario file beside it" in capsys.readouterr().err
    with pytest.raises(ValueError, match="not both"):
        run_bench_maps("empty-8-8", rows=2, map_spec="empty-8-8")


def test_totals_are_the_sums_and_means_of_the_per_map_rows(maps_dir, tmp_path, capsys):
    out = tmp_path / "b.json"
    rc = main(["bench-maps", "--maps", f"{maps_dir}/*.map", "--rows", "3", "--episodes", "150", "--quiet",
               "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    res = json.loads(out.read_text())
    assert res["format"] == "iql_torch.bench-maps-multi/1" and [m["map"] for m in res["per_map"]] == \
        ["empty-16-16", "empty-8-8"]
    t = res["totals"]
    rows = [r for m in res["maps"] for r in m["rows"]]
    assert t["rows"] == len(rows) == 6
    assert t["successes"] == sum(r["reached"] for r in rows if r["trained"])
    assert t["env_steps"] == sum(r["env_steps"] for r in rows) == sum(m["env_steps"] for m in res["per_map"])
    gaps = [r["gap"] for r in rows if r["trained"] and r["reached"]]
    assert t["mean_gap"] == pytest.approx(sum(gaps) / len(gaps))
    assert t["success_rate"] == pytest.approx(t["successes"] / t["trained_rows"])
    assert t["batch_wall_s"] == pytest.approx(sum(m["overall"]["batch_wall_s"] for m in res["maps"]))
    assert "total (2 maps)" in text and f"{t['env_steps']:,}" in text
    # each map's record is what the single-map form gives for that map (timings aside)
    one = run_bench(map_spec=str(maps_dir / "empty-8-8.map"), rows=3, train=TrainSettings(max_episodes=150))
    assert one["rows"] == res["maps"][1]["rows"]
