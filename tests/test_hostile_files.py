"""Hostile files: checkpoints and net files that carry code or were tampered with, runs killed
with SIGKILL and resumed, two runs on one folder, edited sweep shards, failing writes.

Every refusal is one line (exit status 2, ``iql-torch: error: ...``) naming the file, and a
file's payload never runs: the marker file it would write must not exist afterwards."""

import io
import json
import os
import pickle
import shlex
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

from iql_torch.cli import main  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NEURAL = "--frames 64 --envs 4 --frames-per-batch 32 --batch-size 16 --n-eval 4 --quiet --threads 1"
TAB = "--map empty-8-8 --start 0,0 --goal 3,2 --seeds 2 --episodes 30 --quiet --backend torch"


def _one_line(capsys, argv: str, d: Path) -> str:
    """Run ``argv`` (``{d}``: the test's folder); assert exit 2 with one ``iql-torch: error:`` line; that line."""
    rc = main(shlex.split(argv.format(d=d)))
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2, (argv, out, err)
    assert len(lines) == 1 and lines[0].startswith("iql-torch: error: ") and "Traceback" not in err, err
    return lines[0]


# ---------------------------------------------------------------------- payloads

class _Payload:
    """Unpickling it runs ``touch MARKER`` (os.system): what a crafted checkpoint would do."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {shlex.quote(str(self.marker))}",))


def _payload_file(kind: str, path: Path, marker: Path) -> Path:
    """A file whose unpickling writes ``marker``, as a train-neural checkpoint would look at its top level."""
    obj = {"format": "iql_torch.train-neural/3", "settings": {}, "net": _Payload(marker)}
    if kind == "pickle":  # a plain pickle (the highest protocol)
        path.write_bytes(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))
    elif kind == "pickle0":  # a plain pickle of protocol 0 (text opcodes)
        path.write_bytes(pickle.dumps(obj, protocol=0))
    elif kind == "torch-zip":  # torch.save's zip format
        torch.save(obj, path)
    elif kind == "torch-legacy":  # torch.save's older, non-zip format
        torch.save(obj, path, _use_new_zipfile_serialization=False)
    return path


KINDS = ("pickle", "pickle0", "torch-zip", "torch-legacy")


@pytest.mark.parametrize("kind", KINDS)
def test_each_payload_file_does_run_its_payload_when_unpickled_unsafely(tmp_path, kind):
    """The payloads are live: an unsafe load writes the marker (so its absence below means something)."""
    marker = tmp_path / "PWNED"
    p = _payload_file(kind, tmp_path / "evil.pt", marker)
    if kind.startswith("pickle"):
        pickle.loads(p.read_bytes())
    else:
        torch.load(p, weights_only=False)
    assert marker.exists()


COMMANDS = {
    "evaluate": "evaluate --checkpoint {evil} --pool random:8x8:0.1 --episodes 2 --quiet",
    "init-from": f"train-neural {NEURAL} --init-from {{evil}} --out {{d}}/o",
    "neural-resume": f"train-neural {NEURAL} --resume --out {{d}}/o",  # {evil} is OUT/checkpoint.pt
    "train-resume": f"train {TAB} --resume --checkpoint {{evil}} --out {{d}}/t",
    "render": "render --checkpoint {evil} --out {d}/x.png --quiet",
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
@pytest.mark.parametrize("kind", KINDS)
def test_a_crafted_file_is_refused_and_its_payload_never_runs(capsys, tmp_path, kind, command):
    marker = tmp_path / "PWNED"
    evil = tmp_path / "o" / "checkpoint.pt" if command == "neural-resume" else tmp_path / "evil.pt"
    evil.parent.mkdir(exist_ok=True)
    _payload_file(kind, evil, marker)
    line = _one_line(capsys, COMMANDS[command].replace("{evil}", str(evil)), tmp_path)
    assert str(evil) in line
    assert "arbitrary unpickling" in line or "not a readable" in line, line
    assert not marker.exists()


# ---------------------------------------------------------------------- tampered train-neural checkpoints

@pytest.fixture(scope="module")
def neural_checkpoint(tmp_path_factory):
    """A finished tiny train-neural run's OUT/checkpoint.pt, as plain data."""
    d = tmp_path_factory.mktemp("neural")
    assert main(shlex.split(f"train-neural {NEURAL} --checkpoint-every 32 --out {d}")) == 0
    return torch.load(d / "checkpoint.pt", weights_only=True)


def _set(path):
    """A tamper: set the entry at ``path`` (keys, last one set) to ``value``."""
    def tamper(data, value):
        *head, last = path
        for k in head:
            data = data[k]
        if value is _DROP:
            del data[last]
        else:
            data[last] = value
    return tamper


_DROP = object()


def _nan_weight(data, _):
    k = sorted(data["net"])[0]
    data["net"][k].view(-1)[0] = float("nan")


def _inf_moved(data, _):
    data["moved"][0] = float("inf")


TAMPERS = [
    ("gamma-5", _set(("settings", "algo", "gamma")), 5.0,
     "its settings: DQN.gamma must be a number in [0, 1], got 5.0"),
    ("gamma-edited", _set(("settings", "algo", "gamma")), 0.5,
     "resume: the settings differ from the checkpoint's in ['algo.gamma']"),
    ("lr-overflow", _set(("settings", "algo", "lr")), 1e39, "its settings: DQN.lr = 1e+39 is beyond float32's range"),
    ("algo-edited", _set(("settings", "algo", "kind")), "ebu",
     "its settings: algo: unknown field(s) ['double', 'prioritized', 'priority_alpha', 'priority_beta'] of EBU"),
    ("hidden-edited", _set(("settings", "net", "hidden")), (8,), "resume: the settings differ from the checkpoint's in "
     "['net.hidden']"),
    ("part-unknown", _set(("settings", "planner")), {}, "its settings: unknown settings part(s) ['planner']"),
    ("net-kind-unknown", _set(("settings", "net", "kind")), "transformer",
     "its settings: net: kind must be one of mlp, onehot, conv, vin, gppn, dilated, got 'transformer'"),
    ("no-settings", _set(("settings",)), _DROP, "an invalid or tampered train-neural checkpoint: no 'settings' in it"),
    ("frames-negative", _set(("frames",)), -32, "frames is -32, not a whole number of batches of 32 frames"),
    ("frames-odd", _set(("frames",)), 33, "frames is 33, not a whole number of batches of 32 frames"),
    ("wall-nan", _set(("wall",)), float("nan"), "wall is nan, not a finite number of seconds >= 0"),
    ("updates-edited", _set(("learner", "updates")), 10**9, "learner updates is 1000000000, not an int in 0..8 (64 frames, 4 updates a batch)"),
    ("curve-backwards", _set(("curve",)), [(0, 0.0, None), (64, 0.5, 0.0), (32, 0.5, 0.0)], "curve point 2 is"),
    ("net-nan", _nan_weight, None, "its net weights hold nan (entry "),
    ("moved-inf", _inf_moved, None, "moved"),
    ("cell-off-map", _set(("env_state", "cell")), torch.full((4,), 999), "env_state cell holds 999 at flat index 0"),
]


@pytest.mark.parametrize("case,tamper,value,expect", TAMPERS, ids=[t[0] for t in TAMPERS])
def test_a_tampered_neural_checkpoint_is_refused_naming_the_entry(capsys, tmp_path, neural_checkpoint, case, tamper,
                                                                  value, expect):
    import copy

    data = copy.deepcopy(neural_checkpoint)
    tamper(data, value)
    (tmp_path / "o").mkdir()
    ck = tmp_path / "o" / "checkpoint.pt"
    torch.save(data, ck)
    line = _one_line(capsys, f"train-neural {NEURAL} --checkpoint-every 32 --frames 128 --resume --out {{d}}/o",
                     tmp_path)
    assert expect in line, line
    assert str(ck) in line or line.startswith("iql-torch: error: resume: the settings differ")


def test_evaluate_refuses_a_neural_checkpoint_without_its_settings(capsys, tmp_path, neural_checkpoint):
    data = {k: v for k, v in neural_checkpoint.items() if k != "settings"}
    torch.save(data, tmp_path / "ck.pt")
    line = _one_line(capsys, "evaluate --checkpoint {d}/ck.pt --map empty-8-8 --rows 2 --quiet", tmp_path)
    assert line == f"iql-torch: error: {tmp_path}/ck.pt: an invalid or tampered train-neural checkpoint: no settings in it"


# ---------------------------------------------------------------------- net (policy) files

def _policy(tmp_path, edit=None):
    from iql_torch.experiments import save_policy
    from iql_torch.rl import ConvQ, VINQ

    torch.manual_seed(0)
    p = save_policy(VINQ(8, k=3) if edit == "vin" else ConvQ(8, channels=(4,)), tmp_path / "p.pt")
    return torch.load(p, weights_only=True), p


POLICY_EDITS = [
    ("kind-conv-says-vin", lambda d: d.update(net="vin"), "a vin policy whose config has unknown keys ['channels']"),
    ("state-dict-string", lambda d: d.update(state_dict="weights"),
     "its conv net weights must be a dict of named tensors, got str"),
    ("weight-shape", lambda d: d["state_dict"].update({k: torch.zeros(3) for k in list(d["state_dict"])[:1]}),
     "a broken conv policy file (RuntimeError: "),
    ("weight-nan", lambda d: next(iter(d["state_dict"].values())).view(-1).__setitem__(0, float("nan")),
     "its conv net weights hold nan (entry "),
    ("unknown-net", lambda d: d.update(net="transformer"), "unknown net 'transformer'"),
    ("vin-huge-k", lambda d: d["config"].update(k=10**9), "a vin policy whose config k is 1000000000: past the limit"),
]


@pytest.mark.parametrize("case,edit,expect", POLICY_EDITS, ids=[e[0] for e in POLICY_EDITS])
def test_a_broken_or_edited_policy_file_is_one_line_naming_it(capsys, tmp_path, case, edit, expect):
    data, p = _policy(tmp_path, "vin" if case == "vin-huge-k" else None)
    edit(data)
    torch.save(data, p)
    line = _one_line(capsys, "evaluate --checkpoint {d}/p.pt --pool random:8x8:0.1 --episodes 2 --quiet", tmp_path)
    assert line.startswith(f"iql-torch: error: {p}: ") and expect in line, line


def test_init_from_a_net_holding_nan_is_refused(capsys, tmp_path, neural_checkpoint):
    import copy

    data = copy.deepcopy(neural_checkpoint)
    _nan_weight(data, None)
    torch.save(data, tmp_path / "init.pt")
    line = _one_line(capsys, f"train-neural {NEURAL} --init-from {{d}}/init.pt --out {{d}}/o", tmp_path)
    assert f"{tmp_path}/init.pt: its net weights hold nan (entry " in line


# ---------------------------------------------------------------------- tampered tabular checkpoints

@pytest.fixture(scope="module")
def tabular_checkpoint(tmp_path_factory):
    """A tabular train run stopped after 10 steps: its OUT/checkpoint.pt as plain data."""
    d = tmp_path_factory.mktemp("tab")
    assert main(shlex.split(f"train {TAB} --out {d} --checkpoint-every 10 --stop-after 10")) == 0
    return torch.load(d / "checkpoint.pt", weights_only=True)


def _q_inf(data, _):
    data["state"]["q"][0, 0, 0] = float("inf")


TAB_TAMPERS = [
    ("alpha-5", _set(("config", "alpha")), 5.0, "alpha is 5.0 there and 0.1 now"),
    ("gamma-huge", _set(("config", "gamma")), 1e9, "gamma is 1000000000.0 there and 0.99 now"),
    ("state-alpha-5", _set(("state", "learner.alpha")), torch.full((2,), 5.0), "learner.alpha"),
    ("backtracking-switched", _set(("state", "learner.backtrack")), torch.zeros(2, dtype=torch.bool),
     "learner.backtrack"),
    ("steps-done-negative", _set(("state", "steps_done")), -5, "steps_done"),
    ("q-inf", _q_inf, None, "checkpoint entry q holds inf at flat index 0"),
]


@pytest.mark.parametrize("case,tamper,value,expect", TAB_TAMPERS, ids=[t[0] for t in TAB_TAMPERS])
def test_a_tampered_tabular_checkpoint_is_refused_on_resume(capsys, tmp_path, tabular_checkpoint, case, tamper, value,
                                                            expect):
    import copy

    data = copy.deepcopy(tabular_checkpoint)
    tamper(data, value)
    torch.save(data, tmp_path / "ck.pt")
    line = _one_line(capsys, f"train {TAB} --out {{d}}/o --checkpoint {{d}}/ck.pt --resume", tmp_path)
    assert f"{tmp_path}/ck.pt" in line and expect in line, line


def test_render_refuses_a_checkpoint_whose_q_is_inf(capsys, tmp_path, tabular_checkpoint):
    import copy

    data = copy.deepcopy(tabular_checkpoint)
    _q_inf(data, None)
    torch.save(data, tmp_path / "ck.pt")
    line = _one_line(capsys, "render --checkpoint {d}/ck.pt --out {d}/x.png --quiet", tmp_path)
    assert f"{tmp_path}/ck.pt" in line and "q holds inf at flat index 0" in line, line
    assert not (tmp_path / "x.png").exists()


# ---------------------------------------------------------------------- sweep shards

SWEEP = 'maps = ["shipped:empty-8-8"]\nalgos = ["iql"]\nrows = 2\nrows_per_shard = 1\nepisodes = 30\ntable = "csv"\n'


def test_sweep_resume_runs_an_edited_shard_again_and_says_why(capsys, tmp_path):
    (tmp_path / "s.toml").write_text(SWEEP)
    argv = "sweep --config {d}/s.toml --ray none --out {d}/o --quiet"
    assert main(shlex.split(argv.format(d=tmp_path))) == 0
    capsys.readouterr()
    want = (tmp_path / "o" / "results.csv").read_text()
    shards = sorted((tmp_path / "o" / "shards").glob("*.json"))
    assert len(shards) == 2
    edits = [("reached", "banana", "reached is 'banana', not true or false"),
             ("moves", -7, None), ("env_steps", -1, "env_steps is -1, not an int >= 0"),
             ("octile", float("inf"), None), ("row", 5, "row is 5, not this shard's ")]
    for key, value, why in edits:
        data = json.loads(shards[0].read_text())
        row = data["table"][0]
        row[key] = value
        if key == "moves":  # on a reached row: an int >= 0; on an unreached one: no path at all
            why = ("moves is -7, not an int >= 0" if row["reached"] else "an unreached row with a path")
        if key == "octile":
            why = ("octile is inf, not a finite length >= 0" if row["reached"] else "an unreached row with a path")
        shards[0].write_text(json.dumps(data))
        assert main(shlex.split(argv.format(d=tmp_path).replace(" --quiet", "") + " --resume")) == 0
        out, err = capsys.readouterr()
        assert f"iql-torch: shard {shards[0].stem}: its file {shards[0]} is damaged or not this shard's (row 0: " \
               f"{why}" in err, (key, err)
        assert "2 shards: 1 run now, 1 finished before, 0 failed" in out, out
        assert (tmp_path / "o" / "results.csv").read_text() == want  # run again: the table of the first run
        assert json.loads(shards[0].read_text())["table"][0][key] != value


# ---------------------------------------------------------------------- SIGKILL and resume, the out-folder lock

KILL_ARGS = f"train-neural {NEURAL} --frames 512 --checkpoint-every 128 --eval-every 128"

#: run the CLI in a subprocess that SIGKILLs itself at a chosen point: argv[1] = MODE:N
_KILLER = r'''
import os, signal, sys
mode, n = sys.argv[1].split(":"); n = int(n)
count = [0]
def hit():
    count[0] += 1
    if count[0] == n:
        os.kill(os.getpid(), signal.SIGKILL)
if mode == "loss":  # after the n-th loss row is logged
    from torchrl.record.loggers import CSVLogger
    real = CSVLogger.log_scalar
    def log_scalar(self, name, value, step=None):
        real(self, name, value, step=step)
        if name == "loss":
            hit()
    CSVLogger.log_scalar = log_scalar
elif mode == "eval":  # after the n-th evaluation is logged (before that batch's checkpoint)
    import iql_torch.rl.driver as driver
    real = driver._log
    def _log(*a):
        real(*a)
        hit()
    driver._log = _log
elif mode == "write":  # inside the n-th checkpoint write: its temporary file written, not yet renamed
    from iql_torch.core import files
    real = files._write_all
    def _write_all(fd, data):
        real(fd, data)
        if "checkpoint.pt" in os.readlink(f"/proc/self/fd/{fd}"):
            hit()
    files._write_all = _write_all
from iql_torch.cli import main
sys.exit(main(sys.argv[2:]))
'''


def _logs(out: Path) -> dict:
    return {p.name: p.read_text() for p in sorted((out / "log" / "scalars").glob("*.csv"))}


def _result(out: Path) -> dict:
    r = json.loads((out / "results.json").read_text())
    return {k: v for k, v in r.items() if k not in ("wall", "fps")}  # the timings differ from run to run


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole")
    assert main(shlex.split(f"{KILL_ARGS} --out {out}")) == 0
    return _result(out), _logs(out)


@pytest.mark.parametrize("point", [pytest.param("loss:6", marks=pytest.mark.slow),
                                   pytest.param("eval:3", marks=pytest.mark.slow),
                                   pytest.param("write:2", marks=pytest.mark.slow),
                                   pytest.param("loss:14", marks=pytest.mark.slow)])
def test_train_neural_killed_and_resumed_equals_the_uninterrupted_run_logs_included(capsys, tmp_path, uninterrupted,
                                                                                    point):
    out = tmp_path / "o"
    argv = [sys.executable, "-c", _KILLER, point, *shlex.split(f"{KILL_ARGS} --out {out}")]
    r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode == -signal.SIGKILL, (r.returncode, r.stderr)
    assert (out / "checkpoint.pt").is_file() and not (out / "results.json").exists()
    killed = _logs(out)
    if point.startswith("write:"):
        assert [p.name.split(".")[1] for p in out.glob("*.tmp")] == ["checkpoint"]
    assert main(shlex.split(f"{KILL_ARGS} --out {out} --resume")) == 0, capsys.readouterr().err
    result, logs = uninterrupted
    assert _result(out) == result
    assert {"eval_success.csv", "loss.csv"} <= set(logs)
    assert _logs(out) == logs
    for name, text in logs.items():
        frames = [int(line.split(",")[0]) for line in text.splitlines()[1:]]
        assert frames == sorted(set(frames))  # the frames column never goes back nor repeats
        assert frames or name == "eval_gap.csv"  # (a gap is logged only once a held-out goal is reached)
    assert not list(out.rglob("*.tmp"))  # a temporary file the kill left (write:2) is gone too
    if point == "loss:6":  # the killed run had logged past its checkpoint (frame 128): those rows were cut
        assert killed["loss.csv"] != logs["loss.csv"] and "192," in killed["loss.csv"]


@pytest.mark.slow  # two train-neural processes: about 4 s
def test_two_runs_on_one_out_folder_are_refused_by_its_lock(capsys, tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom pathlib import Path\nfrom iql_torch.rl.rundir import out_lock\n"
         "with out_lock(Path(sys.argv[1])):\n    print('held', flush=True)\n    time.sleep(300)\n", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "held\n"
        line = _one_line(capsys, f"train-neural {NEURAL} --out {{d}}/o", tmp_path)
        assert line == (f"iql-torch: error: train_neural: {out} is in use by another train-neural run (it holds "
                        f"{out}/.train-neural.lock); wait for it or choose another out folder")
        assert not (out / "results.json").exists() and not (out / "log").exists()
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=60)
    assert main(shlex.split(f"train-neural {NEURAL} --out {out}")) == 0  # a killed run holds no lock
    assert (out / "results.json").is_file()


# ---------------------------------------------------------------------- failing writes

@pytest.mark.parametrize("argv", [f"train {TAB} --checkpoint-every 5 --out {{d}}/o",
                                  f"train-neural {NEURAL} --frames 128 --checkpoint-every 32 --out {{d}}/o"],
                         ids=["train", "train-neural"])
def test_a_failed_checkpoint_write_is_one_line_naming_it_with_no_temporary_left(capsys, tmp_path, monkeypatch, argv):
    import errno

    from iql_torch.core import files

    real = files._write_all

    def full_disk(fd, data):
        if ".checkpoint.pt." in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(errno.ENOSPC, "No space left on device")
        real(fd, data)

    monkeypatch.setattr(files, "_write_all", full_disk)
    line = _one_line(capsys, argv, tmp_path)
    assert line == f"iql-torch: error: cannot write {tmp_path}/o/checkpoint.pt: No space left on device"
    assert not list(tmp_path.rglob("*.tmp")) and not (tmp_path / "o" / "checkpoint.pt").exists()


@pytest.mark.slow
def test_a_file_size_limit_during_a_neural_checkpoint_is_one_line(tmp_path):
    """A real failing write: ``ulimit -f`` of 256 KiB, past which the checkpoint (its replay) cannot go."""
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (256 << 10, 256 << 10))

    out = tmp_path / "o"
    argv = [sys.executable, "-m", "iql_torch.cli", *shlex.split(f"train-neural {NEURAL} --frames 2048 --envs 16 "
                                                                f"--frames-per-batch 256 --checkpoint-every 256 --out {out}")]
    r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, preexec_fn=limit, timeout=300,
                       env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines()[-1] == f"iql-torch: error: cannot write {out}/checkpoint.pt: File too large"
    assert not list(out.rglob("*.tmp"))


def test_a_checkpoint_under_a_file_or_in_proc_is_refused_before_training(capsys, tmp_path):
    (tmp_path / "f").write_text("x")
    line = _one_line(capsys, f"train {TAB} --checkpoint {{d}}/f/ck.pt --out {{d}}/o", tmp_path)
    assert line == f"iql-torch: error: --checkpoint {tmp_path}/f/ck.pt: {tmp_path}/f is a file, not a folder"
    line = _one_line(capsys, f"train {TAB} --checkpoint /proc/ck.pt --out {{d}}/o", tmp_path)
    assert line.startswith("iql-torch: error: --checkpoint /proc/ck.pt: cannot write in /proc")
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").iterdir())


# ---------------------------------------------------------------------- evaluations that would run to their step cap

def test_an_evaluation_stops_a_greedy_loop_with_the_result_of_running_to_the_cap(monkeypatch):
    from iql_torch.experiments import evaluate as ev
    from iql_torch.rl import ConvQ

    torch.manual_seed(3)
    net = ConvQ(8, channels=(4,)).eval()  # untrained: most of its greedy paths loop
    fast = ev.evaluate_policy(net, "random:8x8:0.2", episodes=12, seed=1)
    monkeypatch.setattr(ev, "_reads_cells_only", lambda policy: False)  # every episode to its end, as before
    full = ev.evaluate_policy(net, "random:8x8:0.2", episodes=12, seed=1)
    unreached = [r for r in full["rows"] if not r["reached"]]
    assert len(unreached) >= 3 and all(r["steps"] == full["settings"]["max_steps"] for r in unreached)
    assert fast["rows"] == full["rows"]
    drop = ("total_s",)
    assert {k: v for k, v in fast["overall"].items() if k not in drop} == \
        {k: v for k, v in full["overall"].items() if k not in drop}


def test_a_conv_policy_on_a_64x64_map_is_evaluated_in_seconds(capsys, tmp_path):
    """Four rows of random-64-64-10 (a step cap of 16384): the untrained net's loops end at their first revisit."""
    from iql_torch.experiments import save_policy
    from iql_torch.rl import ConvQ

    torch.manual_seed(0)
    save_policy(ConvQ(8, channels=(4,)), tmp_path / "p.pt")
    assert main(shlex.split(f"evaluate --checkpoint {tmp_path}/p.pt --map random-64-64-10 --rows 4 --quiet "
                            f"--json {tmp_path}/r.json")) == 0
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["overall"]["rows"] == 4 and res["settings"]["max_steps"] == 16384
    assert all(r["steps"] == 16384 for r in res["rows"] if not r["reached"])


# ---------------------------------------------------------------------- the rest of the round's inputs

def test_a_read_only_json_is_refused_before_the_run_and_kept(capsys, tmp_path):
    ro = tmp_path / "r.json"
    ro.write_text("old\n")
    ro.chmod(0o444)
    line = _one_line(capsys, "bench-maps --map empty-8-8 --rows 1 --episodes 20 --quiet --json {d}/r.json", tmp_path)
    assert line == f"iql-torch: error: --json: cannot write {ro}: Permission denied (a read-only file)"
    assert ro.read_text() == "old\n" and not ro.stat().st_mode & 0o222


@pytest.mark.slow
def test_bench_maps_refuses_100k_boston_rows_before_any_optimum(capsys, tmp_path, monkeypatch):
    import iql_torch.experiments.bench_maps as bm

    boston = ROOT / "envs" / "Boston_2_256.map"
    rows = (ROOT / "envs" / "Boston_2_256.map.scen").read_text().splitlines()[1:]
    (tmp_path / "b.scen").write_text("version 1\n" + "\n".join(rows[i % len(rows)] for i in range(100_000)) + "\n")

    def no_optimum(*a, **k):
        raise AssertionError("an optimum was computed before the size check")

    monkeypatch.setattr(bm, "shortest_path_lengths", no_optimum)
    line = _one_line(capsys, f"bench-maps --map {boston} --scen {{d}}/b.scen --rows 100000 --episodes 3 --quiet",
                     tmp_path)
    big = [rows[i % len(rows)].split("\t") for i in range(100_000)]
    trained = sum(1 for f in big if f[4:6] != f[6:8])  # rows whose start is the goal are not trained
    assert 99_000 < trained < 100_000
    gb = trained * 256 * 256 * 8 * 8 / 1e9  # q-tables: cells x 8 actions x 8 bytes per env
    assert line.startswith(f"iql-torch: error: --rows: a batch of {trained} envs (q-tables {gb:.2f} GB"), line


@pytest.mark.parametrize("value", ["inf", "1e400", "nan", "-5"])
def test_a_memory_limit_variable_that_is_no_finite_size_is_one_line(capsys, tmp_path, monkeypatch, value):
    monkeypatch.setenv("IQL_TORCH_MAX_MEMORY", value)
    line = _one_line(capsys, f"train {TAB} --out {{d}}/o", tmp_path)
    assert line == (f"iql-torch: error: IQL_TORCH_MAX_MEMORY must be a finite positive number (at most 2**63), "
                    f"got {value.upper()!r}") or ("IQL_TORCH_MAX_MEMORY" in line and value.upper() in line), line


def test_a_parquet_table_without_pyarrow_is_one_line_before_any_shard(capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # "import pyarrow" raises ImportError, installed or not
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    (tmp_path / "s.toml").write_text(SWEEP.replace('table = "csv"', 'table = "parquet"'))
    line = _one_line(capsys, "sweep --config {d}/s.toml --ray none --out {d}/o --quiet", tmp_path)
    assert line == (f"iql-torch: error: {tmp_path}/s.toml: key 'table': 'parquet' needs pyarrow, not installed here: "
                    "from the checkout, .venv/bin/pip install -e \".[parquet]\" (or table = \"csv\")")
    assert not (tmp_path / "o" / "shards").exists()


@pytest.mark.slow  # a train-neural subprocess: about 5 s
def test_a_diverged_run_is_one_line_on_the_real_stderr(tmp_path):
    """Through a real process: nothing else (no TorchRL INFO note) reaches stderr before the error line."""
    argv = [sys.executable, "-m", "iql_torch.cli",
            *shlex.split(f"train-neural {NEURAL} --frames 256 --optimizer sgd --lr 1e10 --out {tmp_path}/o")]
    r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode == 2 and r.stdout == "", (r.stdout, r.stderr)
    assert r.stderr.endswith("\n") and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith("iql-torch: error: the loss became inf at update ")
    assert "(SGD, learning rate 1e+10): the training diverged; lower the learning rate (--lr)" in r.stderr
