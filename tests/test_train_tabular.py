"""train_tabular, the one way to train Q-tables, and the TrainLoop protocol of its two loops.

Each check compares against the loops driven by hand: a TrainLoop advanced in pieces (or
saved and continued by a fresh loop) ends where one run to the end does, and
train_tabular's result on each backend, in sub-batches or with checkpoints, is the loop's.
"""

import pytest
import torch

torch.set_num_threads(1)

from iql_torch.train import (  # noqa: E402
    Checkpoint, NativeLoop, TorchLoop, TrainLoop, TrainSettings, native_available, subset_problem, train_tabular,
)
from iql_torch.world import GridProblem  # noqa: E402

from helpers import assert_same_result  # noqa: E402

needs_native = pytest.mark.skipif(not native_available(), reason="the native trainer is not available")
ALGOS, SEEDS = ["iql", "cql", "sarsa"], [3, 4, 5]
S = TrainSettings(max_episodes=12, repeat=3)
WALL = torch.tensor([[c == "#" for c in r] for r in ("....", ".#..", "....")])  # a small map: fast on either loop


def _problem():
    return GridProblem.build(WALL, starts=(0, 0), goals=(3, 2), batch_size=3)


def _loops():
    out = [TorchLoop]
    return out + [NativeLoop] if native_available() else out


@pytest.mark.parametrize("loop_cls", _loops(), ids=lambda c: c.__name__)
def test_a_loop_advanced_in_pieces_and_resumed_from_its_state_ends_as_one_run(loop_cls):
    p = _problem()
    whole = loop_cls(p, ALGOS, S, seed=SEEDS).run()
    a = loop_cls(p, ALGOS, S, seed=SEEDS)
    assert isinstance(a, TrainLoop)
    a.start()
    assert a.advance(2) is False  # a fresh loop: not done after two episodes
    assert int(a.episodes_run.min()) >= 2
    b = loop_cls(p, ALGOS, S, seed=SEEDS)  # a fresh loop continues from the first one's state
    b.start()
    b.load_state_dict(a.state_dict())
    assert torch.equal(b.state_dict()["q"], a.state_dict()["q"])
    while not b.advance(5):
        pass
    assert b.done and int(b.episodes_run.max()) <= S.max_episodes
    assert_same_result(b.result(), whole)
    frac, text = b.progress()
    assert frac == 1.0 and "runs finished 3/3" in text


def test_each_backend_of_train_tabular_gives_its_loops_numbers():
    p = _problem()
    by_hand = TorchLoop(p, ALGOS, S, seed=SEEDS).run()
    got = train_tabular(p, ALGOS, S, seed=SEEDS, backend="torch")
    assert got.backend == "torch" and got.chunk_times == [([0, 1, 2], got.wall_time)]
    assert_same_result(got, by_hand)
    if native_available():
        nat = train_tabular(p, ALGOS, S, seed=SEEDS, backend="native")
        assert nat.backend == "native"
        assert_same_result(nat, NativeLoop(p, ALGOS, S, seed=SEEDS).run())
        assert_same_result(nat, by_hand)  # the two loops agree, bit for bit


@needs_native
def test_sub_batches_are_the_native_loop_run_on_each_part():
    p = _problem()
    got = train_tabular(p, ALGOS, S, seed=SEEDS, backend="native", groups=[[0, 2], [1]])
    assert [envs for envs, _ in got.chunk_times] == [[0, 2], [1]]
    for envs in ([0, 2], [1]):
        part = NativeLoop(subset_problem(p, envs), [ALGOS[i] for i in envs], S, seed=[SEEDS[i] for i in envs]).run()
        assert torch.equal(got.q[envs], part.q)
        assert torch.equal(got.metrics["episodes"][envs], part.metrics["episodes"])
    with pytest.raises(ValueError, match="groups must cover every env exactly once"):
        train_tabular(p, ALGOS, S, seed=SEEDS, backend="native", groups=[[0], [1]])


@pytest.mark.parametrize("backend", ["torch", pytest.param("native", marks=needs_native)])
def test_progress_is_called_with_a_fraction_and_a_text(backend, tmp_path):
    p = _problem()
    for ck in (None, Checkpoint(tmp_path / f"{backend}.pt", every=10)):
        seen = []
        r = train_tabular(p, ALGOS, S, seed=SEEDS, backend=backend, checkpoint=ck, progress=lambda *a: seen.append(a))
        assert all(len(a) == 2 and isinstance(a[0], float) and isinstance(a[1], str) for a in seen)
        fracs = [f for f, _ in seen]
        assert len(seen) >= 2 and fracs[-1] == 1.0 and fracs == sorted(fracs)
        assert seen[-1][1] == f"runs 3/3, converged {int(r.metrics['converged'].sum())}"


def test_a_checkpointed_run_stopped_and_resumed_ends_as_the_loop_run_to_the_end(tmp_path):
    p = _problem()
    by_hand = TorchLoop(p, ALGOS, S, seed=SEEDS).run()
    ck = tmp_path / "ck.pt"
    part = train_tabular(p, ALGOS, S, seed=SEEDS, backend="torch", checkpoint=Checkpoint(ck, every=20, stop_after=40))
    assert part.stopped and ck.is_file()
    done = train_tabular(p, ALGOS, S, seed=SEEDS, backend="auto", checkpoint=Checkpoint(ck, resume=True))
    assert not done.stopped and done.backend == "torch"  # auto on resume: the checkpoint's backend
    assert_same_result(done, by_hand)
    assert_same_result(train_tabular(p, ALGOS, S, seed=SEEDS, backend="torch", checkpoint=tmp_path / "plain.pt"),
                       by_hand)  # a plain path: Checkpoint(path)


def test_one_spelling_of_each_option():
    p = _problem()
    with pytest.raises(ValueError, match="capture must be None, 'cuda-graph' or 'compile', got 'none'"):
        train_tabular(p, ALGOS, S, capture="none")
    with pytest.raises(TypeError):
        train_tabular(p, ALGOS, S, seeds=SEEDS)  # noqa -- `seed` is the one name
    with pytest.raises(ValueError, match="checkpoint-every must be >= 1 step, got 0"):
        Checkpoint("ck.pt", every=0)
