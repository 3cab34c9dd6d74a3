"""Net files: what a ``train-neural`` checkpoint or a ``save_policy`` file holds, and starting a net from one.

:func:`read_net_file` is the one reader of both kinds (the safe load first; the full pickle
of a checkpoint only after it fails); :func:`load_start_weights` copies a file's net weights
into a net of the same layers (``NeuralSettings.init_from``: a curriculum of map sizes).
"""

from __future__ import annotations

from pathlib import Path

import torch

__all__ = ["NEURAL_CHECKPOINT_FORMAT", "POLICY_FORMAT", "read_net_file", "load_start_weights"]

NEURAL_CHECKPOINT_FORMAT = "iql_torch.train-neural/1"
#: the format of :func:`iql_torch.experiments.save_policy` files (a net's kind, config and weights, plain data)
POLICY_FORMAT = "iql_torch.policy/1"


def read_net_file(path) -> tuple[object, Exception | None]:
    """``(what path holds, None)`` for a file ``torch.load(weights_only=True)`` reads (a
    ``save_policy`` file: plain data) or for a ``train-neural`` checkpoint (a full pickle,
    unpickled only after the safe load fails: load only your own); ``(None, the safe load's
    error)`` for any other file. ``FileNotFoundError`` propagates.

    Example:
        >>> import tempfile
        >>> from pathlib import Path
        >>> p = Path(tempfile.mkdtemp()) / "x.pt"
        >>> _ = p.write_bytes(b"not a checkpoint")
        >>> obj, err = read_net_file(p)
        >>> obj is None, isinstance(err, Exception)
        (True, True)
    """
    try:
        return torch.load(path, map_location="cpu", weights_only=True), None
    except FileNotFoundError:
        raise
    except Exception as e:  # noqa: BLE001 - any unpickling failure: maybe a train-neural checkpoint
        err = e
    try:
        obj = torch.load(path, map_location="cpu", weights_only=False)
    except Exception:  # noqa: BLE001 - not a checkpoint either
        return None, err
    if isinstance(obj, dict) and obj.get("format") == NEURAL_CHECKPOINT_FORMAT:
        return obj, None
    return None, err


def load_start_weights(net, path, kind: str):
    """Copy the net weights of ``path`` into ``net`` (a ``kind`` net: ``"conv"``, ``"vin"``...); returns ``net``.

    ``path``: a ``train-neural`` checkpoint (a full pickle: unpickled only after the safe
    load fails; load only your own) or a ``save_policy`` file, of a ``kind`` net with the
    same layer sizes. What the weights do not fix may differ: the map size (the nets are
    fully convolutional) and VIN's number of passes ``k`` (one set of weights for every
    pass). What :attr:`NeuralSettings.init_from` does at the start of a run.

    Raises ``FileNotFoundError``, or a ``ValueError`` naming the file: not one of those
    formats, another kind of net, or other layer sizes.

    Example:
        >>> import tempfile
        >>> from pathlib import Path
        >>> from iql_torch.experiments import save_policy
        >>> from iql_torch.rl import VINQ
        >>> small = VINQ(8, k=16, hidden=4, init="shifts")
        >>> p = save_policy(small, Path(tempfile.mkdtemp()) / "vin8.pt")
        >>> big = load_start_weights(VINQ(8, k=32, hidden=4), p, "vin")
        >>> torch.equal(big.module.q.weight, small.module.q.weight), big.module.k
        (True, 32)
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"init_from: no file at {p}")
    obj, err = read_net_file(p)
    if obj is None:
        raise ValueError(f"init_from: {p} is not a readable checkpoint or policy file "
                         f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})")
    fmt = obj.get("format") if isinstance(obj, dict) else None
    if fmt == NEURAL_CHECKPOINT_FORMAT and isinstance(obj.get("net"), dict):
        weights, saved_kind = obj["net"], (obj.get("settings") or {}).get("net")
    elif fmt == POLICY_FORMAT:
        weights, saved_kind = obj.get("state_dict"), obj.get("net")
    else:
        raise ValueError(f"init_from: {p} is neither a train-neural checkpoint nor a policy file (format {fmt!r})")
    if saved_kind != kind:
        raise ValueError(f"init_from: {p} holds a {saved_kind!r} net; this run trains a {kind!r} net")
    try:
        net.load_state_dict(weights)
    except (RuntimeError, TypeError, AttributeError) as e:
        first = str(e).strip().splitlines()
        raise ValueError(f"init_from: the {kind} net of {p} does not fit this run's (other layer sizes?): "
                         f"{' '.join(x.strip() for x in first[:3])}") from None
    return net
