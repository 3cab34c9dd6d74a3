"""The checks an evaluation (:func:`~iql_torch.experiments.evaluate_policy`) makes before it builds
an env: :func:`check_evaluation` (its envs' memory and its forwards' work against the limits),
and whether a policy is one of the library's nets reading only what the cell fixes (then a
greedy episode that comes back to a cell is in a loop, and ends there).

Example:
    >>> from iql_torch.rl import ConvQ
    >>> _reads_cells_only(ConvQ(8, channels=(4,)))
    True
"""

from __future__ import annotations

from torch import nn

from iql_torch.rl import ConvQ, GoalMLP, OneHotQ, VINQ
from iql_torch.train import check_bytes, check_work
from iql_torch.world import parse_pool

__all__ = ["check_evaluation"]


#: the library's nets: their forward is a function of its inputs (no random draws, no state)
_DETERMINISTIC = (ConvQ, VINQ, GoalMLP, OneHotQ)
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
    net: its parameters, and a VIN's ``k`` passes, at every cell), plus the planner's optimum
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
        k = getattr(getattr(policy, "module", policy), "k", 0)
        fwd = cells * (params + (k if isinstance(k, int) else 0) * 18 * n_actions)
    return check_work(option, episodes * (steps * fwd + 16 * cells * n_actions),
                      f"{episodes} episodes x about {steps} steps on {pool.height}x{pool.width} maps x {fwd} "
                      f"multiply-adds a forward", "--episodes, --max-steps, the pool's map size or the net's")
