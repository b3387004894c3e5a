"""Tour construction and improvement (planning.route.stop_order), checked against Held-Karp."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import shapely
from shapely.geometry import Point, box

from planning.errors import InputError
from planning.route.geodesic import GeodesicGraph
from planning.route.stop_order import (
    Tour,
    cheapest_insertion,
    improve,
    iterated_local_search,
    nearest_neighbour,
    plan_tour,
    sequence_length,
)


def held_karp(d: np.ndarray, start: int, stops: list[int], end: int | None, closed: bool) -> float:
    """Exact shortest path from ``start`` through ``stops`` (then ``end`` / back)."""
    n = len(stops)
    if n == 0:
        return float(d[start, end]) if end is not None else 0.0
    s = np.asarray(stops)
    sub = d[np.ix_(s, s)]
    full = 1 << n
    dp = np.full((full, n), np.inf)
    dp[1 << np.arange(n), np.arange(n)] = d[start, s]
    bits = 1 << np.arange(n)
    for mask in range(1, full):
        row = dp[mask]
        if not np.isfinite(row).any():
            continue
        best = (row[:, None] + sub).min(axis=0)  # best[k]: via some j in mask, then k
        free = (mask & bits) == 0
        nxt = mask | bits[free]
        dp[nxt, np.flatnonzero(free)] = np.minimum(dp[nxt, np.flatnonzero(free)], best[free])
    last = dp[full - 1]
    if end is not None:
        last = last + d[s, end]
    elif closed:
        last = last + d[s, start]
    return float(last.min())


def room_with_holes() -> shapely.Polygon:
    holes = [
        box(2.0, 2.0, 4.0, 3.0),
        box(6.0, 1.0, 6.8, 4.5),
        Point(3.0, 6.0).buffer(0.7, quad_segs=4),
        box(7.5, 6.0, 9.0, 6.6),
        Point(5.0, 4.8).buffer(0.4, quad_segs=4),
    ]
    return box(0, 0, 10, 8).difference(shapely.union_all(holes)).buffer(-0.3)


@pytest.fixture(scope="module")
def geodesic_instances() -> list[tuple[np.ndarray, int]]:
    """Geodesic matrices (start = row 0, a spare end = last row) of random stops."""
    region = room_with_holes()
    graph = GeodesicGraph(region)
    rng = np.random.default_rng(42)
    x0, y0, x1, y1 = region.bounds
    out = []
    for k in range(16):
        n = 1 + k % 12  # 1 .. 12 stops
        pts = np.zeros((0, 2))
        while len(pts) < n + 2:
            c = rng.uniform((x0, y0), (x1, y1), size=(50, 2))
            pts = np.vstack((pts, c[shapely.contains_xy(region, c[:, 0], c[:, 1])]))
        d = graph.distances(pts[: n + 2])
        assert np.all(np.isfinite(d))
        out.append((d, n))
    return out


@pytest.mark.parametrize("mode", ["open", "end", "closed"])
def test_within_3_percent_of_held_karp_and_not_longer_than_nn(
    geodesic_instances: list[tuple[np.ndarray, int]], mode: str
) -> None:
    ratios = []
    for d, n in geodesic_instances:
        stops = list(range(1, n + 1))
        end = n + 1 if mode == "end" else None
        closed = mode == "closed"
        tour = plan_tour(d, start=0, end=end, closed=closed, stops=stops)
        optimum = held_karp(d, 0, stops, end, closed)
        assert sorted(tour.order) == stops
        seq = [0, *tour.order] + ([end] if end is not None else [0] if closed else [])
        assert tour.length_m == pytest.approx(sequence_length(d, seq), abs=1e-9)
        assert tour.length_m <= 1.03 * optimum + 1e-9
        assert tour.length_m <= tour.nearest_neighbour_m + 1e-12
        nn_seq = [0, *nearest_neighbour(d, 0, stops)] + seq[len(tour.order) + 1 :]
        assert tour.nearest_neighbour_m == pytest.approx(sequence_length(d, nn_seq), abs=1e-9)
        ratios.append(tour.length_m / optimum if optimum > 0 else 1.0)
    assert max(ratios) <= 1.03


def test_euclidean_instances_against_held_karp() -> None:
    rng = np.random.default_rng(3)
    for trial in range(25):
        n = int(rng.integers(4, 11))
        pts = rng.uniform(0, 10, size=(n + 2, 2))
        d = np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1])
        for end, closed in ((None, False), (n + 1, False), (None, True)):
            stops = list(range(1, n + 1))
            tour = plan_tour(d, start=0, end=end, closed=closed, stops=stops)
            assert tour.length_m <= 1.03 * held_karp(d, 0, stops, end, closed) + 1e-9, trial


def test_improvement_beats_a_bad_nearest_neighbour() -> None:
    # points on a line, start in the middle: NN zig-zags, the best open path does not
    x = np.array([0.0, 1.0, -2.0, 5.0, -10.0, 20.0])
    d = np.abs(x[:, None] - x[None, :])
    nn = nearest_neighbour(d, 0, [1, 2, 3, 4, 5])
    assert nn == [1, 2, 3, 4, 5]
    tour = plan_tour(d)
    assert tour.order == [2, 4, 1, 3, 5]  # left end first, then right
    assert tour.length_m == pytest.approx(10.0 + 30.0)
    assert tour.length_m < tour.nearest_neighbour_m == pytest.approx(sequence_length(d, [0, *nn]))


def test_cheapest_insertion_on_a_line_is_sorted() -> None:
    x = np.array([0.0, 5.0, 1.0, 3.0, 2.0, 4.0, 6.0])
    d = np.abs(x[:, None] - x[None, :])
    order = cheapest_insertion(d, 0, 6, [1, 2, 3, 4, 5])
    assert order == [2, 4, 3, 5, 1]
    assert cheapest_insertion(d, 0, 6, []) == []


def test_improve_and_kicks_never_lengthen() -> None:
    rng = np.random.default_rng(11)
    pts = rng.uniform(0, 10, size=(40, 2))
    d = np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1])
    seq = np.arange(40)
    before = sequence_length(d, seq)
    better = improve(d, seq)
    assert better[0] == 0 and better[-1] == 39 and sorted(better.tolist()) == list(range(40))
    assert sequence_length(d, better) < before
    kicked = iterated_local_search(d, seq, kicks=20)
    assert sequence_length(d, kicked) <= sequence_length(d, better) + 1e-9
    assert improve(d, [0, 1, 2]).tolist() == [0, 1, 2]


def test_deterministic() -> None:
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 10, size=(60, 2))
    d = np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1])
    a, b = plan_tour(d, closed=True), plan_tour(d.copy(), closed=True)
    assert a == b


def test_degenerate_sizes() -> None:
    d = np.array([[0.0, 2.0, 3.0], [2.0, 0.0, 1.0], [3.0, 1.0, 0.0]])
    assert plan_tour(d[:1, :1]) == Tour(
        order=[], length_m=0.0, nearest_neighbour_m=0.0, construction="nearest_neighbour"
    )
    assert plan_tour(d[:2, :2], end=1).order == [] and plan_tour(d[:2, :2], end=1).length_m == 2.0
    one = plan_tour(d[:2, :2])
    assert one.order == [1] and one.length_m == 2.0
    assert plan_tour(d[:2, :2], closed=True).length_m == 4.0
    assert plan_tour(d, end=2).order == [1] and plan_tour(d, end=2).length_m == 3.0
    # a stop at the start (distance 0) is visited first
    z = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, 5.0], [5.0, 5.0, 0.0]])
    assert plan_tour(z).order == [1, 2]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dist_m": np.zeros((2, 3))}, r"dist_m = \(2, 3\): must be a non-empty square matrix"),
        ({"dist_m": np.zeros((0, 0))}, "must be a non-empty square matrix"),
        ({"dist_m": np.zeros((3, 3)), "start": 3}, r"start = 3: must be a node index in \[0, 3\)"),
        ({"dist_m": np.zeros((3, 3)), "end": 0}, "end = 0: must be a node index .* other than the start"),
        ({"dist_m": np.zeros((3, 3)), "end": 2, "closed": True}, "end = 2: a closed tour ends at its start"),
        ({"dist_m": np.zeros((3, 3)), "stops": [1, 1]}, r"stops = \[1, 1\]: must be distinct node indices"),
        ({"dist_m": np.zeros((3, 3)), "stops": [0, 1]}, r"stops = \[0\]: must not contain the start or the end"),
        (
            {"dist_m": np.array([[0, np.inf], [np.inf, 0]])},
            r"dist_m\[1, 0\] = inf: must be finite and non-negative",
        ),
        ({"dist_m": np.array([[0, 1.0], [2.0, 0]])}, r"dist_m\[1, 0\] = 2.0: must be symmetric"),
    ],
)
def test_bad_input(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(InputError, match=match):
        plan_tour(**kwargs)
