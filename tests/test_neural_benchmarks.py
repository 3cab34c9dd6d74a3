"""The neural benchmarks' pieces: benchmarks/neural.py's workload holds updates per frame equal
across drivers and B, both drivers copy the target net after the same updates and store the same
keys, and its summary takes medians, spread and ratio (``experiments.neural_speed``);
neural_evidence.py's and neural_planner.py's tables and figures say what the records hold
(``experiments.evidence_bench``, ``experiments.planner_bench``); vin_pass.py, run as a command,
times each shape at each size."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from iql_torch.experiments import evidence_bench as neural_evidence
from iql_torch.experiments import neural_speed as neural
from iql_torch.experiments import planner_bench as neural_planner

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("batch", neural.BATCHES)
def test_updates_per_frame_are_the_same_at_every_batch(batch):
    s = neural.settings(batch, 10_000)
    c = s.collection
    assert c.frames_per_batch % c.num_envs == 0
    assert s.algo.updates_per_batch / c.frames_per_batch == 1 / neural.FRAMES_PER_UPDATE
    rec = neural.record("x", batch, [1.0, 3.0, 2.0], [4.0, 5.0, 6.0], 6400, [200, 200, 200], threads=1)
    assert rec["frames_per_s"] == 2.0 and rec["seconds"] == 5.0
    assert rec["updates_per_frame"] == 200 / 6400 == 1 / neural.FRAMES_PER_UPDATE and rec["threads"] == 1


def _runs():
    curve = lambda *s: [[i * 10, v, None] for i, v in enumerate(s)]  # noqa: E731
    return [
        {"variant": "DQN", "seed": 0, "curve": curve(0.0, 0.2, 0.4), "random_success": 0.1, "final_success": 0.4,
         "frames": 20, "wall_s": 10.0, "cpu_s": 5.0},
        {"variant": "DQN", "seed": 1, "curve": curve(0.0, 0.4, 0.8), "random_success": 0.1, "final_success": 0.8,
         "frames": 20, "wall_s": 20.0, "cpu_s": 7.0},
        {"variant": "EBU", "seed": 0, "curve": curve(0.1, 0.5, 0.9), "random_success": 0.3, "final_success": 0.9,
         "frames": 20, "wall_s": 30.0, "cpu_s": 9.0},
    ]


def test_summary_is_mean_and_sample_std_over_seeds():
    rows = {r["variant"]: r for r in neural_evidence.summary(_runs())}
    assert set(rows) == {"DQN", "EBU"}  # variants without runs are left out
    dqn = rows["DQN"]
    assert dqn["mean"] == pytest.approx(0.6) and dqn["std"] == pytest.approx(math.sqrt(0.08))  # (0.4, 0.8)
    assert (dqn["seeds"], dqn["random"], dqn["wall_s"], dqn["cpu_s"]) == (2, 0.1, 15.0, 6.0)
    assert rows["EBU"]["std"] == 0.0 and rows["EBU"]["mean"] == 0.9


def test_figure_has_one_panel_per_variant_with_seeds_mean_and_baseline(tmp_path):
    pytest.importorskip("matplotlib")
    fig = neural_evidence.figure(_runs(), tmp_path / "f.png")
    assert (tmp_path / "f.png").stat().st_size > 0
    axes = [ax for ax in fig.axes if ax.get_title()]
    assert [ax.get_title() for ax in axes] == ["DQN", "EBU"]
    dqn = axes[0]
    assert len(dqn.lines) == 2 + 1 + 1  # two seeds, the mean, the random baseline
    mean = [ln for ln in dqn.lines if ln.get_label().startswith("mean")][0]
    assert list(mean.get_ydata()) == pytest.approx([0.0, 0.3, 0.6])
    assert "success" in axes[0].get_ylabel() and axes[0].get_xlabel() == "env frames"


def test_planner_curves_start_a_stage_at_the_frames_before_it(tmp_path):
    pytest.importorskip("matplotlib")
    rec = lambda size, v, seed, frames, curve: {"size": size, "variant": v, "seed": seed, "frames": frames,  # noqa
                                                "curve": curve, "random_success": 0.2}
    records = [rec(8, "A", 0, 100, [[0, 0.1, None], [100, 0.9, 0.05]]),
               rec(8, "A", 1, 100, [[0, 0.3, None], [100, 0.7, 0.05]]),
               rec(16, "A from 8x8", 0, 150, [[0, 0.6, 0.1], [25, 0.7, 0.1], [50, 0.8, 0.1]])]
    fig = neural_planner.plot_curves(records, tmp_path / "c.png")
    assert (tmp_path / "c.png").stat().st_size > 0
    ax8, ax16 = fig.axes
    assert [ax8.get_title(), ax16.get_title()] == ["random:8x8:0.2", "random:16x16:0.2"]
    lines8 = [ln for ln in ax8.lines if ln.get_linestyle() != ":"]
    assert len(lines8) == 2 and list(lines8[1].get_ydata()) == [0.3, 0.7]
    stage = [ln for ln in ax16.lines if ln.get_linestyle() != ":"][0]
    assert list(stage.get_xdata()) == [100, 125, 150]  # after the 100 frames of the 8x8 stage
    assert [t.get_text() for t in ax8.get_legend().get_texts()] == ["A (2 seeds)", "random policy"]


def test_planner_summary_means_wall_and_cpu_over_seeds(capsys):
    rec = lambda seed, success, gap, cpu: {"size": 16, "variant": "VIN + DQN", "seed": seed,  # noqa: E731
                                           "final_success": success, "final_gap": gap, "random_success": 0.2,
                                           "frames": 64, "wall_s": 10.0 * (seed + 1), "cpu_s": cpu}
    (row,) = neural_planner.summary([rec(0, 0.9, 0.02, 4.0), rec(1, 0.7, 0.04, 8.0)])
    assert row["success"] == pytest.approx(0.8) and row["success_std"] == pytest.approx(math.sqrt(0.02))
    assert (row["gap"], row["wall_s"], row["cpu_s"], row["seeds"]) == (pytest.approx(0.03), 15.0, 6.0, 2)
    (old,) = neural_planner.summary([rec(0, 0.9, None, 4.0), {**rec(1, 0.7, None, 0.0), "cpu_s": None}])
    assert old["cpu_s"] is None and old["gap"] is None  # a record without CPU time: none claimed
    neural_planner.print_table([row, old])
    lines = capsys.readouterr().out.splitlines()
    assert lines[2].endswith("| 15 s | 6 s |") and lines[3].endswith("| 15 s | - |")


@pytest.mark.slow  # the benchmark script as a subprocess: about 4 s
def test_vin_pass_times_each_shape_at_each_size(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "vin_pass.py"), "--sizes", "4,5", "--batch", "3",
                           "--repeats", "2", "--json", str(tmp_path / "p.json")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads((tmp_path / "p.json").read_text())
    assert [(r["size"], r["shape"], r["k"]) for r in out["rows"]] == [
        (s, shape, 2 * s) for s in (4, 5) for shape in ("pad", "frame + goal", "VIN-Bellman")]
    assert all(r["ms_per_update"] > 0 and r["batch"] == 3 for r in out["rows"]) and out["threads"] == 1
    assert len(proc.stdout.splitlines()) == 1 + 6 + 1  # header, a row each, "wrote"
    assert out["shapes"]["VIN-Bellman"]["kernel"] == "fixed" and out["shapes"]["pad"] == {}


def test_planner_curricula_continue_their_first_stage_and_stay_out_of_the_default_grid():
    for name, v in neural_planner.VARIANTS.items():
        first = v.get("first")
        if first is None:
            continue
        prev = neural_planner.VARIANTS[first["variant"]]
        assert first["size"] in prev.get("sizes", (first["size"],)), name  # the first stage runs at its size
        # the same net and algorithm as the stage before it (a curriculum trains one net further)
        assert (v["net"], v["algo"]) == (prev["net"], prev["algo"]), name
        assert v.get("vin_kernel") == prev.get("vin_kernel") and v.get("vin_init") == prev.get("vin_init"), name
    seeds = {8: [0, 1], 16: [0]}
    default = neural_planner.grid([8, 16], seeds)
    assert not {v for _, v, _ in default} & set(neural_planner.NAMED_ONLY)
    assert (16, "Conv + DQN", 0) in default and (8, "Conv + DQN", 1) in default
    assert not [j for j in default if "(32k + 4k)" in j[1] or j[1] in ("Conv + neural IQL", "Conv + EBU")]
    # named variants run only at their sizes, whatever --sizes lists
    named = neural_planner.grid([8, 16], seeds, ["Conv + DQN from 8x8 (32k + 4k)", "Conv + neural IQL"])
    assert named == [(8, "Conv + neural IQL", 0), (8, "Conv + neural IQL", 1),
                     (16, "Conv + DQN from 8x8 (32k + 4k)", 0)]


def test_planner_plot_reads_benchmark_results_and_single_run_records(tmp_path):
    run = {"size": 8, "variant": "A", "seed": 0, "frames": 10, "curve": [[0, 0.1, None], [10, 0.5, 0.1]],
           "random_success": 0.2}
    (tmp_path / "bench.json").write_text(json.dumps({"runs": [run, {**run, "seed": 1}]}))
    (tmp_path / "record.json").write_text(json.dumps({**run, "size": 16}))
    got = neural_planner.load_records([tmp_path / "bench.json", tmp_path / "record.json"])
    assert [(r["size"], r["seed"]) for r in got] == [(8, 0), (8, 1), (16, 0)]
    (tmp_path / "other.json").write_text(json.dumps({"curve": []}))  # e.g. train-neural's results.json
    with pytest.raises(SystemExit, match="other.json: neither"):
        neural_planner.load_records([tmp_path / "other.json"])
    # a bundle.py summary: every run record in it, or those of the entries a glob names
    files = {"a-seed0.json": {"runs": [run]}, "b-eval.json": {"rows_reached": "1"},
             "c-seed1-8x8-stage.json": {**run, "seed": 1}}
    bundle = {"format": "iql_torch.bundle/1", "files": files}
    (tmp_path / "s.json").write_text(json.dumps(bundle))
    assert [r["seed"] for r in neural_planner.load_records([tmp_path / "s.json"])] == [0, 1]
    assert [r["seed"] for r in neural_planner.load_records([f"{tmp_path / 's.json'}:c-*"])] == [1]
    with pytest.raises(SystemExit, match="no neural_planner.py runs in that summary"):
        neural_planner.load_records([f"{tmp_path / 's.json'}:b-*"])


def test_every_benchmark_run_is_valid_train_neural_options():
    """The benchmarks' settings are train-neural options: each variant at each size builds its NeuralSettings."""
    from iql_torch.train import NeuralSettings

    for size, spec in neural_planner.SIZES.items():
        for name, v in neural_planner.VARIANTS.items():
            kw = {k: x for k, x in v.items() if k not in ("frames", "evals", "sizes", "first")}
            s = NeuralSettings.from_options({**neural_planner.COMMON, **spec["settings"], **kw,
                                             "pool": f"random:{size}x{size}:0.2"})
            assert s.net.kind == v["net"] and s.algo.kind == v["algo"] and s.task.spec.startswith(f"random:{size}x")
            assert s.collection.num_envs == neural_planner.COMMON["envs"], name
    for name, v in neural_evidence.VARIANTS.items():
        s = NeuralSettings.from_options({**neural_evidence.COMMON, **v})
        assert s.algo.kind == v["algo"] and s.exploration.mode == v["exploration"] and s.net.hidden == (128, 128)


def _transitions(n=4):
    from tensordict import TensorDict
    import torch

    obs = torch.arange(n) % 4
    return TensorDict({"observation": obs, "action": torch.zeros(n, dtype=torch.long),
                       "action_mask": torch.ones(n, 2, dtype=torch.bool),
                       "episode_id": torch.zeros(n, dtype=torch.long), "chain_step": torch.arange(n),
                       "next": {"observation": (obs + 1) % 4, "reward": -torch.ones(n, 1),
                                "terminated": torch.zeros(n, 1, dtype=torch.bool),
                                "done": torch.zeros(n, 1, dtype=torch.bool),
                                "action_mask": torch.ones(n, 2, dtype=torch.bool)}}, [n])


def _copies(loss, step, n):
    """The updates (1-based) after which the target net equals the online net (a copy happened)."""
    out = []
    for i in range(1, n + 1):
        step()
        if (loss.value_network_params == loss.target_value_network_params).all():
            out.append(i)
    return out


def test_both_drivers_copy_the_target_after_every_tenth_update():
    import torch
    from torchrl.objectives import HardUpdate

    from iql_torch.rl import NeuralLearner
    from iql_torch.rl.losses import dqn_loss
    from iql_torch.rl.nets import OneHotQ

    ln = NeuralLearner(OneHotQ(4, 2), algo="dqn", gamma=0.9, lr=0.1, optimizer="sgd", batch_size=2,
                       target_update=neural.TARGET_UPDATE, store_keys=None)
    ln.extend(_transitions())
    library = _copies(ln.loss, ln.update, 30)

    def stock(make_updater):  # the stock loop's update: sample, loss, optimiser step, then the updater
        torch.manual_seed(0)
        loss = dqn_loss(OneHotQ(4, 2), gamma=0.9)
        optim, updater, data = torch.optim.SGD(loss.parameters(), lr=0.1), make_updater(loss), _transitions()

        def step():
            optim.zero_grad()
            loss(data[torch.randint(0, 4, (2,))])["loss"].backward()
            optim.step()
            updater.step()
        return _copies(loss, step, 30)

    assert library == [10, 20, 30]
    assert stock(lambda loss: neural.hard_update(loss, neural.TARGET_UPDATE)) == library
    # a plain HardUpdate(interval=10) copies after every 11th update
    assert stock(lambda loss: HardUpdate(loss, value_network_update_interval=10)) == [11, 22]


def test_both_drivers_store_the_keys_the_loss_reads():
    from iql_torch.rl import NeuralLearner
    from iql_torch.rl.losses import dqn_loss
    from iql_torch.rl.nets import OneHotQ

    net = OneHotQ(4, 2)
    stock = neural.loss_keys(dqn_loss(net, gamma=0.9))
    library = NeuralLearner(net, algo="dqn").store_keys
    assert set(library) == set(stock) | {"episode_id", "chain_step"}
    assert {"action", ("next", "reward"), ("next", "observation"), ("next", "action_mask")} <= set(stock)


def test_pairs_alternate_and_summary_takes_medians_min_max_and_the_ratio():
    assert [neural.order(r)[0] for r in range(4)] == ["torchrl-dqn", "train_neural"] * 2
    runs = [{"driver": d, "batch": b, "frames_per_s": v, "seconds": v / 10, "updates": 64}
            for b, d, v in [(16, "torchrl-dqn", 50.0), (1, "torchrl-dqn", 10.0), (1, "train_neural", 40.0),
                            (1, "train_neural", 20.0), (1, "torchrl-dqn", 30.0), (1, "torchrl-dqn", 20.0),
                            (1, "train_neural", 60.0), (16, "train_neural", 25.0)]]
    one, sixteen = neural.summary(runs)
    assert one["batch"] == 1 and sixteen["batch"] == 16
    assert one["torchrl-dqn"] == {"median": 20.0, "min": 10.0, "max": 30.0, "rates": [10.0, 30.0, 20.0],
                                  "seconds": 2.0, "updates": 64}
    assert one["train_neural"]["median"] == 40.0 and one["ratio"] == 2.0 and sixteen["ratio"] == 0.5
