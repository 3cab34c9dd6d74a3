"""ROS map_server occupancy grids: the YAML + image reader, metres, the footprint, paths out."""

from __future__ import annotations

import math
import random
import re

import numpy as np
import pytest
import torch

from iql_torch.cli import main
from iql_torch.world import (
    EndpointError, GridMap, MapFormatError, crop_to_free, inflate, load_map, load_ros_map, point_cell, read_map_yaml,
    read_occupancy, resample, squared_distance_within,
)

THRESH = "occupied_thresh: 0.65\nfree_thresh: 0.196\n"


def _yaml(tmp_path, image="m.pgm", resolution="0.05", origin="[-1.0, 2.0, 0.0]", negate="0", extra="",
          thresh=THRESH, name="m.yaml"):
    f = tmp_path / name
    f.write_text(f"image: {image}\nresolution: {resolution}\norigin: {origin}\nnegate: {negate}\n{thresh}{extra}")
    return f


def _p5(tmp_path, rows, name="m.pgm"):
    a = np.asarray(rows, dtype=np.uint8)
    f = tmp_path / name
    f.write_bytes(f"P5\n# CREATOR: hand\n{a.shape[1]} {a.shape[0]}\n255\n".encode() + a.tobytes())
    return f


# pixel values and, by hand, occ = 1 - v/255 against occupied 0.65 / free 0.196:
# 0 -> 1.0 occupied; 89 -> 0.65098 occupied; 90 -> 0.64706 between; 128 -> 0.49804 between;
# 204 -> 0.2 between; 205 -> 0.196078 between (just above free_thresh); 206 -> 0.19216 free; 254, 255 free
ROW = [0, 89, 90, 128, 204, 205, 206, 254, 255]


def test_trinary_mode_thresholds_and_unknown_cells(tmp_path):
    _p5(tmp_path, [ROW, ROW[::-1]])
    f = _yaml(tmp_path)
    occ, info = read_occupancy(f)
    want = [100, 100, -1, -1, -1, -1, 0, 0, 0]
    assert occ.dtype == torch.int8 and occ.tolist() == [want, want[::-1]]
    assert info.mode == "trinary" and info.resolution == 0.05 and info.origin == (-1.0, 2.0, 0.0)
    m = load_map(f)  # load_map routes .yaml here
    assert m.obstacles.tolist()[0] == [True] * 6 + [False] * 3  # unknown cells blocked
    assert load_ros_map(f, unknown="free").obstacles.tolist()[0] == [True, True] + [False] * 7
    assert (m.resolution, m.origin, m.name) == (0.05, (-1.0, 2.0, 0.0), "m")


def test_negate_swaps_black_and_white(tmp_path):
    _p5(tmp_path, [ROW])
    # negate: occ = v/255: 0 free; 89 -> 0.349 between; 204 -> 0.8 occupied; 255 occupied
    occ, _ = read_occupancy(_yaml(tmp_path, negate="1"))
    assert occ.tolist() == [[0, -1, -1, -1, 100, 100, 100, 100, 100]]


def test_scale_mode_grades_the_cells_between_the_thresholds(tmp_path):
    _p5(tmp_path, [ROW])
    occ, _ = read_occupancy(_yaml(tmp_path, extra="mode: scale\n"))
    # int(1 + 98 * (occ - 0.196) / 0.454): 90 -> 98.37, 128 -> 66.20, 204 -> 1.86, 205 -> 1.02
    assert occ.tolist() == [[100, 100, 98, 66, 1, 1, 0, 0, 0]]
    m = load_ros_map(_yaml(tmp_path, extra="mode: scale\n"), unknown="free")
    assert m.obstacles.tolist() == [[True, True] + [False] * 7]
    assert load_map(_yaml(tmp_path, extra="mode: scale\n")).obstacles.tolist() == [[True] * 6 + [False] * 3]


def test_raw_mode_reads_percentages(tmp_path):
    _p5(tmp_path, [[0, 19, 20, 65, 66, 100, 101, 255]])
    f = _yaml(tmp_path, extra="mode: raw\n")
    occ, _ = read_occupancy(f)
    assert occ.tolist() == [[0, 19, 20, 65, 66, 100, -1, -1]]
    # 0.19 < free 0.196 free; 0.20 and 0.65 between the thresholds (unknown); 0.66 and 1.0 occupied
    assert load_map(f).obstacles.tolist() == [[False, False, True, True, True, True, True, True]]
    assert load_ros_map(f, unknown="free").obstacles.tolist() == [[False, False, False, False, True, True, False,
                                                                  False]]


def test_ascii_pgm_and_png_with_alpha(tmp_path):
    from PIL import Image

    (tmp_path / "a.pgm").write_text("P2\n# a comment\n3 2\n15\n0 15 8\n15 15 15\n")  # maxval 15
    occ, _ = read_occupancy(_yaml(tmp_path, image="a.pgm"))
    assert occ.tolist() == [[100, 0, -1], [0, 0, 0]]  # 8/15: occ 0.467, between
    rgba = np.array([[[254, 254, 254, 255], [254, 254, 254, 0], [0, 0, 0, 255], [128, 128, 128, 255],
                      [128, 128, 128, 0]]], dtype=np.uint8)
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    # trinary averages the alpha channel in (as map_server does): (3 * 254 + 0) / 4 = 190.5 -> occ 0.253, unknown;
    # (3 * 128 + 255) / 4 = 159.75 -> occ 0.374, unknown; (3 * 128 + 0) / 4 = 96 -> occ 0.624, unknown
    assert read_occupancy(_yaml(tmp_path, image="a.png"))[0].tolist() == [[0, -1, 100, -1, -1]]
    # scale: colour channels only (254: free, even transparent); 128 graded 66, or unknown where transparent
    assert read_occupancy(_yaml(tmp_path, image="a.png", extra="mode: scale\n"))[0].tolist() == [[0, 0, 100, 66, -1]]
    Image.fromarray(np.array([[10, 200], [240, 30]], dtype=np.uint8), "L").save(tmp_path / "g.png")
    assert load_map(_yaml(tmp_path, image="g.png")).obstacles.tolist() == [[True, True], [False, True]]


def test_yaml_block_lists_quotes_comments_and_absolute_image(tmp_path):
    img = _p5(tmp_path, [[0, 255]])
    f = tmp_path / "b.yaml"
    f.write_text(f"# saved by hand\n---\nimage: '{img}'  # absolute\nresolution: 5e-2\norigin:\n  - -1\n  - 2.5\n"
                 "  - 0\nnegate: false\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: \"trinary\"\n")
    info = read_map_yaml(f)
    assert (info.image, info.resolution, info.origin, info.negate) == (img, 0.05, (-1.0, 2.5, 0.0), False)


BAD_FIELDS = [
    ("resolution", {"resolution": "abc"}, r"m\.yaml:2: resolution: expected a number, got 'abc'"),
    ("resolution <= 0", {"resolution": "0"}, r"m\.yaml:2: resolution: expected metres per cell > 0"),
    ("resolution inf", {"resolution": ".inf"}, r"m\.yaml:2: resolution: expected a number"),
    ("origin short", {"origin": "[1, 2]"}, r"m\.yaml:3: origin: expected \[x, y, yaw\], got \['1', '2'\]"),
    ("origin text", {"origin": "[1, b, 0]"}, r"m\.yaml:3: origin: expected a number, got 'b'"),
    ("origin open", {"origin": "[1, 2, 0"}, r"m\.yaml:3: origin: unterminated list"),
    ("negate", {"negate": "2"}, r"m\.yaml:4: negate: expected 0 or 1, got '2'"),
    ("threshold", {"thresh": "occupied_thresh: 1.2\nfree_thresh: 0.1\n"},
     r"m\.yaml:5: occupied_thresh: expected a probability in \[0, 1\], got '1\.2'"),
    ("thresholds crossed", {"thresh": "occupied_thresh: 0.2\nfree_thresh: 0.3\n"},
     r"m\.yaml:6: free_thresh 0\.3 is above occupied_thresh 0\.2"),
    ("mode", {"extra": "mode: fancy\n"}, r"m\.yaml:7: mode: expected one of trinary, scale, raw, got 'fancy'"),
    ("unknown key", {"extra": "ocupied: 1\n"}, r"m\.yaml:7: unknown field 'ocupied'"),
    ("repeated", {"extra": "negate: 1\n"}, r"m\.yaml:7: negate: given twice \(first on line 4\)"),
    ("missing", {"thresh": "occupied_thresh: 0.65\n"}, r"m\.yaml: missing field free_thresh"),
    ("not yaml", {"extra": "just words\n"}, r"m\.yaml:7: expected 'key: value', got 'just words'"),
    ("missing image", {"image": "gone.pgm"}, r"m\.yaml:1: image: .*gone\.pgm is not found"),
]


@pytest.mark.parametrize("what,kw,message", BAD_FIELDS, ids=[b[0] for b in BAD_FIELDS])
def test_malformed_fields_are_one_line_errors_naming_file_and_field(tmp_path, capsys, what, kw, message):
    _p5(tmp_path, [[0, 255]])
    f = _yaml(tmp_path, **kw)
    with pytest.raises(MapFormatError, match=message):
        load_map(f)
    assert main(["demo", "--map", str(f), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("iql-torch: error: ") and err.count("\n") == 1
    assert re.search(message, err)


def test_image_size_mismatch_and_garbage(tmp_path):
    (tmp_path / "m.pgm").write_bytes(b"P5\n4 3\n255\n" + bytes(11))
    with pytest.raises(MapFormatError, match=r"m\.pgm: image size mismatch: 4x3 needs 12 bytes of pixels, the file "
                                             r"has 11"):
        load_map(_yaml(tmp_path))
    (tmp_path / "m.pgm").write_bytes(b"P2\n2 2\n255\n0 0 0\n")
    with pytest.raises(MapFormatError, match=r"image size mismatch: 2x2 needs 4 pixel values, the file has 3"):
        load_map(_yaml(tmp_path))
    (tmp_path / "m.pgm").write_bytes(b"not an image at all")
    with pytest.raises(MapFormatError, match=r"m\.pgm: not a readable PGM or PNG image"):
        load_map(_yaml(tmp_path))


# ---------------------------------------------------------------------- metres
def test_the_image_top_row_is_the_highest_y(tmp_path):
    _p5(tmp_path, [[255, 255, 0], [255, 255, 255]])  # occupied pixel: top row, right column
    m = load_map(_yaml(tmp_path, resolution="0.5", origin="[-1.0, 2.0, 0.0]"))
    # lower-left corner (-1, 2); 3 x 2 cells of 0.5 m: x in [-1, 0.5), y in [2, 3)
    assert m.obstacles[0, 2] and m.world_to_cell(0.25, 2.75) == (2, 0) and m.world_to_cell(-0.9, 2.1) == (0, 1)
    assert m.cell_to_world(2, 0) == (0.25, 2.75)
    for x, y in ((0.5, 2.5), (-1.01, 2.5), (0.0, 3.0), (0.0, 1.99)):
        with pytest.raises(ValueError, match=r"is off the map 'm' \(x in \[-1, 0\.5\), y in \[2, 3\) m\)"):
            m.world_to_cell(x, y)


def test_world_cell_round_trips_with_a_rotated_origin():
    rng = random.Random(3)
    for _ in range(20):
        h, w = rng.randint(1, 9), rng.randint(1, 9)
        res = rng.choice([0.05, 0.1, 0.25, 1.0])
        origin = (rng.uniform(-5, 5), rng.uniform(-5, 5), rng.choice([0.0, 0.3, -1.2, math.pi / 2]))
        m = GridMap(torch.zeros(h, w, dtype=torch.bool), resolution=res, origin=origin)
        for y in range(h):
            for x in range(w):
                px, py = m.cell_to_world(x, y)
                assert m.world_to_cell(px, py) == (x, y)
                # a point a little off the centre stays in the cell; the centre is res/2 from each side
                c, s = math.cos(origin[2]), math.sin(origin[2])
                assert m.world_to_cell(px + 0.4 * res * c, py + 0.4 * res * s) == (x, y)
        # the lower-left corner of the bottom-left cell sits on the origin
        cx, cy = m.cell_to_world(0, h - 1)
        lx, ly = (cx - origin[0]), (cy - origin[1])
        assert math.isclose(math.hypot(lx, ly), res * math.sqrt(0.5), rel_tol=1e-9)
    with pytest.raises(ValueError, match="has no resolution in metres"):
        GridMap.from_ascii("..").cell_to_world(0, 0)
    with pytest.raises(ValueError, match="resolution must be a positive number"):
        GridMap(torch.zeros(1, 1, dtype=torch.bool), resolution=-1.0)


# ------------------------------------------------------------------- footprint
def _brute_inflate(obs: torch.Tensor, r_cells: float) -> torch.Tensor:
    """Every cell against every blocked cell, centre to centre (the reference)."""
    h, w = obs.shape
    blocked = [(y, x) for y in range(h) for x in range(w) if obs[y, x]]
    out = torch.zeros(h, w, dtype=torch.bool)
    for y in range(h):
        for x in range(w):
            out[y, x] = any((y - by) ** 2 + (x - bx) ** 2 <= r_cells * r_cells + 1e-9 for by, bx in blocked)
    return out


@pytest.mark.parametrize("seed", range(6))
def test_inflation_matches_brute_force(seed):
    g = torch.Generator().manual_seed(seed)
    h, w = int(torch.randint(1, 14, (1,), generator=g)), int(torch.randint(1, 14, (1,), generator=g))
    obs = torch.rand(h, w, generator=g) < [0.02, 0.05, 0.1, 0.3, 0.0, 1.0][seed]
    m = GridMap(obs, resolution=0.05)
    for radius in (0.0, 0.04, 0.05, 0.0707, 0.071, 0.1, 0.112, 0.15, 0.25, 0.6):
        assert torch.equal(inflate(m, radius).obstacles, _brute_inflate(obs, radius / 0.05)), (seed, radius)
    # the distances themselves, where they are within reach
    d2 = squared_distance_within(obs, 3)
    for y in range(h):
        for x in range(w):
            best = min([(y - by) ** 2 + (x - bx) ** 2 for by in range(h) for bx in range(w) if obs[by, bx]
                        and abs(x - bx) <= 3], default=math.inf)
            assert d2[y, x] == best


def test_resample_blocks_a_coarse_cell_when_any_fine_cell_is():
    g = torch.Generator().manual_seed(5)
    obs = torch.rand(7, 10, generator=g) < 0.08
    m = GridMap(obs, resolution=0.05, origin=(1.0, -2.0, 0.0))
    r = resample(m, 0.15)
    assert (r.height, r.width, r.resolution, r.origin) == (3, 4, 0.15, (1.0, -2.0, 0.0))
    for cy in range(3):
        for cx in range(4):  # the fine cells whose centres fall in the coarse cell; off the map counts as blocked
            x0, y0 = r.cell_to_world(cx, cy)
            fine = [(x0 + dx * 0.05, y0 + dy * 0.05) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
            want = False
            for px, py in fine:
                try:
                    want |= not m.is_free(*m.world_to_cell(px, py))
                except ValueError:
                    want = True
            assert bool(r.obstacles[cy, cx]) == want, (cx, cy)
    with pytest.raises(ValueError, match=r"0\.12 m is not a whole multiple of the map's 0\.05 m per cell"):
        resample(m, 0.12)


def test_crop_keeps_every_cell_in_place_in_metres():
    obs = torch.ones(8, 9, dtype=torch.bool)
    obs[2:5, 3:7] = False
    m = GridMap(obs, resolution=0.1, origin=(-3.0, 4.0, 0.4))
    c = crop_to_free(m, margin=1)
    assert (c.height, c.width) == (5, 6)
    for y in range(c.height):
        for x in range(c.width):
            px, py = c.cell_to_world(x, y)
            assert bool(c.obstacles[y, x]) == bool(m.obstacles[m.world_to_cell(px, py)[::-1]])
            assert all(math.isclose(a, b, abs_tol=1e-9) for a, b in zip((px, py), m.cell_to_world(x + 2, y + 1)))


def test_point_cell_names_the_cell_of_an_obstacle_or_off_map_point():
    m = GridMap(torch.tensor([[False, True], [False, False]]), resolution=0.5, origin=(0.0, 0.0, 0.0), name="m")
    assert point_cell(m, (0.1, 0.1)) == (0, 1)
    with pytest.raises(EndpointError, match=r"^goal \(0\.75, 0\.8\) m is in cell \(1, 0\) of map 'm', which is "
                                            r"blocked") as e:
        point_cell(m, (0.75, 0.8), "goal")
    assert e.value.cell == (1, 0)
    with pytest.raises(EndpointError, match=r"^start point \(2, 0\) m is off the map 'm'"):
        point_cell(m, (2.0, 0.0))


# ------------------------------------------------------------------------- CLI
def _room(tmp_path, wall=5):
    """A 10 x 6 map at 0.5 m from (-2, -1): a wall in column 4, rows 0..wall-1 (a gap below it)."""
    a = np.full((6, 10), 254, dtype=np.uint8)
    a[:wall, 4] = 0
    _p5(tmp_path, a)
    return _yaml(tmp_path, resolution="0.5", origin="[-2.0, -1.0, 0.0]")


def test_train_takes_the_endpoints_in_metres(tmp_path, capsys):
    import json

    f = _room(tmp_path)
    out = tmp_path / "out"
    argv = ["train", "--map", str(f), "--start-xy", "-1.6,1.9", "--goal-xy", "2.4,1.9", "--episodes", "400",
            "--seeds", "1", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    d = json.loads((out / "results.json").read_text())
    # x = -2 + 0.5 * col: -1.6 -> col 0, 2.4 -> col 8; y = -1 + 0.5 * (5 - row): 1.9 -> row 0
    assert d["map"]["start"] == [0, 0] and d["map"]["goal"] == [8, 0]
    capsys.readouterr()
    assert main(argv[:4] + ["0.1,1.9"] + argv[5:]) == 2  # x = 0.1: column 4, the wall
    assert capsys.readouterr().err == ("iql-torch: error: start (0.1, 1.9) m is in cell (4, 0) of map 'm', which is "
                                       "blocked (an obstacle, or within the robot's radius of one)\n")
    assert main(argv[:6] + ["9,1.9"] + argv[7:]) == 2
    assert "goal point (9, 1.9) m is off the map 'm' (x in [-2, 3), y in [-1, 2) m)" in capsys.readouterr().err
    # a robot of radius 0.5 m: the cells next to the wall are blocked, the start cell with them
    assert main(["demo", "--map", str(f), "--start-xy", "-0.3,1.9", "--goal-xy", "2.4,1.9", "--robot-radius", "0.5",
                 "--quiet"]) == 2
    assert "start (-0.3, 1.9) m is in cell (3, 0) of map 'm', which is blocked" in capsys.readouterr().err
    # column 2 is 1 m from the wall, free; but the 0.5 m gap under the wall is too narrow for the robot
    assert main(["demo", "--map", str(f), "--start-xy", "-0.8,1.9", "--goal-xy", "2.4,1.9", "--robot-radius", "0.5",
                 "--episodes", "50", "--quiet"]) == 2
    assert "goal (x, y) = (8, 0) is unreachable from start (x, y) = (2, 0)" in capsys.readouterr().err
    assert main(["demo", "--map", str(f), "--start-xy", "-0.8,1.9", "--goal-xy", "2.4,1.9", "--robot-radius", "0.2",
                 "--episodes", "50", "--quiet"]) == 0  # 0.2 m: less than a cell, nothing inflated


def test_demo_plans_on_the_inflated_coarse_cropped_grid(tmp_path, capsys):
    f = _room(tmp_path, wall=4)
    assert main(["demo", "--map", str(f), "--start-xy", "-1.6,1.9", "--goal-xy", "2.4,1.9", "--plan-resolution",
                 "1.0", "--episodes", "300", "--quiet"]) == 0
    # 1 m cells: 5 x 3; fine columns 4 and 5 pair into coarse column 2, blocked in the two top rows:
    # start (0, 0), goal (4, 0), the optimum down, under the wall and up without cutting its corners:
    # (1, 1), (1, 2), (2, 2), (3, 2), (4, 1), (4, 0): 4 straight + 2 diagonal moves
    out = capsys.readouterr().out
    assert "IQL on m (5x3)" in out and "(optimum 6.828, 6 moves)" in out
    assert main(["demo", "--map", str(f), "--start-xy", "-1.6,1.9", "--goal-xy", "2.4,1.9", "--plan-resolution",
                 "1.0", "--robot-radius", "0.5", "--crop", "--episodes", "300", "--quiet"]) == 2
    # inflated by one fine cell first, the gap's top row is blocked, and with it coarse row 2 under the wall
    assert "goal (x, y) = (4, 0) is unreachable from start (x, y) = (0, 0)" in capsys.readouterr().err
    assert main(["demo", "--map", str(f), "--start-xy", "-1.6,1.9", "--start", "0,0", "--quiet"]) == 2
    assert "--start-xy and --start cannot be given together" in capsys.readouterr().err
    assert main(["demo", "--map", str(f), "--plan-resolution", "0.7", "--quiet"]) == 2
    assert "the planning resolution 0.7 m is not a whole multiple of the map's 0.5 m per cell" in \
        capsys.readouterr().err


# ------------------------------------------------------------------- paths out
def test_paths_out_start_and_end_at_the_start_and_goal_in_metres(tmp_path):
    import json

    f = _room(tmp_path)
    out = tmp_path / "out"
    assert main(["train", "--map", str(f), "--start-xy", "-1.6,1.9", "--goal-xy", "2.4,1.1", "--episodes", "600",
                 "--seeds", "1", "--out", str(out), "--quiet"]) == 0
    d = json.loads((out / "paths.json").read_text())
    assert d["frame_id"] == "map" and d["units"] == "m" and set(d["paths"]) == {"optimal", "learned"}
    res = json.loads((out / "results.json").read_text())
    for name, pts in d["paths"].items():
        assert pts[0] == [-1.6, 1.9] and pts[-1] == [2.4, 1.1]
        cells = res["optimum"]["path"] if name == "optimal" else res["runs"][0]["greedy_path"]
        # the points between are the cell centres: x = -2 + 0.5 * (col + 0.5), y = -1 + 0.5 * (6 - row - 0.5)
        assert len(pts) == len(cells)
        for (x, y), (c, r) in zip(pts[1:-1], cells[1:-1]):
            assert math.isclose(x, -2 + 0.5 * (c + 0.5)) and math.isclose(y, -1 + 0.5 * (5.5 - r))
        # CSV and nav_msgs/Path YAML carry the same points
        rows = [ln.split(",") for ln in (out / "paths.csv").read_text().splitlines()[1:] if ln.startswith(name)]
        assert [[float(x), float(y)] for _, _, x, y in rows] == pts
        text = (out / f"path_{name}.yaml").read_text()
        got = [[float(x), float(y)] for x, y in re.findall(r"position: \{x: ([-\d.e]+), y: ([-\d.e]+), z: 0\.0\}",
                                                            text)]
        assert got == pts and text.startswith("header:\n  frame_id: map\n")
        quats = [(float(z), float(w)) for z, w in re.findall(r"z: ([-\d.e]+), w: ([-\d.e]+)\}", text)]
        for (z, w), a, b in zip(quats, pts, pts[1:]):  # each pose faces the next point
            assert math.isclose(2 * math.atan2(z, w), math.atan2(b[1] - a[1], b[0] - a[0]), abs_tol=1e-12)
    assert (out / "paths.png").read_bytes()[:4] == b"\x89PNG"


def test_save_paths_formats_and_errors(tmp_path):
    from iql_torch.world import path_ros_yaml, save_paths, world_path

    m = GridMap(torch.zeros(3, 3, dtype=torch.bool), resolution=0.1, origin=(1.0, 2.0, math.pi / 2))
    pts = world_path(m, [(0, 2), (1, 1), (2, 0)])
    # yaw 90 degrees: the map's x axis points along the world's y; cell (0, 2) centre is 0.05 m along both
    assert [tuple(round(v, 12) for v in p) for p in pts] == [(0.95, 2.05), (0.85, 2.15), (0.75, 2.25)]
    two = path_ros_yaml({"a": pts, "b": pts[:1]})
    assert two.count("---\n") == 1 and two.count("position:") == 4
    assert "poses: []" in path_ros_yaml({"none": []})
    with pytest.raises(ValueError, match=r"p\.txt: a path file is \.csv, \.json or \.yaml / \.yml, got '\.txt'"):
        save_paths(tmp_path / "p.txt", pts)
    with pytest.raises(ValueError, match="frame_id must be a plain name"):
        save_paths(tmp_path / "p.yaml", pts, frame_id="a: b")
    with pytest.raises(ValueError, match="path 'path' has a point that is not finite"):
        save_paths(tmp_path / "p.csv", [(0.0, math.nan)])


# ---------------------------------------------------------------- shipped maps
def test_the_shipped_ros_maps_load_in_metres():
    from iql_torch.world import load_shipped, shipped_path, shipped_ros_maps

    assert shipped_ros_maps() == ["nav2-depot", "turtlebot3-world"]
    tb3, scen = load_shipped("turtlebot3-world")
    assert (tb3.width, tb3.height, tb3.resolution, tb3.origin, scen) == (384, 384, 0.05, (-10.0, -10.0, 0.0), [])
    # the arena's nine pillars stand at x, y in {-1.1, 0, 1.1} m; between them the floor is free
    assert tb3.is_free(*tb3.world_to_cell(-0.55, -0.55)) and not tb3.is_free(*tb3.world_to_cell(1.1, 1.1))
    assert not tb3.is_free(*tb3.world_to_cell(5.0, 5.0))  # outside the arena: unknown, blocked
    depot = load_map(shipped_path("nav2-depot"))
    assert (depot.width, depot.height, depot.resolution, depot.origin) == (604, 307, 0.05, (0.0, 0.0, 0.0))
    assert shipped_path("nav2-depot.pgm").is_file()


def test_add_boxes_blocks_the_cells_whose_centres_lie_in_a_box():
    from iql_torch.world import add_boxes

    for yaw in (0.0, 0.7):
        m = GridMap(torch.zeros(6, 7, dtype=torch.bool), resolution=0.25, origin=(-1.0, 0.5, yaw), name="m")
        box = (-0.6, 0.7, 0.1, 1.3)
        b = add_boxes(m, [box])
        for y in range(6):
            for x in range(7):
                px, py = m.cell_to_world(x, y)
                assert bool(b.obstacles[y, x]) == (box[0] <= px <= box[2] and box[1] <= py <= box[3]), (yaw, x, y)
        assert b.n_free < m.n_free and (b.width, b.height, b.origin) == (m.width, m.height, m.origin)
    with pytest.raises(ValueError, match=r"a box needs finite xmin <= xmax"):
        add_boxes(m, [(1.0, 0.0, 0.0, 1.0)])


def test_a_changed_map_retrain_warm_starts_from_the_learned_table():
    from iql_torch.experiments.changed_map import retrain

    m = GridMap(torch.tensor([[False] * 6, [False, True, True, True, True, False], [False] * 6]), resolution=0.5)
    r = retrain(m, m, (0, 0), (5, 2), "iql", {}, seeds=2)
    # on an unchanged map, learning from scratch again repeats the first run exactly (same seeds) ...
    assert r["scratch"] == {**r["old"], "wall_s": r["scratch"]["wall_s"]}
    # ... and the warm start, greedy from the first step, needs only the stop rule's repeats
    assert r["warm"]["optimal"] == 2 and r["warm"]["env_steps_mean"] < r["scratch"]["env_steps_mean"] / 2
    assert r["warm"]["episode_mean"] <= 2 * 10


def test_a_changed_map_replan_with_a_net_file_needs_no_training(tmp_path):
    from iql_torch.experiments import load_policy, save_policy
    from iql_torch.experiments.changed_map import replan
    from iql_torch.rl import VINQ

    old = GridMap.from_ascii("......\n.####.\n......")
    new = GridMap.from_ascii("...#..\n.####.\n......")  # (0, 0) -> (5, 0): down, along the bottom, up
    net = save_policy(VINQ.planner(8, k=4), tmp_path / "planner.pt")  # too few passes alone: replan raises k
    res = replan(old, new, (0, 0), (5, 0), 8, load_policy(net))
    assert res["k"] >= 9 and res["k_learned"] == res["k"]
    starts_goals = [tuple(map(tuple, p)) for p in res["pairs"]]
    assert starts_goals[0] == ((0, 0), (5, 0)) and len(starts_goals) == 9
    assert all(a != b and new.is_free(*a) and new.is_free(*b) for a, b in starts_goals)
    for key, optimum in (("planner/old", 5.0), ("planner/new", 9.0), ("learned/old", 5.0), ("learned/new", 9.0)):
        r = res["results"][key]
        assert r["case"]["optimum"] == optimum and r["case"]["octile"] == optimum, key
        assert r["success_rate"] == 1.0 and r["mean_gap"] == 0.0 and r["optimal_rows"] == 8, key


def test_a_ros_map_without_endpoints_names_the_metre_options(tmp_path, capsys):
    assert main(["demo", "--map", str(_room(tmp_path)), "--quiet"]) == 2
    assert capsys.readouterr().err == (
        "iql-torch: error: map 'm' has no scenario (no .scen file beside it, and no S and G markers if it is an "
        "ASCII map): give --start X,Y and --goal X,Y (train, demo: or --start-xy and --goal-xy in metres)\n")


def test_a_16_bit_pgm_is_scaled_by_its_maxval(tmp_path):
    # maxval 1000, big-endian words: 0 -> occ 1 (occupied), 500 -> 0.5 (between), 1000 -> 0 (free)
    (tmp_path / "w.pgm").write_bytes(b"P5 3 1 1000\n" + np.array([0, 500, 1000], dtype=">u2").tobytes())
    assert read_occupancy(_yaml(tmp_path, image="w.pgm"))[0].tolist() == [[100, -1, 0]]
    (tmp_path / "w.pgm").write_bytes(b"P5 3 1 1000\n" + np.array([0, 500, 1001], dtype=">u2").tobytes())
    with pytest.raises(MapFormatError, match="a pixel value is above the PGM maxval 1000"):
        read_occupancy(_yaml(tmp_path, image="w.pgm"))
