"""The torch loop's fast path gives exactly the numbers of the general code.

Bit-set lookups against the boolean functions they replace (every one of the 256 sets),
the tabulated heuristic against the rule calls, the sorted reverse sweep against a plain
one, and ``sync_every`` (the GPU-friendly, sync-free bookkeeping) against the default.
"""

import pytest
import torch

from iql_torch.learn import ALGOS, Explorer
from iql_torch.core.backtrack import ChainMemory, reverse_sweep
from iql_torch.core.bits import bit_tables, choose_bits, pack, unpack
from iql_torch.core.explore import (
    GoalHeadings,
    HeuristicContext,
    HeuristicRules,
    HeuristicTable,
    KeepHeading,
    TowardGoal,
    goal_heading,
    masked_argmax,
)
from iql_torch.core.rng import choose_index
from iql_torch.core.td import masked_max
from iql_torch.train import TorchLoop

from helpers import ALGO_MIX, MIXED_SEED, MIXED_SETTINGS, assert_same_result, mixed_problem

ALL_SETS = torch.arange(256)


@pytest.mark.parametrize("n_actions", [4, 8])
def test_bit_sets_pack_unpack_and_choose_match_the_boolean_code(n_actions):
    sets = ALL_SETS[: 1 << n_actions]
    masks = unpack(sets, n_actions)
    assert torch.equal(pack(masks).long(), sets)
    u = torch.tensor([0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.99, 1 - 2**-24])
    m = masks.repeat_interleave(len(u), 0)
    uu = u.repeat(len(sets))
    want = choose_index(m | ~m.any(-1, keepdim=True), uu)
    assert torch.equal(choose_bits(pack(m), uu, n_actions), want)


@pytest.mark.parametrize("n_actions", [4, 8])
def test_additive_masks_give_the_masked_max_and_argmax_exactly(n_actions):
    torch.manual_seed(0)
    sets = ALL_SETS[: 1 << n_actions].repeat(8)
    legal = unpack(sets, n_actions)
    q = torch.randn(len(sets), n_actions).round(decimals=1)  # many ties
    q[::3, 0] = -0.0
    q[1::3] = 0.0
    bt = bit_tables(n_actions)
    qm = q + bt.neg(pack(legal))
    assert torch.equal(qm.max(-1).indices, masked_argmax(q, legal))
    want = masked_max(q, legal)
    got = qm.amax(-1)
    assert torch.equal(got, want) and torch.equal(torch.signbit(got), torch.signbit(want))


@pytest.mark.parametrize("n_actions", [4, 8])
def test_goal_headings_and_heuristic_table_match_the_rules(n_actions):
    torch.manual_seed(1)
    h, w, b = 6, 9, 400
    goal = torch.randint(0, h * w, (b,))
    cell = torch.randint(0, h * w, (b,))
    prev = torch.randint(0, n_actions, (b,))
    legal = torch.rand(b, n_actions) < 0.6
    legal[:20] = False  # no legal move at all
    gh = GoalHeadings(n_actions, h, w, goal)
    assert torch.equal(gh(cell), goal_heading(cell // w, cell % w, goal // w, goal % w, n_actions))
    for rules in (HeuristicRules.default(), HeuristicRules([KeepHeading(0), TowardGoal(3)]), HeuristicRules([])):
        table = HeuristicTable.build(rules, n_actions, h, w, goal)
        ctx = HeuristicContext(cell // w, cell % w, goal // w, goal % w, prev, legal, n_actions)
        assert torch.equal(table(cell, prev, pack(legal)), pack(rules(ctx))), rules


def test_custom_rules_are_not_tabulated_but_still_selected_exactly():
    def north(ctx):
        return torch.zeros_like(ctx.legal).index_fill_(1, torch.tensor([2]), True)

    rules = HeuristicRules([north, TowardGoal(0)])
    assert not rules.heading_only and HeuristicTable.build(rules, 8, 4, 4, torch.tensor([3])) is None
    ex = Explorer([ALGOS["iql"]] * 64, 8, rules)
    torch.manual_seed(2)
    cell, goal = torch.randint(0, 16, (64,)), torch.full((64,), 15)
    legal = torch.rand(64, 8) < 0.5
    args = (cell, goal, 4, torch.randint(0, 8, (64,)), torch.randint(1, 5, (64,)), torch.ones(64),
            torch.arange(64), torch.zeros(64, dtype=torch.int64))
    q = torch.randn(64, 8)
    assert torch.equal(ex.select_bits(q, pack(legal), *args), ex.select(q, legal, *args))


def test_compact_chain_memory_and_sorted_sweep_equal_a_plain_sweep():
    torch.manual_seed(3)
    b, s, a, cap = 7, 20, 8, 12
    mem = ChainMemory.empty(b, cap, n_cells=s)
    assert mem.states.dtype == torch.int16 and mem.actions.dtype == torch.int8 and mem.capacity == cap
    chains = [[] for _ in range(b)]
    lengths = [0, 12, 3, 12, 7, 1, 5]
    for step in range(cap):
        mask = torch.tensor([step < n for n in lengths])
        st, ac, rw = torch.randint(0, s, (b,)), torch.randint(0, a, (b,)), -torch.rand(b)
        mem.append(mask, st, ac, rw)
        for i in range(b):
            if mask[i]:
                chains[i].append((int(st[i]), int(ac[i]), float(rw[i])))
    assert mem.length.tolist() == lengths
    legal = torch.rand(1, s, a) < 0.7
    q0 = torch.randn(b, s, a)
    got = q0.clone()
    reverse_sweep(got, mem, torch.tensor([4, 1, 0, 6, 3, 5]), legal, torch.zeros(b, dtype=torch.long), 0.3, 0.9)
    want = q0.clone()
    alpha, gamma = torch.tensor(0.3), torch.tensor(0.9)
    for i in (4, 1, 0, 6, 3, 5):
        ch = chains[i]
        for k in range(len(ch) - 1, -1, -1):
            st, ac, rw = ch[k]
            r = torch.tensor(rw)
            if k == len(ch) - 1:
                target = r + 0.0
            else:
                s2 = ch[k + 1][0]
                target = r + gamma * masked_max(want[i, s2].unsqueeze(0), legal[0, s2].unsqueeze(0))[0]
            want[i, st, ac] = want[i, st, ac] + alpha * (target - want[i, st, ac])
    assert torch.equal(got, want)
    assert torch.equal(got[2], q0[2])  # not swept


# 3 is also run (after a checkpoint) by test_capture's test_checkpoints_move_between_loops_mid_sweep[1-3]
@pytest.mark.slow
@pytest.mark.parametrize("sync_every", [1, 3, 8])  # (every case slow: the mark above)
def test_sync_free_bookkeeping_gives_the_same_results(sync_every, mixed_host_run):
    got = TorchLoop(mixed_problem(), ALGO_MIX, MIXED_SETTINGS, seed=MIXED_SEED,
                       sync_every=sync_every).run(check_every=5)
    assert_same_result(got, mixed_host_run)


def test_sync_every_validation_and_default():
    p = mixed_problem()
    assert TorchLoop(p, "cql").sync_every == 0
    with pytest.raises(ValueError, match="sync_every"):
        TorchLoop(p, "cql", sync_every=-1)


@pytest.mark.slow
def test_advance_and_checkpoint_state_skip_private_caches(mixed_host_run):
    p = mixed_problem()
    t = TorchLoop(p, ALGO_MIX, MIXED_SETTINGS, seed=MIXED_SEED)
    assert t.run_steps(50) == 50 and t.steps_done == 50 and not t.done
    keys = t.state_dict()
    assert not any(part.startswith("_") for k in keys for part in k.split("."))
    u = TorchLoop(p, ALGO_MIX, MIXED_SETTINGS, seed=MIXED_SEED)
    u.load_state_dict(keys)
    assert u.steps_done == 50
    # resumed from step 50, it ends where the uninterrupted run ends
    assert_same_result(u.run(), mixed_host_run)
