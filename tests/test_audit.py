"""Independent dose audit: closed-form cases, shadows of holes, sampling, errors, dose.png."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import shapely

from planning.dose.audit import (
    MAX_CELLS,
    AuditResult,
    RoomSamples,
    audit_dose,
    ratio_stats,
    sample_room,
    visible_samples,
)
from planning.dose.coverage import area_parts, coverage_breakdown
from planning.dose.lamp import LampModel
from planning.dose.render import dose_png_layout, render_dose_png
from planning.dose.vispoly import visibility_polygon
from planning.errors import InputError
from tests.shapes import as_polygon

REPO = Path(__file__).resolve().parents[1]
LAMP = LampModel()
SQUARE = shapely.box(-2.0, -2.0, 2.0, 2.0)  # 4 m square, stop at its centre
CORNER_DWELL_S = LAMP.dwell_for_dose_s(2.0 * math.sqrt(2.0))


def _contour_tolerance_pct(contour_length_m: float, spacing_m: float, area_m2: float) -> float:
    """Rigorous bound on the sampling error of an area share (percentage points).

    A cell is misclassified only if the dose contour crosses it, so every such cell
    lies within one cell diagonal of the contour.
    """
    diag = spacing_m * math.sqrt(2.0)
    return 100.0 * (2.0 * diag * contour_length_m + math.pi * diag**2) / area_m2


# -- closed-form cases ---------------------------------------------------------------------


def test_corner_dwell_is_the_papers_figure() -> None:
    assert CORNER_DWELL_S == pytest.approx(6603.51, abs=0.01)


@pytest.mark.parametrize("spacing_m", [0.02, 0.01])
def test_one_stop_at_centre_doses_all_but_the_shadow_disc(spacing_m: float) -> None:
    audit = audit_dose(SQUARE, [[0.0, 0.0]], [CORNER_DWELL_S], LAMP, spacing_m=spacing_m)
    expected = 100.0 * (16.0 - math.pi * 0.4**2) / 16.0
    tol = _contour_tolerance_pct(2 * math.pi * 0.4, spacing_m, 16.0)
    assert abs(audit.coverage_pct - expected) <= tol
    # far tighter in fact: errors on both sides of the shadow circle cancel
    assert abs(audit.coverage_pct - expected) < 0.05
    # every sample got exactly dwell * E(d) (convex room: all visible), 0 in the shadow
    d = np.hypot(audit.samples_xy[:, 0], audit.samples_xy[:, 1])
    want = np.where(d < 0.4, 0.0, CORNER_DWELL_S * LAMP.floor_irradiance_w_m2(d))
    np.testing.assert_allclose(audit.dose_j_m2, want, rtol=1e-12, atol=0)
    assert audit.min_ratio == 0.0
    assert audit.p1_ratio == 0.0  # the 3.1 % shadow disc is below the 1st percentile
    lit = d >= 0.4
    assert audit.dose_j_m2[lit].min() >= LAMP.dose_j_m2 * (1 - 1e-9)
    assert audit.sample_area_m2.sum() == pytest.approx(16.0, rel=1e-12)
    assert audit.n_samples == round(16.0 / spacing_m**2)


def test_half_dwell_doses_the_annulus_clipped_to_the_square() -> None:
    dwell_s = CORNER_DWELL_S / 2.0
    p, h, r = LAMP.power_w, LAMP.height_m, LAMP.dose_j_m2
    # E(R) t = r  <=>  P h t / (4 pi (R^2 + h^2)^(3/2)) = r
    big_r = math.sqrt((p * h * dwell_s / (4.0 * math.pi * r)) ** (2.0 / 3.0) - h * h)
    assert 2.0 < big_r < 2.0 * math.sqrt(2.0)  # the disc pokes out of the sides only
    cut = big_r**2 * math.acos(2.0 / big_r) - 2.0 * math.sqrt(big_r**2 - 4.0)  # per side
    disc_in_square = math.pi * big_r**2 - 4.0 * cut
    expected = 100.0 * (disc_in_square - math.pi * 0.4**2) / 16.0
    arc_m = big_r * (2.0 * math.pi - 8.0 * math.acos(2.0 / big_r))
    spacing_m = 0.02
    audit = audit_dose(SQUARE, [[0.0, 0.0]], [dwell_s], LAMP, spacing_m=spacing_m)
    tol = _contour_tolerance_pct(arc_m + 2 * math.pi * 0.4, spacing_m, 16.0)
    assert abs(audit.coverage_pct - expected) <= tol
    assert abs(audit.coverage_pct - expected) < 0.05
    assert audit.under_dosed_area_m2 == pytest.approx(16.0 * (1 - audit.coverage_pct / 100))
    # the corners are under-dosed, a point just inside R is not
    corner = audit.under_dosed.covers(shapely.Point(1.99, 1.99))
    assert corner and not audit.under_dosed.covers(shapely.Point(big_r - 0.1, 0.0))


def test_p1_ratio_is_area_weighted() -> None:
    ratio = np.array([0.0, 1.0, 2.0])
    c, lo, p1 = ratio_stats(ratio, np.array([0.005, 0.5, 0.495]), 1.0)
    assert c == pytest.approx(99.5) and (lo, p1) == (0.0, 1.0)
    _, _, p1 = ratio_stats(ratio, np.array([0.02, 0.49, 0.49]), 1.0)
    assert p1 == 0.0


# -- visibility: holes cast shadows -------------------------------------------------------

PILLAR_ROOM = shapely.Polygon(
    [(0, 0), (6, 0), (6, 4), (0, 4)], [[(2.5, 1.5), (2.5, 2.5), (3.5, 2.5), (3.5, 1.5)]]
)


def test_pillar_shadow_gets_no_dose_from_the_stop() -> None:
    stop = (1.0, 2.0)
    audit = audit_dose(PILLAR_ROOM, [stop], [1000.0], LAMP, spacing_m=0.05)
    q = audit.samples_xy
    segs = shapely.linestrings(np.stack([np.broadcast_to(stop, q.shape), q], axis=1))
    visible = shapely.covers(PILLAR_ROOM, segs)
    assert np.sum(~visible) > 100  # there is a shadow
    d = np.hypot(q[:, 0] - stop[0], q[:, 1] - stop[1])
    want = np.where(visible, 1000.0 * LAMP.floor_irradiance_w_m2(d), 0.0)
    # samples exactly on a shadow line (the grid hits it: slope 1/3) are grazing: either way
    on_edge = shapely.distance(visibility_polygon(PILLAR_ROOM, stop).boundary, shapely.points(q))
    off = on_edge > 1e-9
    assert np.sum(~off) < 100  # two shadow lines of ~25 grid points each
    np.testing.assert_allclose(audit.dose_j_m2[off], want[off], rtol=1e-12, atol=0)
    behind = (q[:, 0] > 4.0) & (np.abs(q[:, 1] - 2.0) < 0.3)
    assert behind.sum() > 10 and np.all(audit.dose_j_m2[behind] == 0.0)


def test_doses_of_stops_add_up() -> None:
    stops = np.array([[1.0, 2.0], [5.0, 1.0]])
    both = audit_dose(PILLAR_ROOM, stops, [300.0, 700.0], LAMP, spacing_m=0.05)
    one = audit_dose(PILLAR_ROOM, stops, [300.0, 0.0], LAMP, spacing_m=0.05)
    two = audit_dose(PILLAR_ROOM, stops[1:], [700.0], LAMP, spacing_m=0.05)
    np.testing.assert_allclose(both.dose_j_m2, one.dose_j_m2 + two.dose_j_m2, rtol=1e-12)
    assert both.n_stops_lit == 2 and one.n_stops_lit == 1
    assert both.total_dwell_s == 1000.0


def test_no_stops_means_no_coverage() -> None:
    audit = audit_dose(PILLAR_ROOM, np.zeros((0, 2)), np.zeros(0), LAMP, spacing_m=0.1)
    assert audit.coverage_pct == 0.0 and audit.min_ratio == 0.0
    assert audit.under_dosed.area == pytest.approx(PILLAR_ROOM.area)


# -- fast visibility test of samples against the shapely reference -----------------------


def _agrees_with_contains_xy(samples: RoomSamples, poly: shapely.Polygon) -> int:
    """Asserts agreement but on the polygon's boundary; returns the samples inside."""
    fast = visible_samples(samples, poly)
    xy = samples.xy
    ref = shapely.contains_xy(poly, xy[:, 0], xy[:, 1])
    differ = np.flatnonzero(fast != ref)
    assert np.all(shapely.distance(poly.boundary, shapely.points(xy[differ])) < 1e-9)
    assert len(differ) < 100
    return int(ref.sum())


def test_scan_conversion_matches_contains_xy_on_hri_lab_stops() -> None:
    room = _hri_lab()
    samples = sample_room(room, 0.02)
    inner = room.buffer(-0.4)
    rng = np.random.default_rng(7)
    done = 0
    while done < 6:
        p = (rng.uniform(*inner.bounds[0::2]), rng.uniform(*inner.bounds[1::2]))
        if not inner.contains(shapely.Point(p)):
            continue
        assert _agrees_with_contains_xy(samples, visibility_polygon(room, p)) > 20_000
        done += 1


def test_scan_conversion_with_holes_and_vertices_on_centre_lines() -> None:
    samples = sample_room(shapely.box(0, 0, 6, 4), 0.1)  # centres at 0.05 + 0.1 k
    diamond = shapely.Polygon([(3.05, 0.05), (5.95, 2.05), (3.05, 3.95), (0.05, 2.05)])
    notch = shapely.Polygon([(0.5, 0.5), (5.5, 0.5), (5.5, 3.45), (3.05, 1.45), (0.5, 3.45)])
    for poly in (PILLAR_ROOM, diamond, notch):
        assert _agrees_with_contains_xy(samples, poly) > 900
    # a polygon smaller than a cell, around one centre
    assert _agrees_with_contains_xy(samples, shapely.box(1.04, 1.04, 1.06, 1.06)) == 1


# -- sampling ------------------------------------------------------------------------------


def _hri_lab() -> shapely.Polygon:
    data = json.loads((REPO / "sim_fixtures/maps/hri_lab_polygon.geojson").read_text())
    return as_polygon(shapely.geometry.shape(data["features"][0]["geometry"]))


def test_samples_tile_the_hri_lab() -> None:
    room = _hri_lab()
    s = sample_room(room, 0.05)
    assert s.area_m2.sum() == pytest.approx(room.area, rel=1e-9)
    assert np.all(s.area_m2 > 0) and np.all(s.area_m2 <= 0.05**2 * (1 + 1e-9))
    assert np.all(shapely.contains_xy(room, s.xy[:, 0], s.xy[:, 1]))
    row, col = s.transform.cell_of(s.xy[:, 0], s.xy[:, 1])
    assert np.array_equal(row, s.row) and np.array_equal(col, s.col)
    # boundary pieces: the room clipped to their cells, each containing its sample
    pieces = s.pieces[s.is_boundary]
    assert len(pieces) > 1000
    pts = shapely.points(s.xy[s.is_boundary])
    assert np.all(shapely.contains(pieces, pts))
    # interior cells are whole cells, entirely in the room
    inner = ~s.is_boundary
    h = 0.025
    x, y = s.xy[inner, 0], s.xy[inner, 1]
    boxes = shapely.box(x - h, y - h, x + h, y + h)
    assert np.all(shapely.covers(room, boxes))


def test_cell_split_by_a_thin_wall_gives_one_sample_per_piece() -> None:
    # two rooms joined at the bottom, a 0.02 m wall between them inside one 0.1 m cell
    room = as_polygon(shapely.box(0, 0, 2, 1).difference(shapely.box(1.03, 0.2, 1.05, 1.5)))
    s = sample_room(room, 0.1)
    split = (s.col == 10) & (s.row == 0)  # the top cell holding the wall (x 1.0..1.1)
    assert split.sum() == 2
    assert s.area_m2[split].sum() == pytest.approx(0.1 * 0.1 - 0.02 * 0.1)


def test_raster_is_nan_outside_and_the_ratio_inside() -> None:
    l_room = as_polygon(shapely.box(0, 0, 4, 4).difference(shapely.box(2, 2, 5, 5)))
    audit = audit_dose(l_room, [[1.0, 1.0]], [2000.0], LAMP, spacing_m=0.1)
    t = audit.raster_transform
    assert audit.raster.shape == (t.n_rows, t.n_cols) == (40, 40)
    assert np.isnan(audit.raster[5, 35])  # (3.55, 3.45): the cut-out corner
    row, col = t.cell_of(audit.samples_xy[:, 0], audit.samples_xy[:, 1])
    np.testing.assert_allclose(audit.raster[row, col], audit.dose_j_m2 / LAMP.dose_j_m2)
    assert np.sum(np.isfinite(audit.raster)) == 1200


def test_under_dosed_map_matches_its_area_and_stays_in_the_room() -> None:
    audit = audit_dose(PILLAR_ROOM, [[1.0, 2.0]], [3000.0], LAMP, spacing_m=0.05)
    assert isinstance(audit.under_dosed, shapely.MultiPolygon)
    assert audit.under_dosed.area == pytest.approx(audit.under_dosed_area_m2, rel=1e-9)
    assert audit.under_dosed.difference(PILLAR_ROOM).area < 1e-9
    assert audit.under_dosed.covers(shapely.Point(5.9, 2.0))  # behind the pillar
    covered = PILLAR_ROOM.area - audit.under_dosed_area_m2
    assert 100 * covered / PILLAR_ROOM.area == pytest.approx(audit.coverage_pct)


# -- extra dose ----------------------------------------------------------------------------


def test_extra_dose_is_reported_separately() -> None:
    audit = audit_dose(
        SQUARE,
        [[0.0, 0.0]],
        [CORNER_DWELL_S],
        LAMP,
        spacing_m=0.05,
        extra_dose_j_m2=lambda xy: np.full(len(xy), LAMP.dose_j_m2),
    )
    assert audit.coverage_pct < 97.0
    assert audit.coverage_pct_with_extra == pytest.approx(100.0)
    assert audit.min_ratio_with_extra == pytest.approx(1.0)
    samples = sample_room(SQUARE, 0.05)
    half = np.full(samples.n_samples, LAMP.dose_j_m2 / 2)
    again = audit_dose(
        SQUARE, [[0.0, 0.0]], [0.0], LAMP, spacing_m=0.05, samples=samples, extra_dose_j_m2=half
    )
    assert again.coverage_pct == 0.0 and again.coverage_pct_with_extra == 0.0
    assert again.p1_ratio_with_extra == pytest.approx(0.5)
    np.testing.assert_array_equal(again.extra_dose_j_m2, half)


def test_bad_extra_dose_is_an_input_error() -> None:
    with pytest.raises(InputError, match=r"extra_dose_j_m2 = \(3,\): must have one value per"):
        audit_dose(SQUARE, [[0.0, 0.0]], [1.0], LAMP, spacing_m=0.5, extra_dose_j_m2=np.ones(3))
    with pytest.raises(InputError, match=r"extra_dose_j_m2\[0\] = -1\.0: must be finite"):
        audit_dose(
            SQUARE, [[0.0, 0.0]], [1.0], LAMP, spacing_m=0.5, extra_dose_j_m2=-np.ones(64)
        )


# -- bad input -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("stops", "dwell", "message"),
    [
        ([1.0, 2.0], [1.0], r"stops_xy = \(2,\): must be an \(n, 2\) array"),
        ([[1.0, 2.0]], [1.0, 2.0], r"dwell_s = \(2,\): must be a 1-D array with one dwell"),
        ([[1.0, 2.0]], 1.0, r"dwell_s = \(\): must be a 1-D array"),
        ([[1.0, 2.0]], [-1.0], r"dwell_s\[0\] = -1\.0: must be a finite number >= 0"),
        ([[0.0, 0.0], [math.nan, 1.0]], [1.0, 1.0], r"stops_xy\[1\] = \(nan, 1\.0\): must be"),
        ([[0.0, 0.0], [3.0, 0.0]], [1.0, 0.0], r"stops_xy\[1\] = \(3\.0, 0\.0\): lies outside"),
        ([[2.0 - 1e-8, 0.0]], [1.0], r"stops_xy\[0\] = .*closer than 0\.0001 m"),
    ],
)
def test_bad_plan_is_an_input_error(stops: list[list[float]], dwell: list[float], message: str) -> None:
    with pytest.raises(InputError, match=message):
        audit_dose(SQUARE, stops, dwell, LAMP, spacing_m=0.5)


def test_bad_room_or_spacing_is_an_input_error() -> None:
    with pytest.raises(InputError, match="room = 'MultiPolygon': must be a non-empty"):
        audit_dose(shapely.MultiPolygon([SQUARE]), [[0, 0]], [1.0], LAMP)  # type: ignore[arg-type]  # the error under test
    bowtie = shapely.Polygon([(0, 0), (2, 2), (2, 0), (0, 2)])
    with pytest.raises(InputError, match="is not a valid polygon"):
        audit_dose(bowtie, [[0.5, 1.0]], [1.0], LAMP)
    for bad in (0.0, -0.1, math.nan, "2cm"):
        with pytest.raises(InputError, match="spacing_m = .*must be a positive number"):
            sample_room(SQUARE, bad)  # type: ignore[arg-type]  # the error under test
    tiny = 4.0 / math.sqrt(MAX_CELLS) / 1.5
    with pytest.raises(InputError, match=f"spacing_m = .*more than {MAX_CELLS}"):
        sample_room(SQUARE, tiny)


def test_samples_of_another_room_or_spacing_are_refused() -> None:
    samples = sample_room(SQUARE, 0.5)
    with pytest.raises(InputError, match="samples = .*different room"):
        audit_dose(PILLAR_ROOM, [[1.0, 1.0]], [1.0], LAMP, spacing_m=0.5, samples=samples)
    with pytest.raises(InputError, match="samples = .*at spacing 0.5 m, not 0.25 m"):
        audit_dose(SQUARE, [[0.0, 0.0]], [1.0], LAMP, spacing_m=0.25, samples=samples)


def test_audit_imports_nothing_of_the_lp_planner() -> None:
    code = (
        "import sys, planning.dose.audit, planning.dose.render, planning.dose.vispoly\n"
        "bad = [m for m in ('planning.dose.planner', 'planning.dose.sight', 'planning.dose.grids',"
        " 'planning.dose.cover_lp', 'planning.dose.irradiance', 'planning.dose.floor') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True)


# -- dose.png ------------------------------------------------------------------------------


def _pillar_audit() -> tuple[AuditResult, np.ndarray, np.ndarray]:
    stops = np.array([[1.0, 2.0], [5.0, 3.0]])
    dwell = np.array([1500.0, 400.0])
    return audit_dose(PILLAR_ROOM, stops, dwell, LAMP, spacing_m=0.02), stops, dwell


def test_dose_png_is_a_png_of_the_layouts_size(tmp_path: Path) -> None:
    audit, stops, dwell = _pillar_audit()
    unreachable = shapely.box(0, 0, 0.5, 4).intersection(PILLAR_ROOM)
    out = tmp_path / "dose.png"
    render_dose_png(
        out, PILLAR_ROOM, audit, stops, dwell, lamp=LAMP, unreachable=unreachable, title="pillar"
    )
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    lay = dose_png_layout(PILLAR_ROOM, width_px=1200, title="pillar")
    assert (width, height) == (1200, lay.height_px)
    img = cv2.imread(str(out))
    assert img is not None and img.shape == (lay.height_px, 1200, 3)

    def px(x: float, y: float) -> np.ndarray:
        u, v = lay.to_px(np.array([[x, y]]))[0]
        colour: np.ndarray = img[v, u].astype(int)
        return colour

    red_tint = px(5.8, 2.0)  # behind the pillar, lit by neither stop: ratio 0
    assert red_tint[2] > red_tint[1] + 60 and red_tint[2] > red_tint[0] + 30
    lit = px(1.5, 3.0)  # near the long stop: ratio above 1, viridis (not red)
    assert lit[2] < lit[1]
    assert np.array_equal(px(3.0, 2.0), [255, 255, 255])  # the pillar is not floor
    hatch = img[lay.to_px(np.array([[0.05, 3.9]]))[0][1] :, :][:, : lay.to_px(
        np.array([[0.45, 0.0]])
    )[0][0]]
    assert np.any(np.all(hatch == (120, 120, 120), axis=-1))  # unreachable is hatched


def test_dose_png_height_follows_the_room(tmp_path: Path) -> None:
    tall = shapely.box(0, 0, 2, 12)
    audit = audit_dose(tall, [[1.0, 6.0]], [100.0], LAMP, spacing_m=0.1)
    out = tmp_path / "a.png"
    render_dose_png(out, tall, audit, [[1.0, 6.0]], [100.0], lamp=LAMP, width_px=800)
    img = cv2.imread(str(out))
    lay = dose_png_layout(tall, width_px=800)
    assert img is not None and img.shape[:2] == (lay.height_px, 800)
    # fitted into at most width_px of height, aspect kept (2 % padding each side)
    assert lay.map_h_px == 800
    assert lay.map_w_px == pytest.approx(800 * 2.48 / 12.48, abs=1)
    wide = dose_png_layout(shapely.box(0, 0, 12, 2), width_px=800)
    assert wide.map_w_px == 800 - 270 - 40
    assert wide.map_h_px == pytest.approx(wide.map_w_px * 2.48 / 12.48, abs=1)


def test_dose_png_bad_arguments_are_input_errors(tmp_path: Path) -> None:
    audit, stops, dwell = _pillar_audit()
    out = tmp_path / "dose.png"
    with pytest.raises(InputError, match="width_px = 100: must be an integer of at least"):
        render_dose_png(out, PILLAR_ROOM, audit, stops, dwell, lamp=LAMP, width_px=100)
    with pytest.raises(InputError, match="dwell_s = 1: must have one dwell per stop"):
        render_dose_png(out, PILLAR_ROOM, audit, stops, dwell[:1], lamp=LAMP)
    with pytest.raises(InputError, match="unreachable = 'Point': must be a shapely Polygon"):
        render_dose_png(
            out, PILLAR_ROOM, audit, stops, dwell, lamp=LAMP, unreachable=shapely.Point(0, 0)
        )
    assert not out.exists()


# -- breakdown: doseable cells, parts, free cells beyond an outline -------------------------


def test_breakdown_splits_the_coverage_by_doseable_cells_and_outline() -> None:
    # the pillar room, one stop: its shadow behind the pillar is what "no stop can dose"
    stop = (1.0, 2.0)
    audit = audit_dose(PILLAR_ROOM, [stop], [4000.0], LAMP, spacing_m=0.05)
    vis = visibility_polygon(PILLAR_ROOM, stop)
    not_doseable = shapely.difference(PILLAR_ROOM, vis)
    outline = shapely.box(0.0, 0.0, 5.0, 4.0)  # leaves the strip x > 5 out
    b = coverage_breakdown(audit, not_doseable=not_doseable, outline=outline, reachable=shapely.box(0.5, 1.5, 1.5, 2.5))
    q, w = audit.samples_xy, audit.sample_area_m2
    dosed = audit.dose_j_m2 >= LAMP.dose_j_m2 * (1 - 1e-9)
    keep = ~shapely.contains_xy(not_doseable, q[:, 0], q[:, 1])
    assert b.doseable_area_m2 == pytest.approx(w[keep].sum())
    assert b.doseable_coverage_pct == pytest.approx(100 * w[keep & dosed].sum() / w[keep].sum())
    assert b.doseable_coverage_pct is not None and b.doseable_coverage_pct > audit.coverage_pct  # shadow not counted
    beyond = q[:, 0] > 5.0
    assert b.outside_outline_area_m2 is not None and b.outside_outline_area_m2 == pytest.approx(w[beyond].sum())
    assert b.outside_outline_area_m2 > 0.5
    assert b.outside_outline_coverage_pct == pytest.approx(100 * w[beyond & dosed].sum() / w[beyond].sum())
    assert b.not_doseable_area_m2 == pytest.approx(not_doseable.area)
    # parts largest first; the largest is the pillar's shadow, behind it from the stop
    assert [p.area_m2 for p in b.not_doseable_parts] == sorted((p.area_m2 for p in b.not_doseable_parts), reverse=True)
    big = b.not_doseable_parts[0]
    assert big.x_m > 3.5 and abs(big.y_m - 2.0) < 0.2
    assert big.distance_to_reachable_m == pytest.approx(shapely.box(0.5, 1.5, 1.5, 2.5).distance(
        shapely.get_parts(not_doseable)[np.argmax(shapely.area(shapely.get_parts(not_doseable)))]))


def test_breakdown_without_geometry_is_the_whole_audit() -> None:
    audit = audit_dose(SQUARE, [(0.0, 0.0)], [CORNER_DWELL_S], LAMP, spacing_m=0.05)
    b = coverage_breakdown(audit)
    assert b.doseable_coverage_pct == pytest.approx(audit.coverage_pct, abs=1e-9)
    assert b.not_doseable_area_m2 == 0.0 and b.not_doseable_parts == []
    assert b.outside_outline_area_m2 is None and b.outside_outline_coverage_pct is None
    # an outline holding the whole room: nothing beyond it, no share to give
    whole = coverage_breakdown(audit, outline=SQUARE.buffer(0.1))
    assert whole.outside_outline_area_m2 == 0.0 and whole.outside_outline_coverage_pct is None


def test_area_parts_largest_first_with_centroids() -> None:
    geom = shapely.MultiPolygon([shapely.box(0, 0, 1, 1), shapely.box(3, 0, 5, 2), shapely.box(0, 5, 0.5, 5.5)])
    parts = area_parts(geom)
    assert [p.area_m2 for p in parts] == [4.0, 1.0, 0.25]
    assert (parts[0].x_m, parts[0].y_m) == pytest.approx((4.0, 1.0))
    assert parts[0].distance_to_reachable_m is None
    assert parts[0].to_json() == {"area_m2": 4.0, "x": 4.0, "y": 1.0, "distance_to_reachable_m": None}
    assert area_parts(shapely.Polygon()) == [] and area_parts(None) == []
    near = area_parts(geom, reachable=shapely.box(1.5, 0, 2, 1))
    assert [p.distance_to_reachable_m for p in near] == pytest.approx([1.0, 0.5, math.hypot(1.0, 4.0)])


def test_dose_png_draws_an_outline_and_its_legend(tmp_path: Path) -> None:
    audit, stops, dwell = _pillar_audit()
    outline = shapely.box(0.0, 0.0, 5.5, 4.0)
    plain, drawn = tmp_path / "plain.png", tmp_path / "outline.png"
    render_dose_png(plain, PILLAR_ROOM, audit, stops, dwell, lamp=LAMP)
    render_dose_png(drawn, PILLAR_ROOM, audit, stops, dwell, lamp=LAMP, outline=outline, beyond_outline=(2.0, 97.5))
    a, b = cv2.imread(str(plain)), cv2.imread(str(drawn))
    magenta = np.all(b == (200, 0, 200), axis=-1)
    assert not np.all(a == (200, 0, 200), axis=-1).any()
    lay = dose_png_layout(PILLAR_ROOM)
    u, v = lay.to_px(np.array([[5.5, 2.0]]))[0]
    assert magenta[v - 2 : v + 3, u - 2 : u + 3].any()  # the outline's right edge, across the floor
    legend = magenta[:, lay.width_px - 270 :]
    assert legend.any()  # and its legend entry
    with pytest.raises(InputError, match="outline = 'MultiPolygon': must be a shapely Polygon"):
        render_dose_png(  # the error under test
            drawn, PILLAR_ROOM, audit, stops, dwell, lamp=LAMP, outline=shapely.MultiPolygon([outline]),  # type: ignore[arg-type]
        )
