"""Animated GIFs (Pillow): an episode on the value heatmap, and the learning progress.

:func:`episode_gif` walks an episode over the value heatmap; :func:`learning_snapshots`
trains one env again on its own (the same numbers as in its batch) for its Q-tables every N
episodes, and :func:`learning_gif` draws them.

Frames are drawn on one Agg figure of ``panel`` inches at ``dpi`` (the GIF's pixel size is
the figure's), updated in place. Pillow ships with matplotlib, so no other package is needed.

Example:
    >>> import torch, tempfile
    >>> from pathlib import Path
    >>> from iql_torch.world import GridProblem
    >>> p = GridProblem.build(torch.zeros(3, 4, dtype=torch.bool), starts=(0, 0), goals=(3, 2))
    >>> q = torch.zeros(12, 8); q[:, 7] = 1.0; q[:, 0] = 0.5        # south-east, else east
    >>> gif = episode_gif(q, p, Path(tempfile.mkdtemp()) / "ep.gif")
    >>> from PIL import Image
    >>> Image.open(gif).n_frames                                     # (0,0) (1,1) (2,2) (3,2)
    4
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch

from iql_torch.learn import resolve_algos
from iql_torch.train import TorchLoop, NativeLoop, TrainSettings, per_env_seeds, resolve_backend, subset_problem
from iql_torch.core.files import write_atomic
from iql_torch.world import AGENT, GridProblem

from .defaults import SNAPSHOT_EVERY
from .figures import PANEL_INCHES, make_parent, rgb_fraction, frame_axes, greedy_or_none, draw_endpoints, env_endpoints, new_figure
from .values import action_values, env_list, state_values

__all__ = ["save_gif", "visit_counts", "episode_gif", "learning_snapshots", "learning_gif", "Snapshot"]


def save_gif(frames, path, fps: float = 4.0) -> Path:
    """Write RGB frames (``uint8 [H, W, 3]`` each, all one size) as a looping GIF; returns the path.

    Every frame lasts ``1 / fps`` s, the last one 1 s more.

    Example:
        >>> import tempfile
        >>> from PIL import Image
        >>> f = [np.full((4, 6, 3), v, np.uint8) for v in (0, 128, 255)]
        >>> im = Image.open(save_gif(f, Path(tempfile.mkdtemp()) / "a.gif"))
        >>> im.size, im.n_frames
        ((6, 4), 3)
    """
    from PIL import Image

    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"save_gif: {path.name}: give a .gif file name")
    frames = [np.asarray(f) for f in frames]
    if not frames:
        raise ValueError("save_gif: no frames")
    shape = frames[0].shape
    for k, f in enumerate(frames):
        if f.dtype != np.uint8 or f.ndim != 3 or f.shape[-1] != 3 or f.shape != shape:
            raise ValueError(f"save_gif: frame {k} is {f.dtype} {f.shape}; every frame must be uint8 {shape}")
    if not fps > 0:
        raise ValueError(f"save_gif: fps must be > 0, got {fps}")
    ms = max(20, int(round(1000 / fps)))
    durations = [ms] * len(frames)
    durations[-1] += 1000
    images = [Image.fromarray(f) for f in frames]
    make_parent(path)
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=durations, loop=0,
                   optimize=False, disposal=1)
    return write_atomic(path, buf.getvalue())


def visit_counts(cells, n_cells: int) -> torch.Tensor:
    """How often each cell occurs in ``cells`` (flat cells, or (x, y) pairs with ``n_cells = (H, W)``): int64 [S].

    Example:
        >>> visit_counts(torch.tensor([0, 1, 1, 3]), 4).tolist()
        [1, 2, 0, 1]
        >>> visit_counts([(0, 0), (1, 1), (1, 1)], (2, 2)).tolist()
        [1, 0, 0, 2]
    """
    if isinstance(n_cells, tuple):
        h, w = n_cells
        xy = [(int(x), int(y)) for x, y in cells]
        off = next((k for k, (x, y) in enumerate(xy) if not (0 <= x < w and 0 <= y < h)), None)
        if off is not None:  # (W, 0) would count as cell (0, 1)
            raise ValueError(f"visit_counts: cells[{off}] = {xy[off]} is off the {w}x{h} grid")
        cells = [y * w + x for x, y in xy]
        n_cells = h * w
    c = torch.as_tensor(cells, dtype=torch.int64).reshape(-1)
    if c.numel() and (int(c.min()) < 0 or int(c.max()) >= n_cells):
        raise ValueError(f"visit_counts: cells must lie in 0..{n_cells - 1}")
    return torch.bincount(c, minlength=n_cells)


class _Canvas:
    """One heatmap panel with a path line, an agent marker and a title, redrawn per frame."""

    def __init__(self, problem: GridProblem, b: int, values: np.ndarray, vmin: float, vmax: float,
                 panel: float, dpi: int, cmap: str):
        import matplotlib

        self.problem = problem
        h = panel * problem.height / problem.width
        self.fig = new_figure(panel + 0.9, h + 0.45, dpi)
        ax = self.ax = self.fig.add_subplot()
        cm = matplotlib.colormaps[cmap].with_extremes(bad="black")
        self.im = ax.imshow(np.ma.masked_invalid(values), cmap=cm, vmin=vmin, vmax=vmax, interpolation="nearest",
                            extent=(-0.5, problem.width - 0.5, problem.height - 0.5, -0.5), zorder=0)
        frame_axes(ax, problem.height, problem.width, grid=False)
        self.fig.colorbar(self.im, ax=ax, shrink=0.85, label="V(s)")
        _, start, goal = env_endpoints(problem, b)
        draw_endpoints(ax, start, goal)
        (self.line,) = ax.plot([], [], color="white", lw=1.6, alpha=0.9, zorder=5)
        (self.agent,) = ax.plot([], [], "o", color=rgb_fraction(AGENT), ms=9, mec="white", mew=1.0, zorder=7)
        self.title = ax.set_title("", fontsize=8)

    def frame(self, title: str, path=None, agent=None, values=None) -> np.ndarray:
        if values is not None:
            self.im.set_data(np.ma.masked_invalid(values))
        xy = np.asarray(path if path else np.zeros((0, 2)), dtype=float).reshape(-1, 2)
        self.line.set_data(xy[:, 0], xy[:, 1])
        self.agent.set_data([] if agent is None else [agent[0]], [] if agent is None else [agent[1]])
        self.title.set_text(title)
        self.fig.canvas.draw()
        self.fig.set_layout_engine("none")  # the layout of the first frame holds for all: much faster
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()


def _range(values: list[np.ndarray]) -> tuple[float, float]:
    finite = np.concatenate([v[np.isfinite(v)] for v in values] or [np.zeros(0)])
    if finite.size == 0:
        return 0.0, 1.0
    lo, hi = float(finite.min()), float(finite.max())
    return (lo, hi) if hi > lo else (lo - 0.5, hi + 0.5)


def episode_gif(source, problem: GridProblem, path, env: int = 0, *, cells=None, fps: float = 4.0,
                panel: float = PANEL_INCHES, dpi: int = 100, cmap: str = "viridis") -> Path:
    """A GIF of one episode of env ``env`` over its value heatmap, one frame per cell visited.

    The episode is the greedy rollout of ``source`` from the start (what the learned
    policy does), or ``cells``: any episode as (x, y) cells (e.g. a TorchRL rollout's
    ``position``). The trail so far is drawn in white, the agent in blue. ``source`` may be
    None with ``cells`` (a plain map then, values 0). The frames are
    ``int((panel + 0.9) * dpi)`` x ``int((panel * H / W + 0.45) * dpi)`` pixels (the panel and
    its colour bar), as :func:`learning_gif`'s.

    Example:
        >>> import tempfile
        >>> p = GridProblem.build(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
        >>> gif = episode_gif(None, p, Path(tempfile.mkdtemp()) / "e.gif", cells=[(0, 0), (1, 1), (2, 0)], dpi=50)
        >>> from PIL import Image
        >>> im = Image.open(gif); im.size, im.n_frames
        ((245, 155), 3)
    """
    (b,) = env_list(env, problem.batch)
    if source is None and cells is None:
        raise ValueError("episode_gif: give a value source, or the episode's cells")
    if source is not None:
        q = action_values(source, problem)
        values = state_values(q, problem)[b].numpy()
    else:
        q = None
        obs, _, _ = env_endpoints(problem, b)
        values = np.where(obs, np.nan, 0.0)
    if cells is None:
        g = greedy_or_none(q, problem)
        if g is None:
            raise ValueError("episode_gif: a problem with random starts or goals has no single greedy episode; give cells=")
        cells = g.path(b, problem.width)
    cells = [tuple(int(v) for v in c) for c in cells]
    if not cells:
        raise ValueError("episode_gif: the episode has no cells")
    H, W = problem.height, problem.width
    off = next((k for k, c in enumerate(cells) if len(c) != 2 or not (0 <= c[0] < W and 0 <= c[1] < H)), None)
    if off is not None:
        raise ValueError(f"episode_gif: cells[{off}] = {cells[off]} is not an (x, y) on the {W}x{H} grid")
    lo, hi = _range([values])
    canvas = _Canvas(problem, b, values, lo, hi, panel, dpi, cmap)
    n = len(cells) - 1
    frames = [canvas.frame(f"step {t}/{n}", cells[: t + 1], cells[t]) for t in range(len(cells))]
    return save_gif(frames, path, fps)


class Snapshot:
    """One learning snapshot: ``episodes`` run so far and the Q-table ``q`` [S, A] then.

    Example:
        >>> s = Snapshot(10, torch.zeros(4, 8)); s.episodes, tuple(s.q.shape)
        (10, (4, 8))
    """

    def __init__(self, episodes: int, q: torch.Tensor):
        self.episodes, self.q = int(episodes), q

    def __repr__(self) -> str:
        return f"Snapshot(episodes={self.episodes}, q={tuple(self.q.shape)})"


def learning_snapshots(problem: GridProblem, algos, settings: TrainSettings | None = None, seed=0, env: int = 0,
                       every: int = SNAPSHOT_EVERY, backend: str = "auto") -> list[Snapshot]:
    """Q-tables of env ``env`` after 0, N, 2N, ... episodes and at its end (``every`` = N).

    Trains env ``env`` of the batch alone, again, with its own config and seed (``algos``
    and ``seed`` as for :func:`~iql_torch.train.train_tabular`, for the whole batch): its
    numbers are those it had in the batch. Either loop (:class:`~iql_torch.train.TrainLoop`)
    is advanced N episodes at a time.

    Example:
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=2)
        >>> snaps = learning_snapshots(p, ["cql", "iql"], TrainSettings(max_episodes=30), seed=0, env=1, every=10)
        >>> [s.episodes for s in snaps][:3], tuple(snaps[-1].q.shape)
        ([0, 10, 20], (9, 8))
    """
    (b,) = env_list(env, problem.batch)
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"every must be an int >= 1 (episodes between snapshots), got {every!r}")
    settings = settings or TrainSettings()
    cfg = [resolve_algos(algos, problem.batch)[b]]
    one_seed = [int(per_env_seeds(seed, problem.batch)[b])]
    sub = subset_problem(problem, [b]).to("cpu")
    loop = NativeLoop(sub, cfg, settings, one_seed) if resolve_backend(backend, sub) == "native" else \
        TorchLoop(sub, cfg, settings, seed=one_seed)
    loop.start()
    snaps = [Snapshot(0, loop.q[0].clone())]
    while not loop.done:
        loop.advance(every)
        snaps.append(Snapshot(int(loop.episodes_run[0]), loop.q[0].clone()))
    return snaps


def learning_gif(snapshots, problem: GridProblem, path, env: int = 0, *, fps: float = 2.0,
                 panel: float = PANEL_INCHES, dpi: int = 100, cmap: str = "viridis", label: str = "") -> Path:
    """A GIF of the learning progress of env ``env``: its value heatmap and greedy path at each
    snapshot (:func:`learning_snapshots`), one frame per snapshot, on one colour scale.

    Example:
        >>> import tempfile
        >>> p = GridProblem.build(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2))
        >>> snaps = learning_snapshots(p, "iql", TrainSettings(max_episodes=20), every=5)
        >>> from PIL import Image
        >>> Image.open(learning_gif(snaps, p, Path(tempfile.mkdtemp()) / "l.gif", dpi=40)).n_frames == len(snaps)
        True
    """
    (b,) = env_list(env, problem.batch)
    snapshots = list(snapshots)
    if not snapshots:
        raise ValueError("learning_gif: no snapshots")
    one = subset_problem(problem, [b]).to("cpu")
    values, paths = [], []
    for s in snapshots:
        q = action_values(s.q, one)
        values.append(state_values(q, one)[0].numpy())
        g = greedy_or_none(q, one)
        paths.append(None if g is None else (g.path(0, one.width), bool(g.reached[0])))
    lo, hi = _range(values)
    canvas = _Canvas(one, 0, values[0], lo, hi, panel, dpi, cmap)
    head = f"{label}: " if label else ""
    frames = []
    for s, v, p in zip(snapshots, values, paths):
        what = "" if p is None else ("greedy path reaches the goal" if p[1] else "greedy path does not reach the goal")
        frames.append(canvas.frame(f"{head}after {s.episodes} episodes; {what}", p[0] if p else None, values=v))
    return save_gif(frames, path, fps)
