"""Checkpoints on both backends: exact resume of the native run (interrupted anywhere, any
number of times), progress per chunk, Ctrl-C writes a checkpoint and the --resume command,
cross-backend refusals, atomic writes and validation of loaded checkpoints."""

import json
import shlex

import pytest
import torch

torch.set_num_threads(1)

from iql_torch.cli import main  # noqa: E402
from iql_torch.train import native  # noqa: E402
from iql_torch.train import (  # noqa: E402
    Checkpoint, TorchLoop, NativeLoop, TrainingInterrupted, TrainSettings, load_checkpoint, train_tabular,
)
from iql_torch.world import GridProblem  # noqa: E402

needs_native = pytest.mark.skipif(not native.available(), reason=f"native trainer unavailable: {native.load_error()!r}")

WALL = torch.tensor([[c == "#" for c in r] for r in ("......", ".##...", "...#..", ".#....", "......")])
ALGOS = ["iql", "cql", "sarsa", "iql-no-backtracking"]
SEEDS = [4, 5, 6, 7]


def _problem(b=4, **kw):
    return GridProblem.build(WALL, starts=(0, 0), goals=(5, 4), batch_size=b, max_steps=40, **kw)


def assert_same_result(a, b):
    assert a.algos == b.algos
    assert torch.equal(a.q, b.q)
    assert a.metrics.keys() == b.metrics.keys()
    for k in a.metrics:
        x, y = a.metrics[k], b.metrics[k]
        assert x.dtype == y.dtype and x.shape == y.shape, k
        if x.is_floating_point():
            assert torch.equal(x.nan_to_num(-7.0), y.nan_to_num(-7.0)), k
        else:
            assert torch.equal(x, y), k
    assert torch.equal(a.greedy.cells, b.greedy.cells) and torch.equal(a.greedy.reached, b.greedy.reached)


@pytest.mark.slow
@needs_native
@pytest.mark.parametrize("cuts", [(1, 5), (13, 2), (3, 40)])
def test_native_run_resumed_twice_equals_an_uninterrupted_run_and_the_torch_loop(cuts):
    p, s = _problem(), TrainSettings(max_episodes=60, repeat=3)
    ref = train_tabular(p, ALGOS, s, seed=SEEDS, backend="native")
    torch_ref = TorchLoop(p, ALGOS, s, seed=SEEDS).run()
    assert_same_result(ref, torch_ref)
    a = NativeLoop(p, ALGOS, s, SEEDS)
    a.advance(cuts[0])
    b = NativeLoop(p, ALGOS, s, SEEDS)  # a fresh process, from the first interruption
    b.load_state_dict(a.state_dict())
    assert b.episodes_done == cuts[0] and b.steps_done == a.steps_done > 0
    b.advance(cuts[1])
    c = NativeLoop(p, ALGOS, s, SEEDS)
    c.load_state_dict(b.state_dict())
    res = c.run()
    assert_same_result(ref, res)
    # a state taken mid-run holds what the env carries: counters and step totals grow
    assert bool((b.column("counter") >= a.column("counter")).all())
    assert torch.equal(b.column("counter"), b.column("total_steps"))


@needs_native
def test_native_history_grows_with_the_episodes_run_not_the_budget():
    p = _problem(2)
    r = train_tabular(p, ["iql", "iql"], TrainSettings(max_episodes=2**31 - 1, repeat=3), seed=[1, 2], backend="native")
    n = int(r.metrics["episodes"].max())
    assert bool(r.metrics["converged"].all()) and n < 500
    assert r.metrics["steps_history"].shape == (2, n) and r.metrics["success_history"].shape == (2, n)
    # the same columns as a run with a budget just large enough
    small = train_tabular(p, ["iql", "iql"], TrainSettings(max_episodes=n, repeat=3), seed=[1, 2], backend="native")
    assert torch.equal(small.metrics["steps_history"], r.metrics["steps_history"])


@needs_native
def test_checkpointed_native_training_stops_and_resumes_exactly(tmp_path):
    p, s = _problem(), TrainSettings(max_episodes=80, repeat=3)
    ref = train_tabular(p, ALGOS, s, seed=SEEDS, backend="native")
    ck = tmp_path / "ck.pt"
    r0 = train_tabular(p, ALGOS, s, seed=SEEDS, checkpoint=Checkpoint(ck, every=50, config={"x": 1}, stop_after=200),
                       backend="native")
    d = load_checkpoint(ck)
    assert r0.stopped and r0.backend == "native" and 200 <= int(r0.metrics["total_steps"].max())
    assert d["backend"] == "native" and d["state"]["episodes_done"] == int(r0.metrics["episodes"].max())
    r1 = train_tabular(p, ALGOS, s, seed=SEEDS, backend="auto",  # auto: the checkpoint's backend
                       checkpoint=Checkpoint(ck, every=50, resume=True, config={"x": 1}, stop_after=1))
    assert r1.stopped and load_checkpoint(ck)["state"]["episodes_done"] > d["state"]["episodes_done"]
    seen = []
    r2 = train_tabular(p, ALGOS, s, seed=SEEDS, checkpoint=Checkpoint(ck, every=50, resume=True, config={"x": 1}),
                       backend="native", progress=lambda f, t: seen.append((f, t)))
    assert not r2.stopped
    assert_same_result(ref, r2)
    assert seen[-1][0] == 1.0 and len(seen) >= 3 and all("episode" in t for _, t in seen[:-1])
    assert [f for f, _ in seen] == sorted(f for f, _ in seen)


@needs_native
def test_a_checkpoint_of_one_backend_is_refused_by_the_other(tmp_path):
    p, s = _problem(), TrainSettings(max_episodes=30)
    ck_n, ck_t = tmp_path / "n.pt", tmp_path / "t.pt"
    train_tabular(p, ALGOS, s, seed=SEEDS, checkpoint=Checkpoint(ck_n, every=10, stop_after=30), backend="native")
    train_tabular(p, ALGOS, s, seed=SEEDS, checkpoint=Checkpoint(ck_t, every=10, stop_after=30), backend="torch")
    with pytest.raises(ValueError, match="written by the native backend; this run uses torch .*--backend native"):
        train_tabular(p, ALGOS, s, seed=SEEDS, checkpoint=Checkpoint(ck_n, every=10, resume=True), backend="torch")
    with pytest.raises(ValueError, match="written by the torch backend; this run uses native .*--backend torch"):
        train_tabular(p, ALGOS, s, seed=SEEDS, checkpoint=Checkpoint(ck_t, every=10, resume=True), backend="native")
    r = train_tabular(p, ALGOS, s, seed=SEEDS, checkpoint=Checkpoint(ck_t, every=10, resume=True), backend="auto")
    assert r.backend == "torch" and not r.stopped


TRAIN = ["train", "--map", "empty-8-8", "--start", "0,0", "--goal", "6,5", "--algo", "iql", "--seeds", "3",
         "--episodes", "400", "--q-init", "-3", "--quiet"]


class _RaisingBar:
    """A ProgressBar stand-in that raises KeyboardInterrupt (or sends SIGINT) at its ``at``-th call."""

    calls = 0
    at = 3
    signal = False

    def __init__(self, *a, **k):
        pass

    def __call__(self, fraction, text=""):
        type(self).calls += 1
        if type(self).calls == type(self).at:
            if type(self).signal:
                import os
                import signal

                os.kill(os.getpid(), signal.SIGINT)  # a real Ctrl-C: deferred to the chunk's end
            else:
                raise KeyboardInterrupt

    def close(self):
        pass


def _resume_args(err: str) -> list[str]:
    line = err.strip().splitlines()[-1]
    args = shlex.split(line)
    assert args[1:4] == ["-m", "iql_torch.cli", "train"], line
    return args[3:]


@pytest.fixture
def python_sigint():
    """Python's own Ctrl-C handler for the test (whatever an earlier test or the parent installed), then the old one."""
    import signal

    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


@pytest.mark.slow
@needs_native
@pytest.mark.parametrize("backend, at, real_signal", [("native", 3, False), ("native", 2, True), ("torch", 4, False)])  # real Ctrl-C at call 2: after the first chunk, mid-run whatever the chunk timing (call 5 can be the final report)
def test_ctrl_c_writes_a_checkpoint_and_prints_the_resume_command(tmp_path, capsys, monkeypatch, backend, at,
                                                                  real_signal, python_sigint):
    import iql_torch.experiments as experiments

    train = TRAIN + ["--backend", backend] + (["--episodes", "60"] if backend == "torch" else [])
    ref_out = tmp_path / "ref"
    assert main(train + ["--out", str(ref_out)]) == 0
    capsys.readouterr()
    out = tmp_path / "run"
    monkeypatch.setattr(_RaisingBar, "calls", 0)
    monkeypatch.setattr(_RaisingBar, "at", at)
    monkeypatch.setattr(_RaisingBar, "signal", real_signal)
    with monkeypatch.context() as m:
        m.setattr(experiments, "ProgressBar", _RaisingBar)
        assert main(train + ["--checkpoint-every", "100000", "--out", str(out)]) == 130
    err = capsys.readouterr().err
    ck = out / "checkpoint.pt"  # the default checkpoint path: under --out
    assert "interrupted after" in err and f"checkpoint {ck} written" in err and ck.is_file()
    assert not (out / "results.json").exists() and not (out / "checkpoint.pt.tmp").exists()
    d = load_checkpoint(ck)
    assert d["backend"] == backend
    unfinished = (d["state"]["state"][:, 7] == 0) if backend == "native" else (d["state"]["phase"] != 1)
    assert bool(unfinished.any())  # stopped mid-run
    args = _resume_args(err)
    assert args[-3:] == ["--checkpoint", str(ck), "--resume"] and "--episodes" in args and "--q-init" in args
    assert main(args) == 0
    a = json.loads((ref_out / "results.json").read_text())
    b = json.loads((out / "results.json").read_text())
    assert a["runs"] == b["runs"] and a["summary"] == b["summary"]


def test_default_checkpoint_paths_and_a_directory(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(TRAIN + ["--episodes", "30", "--checkpoint-every", "50", "--out", str(out)]) == 0
    assert (out / "checkpoint.pt").is_file() and (out / "results.json").is_file()
    capsys.readouterr()
    assert main(TRAIN + ["--episodes", "30", "--resume", "--out", str(tmp_path / "none")]) == 2
    assert "no checkpoint at" in capsys.readouterr().err
    assert main(TRAIN + ["--episodes", "30", "--checkpoint", str(tmp_path), "--resume"]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path} is a directory" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("backend", ["native", "torch"])
def test_threads_beyond_the_machine_are_capped_with_a_note(tmp_path, capsys, backend):
    from iql_torch.train import bounded_threads, usable_cpus

    cap = usable_cpus()
    try:
        assert main(["train", "--map", "empty-8-8", "--episodes", "20", "--seeds", "2", "--backend", backend,
                     "--threads", "100000", "--quiet", "--out", str(tmp_path)]) == 0
        err = capsys.readouterr().err
        assert f"--threads 100000 is more than the {cap} CPU(s) this process may use; using {cap}" in err
        assert torch.get_num_threads() == cap
    finally:
        torch.set_num_threads(1)
    assert bounded_threads(None) == (1, None) and bounded_threads(cap) == (cap, None)
    assert bounded_threads(None, "native") == (cap, None)


def _state_bytes(tensors) -> int:
    return sum(t.numel() * t.element_size() for t in tensors)


@pytest.mark.parametrize("backend", ["torch", "native"])
def test_the_memory_estimate_matches_the_state_allocated(backend):
    from iql_torch.experiments import ReproduceSettings, prepare
    from iql_torch.train import estimate_memory

    if backend == "native" and not native.available():
        pytest.skip("native trainer unavailable")
    prep = prepare(ReproduceSettings(map="paper-25-25", seeds=3, algos=("iql", "cql")))
    p, s = prep.problem, prep.train_settings
    est = estimate_memory(p, s, backend)
    if backend == "torch":
        t = TorchLoop(p, prep.configs, s, seed=prep.seeds)
        measured = _state_bytes(v for _, _, _, v in t.start().tensors())
        state_est = est["total"]
    else:
        r = NativeLoop(p, prep.configs, s, prep.seeds)
        r.advance(64)
        measured = _state_bytes([r.q, r.state, r.octile, *r.history()])
        measured += p.tables.n_maps * p.n_cells * (p.n_actions * 4 + 1)  # the C++ copy of the step tables
        state_est = est["total"] - est["chains"] - est["visits"]  # those two: per-thread C++ scratch
    measured += p.batch * p.n_cells * p.n_actions * 4  # the result's copy of the Q-tables
    assert measured <= state_est <= 1.3 * measured, (measured, est)


def test_a_run_beyond_the_memory_is_refused_in_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("IQL_TORCH_MAX_MEMORY", "1M")
    assert main(["train", "--map", "paper-25-25", "--seeds", "200", "--quiet", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "needs about" in err and "--seeds" in err, err
    assert "the limit is 1.05 MB (IQL_TORCH_MAX_MEMORY)" in err


@pytest.mark.parametrize("backend", ["native", "torch"])
def test_a_huge_episode_budget_with_an_early_stop_allocates_little(tmp_path, capsys, backend):
    import resource

    if backend == "native" and not native.available():
        pytest.skip("native trainer unavailable")
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB
    assert main(["train", "--map", "empty-8-8", "--start", "0,0", "--goal", "2,1", "--repeat", "3", "--seeds", "1",
                 "--backend", backend,
                 "--episodes", "2147483648", "--quiet", "--out", str(tmp_path)]) == 0
    grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    assert grown < 200_000, f"the peak RSS grew by {grown} KiB"  # the up-front history would be 10 GB
    run = json.loads((tmp_path / "results.json").read_text())["runs"][0]
    assert run["converged"] and run["episodes"] < 1000


def _tamper(ck, change):
    d = torch.load(ck, weights_only=True)
    change(d["state"])
    torch.save(d, ck)



TAMPER = [  # backend, change, what the error names
    ("torch", lambda st: st["cell"].__setitem__(1, 999), "entry cell is 999 at flat index 1"),
    ("torch", lambda st: st["q"].view(-1).__setitem__(7, float("nan")), "entry q holds nan at flat index 7"),
    ("torch", lambda st: st.__setitem__("steps_done", -5), "entry steps_done is -5"),
    ("torch", lambda st: st["learner.memory.actions"].__setitem__((0, 0), 9), "entry learner.memory.actions is 9"),
    ("torch", lambda st: st["phase"].__setitem__(0, 7), "entry phase is 7"),
    ("torch", lambda st: st.__setitem__("q", st["q"].double()), "entry q: torch.float64"),
    ("native", lambda st: st["state"].__setitem__((2, 6), -3), "entry state[:, 6] (cell) is -3"),
    ("native", lambda st: st["q"].view(-1).__setitem__(3, float("inf")), "entry q holds inf"),
    ("native", lambda st: st["state"].__setitem__((0, 8), -5), "(counter) is -5"),
    ("native", lambda st: st.__setitem__("episodes_done", -5), "entry episodes_done is -5"),
    ("native", lambda st: st["steps_history"].__setitem__((0, 0), -1), "entry steps_history is -1"),
    ("native", lambda st: st.__setitem__("octile", st["octile"][:2]), "entry octile: torch.float64 (2,)"),
]


@pytest.mark.parametrize("backend, change, named", TAMPER)
def test_a_tampered_checkpoint_is_refused_naming_the_entry(tmp_path, backend, change, named):
    if backend == "native" and not native.available():
        pytest.skip("native trainer unavailable")
    p, s = _problem(), TrainSettings(max_episodes=40)
    ck = tmp_path / "ck.pt"
    train_tabular(p, ALGOS, s, seed=SEEDS, checkpoint=Checkpoint(ck, every=1000, stop_after=40), backend=backend)
    _tamper(ck, change)
    with pytest.raises(ValueError) as e:
        train_tabular(p, ALGOS, s, seed=SEEDS, checkpoint=Checkpoint(ck, every=1000, resume=True), backend=backend)
    msg = str(e.value)
    assert named in msg and str(ck) in msg and "\n" not in msg, msg


def test_cli_reports_a_tampered_checkpoint_in_one_line(tmp_path, capsys):
    base = TRAIN + ["--episodes", "60", "--backend", "torch", "--out", str(tmp_path)]
    assert main(base + ["--checkpoint-every", "50", "--stop-after", "100"]) == 0
    _tamper(tmp_path / "checkpoint.pt", lambda st: st["q"].view(-1).__setitem__(0, float("nan")))
    capsys.readouterr()
    assert main(base + ["--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "checkpoint entry q holds nan" in err


def test_a_failed_checkpoint_write_names_the_path_and_leaves_no_temporary(tmp_path, monkeypatch, capsys):
    import os

    from iql_torch.core import files

    def full(fd, data):  # the disk fills half-way through the temporary file
        os.write(fd, data[: len(data) // 2])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files, "_write_all", full)
    ck = tmp_path / "ck.pt"
    with pytest.raises(OSError, match=f"^\\[Errno 28\\] cannot write {ck}: No space left on device$"):
        train_tabular(_problem(), ALGOS, TrainSettings(max_episodes=20), seed=SEEDS, checkpoint=Checkpoint(ck, every=10),
                      backend="torch")
    assert list(tmp_path.iterdir()) == []
    assert main(TRAIN + ["--episodes", "20", "--checkpoint", str(ck), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err == f"iql-torch: error: cannot write {ck}: No space left on device\n"
    assert sorted(p.name for p in tmp_path.rglob("*")) in ([], ["o"]) and not ck.exists()  # no temporary file


def test_checkpointed_training_refuses_a_capture_mode_on_the_native_backend(tmp_path):
    """As without checkpoints: a captured run is the torch loop, so asking for native too is an error."""

    p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2))
    for run in (lambda: train_tabular(p, ["iql"], TrainSettings(max_episodes=5), seed=0, backend="native", capture="compile"),
                lambda: train_tabular(p, ["iql"], TrainSettings(max_episodes=5), seed=0, backend="native",
                                      capture="compile", checkpoint=Checkpoint(tmp_path / "ck.pt", every=10))):
        with pytest.raises(ValueError, match="capture=compile is a torch-backend mode; the backend is native"):
            run()
