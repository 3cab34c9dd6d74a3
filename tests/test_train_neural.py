"""train_neural: settings checks, files written, exact resume, evaluation, the CLI, learning."""

from __future__ import annotations

import json
import math
import os
import re
import signal

import pytest
import torch

from iql_torch.core.grid import step_cells
from iql_torch.rl import (GridWorldEnv, NeuralSettings, OneHotQ, evaluate_greedy, masked_q_actor, random_success_rate,
                          train_neural)
from iql_torch.train import (DQN, EBU, Collection, ConvNet, Evaluation, Exploration, MapTask, NeuralIQL, PoolTask,
                             TrainingInterrupted)
from iql_torch.world import GridMap, distance_to_goal, load_shipped, split_pairs

TINY = dict(frames=256, envs=4, frames_per_batch=32, n_eval=8, eval_every=128, hidden=(16,), max_steps=12)


def _tiny(**kw) -> NeuralSettings:
    """Tiny settings from train-neural's options (their CLI names)."""
    kw = {**TINY, **kw}
    kw.setdefault("batch_size", 8 if kw.get("algo", "dqn") == "dqn" else 2)
    return NeuralSettings.from_options(kw)


def _same_curve(a, b) -> bool:
    return len(a) == len(b) and all(
        fa == fb and sa == sb and (ga == gb or (math.isnan(ga) and math.isnan(gb))) for (fa, sa, ga), (fb, sb, gb) in
        zip(a, b))


def _ck(path):
    return torch.load(path / "checkpoint.pt", map_location="cpu", weights_only=True)


# ---------------------------------------------------------------------- settings

@pytest.mark.parametrize("kw, words", [
    (dict(algo="sarsa"), "algo"),
    (dict(net="cnn"), "net"),
    (dict(exploration="boltzmann"), "mode must be None or one of egreedy, staged"),
    (dict(envs=0), "num_envs"),
    (dict(envs=3, frames_per_batch=32), "multiple of num_envs"),
    (dict(frames=0), "frames"),
    (dict(target_update=1.5), "target_update"),
    (dict(target_update=0), "target_update"),
    (dict(algo="ebu", double_dqn=True), "double_dqn"),
    (dict(hidden=()), "hidden"),
    (dict(eps_decay=0.0), "eps_decay"),
    (dict(gamma=1.5), "gamma"),
    (dict(lr=-1.0), "lr"),
    (dict(batch_size=0), "batch_size"),
    (dict(n_actions=6), "n_actions"),
])
def test_settings_refuse_bad_values_naming_them(kw, words):
    with pytest.raises(ValueError, match=words):
        NeuralSettings.from_options(kw)


def test_settings_defaults_resolve():
    assert NeuralSettings(algo=NeuralIQL()).resolved_exploration() == "staged"
    assert NeuralSettings(algo=EBU()).resolved_exploration() == "egreedy"
    assert NeuralSettings(algo=DQN(), exploration=Exploration(mode="staged")).resolved_exploration() == "staged"
    assert NeuralSettings().resolved_exploration() == "staged"  # dqn on a fixed map
    assert NeuralSettings(exploration=Exploration(mode="egreedy")).resolved_exploration() == "egreedy"
    assert NeuralSettings(task=PoolTask("random:8x8:0.2"), net=ConvNet()).resolved_exploration() == "egreedy"
    assert DQN(target_update=100.0).target_update == 100 and DQN(target_update=0.5).target_update == 0.5
    assert (DQN().resolved_batch_size(), NeuralIQL().resolved_batch_size()) == (64, 4)
    with pytest.raises(ValueError, match="map"):
        train_neural(_tiny(map="no-such-map"))


def test_a_settings_record_rebuilds_the_same_settings_and_refuses_what_does_not_fit():
    from iql_torch.train import RunIO, VINNet

    s = NeuralSettings(task=PoolTask("random:6x6:0.3"), net=VINNet(k=5, kernel="fixed", discount=0.9),
                       algo=NeuralIQL(beta=0.25, target_update=0.5), exploration=Exploration(eps_end=0.1),
                       collection=Collection(frames=64, num_envs=2, frames_per_batch=8, n_actions=4),
                       evaluation=Evaluation(n_eval=3, every=16), io=RunIO(checkpoint_every=32), seed=7)
    rec = s.to_record()
    assert rec["task"] == {"kind": "pool", "spec": "random:6x6:0.3"} and rec["algo"]["kind"] == "iql"
    assert rec["net"]["k"] == 5 and rec["collection"]["n_actions"] == 4 and rec["seed"] == 7
    assert NeuralSettings.from_record(rec) == s
    assert NeuralSettings.from_record({"seed": 7}) == NeuralSettings(seed=7)  # a part left out: its defaults
    for bad, words in (({**rec, "net": {**rec["net"], "k": 0}}, "VINNet.k must be an integer >= 1"),
                       ({**rec, "net": {**rec["net"], "width": 3}}, "net: unknown field(s) ['width'] of VINNet"),
                       ({**rec, "algo": {"kind": "sarsa"}}, "algo: kind must be one of dqn, ebu, iql"),
                       ({**rec, "net": {"kind": "mlp"}}, "net 'mlp' does not fit pool 'random:6x6:0.3'"),
                       ({**rec, "io": [1]}, "io: a list, not a dict")):
        with pytest.raises(ValueError, match=re.escape(words)):
            NeuralSettings.from_record(bad)


def test_pairs_from_the_map_or_a_scenario_file():
    from iql_torch.rl.tasks import make_pairs
    from iql_torch.world import load_scenarios, shipped_path

    grid, _ = load_shipped("empty-8-8")
    train, held = make_pairs(NeuralSettings(evaluation=Evaluation(n_eval=10)), grid)
    assert held.shape == (10, 2, 2) and train.shape[0] == 64 * 63 - 10
    seen = {tuple(p.flatten().tolist()) for p in train}
    assert not any(tuple(p.flatten().tolist()) in seen for p in held)
    rows = load_scenarios(shipped_path("empty-8-8-even-1.scen"), grid)
    scen = {(r.start, r.goal) for r in rows if r.start != r.goal}
    scen_task = MapTask(scen="empty-8-8-even-1.scen", n_train=20)
    train, held = make_pairs(NeuralSettings(task=scen_task, evaluation=Evaluation(n_eval=5)), grid)
    got = [(tuple(s), tuple(g)) for s, g in torch.cat((train, held)).tolist()]
    assert held.shape[0] == 5 and train.shape[0] == 20 and len(set(got)) == 25 and set(got) <= scen
    with pytest.raises(ValueError, match="scen"):
        make_pairs(NeuralSettings(task=MapTask(scen="empty-8-8-even-1.scen"), evaluation=Evaluation(n_eval=len(scen))),
                   grid)


# ---------------------------------------------------------------------- a run and its files

def test_tiny_run_writes_results_csv_and_checkpoint(tmp_path):
    seen = []
    r = train_neural(_tiny(algo="iql"), tmp_path, progress=lambda f, t: seen.append(f))
    assert [f for f, _, _ in r.curve] == [0, 128, 256] and r.frames == 256
    assert seen[0] == 0.0 and seen[-1] == 1.0 and seen == sorted(seen)
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["frames"] == 256 and data["settings"]["algo"]["kind"] == "iql" and len(data["curve"]) == 3
    assert data["final_success"] == r.final_success and 0.0 <= r.random_success <= 1.0
    rows = (tmp_path / "log" / "scalars" / "eval_success.csv").read_text().split()
    assert rows[0] == "frames,eval_success" and [int(x.split(",")[0]) for x in rows[1:]] == [0, 128, 256]
    ck = _ck(tmp_path)
    assert ck["format"] == "iql_torch.train-neural/3" and ck["frames"] == 256
    assert r.updates == ck["learner"]["updates"] > 0
    with pytest.raises(ValueError, match="algo"):  # a resume with other settings names them
        train_neural(_tiny(algo="dqn"), tmp_path, resume=True)


def test_resumed_logs_keep_one_header_and_no_rows_past_the_checkpoint(tmp_path):
    s = _tiny(frames=256)
    train_neural(s, tmp_path, stop_after=100)  # checkpoint at 128
    f = tmp_path / "log" / "scalars" / "eval_success.csv"
    f.write_text(f.read_text() + "192,0.5\n")  # a row a killed run wrote after its checkpoint
    train_neural(s, tmp_path, resume=True)
    rows = f.read_text().splitlines()
    assert rows[0] == "frames,eval_success" and [int(r.split(",")[0]) for r in rows[1:]] == [0, 128, 256]
    loss = (tmp_path / "log" / "scalars" / "loss.csv").read_text().splitlines()
    steps = [int(r.split(",")[0]) for r in loss[1:]]
    assert loss[0] == "frames,loss" and steps == sorted(steps) and len(steps) == len(set(steps)) > 0


@pytest.mark.parametrize("algo", ["dqn", "ebu"])
def test_exact_resume(tmp_path, algo):
    s = _tiny(algo=algo, frames=256)
    a = train_neural(s, tmp_path / "a")
    part = train_neural(s, tmp_path / "b", stop_after=100)  # the first batch boundary past it: 128
    assert part.frames == 128 and _ck(tmp_path / "b")["frames"] == 128
    b = train_neural(s, tmp_path / "b", resume=True)
    assert b.frames == a.frames == 256 and b.updates == a.updates
    assert _same_curve(a.curve, b.curve)
    ca, cb = _ck(tmp_path / "a"), _ck(tmp_path / "b")
    for k, v in ca["learner"]["loss"].items():  # online and target parameters
        assert torch.equal(v, cb["learner"]["loss"][k]), k
    for k, v in ca["env_state"].items():
        assert torch.equal(v, cb["env_state"][k]), k
    assert torch.equal(ca["tracker"]["episode"], cb["tracker"]["episode"])


def test_ctrl_c_writes_a_checkpoint_that_resumes_exactly(tmp_path):
    s = _tiny(frames=256)
    a = train_neural(s, tmp_path / "a")

    def interrupt(fraction, text):
        if 0 < fraction < 1:  # the first evaluation, half-way
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(TrainingInterrupted) as e:
        train_neural(s, tmp_path / "b", progress=interrupt)
    assert e.value.checkpoint == tmp_path / "b" / "checkpoint.pt" and 0 < e.value.steps_done < 256
    b = train_neural(s, tmp_path / "b", resume=True)
    assert _same_curve(a.curve, b.curve)
    ca, cb = _ck(tmp_path / "a"), _ck(tmp_path / "b")
    assert all(torch.equal(v, cb["learner"]["loss"][k]) for k, v in ca["learner"]["loss"].items())


def test_checkpoint_every(tmp_path):
    seen = {}

    def look(fraction, text):  # at the evaluation of frame 128 the last checkpoint is frame 64's
        if (tmp_path / "checkpoint.pt").exists():
            seen[fraction] = _ck(tmp_path)["frames"]

    train_neural(_tiny(frames=192, eval_every=128, checkpoint_every=64), tmp_path, progress=look)
    assert seen[128 / 192] == 64 and seen[1.0] == 128 and _ck(tmp_path)["frames"] == 192  # the last one at the end
    with pytest.raises(ValueError, match="out directory"):
        train_neural(_tiny(checkpoint_every=64))


# ---------------------------------------------------------------------- evaluation

MAZE = GridMap.from_ascii("""
.....
.###.
...#.
.#...
""")


def test_evaluation_of_the_planners_policy_is_perfect():
    """A one-hot Q set to minus the planner's cost-to-go picks optimal moves: success 1, gap 0."""
    train, held = split_pairs(MAZE, n_eval=20, seed=1)
    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(4, 0))
    s, w, a_n = env.n_cells, env.width, env.n_actions
    cells = torch.arange(s)
    goals_xy = torch.stack((cells % w, cells // w), -1)
    dist = distance_to_goal(MAZE, goals_xy).reshape(s, s)  # [goal, cell]
    net = OneHotQ(s, a_n, goal_width=w, init=-1e9)
    for a in range(a_n):
        nxt, bumped, moved = step_cells(env.problem.tables, torch.zeros(s, dtype=torch.int64), cells, torch.full((s,), a))
        q = -(moved.to(torch.float64) + dist[:, nxt])  # [goal, cell]
        q = torch.where(bumped.unsqueeze(0) | torch.isinf(q), -1e9, q)
        net.module.weight.data.view(s, s, a_n)[:, :, a] = q.t().to(torch.float32)  # row = cell * S + goal
    ev = evaluate_greedy(MAZE, held, masked_q_actor(net), max_steps=40)
    assert ev.success == 1.0 and ev.reached.all()
    assert ev.gap == pytest.approx(0.0, abs=1e-9)
    assert torch.allclose(ev.length, ev.optimum)


def test_evaluation_counts_a_policy_that_always_goes_east():
    """East every step: exactly the pairs with the goal due east along a free row succeed."""
    _, held = split_pairs(MAZE, n_eval=30, seed=2)
    east = lambda td: td.set("action", torch.zeros(td.shape, dtype=torch.int64))  # noqa: E731
    ev = evaluate_greedy(MAZE, held, east, max_steps=10)
    free = ~MAZE.obstacles
    want = []
    for (sx, sy), (gx, gy) in held.tolist():
        want.append(sy == gy and gx > sx and bool(free[sy, sx:gx + 1].all()))
    assert ev.reached.tolist() == want
    assert ev.success == pytest.approx(sum(want) / len(want))
    assert ev.gap == pytest.approx(0.0) if any(want) else math.isnan(ev.gap)


def test_random_success_rate():
    corridor = GridMap.from_ascii("..")  # from (0, 0) the only legal move is east, onto the goal
    assert random_success_rate(corridor, torch.tensor([[[0, 0], [1, 0]]]), max_steps=1, repeats=5) == 1.0
    grid, _ = load_shipped("empty-8-8")
    _, held = split_pairs(grid, n_eval=32, seed=0)
    short, long = (random_success_rate(grid, held, max_steps=m, seed=3) for m in (2, 200))
    assert short < long  # more steps, more random hits (a pair at distance > 2 cannot succeed in 2)
    with pytest.raises(ValueError, match="pairs"):
        random_success_rate(grid, torch.zeros(3, 2), max_steps=5)


# ---------------------------------------------------------------------- the command line

def test_cli_train_neural_defaults_are_neural_settings():
    from iql_torch.cli import build_parser, resolve_options
    from iql_torch.train import VINNet

    assert vars(build_parser().parse_args(["train-neural"])) == {"command": "train-neural"}
    opts, _ = resolve_options("train-neural", {})
    run_only = ("out", "resume", "tensorboard", "threads", "quiet", "recipe", "given")
    assert NeuralSettings.from_options({k: v for k, v in opts.items() if k not in run_only}) == NeuralSettings()
    assert (opts["vin_k"], opts["vin_init"], opts["envs"], opts["beta"], opts["pool"]) == (
        VINNet().k, VINNet().init, Collection().num_envs, EBU().beta, None)
    opts, _ = resolve_options("train-neural", {"pool": "random:8x8:0.2", "net": "vin", "vin_k": 3, "algo": "iql"})
    s = NeuralSettings.from_options({k: v for k, v in opts.items() if k not in run_only})
    assert s.task == PoolTask("random:8x8:0.2") and s.net == VINNet(k=3) and s.algo == NeuralIQL()


def test_cli_train_neural_end_to_end(tmp_path, capsys):
    from iql_torch.cli import main

    out = tmp_path / "run"
    argv = ["train-neural", "--map", "empty-8-8", "--net", "onehot", "--algo", "ebu", "--frames", "128", "--envs", "4",
            "--frames-per-batch", "32", "--n-eval", "8", "--max-steps", "12", "--batch-size", "2", "--seed", "1",
            "--out", str(out), "--quiet"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "greedy success on 8 held-out pairs" in text and "random policy" in text and "128 frames" in text
    data = json.loads((out / "results.json").read_text())
    assert data["settings"]["net"] == {"kind": "onehot"} and data["settings"]["collection"]["num_envs"] == 4
    assert data["frames"] == 128
    assert (out / "checkpoint.pt").is_file() and (out / "log" / "scalars" / "eval_success.csv").is_file()
    assert main(argv) == 2  # the checkpoint exists: --resume or another --out
    assert "--resume" in capsys.readouterr().err
    assert main(argv + ["--resume", "--frames", "192"]) == 0
    assert json.loads((out / "results.json").read_text())["frames"] == 192
    assert main(["train-neural", "--algo", "sarsa"]) == 2


# ---------------------------------------------------------------------- learning (slow)

@pytest.mark.slow
def test_the_default_dqn_beats_the_random_policy_on_empty_16_16():
    """``train-neural --map empty-16-16 --algo dqn``, every other setting the default (40 000 frames).

    With epsilon-greedy exploration this run ended at 0.06 held-out success against the
    random policy's 0.24; the default (staged for DQN on a fixed map) must beat the random
    policy by 3 binomial standard errors of its rate (64 pairs x 4 episodes).
    """
    r = train_neural(NeuralSettings(task=MapTask("empty-16-16"), algo=DQN()))
    rand = r.random_success
    assert r.frames == 40_000 and r.final_success > rand + 3 * math.sqrt(rand * (1 - rand) / 256), \
        (r.final_success, rand)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["dqn", "ebu"])
def test_short_runs_beat_a_random_policy(algo):
    """Over 3 seeds the greedy success on 64 held-out pairs of empty-8-8 beats a random policy's.

    The random policy's rate is measured on the same pairs and step cap (4 episodes per
    pair); the margin asks the learned rate to exceed it by 3 binomial standard errors.
    """
    rates, rand = [], None
    for seed in range(3):
        r = train_neural(NeuralSettings(algo=DQN() if algo == "dqn" else EBU(), collection=Collection(frames=30_000),
                                        evaluation=Evaluation(every=30_000), seed=seed))
        rates.append(r.final_success)
        rand = r.random_success
    n = 64 * 4
    margin = 3 * math.sqrt(rand * (1 - rand) / n)
    assert min(rates) > rand + margin, (rates, rand)
