"""Figures of what a learner learned, one panel per env: state values, greedy policy arrows,
visit counts, and the learned path against the exact optimum.

Every function returns a matplotlib ``Figure`` drawn on the Agg canvas (no pyplot, no global
backend change); :func:`save_figure` writes it as PNG or SVG. ``envs`` picks the envs of
the batch to draw (an int, a list, default env 0): one panel each, in a grid. The drawn
arrays are the ones :func:`~iql_torch.viz.state_values` and
:func:`~iql_torch.viz.greedy_actions` return (read them back from the panels:
``ax.images[0].get_array()``, the quiver's ``U``/``V``).

Example:
    >>> import torch, tempfile
    >>> from pathlib import Path
    >>> from iql_torch.world import GridProblem
    >>> p = GridProblem.build(torch.zeros(4, 5, dtype=torch.bool), starts=(0, 0), goals=(4, 3))
    >>> q = torch.randn(20, 8)
    >>> fig = heatmap_figure(q, p)
    >>> save_figure(fig, Path(tempfile.mkdtemp()) / "v.svg").suffix
    '.svg'
"""

from __future__ import annotations

import io
import math
import textwrap
from pathlib import Path

import numpy as np
import torch

from iql_torch.core.files import write_atomic
from iql_torch.core.grid import action_deltas
from iql_torch.learn import greedy_paths
from iql_torch.world import GOAL, PATH_COLOURS, START, EndpointError, GridProblem, render_rgb, shortest_path

from .values import action_values, env_list, greedy_actions, state_values

__all__ = ["new_figure", "save_figure", "heatmap_figure", "arrows_figure", "visits_figure", "path_figure",
           "env_endpoints", "optimal_path"]

PANEL_INCHES = 4.0
"""Width of one panel in inches (at 100 dpi: 400 pixels)."""


def new_figure(width: float, height: float, dpi: int = 100, layout: "str | None" = "constrained"):
    """A matplotlib ``Figure`` of ``width x height`` inches on its own Agg canvas (no pyplot,
    no global backend change); ``layout`` is matplotlib's layout engine (None: none).

    Example:
        >>> fig = new_figure(3, 2)
        >>> fig.canvas.get_width_height()
        (300, 200)
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=dpi, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path, dpi: int | None = None) -> Path:
    """Save ``fig`` as PNG or SVG, by the suffix of ``path`` (ValueError for another); returns the path.

    The PNG is ``figsize * dpi`` pixels (the figure's own dpi unless ``dpi`` is given).

    Example:
        >>> import tempfile
        >>> save_figure(new_figure(2, 1), Path(tempfile.mkdtemp()) / "f.gif")
        Traceback (most recent call last):
        ...
        ValueError: save_figure: f.gif: give a .png or .svg file name
    """
    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in ("png", "svg"):
        raise ValueError(f"save_figure: {path.name}: give a .png or .svg file name")
    make_parent(path)
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi or fig.dpi, metadata={"Software": None} if fmt == "png" else {"Date": None})
    return write_atomic(path, buf.getvalue())  # a failure: "cannot write PATH: reason", no temporary file left


def make_parent(path: Path) -> None:
    """Make the folder of the file ``path`` (OSError ``cannot write PATH: reason`` where it cannot be made).

    Example:
        >>> import tempfile
        >>> f = Path(tempfile.mkdtemp()) / "f"
        >>> _ = f.write_text("x")
        >>> make_parent(f / "sub" / "a.png")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        NotADirectoryError: [Errno 20] cannot write .../f/sub/a.png: Not a directory
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise type(e)(e.errno, f"cannot write {path}: {e.strerror or e}") from None


def env_endpoints(problem: GridProblem, b: int) -> tuple[np.ndarray, tuple | None, tuple | None]:
    """``(obstacles [H, W], start (x, y), goal (x, y))`` of env ``b``; None for a start or goal
    drawn per episode.

    Example:
        >>> import torch
        >>> p = GridProblem.build(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 1), goals=(2, 0))
        >>> obs, s, g = env_endpoints(p, 0)
        >>> obs.shape, s, g
        ((2, 3), (0, 1), (2, 0))
    """
    w = problem.width
    obs = problem.obstacles[int(problem.map_index[b])].cpu().numpy()
    sc, gc = int(problem.start_cell[b]), int(problem.goal_cell[b])
    return obs, (None if sc < 0 else (sc % w, sc // w)), (None if gc < 0 else (gc % w, gc // w))


def optimal_path(problem: GridProblem, b: int) -> list | None:
    """The planner's optimal path of env ``b`` as (x, y) cells (None: random start or unreachable).

    Example:
        >>> import torch
        >>> p = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
        >>> optimal_path(p, 0)
        [(0, 0), (1, 0), (2, 0)]
    """
    obs, start, goal = env_endpoints(problem, b)
    if start is None or goal is None:
        return None
    try:
        return shortest_path(torch.from_numpy(obs), start, goal, diagonal=problem.n_actions == 8,
                             corner_cutting=problem.tables.corner_cutting)
    except EndpointError:
        return None


def _labels(labels, envs) -> list[str]:
    if labels is None:
        return [f"env {b}" for b in envs]
    labels = list(labels)
    if len(labels) != len(envs):
        raise ValueError(f"labels: {len(labels)} labels for {len(envs)} envs")
    return [str(x) for x in labels]


#: inches a panel's axis labels take: under it (x) and left of it (y)
AXIS_LABEL_INCHES = 0.2


def _panels(problem: GridProblem, n: int, extra: float = 0.0, panel: float = PANEL_INCHES, below: float = 0.0,
            side: float = 0.0, axis_labels: bool = False):
    """A figure with ``n`` panels in a grid (each ``panel`` inches wide, plus ``extra`` for a colour bar
    and ``below`` inches under each row, e.g. for a legend; ``side`` inches once at the right,
    for a colour bar shared by all panels; with ``axis_labels``, room for them). A row is never
    lower than its title, tick labels and ``below`` need, however wide the map."""
    cols = n if n <= 3 else math.ceil(math.sqrt(n))  # up to three in a row, then a square-ish grid
    rows = math.ceil(n / cols)
    h = panel * problem.height / problem.width
    lab = AXIS_LABEL_INCHES if axis_labels else 0.0
    fig = new_figure(cols * (panel + extra + lab) + side, rows * (max(h, 0.3) + 0.45 + below + lab))
    axes = [fig.add_subplot(rows, cols, k + 1) for k in range(n)]
    if axis_labels:
        for ax in axes:
            label_axes(ax)
    return fig, axes


def label_axes(ax) -> None:
    """Name a map panel's axes: ``x (column)`` and ``y (row)`` (7 pt).

    Example:
        >>> ax = new_figure(2, 2).add_subplot(); label_axes(ax); ax.get_xlabel(), ax.get_ylabel()
        ('x (column)', 'y (row)')
    """
    ax.set_xlabel("x (column)", fontsize=7)
    ax.set_ylabel("y (row)", fontsize=7)


def panel_title(ax, text: str, panel: float = PANEL_INCHES) -> None:
    """Set a panel's title (8 pt), wrapped to lines that fit a panel ``panel`` inches wide.

    Example:
        >>> ax = new_figure(2, 2).add_subplot()
        >>> panel_title(ax, "a rather long label: learned path vs optimum", panel=1.5); ax.get_title().splitlines()
        ['a rather long label:', 'learned path vs optimum']
    """
    ax.set_title(textwrap.fill(text, width=max(16, int(panel * 72 / 4.6)), break_long_words=False), fontsize=8)


def rgb_fraction(rgb) -> tuple:
    """A 0..255 RGB triple as matplotlib's 0..1 fractions (viz-internal: figures and animations share it).

    Example:
        >>> rgb_fraction((255, 0, 51))
        (1.0, 0.0, 0.2)
    """
    return tuple(c / 255 for c in rgb)


def _draw_map(ax, obs: np.ndarray, grid: bool = True) -> None:
    h, w = obs.shape
    ax.imshow(render_rgb(obs, scale=1), extent=(-0.5, w - 0.5, h - 0.5, -0.5), interpolation="nearest", zorder=0)
    frame_axes(ax, h, w, grid)


def frame_axes(ax, h: int, w: int, grid: bool = True) -> None:
    """Limit ``ax`` to an ``h x w`` map, cell (x, y) at (x, y), y down; a cell grid up to 64 cells a side.

    Example:
        >>> ax = new_figure(2, 2).add_subplot()
        >>> frame_axes(ax, 3, 4); [float(v) for v in (*ax.get_xlim(), *ax.get_ylim())]
        [-0.5, 3.5, 2.5, -0.5]
    """
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    if grid and max(h, w) <= 64:
        ax.set_xticks(np.arange(-0.5, w, 1), minor=True)
        ax.set_yticks(np.arange(-0.5, h, 1), minor=True)
        ax.grid(which="minor", color="#c8c8c8", lw=0.3)
    ax.tick_params(which="both", length=0, labelsize=6)


def draw_endpoints(ax, start, goal) -> None:
    """Mark ``start`` (a red dot) and ``goal`` (a yellow square), each an (x, y) or None (no marker).

    Example:
        >>> ax = new_figure(2, 2).add_subplot()
        >>> draw_endpoints(ax, (0, 1), None); [l.get_xydata()[0].tolist() for l in ax.lines]
        [[0.0, 1.0]]
    """
    if start is not None:
        ax.plot([start[0]], [start[1]], "o", color=rgb_fraction(START), ms=8, mec="k", mew=0.8, zorder=6)
    if goal is not None:
        ax.plot([goal[0]], [goal[1]], "s", color=rgb_fraction(GOAL), ms=9, mec="k", mew=0.8, zorder=6)


def _line(ax, path, colour, **kw) -> None:
    if path:
        xy = np.asarray(path, dtype=float)
        ax.plot(xy[:, 0], xy[:, 1], color=colour, **kw)


def greedy_or_none(q: torch.Tensor, problem: GridProblem):
    """Greedy rollouts of [B, S, A] values, or None when some start or goal is drawn per episode.

    Example:
        >>> p = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
        >>> greedy_or_none(torch.zeros(1, 3, 8), p).moves.tolist()
        [2]
        >>> greedy_or_none(torch.zeros(1, 3, 8), GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), goals=(2, 0))) is None
        True
    """
    if bool((problem.start_cell < 0).any()) or bool((problem.goal_cell < 0).any()):
        return None
    return greedy_paths(q, problem.to("cpu"))


def _per_env_cells(x, problem: GridProblem, what: str, dtype: torch.dtype) -> torch.Tensor:
    """``x`` (``[S]``, ``[B, S]`` or ``[B, H, W]``) as a CPU tensor ``[B, S]``; a ValueError naming ``what`` else."""
    t = torch.as_tensor(x).detach().cpu().to(dtype)
    t = t.reshape(1 if t.dim() == 1 else t.shape[0], -1)
    if t.shape[1] != problem.n_cells or t.shape[0] not in (1, problem.batch):
        raise ValueError(f"{what}: expected [S], [B, S] or [B, H, W] with S = {problem.n_cells} and B = "
                         f"{problem.batch}, got {tuple(torch.as_tensor(x).shape)}")
    return t.expand(problem.batch, -1)


def heatmap_figure(source, problem: GridProblem, envs=None, *, labels=None, path: bool = True,
                   cmap: str = "viridis", panel: float = PANEL_INCHES, shared_scale: bool = True):
    """State values ``max over legal actions of Q`` over the map, one panel per env.

    Blocked cells are black; start (red dot) and goal (yellow square) are marked; with
    ``path`` the greedy rollout from the start is drawn in white. ``source``: a Q-table,
    a result or a callable (see :mod:`iql_torch.viz.values`). With ``shared_scale`` (the
    default) every panel uses one colour scale, from the least to the greatest finite value
    of all panels, with one colour bar for them all, so panels compare by colour; else each
    panel has its own scale and bar. The axes are labelled ``x (column)`` and ``y (row)``.

    Example:
        >>> import torch
        >>> p = GridProblem.build(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0), batch_size=2)
        >>> q = torch.arange(2 * 6 * 8, dtype=torch.float32).view(2, 6, 8)
        >>> fig = heatmap_figure(q, p, envs=[0, 1], labels=["a", "b"])
        >>> ax = fig.axes[0]
        >>> ax.get_title(), ax.images[0].get_array().tolist() == state_values(q, p)[0].tolist()
        ('a: V(s) = max over legal a of Q(s, a)', True)
        >>> [a.images[0].get_clim() for a in fig.axes[:2]]  # one scale over both panels: 7 .. 92
        [(7.0, 92.0), (7.0, 92.0)]
    """
    import matplotlib
    from matplotlib.colors import Normalize

    envs = env_list(envs, problem.batch)
    q = action_values(source, problem)
    v = state_values(q, problem)
    g = greedy_or_none(q, problem) if path else None
    norm = None
    if shared_scale:
        drawn = v[envs].numpy()
        finite = drawn[np.isfinite(drawn)]
        norm = Normalize(float(finite.min()), float(finite.max())) if finite.size else Normalize()
    fig, axes = _panels(problem, len(envs), extra=0.0 if shared_scale else 0.9, panel=panel,
                        side=0.9 if shared_scale else 0.0, axis_labels=True)
    cm = matplotlib.colormaps[cmap].with_extremes(bad="black")
    for ax, b, label in zip(axes, envs, _labels(labels, envs)):
        obs, start, goal = env_endpoints(problem, b)
        vals = np.ma.masked_invalid(v[b].numpy())
        im = ax.imshow(vals, cmap=cm, norm=norm, extent=(-0.5, problem.width - 0.5, problem.height - 0.5, -0.5),
                       interpolation="nearest", zorder=0)
        frame_axes(ax, problem.height, problem.width, grid=False)
        if g is not None:
            _line(ax, g.path(b, problem.width), "white", lw=1.6, alpha=0.9, zorder=5)
        draw_endpoints(ax, start, goal)
        if not shared_scale:
            fig.colorbar(im, ax=ax, shrink=0.85, label="V(s)")
        panel_title(ax, f"{label}: V(s) = max over legal a of Q(s, a)", panel)
    if shared_scale:
        fig.colorbar(im, ax=axes, shrink=0.85, label="V(s), one scale for every panel")
    return fig


def arrows_figure(source, problem: GridProblem, envs=None, *, labels=None, panel: float = PANEL_INCHES,
                  visited=None):
    """The greedy policy: one arrow per free cell pointing along its greedy heading.

    The headings are :func:`~iql_torch.viz.greedy_actions` (masked argmax, lowest index
    on ties); the quiver of a panel has ``U = d_col`` and ``V = d_row`` of each arrow's
    heading in map coordinates (``y`` is the row, pointing down), so heading ``a`` is
    ``action_deltas()[1][a], action_deltas()[0][a]``. ``visited``: bool ``[S]``,
    ``[B, S]`` or ``[B, H, W]``, the cells the learner visited (e.g. those whose Q-values
    left their initial values): the others get no arrow (their heading is only the initial
    table's tie-break) but a small grey dot, and the title says so. The axes are labelled
    ``x (column)`` and ``y (row)``.

    Example:
        >>> import torch
        >>> p = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
        >>> q = torch.zeros(3, 8); q[:, 0] = 1.0          # east everywhere
        >>> qv, = arrows_figure(q, p).axes[0].collections
        >>> qv.U.tolist(), qv.V.tolist()
        ([1.0, 1.0], [0.0, 0.0])
        >>> dots, qv = arrows_figure(q, p, visited=torch.tensor([True, False, False])).axes[0].collections
        >>> qv.U.tolist(), dots.get_offsets().tolist()    # cell 1 unvisited: a dot, no arrow
        ([1.0], [[1.0, 0.0]])
    """
    envs = env_list(envs, problem.batch)
    acts = greedy_actions(source, problem)
    dr, dc = action_deltas(problem.n_actions)
    seen = None
    if visited is not None:
        seen = _per_env_cells(visited, problem, "visited", torch.bool).reshape(problem.batch, problem.height,
                                                                               problem.width)
    fig, axes = _panels(problem, len(envs), panel=panel, axis_labels=True)
    for ax, b, label in zip(axes, envs, _labels(labels, envs)):
        obs, start, goal = env_endpoints(problem, b)
        _draw_map(ax, obs)
        a = acts[b]
        if seen is not None:
            never = (a >= 0) & ~seen[b]
            a = torch.where(never, torch.full_like(a, -1), a)
            nr, nc = never.nonzero(as_tuple=True)
            ax.scatter(nc.numpy().astype(float), nr.numpy().astype(float), s=4, color="0.6", zorder=3)
        rows, cols = (a >= 0).nonzero(as_tuple=True)
        heading = a[rows, cols]
        ax.quiver(cols.numpy().astype(float), rows.numpy().astype(float), dc[heading].numpy().astype(float),
                  dr[heading].numpy().astype(float), angles="xy", scale_units="xy", scale=1.6, pivot="middle",
                  color="#1f4e9a", width=0.004 * max(1.0, 16 / max(problem.width, problem.height)), zorder=3)
        draw_endpoints(ax, start, goal)
        what = "greedy action per cell" if seen is None else "greedy action per visited cell (grey dot: never visited)"
        panel_title(ax, f"{label}: {what}", panel)
    return fig


def visits_figure(counts, problem: GridProblem, envs=None, *, labels=None, cmap: str = "magma",
                  panel: float = PANEL_INCHES):
    """Visit counts over the map (``counts``: ``[S]``, ``[B, S]`` or ``[B, H, W]``), one panel per env.

    Blocked cells are grey; e.g. ``visit_counts(episode_cells)`` of a rollout, or any
    count the user gathered.

    Example:
        >>> import torch
        >>> p = GridProblem.build(torch.zeros(2, 2, dtype=torch.bool), starts=(0, 0), goals=(1, 1))
        >>> fig = visits_figure(torch.tensor([3, 1, 0, 2]), p)
        >>> fig.axes[0].images[0].get_array().tolist()
        [[3.0, 1.0], [0.0, 2.0]]
    """
    import matplotlib

    envs = env_list(envs, problem.batch)
    c = _per_env_cells(counts, problem, "counts", torch.float64)
    fig, axes = _panels(problem, len(envs), extra=0.9, panel=panel)
    cm = matplotlib.colormaps[cmap].with_extremes(bad="0.6")
    for ax, b, label in zip(axes, envs, _labels(labels, envs)):
        obs, start, goal = env_endpoints(problem, b)
        vals = np.ma.masked_array(c[b].view(problem.height, problem.width).numpy(), mask=obs)
        im = ax.imshow(vals, cmap=cm, extent=(-0.5, problem.width - 0.5, problem.height - 0.5, -0.5),
                       interpolation="nearest", zorder=0)
        frame_axes(ax, problem.height, problem.width, grid=False)
        draw_endpoints(ax, start, goal)
        fig.colorbar(im, ax=ax, shrink=0.85, label="visits")
        panel_title(ax, f"{label}: visits", panel)
    return fig


def path_figure(problem: GridProblem, envs=None, *, source=None, learned=None, labels=None,
                panel: float = PANEL_INCHES):
    """The learned path against the planner's exact optimum, one panel per env.

    The learned path is the greedy rollout of ``source`` (a Q-table, a result, a callable),
    or given as ``learned`` (one list of (x, y) cells per env drawn); the optimum is a wide
    pale band under it, so a learned path that follows it stays visible. A rollout that
    does not reach the goal ends in an ``x``.

    Example:
        >>> import torch
        >>> p = GridProblem.build(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 1))
        >>> fig = path_figure(p, learned=[[(0, 0), (1, 0), (2, 1)]])
        >>> [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
        ['optimum: 2 moves, 2.41', 'learned: 2 moves, 2.41']
    """
    from iql_torch.world import path_length

    envs = env_list(envs, problem.batch)
    if (source is None) == (learned is None):
        raise ValueError("path_figure: give source (a value source) or learned (the paths), not both or neither")
    if source is not None:
        g = greedy_or_none(action_values(source, problem), problem)
        if g is None:
            raise ValueError("path_figure: a problem with random starts or goals has no single greedy path; "
                             "give learned=")
        paths = [g.path(b, problem.width) for b in envs]
    else:
        paths = [[tuple(int(v) for v in c) for c in p] for p in learned]
        if len(paths) != len(envs):
            raise ValueError(f"path_figure: {len(paths)} learned paths for {len(envs)} envs")
    fig, axes = _panels(problem, len(envs), panel=panel, below=0.4)
    colour = rgb_fraction(PATH_COLOURS[0])
    for ax, b, label, path in zip(axes, envs, _labels(labels, envs), paths):
        obs, start, goal = env_endpoints(problem, b)
        _draw_map(ax, obs)
        opt = optimal_path(problem, b)
        if opt is not None:
            _line(ax, opt, "0.5", lw=9, alpha=0.35, solid_capstyle="round", solid_joinstyle="round", zorder=2,
                  label=f"optimum: {len(opt) - 1} moves, {path_length(opt):.2f}")
        reached = bool(path) and goal is not None and tuple(path[-1]) == goal
        text = f"{len(path) - 1} moves, {path_length(path):.2f}" if reached else "does not reach the goal (x)"
        _line(ax, path, colour, lw=1.8, zorder=3, label=f"learned: {text}")
        if path and not reached:
            ax.plot([path[-1][0]], [path[-1][1]], "x", color=colour, ms=9, mew=2.2, zorder=4)
        draw_endpoints(ax, start, goal)
        panel_title(ax, f"{label}: learned path vs optimum", panel)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.02), fontsize=7, frameon=False)
    return fig
