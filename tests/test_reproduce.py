"""The reproduction driver: batching and pairing, sub-batches equal one batch on every
backend, checkpoint/resume exactness (Python API and CLI), summaries, the TOML writer and
the progress bar."""

import io
import json
import re
import math

import pytest
import torch

torch.set_num_threads(1)

from iql_torch.train import native  # noqa: E402
from iql_torch.learn import ABLATIONS, ALGOS  # noqa: E402
from iql_torch.cli import main  # noqa: E402
from iql_torch.experiments import dump_toml, loads_toml  # noqa: E402
from iql_torch.world import GridMap  # noqa: E402
from iql_torch.world import GridProblem  # noqa: E402
from iql_torch.experiments import ProgressBar, ReproduceSettings, algo_configs, prepare, run_reproduction, summarise
from iql_torch.train import Checkpoint, TrainResult, load_checkpoint, subset_problem, train_tabular
from iql_torch.train import TorchLoop, TrainSettings  # noqa: E402

from helpers import assert_same_result  # noqa: E402

OPEN5 = GridMap(torch.zeros(5, 5, dtype=torch.bool), name="open-5")
WALL = GridMap.from_ascii("......\n.##...\n...#..\n.#....\n......", name="wall")


def test_one_batch_of_seeds_times_algorithms_with_paired_seeds():
    prep = prepare(ReproduceSettings(map=OPEN5, start=(0, 0), goal=(4, 3), seeds=3, seed=10, ablations=True))
    names = ["cql", "sarsa", "iql", *ABLATIONS]
    assert prep.names == names and prep.problem.batch == 3 * len(names)
    assert prep.seeds == [10, 11, 12] * len(names)
    assert [c.name for c in prep.configs] == [n for n in names for _ in range(3)]
    assert prep.groups[1] == [3, 4, 5]
    assert prep.optimum["moves"] == 4 and prep.optimum["octile"] == pytest.approx(1 + 3 * math.sqrt(2))


def test_alpha_override_keeps_the_2x_control_at_twice_cql():
    cfgs = algo_configs(["cql", "iql", "cql-2x-alpha"], alpha=0.05, gamma=0.9, q_init=-2.0)
    assert [c.alpha for c in cfgs] == [0.05, 0.05, 0.1]
    assert {c.gamma for c in cfgs} == {0.9} and {c.q_init for c in cfgs} == {-2.0}


def test_subset_problem_keeps_each_env():
    p = GridProblem.build(WALL, starts=[(0, 0), (5, 0), (0, 4)], goals=[(5, 4), (0, 4), (5, 0)], max_steps=[30, 40, 50])
    s = subset_problem(p, [2, 0])
    assert s.batch == 2
    assert s.start_cell.tolist() == [p.start_cell[2].item(), p.start_cell[0].item()]
    assert s.goal_cell.tolist() == [p.goal_cell[2].item(), p.goal_cell[0].item()]
    assert s.max_steps.tolist() == [50, 30]


def _problem(batch):
    return GridProblem.build(WALL, starts=(0, 0), goals=(5, 4), batch_size=batch, max_steps=80)


CFGS = ["cql", "sarsa", "iql", "iql-no-heuristic"]


@pytest.mark.slow
@pytest.mark.skipif(not native.available(), reason="native backend unavailable")
def test_native_sub_batches_equal_one_torch_batch():
    p = _problem(8)
    algos = [a for a in CFGS for _ in range(2)]
    s = TrainSettings(max_episodes=40)
    ref = train_tabular(p, algos, s, seed=[0, 1] * 4, backend="torch")
    one = train_tabular(p, algos, s, seed=[0, 1] * 4, backend="native")
    split = train_tabular(p, algos, s, seed=[0, 1] * 4, backend="native", groups=[[0, 1, 2], [3, 4, 5, 6, 7]],
                          chunks=2)
    assert ref.backend == "torch" and one.backend == split.backend == "native"
    assert len(split.chunk_times) == 4
    assert_same_result(ref, one)
    assert_same_result(ref, split)


def test_torch_progress_callback_reaches_one():
    seen = []
    r = train_tabular(_problem(2), ["iql", "cql"], TrainSettings(max_episodes=15), seed=0, backend="torch",
                      progress=lambda f, t: seen.append(f))
    assert seen[0] == 0.0 and seen[-1] == 1.0 and all(0.0 <= f <= 1.0 for f in seen)
    m = r.metrics  # the last call came when every env had finished: its budget run out, or converged
    assert bool(((m["episodes"] == 15) | m["converged"]).all())


@pytest.mark.slow
def test_checkpoint_resume_equals_an_uninterrupted_run(tmp_path):
    p = _problem(3)
    s = TrainSettings(max_episodes=25)
    algos, seeds = ["iql", "cql", "sarsa"], [4, 5, 6]
    ref = TorchLoop(p, algos, s, seed=seeds).run()
    ck = tmp_path / "ck.pt"
    run = dict(seed=seeds, backend="torch")
    r0 = train_tabular(p, algos, s, **run, checkpoint=Checkpoint(ck, every=97, config={"x": 1}, stop_after=300))
    first = load_checkpoint(ck)["state"]["steps_done"]  # at the end of the chunk of episodes that passes 300 steps
    assert r0.stopped and ck.is_file() and 300 <= first < int(p.max_steps.max()) * 25
    assert not (tmp_path / "ck.pt.tmp").exists()
    r1 = train_tabular(p, algos, s, **run,  # a second interruption
                       checkpoint=Checkpoint(ck, every=500, resume=True, config={"x": 1}, stop_after=200))
    assert r1.stopped and load_checkpoint(ck)["state"]["steps_done"] >= first + 200
    r2 = train_tabular(p, algos, s, **run, checkpoint=Checkpoint(ck, every=500, resume=True, config={"x": 1}))
    assert not r2.stopped
    assert_same_result(ref, r2)
    with pytest.raises(ValueError, match="x is 1 there and 2 now"):
        train_tabular(p, algos, s, **run, checkpoint=Checkpoint(ck, every=10, resume=True, config={"x": 2}))


@pytest.mark.slow
def test_cli_train_resume_matches_uninterrupted(tmp_path, capsys):
    base = ["train", "--map", "empty-8-8", "--start", "0,0", "--goal", "3,2", "--algo", "iql", "--seeds", "2",
            "--episodes", "25", "--quiet"]
    ck = tmp_path / "ck.pt"
    assert main(base + ["--backend", "torch", "--checkpoint", str(ck), "--checkpoint-every", "100", "--stop-after",
                        "200", "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    stopped = re.search(r"stopped after (\d+) steps", out)  # at the end of the chunk of episodes past 200 steps
    assert stopped and int(stopped[1]) >= 200 and not (tmp_path / "a" / "results.json").exists()
    # resuming with a different setting is refused
    assert main(base + ["--alpha", "0.3", "--checkpoint", str(ck), "--resume"]) == 2
    assert f"alpha is {ALGOS['cql'].alpha} there and 0.3 now" in capsys.readouterr().err  # the default alpha there
    # starting over onto an existing checkpoint is refused too
    assert main(base + ["--checkpoint", str(ck)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(base + ["--checkpoint", str(ck), "--checkpoint-every", "100", "--resume", "--out", str(tmp_path / "a")]) == 0
    assert main(base + ["--backend", "torch", "--out", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    a = json.loads((tmp_path / "a" / "results.json").read_text())
    b = json.loads((tmp_path / "b" / "results.json").read_text())
    # --quiet: the result line (what results.json says), no map
    assert f"iql: greedy success {b['summary'][0]['greedy_success']}/2, optimal" in out
    assert "greedy path of seed 0" not in out
    assert a["runs"] == b["runs"] and a["summary"] == b["summary"]
    assert a["format"] == "iql_torch.train/1" and len(a["runs"]) == 2


def test_run_reproduction_summaries_are_consistent():
    rep = run_reproduction(ReproduceSettings(map=OPEN5, start=(0, 0), goal=(4, 3), seeds=3, episodes=120,
                                             algos=("cql", "iql")))
    assert [s["algo"] for s in rep.summary] == ["cql", "iql"] and rep.ablation_summary == []
    for s in rep.summary:
        runs = [r for r in rep.runs if r["algo"] == s["algo"]]
        assert s["runs"] == 3 and s["converged"] == sum(r["converged"] for r in runs)
        assert s["greedy_success"] == sum(r["greedy_reached"] for r in runs)
        ok = [r["greedy_octile"] for r in runs if r["greedy_reached"]]
        if ok:
            assert s["final_octile_mean"] == pytest.approx(sum(ok) / len(ok))
            assert min(ok) >= rep.optimum["octile"] - 1e-9      # nothing beats the planner
    t = rep.timing
    assert t["per_run_amortized_s"] == pytest.approx(t["batch_wall_s"] / 6)


def test_summarise_statistics():
    recs = [
        {"algo": "a", "greedy_reached": True, "greedy_moves": 3, "greedy_octile": 3.0, "greedy_optimal": True,
         "converged": True, "converged_episode": 10, "repeated_moves": 3, "repeated_octile": 3.0, "episodes": 10,
         "total_steps": 50},
        {"algo": "a", "greedy_reached": True, "greedy_moves": 5, "greedy_octile": 5.0, "greedy_optimal": False,
         "converged": False, "converged_episode": None, "repeated_moves": 5, "repeated_octile": 5.0, "episodes": 30,
         "total_steps": 150},
        {"algo": "a", "greedy_reached": False, "greedy_moves": None, "greedy_octile": None, "greedy_optimal": False,
         "converged": True, "converged_episode": 20, "repeated_moves": 4, "repeated_octile": 4.0, "episodes": 20,
         "total_steps": 100},
    ]
    s = summarise(recs, ["a"])[0]
    assert (s["runs"], s["greedy_success"], s["greedy_optimal"], s["converged"]) == (3, 2, 1, 2)
    assert s["final_moves_mean"] == 4.0 and s["final_moves_std"] == pytest.approx(math.sqrt(2))
    assert s["converged_episode_mean"] == 15.0 and s["repeated_octile_mean"] == 3.5   # converged runs only
    assert s["episodes_mean"] == 20.0


def test_toml_writer_round_trips():
    data = {"a": 1, "b": -2.5, "c": 'quote " and \\ back\nslash', "d": [1, 2], "e": ["x", "y"], "f": True,
            "g": float("inf"), "h": None, "with space": 3, "t": {"k": "v", "n": None}}
    back = loads_toml(dump_toml(data, header="hello\nworld"))
    want = {k: v for k, v in data.items() if v is not None}
    want["t"] = {"k": "v"}
    assert back == want


def test_progress_bar_prints_few_lines_when_not_a_tty():
    out = io.StringIO()
    bar = ProgressBar("x", stream=out, lines=4)
    for i in range(1001):
        bar(i / 1000, "t")
    bar.close()
    n = out.getvalue().count("\n")
    assert 2 <= n <= 6
    quiet = io.StringIO()
    ProgressBar("x", stream=quiet, quiet=True)(0.5)
    assert quiet.getvalue() == ""


def test_settings_validation():
    with pytest.raises(ValueError, match="unknown algorithm"):
        ReproduceSettings(algos=("cql", "dqn"))
    with pytest.raises(ValueError, match="twice"):
        ReproduceSettings(algos=("iql", "iql"))
    with pytest.raises(ValueError, match="seeds"):
        ReproduceSettings(seeds=0)
    with pytest.raises(ValueError, match="^repeat must be an integer >= 1, got 0$"):
        ReproduceSettings(repeat=0)
    with pytest.raises(ValueError, match="^backend must be one of auto, torch, native, got the string 'gpu'$"):
        ReproduceSettings(backend="gpu")
    with pytest.raises(ValueError, match=r"^alpha must be a number in \(0, 1\], got 1.5$"):  # as AlgoConfig says it
        ReproduceSettings(alpha=1.5)
    assert ReproduceSettings(q_init="zero").q_init == 0.0
    with pytest.raises(ValueError, match="chunks"):
        ReproduceSettings(chunks=0)
    with pytest.raises(ValueError, match="at least one"):
        ReproduceSettings(algos=())


@pytest.mark.skipif(not native.available(), reason="native backend unavailable")
def test_native_reproduction_is_one_call_by_default_and_chunks_give_the_same_numbers():
    base = dict(map=OPEN5, start=(0, 0), goal=(4, 3), seeds=3, episodes=60, backend="native")
    seen = []
    one = run_reproduction(ReproduceSettings(**base), progress=lambda f, t: seen.append(f))
    assert one.timing["sub_batches"] == 1 and [c[0] for c in one.result.chunk_times] == [list(range(9))]
    assert seen[0] == 0.0 and seen[-1] == 1.0 and seen == sorted(seen)  # one native run: progress per chunk
    assert one.timing["per_algo_s"] == {"cql": None, "sarsa": None, "iql": None}  # not measured
    assert {one.time_per_run(a) for a in ("cql", "sarsa", "iql")} == {(one.timing["per_run_amortized_s"], "batch")}
    per_algo = run_reproduction(ReproduceSettings(**base, chunks=3))
    assert [c[0] for c in per_algo.result.chunk_times] == [[0, 1, 2], [3, 4, 5], [6, 7, 8]]
    assert all(per_algo.time_per_run(a)[1] == "algorithm" for a in ("cql", "sarsa", "iql"))
    six = run_reproduction(ReproduceSettings(**base, chunks=6))
    assert six.timing["sub_batches"] == 6 and all(v is not None for v in six.timing["per_algo_s"].values())
    mixed = run_reproduction(ReproduceSettings(**base, chunks=4))  # contiguous: [0-2] [3-4] [5-6] [7-8]
    assert mixed.timing["sub_batches"] == 4
    assert [mixed.time_per_run(a)[1] for a in ("cql", "sarsa", "iql")] == ["algorithm", "batch", "batch"]
    for r in (per_algo, six, mixed):
        assert_same_result(one.result, r.result)
        assert r.runs == one.runs and r.summary == one.summary


def test_own_wall_time_only_where_measured():
    b = TrainResult(None, [], {}, None, 6.0, backend="native", chunk_times=[([0, 1, 2], 3.0), ([3, 4], 1.0), ([5, 6], 2.0)])
    assert b.own_wall_per_env([0, 1, 2]) == 1.0
    assert b.own_wall_per_env([3, 4, 5, 6]) == 0.75
    assert b.own_wall_per_env([3, 4, 5]) is None           # shares [5, 6] with env 6
    assert b.wall_per_env([5]) == 1.0                        # the amortized share is always known
    assert TrainResult(None, [], {}, None, 4.0, chunk_times=[(list(range(4)), 4.0)]).own_wall_per_env([0, 1]) is None


@pytest.mark.slow
@pytest.mark.skipif(not native.available(), reason="native trainer unavailable")
def test_sub_batches_that_ran_different_episode_counts_merge_into_the_one_batch_result():
    """IQL converges early, CQL runs its whole budget: their sub-batches' histories differ in width."""
    from iql_torch.world import load_shipped

    grid, rows = load_shipped("empty-8-8")
    p = GridProblem.build(grid, starts=rows[0].start, goals=rows[0].goal, batch_size=4)
    algos, s = ["iql", "cql", "iql", "cql"], TrainSettings(max_episodes=400)
    one = train_tabular(p, algos, s, seed=0, backend="native")
    parts = train_tabular(p, algos, s, seed=0, backend="native", groups=[[0, 2], [1, 3]])
    torch_run = train_tabular(p, algos, s, seed=0, backend="torch")
    iql_eps, cql_eps = parts.metrics["episodes"][[0, 2]], parts.metrics["episodes"][[1, 3]]
    assert int(iql_eps.max()) < int(cql_eps.max())  # the two sub-batches' histories differ in width
    assert parts.metrics["steps_history"].shape == (4, int(cql_eps.max()))
    assert bool((parts.metrics["steps_history"][0, int(iql_eps[0]):] == 0).all())  # episodes not run
    assert_same_result(one, parts)
    assert_same_result(one, torch_run)
