"""The functional core: small pure functions over batched tensors.

Everything here imports torch alone (``choices``, ``lazy`` and ``schema``: the standard library only). The TorchRL shell (``iql_torch.rl``)
and the fused trainer (``iql_torch.train``) both call these
functions, so each rule has exactly one implementation.

Its modules (docs/design.md maps them): ``rng``, ``grid``, ``explore``, ``td``, ``planning``,
``backtrack``, ``ebu``, ``tracking``, ``inplace``, ``files``, ``choices``, ``lazy`` and ``schema``.
"""
