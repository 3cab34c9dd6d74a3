"""Training drivers (torch only): the torch loop, captured blocks, checkpoints, the
native backend and the ONE place that picks a backend.

Modules, lowest first (a module imports only those before it):

* :mod:`.neural_parts` -- the parts of a neural run's settings (:class:`MapTask`, :class:`PoolTask`,
  :class:`MLPNet`, :class:`VINNet`, :class:`DQN`, :class:`EBU`, :class:`NeuralIQL`, ...; torch-free);
* :mod:`.neural_settings` -- :class:`NeuralSettings`, their composition (the settings of
  :func:`iql_torch.rl.train_neural`; torch-free, so the command line derives its options);
* :mod:`.limits` -- the memory and work limits every estimate before work is checked against
  (:func:`check_bytes`, :func:`check_work`, :func:`available_memory`, :func:`work_limit`);
* :mod:`.neural_limits` -- :func:`check_neural_run`, a neural run's estimates before it starts;
* :mod:`.settings` -- :class:`TrainSettings` (the run's defaults), :data:`SYNC_EVERY`, :data:`CHECK_EVERY`,
  :func:`bounded_threads`, :data:`BACKENDS`, :data:`CAPTURES`, :func:`capture_kwargs` (torch-free);
* :mod:`.sizing` -- :func:`per_env_seeds`, :func:`check_memory`, :func:`check_run_size`, :func:`check_planning_work`;
* :mod:`.results` -- :class:`TrainResult` and :func:`make_result` (every driver reports alike);
* :mod:`.native` -- :class:`NativeLoop`, the compiled per-env loop (in chunks of episodes, its state in
  and out);
* :mod:`.backend` -- :func:`resolve_backend` (torch or native), :func:`plan_run`, :class:`NativeUnavailable`;
* :mod:`.state` -- :class:`LoopState` (the torch loop's state, its checkpoint) and :class:`Phase`;
* :mod:`.capture` -- captured sync-free blocks (CUDA graphs, ``torch.compile``);
* :mod:`.loop` -- :class:`TorchLoop`, the lockstep torch loop;
* :mod:`.checkpoint` -- checkpoint files of either backend;
* :mod:`.tabular` -- :func:`train_tabular`, THE way to train tabular learners (either loop, in
  sub-batches or with checkpoints: :class:`Checkpoint`), over the :class:`TrainLoop` protocol.

Each name is loaded on first use, so ``from iql_torch.train import TrainSettings`` does not import torch.

Example:
    >>> import torch
    >>> from iql_torch.train import TrainSettings, train_tabular
    >>> from iql_torch.world import GridProblem
    >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=2)
    >>> r = train_tabular(p, ["cql", "iql"], TrainSettings(max_episodes=200), seed=0)
    >>> r.greedy.reached.tolist()
    [True, True]
"""

from iql_torch.core.lazy import lazy_names

__getattr__, __dir__, __all__ = lazy_names(__name__, {
    "settings": ("BACKENDS", "CAPTURES", "CHECK_EVERY", "DEFAULT_THREADS", "SYNC_EVERY", "Deadline", "TrainSettings",
                 "bounded_threads", "capture_kwargs", "usable_cpus"),
    "neural_parts": ("DQN", "EBU", "Collection", "ConvNet", "Evaluation", "Exploration", "MapTask", "MLPNet", "NeuralIQL",
                     "OneHotNet", "PoolTask", "RunIO", "VINNet"),
    "neural_settings": ("NeuralSettings",),
    "limits": ("WORK_LIMIT", "WorkLimitError", "available_memory", "check_bytes", "check_work", "format_bytes",
               "work_limit"),
    "neural_limits": ("check_neural_run", "net_cost"),
    "sizing": ("check_memory", "check_planning_work", "check_run_size", "estimate_memory", "per_env_seeds"),
    "results": ("TrainResult", "make_result"),
    "native": {"NativeLoop": "NativeLoop", "native_available": "available"},
    "backend": ("NativeUnavailable", "SlowBackendWarning", "plan_run", "resolve_backend"),
    "checkpoint": ("CHECKPOINT_FORMAT", "TrainingInterrupted", "check_checkpoint_config", "load_checkpoint",
                   "q_init_record", "save_checkpoint", "validate_state"),
    "state": ("LoopState", "Phase"),
    "loop": ("TorchLoop",),
    "tabular": ("Checkpoint", "TrainLoop", "subset_problem", "train_tabular"),
})
