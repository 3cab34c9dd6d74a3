"""The workload of the neural-throughput benchmark (``benchmarks/neural.py``): DQN on ``random-32-32-10``.

Every batch size ``B`` of :data:`BATCHES` collects ``max(FRAMES_PER_UPDATE, B)`` frames per
collector batch and makes one gradient update per :data:`FRAMES_PER_UPDATE` frames, so the
updates per frame are equal across drivers and batch sizes. The protocol's pieces: both drivers
copy the target net after every :data:`TARGET_UPDATE`-th update (:func:`hard_update`) and store
the keys the loss reads (:func:`loss_keys`); each repeat runs the drivers in :func:`order`, and
:func:`summary` gives each B's medians, spread and ratio.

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


DRIVERS = ("torchrl-dqn", "train_neural")


def hard_update(loss, every: int = TARGET_UPDATE):
    """TorchRL's ``HardUpdate`` on ``loss`` that copies the target net after every ``every``-th update.

    This is the rule of :class:`~iql_torch.rl.NeuralLearner` (``target_update=every``): a plain
    ``HardUpdate(value_network_update_interval=n)`` copies on the call after its counter
    reaches ``n``, that is after every ``(n + 1)``-th update.

    Example:
        >>> from iql_torch.rl.losses import dqn_loss
        >>> from iql_torch.rl.nets import OneHotQ
        >>> hard_update(dqn_loss(OneHotQ(4, 2), gamma=0.9), 10).value_network_update_interval
        9
    """
    from torchrl.objectives import HardUpdate

    return HardUpdate(loss, value_network_update_interval=every - 1)


def loss_keys(loss) -> list:
    """The keys a DQN ``loss`` reads: what the stock loop stores of each frame.

    ``NeuralLearner`` stores the same keys (its ``store_keys="loss"``) plus its two
    bookkeeping integers ``episode_id`` and ``chain_step``.

    Example:
        >>> from iql_torch.rl.losses import dqn_loss
        >>> from iql_torch.rl.nets import OneHotQ
        >>> sorted(map(str, loss_keys(dqn_loss(OneHotQ(4, 2), gamma=0.9))))[:3]
        ["('next', 'action_mask')", "('next', 'done')", "('next', 'observation')"]
    """
    return [k for k in loss.in_keys if k != "mask"]


def order(repeat: int) -> tuple:
    """The drivers in the order repeat ``repeat`` runs them: stock first on even repeats, flipped on odd.

    Example:
        >>> order(0), order(1)
        (('torchrl-dqn', 'train_neural'), ('train_neural', 'torchrl-dqn'))
    """
    return DRIVERS if repeat % 2 == 0 else DRIVERS[::-1]


def summary(runs) -> list:
    """Per B: each driver's median frames/s, its min and max, its rates, and the ratio of the medians.

    ``runs`` are the one-measurement records (``driver``, ``batch``, ``frames_per_s``,
    ``seconds``, ``updates``), one per fresh process.

    Example:
        >>> runs = [{"driver": d, "batch": 4, "frames_per_s": v, "seconds": 1.0, "updates": 8}
        ...         for d, v in [("torchrl-dqn", 100.0), ("train_neural", 300.0), ("torchrl-dqn", 120.0),
        ...                      ("train_neural", 180.0), ("torchrl-dqn", 90.0), ("train_neural", 240.0)]]
        >>> row = summary(runs)[0]
        >>> row["batch"], row["torchrl-dqn"]["median"], row["train_neural"]["min"], row["ratio"]
        (4, 100.0, 180.0, 2.4)
    """
    rows = []
    for b in sorted({r["batch"] for r in runs}):
        row = {"batch": b}
        for d in DRIVERS:
            mine = [r for r in runs if r["batch"] == b and r["driver"] == d]
            rates = [r["frames_per_s"] for r in mine]
            row[d] = {"median": statistics.median(rates), "min": min(rates), "max": max(rates), "rates": rates,
                      "seconds": statistics.median(r["seconds"] for r in mine),
                      "updates": statistics.median(r["updates"] for r in mine)}
        row["ratio"] = row["train_neural"]["median"] / row["torchrl-dqn"]["median"]
        rows.append(row)
    return rows
