"""The functional core: small pure functions over batched tensors.

Everything here imports torch alone (``choices``, ``lazy`` and ``schema``: the standard library only). The TorchRL shell (``iql_torch.rl``)
and the fused trainer (``iql_torch.train``) both call these
functions, so each rule has exactly one implementation.

Modules:

* :mod:`~iql_torch.core.rng` -- counter-based per-env random numbers.
* :mod:`~iql_torch.core.grid` -- actions, transition tables, the grid step, rewards.
* :mod:`~iql_torch.core.explore` -- epsilon schedules, the heuristic rule set, action selection.
* :mod:`~iql_torch.core.td` -- Q-learning, SARSA and Expected-SARSA targets and updates.
* :mod:`~iql_torch.core.planning` -- Dyna-Q and prioritized sweeping on a learned model.
* :mod:`~iql_torch.core.backtrack` -- the memory matrix and the batched reverse sweep.
* :mod:`~iql_torch.core.ebu` -- Episodic Backward Update targets over padded episodes (neural learners).
* :mod:`~iql_torch.core.tracking` -- visit counts, path hashes and the paper's stop rule.
* :mod:`~iql_torch.core.inplace` -- the scattered in-place write (eager- and compile-friendly).
* :mod:`~iql_torch.core.files` -- atomic writes, regular files only, torch files read without running code.
* :mod:`~iql_torch.core.choices` -- the settings' named choices (update rules, planners, schedule kinds) and
  :class:`~iql_torch.core.choices.Schedule` (stdlib only).
* :mod:`~iql_torch.core.lazy` -- :func:`~iql_torch.core.lazy.lazy_names`: a room's public names loaded on first use.
* :mod:`~iql_torch.core.schema` -- settings declared once (help, choices, bounds) and checked from them (stdlib only).
"""
