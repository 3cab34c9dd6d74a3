"""The reproduction's figures show what they claim: labelled axes, the optimum visible under
the paths, one shared episode axis, the legend clear of the panels, reference panels above
the ablations. Checked on the matplotlib objects, not on pixels."""

import pytest

pytest.importorskip("matplotlib")

from PIL import Image  # noqa: E402

from iql_torch.experiments import (  # noqa: E402
    ReproduceSettings,
    paths_figure,
    run_reproduction,
    steps_figure,
    write_outputs,
)


@pytest.fixture(scope="module")
def rep():
    # CQL and SARSA use up the 60 episodes; IQL converges earlier on the empty 8x8 map
    return run_reproduction(ReproduceSettings(map="empty-8-8", seeds=3, episodes=60, ablations=True))


def _main_axes(fig):
    return [ax for ax in fig.axes if ax.get_title()]  # the twin axes (runs learning) have no title


def test_paths_figure_labels_and_shows_the_optimum_under_the_paths(rep):
    fig = paths_figure(rep)
    (ax,) = fig.axes
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x (column)", "y (row)")
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[0].startswith("optimum (planner): ") and [s.split(":")[0] for s in labels[1:]] == ["cql", "sarsa",
                                                                                                       "iql"]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    opt = lines[labels[0]]
    for name in labels[1:]:
        # under every path and wider than it: a path on the optimum leaves a band either side
        assert opt.get_zorder() < lines[name].get_zorder() and opt.get_linewidth() > 3 * lines[name].get_linewidth()
    assert opt.get_alpha() < 1


def test_steps_figure_panels_share_one_episode_axis_and_the_legend_is_above_them(rep):
    fig = steps_figure(rep, ["cql", "sarsa", "iql"])
    axes = _main_axes(fig)
    assert [ax.get_title().split(":")[0] for ax in axes] == ["cql", "sarsa", "iql"]
    assert len(fig.axes) == 6  # each panel and its "runs learning" twin
    eps = rep.result.metrics["episodes"]
    iql_last = int(eps[2 * 3: 3 * 3].max())
    assert iql_last < 60 == int(eps[:3].max())  # the premise: IQL stops early, CQL does not
    assert {ax.get_xlim() for ax in axes} == {(1.0, 60.0)}
    fig.canvas.draw()
    (legend,) = fig.legends
    box = legend.get_window_extent()
    for ax in axes:
        top = max(ax.get_window_extent().y1, ax.title.get_window_extent().y1)
        assert box.y0 >= top, f"the legend overlaps the {ax.get_title()} panel"
    assert axes[-1].get_xlabel() == "episode"


@pytest.mark.slow
def test_ablation_figure_has_reference_panels(rep, tmp_path):
    abl = ["iql-no-backtracking", "iql-no-heuristic", "iql-cql-epsilon", "cql-2x-alpha"]
    fig = steps_figure(rep, abl, references=["iql", "cql"])
    assert [ax.get_title().split(":")[0] for ax in _main_axes(fig)] == ["iql (reference)", "cql (reference)", *abl]
    with pytest.raises(ValueError, match="'ppo' is not an algorithm of this reproduction"):
        steps_figure(rep, ["ppo"])
    # the files write_outputs draws: 3 panels; 2 reference + 4 ablation panels (2.0 in each past 3; 100 dpi)
    write_outputs(rep, tmp_path)
    assert Image.open(tmp_path / "fig3_5_steps.png").size == (700, round(100 * (2.5 * 3 + 1.2)))
    assert Image.open(tmp_path / "fig_ablations_steps.png").size == (700, round(100 * (2.0 * 6 + 1.2)))
    w, h = Image.open(tmp_path / "fig2_paths.png").size
    assert 400 < w < 700 and h > w  # the square map with its legend below



@pytest.fixture(scope="module")
def short_rep():
    # 20 episodes on the paper's 25x25 map: IQL (octile Q0) leaves many cells unvisited
    return run_reproduction(ReproduceSettings(map="paper-25-25", seeds=1, episodes=20))


def test_value_figure_shares_one_colour_scale_with_one_bar_and_labelled_axes(short_rep):
    from iql_torch.experiments import policy_figures
    from iql_torch.viz import state_values
    from iql_torch.world import GridProblem

    rep = short_rep
    values, _ = policy_figures(rep)
    panels = [ax for ax in values.axes if ax.images and ax.get_title()]
    assert [ax.get_title().split(",")[0] for ax in panels] == ["cql", "sarsa", "iql"]
    q = rep.result.q
    p = GridProblem.build(rep.grid_map, starts=rep.start, goals=rep.goal, batch_size=q.shape[0])
    v = state_values(q, p)  # one seed: env b is algorithm b
    finite = v[v.isfinite()]
    want = (float(finite.min()), float(finite.max()))
    own = [(float(x[x.isfinite()].min()), float(x[x.isfinite()].max())) for x in v]
    assert len(set(own)) > 1  # the algorithms' own ranges differ: a shared scale is a choice
    for ax in panels:
        assert ax.images[0].get_clim() == pytest.approx(want)
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("x (column)", "y (row)")
    assert len({id(ax.images[0].norm) for ax in panels}) == 1  # one norm object, not three equal ones
    bars = [ax for ax in values.axes if ax not in panels]
    assert len(bars) == 1 and bars[0].get_ylabel().startswith("V(s)")


def test_policy_figure_draws_no_arrow_in_a_cell_the_learner_never_updated(short_rep):
    from iql_torch.experiments import policy_figures, updated_cells
    from iql_torch.viz import greedy_actions
    from iql_torch.world import GridProblem

    rep = short_rep
    _, policy = policy_figures(rep)
    seen = updated_cells(rep)
    q = rep.result.q
    p = GridProblem.build(rep.grid_map, starts=rep.start, goals=rep.goal, batch_size=q.shape[0])
    acts = greedy_actions(q, p).reshape(q.shape[0], -1)  # -1: blocked cells (and none to take)
    w = rep.grid_map.width
    cells = lambda m: {(c % w, c // w) for c in m.nonzero().flatten().tolist()}  # noqa: E731
    for b, ax in enumerate(policy.axes):
        dots, qv = ax.collections
        arrows = {(int(x), int(y)) for x, y in qv.get_offsets().tolist()}
        marked = {(int(x), int(y)) for x, y in dots.get_offsets().tolist()}
        assert arrows == cells(seen[b] & (acts[b] >= 0)) and marked == cells(~seen[b] & (acts[b] >= 0))
        assert "never visited" in " ".join(ax.get_title().split()) and (ax.get_xlabel(), ax.get_ylabel()) == ("x (column)", "y (row)")
    iql = 2
    assert len(arrows) > 0 and len(marked) > 10  # iql, the last panel
    # the untouched cells hold the initial table: their headings would be its tie-break, not learning
    assert 0 < int(seen[iql].sum()) < int((acts[iql] >= 0).sum())


@pytest.mark.parametrize("kind", ["heatmap", "arrows", "visits", "path"])
def test_panel_titles_stay_inside_the_figure_on_a_wide_map(kind):
    import torch

    from iql_torch import viz
    from iql_torch.world import GridProblem

    p = GridProblem.build(torch.zeros(3, 40, dtype=torch.bool), starts=(0, 0), goals=(39, 2), batch_size=2)
    q = torch.zeros(2, p.n_cells, 8)
    labels = ["room-32-32-4 row 17 (iql-no-backtracking, seed 12)", "cql-2x-alpha, seed 3"]
    fig = {"heatmap": lambda: viz.heatmap_figure(q, p, envs=[0, 1], labels=labels),
           "arrows": lambda: viz.arrows_figure(q, p, envs=[0, 1], labels=labels),
           "visits": lambda: viz.visits_figure(torch.ones(p.n_cells), p, envs=[0, 1], labels=labels),
           "path": lambda: viz.path_figure(p, envs=[0, 1], learned=[[(0, 0)], [(0, 0)]], labels=labels)}[kind]()
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    width, height = fig.canvas.get_width_height()
    titled = [ax for ax in fig.axes if ax.get_title()]
    assert len(titled) == 2
    for ax in titled:
        box = ax.title.get_window_extent(r)
        assert box.x0 >= 0 and box.x1 <= width and box.y1 <= height, (kind, ax.get_title(), box, width)
