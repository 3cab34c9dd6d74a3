"""The ``iql-torch`` command line: end-to-end reproduce, determinism, ablations, config
precedence, one-line errors with exit status 2, bench-maps and demo. Tiny maps, few
seeds and few episodes, so the whole file runs in seconds."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

from iql_torch.agent import ABLATIONS  # noqa: E402
from iql_torch.cli import main, resolve_options  # noqa: E402
from iql_torch.config import load_config_file  # noqa: E402
from iql_torch.reproduce import TABLE_COLUMNS  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--map", "empty-8-8", "--start", "0,0", "--goal", "3,2", "--seeds", "2", "--episodes", "60", "--quiet"]


def run_cli(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def strip_timing(d):
    d = dict(d)
    d.pop("timing")
    d["environment"] = {k: v for k, v in d["environment"].items() if k != "threads"}
    return d


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One small reproduce run with ablations and figures, shared by several tests."""
    out = tmp_path_factory.mktemp("rep")
    rc = main(["reproduce", *TINY, "--ablations", "--out", str(out)])
    assert rc == 0
    return out


def test_reproduce_writes_every_file_with_the_right_columns(tiny_run):
    for name in ("table1.md", "table1.csv", "ablations.md", "ablations.csv", "results.json", "config.toml",
                 "history.npz", "fig2_paths.png", "fig3_5_steps.png"):
        assert (tiny_run / name).is_file(), name
    for png in ("fig2_paths.png", "fig3_5_steps.png"):
        assert (tiny_run / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with open(tiny_run / "table1.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == TABLE_COLUMNS
    assert [r["algo"] for r in rows] == ["cql", "sarsa", "iql"]
    assert all(r["runs"] == "2" and r["optimum_moves"] == "3" for r in rows)
    md = (tiny_run / "table1.md").read_text()
    assert "| Algorithm | Final path, moves |" in md and "amortized" in md
    res = json.loads((tiny_run / "results.json").read_text())
    assert len(res["runs"]) == 2 * 7
    assert res["settings"]["seeds"] == 2 and res["settings"]["episodes"] == 60
    assert res["environment"]["torch"] == torch.__version__ and res["environment"]["torchrl"]
    assert res["environment"]["backend"] in ("torch", "native")
    assert res["optimum"]["moves"] == 3 and abs(res["optimum"]["octile"] - (1 + 2 * 2 ** 0.5)) < 1e-9
    # seeds are paired across algorithms: run i of every algorithm has seed i
    for algo in ["cql", "sarsa", "iql", *ABLATIONS]:
        assert [r["seed"] for r in res["runs"] if r["algo"] == algo] == [0, 1]
    for r in res["runs"]:
        assert set(r) >= {"converged", "converged_episode", "greedy_moves", "greedy_octile", "repeated_octile",
                          "episodes", "total_steps"}


def test_ablations_have_their_own_table(tiny_run):
    with open(tiny_run / "ablations.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["algo"] for r in rows] == list(ABLATIONS)
    assert list(rows[0]) == TABLE_COLUMNS
    res = json.loads((tiny_run / "results.json").read_text())
    assert [s["algo"] for s in res["ablation_summary"]] == list(ABLATIONS)
    assert res["algo_configs"]["cql-2x-alpha"]["alpha"] == pytest.approx(2 * res["algo_configs"]["cql"]["alpha"])
    assert res["algo_configs"]["iql-no-backtracking"]["backtracking"] is False
    assert "iql-no-heuristic" in (tiny_run / "ablations.md").read_text()


def test_reproduce_is_deterministic(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        assert run_cli(capsys, "reproduce", *TINY, "--no-figures", "--out", str(out))[0] == 0
    ra = json.loads((a / "results.json").read_text())
    rb = json.loads((b / "results.json").read_text())
    assert strip_timing(ra) == strip_timing(rb)
    assert ra["timing"]["batch_wall_s"] > 0


def test_reproduce_prints_a_summary(tmp_path, capsys):
    rc, out, err = run_cli(capsys, "reproduce", *TINY, "--algos", "iql", "--no-figures", "--out", str(tmp_path))
    assert rc == 0
    assert "Algorithm" in out and "iql" in out and "amortized" in out
    assert err == ""  # --quiet


def test_config_file_precedence(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('seeds = 3\nepisodes = 40\nalpha = 0.2\nq-init = -1.0\nalgos = ["cql", "iql"]\n'
                   'map = "empty-8-8"\nstart = [0, 0]\ngoal = "3,2"\n\n[reproduce]\nrepeat = 5\n\n[train]\nrepeat = 7\n')
    opts, from_file = resolve_options("reproduce", {"seeds": 2}, str(cfg))
    assert opts["seeds"] == 2                      # flag beats file
    assert opts["episodes"] == 40 and opts["alpha"] == 0.2 and opts["q_init"] == -1.0   # file beats default
    assert opts["repeat"] == 5 and opts["algos"] == ("cql", "iql") and opts["goal"] == (3, 2)
    assert opts["gamma"] == 0.99                   # default
    assert "episodes" in from_file
    assert resolve_options("train", {}, str(cfg))[0]["repeat"] == 7
    out = tmp_path / "out"
    assert run_cli(capsys, "reproduce", "--config", str(cfg), "--seeds", "2", "--no-figures", "--quiet",
                   "--out", str(out))[0] == 0
    res = json.loads((out / "results.json").read_text())
    s = res["settings"]
    assert (s["seeds"], s["episodes"], s["alpha"], s["q_init"], s["repeat"], s["algos"]) == (2, 40, 0.2, -1.0, 5, ["cql", "iql"])
    assert res["algo_configs"]["iql"]["q_init"] == -1.0
    saved = load_config_file(out / "config.toml")
    assert saved["seeds"] == 2 and saved["episodes"] == 40 and saved["alpha"] == 0.2 and saved["algos"] == ["cql", "iql"]
    # the saved config reproduces the run
    out2 = tmp_path / "out2"
    assert run_cli(capsys, "reproduce", "--config", str(out / "config.toml"), "--out", str(out2), "--quiet",
                   "--no-figures")[0] == 0
    res2 = json.loads((out2 / "results.json").read_text())
    assert strip_timing(res2)["runs"] == strip_timing(res)["runs"]
    assert res2["settings"] == res["settings"]


def one_error_line(rc, out, err):
    assert rc == 2, (rc, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("iql-torch: error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("argv, needle", [
    (["reproduce", "--seeds", "0"], "--seeds"),
    (["reproduce", "--alpha", "2"], "--alpha"),
    (["reproduce", "--backend", "gpu"], "--backend"),
    (["reproduce", "--device", "tpu9"], "--device"),
    (["reproduce", "--start", "1;2"], "--start"),
    (["reproduce", "--map", "no-such-map"], "no-such-map"),
    (["reproduce", "--map", "empty-8-8", "--start", "9,9", "--goal", "1,1"], "off the"),
    (["reproduce", "--map", "empty-8-8", "--start", "1,1"], "both"),
    (["reproduce", "--algos", "cql,dqn"], "dqn"),
    (["reproduce", "--config", "/nonexistent/c.toml"], "c.toml"),
    (["train", "--resume"], "--checkpoint"),
    (["train", "--map", "empty-8-8", "--row", "99"], "row"),
    (["bench-maps"], "--scen"),
    (["bench-maps", "--scen", "/nonexistent.scen"], "nonexistent"),
    (["bench-maps", "--scen", "empty-8-8-even-1.scen", "--rows", "9999"], "more than the 32 rows"),
    (["frobnicate"], "frobnicate"),
])
def test_bad_arguments_give_one_line_and_status_2(capsys, argv, needle):
    line = one_error_line(*run_cli(capsys, *argv))
    assert needle in line


def test_bad_files_give_one_line_and_status_2(tmp_path, capsys):
    bad_map = tmp_path / "bad.map"
    bad_map.write_text("type octile\nheight 2\nwidth 3\nmap\n...\n..\n")
    assert "bad.map:6" in one_error_line(*run_cli(capsys, "reproduce", "--map", str(bad_map), "--start", "0,0",
                                                  "--goal", "1,0"))
    walled = tmp_path / "walled.map"
    walled.write_text("type octile\nheight 1\nwidth 3\nmap\n.@.\n")
    assert "unreachable" in one_error_line(*run_cli(capsys, "reproduce", "--map", str(walled), "--start", "0,0",
                                                    "--goal", "2,0"))
    assert "obstacle" in one_error_line(*run_cli(capsys, "reproduce", "--map", str(walled), "--start", "0,0",
                                                 "--goal", "1,0"))
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text("seeds = = 3\n")
    assert "bad.toml" in one_error_line(*run_cli(capsys, "reproduce", "--config", str(bad_toml)))
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("sedes = 3\n")
    assert "sedes" in one_error_line(*run_cli(capsys, "reproduce", "--config", str(unknown)))
    wrong_type = tmp_path / "wrong.toml"
    wrong_type.write_text('seeds = "many"\n')
    assert "seeds" in one_error_line(*run_cli(capsys, "reproduce", "--config", str(wrong_type)))
    bad_scen = tmp_path / "bad.scen"
    bad_scen.write_text("version 1\n0\tempty-8-8.map\t8\t8\t0\t0\n")
    assert "bad.scen:2" in one_error_line(*run_cli(capsys, "bench-maps", "--map", "empty-8-8", "--scen", str(bad_scen)))
    ck = tmp_path / "ck.pt"
    ck.write_text("not a checkpoint")
    assert "ck.pt" in one_error_line(*run_cli(capsys, "train", *TINY, "--checkpoint", str(ck), "--resume"))


def test_yaml_config_without_pyyaml_is_a_clear_error(tmp_path, capsys):
    try:
        import yaml  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("PyYAML is installed here")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("seeds: 3\n")
    line = one_error_line(*run_cli(capsys, "reproduce", "--config", str(cfg)))
    assert "pyyaml" in line.lower() and "TOML" in line


def test_console_script_exit_status_without_traceback():
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.run([sys.executable, "-m", "iql_torch.cli", "reproduce", "--seeds", "-1"], capture_output=True,
                       text=True, env=env, timeout=120)
    assert p.returncode == 2
    assert p.stderr.strip().startswith("iql-torch: error:") and len(p.stderr.strip().splitlines()) == 1


def test_bench_maps_optimum_matches_the_scen(tmp_path, capsys):
    js = tmp_path / "b.json"
    rc, out, err = run_cli(capsys, "bench-maps", "--scen", str(ROOT / "envs" / "random-32-32-10-random-1.scen"),
                           "--rows", "3", "--episodes", "30", "--quiet", "--json", str(js))
    assert rc == 0, err
    res = json.loads(js.read_text())
    assert res["map"]["name"] == "random-32-32-10" and len(res["rows"]) == 3
    for r in res["rows"]:
        assert r["optimum"] == pytest.approx(r["scen_optimal"], abs=1e-4)
        assert r["optimum_matches_scen"]
        assert set(r) >= {"reached", "moves", "octile", "gap", "converged_episode"}
    o = res["overall"]
    assert o["rows"] == 3 and 0.0 <= o["success_rate"] <= 1.0 and o["optimum_matches_scen"] == 3
    assert "success" in out.splitlines()[-2] and "optimum" in out


def test_demo_prints_the_path(capsys):
    rc, out, err = run_cli(capsys, "demo", "--map", "empty-8-8", "--start", "0,0", "--goal", "3,2",
                           "--episodes", "80", "--quiet")
    assert rc == 0, err
    assert "IQL on empty-8-8" in out and "S" in out and "G" in out


def test_help_exits_zero(capsys):
    assert main(["reproduce", "--help"])== 0
    assert "--ablations" in capsys.readouterr().out
