"""Training drivers (torch only): the torch loop, captured blocks, checkpoints, the
native backend and the ONE place that picks a backend.

Modules, lowest first (a module imports only those before it; docs/design.md maps them): the
torch-free settings (``neural_parts``, ``neural_settings``, ``settings``) and limits, ``sizing``,
``results``, ``native``, ``backend`` (THE backend choice), ``state``, ``capture``, ``loop``
(:class:`TorchLoop`), ``checkpoint`` and ``tabular`` (:func:`train_tabular`, THE way to train
tabular learners, over the :class:`TrainLoop` protocol).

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
    "neural_parts": ("DQN", "EBU", "Collection", "ConvNet", "DilatedConvNet", "Evaluation", "Exploration", "GPPNNet",
                     "MapTask", "MLPNet", "NeuralIQL", "OneHotNet", "PoolTask", "RunIO", "VINNet"),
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
