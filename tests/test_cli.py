"""The ``iql-torch`` command line: end-to-end reproduce, determinism, ablations, config
precedence, defaults read from the config dataclasses, one-line errors with exit status 2,
bench-maps and demo. Tiny maps, few seeds and few episodes, so the whole file runs in seconds."""

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

from iql_torch.train import TrainSettings, native  # noqa: E402
from iql_torch.learn import ABLATIONS, ALGOS  # noqa: E402
from iql_torch.cli import COMMANDS, OPTIONS, build_parser, main, resolve_options  # noqa: E402
from iql_torch.experiments import TABLE_COLUMNS, ConfigError, ReproduceSettings, load_config_file  # noqa: E402

from helpers import help_blocks  # noqa: E402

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
    pngs = ["fig2_paths.png", "fig3_5_steps.png", "fig_ablations_steps.png", "fig_values.png", "fig_policy.png"]
    want = ["table1.md", "table1.csv", "ablations.md", "ablations.csv", "results.json", "config.toml",
            "history.npz", *pngs]
    # every file, and nothing else: no config_used* without --config, no .tmp left by the atomic writes
    assert sorted(p.name for p in tiny_run.iterdir()) == sorted(want)
    for png in pngs:
        assert (tiny_run / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with open(tiny_run / "table1.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == TABLE_COLUMNS
    assert [r["algo"] for r in rows] == ["cql", "sarsa", "iql"]
    assert all(r["runs"] == "2" and r["optimum_moves"] == "3" for r in rows)
    md = (tiny_run / "table1.md").read_text()
    assert "| Algorithm | Final path, moves |" in md and "amortized" in md
    # by default all 14 runs are one batched run on either backend, so every time is batch time / runs
    assert "as one batched run of all 14 runs" in md and "sub-batches" not in md
    assert all(r["time_per_run_basis"] == "batch" for r in rows)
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
    assert [s["algo"] for s in res["summary"]] == ["cql", "sarsa", "iql"]  # not in the main table
    assert (tiny_run / "ablations.md").read_text().startswith("# Ablations\n")
    assert "iql-no-heuristic" not in (tiny_run / "table1.md").read_text()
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
    loud = [a for a in TINY if a != "--quiet"]  # --quiet prints one line per algorithm instead of the table
    rc, out, err = run_cli(capsys, "reproduce", *loud, "--algos", "iql", "--no-figures", "--out", str(tmp_path))
    assert rc == 0
    lines = out.splitlines()
    assert lines[0].startswith("empty-8-8: start (0, 0), goal (3, 2), optimum 3.828 (3 moves); 2 seeds x 1 algorithm "
                               "in one batched run on ")
    assert lines[1].startswith("Algorithm  Final path, moves") and set(lines[2]) <= {"-", " "}
    cells = re.split(r"  +", lines[3])
    assert cells[0] == "iql" and len(cells) == 9 and cells[7].endswith("/2"), cells  # 9 columns; greedy success of 2
    assert re.fullmatch(r"batch training wall time [0-9.]+ s \([0-9.]+ ms per run, amortized\); total [0-9.]+ s",
                        lines[4]), lines[4]
    assert lines[5] == (f"wrote 5 files to {tmp_path}/: table1.md, table1.csv, results.json, config.toml, "
                        "history.npz")
    assert len(lines) == 6
    assert all(line.startswith("reproduce ") for line in err.splitlines())  # the progress only


def test_config_file_precedence(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('seeds = 3\nepisodes = 40\nalpha = 0.2\nq-init = -1.0\nalgos = ["cql", "iql"]\n'
                   'map = "empty-8-8"\nstart = [0, 0]\ngoal = "3,2"\n\n[reproduce]\nrepeat = 5\n\n[train]\nrepeat = 7\n')
    opts, from_file = resolve_options("reproduce", {"seeds": 2}, str(cfg))
    assert opts["seeds"] == 2                      # flag beats file
    assert opts["episodes"] == 40 and opts["alpha"] == 0.2 and opts["q_init"] == -1.0   # file beats default
    assert opts["repeat"] == 5 and opts["algos"] == ("cql", "iql") and opts["goal"] == (3, 2)
    assert opts["gamma"] == ALGOS["cql"].gamma     # default
    assert sorted(from_file) == ["algos", "alpha", "episodes", "goal", "map", "q_init", "repeat", "seeds", "start"]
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
    (["reproduce", "--capture", "graphs"], "--capture"),
    (["reproduce", "--map", "empty-8-8", "--seeds", "1", "--capture", "cuda-graph"], "needs a CUDA problem"),
    (["reproduce", "--capture", "compile", "--backend", "native"], "torch-backend mode"),
    (["train", "--map", "empty-8-8", "--seeds", "1", "--capture", "cuda-graph"], "needs a CUDA problem"),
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


def test_yaml_config_without_pyyaml_is_a_clear_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "yaml", None)  # as if PyYAML were missing (Ray, in CI, brings it)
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
    assert "Traceback" not in p.stderr and "--seeds" in p.stderr and p.stdout == ""


def test_bench_maps_optimum_matches_the_scen(tmp_path, capsys):
    js = tmp_path / "b.json"
    rc, out, err = run_cli(capsys, "bench-maps", "--scen", str(ROOT / "envs" / "random-32-32-10-random-1.scen"),
                           "--rows", "3", "--episodes", "30", "--json", str(js))
    assert rc == 0, err
    res = json.loads(js.read_text())
    assert res["map"]["name"] == "random-32-32-10" and len(res["rows"]) == 3
    for r in res["rows"]:
        assert r["optimum"] == pytest.approx(r["scen_optimal"], abs=1e-4)
        assert r["optimum_matches_scen"]
        assert set(r) >= {"reached", "moves", "octile", "gap", "converged_episode"}
    o = res["overall"]
    assert o["rows"] == 3 and o["optimum_matches_scen"] == 3
    reached = [r for r in res["rows"] if r["reached"]]  # the overall figures are those of the rows
    assert o["successes"] == len(reached) and o["success_rate"] == len(reached) / 3
    for r in reached:  # a reached row's path is no shorter than the optimum, its gap measured against it
        assert r["octile"] >= r["optimum"] - 1e-9 and r["gap"] == pytest.approx(r["octile"] / r["optimum"] - 1.0)
    assert "success" in out.splitlines()[-2] and "optimum" in out


def test_demo_prints_the_path(capsys):
    rc, out, err = run_cli(capsys, "demo", "--map", "empty-8-8", "--start", "0,0", "--goal", "3,2",
                           "--episodes", "400")  # not --quiet: that leaves the map out
    assert rc == 0, err
    head, *grid = out.splitlines()
    assert head.startswith("IQL on empty-8-8 (8x8), seed 0: converged at episode ")
    assert "learned path: 3 moves, length 3.828 (optimum 3.828, 3 moves)" in head
    # the map as ASCII: S at (0, 0), G at (3, 2), and the 2 cells between them on the learned path
    assert len(grid) == 8 and all(len(row) == 8 for row in grid)
    assert grid[0][0] == "S" and grid[2][3] == "G"
    path = [(x, y) for y, row in enumerate(grid) for x, c in enumerate(row) if c not in ".SG"]
    assert len(path) == 2 and all(max(abs(x - px), abs(y - py)) == 1
                                  for (x, y), (px, py) in zip(path + [(3, 2)], [(0, 0)] + path))


@pytest.mark.slow  # about 12 s on 2 shared cores: tracing the block
def test_demo_runs_sync_free_blocks_through_torch_compile(capsys, monkeypatch):
    # --capture selects the torch backend in blocks of 8; torch.compile is patched to its
    # trace-only backend so that the test does not wait minutes for inductor
    real, calls = torch.compile, []

    def trace_only(fn, **kw):
        calls.append(kw)
        return real(fn, **{**kw, "backend": "eager"})

    argv = ("demo", "--map", "empty-8-8", "--start", "0,0", "--goal", "3,2", "--episodes", "80", "--quiet")
    ref = run_cli(capsys, *argv, "--backend", "torch")
    torch._dynamo.reset()
    monkeypatch.setattr(torch, "compile", trace_only)
    got = run_cli(capsys, *argv, "--capture", "compile")
    assert got[0] == 0, got[2]
    assert calls and calls[0]["fullgraph"] is True
    no_time = lambda out: re.sub(r"in [0-9.]+ s on", "in _ s on", out)  # noqa: E731
    assert no_time(got[1]) == no_time(ref[1]) and "on torch" in got[1], (got[1], ref[1])


def test_help_exits_zero(capsys):
    assert main(["reproduce", "--help"]) == 0
    assert "--ablations" in capsys.readouterr().out


HYPER_DEFAULTS = {"alpha": ALGOS["cql"].alpha, "gamma": ALGOS["cql"].gamma, "q_init": ALGOS["cql"].q_init,
                  "episodes": TrainSettings().max_episodes, "repeat": TrainSettings().repeat}
TRAINING = [c for c in COMMANDS if c not in ("render", "evaluate", "sweep", "train-neural")]  # tabular training commands
# (sweep: its hyperparameters are in its file; train-neural: its own defaults, tests/test_train_neural.py)


def test_render_defaults_are_the_library_s():
    import inspect

    from iql_torch.viz import learning_snapshots

    opts, _ = resolve_options("render", {})
    assert opts["every"] == inspect.signature(learning_snapshots).parameters["every"].default
    assert (opts["what"], opts["envs"], opts["run"], opts["checkpoint"]) == ("heatmap", (0,), None, None)


@pytest.mark.parametrize("command", TRAINING)
def test_cli_defaults_are_the_config_dataclasses_defaults(command):
    ns = build_parser().parse_args([command])
    assert vars(ns) == {"command": command}  # no option given: every value below is a default
    opts, from_file = resolve_options(command, {})
    assert from_file == []
    assert {k: opts[k] for k in HYPER_DEFAULTS} == HYPER_DEFAULTS
    rep = ReproduceSettings()
    shared = {"seed", "reward", "max_steps", "device", "backend", "capture"}
    shared |= {"reproduce": {"map", "seeds", "algos", "ablations", "chunks"}, "demo": {"map"}}.get(command, set())
    assert shared <= set(opts)
    for k in shared:
        assert opts[k] == getattr(rep, k), k


@pytest.mark.parametrize("command", COMMANDS)
def test_help_shows_the_defaults(capsys, monkeypatch, command):
    monkeypatch.setenv("COLUMNS", "300")
    assert main([command, "--help"]) == 0
    blocks = help_blocks(capsys.readouterr().out)
    for k, v in HYPER_DEFAULTS.items() if command in TRAINING else ():
        assert f"(default: {v})" in blocks["--" + k.replace("_", "-")], (k, blocks)
    for o in OPTIONS[command]:
        if o.hidden:
            assert o.flag not in blocks
        elif o.default is None or o.default is False:  # nothing to show: the help as written (and any choices)
            assert re.search(re.escape(o.help) + r"( \(choices: [^()]*\))?$", blocks[o.flag]), blocks[o.flag]
        else:
            d = ",".join(map(str, o.default)) if isinstance(o.default, tuple) else o.default
            assert re.search(rf"[(;] ?default: {re.escape(str(d))}\)$", blocks[o.flag]), blocks[o.flag]


@pytest.mark.slow
def test_a_default_changed_in_the_dataclasses_changes_everywhere():
    # a fresh interpreter: change the defaults where they are defined, then import the rest
    code = """if True:
        import io, contextlib
        from iql_torch.learn import AlgoConfig
        from iql_torch.train import TrainSettings
        TrainSettings.__dataclass_fields__["max_episodes"].default = 1234
        AlgoConfig.__dataclass_fields__["gamma"].default = 0.875
        from iql_torch.experiments import ReproduceSettings
        from iql_torch.cli import main, resolve_options
        s = ReproduceSettings()
        opts = resolve_options("bench-maps", {})[0]
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            main(["train", "--help"])
        print(s.episodes, s.gamma, opts["episodes"], opts["gamma"], "(default: 1234)" in out.getvalue(),
              "(default: 0.875)" in out.getvalue())
    """
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), "COLUMNS": "300"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["1234", "0.875", "1234", "0.875", "True", "True"]


def test_chunks_split_the_batch_and_time_each_algorithm(tmp_path, capsys):
    a, b = tmp_path / "one", tmp_path / "split"
    assert run_cli(capsys, "reproduce", *TINY, "--no-figures", "--out", str(a))[0] == 0
    assert run_cli(capsys, "reproduce", *TINY, "--no-figures", "--chunks", "3", "--out", str(b))[0] == 0
    ra, rb = (json.loads((d / "results.json").read_text()) for d in (a, b))
    assert ra["runs"] == rb["runs"] and ra["summary"] == rb["summary"]  # the split changes no number
    with open(b / "table1.csv") as f:
        rows = list(csv.DictReader(f))
    md = (b / "table1.md").read_text()
    if rb["environment"]["backend"] == "native":
        assert rb["timing"]["sub_batches"] == 3 and all(v is not None for v in rb["timing"]["per_algo_s"].values())
        assert "as 3 sub-batches run one after another" in md and "each algorithm's own training time" in md
        assert [r["time_per_run_basis"] for r in rows] == ["algorithm"] * 3
    else:  # the torch backend always trains one lockstep batch
        assert rb["timing"]["sub_batches"] == 1 and [r["time_per_run_basis"] for r in rows] == ["batch"] * 3


def test_summary_pluralises_one_move_and_one_seed(tmp_path, capsys):
    # empty-8-8's first scenario row is (0, 0) -> (1, 0): a 1-move optimum
    rc, out, err = run_cli(capsys, "reproduce", "--map", "empty-8-8", "--seeds", "1", "--algos", "iql",
                           "--episodes", "30", "--quiet", "--no-figures", "--out", str(tmp_path))
    assert rc == 0, err
    assert "optimum 1.000 (1 move); 1 seed x 1 algorithm in one batched run" in out
    assert "1 moves" not in out and "1 seeds" not in out and "1 algorithms" not in out
    md = (tmp_path / "table1.md").read_text()
    assert "(1 move)." in md and "1 run per algorithm" in md and "1 moves" not in md
    rc, out, err = run_cli(capsys, "demo", "--map", "empty-8-8", "--episodes", "30", "--quiet")
    assert rc == 0, err
    assert "(optimum 1.000, 1 move)" in out and "1 moves" not in out


ASCII_MAP = "; an ASCII map with start and goal markers\nS....\n.##..\n...#G\n"


def test_ascii_map_markers_give_start_and_goal(tmp_path, capsys):
    amap = tmp_path / "marked.txt"
    amap.write_text(ASCII_MAP)
    short = ["--seeds", "2", "--episodes", "40", "--quiet", "--no-figures"]
    out = tmp_path / "out"
    rc, o, err = run_cli(capsys, "reproduce", "--map", str(amap), *short, "--out", str(out))
    assert rc == 0, err
    res = json.loads((out / "results.json").read_text())
    assert (res["map"]["start"], res["map"]["goal"], res["map"]["source"]) == ([0, 0], [4, 2], str(amap))
    assert "start (0, 0), goal (4, 2)" in o
    # explicit --start/--goal win over the markers
    out2 = tmp_path / "out2"
    assert run_cli(capsys, "reproduce", "--map", str(amap), "--start", "1,0", "--goal", "4,0", *short,
                   "--out", str(out2))[0] == 0
    res2 = json.loads((out2 / "results.json").read_text())
    assert (res2["map"]["start"], res2["map"]["goal"]) == ([1, 0], [4, 0])
    # train and bench-maps see the markers too (as the map's one scenario row)
    rc, o, err = run_cli(capsys, "train", "--map", str(amap), "--seeds", "1", "--episodes", "40", "--quiet",
                         "--out", str(tmp_path / "t"))
    assert rc == 0, err
    assert "start (0, 0), goal (4, 2)" in o
    js = tmp_path / "bench.json"
    rc, o, err = run_cli(capsys, "bench-maps", "--map", str(amap), "--rows", "1", "--episodes", "40", "--quiet",
                         "--json", str(js))
    assert rc == 0, err
    assert "S/G markers" in o
    bench = json.loads(js.read_text())
    assert bench["map"]["scen"] == f"{amap} (S/G markers)"
    assert [(r["start"], r["goal"]) for r in bench["rows"]] == [([0, 0], [4, 2])]
    # a .map file in ASCII form works the same way
    amap2 = tmp_path / "marked.map"
    amap2.write_text(ASCII_MAP.split("\n", 1)[1])
    assert run_cli(capsys, "reproduce", "--map", str(amap2), *short, "--out", str(tmp_path / "out3"))[0] == 0
    res3 = json.loads((tmp_path / "out3" / "results.json").read_text())
    assert (res3["map"]["start"], res3["map"]["goal"], res3["map"]["source"]) == ([0, 0], [4, 2], str(amap2))
    # a .scen file beside the map is still what the map's scenarios are
    (tmp_path / "marked.txt.scen").write_text("version 1\n0\tmarked.txt\t5\t3\t1\t0\t4\t0\t3.00000000\n")
    out4 = tmp_path / "out4"
    assert run_cli(capsys, "reproduce", "--map", str(amap), *short, "--out", str(out4))[0] == 0
    assert json.loads((out4 / "results.json").read_text())["map"]["start"] == [1, 0]
    # without both markers (and no .scen), start and goal must be given
    half = tmp_path / "half.txt"
    half.write_text("S...\n....\n")
    assert "S and G markers" in one_error_line(*run_cli(capsys, "reproduce", "--map", str(half), *short))


def test_the_config_file_is_copied_verbatim_beside_the_results(tmp_path, capsys):
    text = '# my settings, comments and all\nseeds = 2\nepisodes = 30\nmap = "empty-8-8"\n\n[reproduce]\nalgos = ["iql"]\n'
    cfg = tmp_path / "mine.toml"
    cfg.write_text(text)
    out = tmp_path / "out"
    rc, o, err = run_cli(capsys, "reproduce", "--config", str(cfg), "--quiet", "--no-figures", "--out", str(out))
    assert rc == 0, err
    assert (out / "config_used.toml").read_bytes() == cfg.read_bytes()
    assert "config_used.toml" in o and "config_used.toml" in (out / "config.toml").read_text()
    assert load_config_file(out / "config.toml")["seeds"] == 2   # the effective config is still there
    # rerunning from the copy, into the same folder, keeps it
    assert run_cli(capsys, "reproduce", "--config", str(out / "config_used.toml"), "--quiet", "--no-figures",
                   "--out", str(out))[0] == 0
    assert (out / "config_used.toml").read_text() == text
    # the suffix is kept (no suffix: .toml); train saves it too
    for name, want in (("mine.conf", "config_used.conf"), ("mine", "config_used.toml")):
        f = tmp_path / name
        f.write_text(text)
        t = tmp_path / f"train-{name}"
        assert run_cli(capsys, "train", "--config", str(f), "--quiet", "--out", str(t))[0] == 0
        assert (t / want).read_text() == text and (t / "config.toml").is_file()


def test_config_errors_are_config_errors(tmp_path, capsys):
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("sedes = 3\n")
    with pytest.raises(ConfigError, match="sedes"):
        resolve_options("reproduce", {}, str(unknown))
    bad = tmp_path / "bad.toml"
    bad.write_text("seeds = = 3\n")
    with pytest.raises(ConfigError, match="bad.toml"):
        load_config_file(bad)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"seeds = 3\n\xff\xfe\n")
    with pytest.raises(ConfigError, match="UTF-8"):
        load_config_file(binary)
    assert "UTF-8" in one_error_line(*run_cli(capsys, "reproduce", "--config", str(binary)))


HOSTILE = [{"a": 1, "b": 2}, {"x": [1]}, [1, 2], [[1], [2]], ["x", "y"], [], "x", "", "1,2,3", -1, 0, 2.5,
           float("nan"), True, None]


@pytest.mark.parametrize("command", COMMANDS)
def test_any_config_value_is_accepted_or_a_config_error(monkeypatch, command):
    """No value in a config file reaches the commands unchecked or escapes as a non-user error."""
    import iql_torch.experiments as config

    for opt in OPTIONS[command]:
        rejected = 0
        for value in HOSTILE:
            monkeypatch.setattr(config, "load_config_file", lambda path, _v=value, _k=opt.dest: {_k: _v})
            try:
                opts, from_file = resolve_options(command, {}, "c.toml")
            except ConfigError as e:
                assert "c.toml" in str(e) and opt.dest in str(e)
                rejected += 1
                continue
            # accepted: it went through the option's converter, which accepts its own output unchanged
            assert from_file == [opt.dest]
            assert opts[opt.dest] == opt.conv(value) and opt.conv(opts[opt.dest]) == opts[opt.dest]
        assert rejected, opt.flag  # a table is never an option's value (and the patched file was read)


@pytest.mark.parametrize("exc", [KeyError("oops"), TypeError("oops"), AttributeError("oops")])
def test_programming_errors_raise_instead_of_looking_like_user_errors(tmp_path, monkeypatch, capsys, exc):
    import iql_torch.experiments as reproduce

    def broken(*args, **kwargs):
        raise exc

    monkeypatch.setattr(reproduce, "run_reproduction", broken)
    with pytest.raises(type(exc), match="oops"):
        main(["reproduce", *TINY, "--no-figures", "--out", str(tmp_path)])
    assert "error" not in capsys.readouterr().err


@pytest.mark.skipif(not native.available(), reason="native backend unavailable")
def test_native_progress_shows_each_chunk_of_episodes(tmp_path, capsys):
    import io

    from iql_torch.experiments import ProgressBar, ReproduceSettings, run_reproduction

    stream = io.StringIO()
    bar = ProgressBar("reproduce", stream=stream)
    run_reproduction(ReproduceSettings(map="empty-8-8", seeds=2, episodes=300, q_init=-9.0, backend="native"),
                     progress=bar)
    lines = stream.getvalue().splitlines()
    assert "0.0%" in lines[0] and "100.0%" in lines[-1]
    assert any("episode 64/300" in line for line in lines[1:-1])  # the first chunk's end
