"""``evaluate`` takes every net ``train-neural`` writes: the one-map MLP and one-hot nets as well as conv and VIN."""

from __future__ import annotations

import json

import pytest
import torch

from iql_torch.cli import main
from iql_torch.core.files import FileRefused
from iql_torch.experiments import evaluate_policy, load_policy, policy_map_size, save_policy, scenario_pool
from iql_torch.rl import GoalMLP, OneHotQ
from iql_torch.world import distance_to_goal, load_shipped


def _train(tmp_path, net: str):
    out = tmp_path / net
    argv = ["train-neural", "--map", "empty-8-8", "--net", net, "--frames", "128", "--envs", "4",
            "--frames-per-batch", "32", "--n-eval", "8", "--max-steps", "12", "--hidden", "16", "--seed", "1",
            "--out", str(out), "--quiet"]
    assert main(argv) == 0
    return out / "checkpoint.pt"


@pytest.mark.parametrize("net", ["mlp", "onehot"])
def test_a_train_neural_checkpoint_of_a_one_map_net_evaluates_on_its_map(tmp_path, capsys, net):
    ck = _train(tmp_path, net)
    capsys.readouterr()
    js = tmp_path / "e.json"
    assert main(["evaluate", "--checkpoint", str(ck), "--map", "empty-8-8", "--rows", "6", "--json", str(js)]) == 0
    assert "empty-8-8 (6 rows): success " in capsys.readouterr().out
    res = json.loads(js.read_text())
    assert len(res["rows"]) == 6 and res["settings"]["policy"]["n_actions"] == 8
    # the net evaluated is the checkpoint's, weight for weight
    policy = load_policy(ck)
    saved = torch.load(ck, weights_only=True)["net"]
    assert saved.keys() == policy.state_dict().keys()
    assert all(torch.equal(v, policy.state_dict()[k]) for k, v in saved.items())
    assert policy_map_size(policy) == (8, 8)
    # a save_policy file of the same net evaluates to the same rows
    p = save_policy(policy, tmp_path / f"{net}.pt")
    again = evaluate_policy(load_policy(p), scenario_pool("empty-8-8", rows=6))
    assert [(r["reached"], r["steps"]) for r in again["rows"]] == [(r["reached"], r["steps"]) for r in res["rows"]]
    # another map size: one line, exit status 2
    assert main(["evaluate", "--checkpoint", str(ck), "--map", "empty-16-16", "--rows", "2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"iql-torch: error: a {net} net plays maps of its training map's "
                                                   "size only (8 wide, 8 high)") and "16 wide, 16 high" in err


def test_an_exact_onehot_table_is_optimal_on_every_row():
    # Q(s, a | g) = -(move length + distance from the next cell to g): its greedy path is a shortest path
    from iql_torch.core.grid import build_tables, step_cells

    grid, _ = load_shipped("empty-8-8")
    H, W = grid.height, grid.width
    tables = build_tables(torch.zeros(H, W, dtype=torch.bool))
    cells = torch.arange(H * W)
    goals = [(x, y) for y in range(H) for x in range(W)]
    dist = distance_to_goal(grid, goals).reshape(H * W, H * W)  # [goal, cell]
    net = OneHotQ(H * W, 8, goal_width=W)
    with torch.no_grad():
        for a in range(8):
            nxt, bumped, length = step_cells(tables, torch.zeros_like(cells), cells, torch.full_like(cells, a))
            for g in range(H * W):
                q = -(length.double() + dist[g, nxt])
                net.module.weight[cells * H * W + g, a] = torch.where(bumped, -1e6, q).float()
    res = evaluate_policy(net, scenario_pool("empty-8-8", rows=10))
    assert res["overall"]["success_rate"] == 1.0 and res["overall"]["optimal_rows"] == 10
    assert res["overall"]["mean_gap"] == pytest.approx(0.0, abs=1e-9)


def test_policy_files_of_one_map_nets_are_checked(tmp_path):
    p = save_policy(GoalMLP(5, 7, 8, hidden=(4, 3)), tmp_path / "m.pt")
    m = load_policy(p)
    assert m.config == {"height": 5, "width": 7, "n_actions": 8, "hidden": [4, 3], "scale": "unit"}
    assert policy_map_size(m) == (5, 7)
    with pytest.raises(TypeError, match="ReLU"):
        save_policy(GoalMLP(5, 7, 8, hidden=(4,), activation=torch.nn.Tanh), tmp_path / "t.pt")
    q = save_policy(OneHotQ(16, 8, goal_width=4), tmp_path / "o.pt")
    data = torch.load(q, weights_only=True)
    data["config"]["n_cells"] = 10 ** 5  # asks for a 10**10-row table: refused before it is built
    torch.save(data, q)
    with pytest.raises(FileRefused, match="table"):
        load_policy(q)
    data["config"]["n_cells"] = 10 ** 7
    torch.save(data, q)
    with pytest.raises(FileRefused, match="past the limit"):
        load_policy(q)


def test_success_by_length_buckets_run_to_256_and_beyond():
    from iql_torch.experiments import success_by_length

    rows = [{"optimum": 3.0, "reached": True, "gap": 0.0}, {"optimum": 130.5, "reached": True, "gap": 0.2},
            {"optimum": 255.9, "reached": False, "gap": None}, {"optimum": 300.0, "reached": True, "gap": 0.1}]
    got = {b["bucket"]: (b["rows"], b["successes"], b["mean_gap"]) for b in success_by_length(rows)}
    assert list(got) == ["0-16", "16-32", "32-48", "48-64", "64-128", "128-256", "256+"]
    assert got["0-16"] == (1, 1, 0.0) and got["128-256"] == (2, 1, 0.2) and got["256+"] == (1, 1, 0.1)
    assert got["64-128"] == (0, 0, None)


def test_length_buckets_refuse_edges_that_drop_rows_and_tables_of_other_rows():
    from iql_torch.experiments import length_table, success_by_length

    rows = [{"optimum": 3.0, "reached": True, "gap": 0.0}, {"optimum": 20.0, "reached": False, "gap": None}]
    for bad in ((16, 32), (0, 32, 16), (0, 16, 16), (), ("a",), 5):
        with pytest.raises(ValueError, match="success_by_length: edges must"):
            success_by_length(rows, bad)
    with pytest.raises(ValueError, match="length_table: no results"):
        length_table({})
    with pytest.raises(ValueError, match="'b' and 'a' are not results of the same rows"):
        length_table({"a": {"rows": rows}, "b": {"rows": rows[:1]}})
    assert length_table({"a": {"rows": rows}, "b": {"rows": rows[::-1]}}, (0, 16)).splitlines()[-1] == \
        "| all | 2 | 1/2 (50%) | 1/2 (50%) |"
