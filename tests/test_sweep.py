"""``iql-torch sweep``: shard ids, the table against bench-maps, resume after a crash, failing
shards, bad sweep files, missing Ray, and (where Ray is installed; required in CI through
IQL_TORCH_REQUIRE_RAY=1) Ray runs equal to in-process runs, a killed worker."""

import builtins
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from iql_torch.cli import main
from iql_torch.experiments import (
    RAY_ABSENT_NOTE, RAY_MISSING, ROW_SEED_STRIDE, ReproduceSettings, load_sweep, parse_sweep, plan_shards, read_table, run_bench, run_sweep,
)
from iql_torch.train import TrainSettings
from iql_torch.world import shipped_path

ROOT = Path(__file__).resolve().parents[1]

SMALL = """\
maps = ["shipped:empty-8-8", "shipped:empty-16-16"]
algos = ["cql", "iql"]
rows = 3
seeds = 2
rows_per_shard = 2
episodes = 200
table = "csv"
"""
# slower shards (about 0.7 s each here), for interrupting a sweep while it runs
SLOW = """\
maps = ["shipped:random-64-64-10"]
algos = ["cql"]
rows = 8
seeds = 2
rows_per_shard = 2
episodes = 1000
table = "csv"
"""
BAD_MAP = "type octile\nheight 3\nwidth 4\nmap\n....\n..\n"


def _write(d: Path, text: str, name: str = "sweep.toml") -> Path:
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_text(text)
    return d / name


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The SMALL sweep run once in-process, uninterrupted: (sweep file, out folder, result)."""
    d = tmp_path_factory.mktemp("ref")
    f = _write(d, SMALL)
    return f, d / "out", run_sweep(f, d / "out", ray="none")


def _copy_map(d: Path, stem: str = "empty-8-8") -> Path:
    d.mkdir(parents=True, exist_ok=True)
    src = shipped_path(stem)
    shutil.copy(src, d / src.name)
    shutil.copy(src.with_name(f"{stem}-even-1.scen"), d / f"{stem}-even-1.scen")
    return d / src.name


# ----------------------------------------------------------------------------- shard ids
def test_shard_ids_are_hashes_of_the_canonical_settings_stable_and_distinct(tmp_path):
    spec = load_sweep(_write(tmp_path, SMALL))
    shards = plan_shards(spec)
    assert len(shards) == 2 * 2 * 2 * 2  # algos x maps x seeds x row chunks (rows 0-1, 2)
    ids = [s.id for s in shards]
    assert len(set(ids)) == len(ids) and ids == [s.id for s in plan_shards(load_sweep(tmp_path / "sweep.toml"))]
    for s in shards:  # worked out here: sha256 of the JSON with sorted keys, no spaces
        text = json.dumps(s.settings, sort_keys=True, separators=(",", ":"))
        assert s.id == hashlib.sha256(text.encode()).hexdigest()[:16]
    assert [s.settings["rows"] for s in shards[:2]] == [[0, 2], [2, 3]]
    # a worker loads a shipped map by its name (its own install's copy), a file by its absolute path
    assert sorted({s.map_path for s in shards}) == ["empty-16-16", "empty-8-8"]
    rep = ReproduceSettings()  # the hyperparameters a sweep file leaves out are reproduce's defaults
    assert all(s.hyper == {"alpha": rep.alpha, "gamma": rep.gamma, "q_init": rep.q_init, "episodes": 200,
                           "repeat": rep.repeat, "reward": rep.reward} for s in shards)
    # where the sweep runs (backend, device) and how it is cut elsewhere does not change a shard's id
    other = plan_shards(parse_sweep({**_toml(SMALL), "backend": "torch", "device": "auto", "algos": ["iql"]}))
    assert {s.id for s in other} <= set(ids)
    # the same map file in two folders: one id; one byte changed: another id
    a, b = _copy_map(tmp_path / "a"), _copy_map(tmp_path / "b")
    ida = plan_shards(parse_sweep({"maps": [str(a)], "rows": 2}))[0].id
    assert plan_shards(parse_sweep({"maps": [str(a)], "rows": 2}))[0].map_path == str(a.resolve())
    assert ida == plan_shards(parse_sweep({"maps": [str(b)], "rows": 2}))[0].id
    b.write_bytes(b.read_bytes() + b"\n")
    assert ida != plan_shards(parse_sweep({"maps": [str(b)], "rows": 2}))[0].id


def _toml(text: str) -> dict:
    import tomllib

    return tomllib.loads(text)


# ----------------------------------------------------------------------------- the table
def test_table_rows_are_bench_maps_rows_with_the_row_seeds(reference):
    """Row r with seed s is bench-maps' row r with base seed s * ROW_SEED_STRIDE, trained alone."""
    _, out, res = reference
    rows = read_table(out / "results.csv")
    assert res.rows == len(rows) == 2 * 2 * 2 * 3 and res.failed == [] and res.ran == 16
    for algo, seed in (("iql", 1), ("cql", 0)):
        ref = run_bench(map_spec="empty-16-16", rows=3, algo=algo, train=TrainSettings(max_episodes=200),
                        seed=seed * ROW_SEED_STRIDE)
        got = [r for r in rows if r["algo"] == algo and r["map"] == "empty-16-16" and r["seed"] == str(seed)]
        assert [int(r["row"]) for r in got] == [0, 1, 2]
        for g, b in zip(got, ref["rows"]):
            assert int(g["env_seed"]) == b["seed"] == seed * ROW_SEED_STRIDE + b["row"]
            assert (g["reached"], g["converged"]) == (str(b["reached"]).lower(), str(b["converged"]).lower())
            assert int(g["env_steps"]) == b["env_steps"] and int(g["episodes_run"]) == b["episodes"]
            assert g["octile"] == ("" if b["octile"] is None else repr(b["octile"]))
    # the summary, worked out from the table
    s = next(x for x in res.summary if x["algo"] == "cql" and x["map"] == "empty-8-8")
    mine = [r for r in rows if r["algo"] == "cql" and r["map"] == "empty-8-8"]
    ok = [r for r in mine if r["reached"] == "true"]
    assert s["runs"] == 6 and s["success"] == len(ok) / 6
    assert s["mean_env_steps"] == sum(int(r["env_steps"]) for r in mine) / 6


def test_algo_config_axes_reach_the_learner(tmp_path):
    """An ``eps0`` axis: its own column, the shard's config, and the numbers of bench-maps with that override."""
    spec = parse_sweep({"maps": ["shipped:empty-16-16"], "algos": ["cql"], "rows": 2, "episodes": 150,
                        "eps0": [0.0, 1.0], "table": "csv"})
    assert [s.settings["config"]["schedule"]["eps0"] for s in plan_shards(spec)] == [0.0, 1.0]
    res = run_sweep(spec, tmp_path / "out", ray="none")
    rows = read_table(res.table)
    assert list(rows[0])[9] == "eps0" and [r["eps0"] for r in rows] == ["0.0", "0.0", "1.0", "1.0"]
    for eps0 in (0.0, 1.0):
        ref = run_bench(map_spec="empty-16-16", rows=2, algo="cql", train=TrainSettings(max_episodes=150),
                        overrides={"schedule": {"eps0": eps0}})
        got = [r for r in rows if r["eps0"] == repr(eps0)]
        assert [int(r["env_steps"]) for r in got] == [b["env_steps"] for b in ref["rows"]]
    assert [r["env_steps"] for r in rows[:2]] != [r["env_steps"] for r in rows[2:]]


# ----------------------------------------------------------------------------- resume
def test_resume_after_a_crash_gives_the_same_table_bit_for_bit(reference, tmp_path):
    f, ref_out, ref = reference
    out = tmp_path / "out"
    shutil.copytree(ref_out / "shards", out / "shards")
    shards = sorted((out / "shards").glob("*.json"))
    shards[0].unlink()  # never written
    shards[1].write_text(shards[1].read_text()[:200])  # cut off mid-write
    (out / "results.partial.csv").write_text("shard,algo\nx,y\n")  # a partial table left behind
    with pytest.raises(ValueError, match="pass --resume"):
        run_sweep(f, out, ray="none")
    res = run_sweep(f, out, ray="none", resume=True)
    assert (res.reused, res.ran) == (14, 2) and len(res.notes) == 1 and "damaged" in res.notes[0]
    assert (out / "results.csv").read_bytes() == (ref_out / "results.csv").read_bytes()
    assert (out / "summary.csv").read_bytes() == (ref_out / "summary.csv").read_bytes()
    assert not (out / "results.partial.csv").exists()
    again = run_sweep(f, out, ray="none", resume=True)  # idempotent: nothing left to run
    assert (again.reused, again.ran) == (16, 0)


def _cli(*args, **kw):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    # the child gets the default Ctrl-C disposition whatever this process inherited (an ignored
    # SIGINT survives exec, and then the child's Python would never raise KeyboardInterrupt)
    return subprocess.Popen([sys.executable, "-m", "iql_torch.cli", "sweep", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL), **kw)


@pytest.mark.slow  # two sweeps of 8 shards each (~10 s); the Ray tests also kill a worker mid-sweep
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT], ids=["killed", "ctrl-c"])
def test_a_sweep_stopped_mid_run_resumes_to_the_uninterrupted_table(tmp_path, sig):
    f = _write(tmp_path, SLOW)
    whole = run_sweep(f, tmp_path / "whole", ray="none")
    out = tmp_path / "out"
    p = _cli("--config", str(f), "--out", str(out), "--ray", "none", "--quiet")
    deadline = time.monotonic() + 120
    while len(list((out / "shards").glob("*.json"))) < 2 and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    p.send_signal(sig)
    _, err = p.communicate()
    if sig == signal.SIGINT:  # Ctrl-C: the finished shards are kept, and the command says how to go on
        assert p.returncode == 130 and "--resume" in err, err
    n_done = len(list((out / "shards").glob("*.json")))
    assert 2 <= n_done < 8 and not (out / "results.csv").exists() and (out / "results.partial.csv").exists()
    partial = read_table(out / "results.partial.csv")
    assert len(partial) == 2 * n_done  # the finished shards' rows, streamed
    q = _cli("--config", str(f), "--out", str(out), "--ray", "none", "--resume", "--quiet")
    stdout, stderr = q.communicate(timeout=300)
    assert q.returncode == 0, stderr
    assert f"{8 - n_done} run now, {n_done} finished before, 0 failed" in stdout
    assert (out / "results.csv").read_bytes() == whole.table.read_bytes()


def test_a_parquet_table_holds_the_csv_table_typed_and_resumes_to_the_same_bytes(reference, tmp_path):
    pytest.importorskip("pyarrow", reason="pyarrow is not installed")
    f, ref_out, _ = reference
    pq = _write(tmp_path, f.read_text().replace('table = "csv"', 'table = "parquet"'))
    res = run_sweep(pq, tmp_path / "out", ray="none")
    assert res.table.name == "results.parquet"
    typed, text = read_table(res.table), read_table(ref_out / "results.csv")
    cell = lambda v: "" if v is None else ("true" if v else "false") if isinstance(v, bool) else (  # noqa: E731
        repr(v) if isinstance(v, float) else str(v))
    assert [{k: cell(v) for k, v in r.items()} for r in typed] == text
    first = res.table.read_bytes()
    next(iter((tmp_path / "out" / "shards").glob("*.json"))).unlink()
    run_sweep(pq, tmp_path / "out", ray="none", resume=True)
    assert res.table.read_bytes() == first


# ----------------------------------------------------------------------------- failures and errors
def test_a_malformed_map_is_reported_with_its_settings_and_the_others_finish(tmp_path, capsys):
    good = _copy_map(tmp_path / "maps")
    (tmp_path / "maps" / "broken.map").write_text(BAD_MAP)
    f = _write(tmp_path, f'maps = ["{tmp_path}/maps/*.map"]\nalgos = ["iql"]\nrows = 2\nepisodes = 100\n'
                         'table = "csv"\n')
    rc = main(["sweep", "--config", str(f), "--out", str(tmp_path / "out"), "--ray", "none", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1
    line = next(x for x in err.splitlines() if "failed:" in x)
    assert str(tmp_path / "maps" / "broken.map") in line and "iql, seed 0, rows 0..1" in line
    assert "MapFormatError" in line and "width 4 does not match row of length 2" in line
    fails = json.loads((tmp_path / "out" / "failures.json").read_text())
    assert [x["map"] for x in fails] == ["broken"] and fails[0]["settings"]["episodes"] == 100
    rows = read_table(tmp_path / "out" / "results.csv")
    assert [(r["map"], r["row"]) for r in rows] == [(good.stem, "0"), (good.stem, "1")]


@pytest.mark.parametrize("text, key", [
    ('maps = ["shipped:empty-8-8"]\nalpha = "0.1"\n', "key 'alpha': alpha must be a number in (0, 1], got the string '0.1'"),
    ('maps = ["shipped:empty-8-8"]\nalpah = 0.1\n', "unknown key 'alpah'"),
    ('maps = ["shipped:empty-8-8"]\nseeds = [1, 1]\n', "key 'seeds'"),
    ('maps = ["shipped:empty-8-8"]\nrows = 0\n', "key 'rows': must lie in [1,"),
    ('maps = ["shipped:empty-8-8"]\nalgos = ["iql", "dqn"]\n', "key 'algos': unknown algorithm 'dqn'"),
    ('maps = ["nowhere/*.map"]\n', "key 'maps': 'nowhere/*.map' matches no file"),
    ('alpha = 0.1\n', "key 'maps': missing"),
    ('maps = ["shipped:empty-8-8"]\n[ray]\nnum_cpus = "two"\n', "key 'ray.num_cpus': expected a number"),
    ('maps = ["shipped:empty-8-8"]\nschedule = "linear"\ndecay = 0.5\n', "keys schedule, decay give iql a bad config"),
    ('maps = ["shipped:empty-8-8"\n', "invalid TOML"),
])
def test_a_bad_sweep_file_is_one_line_naming_the_key(tmp_path, capsys, text, key):
    f = _write(tmp_path, text)
    assert main(["sweep", "--config", str(f), "--out", str(tmp_path / "out"), "--ray", "none"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"iql-torch: error: {f}: ") and key in err, err
    assert not (tmp_path / "out").exists()


def _hide_ray(monkeypatch):
    real = builtins.__import__

    def no_ray(name, *a, **k):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ray)


@pytest.mark.parametrize("ask", [["--ray", "local"], ["--ray", "auto"], ["--workers", "2"]])
def test_asking_for_ray_without_it_is_one_line_saying_how_to_install_it(tmp_path, capsys, monkeypatch, ask):
    _hide_ray(monkeypatch)
    f = _write(tmp_path, SMALL)
    assert main(["sweep", "--config", str(f), "--out", str(tmp_path / "out"), *ask]) == 2
    assert capsys.readouterr().err == f"iql-torch: error: {RAY_MISSING}\n"
    assert "pip install -e '.[ray]'" in RAY_MISSING and not (tmp_path / "out").exists()


def test_without_ray_and_without_ray_option_the_sweep_runs_in_process_with_a_note(tmp_path, capsys, monkeypatch):
    _hide_ray(monkeypatch)
    f = _write(tmp_path, SMALL)
    assert main(["sweep", "--config", str(f), "--out", str(tmp_path / "out")]) == 0
    out, err = capsys.readouterr()
    assert err.count(RAY_ABSENT_NOTE) == 1 and "--ray none" in RAY_ABSENT_NOTE and "pip install -e '.[ray]'" in err
    # the same table as an explicit in-process run
    ref = run_sweep(f, tmp_path / "ref", ray="none")
    assert read_table(tmp_path / "out" / ref.table.name) == read_table(ref.table) and ref.rows > 0
    assert main(["sweep", "--config", str(f), "--out", str(tmp_path / "q"), "--quiet"]) == 0
    assert RAY_ABSENT_NOTE not in capsys.readouterr().err  # --quiet: no note


def test_with_ray_importable_the_default_is_a_local_ray(tmp_path, capsys, monkeypatch):
    import types

    import iql_torch.experiments as ex

    seen = []

    def fake_run_sweep(spec, out, *, ray, **kw):
        seen.append(ray)
        raise ValueError("stop here")

    monkeypatch.setitem(sys.modules, "ray", types.ModuleType("ray"))
    monkeypatch.setattr(ex, "run_sweep", fake_run_sweep)
    f = _write(tmp_path, SMALL)
    assert main(["sweep", "--config", str(f), "--out", str(tmp_path / "out")]) == 2
    assert main(["sweep", "--config", str(f), "--out", str(tmp_path / "out"), "--ray", "none"]) == 2
    assert seen == ["local", "none"] and RAY_ABSENT_NOTE not in capsys.readouterr().err


def test_sweep_needs_its_file(tmp_path, capsys):
    assert main(["sweep", "--out", str(tmp_path)]) == 2
    assert "iql-torch sweep --config SWEEP.toml" in capsys.readouterr().err


# ----------------------------------------------------------------------------- on Ray
def _ray():
    if os.environ.get("IQL_TORCH_REQUIRE_RAY", "") not in ("", "0"):
        import ray  # required (CI): a missing Ray fails here instead of skipping

        return ray
    return pytest.importorskip("ray", reason="Ray is not installed (pip install -e '.[ray]')")


@pytest.mark.skipif(os.environ.get("IQL_TORCH_REQUIRE_RAY", "") in ("", "0"), reason="IQL_TORCH_REQUIRE_RAY is not set")
def test_ray_is_installed_where_it_is_required():
    import importlib.util

    assert importlib.util.find_spec("ray") is not None, "IQL_TORCH_REQUIRE_RAY=1 but Ray is missing: pip install -e '.[ray]'"


@pytest.fixture(scope="module")
def ray_cluster():
    """A local Ray with 2 CPUs for this module's Ray tests, shut down after them."""
    ray = _ray()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_a_ray_run_equals_the_in_process_run(ray_cluster, tmp_path):
    maps = tmp_path / "maps"
    _copy_map(maps)
    (maps / "broken.map").write_text(BAD_MAP)
    f = _write(tmp_path, SMALL.replace('maps = ["shipped:empty-8-8", "shipped:empty-16-16"]',
                                       f'maps = ["shipped:empty-16-16", "{maps}/*.map"]'))
    here = run_sweep(f, tmp_path / "here", ray="none")
    on_ray = run_sweep(f, tmp_path / "ray", ray="local")  # the running 2-CPU Ray
    assert here.rows == on_ray.rows == 2 * 2 * 2 * 3 and on_ray.ran == 16
    assert [x["map"] for x in on_ray.failed] == ["broken"] * 4 and "MapFormatError" in on_ray.failed[0]["error"]
    assert (tmp_path / "ray" / "results.csv").read_bytes() == (tmp_path / "here" / "results.csv").read_bytes()
    for p in (tmp_path / "here" / "shards").glob("*.json"):
        a, b = json.loads(p.read_text()), json.loads((tmp_path / "ray" / "shards" / p.name).read_text())
        assert a["table"] == b["table"] and b["host"]


def _running_shard_pids() -> list[int]:
    out = []
    for p in os.listdir("/proc"):
        if p.isdigit():
            try:
                if open(f"/proc/{p}/cmdline", "rb").read().startswith(b"ray::_ray_task"):
                    out.append(int(p))
            except OSError:
                pass
    return out


@pytest.mark.slow
def test_a_killed_ray_worker_fails_its_shard_and_resume_finishes_the_same_table(ray_cluster, tmp_path):
    f = _write(tmp_path, SLOW + "[ray]\nmax_retries = 0\n")
    whole = run_sweep(f, tmp_path / "whole", ray="none")
    killed = []

    def kill_one(fraction, text):
        if not killed and fraction > 0:
            pids = _running_shard_pids()
            if pids:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])

    res = run_sweep(f, tmp_path / "out", ray="local", progress=kill_one)
    assert killed and len(res.failed) == 1 and res.ran == 7, (killed, res.failed)
    assert "Worker" in res.failed[0]["error"] or "died" in res.failed[0]["error"], res.failed[0]["error"]
    again = run_sweep(f, tmp_path / "out", ray="local", resume=True)
    assert (again.reused, again.ran, again.failed) == (7, 1, [])
    assert (tmp_path / "out" / "results.csv").read_bytes() == whole.table.read_bytes()


def test_the_docs_ablation_sweep_file_plans_the_runs_it_says(tmp_path):
    """docs/sweeps.md's sweep file: 7 algorithms x 2 alphas x 10 seeds x min(64, rows) of every shipped map."""
    import re

    from iql_torch.world import load_scenarios, scenario_file_beside, shipped_names

    text = (ROOT / "docs" / "sweeps.md").read_text()
    block = re.search(r"```toml\n(# docs: ablations.toml\n.*?)```", text, re.S).group(1)
    shards = plan_shards(load_sweep(_write(tmp_path, block)))
    maps = [n for n in shipped_names() if not n.endswith(".scen")]
    counts = [min(64, len(load_scenarios(scenario_file_beside(shipped_path(m))))) for m in maps]
    assert sum(s.n_rows for s in shards) == 7 * 2 * 10 * sum(counts) == 67340
    assert len(shards) == 7 * 2 * 10 * sum(-(-n // 32) for n in counts) == 2240


def test_a_task_the_local_ray_cannot_place_is_a_clear_error(ray_cluster, tmp_path):
    f = _write(tmp_path, SMALL + "[ray]\nnum_gpus = 1\n")
    with pytest.raises(ValueError, match=r"\[ray\] num_gpus = 1: more than the 0 GPUs of the local Ray"):
        run_sweep(f, tmp_path / "out", ray="local")
