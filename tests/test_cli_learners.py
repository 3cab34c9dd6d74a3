"""The options of the larger-map learners on the command line (--shaping, --trace-lambda,
--planning-steps, --planning, --max-env-steps, --time-limit): each reaches the trainer (the
command's numbers equal the Python API's for the same config and differ from the default run),
is recorded, and is checked."""

import json

import pytest
import torch

torch.set_num_threads(1)

from iql_torch.cli import main  # noqa: E402
from iql_torch.learn import AlgoConfig  # noqa: E402
from iql_torch.experiments import algo_configs, run_bench  # noqa: E402
from iql_torch.train import TrainSettings, train_tabular  # noqa: E402
from iql_torch.world import GridProblem, load_shipped  # noqa: E402

BENCH = ["bench-maps", "--map", "room-32-32-4", "--rows", "3", "--episodes", "60", "--max-steps", "300", "--quiet"]
API = dict(map_spec="room-32-32-4", rows=3, train=TrainSettings(max_episodes=60), max_steps=300)


def _bench(tmp_path, *extra):
    out = tmp_path / f"b{len(list(tmp_path.iterdir()))}.json"
    assert main([*BENCH, *extra, "--json", str(out)]) == 0
    return json.loads(out.read_text())


def _trained(res):
    return [(r["env_steps"], r["episodes"], r["reached"], r["octile"]) for r in res["rows"]]


@pytest.mark.parametrize("flag,value,key", [
    ("--shaping", "octile", "shaping"),
    ("--trace-lambda", "0.8", "trace_lambda"),
    ("--planning-steps", "3", "planning_steps"),
])
def test_a_learner_option_reaches_the_configs(tmp_path, flag, value, key):
    base = _bench(tmp_path)
    res = _bench(tmp_path, flag, value)
    assert res["settings"][key] == (value if key == "shaping" else type(base["settings"][key])(value))
    # the command's numbers are the Python API's for the same option ...
    kw = {key: res["settings"][key]}
    api = run_bench(**API, learner=AlgoConfig(**kw))
    assert _trained(res) == _trained(api)
    # ... and the option changed the learning
    assert _trained(res) != _trained(base)


def test_the_planning_kind_reaches_the_configs(tmp_path):
    pri = _bench(tmp_path, "--planning-steps", "3")
    rnd = _bench(tmp_path, "--planning-steps", "3", "--planning", "random")
    assert (pri["settings"]["planning"], rnd["settings"]["planning"]) == ("prioritized", "random")
    assert _trained(rnd) == _trained(run_bench(**API, learner=AlgoConfig(planning_steps=3, planning="random")))
    assert _trained(pri) != _trained(rnd)


def test_max_env_steps_is_a_budget_per_row(tmp_path):
    base = _bench(tmp_path)
    budget = 500
    res = _bench(tmp_path, "--max-env-steps", str(budget))
    assert res["settings"]["max_env_steps"] == budget
    for b, r in zip(base["rows"], res["rows"]):
        # a row that needed fewer steps is untouched; the others stop at the budget exactly
        assert r["env_steps"] == min(b["env_steps"], budget)
        if b["env_steps"] <= budget:
            assert (r["episodes"], r["reached"], r["octile"]) == (b["episodes"], b["reached"], b["octile"])


def test_a_time_limit_stops_the_batch_and_says_which_rows(tmp_path):
    res = _bench(tmp_path, "--time-limit", "1e-6", "--episodes", "3000")
    assert res["settings"]["time_limit"] == 1e-6
    assert all(r["time_limited"] for r in res["rows"])
    assert all(r["episodes"] < 3000 for r in res["rows"])
    assert "time_limited" not in _bench(tmp_path)["rows"][0]


def test_reproduce_records_the_options_and_trains_with_them(tmp_path):
    out = tmp_path / "rep"
    args = ["reproduce", "--map", "empty-8-8", "--start", "0,0", "--goal", "7,5", "--seeds", "2", "--algos", "cql,iql", "--episodes", "40",
            "--trace-lambda", "0.5", "--max-env-steps", "300", "--quiet", "--no-figures", "--backend", "torch",
            "--out", str(out)]
    assert main(args) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["settings"]["trace_lambda"] == 0.5 and res["settings"]["max_env_steps"] == 300
    assert res["algo_configs"]["iql"]["trace_lambda"] == 0.5
    # the same batch through the Python API
    m, _ = load_shipped("empty-8-8")
    cfgs = algo_configs(["cql", "cql", "iql", "iql"], trace_lambda=0.5)
    p = GridProblem.build(m, starts=(0, 0), goals=(7, 5), batch_size=4)
    r = train_tabular(p, cfgs, TrainSettings(max_episodes=40, max_env_steps=300), seed=[0, 1, 0, 1], backend="torch")
    assert [run["total_steps"] for run in res["runs"]] == r.metrics["total_steps"].tolist()
    assert max(r.metrics["total_steps"].tolist()) <= 300


@pytest.mark.parametrize("argv,message", [
    (["--trace-lambda", "1.5"], "--trace-lambda: trace_lambda must be a number in [0, 1], got 1.5"),
    (["--shaping", "manhattan"], "--shaping: shaping must be None or one of octile, exact, got 'manhattan'"),
    (["--planning", "sometimes"], "--planning: planning must be one of prioritized, random, got 'sometimes'"),
    (["--planning-steps", "-1"], "--planning-steps: planning_steps must be an integer >= 0, got -1"),
    (["--max-env-steps", "0"], "--max-env-steps: max_env_steps must be None or an integer in [1, 2**62], got 0"),
    (["--time-limit", "0"], "--time-limit: time_limit must be None or a number > 0, got 0.0"),
])
def test_bad_values_are_usage_errors(capsys, argv, message):
    assert main([*BENCH, *argv]) == 2
    assert message in capsys.readouterr().err


def test_watkins_traces_with_sarsa_name_the_problem(capsys, tmp_path):
    rc = main(["reproduce", "--map", "empty-8-8", "--seeds", "1", "--episodes", "5", "--trace-lambda", "0.5",
               "--quiet", "--no-figures", "--out", str(tmp_path / "r")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "trace_lambda" in err and "sarsa" in err


def test_a_checkpoint_refuses_other_learner_options_but_not_another_time_limit(tmp_path, capsys):
    ck = tmp_path / "ck.pt"
    base = ["train", "--map", "empty-8-8", "--seeds", "1", "--episodes", "400", "--quiet", "--backend", "torch",
            "--checkpoint", str(ck), "--checkpoint-every", "50"]
    assert main([*base, "--shaping", "octile", "--out", str(tmp_path / "a"), "--stop-after", "60"]) == 0
    capsys.readouterr()
    assert main([*base, "--out", str(tmp_path / "b"), "--resume"]) == 2
    assert "shaping is 'octile' there and None now" in capsys.readouterr().err
    assert main([*base, "--shaping", "octile", "--out", str(tmp_path / "c"), "--resume", "--time-limit", "100"]) == 0
