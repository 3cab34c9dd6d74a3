"""Whole episodes out of the flat chains layout: :func:`split_chains` and :func:`pad_chains`.

``chains`` is a TensorDict [N] of transitions grouped by episode (contiguous, time order),
with int64 ``"episode_id"``, ``"env_index"`` and ``"chain_step"`` (0-based position in the
episode) -- what ``Backtracking`` hands over (the chains contract).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> chains = TensorDict({"episode_id": torch.tensor([7, 7, 3]), "chain_step": torch.tensor([0, 1, 0]),
    ...                      "reward": torch.tensor([[-1.0], [-2.0], [-3.0]])}, batch_size=[3])
    >>> [ep.batch_size[0] for ep in split_chains(chains)]
    [2, 1]
    >>> pad_chains(chains)["mask"].tolist()
    [[True, True], [True, False]]
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

__all__ = ["episode_bounds", "split_chains", "pad_chains"]


def episode_bounds(chains: TensorDictBase):
    """``(starts, lengths)``, int64 [E]: where each episode of ``chains`` begins and its length.

    Raises ``ValueError`` when ``chains`` is not 1-D, lacks a key, or an episode's
    ``chain_step`` is not ``0, 1, ..., L-1`` (episodes interleaved or out of time order).

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"episode_id": torch.tensor([1, 1, 1, 2]), "chain_step": torch.tensor([0, 1, 2, 0])}, [4])
        >>> [t.tolist() for t in episode_bounds(td)]
        [[0, 3], [3, 1]]
    """
    if chains.batch_dims != 1:
        raise ValueError(f"chains must be a TensorDict of batch size [N], got {tuple(chains.batch_size)}")
    for k in ("episode_id", "chain_step"):
        if k not in chains.keys(True):
            raise ValueError(f"chains lacks the key {k!r} (the chains layout has 'episode_id', 'env_index', 'chain_step')")
    ep = chains.get("episode_id").reshape(-1)
    step = chains.get("chain_step").reshape(-1).long()
    n = ep.shape[0]
    if n == 0:
        z = torch.zeros(0, dtype=torch.long, device=ep.device)
        return z, z.clone()
    new = torch.ones(n, dtype=torch.bool, device=ep.device)
    new[1:] = ep[1:] != ep[:-1]
    starts = new.nonzero().squeeze(1)
    lengths = torch.diff(starts, append=torch.tensor([n], device=ep.device))
    expected = torch.arange(n, device=ep.device) - starts.repeat_interleave(lengths)
    if not torch.equal(step, expected):
        bad = int((step != expected).nonzero()[0, 0])
        raise ValueError(f"chains: 'chain_step' is {int(step[bad])} at row {bad} (episode {int(ep[bad])}), expected "
                         f"{int(expected[bad])}: episodes must be contiguous, in time order, starting at step 0")
    if torch.unique(ep[starts]).numel() != starts.numel():
        raise ValueError("chains: an 'episode_id' occurs in two separate groups (episodes must be contiguous)")
    return starts, lengths


def split_chains(chains: TensorDictBase) -> list[TensorDictBase]:
    """One [L_i] TensorDict per episode of ``chains``, in their order (time order inside).

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"episode_id": torch.tensor([4, 5, 5]), "chain_step": torch.tensor([0, 0, 1])}, [3])
        >>> [ep["episode_id"].tolist() for ep in split_chains(td)]
        [[4], [5, 5]]
    """
    _, lengths = episode_bounds(chains)
    return list(chains.split(lengths.tolist(), 0)) if lengths.numel() else []


def pad_chains(chains: TensorDictBase, length: int | None = None) -> TensorDictBase:
    """The episodes of ``chains`` as a TensorDict [E, L] padded with zeros, plus bool ``mask`` [E, L].

    ``L`` is the longest episode, or ``length`` if given (an error if an episode is longer).
    Episodes come in the order of :func:`split_chains`; ``mask`` is True on real transitions.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"episode_id": torch.tensor([4, 5, 5]), "chain_step": torch.tensor([0, 0, 1]),
        ...                  "r": torch.tensor([1.0, 2.0, 3.0])}, [3])
        >>> p = pad_chains(td, length=3)
        >>> p.batch_size, p["r"].tolist()
        (torch.Size([2, 3]), [[1.0, 0.0, 0.0], [2.0, 3.0, 0.0]])
    """
    if "mask" in chains.keys():
        raise ValueError("chains already has a key 'mask'")
    starts, lengths = episode_bounds(chains)
    longest = int(lengths.max()) if lengths.numel() else 0
    if length is None:
        length = longest
    elif longest > length:
        raise ValueError(f"pad_chains: an episode has {longest} transitions, more than length={length}")
    e = starts.numel()
    pos = torch.arange(length, device=starts.device)
    mask = pos < lengths.unsqueeze(1)
    if e == 0:
        out = chains.unsqueeze(1).expand(0, length).clone()
    else:
        idx = torch.where(mask, starts.unsqueeze(1) + pos, 0)
        out = chains[idx].apply(lambda x: torch.where(mask.view(mask.shape + (1,) * (x.dim() - 2)), x,
                                                      torch.zeros((), dtype=x.dtype, device=x.device)))
    out.set("mask", mask)
    return out
