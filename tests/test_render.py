"""render: pixel colours at known cells, exact ASCII, PNG round trip."""

import numpy as np
import pytest
import torch

torch.set_num_threads(1)

from PIL import Image  # noqa: E402

from iql_torch.world import AGENT, FREE, GOAL, OBSTACLE, PATH_COLOURS, START, render_ascii, render_rgb, save_png

OBS = torch.tensor(
    [
        [False, False, False, False],
        [False, True, True, False],
        [False, False, False, False],
    ]
)  # H = 3, W = 4


def centre(img, x, y, scale):
    return tuple(img[y * scale + scale // 2, x * scale + scale // 2].tolist())


def corner(img, x, y, scale):
    return tuple(img[y * scale, x * scale].tolist())


def test_rgb_shape_and_cell_colours():
    s = 8
    img = render_rgb(OBS, agent=(3, 2), start=(0, 0), goal=(3, 0), scale=s)
    assert img.shape == (3 * s, 4 * s, 3) and img.dtype == np.uint8
    assert centre(img, 1, 1, s) == OBSTACLE and centre(img, 2, 1, s) == OBSTACLE
    assert centre(img, 0, 2, s) == FREE and centre(img, 2, 0, s) == FREE
    # the goal is a full yellow square, the agent a full blue cell
    assert corner(img, 3, 0, s) == GOAL and centre(img, 3, 0, s) == GOAL
    assert corner(img, 3, 2, s) == AGENT and centre(img, 3, 2, s) == AGENT
    # the start is a red dot: red centre, white corner
    assert centre(img, 0, 0, s) == START and corner(img, 0, 0, s) == FREE


def test_rgb_small_scale_start_is_a_cell_and_numpy_input():
    img = render_rgb(OBS.numpy(), start=(0, 2), scale=1)
    assert img.shape == (3, 4, 3)
    assert tuple(img[2, 0]) == START
    assert tuple(img[1, 1]) == OBSTACLE and tuple(img[0, 0]) == FREE


def test_paths_are_polylines_in_distinct_colours():
    s = 8
    p0 = [(0, 0), (1, 0), (2, 0), (3, 1)]
    p1 = [(0, 1), (0, 2), (1, 2)]
    img = render_rgb(OBS, paths=[p0, p1], scale=s)
    for x, y in p0:
        assert centre(img, x, y, s) == PATH_COLOURS[0]
    for x, y in p1:
        assert centre(img, x, y, s) == PATH_COLOURS[1]
    assert PATH_COLOURS[0] != PATH_COLOURS[1]
    # the line runs between the centres, not over the whole cell
    assert corner(img, 1, 0, s) == FREE
    # off the paths nothing changes
    assert centre(img, 3, 2, s) == FREE
    # a single path may be given bare, or as a tensor
    bare = render_rgb(OBS, paths=p0, scale=s)
    tensor = render_rgb(OBS, paths=torch.tensor(p0), scale=s)
    assert np.array_equal(bare, tensor)
    assert centre(bare, 2, 0, s) == PATH_COLOURS[0]
    # the agent and the endpoints are drawn over the path
    top = render_rgb(OBS, paths=[p0], start=(0, 0), goal=(3, 1), agent=(2, 0), scale=s)
    assert centre(top, 0, 0, s) == START and centre(top, 2, 0, s) == AGENT
    assert corner(top, 3, 1, s) == GOAL


def test_palette_avoids_the_marker_colours():
    assert len(set(PATH_COLOURS)) == len(PATH_COLOURS)
    assert not {FREE, OBSTACLE, START, GOAL, AGENT} & set(PATH_COLOURS)


def test_ascii_exact():
    text = render_ascii(OBS, start=(0, 0), goal=(3, 2), agent=(3, 0), paths=[[(0, 0), (1, 0), (2, 0), (3, 1), (3, 2)]])
    assert text == "S**A\n.##*\n...G"
    assert render_ascii(OBS) == "....\n.##.\n...."


def test_gridmap_like_input():
    class M:
        obstacles = OBS

    assert render_ascii(M(), goal=(0, 0)) == "G...\n.##.\n...."


def test_png_round_trip(tmp_path):
    img = render_rgb(OBS, start=(0, 0), goal=(3, 2), scale=5)
    path = tmp_path / "map.png"
    assert save_png(path, img) == str(path)
    back = np.array(Image.open(path).convert("RGB"))
    assert back.shape == (15, 20, 3)
    assert np.array_equal(back, img)


def test_errors():
    with pytest.raises(TypeError, match="bool"):
        render_rgb(torch.zeros(2, 2))
    with pytest.raises(ValueError, match="shape"):
        render_ascii(torch.zeros(2, 2, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match="goal.*off"):
        render_rgb(OBS, goal=(4, 0))
    with pytest.raises(ValueError, match="paths"):
        render_ascii(OBS, paths=[[(0, 0), (0, 5)]])
    with pytest.raises(ValueError, match="scale"):
        render_rgb(OBS, scale=0)
    with pytest.raises(ValueError, match="uint8"):
        save_png("/tmp/never.png", np.zeros((2, 2, 3), dtype=np.float32))
