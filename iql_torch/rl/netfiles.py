"""Net files: what a ``train-neural`` checkpoint or a ``save_policy`` file holds, reading and checking them.

Both are plain data (tensors, dicts, lists, strings and numbers), read with
``torch.load(weights_only=True)`` alone (:func:`~iql_torch.core.files.load_torch_file`:
regular files only; a file that needs arbitrary unpickling is refused, never run), and
checked before use, the file named in every message: net weights (:func:`check_weights`:
tensors, finite), a net's config (:func:`check_net_config`: its kind's keys within
:data:`NET_LIMITS`), a checkpoint's settings (rebuilt as a :class:`NeuralSettings`, so the
same bounds as the command line's hold) and its counters and tensors
(:func:`read_neural_checkpoint`, :func:`check_neural_state`). :func:`load_start_weights`
copies a file's net weights into a net of the same layers (``RunIO.init_from``).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import torch

from iql_torch.core.files import FileRefused, load_torch_file
from iql_torch.train import NeuralSettings

__all__ = ["NEURAL_CHECKPOINT_FORMAT", "POLICY_FORMAT", "NET_LIMITS", "read_net_file", "check_weights",
           "check_net_config", "load_start_weights", "tracker_state", "load_tracker_state", "read_neural_checkpoint",
           "check_neural_state"]

#: the format of ``train-neural`` checkpoints (``OUT/checkpoint.pt``): plain data only
NEURAL_CHECKPOINT_FORMAT = "iql_torch.train-neural/3"
#: the format of :func:`iql_torch.experiments.save_policy` files (a net's kind, config and weights, plain data)
POLICY_FORMAT = "iql_torch.policy/1"
#: the largest sizes a net file's config may ask for (a file is refused past them, before any allocation):
#: VIN passes ``k``, channels (or MLP units) of any layer, conv (or MLP) layers, map cells
NET_LIMITS = {"k": 100_000, "channels": 4096, "layers": 64, "cells": 1 << 20}

_CHECKPOINT_KEYS = ("settings", "frames", "wall", "curve", "random_success", "learner", "backtracking", "tracker",
                    "env_state", "moved", "torch_rng", "map_counter", "net")


def _bad(path, why: str) -> FileRefused:
    return FileRefused(f"{path}: an invalid or tampered train-neural checkpoint: {why}")


def read_net_file(path, what: str = "checkpoint or policy file", map_location="cpu") -> dict:
    """The plain data of a ``train-neural`` checkpoint or a ``save_policy`` file (a dict with its ``format``).

    Raises ``FileNotFoundError``, or :class:`~iql_torch.core.files.FileRefused` (a
    ``ValueError``) naming the file: not a regular file, not readable, a file that needs
    arbitrary unpickling (refused, never run: a checkpoint of an older version was such a
    pickle), or a dict of no known format.

    Example:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "x.pt"
        >>> _ = p.write_bytes(b"not a checkpoint")
        >>> read_net_file(p)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.core.files.FileRefused: .../x.pt: not a readable checkpoint or policy file (...)
    """
    obj = load_torch_file(path, what, map_location=map_location)
    fmt = obj.get("format") if isinstance(obj, dict) else None
    if fmt in (NEURAL_CHECKPOINT_FORMAT, POLICY_FORMAT):
        return obj
    if isinstance(fmt, str) and fmt.startswith("iql_torch.train-neural/"):
        raise FileRefused(f"{path}: a train-neural checkpoint of another version ({fmt}; this version reads "
                          f"{NEURAL_CHECKPOINT_FORMAT})")
    got = repr(fmt) if fmt is not None else f"a {type(obj).__name__}, no format"
    raise FileRefused(f"{path}: neither a train-neural checkpoint nor a policy file (format {got}; expected "
                      f"{NEURAL_CHECKPOINT_FORMAT!r} or {POLICY_FORMAT!r})")


def check_weights(weights, path, what: str = "net weights") -> dict:
    """``weights`` if it is a dict of named tensors whose floats are all finite; else FileRefused naming ``path``.

    Example:
        >>> check_weights({"w": torch.tensor([1.0, float("nan")])}, "p.pt")
        Traceback (most recent call last):
        ...
        iql_torch.core.files.FileRefused: p.pt: its net weights hold nan (entry w, flat index 1): a damaged or edited file
    """
    if not isinstance(weights, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                                for k, v in weights.items()):
        got = type(weights).__name__ if not isinstance(weights, dict) else "a dict with entries that are not tensors"
        raise FileRefused(f"{path}: its {what} must be a dict of named tensors, got {got}")
    for k, v in weights.items():
        _finite(path, f"its {what}", k, v)
    return weights


def _finite(path, where: str, key: str, v: torch.Tensor, nan_ok: bool = False) -> None:
    if not (v.is_floating_point() or v.is_complex()) or v.numel() == 0:
        return
    bad = torch.isinf(v) if nan_ok else ~torch.isfinite(v)
    if bool(bad.any()):
        i = int(bad.flatten().nonzero()[0])
        raise FileRefused(f"{path}: {where} hold {float(v.flatten()[i])} (entry {key}, flat index {i}): "
                          f"a damaged or edited file")


def check_net_config(kind: str, config, path) -> dict:
    """``config`` (a conv / vin / mlp / onehot net's constructor keywords, as a policy file holds them) if it is
    within bounds.

    The sizes must be ints >= 1 and at most :data:`NET_LIMITS` (so a file cannot ask for a
    net that fills the memory or a VIN that plans for hours); ``n_actions`` 4 or 8. The net's
    own constructor checks the rest. FileRefused naming ``path`` and the key otherwise.

    Example:
        >>> check_net_config("vin", {"n_actions": 8, "k": 10**9}, "p.pt")
        Traceback (most recent call last):
        ...
        iql_torch.core.files.FileRefused: p.pt: a vin policy whose config k is 1000000000: past the limit 100000
    """
    if not isinstance(config, dict):
        raise FileRefused(f"{path}: a {kind} policy whose config is a {type(config).__name__}, not a dict")
    known = {"conv": {"n_actions", "channels"},
             "vin": {"n_actions", "k", "hidden", "r_channels", "q_channels", "pad_value", "init", "boundary", "terminal",
                     "kernel", "discount"},
             "gppn": {"n_actions", "k", "hidden", "r_channels", "kernel"},
             "dilated": {"n_actions", "channels", "dilations", "pool"},
             "mlp": {"height", "width", "n_actions", "hidden", "scale"},
             "onehot": {"n_cells", "n_actions", "goal_width", "bias"}}
    extra = sorted(set(config) - known.get(kind, set()), key=str)
    if extra:
        raise FileRefused(f"{path}: a {kind} policy whose config has unknown keys {extra}")
    if config.get("n_actions", 8) not in (4, 8) or isinstance(config.get("n_actions"), bool):
        raise FileRefused(f"{path}: a {kind} policy whose config n_actions is {config.get('n_actions')!r}, not 4 or 8")
    if kind in ("mlp", "onehot"):
        _check_one_map_config(kind, config, path)
        return config
    sizes = [("k", config.get("k", 1), NET_LIMITS["k"]), ("hidden", config.get("hidden", 1), NET_LIMITS["channels"]),
             ("r_channels", config.get("r_channels", 1), NET_LIMITS["channels"]),
             ("q_channels", config.get("q_channels", 1), NET_LIMITS["channels"])]
    for name in ("pad_value", "discount"):
        v = config.get(name, 1.0)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise FileRefused(f"{path}: a {kind} policy whose config {name} is {v!r}, not a finite number")
    channels = config.get("channels", (1,))
    if not isinstance(channels, (list, tuple)) or not 1 <= len(channels) <= NET_LIMITS["layers"]:
        raise FileRefused(f"{path}: a {kind} policy whose config channels is {channels!r}: 1 to "
                          f"{NET_LIMITS['layers']} layers")
    sizes += [(f"channels[{i}]", c, NET_LIMITS["channels"]) for i, c in enumerate(channels)]
    sizes += _gated_sizes(kind, config, path)
    for name, v, hi in sizes:
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise FileRefused(f"{path}: a {kind} policy whose config {name} is {v!r}, not an int >= 1")
        if v > hi:
            raise FileRefused(f"{path}: a {kind} policy whose config {name} is {v}: past the limit {hi}")
    return config


def _gated_sizes(kind: str, config: dict, path) -> list:
    """The sizes of a gppn config's kernel and a dilated config's dilations (checked as the others are)."""
    if kind == "gppn":
        return [("kernel", config.get("kernel", 1), 15)]
    dilations = config.get("dilations")
    if kind != "dilated" or dilations is None:
        return []
    if not isinstance(dilations, (list, tuple)) or len(dilations) > NET_LIMITS["layers"]:
        raise FileRefused(f"{path}: a dilated policy whose config dilations is {dilations!r}: 0 to "
                          f"{NET_LIMITS['layers']} layers")
    return [(f"dilations[{i}]", d, NET_LIMITS["cells"]) for i, d in enumerate(dilations)]


def _check_one_map_config(kind: str, config: dict, path) -> None:
    """The bounds of an mlp / onehot config (map sizes, MLP layers, the table's goal width)."""
    def size(name, v, hi):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise FileRefused(f"{path}: a {kind} policy whose config {name} is {v!r}, not an int >= 1")
        if v > hi:
            raise FileRefused(f"{path}: a {kind} policy whose config {name} is {v}: past the limit {hi}")

    if kind == "onehot":
        size("n_cells", config.get("n_cells"), NET_LIMITS["cells"])
        w = config.get("goal_width")
        if w is not None:
            size("goal_width", w, NET_LIMITS["cells"])
            if config["n_cells"] % w:
                raise FileRefused(f"{path}: a onehot policy whose config goal_width {w} does not divide n_cells "
                                  f"{config['n_cells']}")
        if not isinstance(config.get("bias", False), bool):
            raise FileRefused(f"{path}: a onehot policy whose config bias is {config.get('bias')!r}, not true or false")
        return
    for name in ("height", "width"):
        if name in config:
            size(name, config[name], NET_LIMITS["cells"])
    hidden = config.get("hidden", (64, 64))
    if not isinstance(hidden, (list, tuple)) or len(hidden) > NET_LIMITS["layers"]:
        raise FileRefused(f"{path}: a mlp policy whose config hidden is {hidden!r}: 0 to {NET_LIMITS['layers']} layers")
    for i, h in enumerate(hidden):
        size(f"hidden[{i}]", h, NET_LIMITS["channels"])
    if config.get("scale", "unit") not in ("unit", "symmetric"):
        raise FileRefused(f"{path}: a mlp policy whose config scale is {config.get('scale')!r}, not unit or symmetric")


def load_start_weights(net, path, kind: str):
    """Copy the net weights of ``path`` into ``net`` (a ``kind`` net: ``"conv"``, ``"vin"``...); returns ``net``.

    ``path``: a ``train-neural`` checkpoint or a ``save_policy`` file, of a ``kind`` net with
    the same layer sizes. What the weights do not fix may differ: the map size (the nets are
    fully convolutional) and VIN's number of passes ``k`` (one set of weights for every
    pass). What ``RunIO.init_from`` does at the start of a run.

    Raises ``FileNotFoundError``, or a ``ValueError`` naming the file: not one of those
    formats (or a file that needs arbitrary unpickling: refused, never run), another kind of
    net, weights that are not finite, or other layer sizes.

    Example:
        >>> import tempfile
        >>> from iql_torch.experiments import save_policy
        >>> from iql_torch.rl import VINQ
        >>> small = VINQ(8, k=16, hidden=4, init="shifts")
        >>> p = save_policy(small, Path(tempfile.mkdtemp()) / "vin8.pt")
        >>> big = load_start_weights(VINQ(8, k=32, hidden=4), p, "vin")
        >>> torch.equal(big.module.q.weight, small.module.q.weight), big.module.k
        (True, 32)
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"init_from: no file at {p}")
    try:
        obj = read_net_file(p)
    except FileRefused as e:
        raise FileRefused(f"init_from: {e}") from None
    if obj["format"] == NEURAL_CHECKPOINT_FORMAT:
        settings = obj.get("settings")
        part = settings.get("net") if isinstance(settings, dict) else None
        weights, saved_kind = obj.get("net"), part.get("kind") if isinstance(part, dict) else None
    else:
        weights, saved_kind = obj.get("state_dict"), obj.get("net")
    if saved_kind != kind:
        raise FileRefused(f"init_from: {p} holds a {saved_kind!r} net; this run trains a {kind!r} net")
    check_weights(weights, f"init_from: {p}")
    try:
        net.load_state_dict(weights)
    except (RuntimeError, TypeError, AttributeError, KeyError) as e:
        first = str(e).strip().splitlines()
        raise FileRefused(f"init_from: the {kind} net of {p} does not fit this run's (other layer sizes?): "
                          f"{' '.join(x.strip() for x in first[:3])}") from None
    return net


# ---------------------------------------------------------------------- the episode tracker as plain data

def _tracker_slots(tracker) -> list[tuple[str, object, str, torch.Tensor]]:
    """(key, owner, attribute, tensor) of the tracker's public tensors and its dataclasses' (path, streak)."""
    out = []
    for k, v in vars(tracker).items():
        if k.startswith("_"):
            continue
        if isinstance(v, torch.Tensor):
            out.append((k, tracker, k, v))
        elif dataclasses.is_dataclass(v) and not isinstance(v, type):
            out += [(f"{k}.{f.name}", v, f.name, getattr(v, f.name)) for f in dataclasses.fields(v)
                    if isinstance(getattr(v, f.name), torch.Tensor)]
    return out


def tracker_state(tracker) -> dict:
    """An :class:`~iql_torch.learn.EpisodeTracker`'s state as a dict of tensor clones (what a checkpoint holds).

    Example:
        >>> from iql_torch.learn import EpisodeTracker
        >>> st = tracker_state(EpisodeTracker(2, n_cells=4, width=2, n_actions=8, max_episodes=5, repeat=2))
        >>> st["episode"].tolist(), "path.h1" in st
        ([1, 1], True)
    """
    return {key: v.clone() for key, _, _, v in _tracker_slots(tracker)}


def load_tracker_state(tracker, state, path="checkpoint") -> None:
    """Copy :func:`tracker_state` output into ``tracker`` (built with the run's settings): the same keys,
    shapes and dtypes, else FileRefused naming ``path`` and the entry.

    Example:
        >>> from iql_torch.learn import EpisodeTracker
        >>> a = EpisodeTracker(2, n_cells=4, width=2, n_actions=8, max_episodes=5, repeat=2)
        >>> b = EpisodeTracker(2, n_cells=4, width=2, n_actions=8, max_episodes=5, repeat=2)
        >>> a.episode += 2; load_tracker_state(b, tracker_state(a)); b.episode.tolist()
        [3, 3]
    """
    slots = _tracker_slots(tracker)
    want = {key for key, *_ in slots}
    if not isinstance(state, dict) or set(state) != want:
        got = sorted(state) if isinstance(state, dict) else type(state).__name__
        raise _bad(path, f"its episode tracker holds {got}, expected the entries {sorted(want)}")
    for key, owner, attr, v in slots:
        s = state[key]
        if not isinstance(s, torch.Tensor) or s.shape != v.shape or s.dtype != v.dtype:
            got = f"{s.dtype} {list(s.shape)}" if isinstance(s, torch.Tensor) else type(s).__name__
            raise _bad(path, f"tracker entry {key} is {got}, expected {v.dtype} {list(v.shape)}")
    for key, owner, attr, v in slots:
        object.__setattr__(owner, attr, state[key].to(v.device).clone())


# ---------------------------------------------------------------------- train-neural checkpoints

def _int(v, lo: int, hi: int | None = None) -> bool:
    return not isinstance(v, bool) and isinstance(v, int) and v >= lo and (hi is None or v <= hi)


def read_neural_checkpoint(path, settings: NeuralSettings | None = None) -> dict:
    """Read and check a ``train-neural`` checkpoint (``OUT/checkpoint.pt``); its dict.

    The file is plain data (:func:`read_net_file`); its ``settings`` are rebuilt as a
    :class:`NeuralSettings` (the same bounds as a run's: an edited ``gamma`` or ``lr`` is
    refused), its counters checked (``frames`` a whole number of batches, ``wall`` finite,
    the curve in order, ``updates`` no more than the batches allow). With ``settings`` (the
    run that resumes it) they must equal the saved ones but ``frames``, ``eval_every`` and
    ``checkpoint_every``. FileNotFoundError, or FileRefused naming the file and the entry.

    Example:
        >>> import tempfile
        >>> from iql_torch.core.files import write_atomic
        >>> p = Path(tempfile.mkdtemp()) / "checkpoint.pt"
        >>> import io; buf = io.BytesIO(); torch.save({"format": NEURAL_CHECKPOINT_FORMAT}, buf)
        >>> _ = write_atomic(p, buf.getvalue())
        >>> read_neural_checkpoint(p)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.core.files.FileRefused: ...checkpoint.pt: an invalid or tampered train-neural checkpoint: no 'settings' in it
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"resume: no checkpoint at {path}")
    data = read_net_file(path, "train-neural checkpoint", map_location=None)  # tensors back where they were saved
    if data["format"] != NEURAL_CHECKPOINT_FORMAT:
        raise FileRefused(f"{path}: a policy file, not a train-neural checkpoint")
    for key in _CHECKPOINT_KEYS:
        if key not in data:
            raise _bad(path, f"no {key!r} in it")
    saved = data["settings"]
    if not isinstance(saved, dict):
        raise _bad(path, f"its settings are a {type(saved).__name__}, not a dict")
    try:  # a field added since the checkpoint was written: its default
        s = NeuralSettings.from_record(saved)
    except (TypeError, ValueError) as e:
        raise _bad(path, f"its settings: {e}") from None
    per_batch = s.collection.frames_per_batch
    frames, wall, learner = data["frames"], data["wall"], data["learner"]
    if not _int(frames, 0) or frames % per_batch:
        raise _bad(path, f"frames is {frames!r}, not a whole number of batches of {per_batch} frames")
    if isinstance(wall, bool) or not isinstance(wall, (int, float)) or not math.isfinite(wall) or wall < 0:
        raise _bad(path, f"wall is {wall!r}, not a finite number of seconds >= 0")
    rs = data["random_success"]
    if isinstance(rs, bool) or not isinstance(rs, (int, float)) or not 0 <= rs <= 1:
        raise _bad(path, f"random_success is {rs!r}, not a rate in [0, 1]")
    _check_curve(path, data["curve"], frames)
    if not isinstance(learner, dict):
        raise _bad(path, f"its learner state is a {type(learner).__name__}, not a dict")
    most = frames // per_batch * s.algo.updates_per_batch
    if not _int(learner.get("updates"), 0, most):
        raise _bad(path, f"learner updates is {learner.get('updates')!r}, not an int in 0..{most} "
                         f"({frames} frames, {s.algo.updates_per_batch} updates a batch)")
    tc = learner.get("target_counter")
    if tc is not None and not _int(tc, 0):
        raise _bad(path, f"learner target_counter is {tc!r}, not an int >= 0")
    check_weights(data["net"], path, "net weights")
    if settings is not None:
        now, then = _flat_record(settings), _flat_record(s)
        diff = [k for k in now if k not in _MAY_CHANGE and then.get(k) != now[k]]
        if diff:
            raise FileRefused(f"resume: the settings differ from the checkpoint's in {diff} (saved: "
                              f"{ {k: then.get(k) for k in diff} }); only {list(_MAY_CHANGE)} may change")
    return data


_MAY_CHANGE = ("collection.frames", "collection.collector", "io.checkpoint_every", "evaluation.every")


def _flat_record(s: NeuralSettings) -> dict:
    """``{"part.field": value}`` of the settings' record (``"net.kind"``, ``"algo.gamma"``, ``"seed"``)."""
    out = {}
    for part, v in s.to_record().items():
        out.update({f"{part}.{k}": x for k, x in v.items()} if isinstance(v, dict) else {part: v})
    return out


def _check_curve(path, curve, frames: int) -> None:
    if not isinstance(curve, (list, tuple)) or not curve:
        raise _bad(path, "its curve is not a list of (frames, success, gap) points")
    last = -1
    for i, pt in enumerate(curve):
        ok = isinstance(pt, (list, tuple)) and len(pt) == 3 and _int(pt[0], last if i else 0, frames)
        ok = ok and not isinstance(pt[1], bool) and isinstance(pt[1], (int, float)) and 0 <= pt[1] <= 1
        ok = ok and (pt[2] is None or (isinstance(pt[2], (int, float)) and not isinstance(pt[2], bool)
                                       and (math.isnan(pt[2]) or pt[2] >= 0) and not math.isinf(pt[2])))
        if not ok:
            raise _bad(path, f"curve point {i} is {pt!r}: not (frames in order up to {frames}, a success rate, "
                             f"a gap >= 0 or nan)")
        last = pt[0]


_HASHES = ("path.", "streak.h")  # path hashes: any int64


def check_neural_state(data: dict, path, n_cells: int, max_steps: int) -> None:
    """Check a checkpoint's tensors for a run on maps of ``n_cells`` cells: every float finite (the
    tracker's ``last_octile`` may be nan: no path yet; the replay's rows past its length are not
    read), cells in ``0..n_cells-1``, counters >= 0. FileRefused naming the file and the entry.

    Example:
        >>> z = torch.zeros(2, dtype=torch.int64)
        >>> st = {"env_state": {"cell": z + 9, "t": z, "rng_seed": z, "rng_counter": z, "episode_start": z, "goal": z},
        ...       "moved": torch.zeros(2), "tracker": {}, "learner": {}, "backtracking": {}, "map_counter": None}
        >>> check_neural_state(st, "ck.pt", 4, 16)
        Traceback (most recent call last):
        ...
        iql_torch.core.files.FileRefused: ck.pt: an invalid or tampered train-neural checkpoint: env_state cell holds 9 at flat index 0, outside 0..3
    """
    def ints(key, v, lo, hi=None):
        if not isinstance(v, torch.Tensor) or v.is_floating_point() or v.dtype == torch.bool or v.numel() == 0:
            return
        flat = v.flatten().to(torch.int64)
        bad = (flat < lo) if hi is None else (flat < lo) | (flat > hi)
        if bool(bad.any()):
            i = int(bad.nonzero()[0])
            raise _bad(path, f"{key} holds {int(flat[i])} at flat index {i}, outside {lo}..{'' if hi is None else hi}")

    env = data["env_state"]
    if not isinstance(env, dict):
        raise _bad(path, f"env_state is a {type(env).__name__}, not a dict")
    for k, v in env.items():
        hi = n_cells - 1 if k in ("cell", "episode_start", "goal") else max_steps if k == "t" else None
        if k != "rng_seed":
            ints(f"env_state {k}", v, 0, hi)
    moved = data["moved"]
    if isinstance(moved, torch.Tensor):
        _finite(path, "moved", "moved", moved)
        ints("moved", moved, 0)
        if bool((moved < 0).any()):
            raise _bad(path, "moved holds a negative step length")
    if data["map_counter"] is not None:
        ints("map_counter", data["map_counter"], 0)
    tracker = data["tracker"]
    for k, v in (tracker.items() if isinstance(tracker, dict) else ()):
        if isinstance(v, torch.Tensor):
            _finite(path, "its tracker", k, v, nan_ok=k == "last_octile")
            if not k.startswith(_HASHES):
                ints(f"tracker {k}", v, 1 if k == "episode" else -1)
    for where, tree in (("learner", data["learner"]), ("backtracking", data["backtracking"])):
        for k, v in _tensors(tree, where):
            _finite(path, "its tensors", k, v)


def _tensors(tree, prefix: str):
    """(key, tensor) of every tensor in a nested dict / list, the replay storage cut to its filled rows."""
    if isinstance(tree, torch.Tensor):
        yield prefix, tree
    elif isinstance(tree, dict):
        n = tree.get("_len") if isinstance(tree.get("_storage"), dict) else None
        for k, v in tree.items():
            if k == "_storage" and _int(n, 0) and isinstance(v, dict):
                for kk, t in v.items():
                    if isinstance(t, torch.Tensor):
                        yield f"{prefix}._storage.{kk}", t[:n]
                continue
            yield from _tensors(v, f"{prefix}.{k}")
    elif isinstance(tree, (list, tuple)):
        for i, v in enumerate(tree):
            yield from _tensors(v, f"{prefix}[{i}]")
