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
    eps = rep.batch.result.metrics["episodes"]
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
