"""Fewest-segment rectilinear covers of closed rings (:class:`RingFit`), the step of
rectilinear simplification that :mod:`planning.maps.simplify` describes: the longest
run from every point (:func:`run_ends`, binary lifting over a sparse table of run
statistics), the greedy cover from every start that can begin an optimal one, in both
orientations, and the tie-break by area error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

#: Candidate starts, among those with the fewest segments, whose area error is compared.
_TIE_CANDIDATES = 3
#: Runs never cover more points than this (a longer wall gets a zero-length jog).
_MAX_RUN_LEVEL = 15
#: At most this many starts per ring are tried (evenly spread over the window).
_MAX_STARTS = 256
#: Positions handled per block when computing run reaches (bounds memory).
_REACH_BLOCK = 1 << 16
_BIG = 1e300


class RingFit:
    """Fewest-segment rectilinear covers of several densified closed rings at once.

    Every ring is unrolled twice and the copies are concatenated; positions are global
    indices into that array, and runs never leave their ring's copy nor exceed its
    length.
    """

    def __init__(self, rings: list[NDArray[np.float64]], tol: float) -> None:
        self.rings, self.tol = rings, tol
        sizes = np.array([len(r) for r in rings], dtype=np.int64)
        self.sizes = sizes
        self.offsets = np.concatenate([[0], np.cumsum(2 * sizes)[:-1]])
        doubled = np.vstack([np.vstack([r, r]) for r in rings])
        self.m = len(doubled)
        ring_of = np.repeat(np.arange(len(rings)), 2 * sizes)
        limit = (self.offsets + 2 * sizes)[ring_of]
        cap = sizes[ring_of] + 1  # a run may close the ring: n edges, n + 1 points
        x2, y2 = doubled[:, 0], doubled[:, 1]
        # ends[o][i]: exclusive end of the longest run from i covered by orientation o
        # (0 = horizontal, 1 = vertical)
        self.free_ends = (run_ends(y2, x2, limit, cap, tol), run_ends(x2, y2, limit, cap, tol))
        self.force({})

    def force(self, forced: dict[int, NDArray[np.int64]]) -> None:
        """Make every cover break at ``forced[r]`` (ring indices) in ring ``r``.

        No run passes over a forced break, so each is the end of one run and the start of
        the next. Feasibility is prefix-closed, so a run's longest reach under forced
        breaks is its free reach cut at the next one.
        """
        self.forced = forced
        at = np.concatenate(
            [np.concatenate([self.offsets[r] + f, self.offsets[r] + self.sizes[r] + f]) for r, f in forced.items()]
            + [np.zeros(0)]
        ).astype(np.int64)
        if len(at):
            at.sort()
            k = np.searchsorted(at, np.arange(self.m), side="right")
            cut = np.where(k < len(at), at[np.minimum(k, len(at) - 1)] + 1, self.m)
            self.ends = tuple(np.minimum(e, cut) for e in self.free_ends)
        else:
            self.ends = self.free_ends
        # back[o][p]: the earliest start of a run of orientation o ending at p (inclusive).
        # Sub-runs of feasible runs are feasible, so ends never decreases (also across
        # rings, which follow each other): the earliest start is a binary search.
        pos = np.arange(self.m)
        self.back = [np.searchsorted(ends - 1, pos, side="left") for ends in self.ends]

    def best_rings(self, which: list[int] | None = None) -> list[NDArray[np.float64] | None]:
        """Per ring of ``which`` (default all): the corners of its best cover, or None
        when it collapses."""
        rings = np.arange(len(self.rings)) if which is None else np.asarray(which, dtype=np.int64)
        sizes, offsets = self.sizes[rings], self.offsets[rings]
        first = np.concatenate([np.arange(o, o + n) for o, n in zip(offsets, sizes, strict=True)])
        first_ring = np.repeat(np.arange(len(rings)), sizes)
        longest = np.zeros(len(rings), dtype=np.int64)
        for ends in self.ends:
            np.maximum.at(longest, first_ring, ends[first] - first)
        # starts: every position of a window as long as the longest run holds a break of
        # an optimal cover; windows longer than _MAX_STARTS are sampled evenly
        window = np.minimum(longest + 1, sizes)
        per_ring = np.minimum(window, _MAX_STARTS)
        start_ring = np.repeat(np.arange(len(rings)), per_ring)
        rank = np.arange(int(per_ring.sum())) - np.repeat(np.cumsum(per_ring) - per_ring, per_ring)
        step = window[start_ring] / per_ring[start_ring]
        starts = offsets[start_ring] + np.floor(rank * step).astype(np.int64)
        # a ring with forced breaks starts at a few of them: every cover breaks there
        pinned = [k for k, r in enumerate(rings) if len(self.forced.get(int(r), ()))]
        if pinned:
            keep = ~np.isin(start_ring, pinned)
            at = [self.forced[int(rings[k])] for k in pinned]
            at = [f[np.linspace(0, len(f) - 1, min(len(f), _TIE_CANDIDATES)).round().astype(np.int64)] for f in at]
            start_ring = np.concatenate([start_ring[keep], np.repeat(pinned, [len(f) for f in at])])
            starts = np.concatenate(
                [starts[keep], np.concatenate([offsets[k] + f for k, f in zip(pinned, at, strict=True)])]
            )
        goals = starts + sizes[start_ring]
        counts = [self._count(starts, goals, o) for o in (0, 1)]
        out: list[NDArray[np.float64] | None] = []
        for k, r in enumerate(rings):
            sel = start_ring == k
            c0, c1 = counts[0][sel], counts[1][sel]
            fewest = int(min(c0.min(), c1.min()))
            if fewest < 4:
                out.append(None)
                continue
            cands = [(int(s), 0) for s in starts[sel][c0 == fewest]] + [(int(s), 1) for s in starts[sel][c1 == fewest]]
            if len(cands) > _TIE_CANDIDATES:
                pick = np.linspace(0, len(cands) - 1, _TIE_CANDIDATES).round().astype(int)
                cands = [cands[i] for i in pick]
            out.append(self._best_of(int(r), cands))
        return out

    def _count(self, starts: NDArray[np.int64], goals: NDArray[np.int64], orient: int) -> NDArray[np.int64]:
        """Greedy segment count around each ring from each start; odd counts get a jog.

        Consecutive runs share their end point, so every edge of the ring lies in a run.
        """
        pos = starts.copy()
        count = np.zeros(len(starts), dtype=np.int64)
        o = orient
        active = np.arange(len(starts))
        while len(active):
            pos[active] = self.ends[o][pos[active]] - 1
            count[active] += 1
            active = active[pos[active] < goals[active]]
            o = 1 - o
        return count + (count % 2)

    def _best_of(self, ring: int, cands: list[tuple[int, int]]) -> NDArray[np.float64] | None:
        """The candidate cover with the fewest corners, then the least area between the
        ring and its lines; the best is re-run from its own middle break, so that its
        start is no greedy extreme either, and the better of the two kept."""
        n = int(self.sizes[ring])
        off = int(self.offsets[ring])
        best: tuple[tuple[int, float], NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]] | None = None
        for start, orient in cands:
            breaks, orients = self.segmentation(start, orient, n)
            corners, error = self.corners(ring, breaks, orients)
            key = (len(corners), error)
            if len(corners) >= 4 and (best is None or key < best[0]):
                best = (key, corners, breaks, orients)
        if best is None:
            return None
        key, corners, breaks, orients = best
        mid = len(orients) // 2
        again = off + (int(breaks[mid]) - off) % n
        corners2, error2 = self.corners(ring, *self.segmentation(again, int(orients[mid]), n))
        if len(corners2) >= 4 and (len(corners2), error2) < key:
            return corners2
        return corners

    def segmentation(self, start: int, orient: int, n: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Breaks and orientations of a fewest-segment cover from ``start``.

        Run j covers points ``breaks[j] .. breaks[j + 1]`` (inclusive; the last ends at
        ``start + n``, the start point again). Each inner break is centred in the range
        the optimal count allows: between the latest (greedy forward) and the earliest
        (greedy backward) position.
        """
        ends, back = self.ends, self.back
        goal = start + n
        latest = [start]
        orients: list[int] = []
        pos, o = start, orient
        while pos < goal:
            orients.append(o)
            pos = min(int(ends[o][pos]) - 1, goal)
            latest.append(pos)
            o = 1 - o
        m = len(orients)
        earliest = [0] * (m + 1)
        earliest[m] = pos = goal
        for j in range(m - 1, 0, -1):
            pos = int(back[orients[j]][pos])
            earliest[j] = pos
        breaks = [start]
        for j in range(1, m):
            lo = max(earliest[j], breaks[-1])
            hi = min(int(ends[orients[j - 1]][breaks[-1]]) - 1, goal)
            target = (earliest[j] + latest[j]) // 2
            breaks.append(int(min(max(target, lo), hi)))
        breaks.append(goal)
        return np.asarray(breaks, dtype=np.int64), np.asarray(orients, dtype=np.int64)

    def corners(
        self, ring: int, breaks: NDArray[np.int64], orients: NDArray[np.int64]
    ) -> tuple[NDArray[np.float64], float]:
        """The corners of a cover and the area between the ring and its lines.

        Each line sits at the weighted median of its run's edges' perpendicular
        coordinate (at the edge's middle), weighted by the edge's length along the line:
        that position minimises the area between the ring and the line. It is clipped to
        the interval that keeps every point of the run within the tolerance. A run of one
        point (a jog) sits at that point. An odd cover closes with a jog at the start.
        """
        tol = self.tol
        pts = self.rings[ring]
        n = len(pts)
        off = int(self.offsets[ring])
        start = int(breaks[0]) - off
        p2 = np.roll(pts, -start, axis=0)
        closed = np.vstack([p2, p2[:1]])
        b = breaks - int(breaks[0])
        k = len(orients)
        edge_run = np.searchsorted(b[1:], np.arange(n), side="right")  # run of edge e -> e+1
        is_h = orients[edge_run] == 0
        axis = np.where(is_h, 1, 0)
        e = np.arange(n)
        a_perp, b_perp = closed[e, axis], closed[e + 1, axis]
        mid = 0.5 * (a_perp + b_perp)
        weight = np.abs(closed[e + 1, 1 - axis] - closed[e, 1 - axis])
        totals = np.bincount(edge_run, weights=weight, minlength=k)
        weight = np.where(totals[edge_run] > 0, weight, 1.0)  # edges across the line only
        totals = np.bincount(edge_run, weights=weight, minlength=k)
        edges_per_run = np.bincount(edge_run, minlength=k)
        order = np.lexsort((mid, edge_run))
        cum = np.cumsum(weight[order])
        half = np.cumsum(totals) - 0.5 * totals
        last = np.maximum(np.cumsum(edges_per_run) - 1, 0)
        at = np.minimum(np.searchsorted(cum, half - 1e-12 * (1.0 + np.abs(half))), last)
        value = mid[order][at]
        lo = np.full(k, np.inf)
        hi = np.full(k, -np.inf)
        np.minimum.at(lo, edge_run, np.minimum(a_perp, b_perp))
        np.maximum.at(hi, edge_run, np.maximum(a_perp, b_perp))
        empty = edges_per_run == 0
        if empty.any():
            point = closed[b[:-1][empty], np.where(orients[empty] == 0, 1, 0)]
            value[empty] = lo[empty] = hi[empty] = point
        value = np.clip(value, hi - tol, lo + tol)
        error = float(np.sum(weight * np.abs(mid - value[edge_run])))
        seg_orient = orients
        if k % 2:  # close with a jog of the other orientation at the start point
            jog = p2[0, 1] if seg_orient[-1] == 1 else p2[0, 0]
            value = np.append(value, jog)
            seg_orient = np.append(seg_orient, 1 - seg_orient[-1])
        nxt_value = np.roll(value, -1)  # corner j joins segment j and j + 1
        x = np.where(seg_orient == 0, nxt_value, value)
        y = np.where(seg_orient == 0, value, nxt_value)
        return np.column_stack([x, y]), error


def run_ends(
    perp: NDArray[np.float64],
    along: NDArray[np.float64],
    limit: NDArray[np.int64],
    cap: NDArray[np.int64],
    tol: float,
) -> NDArray[np.int64]:
    """For each position i, the exclusive end of the longest feasible run from i.

    Feasible: perpendicular span <= 2 * tol, and along-axis backtracking (drawdown in the
    run's direction) <= tol. A run ends before ``limit[i]`` and holds at most ``cap[i]``
    points (and at most ``2**(_MAX_RUN_LEVEL + 1) - 1``). Binary lifting: level k holds
    the statistics of the block ``[i, i + 2**k)``; blocks are concatenated greedily from
    the largest level down, which is exact for a prefix-closed predicate. Positions are
    done in blocks so that the level tables stay small.
    """
    m = len(perp)
    top = int(min(_MAX_RUN_LEVEL, max(0, int(cap.max()).bit_length() - 1)))
    reach = 1 << (top + 1)
    out = np.empty(m, dtype=np.int64)
    for a in range(0, m, _REACH_BLOCK):
        b = min(m, a + _REACH_BLOCK)
        c = min(m, b + reach)
        out[a:b] = a + _run_ends_block(
            perp[a:c], along[a:c], np.minimum(limit[a:b], c) - a, cap[a:b], b - a, top, tol
        )
    return out


def _run_ends_block(
    perp: NDArray[np.float64],
    along: NDArray[np.float64],
    limit: NDArray[np.int64],
    cap: NDArray[np.int64],
    count: int,
    top: int,
    tol: float,
) -> NDArray[np.int64]:
    m = len(perp)
    zero = np.zeros(m)
    levels = [_Block(perp, perp, along, along, zero, zero)]
    for k in range(top):
        prev = levels[-1]
        size = 1 << k
        shifted = np.minimum(np.arange(m) + size, m - 1)
        levels.append(prev.then(prev.take(shifted)))
    here = np.arange(count)
    pos = here.copy()
    acc = _Block.empty(count)
    slack = 1e-9 * max(1.0, tol)
    for k in range(top, -1, -1):
        step = 1 << k
        room = (pos + step <= limit) & (pos + step - here <= cap)
        block = levels[k].take(np.minimum(pos, m - 1))
        cand = acc.then(block)
        ok = room & (cand.pmax - cand.pmin <= 2.0 * tol + slack) & (np.minimum(cand.down, cand.up) <= tol + slack)
        acc = acc.where(ok, cand)
        pos = np.where(ok, pos + step, pos)
    return np.maximum(pos, here + 1)


@dataclass(frozen=True)
class _Block:
    """Statistics of a run of points, combinable left to right."""

    pmin: NDArray[np.float64]
    pmax: NDArray[np.float64]
    amin: NDArray[np.float64]
    amax: NDArray[np.float64]
    down: NDArray[np.float64]  # max over k < l of along_k - along_l
    up: NDArray[np.float64]  # max over k < l of along_l - along_k

    @staticmethod
    def empty(m: int) -> _Block:
        big = np.full(m, _BIG)
        zero = np.zeros(m)
        return _Block(big, -big, big, -big, zero, zero)

    def take(self, idx: NDArray[np.int64]) -> _Block:
        return _Block(self.pmin[idx], self.pmax[idx], self.amin[idx], self.amax[idx], self.down[idx], self.up[idx])

    def then(self, other: _Block) -> _Block:
        down = np.maximum(np.maximum(self.down, other.down), self.amax - other.amin)
        up = np.maximum(np.maximum(self.up, other.up), other.amax - self.amin)
        return _Block(
            np.minimum(self.pmin, other.pmin),
            np.maximum(self.pmax, other.pmax),
            np.minimum(self.amin, other.amin),
            np.maximum(self.amax, other.amax),
            down,
            up,
        )

    def where(self, mask: NDArray[np.bool_], other: _Block) -> _Block:
        return _Block(
            np.where(mask, other.pmin, self.pmin),
            np.where(mask, other.pmax, self.pmax),
            np.where(mask, other.amin, self.amin),
            np.where(mask, other.amax, self.amax),
            np.where(mask, other.down, self.down),
            np.where(mask, other.up, self.up),
        )
