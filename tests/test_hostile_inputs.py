"""Hostile inputs, as a table: each case is a command line (and the small files it reads)
with the one-line error it must give (exit status 2, ``iql-torch: error: ...``, no
traceback), or, in ACCEPTED, what a correct run prints. The next finding is one line here.

In a case's argv, ``{d}`` is the case's own temporary folder; FILES name the files written
there first (text, bytes, or FIFO for a named pipe)."""

import errno
import json
import os
import resource
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

import iql_torch.experiments as experiments  # noqa: E402
from iql_torch.core.files import write_atomic  # noqa: E402
from iql_torch.train import TrainSettings, native  # noqa: E402
from iql_torch.cli import main  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

BIG = "99999999999999999999"  # > 2**64
I64 = str(2**63 - 1)
TINY = "--map empty-8-8 --start 0,0 --goal 3,2 --seeds 1 --episodes 30 --quiet --backend torch --out {d}/o"
FIFO = object()  # FILES value: a named pipe
MAP5 = "type octile\nheight 5\nwidth 5\nmap\n" + ".....\n" * 5  # m.map: an empty 5x5 Moving AI map


def scen(*rows, name="m.map"):
    """A version-1 .scen of rows (sx, sy, gx, gy, optimal_length) on a 5x5 map called ``name``."""
    return "version 1\n" + "".join(f"0\t{name}\t5\t5\t{a}\t{b}\t{c}\t{d}\t{o}\n" for a, b, c, d, o in rows)


NEURAL = "--frames 64 --envs 4 --frames-per-batch 32 --batch-size 16 --n-eval 4 --quiet --out {d}/o"
EV = "evaluate --checkpoint {d}/p.pt --quiet"
SWEEP = 'algos = ["iql"]\nrows = 1\nepisodes = 20\n'


def _policy_bytes() -> bytes:
    """A save_policy file of a tiny conv net, as bytes."""
    import tempfile
    from iql_torch.experiments import save_policy
    from iql_torch.rl import ConvQ

    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as d:
        return save_policy(ConvQ(8, channels=(4,)), Path(d) / "p.pt").read_bytes()


POLICY = _policy_bytes()
SQ2 = 2**0.5
BENCH = "bench-maps --map {d}/m.map --scen {d}/s.scen --episodes 60 --quiet --backend torch"
TABLE = BENCH.replace(" --quiet", "")  # --quiet leaves the table out


def _not_progress(err: str) -> list[str]:
    """stderr's lines but the progress bar's (``bench-maps  50.0% ...``)."""
    return [ln for ln in err.splitlines() if not ln.startswith("bench-maps ")]

# (case id, argv, {file name: content}, substring of the one-line error)
ERRORS = [
    # 1. integers beyond int64, named by their option
    ("episodes-huge", f"train {TINY} --episodes {BIG}", {}, "argument --episodes: episodes must be an integer >= 1 in the int64 range, got 99999999999999999999"),
    ("repeat-huge", f"train {TINY} --repeat {BIG}", {}, "argument --repeat: repeat must be an integer >= 1 in the int64 range, got"),
    ("seed-huge", f"train {TINY} --seed {BIG}", {}, "argument --seed: must be <="),
    ("seed-tiny", f"train {TINY} --seed -{BIG}", {}, "argument --seed: must be >= -9223372036854775808"),
    ("max-steps-huge", f"train {TINY} --max-steps {BIG}", {}, "argument --max-steps: max_steps must be None or an integer >= 1 in the int64 range, got"),
    ("seeds-huge", f"reproduce {TINY} --seeds {BIG}", {}, "argument --seeds: must be <="),
    ("rows-huge", f"bench-maps --map empty-8-8 --quiet --rows {BIG}", {}, "argument --rows: must be <="),
    ("chunks-huge", f"reproduce {TINY} --chunks {BIG}", {}, "argument --chunks: must be <="),
    ("row-huge", f"train --map empty-8-8 --quiet --row {BIG}", {}, "argument --row: must be <="),
    ("checkpoint-every-huge", f"train {TINY} --checkpoint-every {BIG}", {}, "argument --checkpoint-every: must be <="),
    ("start-huge", f"train {TINY} --start {BIG},0", {}, "argument --start: a cell's coordinates must fit in int64"),
    ("seed-plus-seeds", f"train {TINY} --seed {I64} --seeds 2", {}, "past the int64 range of seeds"),
    ("episodes-huge-config", "train --config {d}/c.toml", {"c.toml": f"episodes = {BIG}\n"},
     "option episodes: episodes must be an integer >= 1 in the int64 range, got 99999999999999999999"),
    # 2. output targets, checked before any training
    ("out-is-file", f"reproduce {TINY} --out {{d}}/f", {"f": "x"}, "/f is a file, not a folder"),
    ("out-under-file", f"reproduce {TINY} --out {{d}}/f/out", {"f": "x"}, "/f is a file, not a folder"),
    ("train-out-is-file", "train --map empty-8-8 --episodes 3 --quiet --out {d}/f", {"f": "x"}, "/f is a file, not a folder"),
    ("out-unwritable", f"reproduce {TINY} --out /proc/iql_out", {}, "--out /proc/iql_out: cannot write in /proc"),
    ("json-is-dir", "bench-maps --map empty-8-8 --rows 1 --quiet --json {d}", {}, "is a folder, not a file"),
    ("json-under-file", "bench-maps --map empty-8-8 --rows 1 --quiet --json {d}/f/r.json", {"f": "x"},
     "/f is a file, not a folder"),
    ("json-unwritable", "bench-maps --map empty-8-8 --rows 1 --quiet --json /proc/r.json", {}, "cannot write in /proc"),
    ("max-steps-huge-config", "train --config {d}/c.toml", {"c.toml": f"max-steps = {I64}1\n"},
     "option max_steps: max_steps must be None or an integer >= 1 in the int64 range, got"),
    # 3. config files: public options only, typed values, regular files of a bounded size
    ("config-stop-after", "train --config {d}/c.toml", {"c.toml": "stop-after = 5\n"}, "unknown option 'stop_after'"),
    ("config-alpha-string", "train --config {d}/c.toml", {"c.toml": 'alpha = "0.1"\n'},
     "option alpha: alpha must be a number in (0, 1], got the string '0.1'"),
    ("config-episodes-string", "reproduce --config {d}/c.toml", {"c.toml": 'episodes = "30"\n'},
     "option episodes: episodes must be an integer >= 1, got the string '30'"),
    ("config-seeds-float", "reproduce --config {d}/c.toml", {"c.toml": "seeds = 2.0\n"},
     "option seeds: expected an integer, got 2.0"),
    ("config-gamma-bool", "train --config {d}/c.toml", {"c.toml": "gamma = true\n"},
     "option gamma: gamma must be a number in [0, 1], got True"),
    ("config-quiet-string", "train --config {d}/c.toml", {"c.toml": 'quiet = "yes"\n'},
     "option quiet: expected true or false"),
    ("config-fifo", "train --config {d}/c.toml", {"c.toml": FIFO}, "must be a regular file, not a FIFO"),
    ("config-dev-zero", "train --config /dev/zero", {}, "/dev/zero: a config file must be a regular file, not a"),
    ("config-folder", "train --config {d}", {}, "must be a regular file, not a folder"),
    ("config-too-big", "train --config {d}/c.toml", {"c.toml": "# " + "x" * (1 << 20) + "\n"},
     "a config file must be at most 1048576 bytes"),
    # 4. scenario files: --strict makes a disagreeing optimal_length or another map's name an error
    ("scen-length-strict", BENCH + " --rows 1 --strict", {"m.map": MAP5, "s.scen": scen((0, 0, 3, 3, 99))},
     "s.scen row 0: optimal_length 99 differs from the map's shortest path 4.2426; --strict makes this an error"),
    ("scen-other-map-strict", BENCH + " --rows 1 --strict",
     {"m.map": MAP5, "s.scen": scen((0, 0, 3, 3, 3 * SQ2), name="maps/other.map")},
     "s.scen: its rows name map 'other', not the map used, 'm'; --strict"),
    ("scen-two-problems-strict", BENCH + " --rows 2 --strict",
     {"m.map": MAP5, "s.scen": scen((0, 0, 3, 3, 99), (0, 0, 1, 0, 7), name="o.map")}, "(and 2 more)"),
    ("train-start-is-goal", "train --map empty-8-8 --start 1,1 --goal 1,1 --quiet", {}, "is the goal itself"),
    ("train-scen-start-is-goal", "train --map {d}/m.map --scen {d}/s.scen --quiet",
     {"m.map": MAP5, "s.scen": scen((2, 2, 2, 2, 0))}, "is the goal itself"),
    # 5. smaller: a cell with a minus sign reaches the map's check (argparse alone took it for an option)
    ("start-negative", "train --map empty-8-8 --start -1,0 --goal 3,2 --quiet", {}, "start (x, y) = (-1, 0) is off the 8x8"),
    ("goal-negative", "train --map empty-8-8 --start 1,0 --goal -3,-2 --quiet", {}, "goal (x, y) = (-3, -2) is off the"),
    ("start-one-number", "train --map empty-8-8 --start -1 --goal 3,2 --quiet", {},
     "argument --start: expected a cell X,Y (two integers), got '-1'"),
    # already clear before this table: kept so that they stay so
    ("q-init-nan", "train --map empty-8-8 --q-init nan --quiet", {}, "argument --q-init: q_init must be a number or one of octile, exact, zero, got nan"),
    ("q-init-inf", "train --map empty-8-8 --q-init -inf --quiet", {}, "argument --q-init: q_init must be a number or one of octile, exact, zero, got -inf"),
    ("alpha-nan-config", "train --config {d}/c.toml", {"c.toml": "alpha = nan\n"}, "option alpha: alpha must be a number in (0, 1], got nan"),
    ("gamma-above-1", "train --map empty-8-8 --gamma 1.5", {}, "argument --gamma: gamma must be a number in [0, 1], got 1.5"),
    ("alpha-zero", "train --map empty-8-8 --alpha 0", {}, "argument --alpha: alpha must be a number in (0, 1], got 0.0"),
    ("episodes-zero", "train --map empty-8-8 --episodes 0", {}, "argument --episodes: episodes must be an integer >= 1, got 0"),
    ("seeds-text", "reproduce --seeds x", {}, "argument --seeds: expected an integer, got 'x'"),
    ("rows-zero", "bench-maps --map empty-8-8 --rows 0", {}, "argument --rows: must be >= 1"),
    ("rows-past-end", "bench-maps --map empty-8-8 --rows 9999 --quiet", {}, "more than the 32 rows"),
    ("goal-three-numbers", "train --map empty-8-8 --start 0,0 --goal 0,0,0", {}, "argument --goal: expected a cell X,Y"),
    ("reward-unknown", "demo --map empty-8-8 --reward foo", {}, "argument --reward: reward must be one of octile, paper, got 'foo'"),
    ("algo-unknown", "train --map empty-8-8 --algo nope --quiet", {}, "unknown algorithm 'nope'"),
    ("algos-empty", "reproduce --algos ,,", {}, "argument --algos: expected comma-separated names"),
    ("device-unknown", "train --map empty-8-8 --device tpu", {}, "argument --device: unknown device 'tpu'"),
    ("map-missing", "train --map {d}/none.map --quiet", {}, "is neither an existing file nor a shipped map"),
    ("map-folder", "train --map {d} --quiet", {}, "is neither an existing file nor a shipped map"),
    ("map-short-row", "train --map {d}/s.map --quiet", {"s.map": "type octile\nheight 2\nwidth 3\nmap\n...\n..\n"},
     "s.map:6: width 3 does not match row of length 2"),
    ("map-height-zero", "train --map {d}/z.map --quiet", {"z.map": "type octile\nheight 0\nwidth 3\nmap\n"},
     "z.map:2: height must be positive, got 0"),
    ("map-binary", "train --map {d}/b.map --quiet", {"b.map": b"\x00\x01\x02"}, "b.map:1: expected 'type octile'"),
    ("map-bad-char", "train --map {d}/a.txt --quiet", {"a.txt": "S.x\n..G\n"}, "a.txt:1: unknown character 'x'"),
    ("start-on-obstacle", "train --map {d}/a.txt --start 1,1 --goal 0,0 --quiet", {"a.txt": "...\n.#.\n"},
     "start (x, y) = (1, 1)"),
    ("goal-unreachable", "train --map {d}/a.txt --start 0,0 --goal 2,0 --quiet", {"a.txt": ".#.\n.#.\n"}, "unreachable"),
    ("only-start", "train --map empty-8-8 --start 0,0 --quiet", {}, "give both --start and --goal"),
    ("scen-missing", "bench-maps --scen {d}/none.scen", {}, "no scenario file"),
    ("scen-goal-off-map", BENCH, {"m.map": MAP5, "s.scen": scen((0, 0, 9, 9, 1))}, "s.scen:2: goal (9, 9) is outside"),
    ("scen-length-nan", BENCH, {"m.map": MAP5, "s.scen": scen((0, 0, 1, 1, "nan"))}, "must be finite and >= 0"),
    ("scen-fields", BENCH, {"m.map": MAP5, "s.scen": "version 1\n0\tm.map\t5\t5\t0\n"}, "expected 9 fields"),
    ("scen-size-mismatch", BENCH, {"m.map": MAP5, "s.scen": scen((0, 0, 1, 1, 1)).replace("\t5\t5\t", "\t6\t5\t")},
     "does not match map 'm'"),
    ("row-past-end", "train --map empty-8-8 --row 999 --quiet", {}, "--row 999 is past the end"),
    ("config-bad-toml", "train --config {d}/c.toml", {"c.toml": "seeds = = 3\n"}, "invalid TOML"),
    ("config-unknown-key", "train --config {d}/c.toml", {"c.toml": "[train]\nbogus = 1\n"}, "unknown option 'bogus'"),
    ("config-missing", "train --config {d}/none.toml", {}, "none.toml"),
    ("config-not-utf8", "train --config {d}/c.toml", {"c.toml": b"seeds = 3 # \xff\n"}, "not a UTF-8 text file"),
    ("resume-without-checkpoint", "train --map empty-8-8 --resume --quiet --out {d}/o", {},
     "checkpoint.pt to resume (--resume continues --checkpoint FILE, default OUT/checkpoint.pt)"),
    ("no-command-option", "train --bogus", {}, "unrecognized arguments: --bogus"),
    # 6. sizes and work estimated before anything is built, naming the option
    ("seeds-1e8", f"train {TINY} --seeds 100000000", {}, "--seeds: a batch of 100000000 envs"),
    ("seeds-1e12", f"train {TINY} --seeds 1000000000000", {}, "--seeds: a batch of 1000000000000 envs"),
    ("seeds-int64-max", f"train {TINY} --seeds {I64}", {}, f"--seeds: a batch of {I64} envs"),
    ("reproduce-seeds-ablations", f"reproduce {TINY} --seeds 10000000 --ablations", {}, "--seeds: a batch of 70000000 envs"),
    ("planning-1e6-torch", f"train {TINY} --episodes 3 --planning-steps 1000000", {},
     "--planning-steps: 1 envs x up to 768 env steps x 1000000 planning updates x 8 actions, on the torch loop"),
    ("planning-int64-max", f"train {TINY} --episodes 3 --planning-steps {I64}", {}, "--planning-steps: 1 envs x"),
    ("vin-k-int64-max", f"train-neural --pool random:8x8:0.1 --net vin --vin-k {I64} {NEURAL}", {}, "--vin-k: 64 frames x"),
    ("eval-max-steps-int64-max", f"train-neural --eval-max-steps {I64} {NEURAL}", {}, "--eval-max-steps: "),
    ("updates-per-batch-int64-max", f"train-neural --updates-per-batch {I64} {NEURAL}", {}, "--updates-per-batch: 2 batches x"),
    ("envs-1e9", f"train-neural {NEURAL} --envs 1000000000 --frames-per-batch 1000000000 --frames 1000000000", {},
     "--envs: 1000000000 envs of 512 bytes each needs about 512.00 GB"),
    ("evaluate-episodes-1e9", EV + " --pool random:8x8:0.1 --episodes 1000000000", {"p.pt": POLICY},
     "--episodes: 1000000000 envs on 8x8 maps"),
    ("evaluate-pool-4000", EV + " --pool random:4000x4000:0.2 --episodes 2", {"p.pt": POLICY},
     "--pool: 2 episodes x about 16000 steps on 4000x4000 maps"),
    ("evaluate-pool-dense", EV + " --pool random:8x8:0.99 --episodes 2", {"p.pt": POLICY},
     "argument --pool: pool spec 'random:8x8:0.99': at density 0.99 a 8x8 map has 0.011 pairs"),
    ("render-envs-400", "render --run {d} --out {d}/x.png --quiet --envs " + ",".join(["0"] * 400), {},
     "--envs: 400 envs, one panel each; a picture draws at most 64"),
    ("capacity-below-batch", f"train-neural {NEURAL} --capacity 1", {},
     "--capacity: a replay of 1 transitions never holds a batch of --batch-size 16"),
    ("sgd-diverges", f"train-neural {NEURAL} --frames 512 --optimizer sgd --lr 1e10", {},
     "(SGD, learning rate 1e+10): the training diverged; lower the learning rate (--lr)"),
    ("hidden-huge", f"train-neural {NEURAL} --hidden 1000000000", {},
     "--hidden: the nets' 13000000008 parameters (online, target, optimizer) needs about 208.00 GB"),
    ("hidden-int64-max", f"train-neural {NEURAL} --hidden {I64}", {}, "--hidden: the nets' "),
    ("capacity-int64-max", f"train-neural {NEURAL} --capacity {I64}", {},
     "the replay needs about 2361183241435 GB (capacity 9223372036854775807 transitions"),
    ("batch-size-huge", f"train-neural {NEURAL} --batch-size 1000000000", {},
     "--capacity: a replay of 100000 transitions never holds a batch of --batch-size 1000000000"),
    ("sweep-millions-of-shards", "sweep --config {d}/s.toml --ray none --out {d}/o --quiet",
     {"s.toml": 'maps = ["shipped:empty-8-8"]\nalgos = ["iql"]\nrows = 32\nrows_per_shard = 1\nseeds = 1048576\n'},
     "the grid has at least 1,048,576 shards and at least 1,048,576 runs (algos 1 x maps entries 1 x seeds 1048576"),
    ("neural-out-under-file", "train-neural --frames 64 --quiet --out {d}/f/o", {"f": "x"}, "/f is a file, not a folder"),
    # 7. values float32 cannot hold, non-ASCII digits, conflicting options, empty paths
    ("q-init-overflow", f"train {TINY} --q-init 1e39", {}, "argument --q-init: q_init = 1e+39 is beyond float32's range"),
    ("q-init-overflow-negative", f"train {TINY} --q-init -1e39", {}, "argument --q-init: q_init = -1e+39 is beyond float32's range"),
    ("q-init-1e308", f"train {TINY} --q-init 1e308", {}, "argument --q-init: q_init = 1e+308 is beyond float32's range"),
    ("alpha-underflow", f"train {TINY} --alpha 1e-46", {}, "argument --alpha: alpha = 1e-46 is too small for float32"),
    ("alpha-1e-300", f"train {TINY} --alpha 1e-300", {}, "argument --alpha: alpha = 1e-300 is too small for float32"),
    ("lr-1e308", f"train-neural {NEURAL} --lr 1e308", {}, "argument --lr: lr = 1e+308 is beyond float32's range"),
    ("start-fullwidth-digits", "train --map empty-8-8 --start \uff11,\uff10 --goal 3,2 --quiet", {},
     "argument --start: expected a cell X,Y in ASCII digits, got '\uff11,\uff10'"),
    ("seed-arabic-digit", f"train {TINY} --seed \u0663", {}, "argument --seed: expected an integer in ASCII digits"),
    ("map-height-arabic-digit", "train --map {d}/h.map --quiet", {"h.map": MAP5.replace("height 5", "height \u0665")},
     "h.map:2: height '\u0665' is not an integer (ASCII digits)"),
    ("row-with-start", "train --map empty-8-8 --row 5 --start 0,0 --goal 3,2 --quiet", {},
     "--row and --start cannot be given together"),
    ("scen-version-2", BENCH + " --rows 1", {"m.map": MAP5, "s.scen": scen((0, 0, 3, 3, 1)).replace("version 1", "version 2")},
     "s.scen:1: unknown scenario version '2' (known: 1, 1.0)"),
    ("scen-version-nan", BENCH + " --rows 1", {"m.map": MAP5, "s.scen": scen((0, 0, 3, 3, 1)).replace("1\n", "nan\n", 1)},
     "s.scen:1: unknown scenario version 'nan'"),
    ("scen-version-inf", BENCH + " --rows 1", {"m.map": MAP5, "s.scen": scen((0, 0, 3, 3, 1)).replace("1\n", "inf\n", 1)},
     "s.scen:1: unknown scenario version 'inf'"),
    ("json-empty", "bench-maps --map empty-8-8 --rows 1 --quiet --json=", {}, "argument --json: an empty path"),
    ("figures-empty", "bench-maps --map empty-8-8 --rows 1 --quiet --figures=", {}, "argument --figures: an empty path"),
    ("out-empty", "train --map empty-8-8 --episodes 3 --quiet --out=", {}, "argument --out: an empty path"),
    ("config-start-strings", "train --config {d}/c.toml", {"c.toml": 'start = ["0", "0"]\ngoal = [3, 2]\n'},
     "option start: expected a cell X,Y (two integers), got ['0', '0']"),
    ("config-deeply-nested", "train --config {d}/c.toml", {"c.toml": "a = " + "[" * 2000 + "]" * 2000 + "\n"},
     "invalid TOML: nested more than 16 levels deep"),
    ("sweep-q-init-overflow", "sweep --config {d}/s.toml --ray none --out {d}/o --quiet",
     {"s.toml": 'maps = ["shipped:empty-8-8"]\nq_init = 1e39\n' + SWEEP}, "key 'q_init': q_init = 1e+39 is beyond float32's range"),
    # 8. only regular files read: a FIFO or a device is one line, never a hang
    ("evaluate-checkpoint-fifo", EV + " --pool random:8x8:0.1 --episodes 2", {"p.pt": FIFO},
     "p.pt: a policy file must be a regular file, not a FIFO"),
    ("evaluate-checkpoint-dev-zero", "evaluate --checkpoint /dev/zero --pool random:8x8:0.1 --episodes 2 --quiet", {},
     "/dev/zero: a policy file must be a regular file, not a character device"),
    ("evaluate-checkpoint-dev-urandom", "evaluate --checkpoint /dev/urandom --pool random:8x8:0.1 --episodes 2 --quiet",
     {}, "/dev/urandom: a policy file must be a regular file, not a character device"),
    ("init-from-fifo", f"train-neural {NEURAL} --init-from {{d}}/p.pt", {"p.pt": FIFO},
     "p.pt: a checkpoint or policy file must be a regular file, not a FIFO"),
    ("neural-resume-fifo", f"train-neural {NEURAL} --resume", {"o/checkpoint.pt": FIFO},
     "o/checkpoint.pt: a train-neural checkpoint must be a regular file, not a FIFO"),
    ("train-resume-fifo", f"train {TINY} --resume --checkpoint {{d}}/ck.pt", {"ck.pt": FIFO},
     "ck.pt: a checkpoint must be a regular file, not a FIFO"),
    ("render-checkpoint-dev-zero", "render --checkpoint /dev/zero --out {d}/x.png --quiet", {},
     "/dev/zero: a checkpoint must be a regular file, not a character device"),
    ("sweep-glob-fifo", "sweep --config {d}/s.toml --ray none --out {d}/o --quiet",
     {"s.toml": 'maps = ["{d}/f*"]\n' + SWEEP, "f.map": FIFO}, "f.map: a map file must be a regular file, not a FIFO"),
    ("sweep-dev-urandom", "sweep --config {d}/s.toml --ray none --out {d}/o --quiet",
     {"s.toml": 'maps = ["/dev/urandom"]\n' + SWEEP}, "/dev/urandom: a map file must be a regular file, not a character"),
    ("sweep-dev-zero", "sweep --config {d}/s.toml --ray none --out {d}/o --quiet",
     {"s.toml": 'maps = ["/dev/zero"]\n' + SWEEP}, "/dev/zero: a map file must be a regular file, not a character"),
]

# (case id, argv, files, substring of stdout): inputs that must run, and run right
ACCEPTED = [
    ("seed-int64-max", f"train {TINY} --seed {I64}", {}, "1 seed in one batch"),
    ("config-alpha-int", f"train {TINY} --config {{d}}/c.toml", {"c.toml": "alpha = 1\nepisodes = 20\n"},
     "1 seed in one batch"),
    ("scen-length-warns", BENCH + " --rows 1", {"m.map": MAP5, "s.scen": scen((0, 0, 3, 3, 99))},
     "warning: {d}/s.scen row 0: optimal_length 99 differs from the map's shortest path 4.2426"),
    ("scen-trivial-rows", BENCH + " --rows 3", {"m.map": MAP5, "s.scen": scen((1, 1, 1, 1, 0), (0, 0, 1, 0, 1),
                                                                              (4, 4, 4, 4, 0))},
     "success 0/1 (0.0%), mean optimality gap"),
    ("scen-only-trivial", BENCH + " --rows 1", {"m.map": MAP5, "s.scen": scen((1, 1, 1, 1, 0))},
     "1 trivial row (start = goal, 0 moves, not trained)"),
    ("bom-map", f"train {TINY} --map {{d}}/b.map --goal 3,3", {"b.map": "\ufeff" + MAP5}, "b: iql, start (0, 0)"),
    ("bom-ascii", f"train {TINY} --map {{d}}/a.txt --goal 2,2", {"a.txt": "\ufeff...\n.#.\n...\n"}, "a: iql, start (0, 0)"),
    ("bom-scen", BENCH + " --rows 1", {"m.map": MAP5, "s.scen": "\ufeff" + scen((0, 0, 3, 3, 3 * SQ2))}, "success "),
    ("start-negative-glued", f"train {TINY} --start=0,0", {}, "start (0, 0), goal (3, 2)"),
    ("q-init-exponent", f"train {TINY} --q-init -1e1 --seed -3", {}, "1 seed in one batch"),
    ("seed-int64-min", f"train {TINY} --seed -{2**63} --seeds 2", {}, "2 seeds in one batch"),
]


def _files(d, files):
    for name, content in files.items():
        p = d / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, str):
            content = content.replace("{d}", str(d))
        if content is FIFO:
            os.mkfifo(p)
        elif isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content, encoding="utf-8")


def _run(capsys, tmp_path, argv, files):
    _files(tmp_path, files)
    rc = main(shlex.split(argv.format(d=tmp_path)))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("case,argv,files,expect", ERRORS, ids=[c[0] for c in ERRORS])
def test_hostile_input_gives_one_clear_line(capsys, tmp_path, case, argv, files, expect):
    rc, out, err = _run(capsys, tmp_path, argv, files)
    assert rc == 2, (case, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("iql-torch: error: "), err
    assert expect in lines[0], lines[0]
    assert "Traceback" not in err


@pytest.mark.parametrize("case,argv,files,expect", ACCEPTED, ids=[c[0] for c in ACCEPTED])
def test_edge_input_is_accepted(capsys, tmp_path, case, argv, files, expect):
    rc, out, err = _run(capsys, tmp_path, argv, files)
    assert rc == 0, (case, err)
    assert expect.format(d=tmp_path) in out, out


def test_api_constructors_name_an_integer_beyond_int64():
    from iql_torch.experiments import ReproduceSettings, run_bench
    from iql_torch.world import GridProblem

    for name in ("seeds", "seed", "chunks"):
        with pytest.raises(ValueError, match=f"^{name} must be an integer in the int64 range"):
            ReproduceSettings(**{name: 2**64})
    for name in ("episodes", "repeat"):  # checked as TrainSettings declares them
        with pytest.raises(ValueError, match=f"^{name} must be an integer >= 1 in the int64 range, got {2**64}$"):
            ReproduceSettings(**{name: 2**64})
    with pytest.raises(ValueError, match=r"^max_steps must be None or an integer >= 1 in the int64 range"):
        ReproduceSettings(max_steps=2**64)
    with pytest.raises(ValueError, match="past the int64 range"):
        ReproduceSettings(seed=2**63 - 1, seeds=2)
    ReproduceSettings(seed=2**63 - 1, seeds=1)  # the last seed that fits
    free = torch.zeros(2, 3, dtype=torch.bool)
    with pytest.raises(ValueError, match="max_steps must fit in int64"):
        GridProblem.build(free, starts=(0, 0), goals=(2, 1), max_steps=2**63)
    with pytest.raises(ValueError, match=r"starts\[0\]: coordinates must fit in int64"):
        GridProblem.build(free, starts=(2**64, 0), goals=(2, 1))
    with pytest.raises(ValueError, match="^seed must be an integer in the int64 range"):
        run_bench(map_spec="empty-8-8", rows=1, seed=2**64)

    for name in ("max_episodes", "repeat"):
        with pytest.raises(ValueError, match=f"^{name} must be an integer >= 1 in the int64 range, got {2**63}$"):
            TrainSettings(**{name: 2**63})
    assert TrainSettings(max_episodes=2**63 - 1).max_episodes == 2**63 - 1


def test_output_targets_are_checked_before_training(capsys, tmp_path, monkeypatch):
    def no_training(*a, **k):
        raise AssertionError("trained before checking the output target")

    monkeypatch.setattr(experiments, "run_reproduction", no_training)
    monkeypatch.setattr(experiments, "run_bench", no_training)
    (tmp_path / "f").write_text("x")
    for argv in (f"reproduce {TINY} --out {{d}}/f/o", "bench-maps --map empty-8-8 --json {d} --quiet"):
        rc, _, err = _run(capsys, tmp_path, argv, {})
        assert rc == 2 and "not a" in err, err


def _leftovers(d):
    return sorted(p.name for p in Path(d).rglob("*") if p.name.endswith(".tmp") or p.name.startswith("."))


def test_a_failed_write_names_the_file_and_leaves_no_temporary(capsys, tmp_path, monkeypatch):
    from iql_torch.core import files

    real = files._write_all
    failed = []

    def full_disk(fd, data):
        name = os.readlink(f"/proc/self/fd/{fd}")
        if ".table1.md." in name or ".r.json." in name:
            failed.append(name)
            raise OSError(errno.EFBIG, "File too large")
        real(fd, data)

    monkeypatch.setattr(files, "_write_all", full_disk)
    out = tmp_path / "o"
    (tmp_path / "o").mkdir()
    (out / "table1.md").write_text("old\n")
    rc, _, err = _run(capsys, tmp_path, f"reproduce {TINY} --no-figures", {})
    assert rc == 2 and failed
    assert err == f"iql-torch: error: cannot write {out}/table1.md: File too large\n"
    assert (out / "table1.md").read_text() == "old\n"  # the old file is kept
    assert _leftovers(tmp_path) == []
    rc, _, err = _run(capsys, tmp_path, "bench-maps --map empty-8-8 --rows 1 --episodes 20 --quiet --json {d}/r.json", {})
    assert rc == 2 and err == f"iql-torch: error: cannot write {tmp_path}/r.json: File too large\n"
    assert _leftovers(tmp_path) == [] and not (tmp_path / "r.json").exists()


@pytest.mark.slow
def test_a_file_size_limit_gives_one_line_and_no_temporary(tmp_path):
    """A real failing write: ``ulimit -f`` (RLIMIT_FSIZE) of 2 KiB, so results.json cannot be written."""
    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (2048, 2048))

    out = tmp_path / "o"
    argv = [sys.executable, "-m", "iql_torch.cli", "reproduce", *shlex.split(TINY.format(d=tmp_path)), "--no-figures"]
    r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, preexec_fn=limit, timeout=300,
                       env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode == 2, r.stderr
    assert r.stderr == f"iql-torch: error: cannot write {out}/results.json: File too large\n"
    assert sorted(p.name for p in out.iterdir()) == ["table1.csv", "table1.md"]  # written before it; no .tmp


def test_scenario_warnings_show_on_stderr_in_the_table_and_in_the_json(capsys, tmp_path):
    files = {"m.map": MAP5, "s.scen": scen((0, 0, 3, 3, 99), (0, 0, 1, 0, 1), name="o.map")}
    rc, out, err = _run(capsys, tmp_path, TABLE + " --rows 2 --json {d}/r.json", files)
    assert rc == 0, err
    want = [f"{tmp_path}/s.scen: its rows name map 'o', not the map used, 'm'",
            f"{tmp_path}/s.scen row 0: optimal_length 99 differs from the map's shortest path 4.2426"]
    assert _not_progress(err) == [f"iql-torch: warning: {w}" for w in want]
    assert [ln for ln in out.splitlines() if ln.startswith("warning: ")] == [f"warning: {w}" for w in want]
    table = out.splitlines()[3:5]
    assert table[0].split()[6:8] == ["99.000", "!"] and table[1].split()[6] == "1.000" and "!" not in table[1]
    res = json.loads((tmp_path / "r.json").read_text())
    assert res["warnings"] == want and res["overall"]["warnings"] == 2
    assert [r["warning"] for r in res["rows"]] == [want[1].split(": ", 1)[1], None]
    assert [r["optimum_matches_scen"] for r in res["rows"]] == [False, True]


@pytest.mark.slow
def test_rows_whose_start_is_the_goal_are_trivially_solved_and_not_trained(capsys, tmp_path):
    files = {"m.map": MAP5, "s.scen": scen((1, 1, 1, 1, 0), (0, 0, 1, 0, 1), (4, 4, 4, 4, 0), (0, 0, 3, 3, 3 * SQ2))}
    rc, out, err = _run(capsys, tmp_path, TABLE + " --rows 4 --seed 5 --json {d}/r.json", files)
    assert rc == 0 and _not_progress(err) == [], err
    res = json.loads((tmp_path / "r.json").read_text())
    rows = res["rows"]
    assert [r["trained"] for r in rows] == [False, True, False, True]
    assert [r["seed"] for r in rows] == [5, 6, 7, 8]  # row i keeps seed SEED + i
    for r in (rows[0], rows[2]):
        assert (r["reached"], r["moves"], r["octile"], r["gap"], r["episodes"], r["env_steps"]) == (True, 0, 0.0, 0.0, 0, 0)
        assert r["optimum"] == 0.0 and r["optimum_matches_scen"] and r["converged_episode"] is None
    assert rows[1]["env_steps"] > 0 and rows[3]["optimum"] == pytest.approx(3 * SQ2) and rows[3]["env_steps"] > 0
    o = res["overall"]
    assert (o["rows"], o["trained_rows"], o["trivial_rows"], o["warnings"]) == (4, 2, 2, 0)
    assert o["success_rate"] == o["successes"] / 2
    lines = out.splitlines()
    assert lines[3].split()[-1] == "trivial" and lines[5].split()[-1] == "trivial"
    assert "; 2 trivial rows (start = goal, 0 moves, not trained)" in lines[-2]
    # each trained row is trained exactly as a file of that row alone, with the same seed, trains it
    from iql_torch.experiments import run_bench

    for i in (1, 3):
        (tmp_path / "t.scen").write_text(scen(files["s.scen"].splitlines()[i + 1].split("\t")[4:8] + [rows[i]["scen_optimal"]]))
        ref = run_bench(map_spec=str(tmp_path / "m.map"), scen=str(tmp_path / "t.scen"), rows=1,
                        train=TrainSettings(max_episodes=60), seed=5 + i, backend="torch")["rows"][0]
        keys = ("env_steps", "episodes", "converged_episode", "reached", "moves", "octile")
        assert [ref[k] for k in keys] == [rows[i][k] for k in keys]


def test_the_native_build_folder_is_keyed_by_source_and_layout_hash_and_torch_version(tmp_path, monkeypatch):
    import hashlib

    monkeypatch.setenv("IQL_TORCH_NATIVE_DIR", str(tmp_path))
    src = tmp_path / "fused.cpp"
    src.write_bytes(b"int a;")
    monkeypatch.setattr(native, "_SOURCE", src)
    a = native.build_dir()
    assert a.parent == tmp_path
    key = b"int a;\0" + native.header_hash().encode() + b"\0" + "\0".join(native._FLAGS).encode()
    assert a.name.startswith(hashlib.sha256(key).hexdigest()[:16] + "-torch")
    assert native.build_dir() == a  # stable
    src.write_bytes(b"int b;")
    b = native.build_dir()
    monkeypatch.setattr(native.torch, "__version__", "9.9.9+cu999")
    c = native.build_dir()
    assert len({a, b, c}) == 3 and a.name[16:] == b.name[16:] and b.name[:16] == c.name[:16]
    assert "-torch9.9.9_cu999-" in c.name


def test_the_native_build_goes_to_a_temporary_folder_then_is_renamed(tmp_path, monkeypatch):
    from torch.utils import cpp_extension

    d = tmp_path / "key"
    used = []

    def fake_load(name, sources, build_directory, **kw):
        bd = Path(build_directory)
        used.append(bd)
        want = ".key.build-" if len(used) < 3 else ".other.build-"
        assert bd.parent == tmp_path and bd.name.startswith(want) and (len(used) > 1 or not d.exists())
        (bd / native._LIB).write_bytes(f"build {len(used)}".encode())
        if len(used) == 3:
            raise RuntimeError("compiler failed")

    monkeypatch.setattr(cpp_extension, "load", fake_load)
    native._build(d)
    assert (d / native._LIB).read_bytes() == b"build 1" and [p.name for p in tmp_path.iterdir()] == ["key"]
    # a process that finishes second loses the rename: the first build stays, its folder goes
    monkeypatch.setattr(native.os, "rename", lambda a, b: (_ for _ in ()).throw(OSError(39, "Directory not empty")))
    native._build(d)
    assert (d / native._LIB).read_bytes() == b"build 1" and [p.name for p in tmp_path.iterdir()] == ["key"]
    monkeypatch.undo()
    monkeypatch.setattr(cpp_extension, "load", fake_load)
    with pytest.raises(RuntimeError, match="compiler failed"):  # a failed build leaves nothing behind
        native._build(tmp_path / "other")
    assert [p.name for p in tmp_path.iterdir()] == ["key"] and len(used) == 3


def _old_greedy(q, problem):
    """The rollout as it was: one step per iteration up to S steps, whatever the envs do."""
    from iql_torch.core.explore import masked_argmax
    from iql_torch.core.grid import step_cells

    t = problem.tables
    cell = problem.start_cell.clone()
    rows = torch.arange(q.shape[0])
    reached = cell == problem.goal_cell
    moves = torch.zeros_like(cell)
    octile = torch.zeros(cell.shape, dtype=torch.float64)
    cols = [cell]
    for _ in range(t.n_cells):
        if bool(reached.all()):
            break
        a = masked_argmax(q[rows, cell], t.legal[problem.map_index, cell])
        nxt, _, moved = step_cells(t, problem.map_index, cell, a)
        go = ~reached
        cell = torch.where(go, nxt, cell)
        moves += go.to(moves.dtype)
        octile += torch.where(go, moved.to(torch.float64), 0.0)
        reached |= cell == problem.goal_cell
        cols.append(cell)
    return torch.stack(cols, 1), reached, moves, octile


def test_greedy_rollout_stops_at_a_loop_and_matches_the_full_rollout_where_it_reaches():
    from iql_torch.learn import greedy_paths
    from iql_torch.world import GridMap, GridProblem

    m = GridMap.random(12, 9, 0.2, seed=3)
    free = [(x, y) for y in range(9) for x in range(12) if m.is_free(x, y)]
    g = torch.Generator().manual_seed(0)
    pick = lambda: free[int(torch.randint(len(free), (1,), generator=g))]  # noqa: E731
    pairs = [(pick(), pick()) for _ in range(64)]
    pairs = [(s, t) for s, t in pairs if s != t]
    from iql_torch.world import shortest_path_lengths

    ok = torch.isfinite(shortest_path_lengths(m, [s for s, _ in pairs], [t for _, t in pairs]))
    pairs = [p for p, k in zip(pairs, ok.tolist()) if k]
    p = GridProblem.build(m, starts=[s for s, _ in pairs], goals=[t for _, t in pairs])
    # Q: a noisy "toward the goal" table, so some rollouts reach and some loop
    dist = torch.stack([torch.tensor([abs(x - t[0]) + abs(y - t[1]) for y in range(9) for x in range(12)])
                        for _, t in pairs]).float()
    nxt = p.tables.next_cell[0]  # [S, A]
    q = -dist[:, nxt] + 1.5 * torch.rand(len(pairs), *nxt.shape, generator=g)
    new = greedy_paths(q, p)
    cells, reached, moves, octile = _old_greedy(q, p)
    assert 0 < int(reached.sum()) < len(pairs)  # both kinds are exercised
    assert torch.equal(new.reached, reached)
    r = reached
    assert torch.equal(new.moves[r], moves[r]) and torch.equal(new.octile[r], octile[r])  # bit for bit
    for b in r.nonzero().flatten().tolist():
        assert new.path(b, 12) == [(int(c) % 12, int(c) // 12) for c in cells[b, : int(moves[b]) + 1]]
    # each looping rollout stops at its first revisit: its path has exactly one repeated cell, the last
    for b in (~r).nonzero().flatten().tolist():
        path = new.path(b, 12)
        assert len(set(path)) == len(path) - 1 and path[-1] in path[:-1]
    assert new.cells.shape[1] == int(new.moves.max()) + 1 < cells.shape[1]
    # the env's step cap bounds the rollout
    capped = GridProblem.build(m, starts=[s for s, _ in pairs], goals=[t for _, t in pairs], max_steps=2)
    c = greedy_paths(q, capped)
    assert int(c.moves.max()) <= 2 and torch.equal(c.reached, reached & (moves <= 2))


def test_a_wide_map_is_printed_only_on_request(capsys, tmp_path):
    files = {"w.txt": "SG" + "." * 98 + "\n" + "." * 100 + "\n"}
    argv = "demo --map {d}/w.txt --episodes 20 --max-steps 50 --backend torch"
    rc, out, err = _run(capsys, tmp_path, argv, files)
    assert rc == 0, err
    assert out.splitlines()[1:] == ["(the 100x2 map is wider than 80 columns: not printed; --print-map prints it)"]
    rc, out, err = _run(capsys, tmp_path, argv + " --print-map", {})
    assert rc == 0 and len(out.splitlines()) > 2 and max(len(ln) for ln in out.splitlines()[1:]) >= 100


def test_atomic_writes_keep_links_and_never_replace_a_device(tmp_path):
    real = tmp_path / "real.json"
    real.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    write_atomic(link, "new")
    assert link.is_symlink() and real.read_text() == "new"
    write_atomic("/dev/null", "x")  # written in place: /dev/null stays a device
    assert Path("/dev/null").is_char_device()
    with pytest.raises(IsADirectoryError, match="cannot write .*: is a folder"):
        write_atomic(tmp_path, "x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.json", "real.json"]


def test_json_to_dev_stdout_is_written_in_place(capfd, tmp_path):
    rc = main(["bench-maps", "--map", "empty-8-8", "--rows", "1", "--episodes", "20", "--quiet", "--json", "/dev/stdout"])
    out, err = capfd.readouterr()
    assert rc == 0, err
    assert out.startswith("iql on empty-8-8") and '"format": "iql_torch.bench-maps/1"' in out  # table, then JSON
    assert out.rstrip().endswith("wrote /dev/stdout")
