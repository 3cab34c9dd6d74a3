"""The command line starts without torch: ``--help``, each command's ``--help`` and argument
errors (a bad value, an unknown flag, conflicting flags, a bad config file) import neither
torch nor TorchRL, TensorDict or Ray, and print what they print with everything loaded."""

import json
import os
import subprocess
import sys

import pytest

from iql_torch.cli import COMMANDS, main

from helpers import help_blocks

HEAVY = ("torch", "torchrl", "tensordict", "ray")
#: the maps an unknown --map's error lists (the envs/ folder's)
_SHIPPED = ("Boston_2_256, empty-16-16, empty-32-32, empty-8-8, maze-32-32-2, paper-25-25, random-32-32-10, "
            "random-64-64-10, room-32-32-4; ROS maps: nav2-depot, turtlebot3-world")

# runs each command line in one fresh interpreter; after each, the heavy packages loaded so far
_PROBE = """
import contextlib, io, json, sys
from iql_torch.cli import main
done = []
for argv in json.loads(sys.argv[1]):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as e:
            rc = e.code
    heavy = sorted({m.split(".")[0] for m in sys.modules} & set(HEAVY))
    done.append({"rc": rc, "out": out.getvalue(), "err": err.getvalue(), "heavy": heavy})
print(json.dumps(done))
""".replace("HEAVY", repr(HEAVY))


@pytest.fixture(scope="module")
def bad_config(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "bad.toml"
    path.write_text("alpha = 5\n", encoding="utf-8")
    return str(path)


def _cases(bad_config):
    return [["--help"]] + [[c, "--help"] for c in COMMANDS] + [
        ["train", "--alpha", "2"],
        ["train", "--bogus"],
        ["train", "--row", "0", "--start", "0,0"],
        ["train", "--algo", "nope"],
        ["train-neural", "--pool", "random:8x8"],
        ["train", "--config", bad_config],
        ["bench-maps"],
        ["demo", "--map", "nope"],
        ["train", "--map", "maps/nope.map"],
        ["bench-maps", "--scen", "nope.scen"],
        ["bench-maps", "--map", "empty-8-8", "--algo", "nope"],
        ["evaluate", "--checkpoint", "nope.pt", "--map", "empty-8-8"],
        ["reproduce", "--device", "tpu"],
    ]


def _fresh(cases):
    env = {**os.environ, "COLUMNS": "100"}
    run = subprocess.run([sys.executable, "-c", _PROBE, json.dumps(cases)], capture_output=True, text=True, env=env,
                         timeout=120, check=True)
    return json.loads(run.stdout)


def _here(capsys, monkeypatch, argv):
    monkeypatch.setenv("COLUMNS", "100")
    try:
        rc = main(argv)
    except SystemExit as e:
        rc = e.code
    out, err = capsys.readouterr()
    return {"rc": rc, "out": out, "err": err}


def test_help_and_argument_errors_import_no_torch_and_print_the_same(capsys, monkeypatch, bad_config):
    cases = _cases(bad_config)
    fresh = _fresh(cases)
    assert [r["heavy"] for r in fresh] == [[]] * len(cases), [(c, r["heavy"]) for c, r in zip(cases, fresh)]
    assert "torch" in sys.modules  # this process has everything loaded: the same text either way
    for argv, got in zip(cases, fresh):
        want = _here(capsys, monkeypatch, argv)
        assert {k: got[k] for k in want} == want, argv
    helps, errors = fresh[: 1 + len(COMMANDS)], fresh[1 + len(COMMANDS):]
    assert all(r["rc"] == 0 and r["out"].startswith("usage: iql-torch") for r in helps)
    assert all(r["rc"] == 2 and r["out"] == "" and len(r["err"].splitlines()) == 1 for r in errors)
    assert [r["err"].strip() for r in errors] == [
        "iql-torch: error: argument --alpha: alpha must be a number in (0, 1], got 2.0 (see 'iql-torch train --help')",
        "iql-torch: error: unrecognized arguments: --bogus (see 'iql-torch --help')",
        "iql-torch: error: --row and --start cannot be given together: --row picks a scenario row, --start/--goal "
        "give the cells themselves",
        "iql-torch: error: unknown algorithm 'nope'; choose from cql, sarsa, iql, iql-no-backtracking, "
        "iql-no-heuristic, iql-cql-epsilon, cql-2x-alpha",
        "iql-torch: error: argument --pool: pool spec 'random:8x8': expected random:HxW:DENSITY (e.g. "
        "random:16x16:0.2), with H, W integers >= 1 and DENSITY in [0, 1) (see 'iql-torch train-neural --help')",
        f"iql-torch: error: {bad_config}: option alpha: alpha must be a number in (0, 1], got 5",
        "iql-torch: error: give --scen FILE and/or --map MAP",
        f"iql-torch: error: map 'nope' is neither an existing file nor a shipped map (shipped: {_SHIPPED})",
        f"iql-torch: error: map 'maps/nope.map' is neither an existing file nor a shipped map (shipped: {_SHIPPED})",
        "iql-torch: error: no scenario file nope.scen",
        "iql-torch: error: unknown algorithm 'nope'; choose from ['cql', 'cql-2x-alpha', 'iql', 'iql-cql-epsilon', "
        "'iql-no-backtracking', 'iql-no-heuristic', 'sarsa']",
        "iql-torch: error: nope.pt: No such file or directory",
        "iql-torch: error: argument --device: unknown device 'tpu' (use cpu, cuda, cuda:N or mps) (see 'iql-torch "
        "reproduce --help')",
    ]
    render = fresh[1 + COMMANDS.index("render")]["out"]
    bench = fresh[1 + COMMANDS.index("bench-maps")]["out"]
    assert "episodes between two frames (default: 50)" in render  # learning_snapshots' every
    assert help_blocks(bench)["--rows"].endswith("(default: 10)")  # run_bench's rows
