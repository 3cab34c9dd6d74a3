"""iql_torch.world's maps (errors, formats, gridmap, scenarios, shipped): map and scenario
formats, errors with file and line, GridMap, random maps, endpoint checks and the shipped data."""

import math
import pickle
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from iql_torch.world import EndpointError, GridMap, MapFormatError, Scenario, load_ascii, load_map, load_scenarios, load_shipped, save_scenarios, shipped_names, shipped_path
from iql_torch.world import distance_to_goal, neighbor_moves, shortest_path_lengths  # noqa: E402

SHIPPED_MAPS = [
    "empty-8-8",
    "empty-16-16",
    "empty-32-32",
    "maze-32-32-2",
    "random-32-32-10",
    "room-32-32-4",
    "random-64-64-10",
    "Boston_2_256",
    "paper-25-25",
]


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def movingai(rows: list[str], height: int | None = None, width: int | None = None) -> str:
    h = len(rows) if height is None else height
    w = len(rows[0]) if width is None else width
    return f"type octile\nheight {h}\nwidth {w}\nmap\n" + "".join(r + "\n" for r in rows)


# ------------------------------------------------------------------ errors
def test_map_format_error_message_and_attributes():
    err = MapFormatError("maps/foo.map", 3, "width 7 does not match row of length 6")
    assert str(err) == "maps/foo.map:3: width 7 does not match row of length 6"
    assert (err.path, err.line, err.problem) == ("maps/foo.map", 3, "width 7 does not match row of length 6")
    assert isinstance(err, ValueError)
    assert str(MapFormatError("a.map", None, "empty file")) == "a.map: empty file"
    again = pickle.loads(pickle.dumps(err))
    assert (str(again), again.line) == (str(err), 3)


def test_endpoint_error_attributes_and_pickle():
    err = EndpointError("goal (1, 2) is on an obstacle", endpoint="goal", cell=(1, 2))
    assert isinstance(err, ValueError)
    again = pickle.loads(pickle.dumps(err))
    assert (str(again), again.endpoint, again.cell) == (str(err), "goal", (1, 2))


# --------------------------------------------------------------- Moving AI
def test_load_movingai_characters_and_name(tmp_path):
    p = write(tmp_path, "chars.map", movingai([".GS@", "OTW."]))
    m = load_map(p)
    assert m.name == "chars"
    assert (m.height, m.width) == (2, 4)
    assert m.obstacles.tolist() == [[False, False, False, True], [True, True, True, False]]
    assert m.obstacles.dtype == torch.bool and m.obstacles.device.type == "cpu"


def test_load_movingai_accepts_crlf_and_trailing_blank_lines(tmp_path):
    p = tmp_path / "crlf.map"
    p.write_bytes(b"type octile\r\nheight 2\r\nwidth 2\r\nmap\r\n.@\r\n..\r\n\r\n\r\n")
    assert load_map(p).obstacles.tolist() == [[False, True], [False, False]]


@pytest.mark.parametrize(
    "text, line, problem",
    [
        ("height 2\nwidth 2\nmap\n..\n..\n", 1, "expected 'type octile'"),
        ("type hex\nheight 2\nwidth 2\nmap\n..\n..\n", 1, "unsupported map type 'hex'"),
        ("type octile\nheight two\nwidth 2\nmap\n..\n..\n", 2, "height 'two' is not an integer"),
        ("type octile\nheight 2\nwidth 2.5\nmap\n..\n..\n", 3, "width '2.5' is not an integer"),
        ("type octile\nheight 0\nwidth 2\nmap\n", 2, "height must be positive"),
        ("type octile\nheight 2\nmap\n..\n..\n", 3, "expected 'width <integer>'"),
        ("type octile\nheight 2\nheight 2\nmap\n..\n..\n", 3, "expected 'width <integer>'"),
        ("type octile\nheight 2\nwidth 2\n..\n..\n", 4, "expected 'map'"),
        ("type octile\nheight 2\nwidth 2\n", 3, "expected 'map', got end of file"),
        ("type octile\nheight 2\nwidth 3\nmap\n...\n..\n", 6, "width 3 does not match row of length 2"),
        ("type octile\nheight 2\nwidth 2\nmap\n..\n..@\n", 6, "width 2 does not match row of length 3"),
        ("type octile\nheight 3\nwidth 2\nmap\n..\n..\n", 6, "height 3 does not match the 2 rows found"),
        ("type octile\nheight 1\nwidth 2\nmap\n..\n..\n", 6, "more than height 1 rows"),
        ("type octile\nheight 2\nwidth 2\nmap\n..\n.x\n", 6, "unknown character 'x' at column 1"),
        ("type octile\nheight 2\nwidth 2\nmap\n..\n.#\n", 6, "unknown character '#' at column 1"),
        ("\n\n", None, "empty file"),
    ],
)
def test_movingai_errors_name_file_and_line(tmp_path, text, line, problem):
    p = write(tmp_path, "bad.map", text)
    with pytest.raises(MapFormatError) as info:
        load_map(p)
    err = info.value
    assert err.path == str(p)
    assert err.line == line
    assert problem in err.problem
    prefix = f"{p}:{line}: " if line is not None else f"{p}: "
    assert str(err).startswith(prefix)


def test_width_header_may_come_first(tmp_path):
    p = write(tmp_path, "wh.map", "type octile\nwidth 3\nheight 1\nmap\n.@.\n")
    assert load_map(p).obstacles.tolist() == [[False, True, False]]


# ------------------------------------------------------------------- ASCII
def test_load_ascii_markers_comments_blank_lines(tmp_path):
    text = "; a hand-made map\n\nS..#\n.#.G\n; trailing comment\n"
    m, start, goal = load_ascii(text)
    assert (m.height, m.width, start, goal) == (2, 4, (0, 0), (3, 1))
    assert m.obstacles.tolist() == [[False, False, False, True], [False, True, False, False]]
    assert m.name == "ascii"
    p = write(tmp_path, "hand.txt", text)
    m2, s2, g2 = load_ascii(p)
    assert (m2.name, s2, g2) == ("hand", start, goal)
    assert torch.equal(m2.obstacles, m.obstacles)
    m3, s3, g3 = load_ascii(str(p))  # a one-line string naming a file
    assert (s3, g3) == (start, goal)
    assert load_ascii("..\n..")[1:] == (None, None)
    assert load_ascii(["S.", "@G"])[0].obstacles.tolist() == [[False, False], [True, False]]


def test_load_map_detects_ascii(tmp_path):
    for name in ("hand.txt", "hand.ascii", "hand.grid", "hand.map"):
        p = write(tmp_path, name, "S.#\n..G\n")
        m = load_map(p)
        assert m.name == "hand"
        assert m.obstacles.tolist() == [[False, False, True], [False, False, False]]


@pytest.mark.parametrize(
    "text, line, problem",
    [
        ("...\n..\n", 2, "width 3 (set by line 1) does not match row of length 2"),
        ("; c\n\n...\n; c\n....\n", 5, "width 3 (set by line 3) does not match row of length 4"),
        ("..\n.x\n", 2, "unknown character 'x' at column 1"),
        ("S.\n.S\n", 2, "second start marker 'S'"),
        ("G.\n.G\n", 2, "second goal marker 'G'"),
        ("; only comments\n\n", None, "no map rows"),
    ],
)
def test_ascii_errors_name_file_and_line(tmp_path, text, line, problem):
    p = write(tmp_path, "bad.txt", text)
    with pytest.raises(MapFormatError) as info:
        load_ascii(p)
    assert info.value.line == line
    assert problem in info.value.problem
    assert info.value.path == str(p)
    with pytest.raises(MapFormatError):
        load_map(p)
    with pytest.raises(MapFormatError):
        GridMap.from_ascii(text)


# ----------------------------------------------------------------- GridMap
def test_gridmap_basics():
    m = GridMap.from_ascii(".#.\n...", name="t")
    assert (m.height, m.width, m.n_cells, m.n_free) == (2, 3, 6, 5)
    assert m.blocked_fraction == pytest.approx(1 / 6)
    assert m.is_free(0, 0) and not m.is_free(1, 0)
    assert not m.is_free(-1, 0) and not m.is_free(3, 0) and not m.is_free(0, 2)
    assert m.in_bounds(2, 1) and not m.in_bounds(2, 2)
    for y in range(2):
        for x in range(3):
            i = m.cell_index(x, y)
            assert i == y * 3 + x
            assert m.cell_xy(i) == (x, y)
    with pytest.raises(ValueError, match=r"cell \(3, 0\) is outside"):
        m.cell_index(3, 0)
    with pytest.raises(ValueError, match="cell index 6"):
        m.cell_xy(6)
    assert torch.equal(m.free, ~m.obstacles)
    assert "name='t'" in repr(m) and "height=2" in repr(m)


def test_gridmap_copies_and_validates_obstacles():
    raw = torch.zeros(2, 2, dtype=torch.bool)
    m = GridMap(raw)
    raw[0, 0] = True
    assert not bool(m.obstacles[0, 0])
    assert GridMap(torch.tensor([[0, 1]])).obstacles.tolist() == [[False, True]]
    assert GridMap([[True, False]]).obstacles.tolist() == [[True, False]]
    with pytest.raises(ValueError, match="2-D"):
        GridMap(torch.zeros(2, 2, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match="2-D"):
        GridMap(torch.zeros(0, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match="bool"):
        GridMap(torch.full((2, 2), 0.5))
    with pytest.raises(ValueError, match="bool"):
        GridMap(torch.tensor([[0, 2]]))


def test_gridmap_equality_and_hash():
    a = GridMap.from_ascii(".#\n..", name="x")
    b = GridMap.from_ascii(".#\n..", name="x")
    c = GridMap.from_ascii(".#\n..", name="y")
    d = GridMap.from_ascii("..\n..", name="x")
    e = GridMap.from_ascii(".#..", name="x")
    assert a == b and hash(a) == hash(b)
    assert a != c and a != d and a != e
    assert len({a, b, c, d, e}) == 4
    assert (a == "x") is False
    with pytest.raises(AttributeError):
        a.name = "z"  # frozen


def test_ascii_round_trip_and_markers():
    text = "..#.\n#...\n...#\n"
    m = GridMap.from_ascii(text)
    assert m.to_ascii() == text
    assert GridMap.from_ascii(m.to_ascii()) == m
    drawn = m.to_ascii(start=(0, 0), goal=(3, 1))
    assert drawn == "S.#.\n#..G\n...#\n"
    m2, s, g = load_ascii(drawn)
    assert (m2, s, g) == (m, (0, 0), (3, 1))
    with pytest.raises(EndpointError, match="start"):
        m.to_ascii(start=(2, 0))


def test_save_and_load_movingai_round_trip(tmp_path):
    m = GridMap.random(7, 11, 0.3, seed=3)
    p = m.save(tmp_path / "rt.map")
    text = p.read_text()
    assert text.startswith("type octile\nheight 7\nwidth 11\nmap\n")
    back = load_map(p)
    assert back.name == "rt"
    assert torch.equal(back.obstacles, m.obstacles)


# ------------------------------------------------------------ random maps
def test_random_is_deterministic_per_seed():
    a = GridMap.random(12, 9, 0.3, seed=11)
    b = GridMap.random(12, 9, 0.3, seed=11)
    c = GridMap.random(12, 9, 0.3, seed=12)
    assert a == b
    assert not torch.equal(a.obstacles, c.obstacles)
    assert (a.height, a.width) == (12, 9)
    assert GridMap.random(5, 5, 0.0, seed=0).n_free == 25


def _connected(m: GridMap, s, g, corner_cutting: bool) -> bool:
    return math.isfinite(float(shortest_path_lengths(m, [s], [g], corner_cutting=corner_cutting)[0]))


@settings(max_examples=40, deadline=None)
@given(
    h=st.integers(1, 10),
    w=st.integers(1, 10),
    density=st.sampled_from([0.0, 0.2, 0.35, 0.45]),
    seed=st.integers(0, 10_000),
    corner_cutting=st.booleans(),
    data=st.data(),
)
def test_random_endpoints_free_and_connected(h, w, density, seed, corner_cutting, data):
    start = (data.draw(st.integers(0, w - 1)), data.draw(st.integers(0, h - 1)))
    goal = (data.draw(st.integers(0, w - 1)), data.draw(st.integers(0, h - 1)))
    try:
        m = GridMap.random(h, w, density, seed, start=start, goal=goal, corner_cutting=corner_cutting, max_tries=200)
    except RuntimeError:
        return  # possible at high density on thin maps; the error path is tested below
    assert m.is_free(*start) and m.is_free(*goal)
    assert _connected(m, start, goal, corner_cutting)
    again = GridMap.random(h, w, density, seed, start=start, goal=goal, corner_cutting=corner_cutting, max_tries=200)
    assert again == m


def test_random_default_endpoints_are_corners():
    m = GridMap.random(9, 13, 0.4, seed=5)
    assert m.is_free(0, 0) and m.is_free(12, 8)
    assert _connected(m, (0, 0), (12, 8), corner_cutting=False)


def test_random_corner_cutting_flag_changes_the_connectivity_rule():
    # a seed whose first draw connects the corners only through a cut corner
    for seed in range(300):
        try:
            m = GridMap.random(6, 6, 0.45, seed, corner_cutting=True, max_tries=1)
        except RuntimeError:
            continue
        if not _connected(m, (0, 0), (5, 5), corner_cutting=False):
            break
    else:
        pytest.fail("no seed in range(300) gives a corner-cut-only connection")
    assert _connected(m, (0, 0), (5, 5), corner_cutting=True)
    strict = GridMap.random(6, 6, 0.45, seed, corner_cutting=False)
    assert _connected(strict, (0, 0), (5, 5), corner_cutting=False)
    assert strict != m  # the strict rule re-drew the map


def test_random_errors():
    with pytest.raises(RuntimeError, match="after 5 tries"):
        GridMap.random(4, 4, 1.0, seed=0, max_tries=5)
    with pytest.raises(EndpointError, match=r"start \(4, 0\) is outside") as info:
        GridMap.random(4, 4, 0.1, seed=0, start=(4, 0))
    assert info.value.endpoint == "start"
    with pytest.raises(EndpointError, match="goal"):
        GridMap.random(4, 4, 0.1, seed=0, goal=(0, -1))
    with pytest.raises(ValueError, match="density"):
        GridMap.random(4, 4, 1.5, seed=0)
    with pytest.raises(ValueError, match="positive"):
        GridMap.random(0, 4, 0.1, seed=0)
    with pytest.raises(ValueError, match="max_tries"):
        GridMap.random(4, 4, 0.1, seed=0, max_tries=0)
    # adjacent endpoints stay connected even on a full map
    m = GridMap.random(3, 3, 1.0, seed=0, start=(0, 0), goal=(1, 0))
    assert m.n_free == 2


# --------------------------------------------------------------- endpoints
def test_check_endpoints():
    m = GridMap.from_ascii(".#.\n.#.\n...", name="u")
    m.check_endpoints((0, 0), (2, 0))
    m.check_endpoints((0, 0), (0, 0))
    cases = [
        (((3, 0), (0, 0)), "start", (3, 0), r"start \(3, 0\) is outside the 3x3 map 'u'"),
        (((0, 0), (0, -1)), "goal", (0, -1), r"goal \(0, -1\) is outside"),
        (((1, 0), (0, 0)), "start", (1, 0), r"start \(1, 0\) is on an obstacle"),
        (((0, 0), (1, 1)), "goal", (1, 1), r"goal \(1, 1\) is on an obstacle"),
    ]
    for (s, g), endpoint, cell, message in cases:
        with pytest.raises(EndpointError, match=message) as info:
            m.check_endpoints(s, g)
        assert (info.value.endpoint, info.value.cell) == (endpoint, cell)
    walled = GridMap.from_ascii(".#.\n.#.\n.#.", name="w")
    with pytest.raises(EndpointError, match=r"goal \(2, 0\) is unreachable from start \(0, 0\) on map 'w'"):
        walled.check_endpoints((0, 0), (2, 0))
    with pytest.raises(ValueError, match="pair of integers"):
        m.check_endpoints((0.5, 0), (0, 0))


def test_check_endpoints_corner_cutting():
    m = GridMap.from_ascii(".#\n#.")
    with pytest.raises(EndpointError, match="unreachable"):
        m.check_endpoints((0, 0), (1, 1))
    m.check_endpoints((0, 0), (1, 1), corner_cutting=True)


# --------------------------------------------------------------- scenarios
def test_load_scenarios_version_1(tmp_path):
    p = write(
        tmp_path,
        "a.scen",
        "version 1\n3\ta.map\t4\t2\t0\t0\t3\t1\t3.41421356\n0\ta.map\t4\t2\t1\t1\t1\t1\t0\n\n",
    )
    rows = load_scenarios(p)
    assert rows == [
        Scenario(3, "a.map", 4, 2, (0, 0), (3, 1), 3.41421356),
        Scenario(0, "a.map", 4, 2, (1, 1), (1, 1), 0.0),
    ]
    assert rows[0].map_stem == "a"


def test_load_scenarios_old_styles(tmp_path):
    old = "version 1.0\n0 maps/dao/arena.map 49 49 1 11 1 12 1\n1   maps/dao/arena.map  49 49 1 13 4 12 3.41421\n"
    rows = load_scenarios(write(tmp_path, "old.scen", old))
    assert [r.start for r in rows] == [(1, 11), (1, 13)]
    assert rows[0].map_name == "maps/dao/arena.map" and rows[0].map_stem == "arena"
    assert rows[1].optimal_length == pytest.approx(3.41421)
    bare = "0 maps/dao/arena.map 49 49 1 11 1 12 1\n"
    assert load_scenarios(write(tmp_path, "bare.scen", bare)) == rows[:1]


@pytest.mark.parametrize(
    "row, problem",
    [
        ("0\ta.map\t4\t2\t0\t0\t3\t1", "expected 9 fields, found 8"),
        ("0\ta.map\t4\t2\t0\t0\t3\t1\t3\t7", "expected 9 fields, found 10"),
        ("x\ta.map\t4\t2\t0\t0\t3\t1\t3", "field bucket 'x' is not an integer"),
        ("0\ta.map\t4\t2\t0.5\t0\t3\t1\t3", "field start_x '0.5' is not an integer"),
        ("0\ta.map\t4\t2\t0\t0\t3\t1\tlong", "field optimal_length 'long' is not a number"),
        ("0\ta.map\t4\t2\t0\t0\t3\t1\t-1", "must be finite and >= 0"),
        ("0\ta.map\t4\t2\t0\t0\t3\t1\tnan", "must be finite and >= 0"),
        ("0\ta.map\t0\t2\t0\t0\t3\t1\t3", "map size 0x2 must be positive"),
        ("0\ta.map\t4\t2\t4\t0\t3\t1\t3", r"start (4, 0) is outside the 4x2 map"),
        ("0\ta.map\t4\t2\t0\t0\t3\t2\t3", r"goal (3, 2) is outside the 4x2 map"),
        ("0\ta.map\t4\t2\t-1\t0\t3\t1\t3", r"start (-1, 0) is outside"),
    ],
)
def test_scenario_row_errors(tmp_path, row, problem):
    p = write(tmp_path, "bad.scen", "version 1\n0\ta.map\t4\t2\t0\t0\t1\t0\t1\n" + row + "\n")
    with pytest.raises(MapFormatError) as info:
        load_scenarios(p)
    assert info.value.line == 3
    assert problem in info.value.problem
    assert str(info.value).startswith(f"{p}:3: ")


def test_scenario_version_errors(tmp_path):
    with pytest.raises(MapFormatError, match=":1: unknown scenario version 'x'"):
        load_scenarios(write(tmp_path, "v.scen", "version x\n"))
    with pytest.raises(MapFormatError, match=":1: malformed version line"):
        load_scenarios(write(tmp_path, "v2.scen", "version\n"))


def test_scenarios_checked_against_map(tmp_path):
    m = GridMap.from_ascii("..#.\n....", name="a")
    good = "version 1\n0\ta.map\t4\t2\t0\t0\t3\t1\t3.41421356\n"
    assert len(load_scenarios(write(tmp_path, "g.scen", good), m)) == 1
    size = write(tmp_path, "s.scen", "version 1\n0\ta.map\t5\t2\t0\t0\t3\t1\t3\n")
    with pytest.raises(MapFormatError, match=r":2: scenario map size 5x2 does not match map 'a' \(4x2\)"):
        load_scenarios(size, m)
    load_scenarios(size)  # fine without the map
    start = write(tmp_path, "st.scen", "version 1\n0\ta.map\t4\t2\t0\t0\t3\t1\t3\n0\ta.map\t4\t2\t2\t0\t3\t1\t3\n")
    with pytest.raises(EndpointError) as info:
        load_scenarios(start, m)
    assert str(info.value).startswith(f"{start}:3: start (2, 0) is on an obstacle")
    assert (info.value.endpoint, info.value.cell) == ("start", (2, 0))
    goal = write(tmp_path, "go.scen", "version 1\n0\ta.map\t4\t2\t0\t0\t2\t0\t3\n")
    with pytest.raises(EndpointError, match=r"go.scen:2: goal \(2, 0\) is on an obstacle"):
        load_scenarios(goal, m)


def test_save_scenarios_round_trip(tmp_path):
    rows = [Scenario(1, "x.map", 5, 4, (0, 1), (4, 3), 4.82842712), Scenario(0, "x.map", 5, 4, (2, 2), (2, 3), 1.0)]
    p = save_scenarios(tmp_path / "x.scen", rows)
    assert p.read_text().splitlines()[0] == "version 1"
    assert load_scenarios(p) == rows


# ---------------------------------------------------------------- shipped
def test_shipped_path_and_names():
    names = shipped_names()
    for stem in SHIPPED_MAPS:
        assert stem in names
        p = shipped_path(stem)
        assert p.name == f"{stem}.map" and p.is_file()
        assert shipped_path(f"{stem}.map") == p
    p = shipped_path("random-32-32-10-random-1.scen")
    assert p.is_file() and p.suffix == ".scen"
    assert "random-32-32-10-random-1.scen" in names
    assert shipped_path("README.md").is_file()
    assert "Boston_2_256" in names and "Boston_2_256.map.scen" in names  # the 256x256 scale map
    with pytest.raises(FileNotFoundError, match="no shipped map or scenario named 'nope'.*paper-25-25"):
        shipped_path("nope")


def test_shipped_data_lives_in_envs_package_folder():
    p = shipped_path("paper-25-25")
    assert p.parent.name in ("envs", "_envs")
    assert (p.parent / "__init__.py").is_file()
    assert (p.parent / "README.md").read_text().count("Moving AI") >= 1


@pytest.mark.parametrize("stem", SHIPPED_MAPS)
def test_load_shipped(stem):
    m, scen = load_shipped(stem)
    assert m.name == stem
    assert scen, "every shipped map has scenarios"
    assert all((s.width, s.height) == (m.width, m.height) for s in scen)
    assert all(s.map_stem == stem for s in scen)
    assert load_shipped(f"{stem}.map")[0] == m


def test_load_shipped_unknown():
    with pytest.raises(FileNotFoundError):
        load_shipped("no-such-map")


def _count_optimal_paths(m: GridMap, start, goal) -> int:
    d = distance_to_goal(m, [goal])[0].tolist()
    free = m.free.tolist()
    cells = sorted((d[y][x], x, y) for y in range(m.height) for x in range(m.width) if math.isfinite(d[y][x]))
    count: dict = {}
    for v, x, y in cells:
        if (x, y) == tuple(goal):
            count[(x, y)] = 1
            continue
        c = 0
        for dx, dy, w in neighbor_moves():
            nx, ny = x + dx, y + dy
            if not (0 <= nx < m.width and 0 <= ny < m.height and free[ny][nx]):
                continue
            if dx and dy and not (free[y][nx] and free[ny][x]):
                continue
            if abs(v - w - d[ny][nx]) < 1e-9:
                c += count.get((nx, ny), 0)
        count[(x, y)] = c
    return count[tuple(start)]


def test_paper_25_25_reconstruction():
    m, scen = load_shipped("paper-25-25")
    assert (m.height, m.width) == (25, 25)
    assert 0.15 <= m.blocked_fraction <= 0.20
    assert len(scen) == 1
    sc = scen[0]
    assert (sc.start, sc.goal, sc.bucket) == ((2, 2), (17, 17), 6)
    length = float(shortest_path_lengths(m, [sc.start], [sc.goal])[0])
    assert length == pytest.approx(sc.optimal_length, abs=1e-8)
    # 21 moves: 12 straight + 9 diagonal
    assert length == pytest.approx(12 + 9 * math.sqrt(2), abs=1e-9)
    assert length > 15 * math.sqrt(2) + 3  # obstacles force a real detour
    assert _count_optimal_paths(m, sc.start, sc.goal) == 1
    # every free cell is connected to the goal
    assert bool(torch.isfinite(distance_to_goal(m, [sc.goal])[0])[m.free].all())
