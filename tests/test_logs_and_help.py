"""Logs, ``--quiet``, learning curves and ``--help``: progress lines off a terminal, one
``--quiet`` rule for every command, ``train``'s curves.csv / TensorBoard, choices and
defaults in every ``--help``, ``--version``, the warning when ``auto`` drops to the torch
loop for a custom rule, and train-neural's "worse than the random policy" line."""

import csv
import importlib.metadata
import io
import json
import re
import sys
import warnings
from types import SimpleNamespace as NS

import pytest
import torch

torch.set_num_threads(1)

import iql_torch  # noqa: E402
from iql_torch.cli import COMMANDS, OPTIONS, build_parser, main  # noqa: E402
from iql_torch.cli.report import QUIET_HELP, neural_summary, worse_than_random  # noqa: E402
from iql_torch.core.explore import HeuristicRules, TowardGoal  # noqa: E402
from iql_torch.experiments import CURVE_COLUMNS, ProgressBar, ReproduceSettings, curve_rows  # noqa: E402
from iql_torch.train import (  # noqa: E402
    BACKENDS, CAPTURES, Collection, Evaluation, Exploration, MapTask, NeuralSettings, SlowBackendWarning, TorchLoop,
    TrainSettings, native_available, train_tabular,
)
from iql_torch.world import GridProblem  # noqa: E402

from helpers import help_blocks  # noqa: E402

TRAIN = ["train", "--map", "empty-8-8", "--start", "0,0", "--goal", "3,2", "--seeds", "3", "--episodes", "60"]


def run_cli(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


# ----------------------------------------------------------------------------- progress off a terminal
class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def _percents(stream) -> list[float]:
    return [float(line.split()[1].rstrip("%")) for line in stream.getvalue().splitlines()]


def test_a_slow_run_logs_at_least_every_30_s():
    # three minutes at 0.0 % .. 1.8 %: the old bar printed one line (0.0 %), then nothing until 25 %
    out, clock = io.StringIO(), Clock()
    bar = ProgressBar("train", stream=out, clock=clock)
    assert not bar.tty
    times = []
    for i in range(0, 181, 5):
        clock.t = float(i)
        before = out.getvalue().count("\n")
        bar(i / 10000, "working")
        if out.getvalue().count("\n") > before:
            times.append(i)
    assert times[0] == 0 and all(b - a <= 35 for a, b in zip(times, times[1:])) and times[-1] >= 150, times
    assert all(b - a >= 30 for a, b in zip(times, times[1:])), times  # and not more often than that


def test_a_fast_run_logs_every_5_percent():
    out, clock = io.StringIO(), Clock()
    bar = ProgressBar("train", stream=out, clock=clock)
    for i in range(101):  # no time passes: only the 5 % steps print
        bar(i / 100)
    assert _percents(out) == [float(p) for p in range(0, 101, 5)]


def test_a_terminal_redraws_one_line_and_quiet_prints_nothing():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty, quiet = Tty(), io.StringIO()
    bar = ProgressBar("t", stream=tty)
    for f in (0.0, 0.5, 1.0):
        bar(f)
    bar.close()
    assert tty.getvalue().count("\r") == 3 and tty.getvalue().count("\n") == 1
    q = ProgressBar("t", stream=quiet, quiet=True)
    q(0.5)
    q.close()
    assert quiet.getvalue() == ""


# ----------------------------------------------------------------------------- --quiet, one rule
def test_every_command_takes_quiet_with_the_same_meaning():
    for command in COMMANDS:
        quiet = [o for o in OPTIONS[command] if o.flag == "--quiet"]
        assert len(quiet) == 1 and quiet[0].help == QUIET_HELP, command


def test_train_quiet_prints_the_result_lines_only(tmp_path, capsys):
    rc, out, err = run_cli(capsys, *TRAIN, "--quiet", "--out", str(tmp_path / "q"))
    assert rc == 0 and err == "", err
    lines = out.splitlines()
    assert lines[0].startswith("empty-8-8: iql, start (0, 0), goal (3, 2)")
    assert re.fullmatch(r"iql: greedy success \d/3, optimal \d/3, converged \d/3 at episode .*; final path .* octile",
                        lines[1]), lines[1]
    assert lines[2] == f"wrote {tmp_path / 'q' / 'results.json'}, {tmp_path / 'q' / 'curves.csv'}"
    assert len(lines) == 3  # no table, no map
    # without --quiet: the progress on stderr, the table and the map on stdout
    rc, out, err = run_cli(capsys, *TRAIN, "--out", str(tmp_path / "loud"))
    assert rc == 0 and err.startswith("train ")
    assert "Algorithm  Final path, moves" in out and "greedy path of seed 0:" in out and "S" in out


def test_the_other_commands_follow_the_rule(tmp_path, capsys):
    rc, out, err = run_cli(capsys, "demo", "--map", "empty-8-8", "--start", "0,0", "--goal", "3,2", "--episodes",
                           "60", "--quiet")
    assert rc == 0 and err == "" and len(out.splitlines()) == 1 and out.startswith("IQL on empty-8-8")
    rc, out, err = run_cli(capsys, "bench-maps", "--map", "empty-8-8", "--rows", "3", "--episodes", "60", "--quiet")
    assert rc == 0 and err == "", err
    assert len(out.splitlines()) == 2 and out.splitlines()[1].startswith("success "), out  # title, overall
    rc, out, err = run_cli(capsys, "reproduce", "--map", "empty-8-8", "--seeds", "2", "--episodes", "40",
                           "--algos", "cql,iql", "--no-figures", "--quiet", "--out", str(tmp_path / "r"))
    assert rc == 0 and err == "", err
    lines = out.splitlines()
    assert [x.split(":")[0] for x in lines[1:3]] == ["cql", "iql"] and "Algorithm" not in out
    assert lines[3].startswith("batch training wall time") and lines[4].startswith("wrote 5 files") and len(lines) == 5


# ----------------------------------------------------------------------------- learning curves
def test_train_writes_the_learning_curves_the_result_recorded(tmp_path, capsys):
    out = tmp_path / "t"
    assert run_cli(capsys, *TRAIN, "--quiet", "--out", str(out))[0] == 0
    with open(out / "curves.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == CURVE_COLUMNS
    runs = json.loads((out / "results.json").read_text())["runs"]
    for b, run in enumerate(runs):
        mine = [r for r in rows[1:] if r[0] == str(b)]
        assert all(r[1] == run["algo"] and r[2] == str(run["seed"]) for r in mine)
        assert [int(r[3]) for r in mine] == list(range(1, run["episodes"] + 1))
        assert sum(int(r[4]) for r in mine) == run["total_steps"]
        assert sum(int(r[5]) for r in mine) == run["successes"]
        if run["converged"]:  # the repeated path's episodes end the curve at the goal
            assert mine[-1][5] == "1"


def test_curve_rows_are_the_history_tensors():
    p = GridProblem.build(torch.zeros(3, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 2), batch_size=2)
    r = TorchLoop(p, ["cql", "iql"], TrainSettings(max_episodes=40), seed=[3, 4]).run()
    rows = list(curve_rows(r, [3, 4]))
    m = r.metrics
    for b in range(2):
        mine = [x for x in rows if x[0] == b]
        n = int(m["episodes"][b])
        assert [x[4] for x in mine] == m["steps_history"][b, :n].tolist()
        assert [x[5] for x in mine] == m["success_history"][b, :n].int().tolist()
        assert {(x[1], x[2]) for x in mine} == {(r.algos[b], [3, 4][b])}


class _Writer:
    scalars = []

    def __init__(self, log_dir):
        self.run = log_dir.rsplit("/", 1)[-1]

    def add_scalar(self, tag, value, step):
        _Writer.scalars.append((self.run, tag, value, step))

    def close(self):
        pass


def test_train_tensorboard_logs_the_same_curves(tmp_path, capsys, monkeypatch):
    import iql_torch.experiments as experiments
    import iql_torch.experiments.curves as curves

    monkeypatch.setattr(curves, "tensorboard_writer_class", lambda: _Writer)
    monkeypatch.setattr(experiments, "tensorboard_writer_class", lambda: _Writer)  # where the command reads it
    _Writer.scalars = []
    out = tmp_path / "t"
    rc, o, err = run_cli(capsys, *TRAIN, "--seeds", "1", "--quiet", "--tensorboard", "--out", str(out))
    assert rc == 0, err
    with open(out / "curves.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    steps = [(run, v, s) for run, tag, v, s in _Writer.scalars if tag == "episode/steps"]
    assert steps == [("run0-iql-seed0", int(r["steps"]), int(r["episode"])) for r in rows]
    assert o.splitlines()[-1].endswith(f"{out / 'curves.csv'}, {out / 'tb'}")


def test_train_tensorboard_missing_is_one_error_line_before_any_training(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # import fails as without the package
    rc, out, err = run_cli(capsys, *TRAIN, "--quiet", "--tensorboard", "--out", str(tmp_path / "t"))
    assert rc == 2 and len(err.splitlines()) == 1
    assert "--tensorboard needs the tensorboard package" in err and ".[tensorboard]" in err
    assert not (tmp_path / "t" / "results.json").exists()


# ----------------------------------------------------------------------------- --help and --version
@pytest.mark.parametrize("command", COMMANDS)
def test_every_option_shows_its_choices_and_its_default(capsys, monkeypatch, command):
    monkeypatch.setenv("COLUMNS", "400")
    assert main([command, "--help"]) == 0
    blocks = help_blocks(capsys.readouterr().out)
    for o in OPTIONS[command]:
        if o.hidden:
            continue
        text = blocks[o.flag]
        choices = getattr(o.conv, "choices", None)
        if choices:
            assert f"choices: {', '.join(map(str, choices))}" in text, text
        if o.default is not None and o.default is not False:
            d = ",".join(map(str, o.default)) if isinstance(o.default, tuple) else o.default
            assert text.endswith(f"default: {d})"), text


def test_the_choices_come_from_where_they_are_defined(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "400")
    assert main(["train", "--help"]) == 0
    b = help_blocks(capsys.readouterr().out)
    assert f"choices: {', '.join(BACKENDS)}; default: auto" in b["--backend"]
    assert f"choices: {', '.join(CAPTURES)}; default: none" in b["--capture"]
    assert "choices: prioritized, random" in b["--planning"]
    assert f"else {ReproduceSettings().map})" in b["--map"]  # the map train uses without --map / --scen
    assert "--seed S is the first seed" in b["--seeds"] and "--seeds N is how many runs" in b["--seed"]
    assert main(["train-neural", "--help"]) == 0
    b = help_blocks(capsys.readouterr().out)
    assert "choices: mlp, onehot, conv, vin" in b["--net"] and "choices: adam, sgd" in b["--optimizer"]
    assert "choices: 4, 8" in b["--n-actions"]


def test_version(capsys):
    assert main(["--version"]) == 0
    out = capsys.readouterr().out.strip()
    assert out == f"iql-torch {iql_torch.__version__}" == f"iql-torch {importlib.metadata.version('iql_torch')}"
    assert build_parser().parse_args(["train"]).command == "train"  # --version does not disturb the commands


# ----------------------------------------------------------------------------- auto -> torch for a custom rule
def _legal(ctx):
    return ctx.legal


@pytest.mark.skipif(not native_available(), reason="the native trainer does not build here: auto is torch anyway")
def test_auto_says_when_a_custom_rule_drops_it_to_the_torch_loop():
    p = GridProblem.build(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1))
    custom, built_in = HeuristicRules([_legal, TowardGoal(0)]), HeuristicRules([TowardGoal(0)])
    with pytest.warns(SlowBackendWarning, match=r"torch loop, not the native trainer: .*_legal.*100x slower"):
        r = train_tabular(p, "iql", TrainSettings(max_episodes=5), rules=custom)
    assert r.greedy.reached.numel() == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning: the built-in rules (native), or the torch loop chosen
        train_tabular(p, "iql", TrainSettings(max_episodes=5), rules=built_in)
        train_tabular(p, "iql", TrainSettings(max_episodes=5), rules=custom, backend="torch")


# ----------------------------------------------------------------------------- worse than random
SETTINGS = NeuralSettings(task=MapTask("empty-16-16"), collection=Collection(num_envs=8),
                          evaluation=Evaluation(n_eval=64), exploration=Exploration(mode="egreedy"))
STAGED = NeuralSettings(task=MapTask("empty-16-16"), collection=Collection(num_envs=8),
                        evaluation=Evaluation(n_eval=64), exploration=Exploration(mode="staged"))


def _result(final, random):
    return NS(frames=40000, fps=1000.0, wall=40.0, final_success=final, random_success=random, final_gap=0.05)


def test_the_summary_says_when_the_net_is_worse_than_random():
    lines = neural_summary(SETTINGS, _result(0.0625, 0.238), "o")
    assert lines[2].startswith("worse than the random policy (0.062 < 0.238): ") and "--frames" in lines[2]
    assert len(lines) == 4 and lines[3].startswith("wrote ")
    assert len(neural_summary(SETTINGS, _result(0.5, 0.238), "o")) == 3
    assert worse_than_random(0.238, 0.238) is None and worse_than_random(float("nan"), 0.2) is None
    line = neural_summary(STAGED, _result(0.0625, 0.238), "o")[2]  # no advice to use what the run used
    assert line.startswith("worse than the random policy") and "--exploration" not in line and "--frames" in line
    assert "--exploration staged" in lines[2]


def test_train_neural_prints_the_line(tmp_path, capsys, monkeypatch):
    import iql_torch.rl as rl

    monkeypatch.setattr(rl, "train_neural", lambda settings, out, **kw: _result(0.0625, 0.238))
    rc, out, err = run_cli(capsys, "train-neural", "--map", "empty-16-16", "--algo", "dqn", "--frames", "40000",
                           "--out", str(tmp_path / "n"), "--quiet")
    assert rc == 0, err
    assert "worse than the random policy (0.062 < 0.238)" in out.splitlines()[2]
