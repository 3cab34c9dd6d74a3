"""Reverse chains as data: :class:`Backtracking` turns collected transitions into whole episodes.

``Backtracking`` runs on what a collector yields (or ``env.rollout`` returns), in the main
process: ``chains = bt(td)``. It keeps every env's running episode in a per-env tensor
buffer (capacity = the env's step cap, like :class:`~iql_torch.core.backtrack.ChainMemory`)
across calls, and returns each episode that ended (terminated or truncated) within ``td``
whole, as one flat TensorDict ``[N]`` ready for ``ReplayBuffer.extend``: every key of the
collected transitions plus ``episode_id``, ``env_index`` and ``chain_step`` (int64 [N]).
Episodes are contiguous and in time order. Nothing is dropped whatever ``frames_per_batch``.

Which running episode a step extends: on data that holds every env at once (``env.rollout``,
a ``Collector``, a ``MultiSyncCollector``'s ``[W, B_w, T]``) the env index; on batches that
hold only some of the envs (a ``MultiAsyncCollector`` yields one worker's ``[B_w, T]`` at a
time, workers in any order) the trajectory id TorchRL's collectors write,
``("collector", "traj_ids")`` (unique across workers: they draw from one shared pool), so
a chain never mixes two workers' steps whatever their order and batch sizes.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.transforms import Transform

from .keys import require_keys, resolve_keys

__all__ = ["Backtracking"]

_SEP = "/"
_NO_TRAJ = (" (a call with fewer envs, e.g. one MultiAsyncCollector worker's batch, is keyed by the collector's "
            "trajectory ids: collect with track_traj_ids=True, the default)")


class _TrajSlots(torch.nn.Module):
    """Which running-episode slot each trajectory id holds (for batches of some workers' envs only)."""

    def __init__(self, batch: int, device=None):
        super().__init__()
        full = torch.full((batch,), -1, dtype=torch.int64, device=device)
        self.register_buffer("traj", full)  # the trajectory id in each slot (-1: free)
        self.register_buffer("last_use", torch.zeros_like(full))  # the call that last extended it
        self.register_buffer("origin", full.clone())  # the env index (in its worker's batch) it came from
        self.calls = 1

    def slots(self, ids: torch.Tensor, length: torch.Tensor, rec: torch.Tensor, cap: int) -> torch.Tensor:
        """Each row's slot (-1: a row that neither continues an episode nor records); new ids get free slots."""
        traj, n_slots = self.traj, self.traj.numel()
        ids = ids.to(traj.device).contiguous()
        srt, perm = traj.sort()
        pos = torch.searchsorted(srt, ids).clamp_max(n_slots - 1)
        found = (srt[pos] == ids) & (ids >= 0)
        slot = torch.where(found, perm[pos], -1)
        new = ~found & rec
        k = int(new.sum())
        if k:
            free = (traj < 0).nonzero().flatten()
            if free.numel() < k:  # trajectories their collector dropped unended: the least recently extended
                used = torch.zeros(n_slots, dtype=torch.bool, device=traj.device)
                used[slot[found]] = True
                cand = (~used & (traj >= 0)).nonzero().flatten()
                evict = cand[self.last_use[cand].argsort(stable=True)][: k - free.numel()]
                if free.numel() + evict.numel() < k:
                    raise ValueError(f"Backtracking: more than batch={n_slots} episodes running at once; give "
                                     "batch= the number of envs over all workers")
                length[evict] = 0
                free = torch.cat([free, evict])
            slot[new] = free[:k]
            traj[slot[new]] = ids[new]
        self.last_use[slot[slot >= 0]] = self.calls
        return slot


class Backtracking(Transform):
    """Per-env episode buffers over collected data; ``bt(td)`` returns the episodes that ended, whole.

    Args:
        batch: the number of envs B (the product of the leading dims of what is collected:
            ``[B]``, ``[B, T]``, or ``[W, B_w, T]`` from a ``MultiSyncCollector`` of W
            workers, env index ``w * B_w + b``).
        capacity: the longest episode (the env's step cap, ``int(env.problem.max_steps.max())``).
        record: bool [B], the envs whose episodes are kept (default: all).
        in_keys: the keys read, for the roles :attr:`IN_ROLES` = ``("done", "learning")``
            (``done`` from ``"next"``; ``learning`` optional: an env records only while
            it is True, written by ``EpisodeTracking``); default: the role names.
        out_keys: the keys added to the chains, for :attr:`OUT_ROLES` =
            ``("episode_id", "env_index", "chain_step")``.
        traj_key: the trajectory-id key (default ``("collector", "traj_ids")``, what TorchRL's
            collectors write with ``track_traj_ids=True``, their default), read only when a
            call holds fewer than ``batch`` envs: then ``batch`` is the number of envs over all
            workers (the most episodes running at once), running episodes are keyed by
            trajectory id, ``env_index`` is the env's index in its worker's batch and
            ``record`` must be the same for every worker. A trajectory that is dropped by
            its collector without ending (a collector ``reset()`` or ``set_seed()``) is
            dropped here too, when its slot is needed.

    ``episode_id`` is ``env_index * 2**32 + k`` for the env's k-th ended episode (0-based),
    unique within a run (``SliceSampler(traj_key="episode_id")``; with trajectory ids, the
    running-episode slot in place of the env index). Running episodes stay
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

    def __init__(self, batch: int, capacity: int, record: torch.Tensor | None = None, *,
                 in_keys=None, out_keys=None, device=None, traj_key=("collector", "traj_ids")):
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
        self.traj_key = traj_key
        self._keyed = _TrajSlots(batch, record.device)  # used only for calls holding fewer than batch envs
        # each env's last trajectory id (-1: unknown; not saved: a resumed run's collector numbers afresh)
        self.register_buffer("_last_traj", torch.full((batch,), -1, dtype=torch.int64, device=record.device),
                             persistent=False)
        self.buffer: TensorDictBase | None = None  # [B, capacity + 1] on first use (column capacity: scratch)

    # ------------------------------------------------------------------ not an env transform
    def set_container(self, container) -> None:
        raise TypeError(
            "Backtracking is not an env transform: leave it out of the TransformedEnv and apply it "
            "to what the collector yields (chains = backtracking(td)), in the main process"
        )

    # ------------------------------------------------------------------ the work
    def _as_env_time(self, td: TensorDictBase) -> TensorDictBase:
        b = self.batch
        if td.batch_dims >= 1 and td.shape[:max(1, td.batch_dims - 1)].numel() < b \
                and td.get(self.traj_key, None) is not None:  # some workers' envs: keyed by trajectory
            n = td.shape[:max(1, td.batch_dims - 1)].numel()
            return td.reshape(n, 1) if td.batch_dims == 1 else td.reshape(n, td.shape[-1])
        if td.batch_dims == 1:
            if td.shape[0] != b:
                raise ValueError(f"Backtracking: expected [{b}] or [{b}, T] transitions, got {tuple(td.shape)}"
                                 f"{_NO_TRAJ if td.shape[0] < b else ''}")
            return td.unsqueeze(1)
        if td.batch_dims < 1 or td.shape[:-1].numel() != b:
            short = td.batch_dims >= 1 and td.shape[:-1].numel() < b
            raise ValueError(f"Backtracking: expected [{b}] or [{b}, T] (or [W, {b} // W, T]) transitions, "
                             f"got {tuple(td.shape)}{_NO_TRAJ if short else ''}")
        return td.reshape(b, td.shape[-1])

    def _allocate(self, step: TensorDictBase) -> None:
        if step.shape[0] != self.batch:  # one worker's envs: its first row as the template
            step = step[:1]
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
        workers = tensordict.shape[0] if tensordict.batch_dims == 3 else None
        if self.buffer is None:
            if td.shape[1] == 0:  # nothing to read the keys off
                raise ValueError(f"Backtracking: the first transitions must hold at least one step, got "
                                 f"{tuple(tensordict.shape)}")
            self._allocate(td[:, 0])
        if td.shape[0] < self.batch:  # some workers' envs: each step's slots from its trajectory ids
            rec = self._worker_record(td.shape[0])
            out = []
            self._keyed.calls = int(self._keyed.last_use.max()) + 1
            for t in range(td.shape[1]):
                step = td[:, t]
                slots = self._keyed.slots(step.get(self.traj_key).reshape(-1), self.length, rec, self.capacity)
                if (c := self._record(step, slots, rec)) is not None:
                    out.append(c)
        elif td.shape[1] > 1 and (block := self._record_block(td)) is not False:
            out = [] if block is None else [block]
        else:
            out = [c for t in range(td.shape[1]) if (c := self._record(td[:, t], workers=workers)) is not None]
        if not out:
            if self._empty is None:
                self._empty = self._gather(torch.zeros(0, dtype=torch.int64, device=self.length.device))
            return self._empty.clone()
        return torch.cat(out) if len(out) > 1 else out[0]

    def _worker_record(self, n: int) -> torch.Tensor:
        """``record`` for one worker's n envs (the same for every worker, or an error)."""
        if self.batch % n or not bool((self.record.view(-1, n) == self.record[:n]).all()):
            raise ValueError(f"Backtracking: a batch of {n} envs keyed by trajectory id needs a record that is "
                             f"the same for every worker's {n} envs (batch={self.batch})")
        return self.record[:n]

    def _record_block(self, td: TensorDictBase) -> "TensorDictBase | None | bool":
        """All T steps of ``td`` [B, T] at once: the chains, buffer and counters of :meth:`_record` step by step.

        False where it does not apply (trajectory ids, a missing key, another device, an episode
        over capacity: the step-by-step path handles those, errors included).
        """
        cap, k, dev = self.capacity, self._in, self.length.device
        n, steps = td.shape
        values = [td.get(key, None) for key in self._keys]
        if td.get(self.traj_key, None) is not None or any(v is None or v.device != dev for v in values):
            return False
        rec = self.record.unsqueeze(1).expand(n, steps)
        if (learning := td.get(k["learning"], None)) is not None:
            rec = rec & learning.reshape(n, steps).to(torch.bool)
        done = td.get(("next", k["done"])).reshape(n, steps).to(torch.bool)
        r, d = rec.to(torch.int64), done.to(torch.int64)
        seg = d.cumsum(1) - d  # the episodes each env ended before step t
        before = r.cumsum(1) - r
        start = torch.ones_like(done)
        start[:, 1:] = done[:, :-1]
        length = torch.where(seg == 0, self.length.unsqueeze(1), 0) + before - torch.where(start, before, 0).cummax(1).values
        if bool((rec & (length >= cap)).any()):
            return False
        chains = self._block_chains(td, rec, done, seg, length)
        pos = torch.where(rec, length, cap)
        last = torch.full((n, cap + 1), -1, dtype=torch.int64, device=dev)  # the last step writing each cell
        last.scatter_reduce_(1, pos, torch.arange(steps, device=dev).expand(n, steps), "amax")
        rows, cols = (last >= 0).nonzero(as_tuple=True)
        at = last[rows, cols]
        for leaf, value in zip(self._leaves, values):
            leaf[rows, cols] = value[rows, at]
        self.length.copy_(torch.where(done[:, -1], 0, length[:, -1] + r[:, -1]))
        self.episodes += d.sum(1)
        return chains

    def _block_chains(self, td, rec, done, seg, length) -> TensorDictBase | None:
        """The episodes ending in the block, in :meth:`_record`'s order (by end step, then env): their
        steps before the block from the buffer, the others from ``td``."""
        n, steps = td.shape
        dev = self.length.device
        end_t, end_e = (done & rec).t().nonzero(as_tuple=True)  # by step, then env
        if end_e.numel() == 0:
            return None
        end_seg = seg[end_e, end_t]
        rank = torch.full((n, steps + 1), -1, dtype=torch.int64, device=dev)
        rank[end_e, end_seg] = torch.arange(end_e.numel(), device=dev)
        old = torch.where(end_seg == 0, self.length[end_e], 0)  # each chain's steps from earlier calls
        old_rows = torch.repeat_interleave(end_e, old)
        old_rank = torch.repeat_interleave(torch.arange(end_e.numel(), device=dev), old)
        old_cols = torch.arange(old_rows.numel(), device=dev) - torch.repeat_interleave(old.cumsum(0) - old, old)
        step_rank = rank.gather(1, seg)
        new_e, new_t = (rec & (step_rank >= 0)).nonzero(as_tuple=True)
        new_rank, new_cols = step_rank[new_e, new_t], length[new_e, new_t]
        new = td.select(*self._keys)[new_e, new_t]
        for key, leaf in zip(self._keys, self._leaves):
            if new.get(key).dtype != leaf.dtype:
                new.set(key, new.get(key).to(leaf.dtype))
        rows, cols = torch.cat([old_rows, new_e]), torch.cat([old_cols, new_cols])
        order = torch.cat([old_rank, new_rank]).mul(self.capacity + 1).add(cols).argsort()
        chains = torch.cat([self.buffer[old_rows, old_cols], new])[order]
        rows, cols, ranks = rows[order], cols[order], torch.cat([old_rank, new_rank])[order]
        o = self._out
        chains.set(o["episode_id"], rows * 2**32 + self.episodes[rows] + end_seg[ranks])
        chains.set(o["env_index"], rows)
        chains.set(o["chain_step"], cols)
        return chains

    def _record(self, step: TensorDictBase, slots: torch.Tensor | None = None, record=None,
                workers: int | None = None) -> TensorDictBase | None:
        cap, k = self.capacity, self._in
        n = step.shape[0]
        learning = step.get(k["learning"], None)
        record = self.record if record is None else record
        rec = record if learning is None else record & learning.reshape(n).to(torch.bool)
        rows = torch.arange(n, device=self.length.device) if slots is None else slots.clamp_min(0)
        length = self.length if slots is None else self.length[rows]
        full = rec & (length >= cap)
        if bool(full.any()):
            env = int(full.nonzero()[0])
            if slots is not None:
                who = (f"trajectory {int(step.get(self.traj_key).reshape(-1)[env])} (env {env} of a {n}-env batch "
                       "from one worker)")
            elif workers is not None:
                who = f"worker {env // (n // workers)}'s env {env % (n // workers)} (env {env})"
            else:
                who = f"env {env}'s episode"
            raise ValueError(f"Backtracking: {who} is longer than capacity={cap}; "
                             "give the env's step cap (int(env.problem.max_steps.max()))")
        if slots is None and (ids := step.get(self.traj_key, None)) is not None:
            self._check_same_trajectory(ids.reshape(n).to(self.length.device), workers)
        pos = torch.where(rec, length, cap)  # column cap: scratch for envs that do not record
        for key, leaf in zip(self._keys, self._leaves):
            value = step.get(key, None)
            if value is None:
                raise KeyError(f"Backtracking: the collected transitions lack key {key!r} that earlier calls "
                               "had (collect the same keys every time)")
            leaf[rows, pos] = value
        done = step["next", k["done"]].reshape(n).to(torch.bool)
        if slots is not None:
            self.length[rows[rec]] += 1
            self._keyed.origin[rows[rec]] = rec.nonzero().flatten()
            if not bool(done.any()):
                return None
            ended = rows[done & rec & (self.length[rows] > 0)]
            chains = self._gather(ended, self._keyed.origin[ended]) if ended.numel() else None
            over = rows[done & (slots >= 0)]
            self.length[over] = 0
            self.episodes[over] += 1
            self._keyed.traj[over] = -1
            return chains
        self.length += rec.to(torch.int64)
        if not bool(done.any()):
            return None
        ended = (done & rec & (self.length > 0)).nonzero().flatten()
        chains = self._gather(ended) if ended.numel() else None
        self.length.masked_fill_(done, 0)
        self.episodes += done.to(torch.int64)
        return chains

    def _check_same_trajectory(self, ids: torch.Tensor, workers: int | None) -> None:
        """A running episode continues only with its own trajectory id (else two workers' envs share an index)."""
        last = self._last_traj
        bad = (last >= 0) & (self.length > 0) & (ids != last)
        if bool(bad.any()):
            env = int(bad.nonzero()[0])
            raise ValueError(
                f"Backtracking: env {env}'s running episode (trajectory {int(last[env])}) continues as trajectory "
                f"{int(ids[env])}: the batches come from several workers whose envs share this index (give batch= "
                f"the number of envs over all workers, W * B_w, so that each worker's batch is keyed by trajectory "
                f"id), or the collector was reset mid-episode (start a new Backtracking)")
        last.copy_(ids)

    def _gather(self, envs: torch.Tensor, env_index: torch.Tensor | None = None) -> TensorDictBase:
        lens = self.length[envs]
        rows = torch.repeat_interleave(envs, lens)
        starts = torch.repeat_interleave(lens.cumsum(0) - lens, lens)
        cols = torch.arange(rows.numel(), device=rows.device) - starts
        chains = self.buffer[rows, cols]
        o = self._out
        chains.set(o["episode_id"], rows * 2**32 + self.episodes[rows])
        chains.set(o["env_index"], rows if env_index is None else torch.repeat_interleave(env_index, lens))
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
