"""Captured blocks of the torch loop's sync-free mode: CUDA graphs or ``torch.compile``.

A block is ``sync_every`` steps and the booking that ends them, with no host sync. A
CUDA graph replays recorded kernels on the same storage, so a block must read and write
every state tensor in place: :func:`pin` notes each state tensor's storage when the
first block is captured and :func:`restore` moves tensors that an eager step rebound
back into it. :class:`CapturedBlock` warms up, captures and runs a block.

Example:
    >>> import torch
    >>> class Box:
    ...     def __init__(self): self.x = torch.zeros(2)
    >>> box = Box(); pins = pin([("x", box, "x", box.x)])
    >>> first = box.x
    >>> box.x = box.x + 1.0  # an eager step rebinds it
    >>> restore(pins)
    >>> box.x is first, first.tolist()
    (True, [1.0, 1.0])
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Iterable

import torch

__all__ = ["CapturedBlock", "SyncFreeBlocks", "pin", "restore", "held_tensors", "CAPTURE_MODES"]

CAPTURE_MODES = ("cuda-graph", "compile")
"""How a block can be captured (``TorchLoop(capture=...)``; None: eager)."""

Pins = list[tuple[object, str, torch.Tensor]]


def pin(slots: Iterable[tuple]) -> Pins:
    """``(owner, attribute, tensor)`` of each ``(key, owner, attribute, tensor)`` slot
    (:meth:`~iql_torch.train.LoopState.tensors`): the storage a captured block uses.

    Example:
        >>> class Box: pass
        >>> b = Box(); b.x = torch.ones(1)
        >>> pin([("x", b, "x", b.x)])[0][2] is b.x
        True
    """
    return [(owner, attr, t) for _, owner, attr, t in slots]


def restore(pins: Pins) -> None:
    """Copy every pinned attribute that was rebound to another tensor back into its pinned
    tensor, and bind that again (see the module example)."""
    for owner, attr, t in pins:
        new = getattr(owner, attr)
        if new is not t:
            t.copy_(new)
            setattr(owner, attr, t)


def held_tensors(*objs) -> list[torch.Tensor]:
    """The tensors each object holds directly: its attributes (a dataclass: its fields) and
    the values of its dict attributes, one level deep; ``None`` objects are skipped.

    Example:
        >>> class Box: pass
        >>> b = Box(); b.x, b.n, b.cache = torch.ones(1), 3, {8: torch.zeros(2)}
        >>> [tuple(t.shape) for t in held_tensors(b, None)]
        [(1,), (2,)]
    """
    out = []
    for obj in objs:
        if obj is None:
            continue
        if dataclasses.is_dataclass(obj):
            values = [getattr(obj, f.name) for f in dataclasses.fields(obj)]
        else:
            values = list(vars(obj).values())
        for v in values:
            if isinstance(v, torch.Tensor):
                out.append(v)
            elif isinstance(v, dict):
                out += [x for x in v.values() if isinstance(x, torch.Tensor)]
    return out


class CapturedBlock:
    """Run a block captured: warm-up blocks eagerly, then one capture, then replays.

    Args:
        block: runs one block eagerly (every state tensor written back into its pinned
            storage at the end, see :func:`restore`).
        mode: ``"cuda-graph"`` (recorded once into a ``torch.cuda.CUDAGraph``, then
            replayed: CUDA only) or ``"compile"`` (``torch.compile(fullgraph=True)`` of
            the block; on CUDA with ``mode="reduce-overhead"``, i.e. CUDA graphs of the
            fused kernels).
        device: where the block runs.
        inputs: called once at the capture: every tensor the block reads, which
            ``torch.compile`` may then treat as fixed storage (no copy per replay).
        compile_backend: the ``torch.compile`` backend (``"eager"`` only checks that a
            block traces whole).

    Warm-up blocks (one before compiling, two before recording a CUDA graph, on a side
    stream as CUDA graphs want) let lazily built caches exist before the capture, so
    they are not rebuilt inside it. Each call runs exactly one block.

    Example:
        >>> x = torch.zeros(3)
        >>> def block():
        ...     x.add_(1.0)
        >>> run = CapturedBlock(block, "compile", torch.device("cpu"), lambda: [x], compile_backend="eager")
        >>> for _ in range(3):
        ...     run()
        >>> x.tolist(), run.captured
        ([3.0, 3.0, 3.0], True)
    """

    def __init__(self, block: Callable[[], None], mode: str, device: torch.device,
                 inputs: Callable[[], list[torch.Tensor]], compile_backend: str = "inductor"):
        if mode not in CAPTURE_MODES:
            raise ValueError(f"capture must be None, 'cuda-graph' or 'compile', got {mode!r}")
        self.block, self.mode, self.device = block, mode, torch.device(device)
        self.inputs, self.compile_backend = inputs, compile_backend
        self.warm = 0
        self._run: Callable[[], None] | None = None

    @property
    def captured(self) -> bool:
        """Whether the block has been captured (later calls replay it)."""
        return self._run is not None

    def __call__(self) -> None:
        if self._run is None:
            if self.warm < (1 if self.mode == "compile" else 2):
                self.warm += 1
                self._eager()
                return
            self._run = self._capture()
        self._run()

    def _eager(self) -> None:
        if self.device.type != "cuda":
            self.block()
            return
        stream = torch.cuda.Stream()
        stream.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(stream):
            self.block()
        torch.cuda.current_stream().wait_stream(stream)

    def _capture(self) -> Callable[[], None]:
        cuda = self.device.type == "cuda"
        if self.mode == "compile":
            # fixed addresses: the state's in-place writes are allowed under CUDA graphs, and no
            # input (state, tables, per-env settings) is copied into the graph on each replay
            for t in self.inputs():
                torch._dynamo.mark_static_address(t)
            kw = {"mode": "reduce-overhead"} if cuda and self.compile_backend == "inductor" else {}
            return torch.compile(self.block, fullgraph=True, dynamic=False, backend=self.compile_backend, **kw)
        graph = torch.cuda.CUDAGraph()  # "cuda-graph": record one block; a replay runs it
        with torch.cuda.graph(graph):
            self.block()
        return graph.replay


class SyncFreeBlocks:
    """The sync-free mode's blocks, eager or captured: the part of
    :class:`~iql_torch.train.TorchLoop` that runs ``sync_every`` steps and their booking
    as one unit (a mixin: it uses the trainer's state, tables, ``_step`` and ``_book``).

    Example:
        >>> from iql_torch.train import TorchLoop
        >>> issubclass(TorchLoop, SyncFreeBlocks)
        True
    """

    def _block(self) -> None:
        """``sync_every`` steps and the booking that ends them, with every state tensor
        written back into the tensor object it started in (fixed addresses, what a CUDA
        graph replays)."""
        self._tables.eps = None
        for _ in range(self.sync_every):
            self._step()
        self._book()
        self._restore()

    def _restore(self) -> None:
        """Move state that an eager step rebound back into the pinned tensors."""
        restore(self._pins)
        self._tables.eps = None

    def _block_inputs(self) -> list[torch.Tensor]:
        """Every tensor a block reads: the state, the seeds, the problem and its tables, the
        step's tables, and what the explorer, learner and tracker hold."""
        s, f = self.state, self._tables
        return [t for _, _, _, t in s.tensors()] + [self.seed] + held_tensors(
            self.problem, self.problem.tables, f, f.headings, f.heuristic, self.explorer, s.learner, s.tracker)

    def _run_block(self) -> None:
        """Advance one block of ``sync_every`` steps with the captured block (built on first use)."""
        if self._pins is None:
            self._pins = pin(self.state.tensors())
        if self._captured is None:
            self._captured = CapturedBlock(self._block, self.capture, self.problem.device, self._block_inputs,
                                           self.compile_backend)
        self._captured()  # the first call(s) warm up eagerly
        self.state.steps_done += self.sync_every
