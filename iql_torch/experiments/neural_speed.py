"""The workload of the neural-throughput benchmark (``benchmarks/neural.py``): DQN on ``random-32-32-10``.

Every batch size ``B`` of :data:`BATCHES` collects ``max(FRAMES_PER_UPDATE, B)`` frames per
collector batch and makes one gradient update per :data:`FRAMES_PER_UPDATE` frames, so the
updates per frame are equal across drivers and batch sizes.

Example:
    >>> s = settings(256, 10_000)
    >>> c = s.collection
    >>> c.num_envs, c.frames_per_batch, s.algo.updates_per_batch, s.algo.updates_per_batch / c.frames_per_batch
    (256, 256, 8, 0.03125)
"""

from __future__ import annotations

import statistics

MAP = "random-32-32-10"
BATCHES = (1, 4, 16, 64, 256)
FRAMES_PER_UPDATE = 32
BATCH_SIZE = 128
TARGET_UPDATE = 10
HIDDEN = (128, 128)
N_EVAL = 8
MAX_STEPS = 128  # 4 * (H + W) / 2, as in neural_evidence.py


def settings(batch: int, frames: int, seed: int = 0):
    """The :class:`~iql_torch.rl.NeuralSettings` of one driver at batch size ``batch`` for ``frames`` frames.

    Example:
        >>> s = settings(1, 4096)
        >>> s.collection.num_envs, s.collection.frames_per_batch, s.algo.updates_per_batch, s.algo.kind
        (1, 32, 1, 'dqn')
    """
    from iql_torch.train import DQN, Collection, Evaluation, Exploration, MapTask, MLPNet, NeuralSettings

    fpb = max(FRAMES_PER_UPDATE, batch)
    return NeuralSettings(task=MapTask(MAP), net=MLPNet(hidden=HIDDEN),
                          algo=DQN(updates_per_batch=fpb // FRAMES_PER_UPDATE, batch_size=BATCH_SIZE,
                                   target_update=TARGET_UPDATE, lr=1e-3, gamma=0.99),
                          exploration=Exploration(mode="egreedy", eps_decay=1.0),
                          collection=Collection(frames=frames, num_envs=batch, frames_per_batch=fpb,
                                                max_steps=MAX_STEPS),
                          evaluation=Evaluation(n_eval=N_EVAL, every=10**9), seed=seed)


def record(driver: str, batch: int, rates, secs, frames: int, upd, *, threads: int, **extra) -> dict:
    """One measurement record: medians over the repeats' ``rates`` (frames/s), ``secs`` and updates ``upd``.

    Example:
        >>> r = record("x", 64, [1.0, 3.0, 2.0], [4.0, 5.0, 6.0], 6400, [200, 200, 200], threads=1)
        >>> r["frames_per_s"], r["seconds"], r["updates_per_frame"], r["updates_per_batch"]
        (2.0, 5.0, 0.03125, 2)
    """
    fpb = max(FRAMES_PER_UPDATE, batch)
    return {"driver": driver, "batch": batch, "frames_per_s": statistics.median(rates), "rates": rates,
            "repeats": len(rates), "seconds": statistics.median(secs), "frames": frames,
            "frames_per_batch": fpb, "updates_per_batch": fpb // FRAMES_PER_UPDATE,
            "updates": statistics.median(upd), "updates_per_frame": statistics.median(upd) / frames,
            "threads": threads, **extra}
