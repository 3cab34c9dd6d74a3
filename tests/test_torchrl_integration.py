"""The library under stock TorchRL: async workers' chains, per-worker seeds, frame-counted exploration, specs."""

import random

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.collectors.utils import _TrajectoryPool

from iql_torch.rl import Backtracking, GridWorldEnv, make_pipeline
from iql_torch.train import TrainSettings

from helpers import MAZE

SEEDS = (0, 100, 200)


def _worker_env(seed, bw=2, max_steps=7):
    env = GridWorldEnv(MAZE, starts=None, goals=(5, 4), batch_size=[bw], max_steps=max_steps, seed=seed)
    return make_pipeline(env, "iql", TrainSettings(max_episodes=10**6))


def _episodes_per_env(batches):
    """{rng seed: [[(obs, action, next obs), ...] per ended episode]} from each env's data in time order."""
    steps = {}
    for td in batches:
        for e in range(td.shape[0]):
            for t in range(td.shape[1]):
                row = td[e, t]
                steps.setdefault(int(row["rng"][0]), []).append(
                    (int(row["observation"]), int(row["action"]), int(row["next", "observation"]),
                     bool(row["next", "done"])))
    out = {}
    for seed, seq in steps.items():
        cur = []
        for o, a, n, d in seq:
            cur.append((o, a, n))
            if d:
                out.setdefault(seed, []).append(cur)
                cur = []
    return out


def _chains_per_env(chains):
    out, ids = {}, chains["episode_id"]
    starts = torch.cat([torch.tensor([True]), ids[1:] != ids[:-1]]).nonzero().flatten().tolist() + [len(ids)]
    for a, z in zip(starts[:-1], starts[1:]):
        c = chains[a:z]
        seeds = c["rng"][:, 0].unique().tolist()
        assert len(seeds) == 1, f"a chain mixes the envs seeded {seeds}"
        assert c["chain_step"].tolist() == list(range(z - a))
        assert torch.equal(c["next", "observation"][:-1], c["observation"][1:])  # a connected path
        out.setdefault(seeds[0], []).append([(int(o), int(x), int(n)) for o, x, n in zip(
            c["observation"], c["action"], c["next", "observation"])])
    return out


def test_interleaved_workers_chains_are_each_one_envs_episodes():
    """Three workers (one trajectory pool, as a multi-process collector shares), batches of 2, 3 and 5 steps
    yielded in a random order: every chain is exactly one ended episode of one worker's env."""
    pool = _TrajectoryPool()
    collectors = [Collector(_worker_env(s).env, _worker_env(s).policy, frames_per_batch=2 * t, total_frames=-1,
                            auto_register_policy_transforms=False, traj_pool=pool)
                  for s, t in zip(SEEDS, (2, 3, 5))]
    iters = [iter(c) for c in collectors]
    order = random.Random(0).choices(range(3), k=40)
    bt = Backtracking(6, capacity=7)
    batches, parts = [], []
    for w in order:
        td = next(iters[w])
        assert td.shape[0] == 2 and (td["rng"][:, :, 0] // 100 == w).all()
        batches.append(td)
        parts.append(bt(td))
    for c in collectors:
        c.shutdown()
    chains = torch.cat(parts)
    got, want = _chains_per_env(chains), _episodes_per_env(batches)
    assert sorted(got) == sorted(want) == [0, 1, 100, 101, 200, 201]
    assert got == want and sum(map(len, got.values())) > 30
    assert chains["episode_id"].unique().numel() == sum(map(len, got.values()))
    assert set(chains["env_index"].tolist()) == {0, 1}  # the env's index in its worker's batch


def test_one_env_keyed_batches_raise_for_a_real_overlong_episode_only():
    pool = _TrajectoryPool()
    pipes = [_worker_env(s, bw=1, max_steps=7) for s in SEEDS[:2]]
    collectors = [Collector(p.env, p.policy, frames_per_batch=3, total_frames=-1, auto_register_policy_transforms=False,
                            traj_pool=pool) for p in pipes]
    bt = Backtracking(2, capacity=7)
    for i in range(10):  # 10 x 3 steps per worker, episodes of up to 7: fits
        for it in map(iter, collectors):
            bt(next(it))
    small = Backtracking(2, capacity=2)
    with pytest.raises(ValueError, match=r"trajectory \d+ \(env 0 of a 1-env batch from one worker\) is longer "
                                         "than capacity=2"):
        for i in range(10):
            for c in collectors:
                small(next(iter(c)))
    for c in collectors:
        c.shutdown()


def test_a_short_batch_without_trajectory_ids_says_what_it_needs():
    env = GridWorldEnv(MAZE, starts=None, goals=(5, 4), batch_size=[2])
    td = env.rollout(3, break_when_any_done=False)
    with pytest.raises(ValueError, match="track_traj_ids=True"):
        Backtracking(4, capacity=7)(td)


def test_multi_sync_data_overlong_episode_names_the_worker():
    envs = [GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[2], seed=s) for s in (0, 100)]
    td = torch.stack([e.rollout(4, lambda td: td.set("action", torch.zeros(2, dtype=torch.int64)),
                                break_when_any_done=False) for e in envs])  # [W, B_w, T], never done
    with pytest.raises(ValueError, match=r"worker 0's env 0 \(env 0\) is longer than capacity=3"):
        Backtracking(4, capacity=3)(td)


def test_two_workers_batches_in_one_too_small_backtracking_are_refused_not_spliced():
    pool = _TrajectoryPool()
    pipes = [_worker_env(s) for s in SEEDS[:2]]
    collectors = [Collector(p.env, p.policy, frames_per_batch=6, total_frames=-1, auto_register_policy_transforms=False,
                            traj_pool=pool) for p in pipes]
    its = [iter(c) for c in collectors]
    bt = Backtracking(2, capacity=7)  # one worker's envs: the old splicing set-up
    with pytest.raises(ValueError, match=r"continues as trajectory \d+: the batches come from several workers.*"
                                         r"W \* B_w"):
        for _ in range(5):
            for it in its:
                bt(next(it))
    for c in collectors:
        c.shutdown()


@pytest.mark.slow  # three spawned workers import torch and TorchRL: ~30 s on 2 shared cores
def test_multi_async_collector_chains_follow_one_workers_rollout():
    from torchrl.collectors import MultiAsyncCollector

    pipes = [_worker_env(s) for s in SEEDS]
    collector = MultiAsyncCollector([p.env for p in pipes], pipes[0].policy, frames_per_batch=6, total_frames=6 * 30,
                                    num_threads=1, auto_register_policy_transforms=False)
    bt = Backtracking(3 * 2, capacity=7)
    batches, parts = [], []
    try:
        for td in collector:
            batches.append(td.clone())
            parts.append(bt(td))
    finally:
        collector.shutdown()
    got, want = _chains_per_env(torch.cat(parts)), _episodes_per_env(batches)
    assert sorted(got) == [0, 1, 100, 101, 200, 201] and got == want


@pytest.mark.parametrize("batched", ["serial", pytest.param("parallel", marks=pytest.mark.slow)])
def test_batched_envs_seed_every_sub_env_distinctly(batched):
    """TorchRL's seeding chain: worker i of a batch seeded s gets s + i * B (GridWorldEnv.set_seed returns s + B)."""
    from torchrl.envs import ParallelEnv, SerialEnv

    cls = SerialEnv if batched == "serial" else ParallelEnv
    env = cls(2, _make_three, **({} if batched == "serial" else {"mp_start_method": "spawn"}))
    try:
        assert env.set_seed(7) == 13
        td = env.rollout(6, break_when_any_done=False)
    finally:
        env.close()
    assert td["rng"][..., 0, 0].tolist() == [[7, 8, 9], [10, 11, 12]]
    assert not torch.equal(td[0]["observation"], td[1]["observation"])  # the workers' random starts differ


def _make_three():
    from torchrl.envs import TransformedEnv

    from iql_torch.rl import Bookkeeping

    return TransformedEnv(GridWorldEnv(MAZE, starts=None, goals=(5, 4), batch_size=[3]), Bookkeeping())  # "rng" too


def test_frame_epsilon_continues_across_a_collector_reseed():
    """The schedule counts the policy's own exploring calls: collector.set_seed() mid-run (which restarts every
    env's step counter) leaves epsilon where it was."""
    from iql_torch.rl import FrameEpsilon

    env = GridWorldEnv(MAZE, starts=None, goals=(5, 4), batch_size=[2], seed=0)
    explore = FrameEpsilon(1.0, 0.05, decay_steps=20, batch=2, width=env.width)
    pipe = make_pipeline(env, "cql", TrainSettings(max_episodes=10**6), exploration=explore)
    collector = Collector(pipe.env, pipe.policy, frames_per_batch=2 * 5, total_frames=-1,
                          auto_register_policy_transforms=False)
    explore.frames = 0  # the collector's set-up may call the policy once
    it = iter(collector)
    try:
        for _ in range(3):
            td = next(it)
        assert explore.frames == 15 and td["rng"][:, -1, 1].tolist() == [14, 14]
        assert explore.epsilon(td[:, -1]).tolist() == pytest.approx([1 - 0.95 * 15 / 20] * 2)
        collector.set_seed(123)
        td = next(it)
    finally:
        collector.shutdown()
    assert td["rng"][:, -1].tolist() == [[123, 4], [124, 4]]  # the envs' counters restarted ...
    assert explore.frames == 20 and explore.epsilon(td[:, -1]).tolist() == pytest.approx([0.05, 0.05])  # ... not it


def test_unseeded_envs_and_sub_envs_draw_distinct_streams(monkeypatch):
    import itertools

    from torchrl.envs import SerialEnv

    import iql_torch.rl.env as env_mod

    a, b = (GridWorldEnv(MAZE, starts=None, goals=(5, 4), batch_size=[3]) for _ in range(2))
    sa, sb = a.state.rng_seed, b.state.rng_seed
    assert torch.equal(sa, sa[0] + torch.arange(3)) and torch.equal(sb, sb[0] + torch.arange(3))
    assert sa[0] != sb[0]
    assert not torch.equal(a.rollout(8, break_when_any_done=False)["observation"],
                           b.rollout(8, break_when_any_done=False)["observation"])
    serial = SerialEnv(2, _make_three)
    seeds = serial.rollout(2, break_when_any_done=False)["rng"][..., 0, 0]  # no set_seed anywhere
    serial.close()
    assert seeds.unique().numel() == 6
    # reproducible: the same torch seed and order of construction give the same bases
    bases = []
    for _ in range(2):
        monkeypatch.setattr(env_mod, "_BUILT_UNSEEDED", itertools.count())
        torch.manual_seed(5)
        bases.append([int(GridWorldEnv(MAZE, goals=(5, 4)).state.rng_seed[0]) for _ in range(2)])
    assert bases[0] == bases[1] and bases[0][0] != bases[0][1]
    torch.manual_seed(6)
    monkeypatch.setattr(env_mod, "_BUILT_UNSEEDED", itertools.count())
    assert int(GridWorldEnv(MAZE, goals=(5, 4)).state.rng_seed[0]) != bases[0][0]


def _seed_in_child(blob, queue):
    import pickle

    queue.put(pickle.loads(blob).state.rng_seed.tolist())


def test_an_unseeded_env_sent_to_two_processes_gets_two_streams():
    """What a collector does with one env instance given for two workers: each unpickled copy redraws;
    a seeded env keeps its seeds."""
    import multiprocessing
    import pickle

    ctx = multiprocessing.get_context("fork")
    unseeded = GridWorldEnv(MAZE, starts=None, goals=(5, 4), batch_size=[2])
    seeded = GridWorldEnv(MAZE, starts=None, goals=(5, 4), batch_size=[2], seed=40)
    got = {}
    for name, env in (("unseeded", unseeded), ("seeded", seeded)):
        blob, queue = pickle.dumps(env), ctx.Queue()
        procs = [ctx.Process(target=_seed_in_child, args=(blob, queue)) for _ in range(2)]
        for p in procs:
            p.start()
        got[name] = sorted(queue.get(timeout=60) for _ in procs)
        for p in procs:
            p.join(timeout=60)
    (s0, s1) = got["unseeded"]
    assert s0[1] == s0[0] + 1 and s1[1] == s1[0] + 1 and s0[0] != s1[0]
    assert unseeded.state.rng_seed.tolist() not in got["unseeded"]
    assert got["seeded"] == [[40, 41], [40, 41]]
    assert pickle.loads(pickle.dumps(unseeded)).state.rng_seed.tolist() == unseeded.state.rng_seed.tolist()


def test_an_action_shaped_by_the_batched_spec_is_refused_naming_the_unbatched_spec():
    from torchrl.modules import QValueActor as StockQValueActor

    env = GridWorldEnv(MAZE, starts=None, goals=(5, 4), batch_size=[3], seed=0)
    assert env.action_spec_unbatched.shape == () and env.action_spec_unbatched.space.n == 8
    net = torch.nn.Sequential(torch.nn.Embedding(env.n_cells, 8), torch.nn.Linear(8, 8))
    td = StockQValueActor(net, in_keys=["observation"], spec=env.action_spec_unbatched)(env.reset())
    assert td["action"].shape == (3,) and env.step(td)["next", "observation"].shape == (3,)  # the one line works
    bad = env.reset().set("action", torch.zeros(3, 3, dtype=torch.int64))  # what a [B]-as-action-dim module emits
    with pytest.raises(ValueError, match=r"'action' must have shape \(3,\) or \(3, 1\).*got \(3, 3\).*"
                                         r"spec=env.action_spec_unbatched"):
        env.step(bad)


class MyQNet(torch.nn.Module):
    """A user's Q-network over the flat cell and the goal's (x, y)."""

    def __init__(self, n_cells=64, width=8):
        super().__init__()
        self.width = width
        self.cell = torch.nn.Embedding(n_cells, 16)
        self.goal = torch.nn.Embedding(n_cells, 16)
        self.head = torch.nn.Linear(16, 8)

    def forward(self, observation, goal):
        return self.head(torch.relu(self.cell(observation) + self.goal(goal[..., 1] * self.width + goal[..., 0])))


def _my_module():
    from tensordict.nn import TensorDictModule

    return TensorDictModule(MyQNet(), in_keys=["observation", "goal"], out_keys=["action_value"])


def _tiny_neural(**kw):
    from iql_torch.rl import NeuralSettings

    return NeuralSettings.from_options({**dict(frames=128, envs=4, frames_per_batch=32, n_eval=4, eval_every=64,
                                               batch_size=8, algo="dqn", seed=3), **kw})


def test_train_neural_trains_a_user_module_and_records_its_name(tmp_path):
    import json

    from iql_torch.rl import train_neural

    torch.manual_seed(0)
    mine = _my_module()
    before = {k: v.clone() for k, v in mine.state_dict().items()}
    r = train_neural(_tiny_neural(), tmp_path / "a", q_module=mine)
    saved = json.loads((tmp_path / "a" / "results.json").read_text())
    assert saved["settings"]["net"] == r.settings["net"] == {"kind": "MyQNet"} and r.updates > 0
    assert any(not torch.equal(before[k], v) for k, v in mine.state_dict().items())  # trained in place
    # an interrupted run resumes with the same module class, to the bit
    torch.manual_seed(0)
    train_neural(_tiny_neural(), tmp_path / "b", q_module=_my_module(), stop_after=64)
    other = _my_module()  # fresh weights: the checkpoint's replace them
    b = train_neural(_tiny_neural(), tmp_path / "b", q_module=other, resume=True)
    assert b.to_json()["curve"] == r.to_json()["curve"] and b.updates == r.updates  # (nan gaps as None)
    assert all(torch.equal(v, other.state_dict()[k]) for k, v in mine.state_dict().items())
    with pytest.raises(ValueError, match=r"trained with \{'q_module': 'MyQNet'.*pass the same q_module"):
        train_neural(_tiny_neural(), tmp_path / "b", resume=True)  # the built-in net instead


def test_train_neural_takes_a_user_loss_module_and_refuses_what_is_not_one():
    from torchrl.modules import QValueActor as StockQValueActor
    from torchrl.objectives import DQNLoss

    from iql_torch.rl import train_neural

    mine = _my_module()
    loss = DQNLoss(StockQValueActor(mine, spec=GridWorldEnv(MAZE, goals=(5, 4)).action_spec_unbatched),
                   action_space="categorical", delay_value=True)
    loss.make_value_estimator(gamma=0.9)
    r = train_neural(_tiny_neural(target_update=0.1), q_module=mine, loss_module=loss)
    assert r.settings["net"] == {"kind": "MyQNet"} and r.settings["loss"] == "DQNLoss" and r.updates > 0
    with pytest.raises(TypeError, match="q_module must be a TensorDictModule writing 'action_value', got MyQNet"):
        train_neural(_tiny_neural(), q_module=MyQNet())
    with pytest.raises(TypeError, match="loss_module must be a TorchRL LossModule, got Linear"):
        train_neural(_tiny_neural(), q_module=mine, loss_module=torch.nn.Linear(2, 2))


def test_the_fixed_goal_task_runs_every_episode_to_its_goal(tmp_path):
    from iql_torch.rl import NeuralSettings, train_neural
    from iql_torch.rl.tasks import fixed_goal_pairs, load_grid
    from iql_torch.train import Evaluation, MapTask

    grid = load_grid("empty-8-8")
    pairs = fixed_goal_pairs(NeuralSettings(task=MapTask(goal=(7, 7)), evaluation=Evaluation(n_eval=100)),
                             grid)  # fewer starts than n_eval: all 63
    assert pairs.shape == (63, 2, 2) and (pairs[:, 1] == torch.tensor([7, 7])).all()
    assert len({tuple(p) for p in pairs[:, 0].tolist()}) == 63 and [7, 7] not in pairs[:, 0].tolist()
    assert fixed_goal_pairs(NeuralSettings(task=MapTask(goal=(7, 7), start=(0, 3))), grid).tolist() == [
        [[0, 3], [7, 7]]]
    with pytest.raises(ValueError, match=r"goal \(8, 0\) is not a free cell of empty-8-8"):
        fixed_goal_pairs(NeuralSettings(task=MapTask(goal=(8, 0))), grid)
    for kw in (dict(goal=(7, 7)), dict(goal=(7, 7), start=(0, 3))):
        r = train_neural(_tiny_neural(**kw), tmp_path / str(len(kw)))
        ck = torch.load(tmp_path / str(len(kw)) / "checkpoint.pt", weights_only=True)
        assert (ck["env_state"]["goal"] == 63).all() and r.settings["task"]["goal"] == (7, 7)
        starts = ck["env_state"]["episode_start"]
        assert (starts == 24).all() if "start" in kw else starts.unique().numel() > 1


@pytest.mark.slow  # about 30 s on 2 shared cores
def test_the_fixed_goal_task_learns_empty_8_8s_optimal_paths():
    from iql_torch.rl import NeuralSettings, train_neural
    from iql_torch.train import DQN, Collection, Evaluation, Exploration, MapTask, MLPNet

    r = train_neural(NeuralSettings(task=MapTask(goal=(7, 7)), net=MLPNet(hidden=(64,)),
                                    algo=DQN(lr=3e-3, updates_per_batch=8), exploration=Exploration(mode="egreedy"),
                                    collection=Collection(frames=12288, num_envs=8, frames_per_batch=64),
                                    evaluation=Evaluation(n_eval=16, every=4096)))
    assert r.final_success == 1.0 and r.final_gap == 0.0  # 16 starts, each on an octile-shortest path


def test_prioritized_replay_sets_the_sampled_transitions_priorities_to_their_td_errors():
    from tensordict.nn import TensorDictModule

    from iql_torch.rl import NeuralLearner

    env = GridWorldEnv(MAZE, starts=None, goals=(5, 4), batch_size=[4], seed=0)
    torch.manual_seed(0)
    legal = lambda td: td.set("action", torch.multinomial(td["action_mask"].float(), 1).squeeze(-1))  # noqa: E731
    chains = env.rollout(12, legal, break_when_any_done=False).reshape(-1)  # legal moves, as exploration makes
    chains["episode_id"], chains["chain_step"] = torch.arange(48), torch.zeros(48, dtype=torch.int64)
    net = TensorDictModule(MyQNet(env.n_cells, env.width), in_keys=["observation", "goal"], out_keys=["action_value"])
    ln = NeuralLearner(net, algo="dqn", gamma=0.9, batch_size=16, capacity=64,
                       prioritized=(1.0, 0.5), seed=0)
    ln.extend(chains)
    sampler = ln.buffer.sampler
    assert torch.equal(sampler.priorities[:48], torch.ones(48, dtype=torch.float64))  # new items: the max, 1
    seen, sample = {}, ln.buffer.sample
    ln.buffer.sample = lambda **kw: seen.setdefault("out", sample(**kw))
    ln.update()
    batch, info = seen["out"]
    assert (batch["priority_weight"] > 0).all() and (batch["priority_weight"] <= 1).all()
    want = batch["td_error"].detach().reshape(-1).double() + 1e-8  # alpha 1: p = |td| + eps
    assert torch.allclose(sampler.priorities[info["index"]], want)
    untouched = torch.ones(64, dtype=torch.bool)
    untouched[info["index"]] = False
    assert (sampler.priorities[:48][untouched[:48]] == 1).all() and not torch.allclose(want, torch.ones_like(want))


def test_train_neural_with_prioritized_replay_resumes_exactly(tmp_path):
    from iql_torch.rl import train_neural

    s = _tiny_neural(prioritized=True, priority_alpha=0.7, priority_beta=0.5)
    a = train_neural(s, tmp_path / "a")
    train_neural(s, tmp_path / "b", stop_after=64)
    b = train_neural(s, tmp_path / "b", resume=True)
    assert a.to_json()["curve"] == b.to_json()["curve"] and a.updates == b.updates > 0
    ka, kb = (torch.load(tmp_path / x / "checkpoint.pt", weights_only=True) for x in "ab")
    pa = ka["learner"]["buffer"]["_sampler"]["priority"]
    assert torch.equal(pa, kb["learner"]["buffer"]["_sampler"]["priority"])
    assert pa[:128].unique().numel() > 2  # updated from the TD errors, not the initial 1s


@pytest.mark.parametrize("b", [1, 7, 64])
def test_the_observation_spec_is_the_observations_and_stock_cat_tensors_gives_a_clean_input(b):
    from torchrl.envs import CatTensors, TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from iql_torch.rl import Bookkeeping, EpisodeTracking

    env = GridWorldEnv(MAZE, starts=None, goals=(5, 4), batch_size=[b], slip_prob=0.2, seed=1)
    check_env_specs(env)
    assert set(env.observation_spec.keys(True, True)) == {"observation", "position", "goal", "action_mask"}
    # the (x, y) observations (the flat cell is a [B] index: an embedding's input), concatenated by the stock transform
    keys = [k for k, spec in env.observation_spec.items() if spec.shape[-1:] == (2,)]
    assert keys == ["position", "goal"]
    cat = TransformedEnv(env, CatTensors(in_keys=keys, out_key="x", del_keys=False))
    check_env_specs(cat)
    td = cat.rollout(5, break_when_any_done=False)
    assert td["x"].shape == (b, 5, 4) and "rng" not in td.keys() and "moved" not in td.keys()
    assert torch.equal(td["x"], torch.cat([td["goal"], td["position"]], -1))  # (CatTensors sorts its keys)
    # the book-keeping, published by a transform, follows the env's state
    for t in (Bookkeeping(), EpisodeTracking.for_env(env)):
        kept = TransformedEnv(GridWorldEnv(MAZE, starts=None, goals=(5, 4), batch_size=[b], slip_prob=0.2, seed=1), t)
        r = kept.rollout(5, break_when_any_done=False)
        check_env_specs(kept)
        assert r["next", "rng"][..., 0].eq(1 + torch.arange(b).unsqueeze(-1)).all()
        assert r["next", "rng"][:, :, 1].tolist() == [[1, 2, 3, 4, 5]] * b
        step = (r["next", "position"] - r["position"]).abs().sum(-1)
        assert torch.equal(r["next", "moved"] > 1.2, step == 2) and torch.equal(r["next", "moved"] == 0, step == 0)
