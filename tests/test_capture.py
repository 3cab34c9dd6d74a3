"""The sync-free loop: in-lockstep reverse sweeps and captured blocks give the host loop's numbers.

``sweep_position`` (one chain position per env per call) against ``reverse_sweep`` and a
hand-computed chain; ``TorchLoop(sync_every=k, capture="compile")`` traced whole by
``torch.compile(fullgraph=True)`` (which fails on any host sync, ``.item()``, ``bool()``
or data-dependent shape inside a block: the property a CUDA graph needs) against the
default host loop. ``capture="cuda-graph"`` needs CUDA; ``benchmarks/check_device.py``
checks it (and ``compile`` with inductor) on a GPU.
"""

import pytest
import torch

from iql_torch.core.backtrack import ChainMemory, reverse_sweep, sweep_position
from iql_torch.core.bits import pack
from iql_torch.world import GridProblem
from iql_torch.train import TorchLoop, Phase, TrainSettings

from helpers import ALGO_MIX, MIXED_SEED, MIXED_SETTINGS, assert_same_result, mixed_problem


def _random_chains(batch, n_cells, n_actions, capacity, gen):
    mem = ChainMemory.empty(batch, capacity, n_cells=n_cells)
    lengths = torch.randint(1, capacity + 1, (batch,), generator=gen)
    for k in range(capacity):
        m = k < lengths
        mem.append(m, torch.randint(0, n_cells, (batch,), generator=gen),
                   torch.randint(0, n_actions, (batch,), generator=gen), torch.randn(batch, generator=gen))
    return mem, lengths


@pytest.mark.parametrize("n_actions", [4, 8])
def test_sweep_position_per_env_pointers_equal_reverse_sweep(n_actions):
    gen = torch.Generator().manual_seed(0)
    b, s, cap = 9, 12, 7
    legal = torch.rand(2, s, n_actions, generator=gen) < 0.6  # two maps
    map_index = torch.tensor([0, 1] * 4 + [1])
    mem, lengths = _random_chains(b, s, n_actions, cap, gen)
    q0 = torch.randn(b, s, n_actions, generator=gen).round(decimals=1)
    alpha = torch.rand(b, generator=gen) * 0.5 + 0.1
    gamma = torch.rand(b, generator=gen) * 0.2 + 0.8
    swept = torch.tensor([0, 2, 3, 5, 6, 8])

    want = q0.clone()
    reverse_sweep(want, mem, swept, legal, map_index, alpha, gamma)

    got = q0.clone()
    sweeping = torch.zeros(b, dtype=torch.bool)
    sweeping[swept] = True
    # every env at its own position: sweeps start at different lockstep steps
    start_delay = torch.arange(b) % 3
    pos = torch.where(sweeping, mem.length - 1, -1)
    for step in range(cap + 3):
        active = sweeping & (pos >= 0) & (step >= start_delay)
        sweep_position(got, mem, pos.clamp_min(0), active, pack(legal).view(-1), map_index * s, alpha, gamma)
        pos = pos - active.long()
    assert bool((pos[swept] == -1).all())
    assert torch.equal(got, want)
    assert torch.equal(got[~sweeping], q0[~sweeping])  # untouched


def test_sweep_position_on_a_hand_computed_chain():
    # corridor 0 -> 1 -> 2 (goal), one action, reward -1 a move, alpha 0.5, gamma 0.5 (exact in float32)
    mem = ChainMemory.empty(1, 3)
    for cell in (0, 1):
        mem.append(torch.tensor([True]), torch.tensor([cell]), torch.tensor([0]), torch.tensor([-1.0]))
    q = torch.zeros(1, 3, 1)
    bits = pack(torch.ones(1, 3, 1, dtype=torch.bool)).view(-1)
    for k in (1, 0):
        sweep_position(q, mem, torch.tensor([k]), torch.tensor([True]), bits, None, torch.tensor([0.5]),
                       torch.tensor([0.5]))
    # Q(1) = 0.5 * -1 (last: no bootstrap); Q(0) = 0.5 * (-1 + 0.5 * -0.5) = -0.625
    assert q[0, :, 0].tolist() == [-0.625, -0.5, 0.0]


def test_sweep_position_rejects_a_non_contiguous_table():
    mem = ChainMemory.empty(1, 2)
    q = torch.zeros(1, 8, 3).transpose(1, 2)
    with pytest.raises(ValueError, match="contiguous"):
        sweep_position(q, mem, torch.tensor([0]), torch.tensor([True]), torch.zeros(3, dtype=torch.uint8), None,
                       torch.tensor([0.1]), torch.tensor([0.9]))


def _trainer(**kw) -> TorchLoop:
    """A trainer of the mixed batch, the ``mixed_host_run`` fixture's inputs (torch backend)."""
    return TorchLoop(mixed_problem(), ALGO_MIX, MIXED_SETTINGS, seed=MIXED_SEED, **kw)


@pytest.mark.slow  # 10-20 s on 2 shared cores: tracing the block
@pytest.mark.parametrize("backend", ["eager", "aot_eager"])
def test_compiled_block_traces_whole_and_gives_the_host_loops_numbers(backend, mixed_host_run):
    torch._dynamo.reset()
    t = _trainer(sync_every=4, capture="compile", compile_backend=backend)
    got = t.run(check_every=16)
    assert t._captured.captured  # fullgraph=True: a graph break (a host sync) would have raised
    assert_same_result(got, mixed_host_run)
    assert t.done and bool((t.state.phase == Phase.FINISHED).all())


@pytest.mark.slow
@pytest.mark.parametrize("first, then", [(4, 0), (0, 4), (1, 3)])
def test_checkpoints_move_between_loops_mid_sweep(first, then, mixed_host_run):
    # stop while chains are part-swept (sync-free) or queued (host loop); resume in the other loop
    t = _trainer(sync_every=first)
    for _ in range(400):
        t.step()
        sweeping = t.state.phase == Phase.SWEEPING
        if first and bool((sweeping & (t.state.sweep_pos != t.learner.memory.length - 1)).any()):
            break  # part-swept
        if not first and bool(sweeping.any()):
            break  # queued
    assert bool((t.state.phase == Phase.SWEEPING).any())
    u = _trainer(sync_every=then)
    u.load_state_dict(t.state_dict())
    assert_same_result(u.run(), mixed_host_run)


@pytest.mark.slow  # about 20 s on 2 shared cores: tracing, then two runs to the end
def test_partial_captured_runs_mix_blocks_and_single_steps_and_resume_exactly(mixed_host_run):
    torch._dynamo.reset()
    t = _trainer(sync_every=4, capture="compile", compile_backend="eager")
    assert t.run_steps(7) == 7  # one warm-up block, then single steps: 7 is not a multiple of 4
    assert t.run_steps(30) == 30  # three eager steps to realign, then captured blocks
    state = t.state_dict()
    assert "sweep_pos" in state and "phase" in state
    u = _trainer()  # resumed in the host loop
    u.load_state_dict(state)
    assert_same_result(u.run(), mixed_host_run)
    assert_same_result(t.run(), mixed_host_run)


def test_sync_free_mode_sweeps_in_the_lockstep():
    p = GridProblem.build(torch.zeros(1, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 0))
    t = TorchLoop(p, "iql-no-heuristic", TrainSettings(max_episodes=50), seed=0,
                     sync_every=1)
    assert t.inline_sweeps
    s = t.start()
    while int(s.phase[0]) != Phase.SWEEPING:  # first episode reaches the goal: its chain waits
        t.step()
    n = int(t.learner.memory.length[0])
    assert int(s.sweep_pos[0]) == n - 1
    for k in range(n):  # one chain position per step, no env step meanwhile
        before = int(s.counter[0])
        t.step()
        assert int(s.counter[0]) == before
    assert int(s.phase[0]) == Phase.ACTING and int(t.learner.memory.length[0]) == 0


def test_capture_validation():
    p = mixed_problem()
    with pytest.raises(ValueError, match="sync_every >= 1"):
        TorchLoop(p, "cql", capture="compile")
    with pytest.raises(ValueError, match="CUDA"):
        TorchLoop(p, "cql", sync_every=8, capture="cuda-graph")
    with pytest.raises(ValueError, match="capture must be"):
        TorchLoop(p, "cql", sync_every=8, capture="graphs")
    with pytest.raises(ValueError, match="sync_every"):
        TorchLoop(p, "cql", sync_every=True)


@pytest.mark.slow  # 6-8 s on 2 shared cores: tracing the block (a compile test)
def test_captured_blocks_keep_every_state_tensor_at_its_address():
    # what a CUDA graph replay relies on: a block reads and writes the same storage each time
    torch._dynamo.reset()
    t = _trainer(sync_every=4, capture="compile", compile_backend="eager")
    t.run_steps(4)  # the warm-up block fixes the addresses
    before = {key: v.data_ptr() for key, _, _, v in t.state.tensors()}
    assert len(before) > 20 and {"q", "phase", "sweep_pos", "tracker.episode", "learner.memory.states"} <= set(before)
    reachable = _tensor_attributes(t)
    assert len(reachable) > 60 and "t._tables.legal_bits" in reachable
    for _ in range(3):
        t.run_steps(4)
        t.step()  # an eager step in between is moved back too
        t.run_steps(3)
        assert {key: v.data_ptr() for key, _, _, v in t.state.tensors()} == before
    # and no tensor anywhere in the trainer (tables, caches, the problem) was swapped for another
    after = _tensor_attributes(t)
    assert {k: v for k, v in after.items() if k in reachable} == reachable


def _tensor_attributes(obj, path="t", seen=None, depth=0) -> dict:
    """``{attribute path: id}`` of every tensor reachable through attributes, dicts and lists."""
    seen = set() if seen is None else seen
    out = {}
    if id(obj) in seen or depth > 4:
        return out
    seen.add(id(obj))
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, (list, tuple)) else (
        vars(obj).items() if hasattr(obj, "__dict__") else ())
    for k, v in items:
        if isinstance(v, torch.Tensor):
            out[f"{path}.{k}"] = id(v)
        elif isinstance(v, (dict, list, tuple)) or type(v).__module__.startswith("iql_torch"):
            out.update(_tensor_attributes(v, f"{path}.{k}", seen, depth + 1))
    return out


def _inductor_runs_here() -> str | None:
    """Why inductor's CPU backend cannot compile a trivial function here (no C++ toolchain), or None."""
    try:
        torch.compile(lambda x: x + 1, backend="inductor", fullgraph=True)(torch.zeros(3))
    except Exception as e:  # noqa: BLE001 -- any failure of the trivial case is the toolchain's
        return f"{type(e).__name__}: {e}"
    return None


@pytest.mark.slow  # 9-20 s on 2 shared cores: inductor generates and builds C++ (less with a warm cache)
def test_inductor_writes_state_in_place_without_copying_it():
    # a write through a view of a graph input makes inductor copy the whole tensor in and out;
    # core.inplace.put_ writes on the tensor itself under torch.compile (at B = 2^20 the Q-table is 21 GB)
    import re

    from torch._inductor.utils import run_and_get_code

    from iql_torch.core.tracking import count_visit

    torch._dynamo.reset()
    b, s, a = 64, 2000, 8
    q = torch.zeros(b, s, a)
    mem = ChainMemory.empty(b, 1999)
    visits = torch.zeros(b, s, dtype=torch.int32)
    rows = torch.arange(b)

    def write(cell, act):  # two steps: the second reads what the first wrote, as in a block
        from iql_torch.core.inplace import put_

        for _ in range(2):
            r = q.view(-1, a).index_select(0, rows * s + cell)
            flat = (rows * s + cell) * a + act
            put_(q, (rows, cell, act), r.gather(1, act.unsqueeze(1)).squeeze(1) + 1.0, flat)
            mem.append(cell > 3, cell + mem.states.view(-1)[rows * 2000], act, torch.ones(b))
            count_visit(visits, cell > 0, cell)

    cell, act = (rows * 7) % s, rows % a
    why = _inductor_runs_here()
    if why is not None:
        pytest.skip(f"inductor unavailable: {why}")
    # no catch-all here: a graph break (fullgraph=True) or a failed build of this code fails the test
    _, codes = run_and_get_code(torch.compile(write, fullgraph=True), cell, act)
    code = "\n".join(codes)
    for n in (b * s * a, b * 2000, b * s):  # a full pass over Q, a chain buffer, the visit counts
        assert not re.search(rf"< ?static_cast<int64_t>\({n}L\)", code), n
    want = torch.zeros(b, s, a)
    want[rows, cell, act] = 2.0
    assert torch.equal(q, want) and int(mem.length.sum()) == 2 * int((cell > 3).sum())
    assert visits[rows, cell].tolist() == (2 * (cell > 0).int()).tolist()
