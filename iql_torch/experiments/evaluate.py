"""Judge a map-conditioned policy against the exact planner (``iql-torch evaluate``).

:func:`evaluate_policy` plays one greedy episode per env of a
:class:`~iql_torch.rl.MapPoolEnv` (freshly drawn random maps, or the rows of map files)
and compares each path with the planner's optimum
(:func:`~iql_torch.world.row_path_lengths`, the env's move rules). The result
follows bench-maps' layout: ``rows`` (one record per episode) and ``overall``
(``success_rate`` and ``mean_gap`` as fractions, the gap ``octile / optimum - 1`` over
the successful rows, ``mean_steps`` and ``worst_steps`` over them too).
:func:`save_policy` / :func:`load_policy` store any net ``train-neural`` trains (a
:class:`~iql_torch.rl.ConvQ`, :class:`~iql_torch.rl.VINQ`, :class:`~iql_torch.rl.GoalMLP`
or :class:`~iql_torch.rl.OneHotQ`) as a tagged file of plain tensors (read with
``torch.load(weights_only=True)``); :func:`load_policy` reads a ``train-neural``
checkpoint's net too. The conv and VIN nets read the map, so they play any map; a
goal-conditioned MLP or one-hot net knows one map only (its coordinates scaled by that
map's size, or a table of its cells) and plays maps of that size only
(:func:`policy_map_size`).

Example:
    >>> from iql_torch.rl import VINQ
    >>> res = evaluate_policy(VINQ.planner(8, k=40), "random:8x8:0.2", episodes=4, seed=0)
    >>> res["overall"]["success_rate"], res["overall"]["mean_gap"]
    (1.0, 0.0)
"""

from __future__ import annotations

import io
import math
import time
from pathlib import Path

import torch
from torch import nn

from iql_torch.core.files import FileRefused, write_atomic
from iql_torch.rl import NEURAL_CHECKPOINT_FORMAT, POLICY_FORMAT, ConvQ, DilatedConvQ, GoalMLP, GPPNQ, MapPoolEnv, \
    NeuralSettings, OneHotQ, VINQ, check_net_config, check_weights, make_net, path_gaps, read_net_file
from iql_torch.train import TrainSettings, check_bytes, check_work, train_tabular
from iql_torch.world import GridProblem, MapFilePool, load_map, load_shipped, parse_pool, path_length, \
    row_path_lengths

from .bench_maps import resolve_bench_inputs
from .outputs import environment_info
from .run import algo_configs

__all__ = ["POLICY_FORMAT", "save_policy", "load_policy", "policy_map_size", "scenario_pool", "tabular_yardstick", "evaluate_policy",
           "check_evaluation", "format_evaluation", "LENGTH_EDGES", "success_by_length", "length_table"]

_NETS = {"conv": ConvQ, "vin": VINQ, "gppn": GPPNQ, "dilated": DilatedConvQ, "mlp": GoalMLP, "onehot": OneHotQ}

#: the library's nets: their forward is a function of its inputs (no random draws, no state)
_DETERMINISTIC = (ConvQ, VINQ, GPPNQ, DilatedConvQ, GoalMLP, OneHotQ)
#: the env keys the cell fixes (with the env's map and goal): a policy reading only these is a function of the cell
_CELL_KEYS = {"map", "position", "goal", "observation", "action_mask"}


def _reads_cells_only(policy) -> bool:
    """Whether ``policy`` is one of the library's nets (deterministic forwards) reading only
    :data:`_CELL_KEYS`: its greedy path is then a function of the cell, and a cell visited again
    means a loop. Any other module (one that draws random numbers, keeps a state...) is
    stepped to its step cap."""
    keys = getattr(policy, "in_keys", None)
    return isinstance(policy, _DETERMINISTIC) and isinstance(keys, (list, tuple)) and bool(keys) and \
        all(isinstance(k, str) and k in _CELL_KEYS for k in keys)


def check_evaluation(policy, pool, episodes: int, max_steps: int | None = None) -> int:
    """Refuse an evaluation whose envs or forwards would exceed the memory or work limit, before any env is built.

    The envs: ``episodes`` x the pool's map cells (move tables and map channels); the work:
    ``episodes`` x the steps of a typical episode x one forward of the policy (a map-reading
    net: its parameters, and a VIN's ``k`` passes, or the cap of its converging ones, at every cell), plus the
    planner's optimum
    per episode. A typical episode is ``2 * (H + W)`` steps, or ``max_steps`` (default
    ``4 * H * W``) if fewer: a greedy path that reaches its goal is rarely longer, and one that
    loops ends at its first revisit (not an upper bound, then: the step cap in every episode
    would refuse ordinary evaluations). One line naming ``--episodes`` or ``--pool``
    (:func:`~iql_torch.train.check_bytes`, :func:`~iql_torch.train.check_work`). Returns the
    work estimate in operations.

    Example:
        >>> from iql_torch.rl import ConvQ
        >>> check_evaluation(ConvQ(8, channels=(4,)), parse_pool("random:8x8:0.1"), 4) > 0
        True
        >>> check_evaluation(ConvQ(8, channels=(4,)), parse_pool("random:4000x4000:0.2"), 2)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.train.limits.WorkLimitError: --pool: 2 episodes x about 16000 steps on 4000x4000 maps ...
    """
    cells, n_actions = pool.height * pool.width, pool.n_actions
    cap = int(max_steps) if max_steps is not None else 4 * cells
    steps = min(cap, 2 * (pool.height + pool.width))
    option = "--episodes" if episodes >= cells else "--pool"
    per_env = 512 + 10 * cells * n_actions + 6 * cells  # state, move tables, map channels
    check_bytes(option, episodes * per_env, f"{episodes} envs on {pool.height}x{pool.width} maps of {per_env} bytes "
                f"each", "--episodes or the pool's map size")
    params = sum(t.numel() for t in policy.parameters()) if isinstance(policy, nn.Module) else 1
    if isinstance(policy, OneHotQ):
        fwd = n_actions  # a table look-up
    elif isinstance(policy, GoalMLP):
        fwd = params
    else:  # a map-reading net: its weights at every cell, a VIN's value-iteration passes again each
        net = getattr(policy, "module", policy)
        k = getattr(net, "k", 0)
        if getattr(net, "tol", None) is not None:  # passes until the values converge: at most its cap
            k = net.max_k or 4 * (pool.height + pool.width)
        fwd = cells * (params + (k if isinstance(k, int) else 0) * 18 * n_actions)
    return check_work(option, episodes * (steps * fwd + 16 * cells * n_actions),
                      f"{episodes} episodes x about {steps} steps on {pool.height}x{pool.width} maps x {fwd} "
                      f"multiply-adds a forward", "--episodes, --max-steps, the pool's map size or the net's")


def _kind_and_config(net) -> tuple[str, dict]:
    """A net's kind (a key of ``_NETS``) and its constructor keywords (``net.config``; built for MLP / one-hot nets)."""
    kind = next((k for k, c in _NETS.items() if type(net) is c), None)
    if kind is None:
        raise TypeError(f"save_policy: net must be a ConvQ, VINQ, GPPNQ, DilatedConvQ, GoalMLP or OneHotQ, got "
                        f"{type(net).__name__}")
    if kind not in ("mlp", "onehot"):
        return kind, dict(net.config)
    m = net.module
    if kind == "onehot":
        return kind, {"n_cells": m.n_cells, "n_actions": int(m.weight.shape[1]), "goal_width": m.goal_width,
                      "bias": m.bias is not None}
    if not all(isinstance(layer, (nn.Linear, nn.ReLU)) for layer in m.mlp):
        raise TypeError("save_policy: a GoalMLP is saved with ReLU activations only")
    lin = [layer for layer in m.mlp if isinstance(layer, nn.Linear)]
    h, w = policy_map_size(net)
    return kind, {"height": h, "width": w, "n_actions": lin[-1].out_features,
                  "hidden": [layer.out_features for layer in lin[:-1]], "scale": m.scale}


def policy_map_size(net) -> "tuple[int, int] | None":
    """``(height, width)`` of the maps a net can play, or None for the map-reading conv and VIN nets.

    A :class:`~iql_torch.rl.GoalMLP` scales coordinates by its training map's size and a
    goal-conditioned :class:`~iql_torch.rl.OneHotQ` is a table over that map's cells, so
    each plays maps of that size only (:func:`evaluate_policy` refuses others).

    Example:
        >>> policy_map_size(OneHotQ(6 * 4, 8, goal_width=4)), policy_map_size(GoalMLP(5, 7, 8, hidden=(4,)))
        ((6, 4), (5, 7))
        >>> policy_map_size(ConvQ(8)) is None
        True
    """
    config = getattr(net, "config", None)
    if isinstance(net, GoalMLP):
        if isinstance(config, dict) and "height" in config:
            return int(config["height"]), int(config["width"])
        ext = net.module.extent.tolist()  # [max(W - 1, 1), max(H - 1, 1)]
        return int(ext[1]) + 1, int(ext[0]) + 1
    if isinstance(net, OneHotQ):
        m = net.module
        return (m.n_cells // m.goal_width, m.goal_width) if m.goal_width else (m.n_cells, 1)
    return None


def save_policy(net, path) -> Path:
    """Write ``net`` (a :class:`~iql_torch.rl.ConvQ`, :class:`~iql_torch.rl.VINQ`,
    :class:`~iql_torch.rl.GoalMLP` or :class:`~iql_torch.rl.OneHotQ`) to ``path`` atomically.

    The file holds a dict of plain data: ``format`` (:data:`POLICY_FORMAT`), ``net``
    (``"conv"`` / ``"vin"`` / ``"mlp"`` / ``"onehot"``), ``config`` (the constructor
    keywords; an MLP's include its map's ``height`` and ``width``), ``in_keys``,
    ``out_keys`` and the ``state_dict`` (CPU tensors). Returns the path.

    Example:
        >>> import tempfile
        >>> p = save_policy(VINQ(8, k=3), Path(tempfile.mkdtemp()) / "vin.pt")
        >>> type(load_policy(p)).__name__, load_policy(p).config["k"]
        ('VINQ', 3)
        >>> q = save_policy(OneHotQ(16, 8, goal_width=4), Path(tempfile.mkdtemp()) / "onehot.pt")
        >>> load_policy(q).config
        {'n_cells': 16, 'n_actions': 8, 'goal_width': 4, 'bias': False}
    """
    kind, config = _kind_and_config(net)
    buf = io.BytesIO()
    torch.save({"format": POLICY_FORMAT, "net": kind, "config": config, "in_keys": list(net.in_keys),
                "out_keys": list(net.out_keys),
                "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()}}, buf)
    return write_atomic(path, buf.getvalue())


def load_policy(path, device=None):
    """The network :func:`save_policy` wrote to ``path``, or a ``train-neural`` checkpoint's (in eval mode, on ``device``).

    Both are plain data read with ``torch.load(weights_only=True)``
    (:func:`~iql_torch.rl.read_net_file`: nothing in the file runs); a ``train-neural``
    checkpoint's net (``OUT/checkpoint.pt``: a ``conv`` / ``vin`` run on a pool, or an
    ``mlp`` / ``onehot`` run on one map, whose map is read again for its size) is rebuilt
    from its saved settings. The net's ``config`` holds its constructor keywords. The net's config is checked against
    :data:`~iql_torch.rl.netfiles.NET_LIMITS` before the net is built, its weights for
    shape and finite values.

    Raises a ``ValueError`` naming the file for anything but a policy file of this format
    (or a checkpoint), and for a file that needs arbitrary unpickling (refused, never run).

    Example:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "x.pt"
        >>> _ = p.write_bytes(b"not a policy")
        >>> load_policy(p)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.core.files.FileRefused: .../x.pt: not a readable policy file (...)
    """
    path = Path(path)
    obj = read_net_file(path, "policy file")
    if obj["format"] == NEURAL_CHECKPOINT_FORMAT:
        return _net_of_checkpoint(obj, path, device)
    kind = obj.get("net")
    if kind not in _NETS:
        raise FileRefused(f"{path}: unknown net {kind!r} (known: {sorted(_NETS)})")
    config = check_net_config(kind, obj.get("config"), path)
    keys = {k: obj.get(k) for k in ("in_keys", "out_keys")}
    for k, v in keys.items():
        if not isinstance(v, list) or not all(isinstance(x, (str, tuple, list)) for x in v):
            raise FileRefused(f"{path}: a {kind} policy file whose {k} is {v!r}, not a list of keys")
    weights = check_weights(obj.get("state_dict"), path, f"{kind} net weights")
    if kind == "onehot":  # the table's size from the config must be the weights' before it is allocated
        n, w, a = config["n_cells"], config.get("goal_width"), config["n_actions"]
        want = [n * n if w is not None else n, a]
        got = list(weights["module.weight"].shape) if "module.weight" in weights else None
        if got != want:
            raise FileRefused(f"{path}: a broken onehot policy file (its config asks for a {want} table, its "
                              f"weights hold {got})")
    try:
        net = _NETS[kind](**config, **keys)
        net.load_state_dict(weights)
    except (KeyError, TypeError, RuntimeError, ValueError) as e:
        first = " ".join(x.strip() for x in str(e).strip().splitlines()[:2])
        raise FileRefused(f"{path}: a broken {kind} policy file ({type(e).__name__}: {first})") from None
    if kind in ("mlp", "onehot"):
        net.config = config
    return net.to(device).eval() if device is not None else net.eval()


def _net_of_checkpoint(obj: dict, path: Path, device=None):
    """The online net of a ``train-neural`` checkpoint, rebuilt from its settings."""
    saved = obj.get("settings")
    if not isinstance(saved, dict):
        raise FileRefused(f"{path}: an invalid or tampered train-neural checkpoint: "
                          f"{'no settings in it' if saved is None else 'its settings are not a dict'}")
    try:
        settings = NeuralSettings.from_record(saved)
    except (TypeError, ValueError) as e:
        raise FileRefused(f"{path}: an invalid or tampered train-neural checkpoint: its settings: {e}") from None
    net, n_actions = settings.net, settings.collection.n_actions
    weights = check_weights(obj.get("net"), path, f"{net.kind} net weights")
    if not net.on_pool:  # one map's net: its size from the map it trained on
        height, width = _map_size(settings.task.map, path)
        if net.kind == "onehot":
            want = [(height * width) ** 2, n_actions]
            got = list(weights["module.weight"].shape) if "module.weight" in weights else None
            if got != want:
                raise FileRefused(f"{path}: its onehot net weights hold a {got} table, not the {want} of its map "
                                  f"{settings.task.map} ({width} wide, {height} high)")
        else:
            check_net_config("mlp", {"n_actions": n_actions, "hidden": list(net.hidden)}, path)
        q = make_net(settings, height, width)
    else:
        sizes = {"channels": list(net.channels)} if net.kind in ("conv", "dilated") else {"k": net.k,
                                                                                           "hidden": net.hidden}
        check_net_config(net.kind, {"n_actions": n_actions, **sizes}, path)  # before any allocation
        q = make_net(settings, 1, 1)  # conv and vin nets are fully convolutional: no map size in their weights
    try:
        q.load_state_dict(weights)
    except (KeyError, TypeError, RuntimeError) as e:
        first = " ".join(x.strip() for x in str(e).strip().splitlines()[:2])
        raise FileRefused(f"{path}: its {net.kind} net weights do not fit its settings ({first})") from None
    if not net.on_pool:
        q.config = _kind_and_config(q)[1]
    return q.to(device).eval() if device is not None else q.eval()


def _map_size(name: str, path: Path) -> tuple[int, int]:
    """``(height, width)`` of a checkpoint's training map (a ``.map`` file or a shipped name), else FileRefused."""
    try:
        p = Path(name)
        grid = load_map(p) if p.suffix == ".map" and p.is_file() else load_shipped(name)[0]
    except (OSError, ValueError) as e:
        raise FileRefused(f"{path}: its net was trained on the map {name!r}, which cannot be read here ({e}); its "
                          f"size fixes the net's") from None
    return grid.height, grid.width


def scenario_pool(map_spec=None, scen=None, rows: int | None = None, *, n_actions: int = 8,
                  corner_cutting: bool = False) -> MapFilePool:
    """A :class:`~iql_torch.world.MapFilePool` that plays the first ``rows`` rows of a scenario
    file once each (``pick="seed"``: env b seeded b plays row b); the map and scenarios are
    found as bench-maps finds them (:func:`~iql_torch.experiments.resolve_bench_inputs`).
    Rows whose start is the goal are left out.

    Example:
        >>> pool = scenario_pool("empty-8-8", rows=4)
        >>> pool.names, pool.rows.shape[0], pool.pick
        (('empty-8-8',), 4, 'seed')
    """
    if rows is not None and (isinstance(rows, bool) or not isinstance(rows, int) or rows < 1):
        raise ValueError(f"rows must be an int >= 1, got {rows!r}")
    grid_map, scenarios, _, scen_source = resolve_bench_inputs(map_spec, scen)
    if rows is not None and rows > len(scenarios):
        raise ValueError(f"--rows {rows} is more than the {len(scenarios)} rows of {scen_source}")
    chosen = [s for s in scenarios[:rows] if s.start != s.goal]
    if not chosen:
        raise ValueError(f"{scen_source}: no row with its start apart from its goal")
    return MapFilePool.from_maps([grid_map], [chosen], n_actions=n_actions, corner_cutting=corner_cutting, pick="seed")


def _gap(octile: float, optimum: float) -> float:
    """The gap rule of :func:`iql_torch.rl.path_gaps` (the one implementation) for one path of length ``octile``."""
    return float(path_gaps([octile], [0], [optimum])[1][0])


def tabular_yardstick(obstacles, starts, goals, optimum, *, episodes: int = 3000, seed: int = 0,
                      reward="octile", max_steps=None, n_actions: int = 8, corner_cutting: bool = False) -> list[dict]:
    """Tabular IQL trained on each row's own map, start and goal: its greedy path vs ``optimum``.

    All rows train as one batch (:func:`~iql_torch.train.train_tabular`, row i seeded
    ``seed + i``, the reproduction's hyperparameters); ``obstacles`` bool [N, H, W],
    ``starts`` / ``goals`` N (x, y) cells, ``optimum`` N lengths. Returns per row
    ``reached``, ``octile``, ``gap`` (None when not reached) and ``episodes`` (trained).

    Example:
        >>> obs = torch.zeros(2, 4, 4, dtype=torch.bool)
        >>> rows = tabular_yardstick(obs, [(0, 0), (3, 0)], [(3, 3), (0, 3)], [3 * 2 ** 0.5] * 2, episodes=300)
        >>> [(r["reached"], r["gap"]) for r in rows]
        [(True, 0.0), (True, 0.0)]
    """
    problem = GridProblem.build(obstacles, starts=[tuple(s) for s in starts], goals=[tuple(g) for g in goals],
                                reward=reward, max_steps=max_steps, n_actions=n_actions, corner_cutting=corner_cutting)
    n = problem.batch
    res = train_tabular(problem, algo_configs(["iql"] * n), TrainSettings(max_episodes=episodes),
                        seed=[seed + i for i in range(n)])
    g, m = res.greedy, res.metrics
    out = []
    for k in range(n):
        ok = bool(g.reached[k])
        octile = float(path_length(g.path(k, problem.width))) if ok else None
        out.append({"reached": ok, "octile": octile, "gap": _gap(octile, optimum[k]) if ok else None,
                    "episodes": int(m["episodes"][k])})
    return out


@torch.no_grad()
def evaluate_policy(policy, pool, episodes: int | None = None, seed: int = 0, *, max_steps: int | None = None,
                    reward="octile", device=None, value_key="action_value", tabular_episodes: int | None = None) -> dict:
    """One greedy episode per env on a map pool; per-row and overall numbers against the planner.

    Args:
        policy: a module that reads the env's keys (``"map"``, ``"position"``, ...) and
            writes ``value_key`` [B, A]; the action is the best legal one (lowest index on
            ties). Each step it sees the envs still running only (B shrinks as they finish).
            An MLP or one-hot net plays maps of its training map's size only
            (:func:`policy_map_size`; a ValueError names both sizes).
        pool: a map pool or a :func:`~iql_torch.world.parse_pool` spec. A
            :class:`~iql_torch.world.MapFilePool` with ``pick="seed"`` plays each of its
            rows once (``episodes`` defaults to their number, ``seed`` to 0: env b plays
            row ``seed + b``).
        episodes: the number of envs, one episode each (env b seeded ``seed + b``).
        max_steps, reward, device: the env's (``max_steps`` default ``4 * H * W``).
        tabular_episodes: also train a tabular IQL on each row's own map for
            up to this many episodes (:func:`tabular_yardstick`) and report it beside the
            policy (``rows[i]["tabular"]``, ``overall["tabular"]``); None: skip.

    Returns a JSON-ready dict: ``format``, ``settings``, ``rows`` (``row``, ``map``,
    ``start``, ``goal``, ``seed``, ``optimum``, ``reached``, ``steps``, ``moves``,
    ``octile``, ``gap``; unreached rows have None for the last four but ``steps``) and
    ``overall`` (``rows``, ``successes``, ``success_rate``, ``mean_gap``, ``optimal_rows``,
    ``mean_steps``, ``worst_steps``, ``total_s``), and ``environment`` (versions, as bench-maps').

    Example:
        >>> from iql_torch.rl import ConvQ
        >>> res = evaluate_policy(ConvQ(8, channels=(4,)), "random:6x6:0.1", episodes=3, seed=1)
        >>> len(res["rows"]), sorted(res["overall"])[:3]
        (3, ['mean_gap', 'mean_steps', 'optimal_rows'])
    """
    t0 = time.perf_counter()
    pool = parse_pool(pool)
    if episodes is None:
        if not (isinstance(pool, MapFilePool) and pool.pick == "seed"):
            raise ValueError("episodes: give the number of episodes (only a MapFilePool with pick='seed' has a default)")
        episodes = pool.rows.shape[0]
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    check_evaluation(policy, pool, episodes, max_steps)
    env = MapPoolEnv(pool, episodes, reward=reward, max_steps=max_steps, seed=seed, device=device)
    p = env.problem
    fixed, here = policy_map_size(policy), tuple(p.obstacles.shape[-2:])
    if fixed is not None and fixed != here:
        kind = "onehot" if isinstance(policy, OneHotQ) else "mlp"
        raise ValueError(f"a {kind} net plays maps of its training map's size only ({fixed[1]} wide, {fixed[0]} high); "
                         f"{pool.spec} has maps {here[1]} wide, {here[0]} high")
    td = env.reset()
    obstacles = p.obstacles.cpu().clone()
    start, goal = env.state.cell.cpu(), env.state.goal.cpu()
    B, W, cap = episodes, env.width, int(p.max_steps.max())
    active = torch.ones(B, dtype=torch.bool, device=env.device)
    reached = torch.zeros(B, dtype=torch.bool, device=env.device)
    steps = torch.zeros(B, dtype=torch.int64, device=env.device)
    straight = torch.zeros_like(steps)
    diagonal = torch.zeros_like(steps)
    action = torch.zeros(B, dtype=torch.int64, device=env.device)
    # a policy of what the cell alone fixes (the map, the position, the goal) that comes back to a cell is in
    # a loop it never leaves: that episode ends now as it would at its step cap (unreached, steps = the cap)
    seen = torch.zeros(B, p.n_cells, dtype=torch.bool, device=env.device) if _reads_cells_only(policy) else None
    every = torch.arange(B, device=env.device)
    if seen is not None:
        seen[every, env.state.cell] = True
    for _ in range(cap):
        # the policy sees the envs still running only (a finished env's action is never taken)
        idx = active.nonzero().squeeze(-1)
        sub = td[idx]
        out = policy(sub.clone())
        if value_key not in out.keys():
            raise KeyError(f"evaluate_policy: the policy wrote no {value_key!r} (it wrote {sorted(out.keys())})")
        q = out.get(value_key).masked_fill(~sub["action_mask"], -math.inf)
        action = action.index_put((idx,), q.argmax(-1))
        td["action"] = action
        td["_step"] = active
        nxt = env.step(td)["next"]
        moved = env.last_moved
        steps += active.long()
        straight += (active & (moved > 0) & (moved < 1.2)).long()
        diagonal += (active & (moved > 1.2)).long()
        reached |= active & nxt["terminated"].reshape(B)
        active = active & ~nxt["done"].reshape(B)
        td = nxt.exclude("_step")
        if seen is not None:
            run = active.nonzero().squeeze(-1)
            cell = env.state.cell[run]
            again = seen[run, cell]
            seen[run, cell] = True
            if bool(again.any()):
                looped = run[again]
                steps[looped] = p.max_steps.to(steps.device).expand(B)[looped]
                active[looped] = False
        if not bool(active.any()):
            break
    cc, diag = p.tables.corner_cutting, p.n_actions == 8
    xy = lambda c: [int(c) % W, int(c) // W]  # noqa: E731
    rows = []
    optima = row_path_lengths(obstacles, list(map(xy, start)), list(map(xy, goal)), diagonal=diag, corner_cutting=cc)
    for b in range(B):
        s, g, opt = xy(start[b]), xy(goal[b]), float(optima[b])
        ok = bool(reached[b])
        octile = float(path_gaps(straight[b:b + 1].cpu(), diagonal[b:b + 1].cpu(), [opt])[0][0]) if ok else None
        row = int(env.map_row[b])
        rows.append({
            "row": b, "map": pool.names[int(pool.rows[row, 0])] if row >= 0 else pool.spec,
            "pool_row": row if row >= 0 else None, "start": s, "goal": g, "seed": seed + b, "optimum": opt,
            "reached": ok, "steps": int(steps[b]), "moves": int(straight[b] + diagonal[b]) if ok else None,
            "octile": octile, "gap": _gap(octile, opt) if ok else None,
        })
    if tabular_episodes is not None:
        tab = tabular_yardstick(obstacles, [r["start"] for r in rows], [r["goal"] for r in rows],
                                [r["optimum"] for r in rows], episodes=tabular_episodes, seed=seed,
                                reward=reward, max_steps=cap, n_actions=p.n_actions, corner_cutting=cc)
        for r, t in zip(rows, tab):
            r["tabular"] = t
    ok = [r for r in rows if r["reached"]]
    overall = {
        "rows": B, "successes": len(ok), "success_rate": len(ok) / B,
        "mean_gap": sum(r["gap"] for r in ok) / len(ok) if ok else None,
        "optimal_rows": sum(1 for r in ok if r["gap"] < 1e-6),
        "mean_steps": sum(r["steps"] for r in ok) / len(ok) if ok else None,
        "worst_steps": max(r["steps"] for r in ok) if ok else None,
        "total_s": time.perf_counter() - t0,
    }
    if tabular_episodes is not None:
        t_ok = [r["tabular"] for r in rows if r["tabular"]["reached"]]
        overall["tabular"] = {"algo": "iql", "max_episodes": tabular_episodes, "successes": len(t_ok),
                              "success_rate": len(t_ok) / B,
                              "mean_gap": sum(t["gap"] for t in t_ok) / len(t_ok) if t_ok else None}
    return {
        "format": "iql_torch.evaluate/1",
        "settings": {"pool": pool.spec, "episodes": B, "seed": seed, "max_steps": cap, "reward": str(reward),
                     "n_actions": p.n_actions, "corner_cutting": cc, "greedy": "best legal action, lowest index on ties",
                     "policy": dict(policy.config) if isinstance(getattr(policy, "config", None), dict) else None},
        "rows": rows,
        "overall": overall,
        "environment": environment_info(str(env.device), "torch"),
    }


def format_evaluation(res: dict) -> str:
    """A one-line summary of :func:`evaluate_policy`'s result.

    Example:
        >>> print(format_evaluation({"settings": {"pool": "random:8x8:0.2"}, "overall": {"rows": 4, "successes": 3,
        ...       "success_rate": 0.75, "mean_gap": 0.01, "optimal_rows": 2, "mean_steps": 6.5, "worst_steps": 9}}))
        random:8x8:0.2: success 3/4 (75.0%), mean optimality gap 1.00% over successful rows, 2 optimal; steps mean 6.5, worst 9
    """
    o = res["overall"]
    gap = "–" if o["mean_gap"] is None else f"{100 * o['mean_gap']:.2f}%"
    steps = "–" if o["mean_steps"] is None else f"mean {o['mean_steps']:.1f}, worst {o['worst_steps']}"
    line = (f"{res['settings']['pool']}: success {o['successes']}/{o['rows']} ({100 * o['success_rate']:.1f}%), "
            f"mean optimality gap {gap} over successful rows, {o['optimal_rows']} optimal; steps {steps}")
    t = o.get("tabular")
    if t is not None:
        t_gap = "–" if t["mean_gap"] is None else f"{100 * t['mean_gap']:.2f}%"
        line += (f"\ntabular {t['algo']} trained on each row's map (up to {t['max_episodes']} episodes): success "
                 f"{t['successes']}/{o['rows']} ({100 * t['success_rate']:.1f}%), mean optimality gap {t_gap}")
    return line


#: :func:`success_by_length`'s buckets of the optimal path length: [0, 16), [16, 32), ..., [128, 256), [256, inf)
LENGTH_EDGES = (0, 16, 32, 48, 64, 128, 256)


def _length_edges(edges) -> list[float]:
    """``edges`` as floats, refused unless they rise strictly from 0 (every optimal length in one bucket)."""
    try:
        out = [float(e) for e in edges]
    except (TypeError, ValueError):
        raise ValueError(f"success_by_length: edges must be numbers rising from 0, got {edges!r}") from None
    if not out or out[0] != 0 or any(not b > a for a, b in zip(out, out[1:])) or out[-1] == math.inf:
        raise ValueError(f"success_by_length: edges must rise strictly from 0 (finite), got {list(edges)}")
    return out


def success_by_length(rows, edges=LENGTH_EDGES) -> list[dict]:
    """:func:`evaluate_policy`'s ``rows`` by their optimal length: one dict a bucket ``[lo, hi)`` (the last open).

    Each: ``bucket`` ("0-16", ..., "256+"), ``rows``, ``successes``, ``success_rate`` and ``mean_gap``
    over its successful rows (None where there are none).

    Example:
        >>> rows = [{"optimum": 3.0, "reached": True, "gap": 0.0}, {"optimum": 20.5, "reached": False, "gap": None},
        ...         {"optimum": 140.0, "reached": True, "gap": 0.1}]
        >>> [(b["bucket"], b["rows"], b["successes"]) for b in success_by_length(rows, (0, 16, 128))]
        [('0-16', 1, 1), ('16-128', 1, 0), ('128+', 1, 1)]
    """
    edges = _length_edges(edges)
    out = []
    for i, lo in enumerate(edges):
        hi = edges[i + 1] if i + 1 < len(edges) else math.inf
        inside = [r for r in rows if lo <= r["optimum"] < hi]
        ok = [r for r in inside if r["reached"]]
        out.append({"bucket": f"{lo:g}-{hi:g}" if hi < math.inf else f"{lo:g}+", "rows": len(inside),
                    "successes": len(ok), "success_rate": len(ok) / len(inside) if inside else None,
                    "mean_gap": sum(r["gap"] for r in ok) / len(ok) if ok else None})
    return out


def length_table(results: dict, edges=LENGTH_EDGES) -> str:
    """A Markdown table of success by optimal length: one column per named :func:`evaluate_policy` result.

    ``results``: {column name: result} (results of the same rows). A cell is ``successes/rows (rate %)``.

    Example:
        >>> res = {"rows": [{"optimum": 3.0, "reached": True, "gap": 0.0}, {"optimum": 20.0, "reached": False}]}
        >>> print(length_table({"k=8": res}, (0, 16)))
        | optimal length | rows | k=8 |
        |---|---:|---:|
        | 0-16 | 1 | 1/1 (100%) |
        | 16+ | 1 | 0/1 (0%) |
        | all | 2 | 1/2 (50%) |
    """
    names = list(results)
    if not names:
        raise ValueError("length_table: no results to tabulate")
    cols = [success_by_length(results[n]["rows"], edges) for n in names]
    for n, c in zip(names, cols):
        if [b["rows"] for b in c] != [b["rows"] for b in cols[0]]:
            raise ValueError(f"length_table: {n!r} and {names[0]!r} are not results of the same rows (their rows "
                             f"by optimal length differ)")
    cell = lambda k, n: f"{k}/{n} ({100 * k / n:.0f}%)" if n else "–"  # noqa: E731
    lines = [f"| optimal length | rows | {' | '.join(names)} |", "|---|---:|" + "---:|" * len(names)]
    for i, b in enumerate(cols[0]):
        lines.append(f"| {b['bucket']} | {b['rows']} | " + " | ".join(cell(c[i]["successes"], c[i]["rows"])
                                                                   for c in cols) + " |")
    total = [(sum(b["successes"] for b in c), sum(b["rows"] for b in c)) for c in cols]
    lines.append(f"| all | {total[0][1]} | " + " | ".join(cell(k, n) for k, n in total) + " |")
    return "\n".join(lines)

