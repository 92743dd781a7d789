"""Exact A* against an independent Dijkstra (scipy.sparse.csgraph) and the MovingAI formats."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.sparse import coo_matrix, csgraph

from daemon.planning import search
from daemon.planning.maps import load_movingai_map, load_scen, parse_movingai_map
from daemon.planning.search import (
    EXACT,
    PLAIN_EXACT,
    SearchParams,
    grid_search,
    octile_length,
)

SCENES = Path(__file__).resolve().parents[1] / "daemon" / "scenes"


def dijkstra_lengths(blocked: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """Octile shortest lengths from start (row, col), no corner cutting, by scipy."""
    rows, cols = blocked.shape
    src, dst, w = [], [], []
    for r in range(rows):
        for c in range(cols):
            if blocked[r, c]:
                continue
            for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
                nr, nc = r + dr, c + dc
                if not (0 <= nr < rows and 0 <= nc < cols) or blocked[nr, nc]:
                    continue
                if dr and dc and (blocked[r, nc] or blocked[nr, c]):
                    continue
                src.append(r * cols + c)
                dst.append(nr * cols + nc)
                w.append(math.sqrt(2) if dr and dc else 1.0)
    m = coo_matrix((w, (src, dst)), shape=(rows * cols, rows * cols)).tocsr()
    return csgraph.dijkstra(m, directed=False, indices=start[0] * cols + start[1])


def check_path_valid(blocked: np.ndarray, cells: np.ndarray) -> None:
    for (r0, c0), (r1, c1) in itertools.pairwise(cells):
        assert max(abs(r1 - r0), abs(c1 - c0)) == 1
        assert not blocked[r1, c1]
        if r0 != r1 and c0 != c1:
            assert not blocked[r0, c1] and not blocked[r1, c0], "corner cut"


@settings(max_examples=150, deadline=None)
@given(blocked=arrays(np.bool_, st.tuples(st.integers(2, 14), st.integers(2, 14))),
       data=st.data())
def test_astar_matches_independent_dijkstra(blocked: np.ndarray, data: st.DataObject) -> None:
    rows, cols = blocked.shape
    start = (data.draw(st.integers(0, rows - 1)), data.draw(st.integers(0, cols - 1)))
    goal = (data.draw(st.integers(0, rows - 1)), data.draw(st.integers(0, cols - 1)))
    blocked = blocked.copy()
    blocked[start] = blocked[goal] = False
    expected = dijkstra_lengths(blocked, start)[goal[0] * cols + goal[1]]
    for params in (EXACT, PLAIN_EXACT):  # jump point search and plain A*
        result = grid_search(blocked, start, goal, params)
        if math.isinf(expected):
            assert not result.found
            continue
        assert result.found
        assert tuple(result.cells[0]) == start and tuple(result.cells[-1]) == goal
        check_path_valid(blocked, result.cells)
        assert octile_length(result.cells) == pytest.approx(expected, abs=1e-9)


def test_handmade_maze_and_scen(tmp_path: Path) -> None:
    text = ("type octile\nheight 5\nwidth 7\nmap\n"
            ".......\n"
            ".@@@@@.\n"
            ".@.@.@.\n"
            ".@.@.@.\n"
            "...@...\n"
            "trailing notes are ignored\n")
    grid = parse_movingai_map(text, "maze.map")
    assert grid.blocked.shape == (5, 7)
    # From the left pocket (x=2, y=2) to the right one (x=4, y=2): every diagonal out of the
    # pockets and round the wall corners would cut a corner, so the path is 22 straight steps.
    by_hand = 22.0
    expected = dijkstra_lengths(grid.blocked, (2, 2))[2 * 7 + 4]
    assert expected == by_hand
    scen = tmp_path / "maze.scen"
    scen.write_text(f"version 1\n0\tmaze.map\t7\t5\t2\t2\t4\t2\t{expected:.8f}\n")
    (entry,) = load_scen(scen)
    assert (entry.start, entry.goal, entry.width, entry.height) == ((2, 2), (4, 2), 7, 5)
    r = grid_search(grid.blocked, (entry.start[1], entry.start[0]),
                    (entry.goal[1], entry.goal[0]))
    check_path_valid(grid.blocked, r.cells)
    assert abs(octile_length(r.cells) - entry.optimal_length) < 1e-6


@pytest.mark.parametrize("name", ["small-warehouse", "large-warehouse", "standard-orchard"])
def test_bundled_scenes_reproduce_their_scen_lengths(name: str) -> None:
    grid = load_movingai_map(SCENES / f"{name}.map")
    for entry in load_scen(SCENES / f"{name}.scen"):
        assert (entry.width, entry.height) == (grid.cols, grid.rows)
        start, goal = (entry.start[1], entry.start[0]), (entry.goal[1], entry.goal[0])
        r = grid_search(grid.blocked, start, goal)
        assert abs(octile_length(r.cells) - entry.optimal_length) < 1e-6
        independent = dijkstra_lengths(grid.blocked, start)[goal[0] * grid.cols + goal[1]]
        assert abs(independent - entry.optimal_length) < 1e-6


def test_weighted_search_is_deterministic_and_no_shorter_than_optimal() -> None:
    rng = np.random.default_rng(3)
    blocked = rng.random((60, 60)) < 0.25
    blocked[0, 0] = blocked[-1, -1] = False
    ia = SearchParams(alpha=1.0, beta=0.8, gamma=0.3)
    a = grid_search(blocked, (0, 0), (59, 59), ia)
    b = grid_search(blocked, (0, 0), (59, 59), ia)
    exact = grid_search(blocked, (0, 0), (59, 59), EXACT)
    assert np.array_equal(a.cells, b.cells)
    if exact.found:
        assert a.found
        check_path_valid(blocked, a.cells)
        assert octile_length(a.cells) >= octile_length(exact.cells) - 1e-9


def test_jump_points_need_exact_parameters() -> None:
    with pytest.raises(ValueError, match="exact octile"):
        SearchParams(beta=0.8, jump_points=True)


def test_jump_point_search_matches_plain_astar_on_a_large_random_grid() -> None:
    rng = np.random.default_rng(11)
    blocked = rng.random((200, 200)) < 0.3
    blocked[:2, :2] = blocked[-2:, -2:] = False
    a = grid_search(blocked, (0, 0), (199, 199), EXACT)
    b = grid_search(blocked, (0, 0), (199, 199), PLAIN_EXACT)
    assert a.found == b.found
    if a.found:
        check_path_valid(blocked, a.cells)
        assert octile_length(a.cells) == pytest.approx(octile_length(b.cells), abs=1e-9)
        assert a.expanded < b.expanded


def test_a_queue_that_runs_full_is_retried_with_the_same_result(
        monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(5)
    blocked = rng.random((80, 80)) < 0.25
    blocked[0, 0] = blocked[-1, -1] = False
    cases = (EXACT, PLAIN_EXACT, SearchParams(alpha=1.0, beta=0.8, gamma=0.3))
    roomy = [grid_search(blocked, (0, 0), (79, 79), p) for p in cases]
    monkeypatch.setattr(search, "QUEUE_CAPACITY", 2)  # every part of the queue overflows
    for params, expected in zip(cases, roomy, strict=True):
        tight = grid_search(blocked, (0, 0), (79, 79), params)
        assert np.array_equal(tight.cells, expected.cells)
        assert tight.expanded == expected.expanded
