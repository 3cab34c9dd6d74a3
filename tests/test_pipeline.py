"""The TorchRL-native pipeline: modules, transforms, Collector; same numbers as the fused driver."""

import pickle
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type
from torchrl.modules import QValueModule

from iql_torch.learn import ALGOS, resolve_algos
from iql_torch.rl import GridWorldEnv
from iql_torch.rl import (
    Backtracking, EpisodeTracking, EpsilonGreedy, Exploration, StagedExploration, TabularLearner, TabularQ, make_pipeline,
    train_torchrl,
)
from iql_torch.core.choices import Schedule
from iql_torch.train import TorchLoop, TrainSettings

from helpers import MAZE, assert_same_result as assert_same


@pytest.mark.slow  # about 12 s on 2 cores: the TorchRL driver steps 7 envs in Python; the two below stay in the default run
def test_torchrl_driver_equals_fused_driver_for_every_algorithm():
    algos = ["cql", "sarsa", "iql", "iql-no-heuristic", "iql-no-backtracking",
             ALGOS["iql"].replace(q_init=-20.0, alpha=0.5), ALGOS["sarsa"].replace(update="expected_sarsa")]
    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[len(algos)])
    s = TrainSettings(max_episodes=25, repeat=3)
    r_torchrl = train_torchrl(env, algos, s, seed=3)
    r_fused = TorchLoop(env.problem, algos, s, seed=3).run()
    assert_same(r_torchrl, r_fused)
    assert bool(r_fused.metrics["converged"].any())


def test_torchrl_driver_equals_fused_with_random_starts_slip_and_truncation():
    algos = ["iql", "sarsa", "cql"]
    env = GridWorldEnv(MAZE, starts=None, goals=[(5, 4), (0, 0), (5, 0)], slip_prob=0.1, max_steps=12, reward="paper")
    s = TrainSettings(max_episodes=25, repeat=2, stop_on_converge=False)
    r_torchrl = train_torchrl(env, algos, s, seed=[9, 4, 1])
    r_fused = TorchLoop(env.problem, algos, s, seed=[9, 4, 1]).run()
    assert_same(r_torchrl, r_fused)


def test_transformed_env_specs_and_rollout():
    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[3])
    pipe = make_pipeline(env, ["cql", "iql", "sarsa"])
    check_env_specs(pipe.env)
    td = pipe.env.rollout(30, pipe.policy, break_when_any_done=False)
    assert td.shape == (3, 30)
    for key in ("episode", "converged", "visits", "prev_action", "learning", "action_value"):
        assert key in td.keys(), key
    # the policy only takes legal moves
    legal = td["action_mask"].gather(-1, td["action"].unsqueeze(-1)).squeeze(-1)
    assert bool(legal.all())
    # visits counts the current cell within the episode: the first step of an episode sees 1
    assert (td["visits"][:, 0] == 1).all()


def test_tabular_q_with_torchrl_qvalue_module_and_deterministic_exploration():
    table = torch.zeros(2, 4, 3)
    table[0, 1] = torch.tensor([0.0, 2.0, 2.0])  # tie -> lowest index
    table[1, 3] = torch.tensor([5.0, 9.0, 1.0])
    q = TabularQ(table)
    head = QValueModule(action_space="categorical", action_mask_key="action_mask")
    td = TensorDict({"observation": torch.tensor([1, 3]), "action_mask": torch.tensor([[T, T, T], [T, F, T]])},
                    batch_size=[2])
    out = head(q(td))
    assert out["action"].tolist() == [1, 0]
    eg = EpsilonGreedy(Schedule("constant", eps0=1.0), batch=2, width=2, n_actions=4)
    td = TensorDict({"action_value": torch.tensor([[0.0, 3.0, 0.0, 0.0]] * 2),
                     "action_mask": torch.ones(2, 4, dtype=torch.bool), "observation": torch.tensor([0, 0]),
                     "goal": torch.tensor([[1, 1]] * 2), "rng": torch.tensor([[0, 0], [1, 0]]),
                     "episode": torch.tensor([1, 1]), "converged": torch.tensor([F, F]),
                     "visits": torch.tensor([1, 1]), "prev_action": torch.tensor([0, 0])}, batch_size=[2])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert eg(td.clone())["action"].tolist() == [1, 1]  # greedy under DETERMINISTIC
    with set_exploration_type(ExplorationType.RANDOM):
        random_actions = eg(td.clone())["action"]
    from iql_torch.core.rng import uniform
    expect = (uniform(torch.tensor([0, 1]), torch.tensor([0, 0]), 1) * 4).long()
    assert random_actions.tolist() == expect.tolist()


T, F = True, False


class _Payload:
    """Unpickling it would write a marker file."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (Path.touch, (Path(self.path),))


def test_tabular_q_save_load_and_errors(tmp_path):
    q = TabularQ.create(["cql", ALGOS["iql"].replace(q_init=-3.0)], n_cells=5, n_actions=8)
    assert q.table[1].unique().tolist() == [-3.0]
    f = tmp_path / "q.pt"
    q.save(f)
    assert torch.equal(TabularQ.load(f).table, q.table)
    torch.save({"x": 1}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="not a TabularQ file"):
        TabularQ.load(tmp_path / "bad.pt")
    torch.save({"format": "iql_torch.TabularQ/1", "table": torch.full((1, 2, 8), float("inf"))}, tmp_path / "inf.pt")
    with pytest.raises(ValueError, match="inf.pt: its Q-table holds values that are not finite"):
        TabularQ.load(tmp_path / "inf.pt")
    marker = tmp_path / "ran"
    (tmp_path / "evil.pt").write_bytes(pickle.dumps(_Payload(str(marker))))
    with pytest.raises(ValueError, match="arbitrary unpickling"):
        TabularQ.load(tmp_path / "evil.pt")
    assert not marker.exists()
    (tmp_path / "dir").mkdir()
    with pytest.raises(OSError, match="cannot write"):
        q.save(tmp_path / "dir")
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []
    with pytest.raises(TypeError, match="int64"):
        q(TensorDict({"observation": torch.tensor([0.0, 1.0])}, batch_size=[2]))
    with pytest.raises(ValueError, match="batch"):
        q(TensorDict({"observation": torch.tensor([0, 1, 2])}, batch_size=[3]))


def test_staged_exploration_uses_the_heuristic_in_stage_one():
    m = StagedExploration(batch=1, width=5)
    td = TensorDict({"action_value": torch.zeros(1, 8), "action_mask": torch.ones(1, 8, dtype=torch.bool),
                     "observation": torch.tensor([12]), "goal": torch.tensor([[4, 0]]),  # NE of the centre
                     "rng": torch.tensor([[0, 0]]), "episode": torch.tensor([1]), "converged": torch.tensor([F]),
                     "visits": torch.tensor([1]), "prev_action": torch.tensor([0])}, batch_size=[1])
    with set_exploration_type(ExplorationType.RANDOM):
        for counter in range(20):
            td["rng"] = torch.tensor([[0, counter]])
            assert m(td.clone())["action"].item() == 1  # rule a): the goal heading, every time
        td["visits"] = torch.tensor([4])  # repeated 3 times: uniform random instead
        seen = {m(td.set("rng", torch.tensor([[0, c]])).clone())["action"].item() for c in range(50)}
    assert len(seen) > 4


def test_backtracking_hands_whole_chains_to_a_learner():
    env = GridWorldEnv(torch.zeros(1, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 0), batch_size=[1])
    pipe = make_pipeline(env, ALGOS["iql"].replace(heuristic=False, q_init=0.0))
    bt = pipe.backtracking
    td = pipe.env.reset()
    got = []
    for a in (0, 0, 0):  # east x3 reaches the goal
        td["action"] = torch.tensor([a])
        td = pipe.env.step(td)
        got.append(bt(td))
        td = td["next"]
    assert [c.shape[0] for c in got] == [0, 0, 3]  # kept inside until the episode ended
    chain = got[-1]
    assert chain["observation"].tolist() == [0, 1, 2] and chain["action"].tolist() == [0, 0, 0]
    assert chain["next", "reward"].flatten().tolist() == [-1.0, -1.0, -1.0]
    assert chain["next", "terminated"].flatten().tolist() == [False, False, True]
    assert int(bt.length[0]) == 0
    with pytest.raises(ValueError, match="Backtracking"):
        TabularLearner(pipe.q, pipe.configs, env.problem.tables, env.problem.map_index, pipe.exploration, None)


def test_learner_rejects_multi_step_batches():
    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[2])
    pipe = make_pipeline(env, "cql")
    td = pipe.env.rollout(3, pipe.policy)
    with pytest.raises(ValueError, match="one step per batch"):
        pipe.learner.update(td)


@pytest.mark.slow
@pytest.mark.parametrize("n_actions,cc", [(4, False), (8, True)])
def test_torchrl_driver_equals_fused_with_4_actions_corner_cutting_and_per_env_maps(n_actions, cc):
    maze2 = MAZE.clone()
    maze2[2, 3] = True
    maps = torch.stack([MAZE, maze2, MAZE])
    algos = ["iql", "cql", ALGOS["sarsa"].replace(q_init=-5.0)]
    env = GridWorldEnv(maps, starts=[(0, 0), (0, 4), (5, 0)], goals=[(5, 4), (5, 4), (0, 4)], n_actions=n_actions,
                       corner_cutting=cc)
    s = TrainSettings(max_episodes=15, repeat=3)
    assert_same(train_torchrl(env, algos, s, seed=5), TorchLoop(env.problem, algos, s, seed=5).run())


def test_tabular_q_inside_torchrl_qvalue_actor():
    from torchrl.modules import QValueActor

    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[2])
    q = TabularQ.create("cql", n_cells=env.n_cells, n_actions=8, batch=2)
    q.table[0, 0, 6] = 1.0  # env 0 prefers south at the start; env 1 ties -> lowest legal (east)
    actor = QValueActor(q.module, in_keys=["observation"], spec=env.action_spec_unbatched, action_space="categorical",
                        action_mask_key="action_mask")
    td = actor(env.reset())
    assert td["action"].tolist() == [6, 0]
    assert td["action_value"].shape == (2, 8)


# --------------------------------------------------------------------------- pickling and worker processes

def _pieces() -> dict:
    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[2], slip_prob=0.1)
    pipe = make_pipeline(env, ["cql", "iql"])
    return {
        "GridWorldEnv": env, "TabularQ": pipe.q, "EpisodeTracking": pipe.tracking, "Backtracking": pipe.backtracking,
        "EpsilonGreedy": EpsilonGreedy(batch=2, width=6), "StagedExploration": StagedExploration(batch=2, width=6),
        "policy": pipe.policy, "TransformedEnv": pipe.env,
    }


def _policy_input(env) -> TensorDict:
    td = env.reset()
    td.update({"action_value": torch.tensor([[0.0, 1.0] + [0.0] * 6] * 2), "episode": torch.tensor([1, 1]),
               "rng": torch.stack((env.state.rng_seed, env.state.rng_counter), -1),
               "converged": torch.tensor([F, F]), "visits": torch.tensor([1, 1]), "prev_action": torch.tensor([0, 0])})
    return td


@pytest.mark.parametrize("name", [
    "GridWorldEnv", "TabularQ", "EpisodeTracking", "Backtracking", "TransformedEnv", "EpsilonGreedy",
    "StagedExploration", "policy",
])
def test_pickles(name):
    pieces = _pieces()
    obj = pieces[name]
    clone = pickle.loads(pickle.dumps(obj))
    assert type(clone) is type(obj)
    if name in ("GridWorldEnv", "TransformedEnv"):  # the copy steps exactly like the original
        a, b = [(torch.manual_seed(0), e.rollout(30, break_when_any_done=False))[1] for e in (obj, clone)]
        assert (a == b).all()
    elif name == "TabularQ":
        assert torch.equal(clone.table, obj.table) and clone.in_keys == obj.in_keys
    elif name in ("EpisodeTracking", "Backtracking"):
        assert clone.in_keys == obj.in_keys and clone.out_keys == obj.out_keys
        assert torch.equal(clone.tracker.episode if name == "EpisodeTracking" else clone.length,
                           obj.tracker.episode if name == "EpisodeTracking" else obj.length)
    else:
        td = _policy_input(pieces["GridWorldEnv"]) if name != "policy" else pieces["GridWorldEnv"].reset()
        if name == "policy":
            td = pieces["EpisodeTracking"]._reset(td, td)
        with set_exploration_type(ExplorationType.RANDOM):
            assert torch.equal(clone(td.clone())["action"], obj(td.clone())["action"])


@pytest.mark.slow  # about 25 s on 2 shared cores: each spawned worker imports torch and TorchRL
@pytest.mark.parametrize("policy", ["iql", "greedy"])
def test_multi_process_collector_runs_the_pipeline(policy):
    """Two worker processes (TorchRL's default start method, spawn) each step a copy of the pipeline's env.

    No seed given anywhere: the unseeded env's two copies draw distinct streams in their workers (random
    starts and, for the exploring policy, random actions), so the workers' data differ."""
    from torchrl.collectors import MultiSyncCollector

    env = GridWorldEnv(torch.zeros(3, 4, dtype=torch.bool), starts=None, goals=(3, 2), batch_size=[2])
    pipe = make_pipeline(env, ["cql", "iql"])
    if policy == "iql":
        actor = pipe.policy
    else:  # the same Q-table read greedily by TorchRL's own head
        actor = TensorDictSequential(pipe.q, QValueModule(action_space="categorical", action_mask_key="action_mask"))
    collector = MultiSyncCollector([pipe.env, pipe.env], actor, frames_per_batch=8, total_frames=24, num_threads=1,
                                   auto_register_policy_transforms=False)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 3
    seeds = batches[0]["rng"][..., 0, 0]  # [workers, envs]: each worker's envs seeded base, base + 1
    assert (seeds[:, 1] == seeds[:, 0] + 1).all() and seeds.unique().numel() == 4
    assert seeds[0, 0] != env.state.rng_seed[0]  # neither worker kept the parent's streams
    assert any(not torch.equal(td[0]["observation"], td[1]["observation"]) for td in batches)
    if policy == "iql":
        assert any(not torch.equal(td[0]["action"], td[1]["action"]) for td in batches)
    for td in batches:
        assert td.shape == (2, 2, 2)  # workers, envs, steps
        assert (td["visits"] >= 1).all() and td["episode"].min() >= 1
        legal = td["action_mask"].gather(-1, td["action"].unsqueeze(-1))
        assert legal.all()


def test_renamed_keys_flow_through_modules_transforms_and_learner():
    from torchrl.collectors import Collector
    from torchrl.envs import Compose, RenameTransform, TransformedEnv

    algos, s, n = ["iql", "sarsa"], TrainSettings(max_episodes=10, repeat=3), 120
    # the default names
    ref_env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[2], seed=4)
    ref = make_pipeline(ref_env, algos, s)
    # "observation" -> "cell", the tracker's "visits" -> "n_visits" and "episode" -> ("stats", "episode"),
    # the Q-values -> "q"
    base = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[2], seed=4)
    configs = resolve_algos(algos, 2)
    tracking = EpisodeTracking.for_env(base, s, in_keys={"observation": "cell"},
                                       out_keys={"visits": "n_visits", "episode": ("stats", "episode")})
    record = torch.tensor([c.backtracking for c in configs])
    bt = Backtracking(2, int(base.problem.max_steps.max()), record)
    env = TransformedEnv(base, Compose(RenameTransform(["observation"], ["cell"]), tracking))
    q = TabularQ.create(configs, base.n_cells, base.n_actions, in_keys=["cell"], out_keys=["q"])
    ex = Exploration(configs, width=base.width, in_keys={
        "action_value": "q", "observation": "cell", "visits": "n_visits", "episode": ("stats", "episode")})
    policy = TensorDictSequential(q, ex)
    assert set(policy.in_keys) >= {"cell", "n_visits", ("stats", "episode")} and "observation" not in policy.in_keys
    learner = TabularLearner(q, configs, base.problem.tables, base.problem.map_index, ex, bt,
                             in_keys={"observation": "cell"})
    for e, p, lrn in ((ref.env, ref.policy, ref.learner), (env, policy, learner)):
        c = Collector(e, p, frames_per_batch=2, total_frames=n, auto_register_policy_transforms=False)
        for td in c:
            lrn.update(td)
        c.shutdown()
    assert "n_visits" in td.keys() and "visits" not in td.keys() and ("stats", "episode") in td.keys(True)
    assert "observation" not in td.keys() and "q" in td.keys()
    assert torch.equal(q.table, ref.q.table)  # renaming changes no number
    assert (q.table != 0).any()
    check_env_specs(env)
    with pytest.raises(KeyError):  # a module left on the default names no longer finds its inputs
        TensorDictSequential(q, StagedExploration(batch=2, width=base.width))(env.reset())
