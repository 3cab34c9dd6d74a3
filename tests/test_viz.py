"""iql_torch.viz draws what it says: the heatmap's cells are max over the LEGAL actions of the
table it was given, the arrows are the greedy actions (lowest index on ties), the figures and
GIFs have the pixel sizes and frame counts worked out from their parameters, the learning
snapshots are the original run's Q-tables, and ``iql-torch render`` works on saved runs.

The expected values come from plain Python over the obstacle grid and the heading table of
core/grid.py's docstring (0 E, 1 NE, 2 N, ... 7 SE, north = row - 1), not from the library."""

import json
import math

import numpy as np
import pytest
import torch
from PIL import Image

torch.set_num_threads(1)

from iql_torch import viz  # noqa: E402
from iql_torch.cli import main  # noqa: E402
from iql_torch.train import TorchLoop, TrainSettings  # noqa: E402
from iql_torch.world import GridProblem  # noqa: E402

# (d_row, d_col) of each heading, counter-clockwise from east
HEADINGS = [(0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1)]
MAP = ["..#..",
       ".#...",
       ".....",
       "#..#."]


def _obstacles():
    return torch.tensor([[c == "#" for c in row] for row in MAP])


def _legal(obs, r, c, a):
    """A move is legal if its target is on the map and free; a diagonal needs both orthogonal cells free."""
    h, w = len(obs), len(obs[0])
    dr, dc = HEADINGS[a]
    free = lambda y, x: 0 <= y < h and 0 <= x < w and not obs[y][x]  # noqa: E731
    if not free(r, c) or not free(r + dr, c + dc):
        return False
    return not (dr and dc) or (free(r + dr, c) and free(r, c + dc))


def _expected(q, goal):
    """Plain-Python values and greedy actions of a table q [S, A] on MAP."""
    obs = [[c == "#" for c in row] for row in MAP]
    h, w = len(obs), len(obs[0])
    values = [[math.nan] * w for _ in range(h)]
    acts = [[-1] * w for _ in range(h)]
    for r in range(h):
        for c in range(w):
            if obs[r][c]:
                continue
            row = q[r * w + c].tolist()
            legal = [a for a in range(8) if _legal(obs, r, c, a)]
            best = max(row[a] for a in legal)
            values[r][c] = best
            if (c, r) != goal:
                acts[r][c] = min(a for a in legal if row[a] == best)  # lowest index on ties
    return values, acts


@pytest.fixture()
def table():
    g = torch.Generator().manual_seed(3)
    q = torch.randint(-3, 3, (20, 8), generator=g).float()  # small integers: many ties
    q[:, 3] = 10.0  # north-west is the best everywhere it is legal, and illegal at the top row and left column
    return q


def test_heatmap_shows_max_over_legal_actions_of_the_table(table):
    p = GridProblem.build(_obstacles(), starts=(0, 0), goals=(4, 3))
    want, _ = _expected(table, (4, 3))
    drawn = viz.heatmap_figure(table, p).axes[0].images[0].get_array()
    assert drawn.mask.tolist() == [[math.isnan(v) for v in row] for row in want]
    got = np.where(drawn.mask, np.nan, drawn.data)
    assert np.array_equal(got, np.array(want), equal_nan=True)
    # an illegal 10 was never taken: the top-left cell's value is one of its own legal entries
    assert want[0][0] != 10.0 and got[0][0] == want[0][0]


def test_arrows_are_the_greedy_actions_with_the_lowest_index_on_ties(table):
    p = GridProblem.build(_obstacles(), starts=(0, 0), goals=(4, 3))
    _, want = _expected(table, (4, 3))
    (qv,) = viz.arrows_figure(table, p).axes[0].collections
    got = [[-1] * 5 for _ in range(4)]
    for (x, y), u, v in zip(qv.get_offsets().tolist(), qv.U.tolist(), qv.V.tolist()):
        got[int(y)][int(x)] = HEADINGS.index((int(v), int(u)))
    assert got == want
    assert viz.greedy_actions(table, p)[0].tolist() == want


def test_a_callable_and_a_result_give_the_table_s_pictures():
    p = GridProblem.build(_obstacles(), starts=(0, 0), goals=(4, 3), batch_size=2)
    r = TorchLoop(p, ["cql", "iql"], TrainSettings(max_episodes=30), seed=0).run()
    module = lambda cells: r.q[torch.arange(2)[:, None], cells]  # noqa: E731 -- cells [B, S] -> [B, S, A]
    for source in (r, module):
        for b in (0, 1):
            want, acts = _expected(r.q[b], (4, 3))
            got = viz.state_values(source, p)[b].numpy()
            assert np.array_equal(got, np.array(want, dtype=np.float32), equal_nan=True)
            assert viz.greedy_actions(source, p)[b].tolist() == acts
    fig = viz.heatmap_figure(module, p, envs=[0, 1], labels=["cql", "iql"])
    assert [ax.get_title().split(":")[0] for ax in fig.axes if ax.get_title()] == ["cql", "iql"]


def test_bad_sources_and_envs_are_clear_errors():
    p = GridProblem.build(_obstacles(), starts=(0, 0), goals=(4, 3))
    with pytest.raises(ValueError, match="S = 20 cells and A = 8 actions, got \\(20, 4\\)"):
        viz.state_values(torch.zeros(20, 4), p)
    with pytest.raises(TypeError, match="value source"):
        viz.state_values("q.pt", p)
    with pytest.raises(ValueError, match="env 1 is outside the batch of 1"):
        viz.heatmap_figure(torch.zeros(20, 8), p, envs=[1])
    with pytest.raises(ValueError, match=".png or .svg"):
        viz.save_figure(viz.new_figure(1, 1), "x.jpg")


def test_figures_have_the_pixel_size_of_their_panels(tmp_path):
    p = GridProblem.build(_obstacles(), starts=(0, 0), goals=(4, 3), batch_size=4)
    q = torch.zeros(4, 20, 8)
    h = 4.0 * 4 / 5  # a 4.0-inch panel of a 5 x 4 map
    # two envs side by side (panel + 0.2 in of axis labels each, one 0.9 in colour bar shared);
    # four in a 2 x 2 grid; with a colour bar per panel: panel + 0.2 + 0.9 in each
    f = viz.save_figure(viz.heatmap_figure(q, p, envs=[0, 1]), tmp_path / "two.png")
    assert Image.open(f).size == (int(round((2 * 4.2 + 0.9) * 100)), int(round((h + 0.65) * 100)))
    f = viz.save_figure(viz.heatmap_figure(q, p, envs=[0, 1], shared_scale=False), tmp_path / "own.png")
    assert Image.open(f).size == (int(round(2 * 5.1 * 100)), int(round((h + 0.65) * 100)))
    f = viz.save_figure(viz.arrows_figure(q, p, envs=[0, 1, 2, 3]), tmp_path / "four.png")
    assert Image.open(f).size == (840, int(round(2 * (h + 0.65) * 100)))
    svg = viz.save_figure(viz.path_figure(p, source=q), tmp_path / "p.svg").read_text()
    assert svg.lstrip().startswith("<?xml") and "<svg" in svg


def test_episode_gif_has_one_frame_per_cell_of_the_greedy_episode(tmp_path):
    p = GridProblem.build(torch.zeros(3, 6, dtype=torch.bool), starts=(0, 0), goals=(5, 2))
    q = torch.zeros(18, 8)
    q[:, 7] = 1.0  # south-east where legal, else (the bottom row) east: (0,0) (1,1) (2,2) (3,2) (4,2) (5,2)
    q[:, 0] = 0.5
    im = Image.open(viz.episode_gif(q, p, tmp_path / "e.gif", dpi=50))
    assert im.n_frames == 6
    assert im.size == (int(4.9 * 50), int((4.0 * 3 / 6 + 0.45) * 50))
    im = Image.open(viz.episode_gif(None, p, tmp_path / "c.gif", cells=[(0, 0), (1, 0)], dpi=50))
    assert im.n_frames == 2


@pytest.mark.slow
def test_learning_snapshots_are_the_batch_run_s_q_tables_every_n_episodes(tmp_path):
    p = GridProblem.build(_obstacles(), starts=(0, 0), goals=(4, 3), batch_size=3)
    s = TrainSettings(max_episodes=25)
    ref = TorchLoop(p, ["cql", "sarsa", "iql"], s, seed=[5, 6, 7]).run()
    for backend in ("auto", "torch"):
        snaps = viz.learning_snapshots(p, ["cql", "sarsa", "iql"], s, [5, 6, 7], env=2, every=10, backend=backend)
        eps = [x.episodes for x in snaps]
        last = int(ref.metrics["episodes"][2])
        assert eps[0] == 0 and eps[-1] == last and eps == sorted(set(eps))
        assert set(eps[1:-1]) <= {10, 20}  # either loop advances in exact chunks of episodes
        assert torch.equal(snaps[-1].q, ref.q[2])
        assert torch.equal(snaps[0].q, torch.zeros(20, 8))  # Q0 = 0 before the first episode
    gif = viz.learning_gif(snaps, p, tmp_path / "l.gif", env=2, dpi=40)
    assert Image.open(gif).n_frames == len(snaps)


def test_visit_counts_are_drawn_as_given():
    p = GridProblem.build(_obstacles(), starts=(0, 0), goals=(4, 3))
    counts = viz.visit_counts([(0, 0), (0, 1), (0, 0), (4, 3)], (4, 5))
    assert counts.tolist()[:6] == [2, 0, 0, 0, 0, 1] and int(counts[19]) == 1
    arr = viz.visits_figure(counts, p).axes[0].images[0].get_array()
    assert arr[0, 0] == 2 and arr[3, 4] == 1 and bool(arr.mask[0, 2])  # (2, 0) is blocked


@pytest.fixture(scope="module")
def train_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("train")
    rc = main(["train", "--map", "empty-8-8", "--start", "0,0", "--goal", "5,3", "--seeds", "2", "--episodes", "40",
               "--quiet", "--out", str(out), "--checkpoint", str(out / "ck.pt")])
    assert rc == 0
    return out


def test_render_arrows_leaves_out_the_cells_the_learner_never_updated(train_run, tmp_path, monkeypatch):
    from iql_torch.learn import ALGOS
    from iql_torch.learn.qinit import init_q

    seen = {}
    real = viz.arrows_figure

    def spy(q, p, envs=None, **kw):
        seen.update(q=q, p=p, visited=kw.get("visited"))
        return real(q, p, envs, **kw)

    monkeypatch.setattr(viz, "arrows_figure", spy)
    assert main(["render", "--checkpoint", str(train_run / "ck.pt"), "--what", "arrows", "--envs", "0,1", "--out",
                 str(tmp_path / "a.png"), "--quiet"]) == 0
    q, p, visited = seen["q"], seen["p"], seen["visited"]
    q0 = init_q([ALGOS["iql"]] * 2, p.n_cells, p.n_actions, problem=p)  # the run: iql, the shipped Q0
    assert visited is not None and torch.equal(visited, (q != q0).any(-1))
    assert 0 < int(visited[0].sum()) < p.n_cells  # some cells were never updated


def test_render_draws_a_saved_run_from_the_command_line(train_run, tmp_path, capsys):
    for what, name in (("heatmap", "h.png"), ("arrows", "a.svg"), ("paths", "p.png"), ("episode", "e.gif")):
        assert main(["render", "--run", str(train_run), "--what", what, "--envs", "1", "--out",
                     str(tmp_path / name), "--quiet"]) == 0
    assert "wrote" in capsys.readouterr().out
    assert Image.open(tmp_path / "h.png").size == (510, 465)  # one 4-inch panel, axis labels, colour bar, 100 dpi
    assert main(["render", "--run", str(train_run), "--what", "learning", "--every", "10", "--out",
                 str(tmp_path / "l.gif"), "--quiet"]) == 0
    assert 3 <= Image.open(tmp_path / "l.gif").n_frames <= 6  # 0, 10, ..., 40 episodes (fewer if it converged)
    # the checkpoint holds the final Q-tables: the same heatmap as the re-run's
    assert main(["render", "--checkpoint", str(train_run / "ck.pt"), "--what", "heatmap", "--envs", "0,1",
                 "--out", str(tmp_path / "c.png"), "--quiet"]) == 0
    assert main(["render", "--run", str(train_run), "--what", "heatmap", "--envs", "0,1",
                 "--out", str(tmp_path / "r.png"), "--quiet"]) == 0
    assert (tmp_path / "c.png").read_bytes() == (tmp_path / "r.png").read_bytes()


def test_render_errors_are_one_line_and_status_2(train_run, tmp_path, capsys):
    bad = [
        (["render", "--what", "heatmap", "--out", "x.png"], "give --run DIR or --checkpoint FILE"),
        (["render", "--run", str(train_run), "--what", "episode", "--out", "x.png"], "writes .gif"),
        (["render", "--run", str(train_run), "--what", "episode", "--envs", "0,1", "--out", "x.gif"], "one env"),
        (["render", "--run", str(train_run), "--envs", "5", "--out", str(tmp_path / "x.png")], "outside the batch"),
        (["render", "--run", str(tmp_path), "--out", "x.png"], "no results.json"),
    ]
    for argv, needle in bad:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1, err
    moved = tmp_path / "moved"  # a run on a map file that is not where it was
    moved.mkdir()
    d = json.loads((train_run / "results.json").read_text())
    d["map"]["source"] = str(tmp_path / "gone.map")
    (moved / "results.json").write_text(json.dumps(d))
    assert main(["render", "--run", str(moved), "--out", str(tmp_path / "x.png"), "--quiet"]) == 2
    assert "not found from here; give it with --map" in capsys.readouterr().err
    assert main(["render", "--run", str(moved), "--map", "empty-8-8", "--out", str(tmp_path / "x.png"),
                 "--quiet"]) == 0
    assert main(["render", "--run", str(moved), "--map", "empty-16-16", "--out", str(tmp_path / "x.png"),
                 "--quiet"]) == 2
    assert "not the one the run used" in capsys.readouterr().err
    edited = tmp_path / "edited"
    edited.mkdir()
    d = json.loads((train_run / "results.json").read_text())
    d["runs"][1]["total_steps"] += 1
    (edited / "results.json").write_text(json.dumps(d))
    assert main(["render", "--run", str(edited), "--out", str(tmp_path / "x.png"), "--quiet"]) == 2
    assert "other per-run records" in capsys.readouterr().err


@pytest.mark.slow
def test_render_draws_a_reproduce_run_and_bench_maps_draws_its_rows(tmp_path, capsys):
    rep = tmp_path / "rep"
    assert main(["reproduce", "--map", "empty-8-8", "--seeds", "2", "--episodes", "30", "--quiet", "--out",
                 str(rep)]) == 0
    assert (rep / "fig_values.png").is_file() and (rep / "fig_policy.png").is_file()
    assert main(["render", "--run", str(rep), "--what", "arrows", "--envs", "0,2,4", "--out",
                 str(tmp_path / "a.png"), "--quiet"]) == 0
    assert "cql, seed 0; sarsa, seed 0; iql, seed 0" in capsys.readouterr().out
    assert main(["bench-maps", "--map", "empty-8-8", "--rows", "3", "--episodes", "30", "--quiet",
                 "--figures", str(tmp_path / "figs")]) == 0
    assert sorted(f.name for f in (tmp_path / "figs").iterdir()) == ["row000.png", "row001.png", "row002.png"]


def test_random_starts_draw_values_and_arrows_but_no_single_episode(tmp_path, table):
    p = GridProblem.build(_obstacles(), starts=None, goals=(4, 3))
    want, acts = _expected(table, (4, 3))
    ax = viz.heatmap_figure(table, p).axes[0]  # no greedy path drawn: no fixed start
    assert np.array_equal(np.where(ax.images[0].get_array().mask, np.nan, ax.images[0].get_array().data),
                          np.array(want), equal_nan=True)
    assert viz.greedy_actions(table, p)[0].tolist() == acts
    with pytest.raises(ValueError, match="no single greedy episode"):
        viz.episode_gif(table, p, tmp_path / "e.gif")
    with pytest.raises(ValueError, match="no single greedy path"):
        viz.path_figure(p, source=table)
