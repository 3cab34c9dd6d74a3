"""Model-based planning (AlgoConfig.planning_steps): Dyna-Q and prioritized sweeping.

Ground truth: a plain sequential reference (dicts + heapq, numpy float32) of both
planners; value iteration on the visited model; a hand-checked queue order; the native
loop and the TorchRL pipeline against the fused torch loop; exact resume."""

import heapq

import numpy as np
import pytest
import torch

torch.set_num_threads(1)

from iql_torch.core.planning import PlanModel, plan_step, push, record  # noqa: E402
from iql_torch.core.rng import Lane, uniform_scalar  # noqa: E402
from iql_torch.learn import ALGOS, AlgoConfig, TDLearner  # noqa: E402
from iql_torch.rl import GridWorldEnv, train_torchrl  # noqa: E402
from iql_torch.train import Checkpoint, TorchLoop, TrainSettings, train_tabular  # noqa: E402
from iql_torch.train import native, validate_state  # noqa: E402
from iql_torch.world import GridProblem  # noqa: E402

from helpers import assert_same_result as assert_same, grid  # noqa: E402

# 5 wide, 4 high, walls
WALLS = grid(
    ".....",
    ".###.",
    "...#.",
    ".#...",
)
F32 = np.float32
needs_native = pytest.mark.skipif(not native.available(), reason="native trainer unavailable")


def problem(batch, **kw):
    return GridProblem.build(WALLS, starts=(0, 0), goals=(4, 3), batch_size=batch, **kw)


def mix():
    return [ALGOS["cql"].replace(planning_steps=3), ALGOS["iql"].replace(planning_steps=2, planning="random"),
            ALGOS["iql"].replace(planning_steps=3), ALGOS["cql"].replace(planning_steps=2, planning="random"),
            ALGOS["sarsa"].replace(planning_steps=2, planning_threshold=0.01),
            ALGOS["cql"].replace(update="expected_sarsa", planning_steps=2, planning="random")]


# ------------------------------------------------------------------ (8) bad input
@pytest.mark.parametrize("kw, msg", [
    ({"planning_steps": -1}, "planning_steps must be an integer >= 0, got"),
    ({"planning_steps": 1.5}, "planning_steps must be an integer >= 0, got"),
    ({"planning_steps": True}, "planning_steps must be an integer >= 0, got"),
    ({"planning": "sweep"}, "planning must be one of prioritized, random, got the string 'sweep'"),
    ({"planning_threshold": -0.1}, "planning_threshold must be a number >= 0, got"),
    ({"planning_threshold": float("nan")}, "planning_threshold must be a number >= 0, got"),
    ({"planning_threshold": "1"}, "planning_threshold must be a number >= 0, got"),
])
def test_bad_planning_options_are_refused(kw, msg):
    with pytest.raises(ValueError, match=msg):
        AlgoConfig(**kw)


# ------------------------------------------------------------------ (1) off: today's path
def test_planning_steps_zero_changes_nothing_torch():
    p = problem(3)
    s = TrainSettings(max_episodes=6)
    off = [c.replace(planning_steps=0, planning="random", planning_threshold=0.5) for c in
           (ALGOS["cql"], ALGOS["iql"], ALGOS["sarsa"])]
    a = TorchLoop(p, ["cql", "iql", "sarsa"], s, seed=2)
    b = TorchLoop(p, off, s, seed=2)
    assert_same(a.run(), b.run(), settings=False)
    assert b.state.learner.planner is None
    assert set(a.state_dict()) == set(b.state_dict()) and not any("plan" in k for k in b.state_dict())
    # and planning does change the run (the comparison above can fail)
    c = TorchLoop(p, [x.replace(planning_steps=2) for x in off], s, seed=2)
    assert not torch.equal(c.run().q, a.q)


@needs_native
def test_planning_steps_zero_changes_nothing_native():
    p = problem(2)
    s = TrainSettings(max_episodes=15)
    off = [ALGOS["cql"].replace(planning_steps=0, planning="random"), ALGOS["iql"].replace(planning_threshold=3.0)]
    a, b = native.NativeLoop(p, ["cql", "iql"], s, seed=4), native.NativeLoop(p, off, s, seed=4)
    assert_same(a.run(), b.run(), settings=False)
    assert b.plan is None and set(a.state_dict()) == set(b.state_dict())


# ------------------------------------------------------------------ (3) the queue by hand
def test_priority_queue_order_ties_and_predecessors_by_hand():
    # a 1 x 3 corridor, actions 0 = east, 1 = west; the goal is cell 2 (reached by (1, east))
    m = PlanModel.empty(1, 3, 2)
    on = torch.tensor([True])
    for s, a, s2, term in ((0, 0, 1, False), (1, 0, 2, True), (2, 1, 1, False), (1, 1, 0, False)):
        record(m, on, torch.tensor([s * 2 + a]), torch.tensor([s2]), torch.tensor([-1.0]), torch.tensor([term]))
    assert m.visited[0, :4].tolist() == [0, 2, 5, 3] and m.count.tolist() == [4]
    theta = torch.tensor([0.0])
    push(m, on, torch.tensor([2]), torch.tensor([0.5]), theta)
    push(m, on, torch.tensor([0]), torch.tensor([0.5]), theta)  # a tie: index 0 pops first
    q = torch.zeros(1, 3, 2)
    legal = torch.ones(1, 3, 2, dtype=torch.bool)
    args = (legal, torch.tensor([0]), 3, torch.tensor([1.0]), torch.tensor([0.9]), theta)

    def step():
        plan_step(q, m, on, *args)
        return q[0].flatten().tolist(), {i: round(v, 5) for i, v in enumerate(m.priority[0].tolist()) if v}

    # pop (0, e): Q = -1 + 0.9 * 0; its predecessor (1, w) has error |-1 + 0.9 * max(-1, 0) - 0| = 1
    assert step() == ([-1.0, 0, 0, 0, 0, 0], {2: 0.5, 3: 1.0})
    # pop (1, w): Q = -1; predecessors of 1: (0, e) error 0 (not queued), (2, w) error 1
    assert step() == ([-1.0, 0, 0, -1.0, 0, 0], {2: 0.5, 5: 1.0})
    # pop (2, w): Q = -1 + 0.9 * 0; predecessor (1, e) (terminal: target -1) raises 0.5 to 1
    assert step() == ([-1.0, 0, 0, -1.0, 0, -1.0], {2: 1.0})
    # pop (1, e): Q = -1; predecessors (0, e) and (2, w) both get |-1.9 - -1| = 0.9
    assert step() == ([-1.0, 0, -1.0, -1.0, 0, -1.0], {0: 0.9, 5: 0.9})
    # a tie again: (0, e) pops first
    got = step()
    assert got[0][0] == pytest.approx(-1.9) and got[1] == {5: 0.9}
    step()
    assert not bool(m.priority.any())
    before = q.clone()
    step()  # the queue is empty: nothing happens
    assert torch.equal(q, before)


# ------------------------------------------------------------------ (4) sequential reference
class RefPlanner:
    """One env's Q-learning with planning, in plain Python (dicts, heapq, numpy float32)."""

    def __init__(self, cfg, seed, legal, width, n_cells, n_actions):
        self.c, self.seed, self.legal, self.w, self.h, self.A = cfg, seed, legal, width, n_cells // width, n_actions
        self.alpha, self.gamma, self.theta = F32(cfg.alpha), F32(cfg.gamma), F32(cfg.planning_threshold)
        self.q = np.zeros((n_cells, n_actions), dtype=np.float32)
        self.model, self.visited, self.prio, self.heap = {}, [], {}, []

    def vmax(self, s):
        return max(self.q[s, b] for b in range(self.A) if self.legal[s][b])

    def target(self, r, term, s2):
        return F32(r + F32(0.0)) if term else F32(r + F32(self.gamma * self.vmax(s2)))

    def backup(self, s, a, target):
        old = self.q[s, a]
        self.q[s, a] = F32(old + F32(self.alpha * F32(target - old)))
        return F32(abs(F32(target - old)))

    def queue(self, k, p):
        if p > self.theta and p > self.prio.get(k, F32(0)):
            self.prio[k] = p
            heapq.heappush(self.heap, (-float(p), k))

    def step(self, s, a, r, s2, term, counter):
        k = s * self.A + a
        p = self.backup(s, a, self.target(r, term, s2))
        if k not in self.model:
            self.visited.append(k)
        self.model[k] = (s2, F32(r), term)
        n = self.c.planning_steps
        if self.c.planning == "prioritized":
            self.queue(k, p)
        for j in range(n):
            if self.c.planning == "random":
                i = min(int(F32(uniform_scalar(self.seed, counter * n + j, Lane.PLAN)) * F32(len(self.visited))),
                        len(self.visited) - 1)
                kk = self.visited[i]
                s_, a_ = divmod(kk, self.A)
                s2_, r_, t_ = self.model[kk]
                self.backup(s_, a_, self.target(r_, t_, s2_))
                continue
            kk = None
            while self.heap:
                negp, cand = heapq.heappop(self.heap)
                if self.prio.get(cand, 0) == F32(-negp) and -negp > 0:
                    kk = cand
                    break
            if kk is None:
                continue
            del self.prio[kk]
            s_, a_ = divmod(kk, self.A)
            s2_, r_, t_ = self.model[kk]
            self.backup(s_, a_, self.target(r_, t_, s2_))
            y, x = divmod(s_, self.w)
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    if 0 <= y + dy < self.h and 0 <= x + dx < self.w:
                        pc = (y + dy) * self.w + x + dx
                        for ap in range(self.A):
                            e = self.model.get(pc * self.A + ap)
                            if e is not None and e[0] == s_:
                                t = self.target(e[1], e[2], s_)
                                self.queue(pc * self.A + ap, F32(abs(F32(t - self.q[pc, ap]))))


def test_batched_planners_equal_a_sequential_reference():
    cfgs = [ALGOS["cql"].replace(planning_steps=3, alpha=0.5), ALGOS["cql"].replace(planning_steps=2, planning="random"),
            ALGOS["cql"].replace(planning_steps=5, gamma=0.9, planning_threshold=0.05),
            ALGOS["cql"].replace(planning_steps=4, planning="random", alpha=1.0)]
    b = len(cfgs)
    p = problem(b)
    t = p.tables
    legal = t.legal[0].tolist()
    seeds = [3, 8, 1, 5]
    ln = TDLearner(cfgs, 1, n_cells=p.n_cells, n_actions=p.n_actions)
    refs = [RefPlanner(c, sd, legal, p.width, p.n_cells, p.n_actions) for c, sd in zip(cfgs, seeds)]
    q = torch.zeros(b, p.n_cells, p.n_actions)
    gen = torch.Generator().manual_seed(0)
    cell = torch.zeros(b, dtype=torch.int64)
    counter = torch.zeros(b, dtype=torch.int64)
    on = torch.ones(b, dtype=torch.bool)
    for _ in range(60):
        lg = t.legal[0, cell]
        a = torch.multinomial(lg.float(), 1, generator=gen).squeeze(1)
        nxt = t.next_cell[0, cell, a]
        term = nxt == p.goal_cell
        r = torch.full((b,), -1.0)
        counter += 1
        ln.observe(q, on, cell, a, r, nxt, term, torch.zeros_like(term), t.legal[0, nxt], torch.zeros(b))
        ln.plan(q, on, counter, torch.tensor(seeds), t.legal, p.map_index, p.width)
        for i, ref in enumerate(refs):
            ref.step(int(cell[i]), int(a[i]), F32(-1.0), int(nxt[i]), bool(term[i]), int(counter[i]))
        cell = torch.where(term, torch.zeros_like(nxt), nxt)
    for i, ref in enumerate(refs):
        assert np.array_equal(q[i].numpy(), ref.q), i
        pr = np.zeros(p.n_cells * p.n_actions, dtype=np.float32)
        for k, v in ref.prio.items():
            pr[k] = v
        if cfgs[i].planning == "prioritized":
            assert np.array_equal(ln.planner.priority[i].numpy(), pr), i
        assert ln.planner.visited[i, :len(ref.visited)].tolist() == ref.visited
    assert bool((ln.planner.priority[[0, 2]] > 0).any())  # the queues were still in use


# ------------------------------------------------------------------ (2) Q* on the visited model
def test_prioritized_sweeping_reaches_value_iteration_on_the_visited_model():
    cfg = ALGOS["cql"].replace(alpha=1.0, gamma=0.9, planning_steps=30, planning_threshold=0.0)
    p = problem(1, max_steps=40)
    tr = TorchLoop(p, cfg, TrainSettings(max_episodes=2, stop_on_converge=False), seed=5)
    tr.run()
    m, q = tr.state.learner.planner, tr.q[0].double()
    n = int(m.count[0])
    ks = m.visited[0, :n].tolist()
    a_n = p.n_actions
    nxt = p.tables.next_cell[0].reshape(-1)
    assert [int(m.next[0, k]) for k in ks] == [int(nxt[k]) for k in ks]  # the model is the map's
    assert n >= 10 and not bool(m.priority.any())  # the queue ran dry
    # value iteration, float64, visited pairs backed up, the others kept at q_init = 0
    legal = p.tables.legal[0]
    goal = int(p.goal_cell[0])
    v = torch.zeros(p.n_cells, a_n, dtype=torch.float64)
    rew = {k: float(m.reward[0, k]) for k in ks}
    for _ in range(500):
        new = v.clone()
        for k in ks:
            s2 = int(nxt[k])
            boot = 0.0 if s2 == goal else 0.9 * float(v[s2][legal[s2]].max())
            new.view(-1)[k] = rew[k] + boot
        v = new
    assert torch.allclose(q.view(-1)[ks], v.view(-1)[ks], atol=1e-4)
    others = torch.ones(p.n_cells * a_n, dtype=torch.bool)
    others[ks] = False
    assert bool((q.view(-1)[others] == 0).all())


# ------------------------------------------------------------------ drivers agree
@pytest.mark.slow  # a second check of what the default tests cover (CI runs it)
def test_sync_free_mode_equals_host_mode():
    p = problem(6)
    s = TrainSettings(max_episodes=3)
    a = TorchLoop(p, mix(), s, seed=1).run()
    b = TorchLoop(p, mix(), s, seed=1, sync_every=3).run()
    assert_same(a, b)


@needs_native
def test_native_equals_torch_for_both_planners_with_cql_iql_and_sarsa():
    p = problem(6, slip_prob=0.1)
    s = TrainSettings(max_episodes=5)
    a = TorchLoop(p, mix(), s, seed=7).run()
    b = train_tabular(p, mix(), s, seed=7, backend="native")
    assert_same(a, b)


def test_torchrl_pipeline_equals_fused_trainer():
    cfgs = [ALGOS["iql"].replace(planning_steps=2), ALGOS["cql"].replace(planning_steps=2, planning="random")]
    env = GridWorldEnv(WALLS, starts=(0, 0), goals=(4, 3), batch_size=[2])
    s = TrainSettings(max_episodes=3)
    r_rl = train_torchrl(env, cfgs, s, seed=3)
    r_fused = TorchLoop(env.problem, cfgs, s, seed=3).run()
    assert_same(r_rl, r_fused)


# ------------------------------------------------------------------ (7) exact resume
@pytest.mark.slow  # a second check of what the default tests cover (CI runs it)
def test_torch_loop_resumes_exactly_mid_run():
    p = problem(6)
    s = TrainSettings(max_episodes=3)
    whole = TorchLoop(p, mix(), s, seed=2).run()
    a = TorchLoop(p, mix(), s, seed=2)
    a.run(max_steps=20)
    sd = a.state_dict()
    assert "learner.planner.priority" in sd and int(sd["learner.planner.count"].min()) > 0
    validate_state("torch", sd, p, s)  # -1 (unknown) is a valid model entry
    bad = {**sd, "learner.planner.visited": sd["learner.planner.visited"] + 10 ** 6}
    with pytest.raises(ValueError, match="learner.planner.visited"):
        validate_state("torch", bad, p, s)
    b = TorchLoop(p, mix(), s, seed=2, sync_every=2)
    b.load_state_dict(sd)
    assert_same(b.run(), whole)


@needs_native
def test_native_chunks_and_checkpoints_resume_exactly():
    p = problem(6)
    s = TrainSettings(max_episodes=12)
    whole = train_tabular(p, mix(), s, seed=6, backend="native")
    a = native.NativeLoop(p, mix(), s, seed=6)
    a.advance(3)
    a.advance(2)
    sd = a.state_dict()
    assert "plan.priority" in sd
    validate_state("native", sd, p, s)
    b = native.NativeLoop(p, mix(), s, seed=6)
    b.load_state_dict(sd)
    assert_same(b.run(), whole)
    bad = dict(sd)
    bad["plan.next"] = sd["plan.next"] + 100
    with pytest.raises(ValueError, match="plan.next"):
        native.NativeLoop(p, mix(), s, seed=6).load_state_dict(bad)


def test_the_pipeline_refuses_planning_on_a_pool_of_goals():
    from iql_torch.rl import make_pipeline

    env = GridWorldEnv(WALLS, starts=None, goals=None, batch_size=[1])
    with pytest.raises(NotImplementedError, match="planning"):
        make_pipeline(env, ALGOS["cql"].replace(planning_steps=1))
    make_pipeline(env, ALGOS["cql"])  # without planning it runs


def test_the_pipeline_refuses_planning_with_a_network():
    from tensordict.nn import TensorDictModule

    from iql_torch.rl import make_pipeline

    env = GridWorldEnv(WALLS, starts=(0, 0), goals=(4, 3), batch_size=[1])
    net = TensorDictModule(torch.nn.Embedding(20, 8), in_keys=["observation"], out_keys=["action_value"])
    with pytest.raises(ValueError, match="planning_steps > 0 plans on a Q-table"):
        make_pipeline(env, ALGOS["cql"].replace(planning_steps=2), q_module=net)


def test_planning_envs_leave_the_others_of_their_batch_alone():
    p2, p1 = problem(2), problem(1)
    s = TrainSettings(max_episodes=4)
    both = TorchLoop(p2, [ALGOS["cql"].replace(planning_steps=3), ALGOS["sarsa"]], s, seed=[5, 6]).run()
    alone = TorchLoop(p1, "sarsa", s, seed=[6]).run()
    assert torch.equal(both.q[1], alone.q[0])
    assert both.metrics["total_steps"][1] == alone.metrics["total_steps"][0]


@needs_native
@pytest.mark.slow  # a second check of what the default tests cover (CI runs it)
def test_native_equals_torch_on_a_long_run_of_a_tiny_map():
    # many queue pushes on few pairs: the native heap drops its stale entries now and then
    p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=2)
    cfgs = [ALGOS["cql"].replace(planning_steps=4, planning_threshold=0.0, alpha=0.3),
            ALGOS["iql"].replace(planning_steps=4, planning_threshold=0.0, alpha=0.3)]
    s = TrainSettings(max_episodes=60, stop_on_converge=False)
    assert_same(TorchLoop(p, cfgs, s, seed=1).run(), train_tabular(p, cfgs, s, seed=1, backend="native"))


@pytest.mark.slow  # a second check of what the default tests cover (CI runs it)
def test_a_checkpoint_file_resumes_a_planning_run_exactly(tmp_path):
    p = problem(3)
    cfgs = [ALGOS["cql"].replace(planning_steps=3), ALGOS["iql"].replace(planning_steps=2, planning="random"), "sarsa"]
    s = TrainSettings(max_episodes=4)
    ck = tmp_path / "ck.pt"
    whole = train_tabular(p, cfgs, s, seed=0, backend="torch", checkpoint=Checkpoint(tmp_path / "w.pt", every=10))
    r0 = train_tabular(p, cfgs, s, seed=0, backend="torch", checkpoint=Checkpoint(ck, every=10, stop_after=30))
    assert r0.stopped  # stopped part-way, the model in the file
    r1 = train_tabular(p, cfgs, s, seed=0, backend="torch", checkpoint=Checkpoint(ck, every=10, resume=True))
    assert_same(r1, whole)


@pytest.mark.slow  # a second check of what the default tests cover (CI runs it)
def test_a_batch_of_maps_plans_on_each_envs_own_map():
    other = WALLS.clone()
    other[0, 1:4] = True
    p = GridProblem.build(torch.stack([WALLS, other]), starts=(0, 0), goals=(4, 3))
    cfgs = [ALGOS["cql"].replace(planning_steps=3), ALGOS["cql"].replace(planning_steps=3)]
    s = TrainSettings(max_episodes=4)
    both = TorchLoop(p, cfgs, s, seed=[1, 2]).run()
    for b, obs in enumerate((WALLS, other)):
        alone = TorchLoop(GridProblem.build(obs, starts=(0, 0), goals=(4, 3)), cfgs[b], s, seed=[b + 1]).run()
        assert torch.equal(both.q[b], alone.q[0])
    if native.available():
        assert_same(both, train_tabular(p, cfgs, s, seed=[1, 2], backend="native"))
