"""Training drivers: the fused torch loop, captured blocks, checkpoints, the native backend
and the ONE place that picks a backend (torch only)."""

from .batch import BatchRun, capture_kwargs, resolve_backend, subset_problem, train_batch
from .checkpoint import CHECKPOINT_FORMAT, check_checkpoint_config, load_checkpoint, save_checkpoint, train_checkpointed
from .loop import FusedTrainer, TrainResult, TrainSettings, make_result, per_env_seeds
