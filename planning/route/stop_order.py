"""Order of the stops: a travelling-salesman path on a distance matrix.

The start is fixed (the robot's pose or a dock); the end is fixed (a dock or a door),
or free (open tour), or the start again (closed tour). All three are one problem, a
shortest Hamiltonian path with both ends fixed, on a sequence

    seq = [start, stop, stop, ..., terminal]

where ``terminal`` is the end node, the start node (closed), or a dummy node at zero
distance from every node (open: the last stop is free).

Two constructions, nearest neighbour and cheapest insertion, are each improved by
2-opt (segment reversal, the deltas of all second cut points evaluated at once with
numpy for each first cut point) and Or-opt (moving a run of 1 to 3 stops, possibly
reversed, to its best other place), repeated until neither finds an improving move.
The better one then gets a few rounds of iterated local search (a double-bridge kick,
improve again, keep if shorter; many rounds for a few stops, few for hundreds). The
shortest of the raw nearest-neighbour tour and the improved tours is kept, so the
result is never longer than nearest neighbour. Everything is deterministic: ties go to
the lowest index and the kicks come from a seeded generator.

The distance matrix must be symmetric (geodesic distances are).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planning.errors import InputError

log = logging.getLogger(__name__)

#: An improving move must shorten the tour by more than this (m): no cycling on noise.
IMPROVE_EPS_M = 1e-9
#: Longest run of consecutive stops Or-opt moves.
OR_OPT_MAX_RUN = 3
#: Iterated local search: at most this many kicks ...
KICKS_MAX = 30
#: ... and about this many node pairs examined in all (kicks ~ budget / n^2).
KICK_BUDGET_PAIRS = 50_000
#: Seed of the kicks' random generator (the result is deterministic).
KICK_SEED = 20200601

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Tour:
    """A tour's visiting order and length.

    ``order`` holds node indices (rows of the distance matrix) of the stops in visiting
    order, without the start and the end. ``length_m`` includes the final leg to the
    end (fixed end) or back to the start (closed).
    """

    order: list[int]
    length_m: float
    nearest_neighbour_m: float
    construction: str


def sequence_length(dist_m: FloatArray, seq: ArrayLike) -> float:
    """Sum of ``dist_m`` over consecutive nodes of ``seq``."""
    s = np.asarray(seq, dtype=np.int64)
    if len(s) < 2:
        return 0.0
    return float(dist_m[s[:-1], s[1:]].sum())


def nearest_neighbour(dist_m: FloatArray, start: int, stops: ArrayLike) -> list[int]:
    """Stops in nearest-neighbour order from ``start`` (ties: lowest index)."""
    left = np.asarray(stops, dtype=np.int64)
    order: list[int] = []
    here = start
    while len(left):
        k = int(np.argmin(dist_m[here, left]))
        here = int(left[k])
        order.append(here)
        left = np.delete(left, k)
    return order


def cheapest_insertion(dist_m: FloatArray, start: int, terminal: int, stops: ArrayLike) -> list[int]:
    """Stops by cheapest insertion into the path ``start -> terminal``.

    Each remaining stop keeps its cheapest insertion edge; after an insertion only the
    stops whose edge was the one split are re-evaluated over the whole path, the others
    compare against the two new edges.
    """
    d = dist_m
    left = np.asarray(stops, dtype=np.int64)
    if len(left) == 0:
        return []
    seq = [start, terminal]
    # best insertion of every remaining stop: cost and the edge (prev, next) it splits
    cost = d[left, start] + d[left, terminal] - d[start, terminal]
    e_prev = np.full(len(left), start, dtype=np.int64)
    e_next = np.full(len(left), terminal, dtype=np.int64)
    alive = np.ones(len(left), dtype=bool)
    for _ in range(len(left)):
        k = int(np.argmin(np.where(alive, cost, np.inf)))
        node, a, b = int(left[k]), int(e_prev[k]), int(e_next[k])
        alive[k] = False
        pos = seq.index(a)
        seq.insert(pos + 1, node)
        # stops that wanted the split edge (a, b): re-evaluate over the whole path
        stale = np.flatnonzero(alive & (e_prev == a) & (e_next == b))
        if len(stale):
            p_arr = np.asarray(seq[:-1], dtype=np.int64)
            n_arr = np.asarray(seq[1:], dtype=np.int64)
            c = d[left[stale]][:, p_arr] + d[left[stale]][:, n_arr] - d[p_arr, n_arr][None, :]
            best = np.argmin(c, axis=1)
            cost[stale] = c[np.arange(len(stale)), best]
            e_prev[stale] = p_arr[best]
            e_next[stale] = n_arr[best]
        # the others: are the new edges (a, node) or (node, b) cheaper?
        rest = np.flatnonzero(alive)
        rest = rest[~np.isin(rest, stale)]
        r_nodes = left[rest]
        for p, n in ((a, node), (node, b)):
            c = d[r_nodes, p] + d[r_nodes, n] - d[p, n]
            better = c < cost[rest]
            cost[rest[better]] = c[better]
            e_prev[rest[better]] = p
            e_next[rest[better]] = n
    return seq[1:-1]


def _two_opt(d: FloatArray, seq: IntArray) -> bool:
    """Reverse segments while that shortens ``seq`` (ends fixed); in place.

    For each first cut ``(seq[i-1], seq[i])`` the deltas of all second cuts
    ``(seq[j], seq[j+1])``, ``j > i``, are one numpy expression; the best is applied.
    """
    n_inner = len(seq) - 2
    improved_any = False
    improved = True
    edge = d[seq[:-1], seq[1:]]  # edge[k] = d(seq[k], seq[k + 1])
    while improved:
        improved = False
        for i in range(1, n_inner):
            a, b = seq[i - 1], seq[i]
            c = seq[i + 1 : n_inner + 1]
            e = seq[i + 2 : n_inner + 2]
            delta = d[a][c] + d[b][e] - (edge[i - 1] + edge[i + 1 : n_inner + 1])
            k = int(np.argmin(delta))
            if delta[k] < -IMPROVE_EPS_M:
                j = i + 1 + k
                seq[i : j + 1] = seq[i : j + 1][::-1].copy()
                edge = d[seq[:-1], seq[1:]]
                improved = improved_any = True
    return improved_any


def _or_opt(d: FloatArray, seq: IntArray) -> bool:
    """One pass of moving runs of 1..3 stops to their best other place; in place.

    For the run ``seq[i : i + run]`` the cost of inserting it (either way round) into
    every edge ``(seq[q], seq[q+1])`` not touching it is one numpy expression.
    """
    improved_any = False
    n_edges = len(seq) - 1
    for run in range(1, OR_OPT_MAX_RUN + 1):
        if run > n_edges - 2:
            break
        p, n = seq[:-1], seq[1:]
        base = d[p, n]
        i = 1
        while i + run <= n_edges:
            first, last = seq[i], seq[i + run - 1]
            a, b = seq[i - 1], seq[i + run]
            gain = base[i - 1] + base[i + run - 1] - d[a, b]
            d_first, d_last = d[first], d[last]
            fwd = d_first[p] + d_last[n] - base
            rev = d_last[p] + d_first[n] - base
            fwd[i - 1 : i + run] = np.inf  # edges touching the run
            rev[i - 1 : i + run] = np.inf
            k_f, k_r = int(np.argmin(fwd)), int(np.argmin(rev))
            reverse = rev[k_r] < fwd[k_f]
            k = k_r if reverse else k_f
            best = (rev[k_r] if reverse else fwd[k_f]) - gain
            if best < -IMPROVE_EPS_M:
                moved = seq[i : i + run].copy()
                if reverse:
                    moved = moved[::-1]
                rest = np.concatenate((seq[:i], seq[i + run :]))
                at = k + 1 if k < i else k - run + 1
                seq[:] = np.concatenate((rest[:at], moved, rest[at:]))
                p, n = seq[:-1], seq[1:]
                base = d[p, n]
                improved_any = True
            else:
                i += 1
    return improved_any


def improve(dist_m: FloatArray, seq: ArrayLike) -> IntArray:
    """2-opt and Or-opt on ``seq`` (first and last node fixed) until no move improves."""
    s = np.array(seq, dtype=np.int64)
    if len(s) <= 3:
        return s
    while True:
        changed = _two_opt(dist_m, s)
        changed = _or_opt(dist_m, s) or changed
        if not changed:
            return s


def _double_bridge(seq: IntArray, rng: np.random.Generator) -> IntArray:
    """``[s, B, C, rest]`` -> ``[s, C, B, rest]`` for random runs B, C (ends kept)."""
    n_inner = len(seq) - 2
    p1, p2, p3 = np.sort(rng.choice(np.arange(1, n_inner + 2), size=3, replace=False))
    return np.concatenate((seq[:p1], seq[p2:p3], seq[p1:p2], seq[p3:]))


def iterated_local_search(dist_m: FloatArray, seq: ArrayLike, kicks: int) -> IntArray:
    """:func:`improve`, then ``kicks`` times: double-bridge kick, improve, keep if shorter.

    The kicks are drawn from a generator seeded with :data:`KICK_SEED`.
    """
    best = improve(dist_m, seq)
    if len(best) < 4:
        return best
    best_m = sequence_length(dist_m, best)
    rng = np.random.default_rng(KICK_SEED)
    for _ in range(kicks):
        cand = improve(dist_m, _double_bridge(best, rng))
        cand_m = sequence_length(dist_m, cand)
        if cand_m < best_m - IMPROVE_EPS_M:
            best, best_m = cand, cand_m
    return best


def _validate(
    dist_m: ArrayLike, start: int, end: int | None, closed: bool, stops: ArrayLike | None
) -> tuple[FloatArray, IntArray]:
    d = np.asarray(dist_m, dtype=np.float64)
    if d.ndim != 2 or d.shape[0] != d.shape[1] or d.shape[0] == 0:
        raise InputError("must be a non-empty square matrix", field="dist_m", value=d.shape)
    m = d.shape[0]
    if not (isinstance(start, (int, np.integer)) and 0 <= start < m):
        raise InputError(f"must be a node index in [0, {m})", field="start", value=start)
    if end is not None:
        if not (isinstance(end, (int, np.integer)) and 0 <= end < m) or end == start:
            raise InputError(
                f"must be a node index in [0, {m}) other than the start", field="end", value=end
            )
        if closed:
            raise InputError("a closed tour ends at its start; give no end", field="end", value=end)
    fixed = {int(start)} | (set() if end is None else {int(end)})
    if stops is None:
        nodes = np.array([k for k in range(m) if k not in fixed], dtype=np.int64)
    else:
        nodes = np.asarray(stops, dtype=np.int64).reshape(-1)
        if len(np.unique(nodes)) != len(nodes) or np.any((nodes < 0) | (nodes >= m)):
            raise InputError("must be distinct node indices", field="stops", value=nodes.tolist())
        if fixed & set(nodes.tolist()):
            raise InputError("must not contain the start or the end", field="stops", value=sorted(fixed))
    used = np.concatenate((nodes, sorted(fixed))).astype(np.int64)
    sub = d[np.ix_(used, used)]
    if not np.all(np.isfinite(sub)) or np.any(sub < 0):
        bad = np.argwhere(~np.isfinite(sub) | (sub < 0))[0]
        raise InputError(
            "must be finite and non-negative between the tour's nodes",
            field=f"dist_m[{used[bad[0]]}, {used[bad[1]]}]",
            value=float(sub[bad[0], bad[1]]),
        )
    asym = np.abs(sub - sub.T)
    if np.any(asym > 1e-9 * (1.0 + np.abs(sub))):
        bad = np.unravel_index(int(np.argmax(asym)), asym.shape)
        raise InputError(
            "must be symmetric",
            field=f"dist_m[{used[bad[0]]}, {used[bad[1]]}]",
            value=float(sub[bad]),
        )
    return d, nodes


def plan_tour(
    dist_m: ArrayLike,
    *,
    start: int = 0,
    end: int | None = None,
    closed: bool = False,
    stops: ArrayLike | None = None,
) -> Tour:
    """Visiting order of ``stops`` (default: every node but start and end).

    Open tour (``end=None``, ``closed=False``): ends at whichever stop is last.
    """
    d, nodes = _validate(dist_m, start, end, closed, stops)
    m = d.shape[0]
    if end is not None:
        terminal = int(end)
        aug = d
    elif closed:
        terminal = int(start)
        aug = d
    else:  # open: a dummy terminal at zero distance from every node
        terminal = m
        aug = np.zeros((m + 1, m + 1))
        aug[:m, :m] = d

    nn = nearest_neighbour(aug, int(start), nodes)
    nn_seq = [int(start), *nn, terminal]
    nn_m = sequence_length(aug, nn_seq)
    candidates: list[tuple[float, str, list[int]]] = [(nn_m, "nearest_neighbour", nn_seq)]
    if len(nodes) >= 2:
        ci = cheapest_insertion(aug, int(start), terminal, nodes)
        for name, seq in (
            ("nearest_neighbour", nn_seq),
            ("cheapest_insertion", [int(start), *ci, terminal]),
        ):
            better = improve(aug, seq).tolist()
            candidates.append((sequence_length(aug, better), f"{name}+2opt+oropt", better))
        kicks = min(KICKS_MAX, KICK_BUDGET_PAIRS // len(nodes) ** 2)
        if kicks:
            length_m, name, seq = min(candidates, key=lambda c: c[0])
            better = iterated_local_search(aug, seq, kicks).tolist()
            candidates.append((sequence_length(aug, better), f"{name}+kicks", better))
    length_m, name, seq = min(candidates, key=lambda c: c[0])  # first of equals: stable
    log.debug(
        "tour of %d stops: %.3f m (%s), nearest neighbour %.3f m", len(nodes), length_m, name, nn_m
    )
    return Tour(order=seq[1:-1], length_m=length_m, nearest_neighbour_m=nn_m, construction=name)
