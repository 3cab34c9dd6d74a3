"""The native loop's typed boundary: the generated layout header against the Python layout,
the build key following the layout, and the op's groups refused by name when they do not match."""

import re
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

from iql_torch.train import native  # noqa: E402
from iql_torch.train.native import layout  # noqa: E402
from iql_torch.learn import ALGOS  # noqa: E402
from iql_torch.train import TrainSettings  # noqa: E402
from iql_torch.world import GridProblem  # noqa: E402

needs_native = pytest.mark.skipif(not native.available(), reason=f"native trainer unavailable: {native.load_error()!r}")
SOURCE = Path(native.__file__).with_name("fused.cpp")


def _constants(text: str) -> dict:
    """Every ``constexpr <int type> NAME = value;`` and enum item of a header, as ints."""
    found = {k: int(v) for k, v in re.findall(r"constexpr u?int64_t (\w+) = (\d+)(?:ull)?;", text)}
    for body in re.findall(r"enum \w+ : int \{([^}]*)\}", text):
        found.update({k: int(v) for k, v in re.findall(r"(\w+) = (\d+)", body)})
    return found


def test_the_header_declares_every_column_enum_and_constant_of_the_layout():
    got = _constants(layout.header())
    # the packed columns the Python side fills, by hand: the C++ reads these indices
    assert [got[f"AI_{n}"] for n in ("UPDATE_RULE", "SHAPING", "PLANNING_STEPS", "PLANNER", "STRIDE")] == [0, 5, 6, 7, 8]
    assert [got[f"AF_{n}"] for n in ("ALPHA", "GAMMA", "PLANNING_THRESHOLD", "STRIDE")] == [0, 1, 8, 9]
    assert [got[f"ST_{n}"] for n in ("CONVERGED", "EPISODE", "COUNTER", "PATH_LENGTH", "STRIDE")] == [0, 2, 8, 12, 13]
    assert [got[f"RW_{n}"] for n in ("GOAL", "STRAIGHT", "DIAGONAL", "BUMP")] == [0, 1, 2, 3]
    assert (got["UPDATE_SARSA"], got["PLANNER_RANDOM"], got["SCHEDULE_INVERSE"], got["LANE_PLAN"]) == (1, 1, 3, 12)
    assert (got["REPEAT_LIMIT"], got["RNG_GOLD"], got["HASH_P1"], got["HASH_M2"]) == (3, 0x9E3779B, 1000003, 2147483629)
    for cols in (layout.ALGO_INT, layout.ALGO_FLOAT, layout.STATE, layout.REWARD, layout.RULE):
        assert {n: got[f"{cols.prefix}_{n.upper()}"] for n in cols.names} == {n: i for i, n in enumerate(cols.names)}
    assert native.STATE_COLUMNS == layout.STATE.names
    # the op's groups: one spec per tensor, in order, with its C++ dtype and shape
    h = layout.header()
    assert '{"algos", "algo_int", c10::kLong, "B,8", false}' in h and '{"run", "plan_next", c10::kLong, "B,S*A", true}' in h
    assert "SET_FIRST = 6" in h and '"max_env_steps", "first", "last"' in h


def test_the_packing_fills_the_named_columns():
    cfg = ALGOS["iql"].replace(planning_steps=3, planning="random", alpha=0.25)
    ints, floats = layout.ALGO_INT.pack([ALGOS["cql"], cfg]), layout.ALGO_FLOAT.pack([cfg])
    assert ints.dtype == torch.int64 and ints.shape == (2, 8) and floats.shape == (1, 9)
    assert ints[1, layout.ALGO_INT.index("planning_steps")] == 3 and ints[0, layout.ALGO_INT.index("planning_steps")] == 0
    assert ints[1, layout.ALGO_INT.index("planner")] == 1 and ints[1, layout.ALGO_INT.index("heuristic")] == 1
    assert floats[0, layout.ALGO_FLOAT.index("alpha")] == 0.25
    with pytest.raises(ValueError, match="AI has no column 'alpha'"):
        layout.ALGO_INT.index("alpha")


def test_the_loop_reads_columns_by_name_never_by_number():
    src = SOURCE.read_text()
    assert '#include "iql_layout.h"' in src
    # a packed row or state row indexed with a bare number (ib[5], st[3], ai[b * 8 + 5], ...)
    assert re.findall(r"\b(?:ib|fb|st|ai|af|rw|rl|s)\[(?:b \* \d+ \+ )?\d+\]", src) == []
    assert re.findall(r"\b(?:ai|af|rw|sp) \+ b \* \d", src) == []


@needs_native
def test_the_built_header_is_the_layouts():
    assert (native.build_dir() / "iql_layout.h").read_text() == layout.header()


def test_a_changed_layout_changes_the_build_key(monkeypatch):
    a = native.build_dir()
    assert native.build_dir() == a
    monkeypatch.setattr(layout, "CONSTANTS", {**layout.CONSTANTS, "REPEAT_LIMIT": ("int64_t", 4)})
    b = native.build_dir()
    monkeypatch.setattr(layout, "STATE", layout.Columns("ST", torch.int64, layout.STATE.names[::-1]))
    c = native.build_dir()
    assert len({a, b, c}) == 3 and a.name[16:] == b.name[16:] == c.name[16:]
    monkeypatch.undo()
    assert native.build_dir() == a


def _op_args():
    p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=2)
    loop = native.NativeLoop(p, ["cql", ALGOS["iql"].replace(planning_steps=1)], TrainSettings(max_episodes=5))
    g = loop._groups
    run = native.inputs.run_group(loop.q, loop.state, loop.octile, loop.plan)
    return loop, dict(g["problem"]), dict(g["algos"]), run, {**g["settings"], "first": 1, "last": 2}


@needs_native
def test_the_op_call_as_the_loop_makes_it_runs_two_episodes():
    loop, prob, algos, run, settings = _op_args()
    steps, succ = torch.ops.iql_torch_native.train(prob, algos, run, settings)
    assert steps.shape == (2, 2) and succ.dtype == torch.bool
    assert loop.column("episode").tolist() == [3, 3] and int(loop.column("counter").min()) >= 4  # 2 moves an episode


@needs_native
@pytest.mark.parametrize("break_it, message", [
    (lambda p, a, r, s: p.pop("legal"), r"native train: problem lacks the tensor 'legal'"),
    (lambda p, a, r, s: a.update(algo_int=a["algo_int"].int()),
     r"native train: algos\['algo_int'\] has dtype Int, expected Long"),
    (lambda p, a, r, s: a.update(algo_float=a["algo_float"][:, :8].contiguous()),
     r"native train: algos\['algo_float'\] has shape \[2, 8\], expected \[B,9\] = \[2, 9\]"),
    (lambda p, a, r, s: r.update(q=r["q"][:1].contiguous()),
     r"native train: run\['q'\] has shape \[1, 9, 8\], expected \[B,S,A\] = \[2, 9, 8\]"),
    (lambda p, a, r, s: r.pop("plan_count"), r"the planning model needs all six tensors"),
    (lambda p, a, r, s: p.update(goal=p["goal_cell"]), r"native train: problem has an unknown tensor 'goal'"),
    (lambda p, a, r, s: s.pop("first"), r"native train: settings lacks 'first'"),
])
def test_a_group_that_does_not_match_the_layout_is_refused_naming_the_tensor(break_it, message):
    loop, prob, algos, run, settings = _op_args()
    q0, state0 = loop.q.clone(), loop.state.clone()
    break_it(prob, algos, run, settings)
    with pytest.raises(ValueError, match=message):
        torch.ops.iql_torch_native.train(prob, algos, run, settings)
    assert torch.equal(loop.q, q0) and torch.equal(loop.state, state0)  # refused before anything ran
