"""Reverse chains as data: :class:`Backtracking` turns collected transitions into whole episodes.

``Backtracking`` runs on what a collector yields (or ``env.rollout`` returns), in the main
process: ``chains = bt(td)``. It keeps every env's running episode in a per-env tensor
buffer (capacity = the env's step cap, like :class:`~iql_torch.core.backtrack.ChainMemory`)
across calls, and returns each episode that ended (terminated or truncated) within ``td``
whole, as one flat TensorDict ``[N]`` ready for ``ReplayBuffer.extend``: every key of the
collected transitions plus ``episode_id``, ``env_index`` and ``chain_step`` (int64 [N]).
Episodes are contiguous and in time order. Nothing is dropped whatever ``frames_per_batch``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.transforms import Transform

from .keys import require_keys, resolve_keys

__all__ = ["Backtracking"]

_SEP = "/"


class Backtracking(Transform):
    """Per-env episode buffers over collected data; ``bt(td)`` returns the episodes that ended, whole.

    Args:
        batch: the number of envs B (the product of the leading dims of what is collected:
            ``[B]``, ``[B, T]``, or ``[W, B_w, T]`` from a ``MultiSyncCollector`` of W
            workers, env index ``w * B_w + b``). A bool tensor [B] here is taken as
            ``record`` (the old ``Backtracking(record, capacity)`` form).
        capacity: the longest episode (the env's step cap, ``int(env.problem.max_steps.max())``).
        record: bool [B], the envs whose episodes are kept (default: all).
        in_keys: the keys read, for the roles :attr:`IN_ROLES` = ``("done", "learning")``
            (``done`` from ``"next"``; ``learning`` optional: an env records only while
            it is True, written by ``EpisodeTracking``); default: the role names.
        out_keys: the keys added to the chains, for :attr:`OUT_ROLES` =
            ``("episode_id", "env_index", "chain_step")``.

    ``episode_id`` is ``env_index * 2**32 + k`` for the env's k-th ended episode (0-based),
    unique within a run (``SliceSampler(traj_key="episode_id")``). Running episodes stay
    in the module and are part of its ``state_dict()``. It is no env transform any more:
    putting it in a ``TransformedEnv`` raises a ``TypeError`` saying where it goes.

    Example:
        >>> from iql_torch.rl import GridWorldEnv
        >>> env = GridWorldEnv(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
        >>> bt = Backtracking(batch=1, capacity=8)
        >>> td = env.rollout(4, lambda td: td.set("action", torch.tensor([0])), break_when_any_done=False)
        >>> chains = bt(td)           # east, east: the goal after 2 steps, then again after 2 more
        >>> chains["observation"].tolist(), chains["chain_step"].tolist(), chains["episode_id"].tolist()
        ([0, 1, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1])
        >>> chains["next", "terminated"].flatten().tolist()
        [False, True, False, True]
    """

    IN_ROLES = ("done", "learning")
    OUT_ROLES = ("episode_id", "env_index", "chain_step")

    def __init__(self, batch: "int | torch.Tensor", capacity: int, record: torch.Tensor | None = None, *,
                 in_keys=None, out_keys=None, device=None):
        if isinstance(batch, torch.Tensor):  # Backtracking(record, capacity)
            if record is not None:
                raise ValueError("Backtracking: give record once (batch=B, record=mask)")
            record, batch = batch, batch.shape[0]
        if int(capacity) < 1:
            raise ValueError(f"Backtracking: capacity must be >= 1, got {capacity}")
        ins = resolve_keys(self.IN_ROLES, in_keys, "Backtracking in_keys")
        outs = resolve_keys(self.OUT_ROLES, out_keys, "Backtracking out_keys")
        super().__init__(in_keys=ins, out_keys=outs)
        self._in, self._out = dict(zip(self.IN_ROLES, ins)), dict(zip(self.OUT_ROLES, outs))
        if record is None:
            record = torch.ones(batch, dtype=torch.bool, device=device)
        record = torch.as_tensor(record, device=device).to(torch.bool)
        if record.shape != (batch,):
            raise ValueError(f"Backtracking: record must be bool [{batch}], got {tuple(record.shape)}")
        self.batch, self.capacity = int(batch), int(capacity)
        self.register_buffer("record", record)
        self.register_buffer("length", torch.zeros(batch, dtype=torch.int64, device=record.device))
        self.register_buffer("episodes", torch.zeros(batch, dtype=torch.int64, device=record.device))
        self.buffer: TensorDictBase | None = None  # [B, capacity + 1] on first use (column capacity: scratch)

    # ------------------------------------------------------------------ no env transform
    def set_container(self, container) -> None:
        raise TypeError(
            "Backtracking is no longer an env transform: leave it out of the TransformedEnv and apply it "
            "to what the collector yields (chains = backtracking(td)), in the main process"
        )

    # ------------------------------------------------------------------ the work
    def _as_env_time(self, td: TensorDictBase) -> TensorDictBase:
        b = self.batch
        if td.batch_dims == 1:
            if td.shape[0] != b:
                raise ValueError(f"Backtracking: expected [{b}] or [{b}, T] transitions, got {tuple(td.shape)}")
            return td.unsqueeze(1)
        if td.batch_dims < 1 or td.shape[:-1].numel() != b:
            raise ValueError(f"Backtracking: expected [{b}] or [{b}, T] (or [W, {b} // W, T]) transitions, "
                             f"got {tuple(td.shape)}")
        return td.reshape(b, td.shape[-1])

    def _allocate(self, step: TensorDictBase) -> None:
        self._set_buffer(step.unsqueeze(1).expand(self.batch, self.capacity + 1).clone())

    def _set_buffer(self, buffer: TensorDictBase) -> None:
        self.buffer = buffer
        self._keys = list(buffer.keys(True, True))
        self._leaves = [buffer.get(k) for k in self._keys]  # written in place, leaf by leaf (fast)
        self._empty = None

    def _apply(self, fn, *args, **kwargs):
        out = super()._apply(fn, *args, **kwargs)  # the registered buffers (record, length, episodes)
        if self.buffer is not None and self.buffer.device != self.length.device:
            self._set_buffer(self.buffer.to(self.length.device))  # .to(device) moves the chains too
        return out

    def __getstate__(self):
        state = super().__getstate__()  # Transform's: a copy of __dict__
        state.pop("_leaves", None)  # views of the buffer: rebuilt on unpickling
        return state

    def __setstate__(self, state):
        super().__setstate__(state)
        if self.buffer is not None:
            self._set_buffer(self.buffer)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The episodes that ended in ``tensordict`` ([B] or [B, T], time order), whole; [N] (N may be 0).

        Example:
            >>> from iql_torch.rl import GridWorldEnv
            >>> env = GridWorldEnv(torch.zeros(1, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 0), max_steps=2)
            >>> bt = Backtracking(1, capacity=2)
            >>> policy = lambda td: td.set("action", torch.tensor([0]))
            >>> td = env.rollout(2, policy)                     # truncated after 2 steps
            >>> bt(td[:, 0]).shape                              # running: kept inside
            torch.Size([0])
            >>> c = bt(td[:, 1:])
            >>> c["chain_step"].tolist(), c["next", "truncated"].flatten().tolist()
            ([0, 1], [False, True])
        """
        require_keys(tensordict, [("next", self._in["done"])], "Backtracking", writer="GridWorldEnv")
        td = self._as_env_time(tensordict)
        if self.buffer is None:
            if td.shape[1] == 0:  # nothing to read the keys off
                raise ValueError(f"Backtracking: the first transitions must hold at least one step, got "
                                 f"{tuple(tensordict.shape)}")
            self._allocate(td[:, 0])
        out = [c for t in range(td.shape[1]) if (c := self._record(td[:, t])) is not None]
        if not out:
            if self._empty is None:
                self._empty = self._gather(torch.zeros(0, dtype=torch.int64, device=self.length.device))
            return self._empty.clone()
        return torch.cat(out) if len(out) > 1 else out[0]

    def _record(self, step: TensorDictBase) -> TensorDictBase | None:
        b, cap, k = self.batch, self.capacity, self._in
        learning = step.get(k["learning"], None)
        rec = self.record if learning is None else self.record & learning.reshape(b).to(torch.bool)
        full = rec & (self.length >= cap)
        if bool(full.any()):
            env = int(full.nonzero()[0])
            raise ValueError(f"Backtracking: env {env}'s episode is longer than capacity={cap}; "
                             "give the env's step cap (int(env.problem.max_steps.max()))")
        rows = torch.arange(b, device=self.length.device)
        pos = torch.where(rec, self.length, cap)  # column cap: scratch for envs that do not record
        for key, leaf in zip(self._keys, self._leaves):
            value = step.get(key, None)
            if value is None:
                raise KeyError(f"Backtracking: the collected transitions lack key {key!r} that earlier calls "
                               "had (collect the same keys every time)")
            leaf[rows, pos] = value
        self.length += rec.to(torch.int64)
        done = step["next", k["done"]].reshape(b).to(torch.bool)
        if not bool(done.any()):
            return None
        ended = (done & rec & (self.length > 0)).nonzero().flatten()
        chains = self._gather(ended) if ended.numel() else None
        self.length.masked_fill_(done, 0)
        self.episodes += done.to(torch.int64)
        return chains

    def _gather(self, envs: torch.Tensor) -> TensorDictBase:
        lens = self.length[envs]
        rows = torch.repeat_interleave(envs, lens)
        starts = torch.repeat_interleave(lens.cumsum(0) - lens, lens)
        cols = torch.arange(rows.numel(), device=rows.device) - starts
        chains = self.buffer[rows, cols]
        o = self._out
        chains.set(o["episode_id"], rows * 2**32 + self.episodes[rows])
        chains.set(o["env_index"], rows)
        chains.set(o["chain_step"], cols)
        return chains

    # ------------------------------------------------------------------ checkpoints
    def _save_to_state_dict(self, destination, prefix, keep_vars):
        super()._save_to_state_dict(destination, prefix, keep_vars)
        if self.buffer is not None:
            for key, value in self.buffer.items(True, True):
                key = (key,) if isinstance(key, str) else key
                destination[prefix + "buffer." + _SEP.join(key)] = value

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        mine = {k: v for k, v in state_dict.items() if k.startswith(prefix + "buffer.")}
        if mine:
            flat = {tuple(k[len(prefix) + 7:].split(_SEP)): v for k, v in mine.items()}
            data = TensorDict({}, batch_size=[self.batch, self.capacity + 1], device=self.length.device)
            for key, value in flat.items():
                data.set(key if len(key) > 1 else key[0], value.to(self.length.device))
            self._set_buffer(data)
        rest = {k: v for k, v in state_dict.items() if k not in mine}
        super()._load_from_state_dict(rest, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)
