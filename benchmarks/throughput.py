"""Env-steps per second of every driver and algorithm, against a plain sequential Python loop.

Usage::

    .venv/bin/python benchmarks/throughput.py [--quick] [--json [FILE]] [--device cpu|cuda] [--batches 1,32,...]
                                              [--algos cql,sarsa,iql] [--sections plain,torch,native,torchrl,reproduce,env]

Prints a table and (``--json FILE``; ``--json`` alone: a new, time-stamped file under the
ignored ``results/``; an existing file there, or any file git tracks, is never
overwritten) writes ``{"machine": {...}, "records": [...]}`` with one record
per measurement: ``section, algo, driver, batch, device, env_steps_per_s`` (median over
repeats), ``rates`` (every repeat), ``repeats, threads, seconds`` (median wall time of the
timed part), ``env_steps``, ``peak_mem_mb``, ``state_mb``, ``ratio_vs_baseline`` (against
the plain loop of the same algorithm, measured in the same run) and a ``note``.

Workload: the shipped ``paper-25-25`` map and its scenario row (the paper's reproduction
problem; step cap 4 * H * W = 2500), octile rewards, seed 0, every env the same problem.

* ``plain``: ``iql_torch/experiments/plain_loop.py``, one env at a time in plain Python (floats,
  lists, ``random``), run to the stop rule or 3000 episodes: the baseline.
* ``torch``: ``TorchLoop`` in each ``--torch-modes`` mode (``host``:
  ``sync_every=0``; ``sync8``: sync-free blocks of 8 steps with in-lockstep sweeps;
  ``cuda-graph`` / ``compile``: those blocks captured, see ``TorchLoop(capture=...)``);
  after ``WARM`` (at least 4 blocks, which include the capture; its time is the record's
  ``warmup_s``) and 4 more blocks, a timed :meth:`~iql_torch.train.TorchLoop.run_steps`
  of N steps (N sized to ~``--target`` s), counting the env-steps actually taken (live,
  non-waiting envs; reverse sweeps included for IQL). Training from scratch, so this is
  the early, long-episode phase.
* ``native``: ``train_tabular(backend="native")`` trains to completion with an episode
  budget per batch size (``NATIVE_EPISODES``); env-steps from ``metrics["total_steps"]``,
  time = the native call.
* ``torchrl``: ``GridWorldEnv.step`` and ``step_and_maybe_reset`` with random actions, a
  ``Collector`` with a random policy, and the TorchRL training pipeline
  (``make_pipeline`` + ``Collector`` + ``TabularLearner.update``, i.e. ``train_torchrl``'s
  loop), one env step per batch.
* ``reproduce``: wall time of ``iql-torch reproduce --quiet --no-figures`` (90 runs) as a
  subprocess, and of ``--backend torch`` at a reduced episode budget.
* ``env``: the torch loop (CQL, IQL) at B >= 16384 in fresh processes with allocator
  settings: ``THP_MEM_ALLOC_ENABLE=1`` (transparent huge pages for torch's CPU
  allocations), glibc ``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_`` (keep freed
  memory, so the step's temporaries do not page-fault).

Memory: on CUDA, ``torch.cuda.max_memory_allocated`` over the measurement minus what was
allocated before; on the CPU, the peak of the process's resident set (sampled every 2 ms
from ``/proc/self/statm`` in a thread) minus its size before the trainer was built.
``state_mb`` adds up the bytes of the trainer's tensors (Q-table, memory, tracker).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
RESULTS = HERE.parent / "results"  # ignored by git: new records land there
sys.path.insert(0, str(HERE))

from iql_torch.experiments.targets import record_target  # noqa: E402
from iql_torch.experiments.plain_loop import run_plain  # noqa: E402
from iql_torch.world import load_shipped  # noqa: E402
from iql_torch.world import GridProblem  # noqa: E402
from iql_torch.train import TorchLoop, TrainSettings, train_tabular  # noqa: E402

MAP = "paper-25-25"
BATCHES = (1, 32, 1024, 16384, 65536)
EXTRA_TORCH_BATCHES = (4096,)  # for the "EnvBase.step within 2x of the fused step" comparison
ALGOS = ("cql", "sarsa", "iql")
WARM = 10
#: native: episode budget per batch size (training from scratch to that budget or the stop rule), sized
#: for 0.5-4 s per run; IQL's first episode is short (the heuristic walks to the goal), so it gets more
NATIVE_EPISODES = {1: 3000, 32: 3000, 1024: 100, 4096: 20, 16384: 4, 65536: 1}
NATIVE_EPISODES_IQL = {16384: 8, 65536: 3}


def native_episodes(algo: str, batch: int) -> int:
    if algo == "iql" and batch in NATIVE_EPISODES_IQL:
        return NATIVE_EPISODES_IQL[batch]
    return NATIVE_EPISODES.get(batch, 1)
#: torch loop: the episode budget only sizes the history buffers (the measurement is a fixed step count)
TORCH_EPISODES = 50


# ----------------------------------------------------------------------------- helpers
def sync(device) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class PeakMem:
    """Peak memory of a block: CUDA allocator peak, or sampled RSS on the CPU (MB over the start)."""

    def __init__(self, device):
        self.cuda = torch.device(device).type == "cuda"
        self.peak_mb = float("nan")

    def __enter__(self):
        if self.cuda:
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
            self.base = torch.cuda.memory_allocated()
        else:
            self.base = _rss_mb()
            self.top = self.base
            self.stop = threading.Event()
            self.thread = threading.Thread(target=self._sample, daemon=True)
            self.thread.start()
        return self

    def _sample(self):
        while not self.stop.wait(0.002):
            self.top = max(self.top, _rss_mb())

    def __exit__(self, *exc):
        if self.cuda:
            torch.cuda.synchronize()
            self.peak_mb = (torch.cuda.max_memory_allocated() - self.base) / 2**20
        else:
            self.stop.set()
            self.thread.join()
            self.top = max(self.top, _rss_mb())
            self.peak_mb = self.top - self.base
        return False


def state_mb(trainer: TorchLoop) -> float:
    """Bytes of the trainer's state tensors (Q, episode state, chains, history), in MB."""
    seen, total = set(), 0
    for _, _, _, v in trainer.start().tensors():
        if v.data_ptr() not in seen:
            seen.add(v.data_ptr())
            total += v.numel() * v.element_size()
    return total / 2**20


def problem(batch: int, device="cpu") -> GridProblem:
    grid, scen = load_shipped(MAP)
    return GridProblem.build(grid, starts=scen[0].start, goals=scen[0].goal, batch_size=batch, device=device)


def record(section, algo, driver, batch, device, rates, seconds, env_steps, *, mem=float("nan"), state=float("nan"),
           note="", **extra) -> dict:
    return {
        "section": section, "algo": algo, "driver": driver, "batch": batch, "device": str(device),
        "env_steps_per_s": statistics.median(rates), "rates": rates, "repeats": len(rates),
        "threads": torch.get_num_threads(), "seconds": statistics.median(seconds), "env_steps": env_steps,
        "peak_mem_mb": mem, "state_mb": state, "note": note, **extra,
    }


# ----------------------------------------------------------------------------- sections
def bench_plain(algos, repeats):
    grid, scen = load_shipped(MAP)
    blocked = grid.obstacles.tolist()
    out = []
    for algo in algos:
        rates, secs, steps = [], [], 0
        for _ in range(repeats):
            t0 = time.perf_counter()
            r = run_plain(blocked, scen[0].start, scen[0].goal, algo, seed=0, max_episodes=3000)
            dt = time.perf_counter() - t0
            rates.append(r["total_steps"] / dt)
            secs.append(dt)
            steps = r["total_steps"]
        out.append(record("plain", algo, "plain-python", 1, "cpu", rates, secs, steps,
                          note=f"one env, to the stop rule or 3000 episodes ({r['episodes']} run)"))
    return out


def advance(tr: TorchLoop, n: int) -> None:
    """``tr.run_steps(n)``; for trainers older than ``run_steps`` (before/after comparisons with
    ``PYTHONPATH=<old checkout>``), the same loop: ``run()``'s without the final result."""
    if hasattr(tr, "run_steps"):
        tr.run_steps(n)
        return
    frac, any_bt = tr.settings.sweep_fraction, tr.learner.any_backtrack
    live = int((~tr.tracker.finished).sum())
    for i in range(n):
        if live == 0:
            break
        tr.step()
        if any_bt:
            n_wait = int(tr.waiting.sum())
            if n_wait and (n_wait >= max(1.0, frac * live) or n_wait == live):
                tr._sweep()
        if (i + 1) % 32 == 0:
            live = int((~tr.tracker.finished).sum())
    if any_bt and bool(tr.waiting.any()):
        tr._sweep()


# the torch loop's modes: TorchLoop keyword arguments and the driver name of the records
TORCH_MODES = {
    "host": ({"sync_every": 0}, "fused-torch"),  # the CPU default: a host check after every step
    "sync8": ({"sync_every": 8}, "fused-torch/sync8"),  # the default off the CPU: sync-free blocks of 8
    "cuda-graph": ({"sync_every": 8, "capture": "cuda-graph"}, "fused-torch/cuda-graph"),
    "compile": ({"sync_every": 8, "capture": "compile"}, "fused-torch/compile"),
}


def bench_torch(algos, batches, device, repeats, target, mode="host"):
    out = []
    kwargs, driver = TORCH_MODES[mode]
    k = max(1, kwargs["sync_every"])
    warm = -(-max(WARM, 4 * k) // k) * k  # whole blocks: warm-up blocks, the capture / compile
    for algo in algos:
        for b in batches:
            rates, secs, mems = [], [], []
            n = None
            setup = []
            for _ in range(repeats):
                with PeakMem(device) as pm:
                    p = problem(b, device)
                    tr = TorchLoop(p, algo, TrainSettings(max_episodes=TORCH_EPISODES), seed=0,
                                      **kwargs)
                    t_setup = time.perf_counter()
                    advance(tr, warm)  # first calls: table set-up, first touch of the Q-table, capture
                    sync(device)
                    setup.append(time.perf_counter() - t_setup)
                    if n is None:  # size the timed window from a few more blocks
                        t0 = time.perf_counter()
                        advance(tr, 4 * k)
                        sync(device)
                        per_step = max((time.perf_counter() - t0) / (4 * k), 1e-6)
                        n = int(min(20000, max(5, target / per_step)))
                        n = -(-n // k) * k
                    s0 = int(tr.tracker.total_steps.sum())
                    t0 = time.perf_counter()
                    advance(tr, n)
                    sync(device)
                    dt = time.perf_counter() - t0
                    steps = int(tr.tracker.total_steps.sum()) - s0
                rates.append(steps / dt)
                secs.append(dt)
                mems.append(pm.peak_mb)
                st = state_mb(tr)
                del tr, p
            out.append(record("torch", algo, driver, b, device, rates, secs, steps, mem=max(mems), state=st,
                              lockstep_steps=n, mode=mode, warmup_s=statistics.median(setup),
                              note=f"{n} lockstep steps after {warm} warm-up steps, from scratch"))
            print_row(out[-1])
    return out


def bench_native(algos, batches, repeats):
    from iql_torch.train import native

    if not native.available():
        print(f"native trainer unavailable: {native.load_error()!r}")
        return []
    out = []
    for algo in algos:
        for b in batches:
            e = native_episodes(algo, b)
            rates, secs, mems = [], [], []
            reps = repeats if b < 16384 else max(1, repeats - 1)
            for _ in range(reps):
                with PeakMem("cpu") as pm:
                    p = problem(b)
                    res = train_tabular(p, algo, TrainSettings(max_episodes=e), seed=0, backend="native")
                steps = int(res.metrics["total_steps"].sum())
                rates.append(steps / res.wall_time)
                secs.append(res.wall_time)
                mems.append(pm.peak_mb)
                del res, p
            out.append(record("native", algo, "fused-native", b, "cpu", rates, secs, steps, mem=max(mems),
                              episodes=e, note=f"to completion, max_episodes={e}"))
            print_row(out[-1])
    return out


def bench_torchrl(batches, device, repeats, target):
    from tensordict import TensorDict  # noqa: F401
    from torchrl.collectors import Collector

    from iql_torch.rl import GridWorldEnv
    from iql_torch.rl import make_pipeline

    grid, scen = load_shipped(MAP)
    out = []

    def timed(fn, per_call):
        fn()  # warm-up / size the loop
        sync(device)
        t0 = time.perf_counter()
        fn()
        sync(device)
        est = time.perf_counter() - t0
        n = int(min(5000, max(3, target / max(est, 1e-6))))
        rates, secs = [], []
        for _ in range(repeats):
            sync(device)
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            sync(device)
            dt = time.perf_counter() - t0
            rates.append(n * per_call / dt)
            secs.append(dt)
        return rates, secs, n

    for b in batches:
        env = GridWorldEnv(grid, starts=scen[0].start, goals=scen[0].goal, batch_size=b, device=device)
        actions = torch.randint(0, 8, (64, b), device=device)
        state = {"td": env.reset(), "k": 0}

        def step():
            td = state["td"]
            td["action"] = actions[state["k"] % 64]
            state["k"] += 1
            env.step(td)

        with PeakMem(device) as pm:
            rates, secs, n = timed(step, b)
        out.append(record("torchrl", "random", "GridWorldEnv.step", b, device, rates, secs, n * b, mem=pm.peak_mb,
                          note="env.step(td) with random actions, no resets"))
        print_row(out[-1])

        state["td"] = env.reset()

        def step_reset():
            td = state["td"]
            td["action"] = actions[state["k"] % 64]
            state["k"] += 1
            _, state["td"] = env.step_and_maybe_reset(td)

        with PeakMem(device) as pm:
            rates, secs, n = timed(step_reset, b)
        out.append(record("torchrl", "random", "step_and_maybe_reset", b, device, rates, secs, n * b, mem=pm.peak_mb,
                          note="random actions, partial resets"))
        print_row(out[-1])

        with PeakMem(device) as pm:
            coll = Collector(env, None, frames_per_batch=b, total_frames=-1)
            it = iter(coll)
            rates, secs, n = timed(lambda: next(it), b)
            coll.shutdown()
        out.append(record("torchrl", "random", "Collector(random)", b, device, rates, secs, n * b, mem=pm.peak_mb,
                          note="RandomPolicy, frames_per_batch = B (one step per batch)"))
        print_row(out[-1])

        env2 = GridWorldEnv(grid, starts=scen[0].start, goals=scen[0].goal, batch_size=b, device=device)
        pipe = make_pipeline(env2, "cql", TrainSettings(max_episodes=TORCH_EPISODES))
        coll = Collector(pipe.env, pipe.policy, frames_per_batch=b, total_frames=-1)
        it = iter(coll)

        def learn():
            pipe.learner.update(next(it))

        with PeakMem(device) as pm:
            rates, secs, n = timed(learn, b)
        coll.shutdown()
        out.append(record("torchrl", "cql", "TorchRL pipeline", b, device, rates, secs, n * b, mem=pm.peak_mb,
                          note="make_pipeline + Collector + TabularLearner.update (train_torchrl's loop), CQL"))
        print_row(out[-1])
        del env, env2, pipe, coll
    return out


def bench_reproduce(repeats, quick):
    exe = Path(sys.executable).with_name("iql-torch")
    cmd0 = [str(exe)] if exe.exists() else [sys.executable, "-m", "iql_torch.cli"]
    runs = [("native (auto)", [], 3000)]
    if not quick:
        runs += [("native (auto)", ["--episodes", "10"], 10),
                 ("torch", ["--backend", "torch", "--threads", "1", "--episodes", "10"], 10)]
    out = []
    for name, extra, episodes in runs:
        walls, train, totals = [], [], []
        for _ in range(repeats if episodes == 3000 else 1):
            with tempfile.TemporaryDirectory() as d:
                cmd = cmd0 + ["reproduce", "--quiet", "--no-figures", "--out", d, *extra]
                t0 = time.perf_counter()
                subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
                walls.append(time.perf_counter() - t0)
                timing = json.loads((Path(d) / "results.json").read_text()).get("timing", {})
                train.append(timing.get("batch_wall_s", float("nan")))
                totals.append(timing.get("total_s", float("nan")))
        rec = record("reproduce", "cql+sarsa+iql", f"iql-torch reproduce, {name}", 90, "cpu", [90 / w for w in walls],
                     walls, None, note=f"90 runs, max_episodes={episodes}; env_steps_per_s is runs/s here",
                     wall_s=statistics.median(walls), walls=walls, train_s=statistics.median(train),
                     total_s=statistics.median(totals), episodes=episodes,
                     command=" ".join(["iql-torch reproduce --quiet --no-figures", *extra]))
        out.append(rec)
        print(f"  reproduce {name:14} episodes={episodes:5d}: wall {rec['wall_s']:.2f} s "
              f"(training {rec['train_s']:.2f} s, in-process total {rec['total_s']:.2f} s)")
    return out


#: allocator settings measured by the ``env`` section (each in a fresh process: they act at start-up)
ENV_VARIANTS = {
    "THP": {"THP_MEM_ALLOC_ENABLE": "1"},
    "malloc": {"MALLOC_MMAP_THRESHOLD_": str(2**30), "MALLOC_TRIM_THRESHOLD_": str(2**34)},
}


def bench_env(batches, repeats, target):
    """The torch loop at large B under allocator settings (environment variables read at start-up).

    THP_MEM_ALLOC_ENABLE=1: torch backs large CPU allocations with transparent huge pages
    (fewer TLB misses on the random Q-table and chain accesses). MALLOC_*: glibc keeps
    freed memory instead of returning it to the OS, so the step's temporaries stop
    page-faulting on every allocation.
    """
    out = []
    for name, env_vars in ENV_VARIANTS.items():
        with tempfile.TemporaryDirectory() as d:
            f = Path(d) / "env.json"
            cmd = [sys.executable, __file__, "--sections", "torch", "--algos", "cql,iql", "--batches",
                   ",".join(map(str, batches)), "--repeats", str(repeats), "--target", str(target), "--json", str(f),
                   "--no-table-header", "--torch-threads", str(torch.get_num_threads())]
            subprocess.run(cmd, check=True, env=dict(os.environ, **env_vars), stdout=subprocess.DEVNULL)
            for r in json.loads(f.read_text())["records"]:
                r["section"], r["driver"] = "env", f"fused-torch+{name}"
                r["note"] += "; " + " ".join(f"{k}={v}" for k, v in env_vars.items())
                out.append(r)
                print_row(r)
    return out


# ----------------------------------------------------------------------------- output
def print_row(r: dict, header: bool = False) -> None:
    if header:
        print(f"{'section':9} {'algo':6} {'driver':24} {'B':>8} {'device':6} {'env-steps/s':>12} "
              f"{'x plain':>8} {'peak MB':>8} {'seconds':>8}")
        return
    ratio = r.get("ratio_vs_baseline")
    ratio = f"{ratio:8.1f}" if isinstance(ratio, (int, float)) else f"{'':8}"
    rate = r["env_steps_per_s"]
    rate_s = f"{rate / 1e6:9.3f} M" if rate >= 1e4 else f"{rate:11.1f}"
    print(f"{r['section']:9} {r['algo'][:6]:6} {r['driver'][:24]:24} {r['batch']:8d} {r['device'][:6]:6} {rate_s:>12} "
          f"{ratio} {r['peak_mem_mb']:8.0f} {r['seconds']:8.2f}", flush=True)


def machine() -> dict:
    cpu = platform.processor()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {
        "cpu": cpu, "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
        "python": platform.python_version(), "platform": platform.platform(),
        "load_average": os.getloadavg(), "THP_MEM_ALLOC_ENABLE": os.environ.get("THP_MEM_ALLOC_ENABLE"),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    try:
        import torchrl

        info["torchrl"] = torchrl.__version__
    except ImportError:
        pass
    return info


def json_target(arg: str | None) -> Path | None:
    """Where ``--json`` writes (:func:`iql_torch.experiments.targets.record_target` under ``RESULTS``);
    a measurement record is never overwritten: the command stops before measuring."""
    try:
        return record_target(arg, results=RESULTS)
    except FileExistsError as e:
        raise SystemExit(f"--json: {e}") from None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="one repeat, B = 1 and 1024 only, short runs, no env section (131 s on a 2-core "
                         "shared VM with other jobs running)")
    ap.add_argument("--json", nargs="?", const="", metavar="FILE",
                    help="write the records to FILE (alone: a new file under results/); never "
                         "overwrites a file there or one git tracks")
    ap.add_argument("--device", default="cpu", help="device of the torch loop and TorchRL rows (default cpu)")
    ap.add_argument("--batches", help="comma-separated batch sizes (default 1,32,1024,16384,65536)")
    ap.add_argument("--torchrl-batches", help="batch sizes of the TorchRL rows (default: --batches plus 4096)")
    ap.add_argument("--algos", default=",".join(ALGOS))
    ap.add_argument("--sections", help="comma-separated: plain,torch,native,torchrl,reproduce,env (default: all "
                                       "that apply to the device; quick: no env)")
    ap.add_argument("--repeats", type=int, help="repeats per measurement (default 3, quick 1)")
    ap.add_argument("--target", type=float, help="seconds per timed measurement (default 1.0, quick 0.25)")
    ap.add_argument("--threads", type=int, help="native trainer threads (default: torch's, i.e. all cores)")
    ap.add_argument("--torch-threads", type=int, default=1,
                    help="intra-op threads of the torch loop and TorchRL rows (default 1: on 2 shared cores two "
                         "OpenMP threads run the small per-step ops 4x slower)")
    ap.add_argument("--torch-modes", help="comma-separated modes of the torch loop: " + ", ".join(TORCH_MODES)
                    + " (default: host on the CPU, sync8 elsewhere); cuda-graph needs CUDA")
    ap.add_argument("--no-table-header", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    json_path = json_target(args.json)
    warnings.filterwarnings("ignore", category=FutureWarning)  # TorchRL's Collector notices

    native_threads = args.threads or torch.get_num_threads()
    torch_threads = args.torch_threads
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: CUDA is not available")
    quick = args.quick
    repeats = args.repeats or (1 if quick else 3)
    target = args.target or (0.25 if quick else 1.0)
    algos = args.algos.split(",")
    if args.batches:
        batches = [int(x) for x in args.batches.split(",")]
    else:
        batches = [1, 1024] if quick else list(BATCHES)
    default_sections = ["plain", "torch", "torchrl"]
    if device.type == "cpu":
        default_sections += ["native", "reproduce"] + ([] if quick else ["env"])
    sections = args.sections.split(",") if args.sections else default_sections

    if not args.no_table_header:
        m = machine()
        print(f"{m['cpu']}, {m['cores']} cores, torch {m['torch']} ({m['torch_threads']} threads), "
              f"load average {m['load_average'][0]:.1f}; map {MAP}; device {device}")
        print_row({}, header=True)
    records = []
    torch.set_num_threads(torch_threads)
    if "plain" in sections:
        records += bench_plain(algos, repeats if not quick else 1)
        for r in records:
            print_row(r)
    modes = args.torch_modes.split(",") if args.torch_modes else ["host" if device.type == "cpu" else "sync8"]
    for mode in modes:
        if mode not in TORCH_MODES:
            raise SystemExit(f"--torch-modes: unknown mode {mode!r} (one of {', '.join(TORCH_MODES)})")
    if "torch" in sections:
        tb = sorted(set(batches) | (set(EXTRA_TORCH_BATCHES) if not quick and not args.batches else set()))
        for mode in modes:
            records += bench_torch(["cql"], tb, device, repeats, target, mode) if "cql" in algos else []
            records += bench_torch([a for a in algos if a != "cql"], batches, device, repeats, target, mode)
    if "native" in sections and device.type == "cpu":
        torch.set_num_threads(native_threads)
        records += bench_native(algos, batches, repeats)
        torch.set_num_threads(torch_threads)
    if "torchrl" in sections:
        if args.torchrl_batches:
            rb = [int(x) for x in args.torchrl_batches.split(",")]
        else:
            rb = sorted(set(batches) | (set(EXTRA_TORCH_BATCHES) if not quick and not args.batches else set()))
        records += bench_torchrl(rb, device, repeats, target)
    if "reproduce" in sections and device.type == "cpu":
        records += bench_reproduce(repeats, quick)
    if "env" in sections and device.type == "cpu":
        big = [b for b in batches if b >= 16384] or batches[-1:]
        records += bench_env(big, repeats, target)

    base = {r["algo"]: r["env_steps_per_s"] for r in records if r["section"] == "plain"}
    for r in records:
        ref = base.get(r["algo"], base.get("cql") if r["algo"] == "random" else None)
        if ref and r["section"] != "reproduce":
            r["ratio_vs_baseline"] = r["env_steps_per_s"] / ref
    if "reproduce" in sections:
        print("(reproduce rows: 'env-steps/s' column = runs per second of wall time)")
    if not args.no_table_header and records:
        print("\nsummary (median env-steps/s, x = ratio to the plain Python loop of the same algorithm):")
        for r in records:
            if r["section"] in ("torch", "native", "torchrl", "env"):
                print_row(r)
    if json_path is not None:
        out = {"machine": machine(), "map": MAP, "args": vars(args), "records": records}
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(out, indent=1, default=float))
        print(f"records written to {json_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
