"""A curriculum of map sizes: ``init_from`` starts a run from another run's net, ``--vin-k`` plans deeper.

The nets are fully convolutional and a VIN's passes share their weights, so a net trained on
small maps runs on larger ones with more passes. The checks: the weights arrive unchanged, a
run started from them first evaluates exactly what the source net does on the new maps with
the new ``k`` (computed here independently, with the source net itself), resume does not need
the source file again, and every mismatch is refused naming the file.
"""

from __future__ import annotations

import json
import math

import pytest
import torch

from iql_torch.experiments import evaluate_policy, load_policy, save_policy
from iql_torch.rl import (EVAL_SEED_OFFSET, ConvQ, NeuralSettings, VINQ, evaluate_pool_greedy, load_start_weights,
                          masked_q_actor, train_neural)
from iql_torch.train import RunIO

SMALL, LARGE = "random:6x6:0.2", "random:8x8:0.2"
TINY = dict(frames=256, envs=4, frames_per_batch=32, n_eval=16, eval_every=128, vin_hidden=4, conv_channels=(8,),
            algo="iql", batch_size=2)


def _settings(**kw) -> NeuralSettings:
    """Settings from train-neural's options (their CLI names), TINY's by default."""
    return NeuralSettings.from_options({**TINY, **kw})


def _small(tmp_path, net="vin"):
    """A short run on 6x6 maps (k = 6); its checkpoint."""
    out = tmp_path / f"small-{net}"
    train_neural(_settings(pool=SMALL, net=net, vin_k=6, max_steps=12, seed=3), out)
    return out / "checkpoint.pt"


def _benchmark():
    """The settings and runs of benchmarks/neural_planner.py."""
    from iql_torch.experiments import planner_bench

    return planner_bench


def _equal_weights(a, b) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_the_weights_arrive_unchanged_and_the_new_k_stays(tmp_path):
    ck = _small(tmp_path)
    src = load_policy(ck)
    for path in (ck, save_policy(src, tmp_path / "small.pt")):
        dst = load_start_weights(VINQ(8, k=12, hidden=4), path, "vin")
        assert _equal_weights(dst, src) and dst.module.k == 12 and dst.config["k"] == 12
        assert not _equal_weights(VINQ(8, k=12, hidden=4), src)  # fresh weights are others


@pytest.mark.slow
def test_a_run_from_a_smaller_maps_net_first_evaluates_that_net_with_the_new_k(tmp_path):
    src = load_policy(_small(tmp_path))
    s = _settings(pool=LARGE, net="vin", vin_k=16, max_steps=16, seed=5,
                  init_from=str(tmp_path / "small-vin" / "checkpoint.pt"))
    r = train_neural(s)
    ev = evaluate_pool_greedy(LARGE, masked_q_actor(src.with_k(16)), episodes=16, seed=5 + EVAL_SEED_OFFSET,
                              max_steps=16)
    assert ev.reached.any() and not ev.reached.all()  # a comparison with both outcomes in it
    f0, success0, gap0 = r.curve[0]
    assert f0 == 0 and success0 == ev.success and (gap0 == ev.gap or (math.isnan(gap0) and math.isnan(ev.gap)))
    assert r.settings["io"]["init_from"] == s.io.init_from and r.updates > 0


@pytest.mark.slow
def test_resume_keeps_its_own_weights_without_the_source_file(tmp_path):
    src = tmp_path / "src.pt"
    save_policy(load_policy(_small(tmp_path)), src)
    s = _settings(pool=LARGE, net="vin", vin_k=16, max_steps=16, init_from=str(src))
    a = train_neural(s, tmp_path / "a")
    assert train_neural(s, tmp_path / "b", stop_after=100).frames == 128
    src.unlink()  # a resumed run reads its checkpoint, not the start file
    b = train_neural(s, tmp_path / "b", resume=True)
    same = lambda x, y: x == y or (math.isnan(x) and math.isnan(y))  # noqa: E731
    assert b.frames == a.frames and b.updates == a.updates and len(b.curve) == len(a.curve)
    assert all(all(same(x, y) for x, y in zip(pa, pb)) for pa, pb in zip(a.curve, b.curve))
    assert _equal_weights(load_policy(tmp_path / "a" / "checkpoint.pt"), load_policy(tmp_path / "b" / "checkpoint.pt"))
    with pytest.raises(FileNotFoundError, match="src.pt"):
        train_neural(s, tmp_path / "c")


def test_mismatches_are_refused_naming_the_file(tmp_path):
    ck = _small(tmp_path)
    with pytest.raises(ValueError, match="holds a 'vin' net; this run trains a 'conv' net"):
        load_start_weights(ConvQ(8, channels=(8,)), ck, "conv")
    with pytest.raises(ValueError, match=r"the vin net of .*checkpoint.pt does not fit this run's"):
        load_start_weights(VINQ(8, k=6, hidden=5), ck, "vin")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="bad.pt: not a readable checkpoint or policy file"):
        load_start_weights(VINQ(8, k=6, hidden=4), bad, "vin")
    torch.save({"format": "something else"}, bad)
    with pytest.raises(ValueError, match="neither a train-neural checkpoint nor a policy file"):
        load_start_weights(VINQ(8, k=6, hidden=4), bad, "vin")
    for v in ("", "  ", 3):
        with pytest.raises(ValueError, match="RunIO.init_from must be None or a file path"):
            RunIO(init_from=v)
    with pytest.raises(ValueError, match="k must be an int >= 1"):
        VINQ(8, k=6).with_k(0)


@pytest.mark.slow
def test_the_command_line_curriculum(tmp_path, capsys):
    from iql_torch.cli import main

    ck = _small(tmp_path)
    out = tmp_path / "large"
    assert main(["train-neural", "--pool", LARGE, "--net", "vin", "--vin-k", "16", "--vin-hidden", "4", "--algo", "iql",
                 "--frames", "64", "--envs", "4", "--frames-per-batch", "32", "--n-eval", "4", "--batch-size", "2",
                 "--max-steps", "16", "--init-from", str(ck), "--out", str(out), "--quiet"]) == 0
    assert json.loads((out / "results.json").read_text())["settings"]["io"]["init_from"] == str(ck)
    # evaluate the small-maps net on the larger maps with more passes: what evaluate_policy gives with_k(16)
    js = tmp_path / "e.json"
    assert main(["evaluate", "--checkpoint", str(ck), "--pool", LARGE, "--episodes", "8", "--seed", "2",
                 "--max-steps", "16", "--vin-k", "16", "--json", str(js)]) == 0
    got = json.loads(js.read_text())
    want = evaluate_policy(load_policy(ck).with_k(16), LARGE, episodes=8, seed=2, max_steps=16)
    assert got["settings"]["policy"]["k"] == 16 and [r["steps"] for r in got["rows"]] == \
        [r["steps"] for r in want["rows"]]
    conv = save_policy(load_policy(_small(tmp_path, "conv")), tmp_path / "conv.pt")
    capsys.readouterr()
    assert main(["evaluate", "--checkpoint", str(conv), "--pool", LARGE, "--episodes", "2", "--vin-k", "16"]) == 2
    assert "--vin-k applies to a VIN or GPPN policy" in capsys.readouterr().err


@pytest.mark.slow
def test_the_benchmarks_curriculum_counts_both_stages(monkeypatch, tmp_path):
    """benchmarks/neural_planner.py's "8x8 first" variant: the 8x8 run, then 16x16 from its net."""
    neural_planner = _benchmark()
    monkeypatch.setitem(neural_planner.COMMON, "n_eval", 8)
    firsts = {}
    rec = neural_planner.run_one(16, "VIN + neural IQL from 8x8", 0, frames_scale=1 / 64, frames=None, firsts=firsts,
                                 stages=tmp_path)
    (first, ck), = firsts.values()
    assert first["size"] == 8 and first["variant"] == "VIN + neural IQL" and first["frames"] == 32768 // 64
    assert ck.is_file()
    assert rec["settings"]["io"]["init_from"] == str(ck) and rec["settings"]["net"]["k"] == 32
    assert rec["frames"] == first["frames"] + 64 and rec["wall_s"] > first["wall_s"]
    assert rec["first"] == {k: first[k] for k in ("size", "variant", "frames", "wall_s", "cpu_s", "final_success",
                                                  "first")}
    assert 0 < first["cpu_s"] < rec["cpu_s"]  # CPU time counts both stages too
    assert ck.parent == tmp_path / "8x8-VIN_+_neural_IQL-512f-seed0" and first["first"] is None
    # the second stage's first point is the 8x8 net on the 16x16 held-out maps with k = 32, untrained here
    s = neural_planner.SIZES[16]["settings"]
    ev = evaluate_pool_greedy("random:16x16:0.2", masked_q_actor(load_policy(ck).with_k(32)), episodes=8,
                              seed=EVAL_SEED_OFFSET, max_steps=s["max_steps"])
    assert rec["curve"][0][:2] == [0, ev.success]


@pytest.mark.slow
def test_the_benchmarks_three_stages_and_the_reuse_of_a_first_stage(monkeypatch, tmp_path):
    """VIN-Bellman 8x8 -> 16x16 -> 32x32: every stage from the previous one's net; a later call reuses the stages."""
    neural_planner = _benchmark()
    monkeypatch.setitem(neural_planner.COMMON, "n_eval", 4)
    firsts = {}
    rec = neural_planner.run_one(32, "VIN-Bellman + neural IQL from 16x16", 0, frames_scale=1 / 64, firsts=firsts,
                                 stages=tmp_path)
    mid = rec["first"]
    assert (mid["size"], mid["variant"], mid["frames"]) == (16, "VIN-Bellman + neural IQL from 8x8", 256 + 64)
    assert (mid["first"]["size"], mid["first"]["frames"]) == (8, 256)
    assert rec["frames"] == 256 + 64 + 64 and rec["settings"]["net"]["kernel"] == "fixed"
    assert rec["settings"]["io"]["init_from"] == str(tmp_path / "16x16-VIN-Bellman_+_neural_IQL_from_8x8-64f-seed0" /
                                               "checkpoint.pt")
    # a second call with the same directory trains the last stage only: the first stages' records come back
    again = neural_planner.run_one(32, "VIN-Bellman + neural IQL from 16x16", 0, frames_scale=1 / 64, firsts={},
                                   stages=tmp_path)
    assert again["first"] == rec["first"]


@pytest.mark.slow
def test_the_benchmarks_conv_curriculum_carries_the_conv_net_to_16x16(monkeypatch, tmp_path):
    """The reactive conv net through the same curriculum: its 8x8 net, untrained on 16x16, is the second stage's start."""
    neural_planner = _benchmark()
    monkeypatch.setitem(neural_planner.COMMON, "n_eval", 16)
    firsts = {}
    rec = neural_planner.run_one(16, "Conv + DQN from 8x8 (32k + 4k)", 0, frames_scale=1 / 512, firsts=firsts,
                                 stages=tmp_path)
    (first, ck), = firsts.values()
    assert (first["size"], first["variant"], first["frames"]) == (8, "Conv + DQN", 64)
    assert isinstance(load_policy(ck), ConvQ) and rec["settings"]["net"]["kind"] == "conv"
    assert rec["settings"]["io"]["init_from"] == str(ck) and rec["frames"] == 64 + 64
    ev = evaluate_pool_greedy("random:16x16:0.2", masked_q_actor(load_policy(ck)), episodes=16, seed=EVAL_SEED_OFFSET,
                              max_steps=neural_planner.SIZES[16]["settings"]["max_steps"])
    assert rec["curve"][0][:2] == [0, ev.success] and 0 < ev.success < 1  # 16 draws: neither none nor all solved
