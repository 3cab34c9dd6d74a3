"""iql_torch.world.planner: exact shortest paths.

Ground truth: every row of every Moving AI scenario file (shared maps, incl. the
256x256 Boston map) and of the shipped ones; a plain heapq Dijkstra on random
small maps (hypothesis); hand-computed tiny cases."""

import heapq
import math
import time
from pathlib import Path

import numpy as np
import pytest
import torch

torch.set_num_threads(1)

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from iql_torch.world import solver  # noqa: E402
from iql_torch.world import EndpointError, GridMap, load_map, load_scenarios, load_shipped, shipped_names  # noqa: E402
from iql_torch.core.grid import SQRT2
from iql_torch.world import distance_to_goal, octile_distance, path_length, shortest_path, shortest_path_lengths

SHARED = Path(__file__).resolve().parents[2] / "shared" / "maps"
INF = math.inf


def grid(text: str) -> GridMap:
    return GridMap.from_ascii(text)


def tolerance(length: float) -> float:
    return max(1e-4, 1e-5 * length)


# ----------------------------------------------------------- reference
def dijkstra(free: list[list[bool]], goal, *, diagonal=True, corner_cutting=False) -> list[list[float]]:
    """Plain Dijkstra from ``goal`` over the 8- (or 4-) connected grid; inf where unreachable."""
    h, w = len(free), len(free[0])
    dist = [[INF] * w for _ in range(h)]
    gx, gy = goal
    if not free[gy][gx]:
        return dist
    dist[gy][gx] = 0.0
    heap = [(0.0, gx, gy)]
    moves = [(1, 0), (-1, 0), (0, 1), (0, -1)]
    if diagonal:
        moves += [(1, 1), (1, -1), (-1, 1), (-1, -1)]
    while heap:
        d, x, y = heapq.heappop(heap)
        if d > dist[y][x]:
            continue
        for dx, dy in moves:
            nx, ny = x + dx, y + dy
            if not (0 <= nx < w and 0 <= ny < h and free[ny][nx]):
                continue
            if dx and dy and not corner_cutting and not (free[y][nx] and free[ny][x]):
                continue
            nd = d + (SQRT2 if dx and dy else 1.0)
            if nd < dist[ny][nx]:
                dist[ny][nx] = nd
                heapq.heappush(heap, (nd, nx, ny))
    return dist


# ---------------------------------------------------- hand-computed cases
def test_open_grid_field():
    d = distance_to_goal(grid("...\n...\n..."), [(0, 0)])
    assert d.shape == (1, 3, 3) and d.dtype == torch.float64
    expected = [[0, 1, 2], [1, SQRT2, 1 + SQRT2], [2, 1 + SQRT2, 2 * SQRT2]]
    assert torch.allclose(d[0], torch.tensor(expected, dtype=torch.float64), atol=0, rtol=1e-15)


def test_corner_cutting_rule():
    m = grid("..\n#.")
    assert shortest_path_lengths(m, [(0, 0)], [(1, 1)]).tolist() == [2.0]
    assert shortest_path_lengths(m, [(0, 0)], [(1, 1)], corner_cutting=True).tolist() == [SQRT2]
    gap = grid(".#\n#.")
    assert shortest_path_lengths(gap, [(0, 0)], [(1, 1)]).tolist() == [INF]
    assert shortest_path_lengths(gap, [(0, 0)], [(1, 1)], corner_cutting=True).tolist() == [SQRT2]
    d = distance_to_goal(gap, [(0, 0)])[0]
    assert d.tolist() == [[0.0, INF], [INF, INF]]


def test_four_connected():
    m = grid("....\n.##.\n....")
    assert shortest_path_lengths(m, [(0, 0)], [(3, 2)], diagonal=False).tolist() == [5.0]
    assert shortest_path_lengths(m, [(0, 1)], [(3, 1)], diagonal=False).tolist() == [5.0]
    d = distance_to_goal(grid("...\n..."), [(0, 0)], diagonal=False)[0]
    assert d.tolist() == [[0, 1, 2], [1, 2, 3]]
    assert shortest_path_lengths(grid(".#\n#."), [(0, 0)], [(1, 1)], diagonal=False, corner_cutting=True).tolist() == [INF]


def test_detour_around_wall():
    m = grid(".....\n.###.\n.#...\n.#.#.\n...#.")
    # (2, 2) sits in a pocket; both ways out (down-left or right-up) are 8 straight
    # moves because every diagonal shortcut would cut a wall corner
    assert shortest_path_lengths(m, [(2, 2)], [(0, 0)]).item() == 8.0
    assert shortest_path_lengths(m, [(2, 2)], [(0, 0)], corner_cutting=True).item() == pytest.approx(4 + 2 * SQRT2)
    ref = dijkstra(m.free.tolist(), (0, 0))
    got = distance_to_goal(m, [(0, 0)])[0].tolist()
    assert got == ref  # integer lengths: exact


def test_unreachable_and_blocked_endpoints_give_inf():
    m = grid("..#..\n..#..")
    assert shortest_path_lengths(m, [(0, 0), (0, 0), (2, 0), (1, 1)], [(4, 1), (2, 1), (0, 0), (1, 1)]).tolist() == [
        INF,
        INF,
        INF,
        0.0,
    ]
    d = distance_to_goal(m, [(2, 0), (0, 0)])
    assert bool(torch.isinf(d[0]).all())
    assert bool(torch.isinf(d[1, :, 2:]).all()) and bool(torch.isfinite(d[1, :, :2]).all())


def test_thin_and_tall_maps():
    row = grid(".....")
    assert distance_to_goal(row, [(1, 0)])[0].tolist() == [[1, 0, 1, 2, 3]]
    col = grid(".\n.\n#\n.\n.")
    assert distance_to_goal(col, [(0, 4)])[0].flatten().tolist() == [INF, INF, INF, 1.0, 0.0]
    single = grid(".")
    assert distance_to_goal(single, [(0, 0)]).tolist() == [[[0.0]]]
    assert shortest_path(single, (0, 0), (0, 0)) == [(0, 0)]
    tall = GridMap.random(40, 3, 0.25, seed=2, start=(0, 0), goal=(2, 39))
    ref = dijkstra(tall.free.tolist(), (2, 39))
    got = distance_to_goal(tall, [(2, 39)])[0]
    assert torch.allclose(got, torch.tensor(ref, dtype=torch.float64), rtol=1e-12, atol=0)


def test_input_forms_dtype_and_duplicates():
    m = GridMap.random(9, 7, 0.2, seed=4)
    goals = [(0, 0), (6, 8), (0, 0)]
    a = distance_to_goal(m, goals)
    b = distance_to_goal(m, torch.tensor(goals))
    assert torch.equal(a, b) and torch.equal(a[0], a[2])
    single = distance_to_goal(m, (6, 8))
    assert single.shape == (1, 9, 7) and torch.equal(single[0], a[1])
    assert torch.equal(distance_to_goal(m, np.array(goals)), a)
    assert torch.equal(distance_to_goal(m, np.array([6, 8]))[0], a[1])
    assert distance_to_goal(m.obstacles, goals).equal(a)
    f32 = distance_to_goal(m, goals, dtype=torch.float32)
    assert f32.dtype == torch.float32 and torch.allclose(f32, a.float())
    assert distance_to_goal(m, []).shape == (0, 9, 7)
    assert shortest_path_lengths(m, [], []).shape == (0,)
    one = shortest_path_lengths(m, (0, 0), (6, 8))
    assert one.shape == (1,) and one.item() == pytest.approx(a[1, 0, 0].item())


def test_validation_errors():
    m = grid("...\n...")
    with pytest.raises(ValueError, match=r"goals\[1\] = \(3, 0\) is outside the 3x2 map"):
        distance_to_goal(m, [(0, 0), (3, 0)])
    with pytest.raises(ValueError, match=r"starts\[0\] = \(0, -1\) is outside"):
        shortest_path_lengths(m, [(0, -1)], [(0, 0)])
    with pytest.raises(ValueError, match="differ in length: 2 != 1"):
        shortest_path_lengths(m, [(0, 0), (1, 1)], [(0, 0)])
    with pytest.raises(ValueError, match=r"shape \[N, 2\]"):
        distance_to_goal(m, torch.zeros(2, 3, dtype=torch.long))
    with pytest.raises(ValueError, match="integer"):
        distance_to_goal(m, torch.zeros(1, 2))
    with pytest.raises(ValueError, match="pair of integers"):
        distance_to_goal(m, [(0.5, 0)])
    with pytest.raises(ValueError, match="pair of integers"):
        distance_to_goal(m, [(0, 0, 0)])
    with pytest.raises(ValueError, match="bool tensor"):
        distance_to_goal(torch.zeros(2, 2), [(0, 0)])
    with pytest.raises(ValueError, match=r"\[H, W\]"):
        distance_to_goal(torch.zeros(2, 2, 2, dtype=torch.bool), [(0, 0)])


def test_octile_distance():
    assert octile_distance((0, 0), (3, 1)) == pytest.approx(2 + SQRT2)
    assert octile_distance((5, 5), (5, 5)) == 0.0
    assert octile_distance((0, 0), (3, 1), diagonal=False) == 4.0


# ----------------------------------------------------------- paths
def test_shortest_path_is_valid_and_optimal():
    m = GridMap.random(15, 15, 0.3, seed=9)
    path = shortest_path(m, (0, 0), (14, 14))
    assert path[0] == (0, 0) and path[-1] == (14, 14)
    length = path_length(path, grid_map=m)
    assert length == pytest.approx(shortest_path_lengths(m, [(0, 0)], [(14, 14)]).item(), abs=1e-9)
    assert shortest_path(m, (0, 0), (14, 14)) == path  # deterministic


def test_shortest_path_tie_break_prefers_straight_moves():
    m = grid("...\n...")
    assert shortest_path(m, (0, 0), (2, 1)) == [(0, 0), (1, 0), (2, 1)]
    assert shortest_path(m, (0, 0), (2, 0)) == [(0, 0), (1, 0), (2, 0)]
    assert shortest_path(m, (0, 0), (2, 1), diagonal=False) == [(0, 0), (1, 0), (2, 0), (2, 1)]


def test_shortest_path_endpoint_errors():
    m = grid("..#..\n..#..")
    with pytest.raises(EndpointError, match=r"goal \(4, 1\) is unreachable from start \(0, 0\)") as info:
        shortest_path(m, (0, 0), (4, 1))
    assert info.value.endpoint == "goal"
    with pytest.raises(EndpointError, match=r"start \(2, 0\) is on an obstacle"):
        shortest_path(m, (2, 0), (0, 0))
    with pytest.raises(EndpointError, match=r"goal \(5, 0\) is outside the 5x2 map"):
        shortest_path(m, (0, 0), (5, 0))
    with pytest.raises(EndpointError, match="start"):
        shortest_path(m, (-1, 0), (0, 0))
    with pytest.raises(ValueError, match="pair of integers"):
        shortest_path(m, (0.5, 0), (0, 0))


def test_shortest_path_corner_cutting():
    m = grid(".#\n#.")
    assert shortest_path(m, (0, 0), (1, 1), corner_cutting=True) == [(0, 0), (1, 1)]
    with pytest.raises(EndpointError, match="unreachable"):
        shortest_path(m, (0, 0), (1, 1))


def test_path_length_validation():
    assert path_length([(3, 3)]) == 0.0
    assert path_length([(0, 0), (1, 1), (2, 1), (2, 2)]) == pytest.approx(2 + SQRT2)
    assert path_length(torch.tensor([[0, 0], [1, 0]])) == 1.0
    with pytest.raises(ValueError, match="empty"):
        path_length([])
    with pytest.raises(ValueError, match=r"step 1 -> 2 from \(1, 0\) to \(3, 0\) is not a move"):
        path_length([(0, 0), (1, 0), (3, 0)])
    with pytest.raises(ValueError, match="not a move"):
        path_length([(0, 0), (0, 0)])
    with pytest.raises(ValueError, match="not a move"):
        path_length([(0, 0), (1, 1)], diagonal=False)
    m = grid("..\n#.")
    with pytest.raises(ValueError, match="cuts a corner"):
        path_length([(0, 0), (1, 1)], grid_map=m)
    assert path_length([(0, 0), (1, 1)], grid_map=m, corner_cutting=True) == SQRT2
    with pytest.raises(ValueError, match=r"path\[1\] = \(0, 1\) is not a free cell"):
        path_length([(0, 0), (0, 1)], grid_map=m)


# ------------------------------------------------- property: vs Dijkstra
@settings(max_examples=60, deadline=None)
@given(
    h=st.integers(1, 9),
    w=st.integers(1, 9),
    density=st.sampled_from([0.0, 0.15, 0.3, 0.45]),
    seed=st.integers(0, 100_000),
    mode=st.sampled_from([(True, False), (True, True), (False, False)]),
    data=st.data(),
)
def test_property_matches_dijkstra(h, w, density, seed, mode, data):
    diagonal, corner_cutting = mode
    gen = torch.Generator().manual_seed(seed)
    m = GridMap(torch.rand(h, w, generator=gen) < density)
    free = m.free.tolist()
    free_cells = [(x, y) for y in range(h) for x in range(w) if free[y][x]]
    if not free_cells:
        return
    goals = [free_cells[data.draw(st.integers(0, len(free_cells) - 1))] for _ in range(data.draw(st.integers(1, 3)))]
    fields = distance_to_goal(m, goals, diagonal=diagonal, corner_cutting=corner_cutting)
    starts = []
    for k, goal in enumerate(goals):
        ref = dijkstra(free, goal, diagonal=diagonal, corner_cutting=corner_cutting)
        for y in range(h):
            for x in range(w):
                got = fields[k, y, x].item()
                if math.isinf(ref[y][x]):
                    assert math.isinf(got), (goal, (x, y))
                else:
                    assert got == pytest.approx(ref[y][x], rel=1e-12, abs=1e-12), (goal, (x, y))
        starts.append(free_cells[data.draw(st.integers(0, len(free_cells) - 1))])
    lengths = shortest_path_lengths(m, starts, goals, diagonal=diagonal, corner_cutting=corner_cutting)
    for (sx, sy), goal, length in zip(starts, goals, lengths.tolist()):
        ref = dijkstra(free, goal, diagonal=diagonal, corner_cutting=corner_cutting)[sy][sx]
        if math.isinf(ref):
            assert math.isinf(length)
            with pytest.raises(EndpointError):
                shortest_path(m, (sx, sy), goal, diagonal=diagonal, corner_cutting=corner_cutting)
            continue
        assert length == pytest.approx(ref, rel=1e-12, abs=1e-12)
        path = shortest_path(m, (sx, sy), goal, diagonal=diagonal, corner_cutting=corner_cutting)
        assert path[0] == (sx, sy) and path[-1] == goal
        assert path_length(path, grid_map=m, diagonal=diagonal, corner_cutting=corner_cutting) == pytest.approx(
            ref, rel=1e-12, abs=1e-12
        )


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), density=st.sampled_from([0.1, 0.3]), data=st.data())
def test_property_batched_pairs_with_shared_endpoints(seed, density, data):
    # many pairs sharing starts and goals (exercises grouping, side swap, region unions)
    m = GridMap.random(12, 17, density, seed)
    free = [(x, y) for y in range(12) for x in range(17) if m.is_free(x, y)]
    pick = st.integers(0, len(free) - 1)
    pool_s = [free[data.draw(pick)] for _ in range(3)]
    pool_g = [free[data.draw(pick)] for _ in range(5)]
    starts = [pool_s[data.draw(st.integers(0, 2))] for _ in range(20)]
    goals = [pool_g[data.draw(st.integers(0, 4))] for _ in range(20)]
    got = shortest_path_lengths(m, starts, goals)
    fl = m.free.tolist()
    for s, g, v in zip(starts, goals, got.tolist()):
        ref = dijkstra(fl, g)[s[1]][s[0]]
        assert (math.isinf(ref) and math.isinf(v)) or v == pytest.approx(ref, rel=1e-12, abs=1e-12)


def test_small_batches_stream_through_the_same_results(monkeypatch):
    m, scen = load_shipped("room-32-32-4")
    starts, goals = [s.start for s in scen], [s.goal for s in scen]
    full = shortest_path_lengths(m, starts, goals)
    fields = distance_to_goal(m, goals[:40])
    monkeypatch.setattr(solver, "_CHUNK_ELEMENTS", 7 * 32 * 32)  # 7 columns at a time
    assert torch.equal(shortest_path_lengths(m, starts, goals), full)
    assert torch.equal(distance_to_goal(m, goals[:40]), fields)
    # repeated goals with several starts each
    rep = shortest_path_lengths(m, starts[:30] + starts[30:60], goals[:30] + goals[:30])
    ref = torch.cat([full[:30], shortest_path_lengths(m, starts[30:60], goals[:30])])
    assert torch.equal(rep, ref)


# ------------------------------------------- benchmark ground truth
def _check_rows(grid_map: GridMap, rows, label: str) -> None:
    got = shortest_path_lengths(grid_map, [r.start for r in rows], [r.goal for r in rows])
    want = torch.tensor([r.optimal_length for r in rows], dtype=torch.float64)
    tol = torch.clamp(1e-5 * want, min=1e-4)
    bad = ((got - want).abs() > tol).nonzero().flatten().tolist()
    assert not bad, f"{label}: {len(bad)} rows differ, first {rows[bad[0]]} -> {got[bad[0]].item()}"


def _shared_scen_files() -> list[Path]:
    return sorted(SHARED.glob("*.scen")) if SHARED.is_dir() else []


def _map_of(scen: Path) -> Path:
    name = scen.name
    for suffix in (".map.scen", "-random-1.scen", "-even-1.scen", ".scen"):
        if name.endswith(suffix):
            return scen.with_name(name[: -len(suffix)] + ".map")
    raise AssertionError(name)


@pytest.mark.parametrize("scen_name", [pytest.param(p.name, marks=pytest.mark.slow) if "Boston" in p.name else p.name
                                       for p in _shared_scen_files()] or ["(no shared maps)"])
def test_every_shared_scenario_row(scen_name):
    if not SHARED.is_dir():
        pytest.skip("../shared/maps is not present")
    scen = SHARED / scen_name
    m = load_map(_map_of(scen))
    rows = load_scenarios(scen, m)
    assert rows
    t0 = time.perf_counter()
    _check_rows(m, rows, scen_name)
    elapsed = time.perf_counter() - t0
    if scen_name.startswith("Boston"):
        assert len(rows) == 860
        print(f"Boston_2_256: {len(rows)} rows in {elapsed:.1f} s")


def test_shared_fields_agree_with_scenarios():
    if not SHARED.is_dir():
        pytest.skip("../shared/maps is not present")
    for scen in _shared_scen_files():
        m = load_map(_map_of(scen))
        rows = load_scenarios(scen, m)[:: 25 if m.n_cells > 10_000 else 3]
        d = distance_to_goal(m, [r.goal for r in rows])
        got = torch.tensor([d[i, r.start[1], r.start[0]].item() for i, r in enumerate(rows)])
        want = torch.tensor([r.optimal_length for r in rows], dtype=torch.float64)
        assert bool(((got - want).abs() <= torch.clamp(1e-5 * want, min=1e-4)).all()), scen.name
        assert bool(torch.isinf(d[:, m.obstacles]).all())


@pytest.mark.parametrize("scen_name", [pytest.param(n, marks=pytest.mark.slow) if n.startswith("Boston") else n
                                       for n in shipped_names() if n.endswith(".scen")])  # Boston's 860 rows: seconds
def test_every_shipped_scenario_row(scen_name):
    stem = scen_name.split("-random-1")[0].split("-even-1")[0].removesuffix(".scen")
    m, rows = load_shipped(stem)
    _check_rows(m, rows, scen_name)
