"""The audit refined along the dose edge (planning.dose.audit_edges)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import shapely

from planning.dose.audit import audit_dose, sample_room
from planning.dose.audit_edges import _children, _whole_cells, refine_dose_edges
from planning.dose.lamp import LampModel
from planning.dose.robust_audit import audit_as_stopped
from planning.errors import InputError

LAMP = LampModel()
ROOM = shapely.box(0.0, 0.0, 6.0, 5.0)  # corners on the 2 cm grid: its halves are sample_room's at 1 cm
STOP = np.array([[3.0, 2.5]])


def _dwell_for_radius(radius_m: float) -> float:
    """The dwell at which one stop doses exactly the annulus out to ``radius_m``."""
    return LAMP.dose_j_m2 / float(LAMP.floor_irradiance_w_m2(radius_m))


def _annulus_pct(radius_m: float, room: shapely.Polygon) -> float:
    """Exact share of ``room`` dosed by one stop at STOP dosing out to ``radius_m``."""
    outer = shapely.Point(*STOP[0]).buffer(radius_m, quad_segs=4096)
    inner = shapely.Point(*STOP[0]).buffer(LAMP.shadow_radius_m, quad_segs=4096)
    return 100.0 * float(outer.difference(inner).intersection(room).area) / room.area


def test_the_quarters_of_every_cell_are_the_audit_at_half_the_spacing() -> None:
    """Cut in four, every cell of a 2 cm audit gives exactly the samples (points and
    weights) of the 1 cm audit of the room, clipped pieces included."""
    room = shapely.Polygon([(0, 0), (1.0, 0), (1.0, 0.62), (0.53, 1.0), (0, 1.0)])  # a cut corner
    base = sample_room(room, 0.02)
    cells = np.unique(np.stack([base.row, base.col], axis=1), axis=0)
    kids = _children(base, cells, _whole_cells(base, cells))
    half = sample_room(room, 0.01)
    assert kids.n_samples == half.n_samples
    assert kids.area_m2.sum() == pytest.approx(room.area, rel=1e-12)
    a = np.round(np.column_stack([kids.xy, kids.area_m2 * 1e4]), 9)
    b = np.round(np.column_stack([half.xy, half.area_m2 * 1e4]), 9)
    assert np.array_equal(np.unique(a, axis=0), np.unique(b, axis=0))


@pytest.mark.parametrize("radius_m", [1.23, 1.777, 2.31])
def test_refinement_brings_the_coverage_to_the_exact_area(radius_m: float) -> None:
    """One stop in an open room doses an exact annulus: each level of refinement at the
    dose edge shrinks the audit's error, and with three the error is within the area of
    a band of the finest cell's width along the edge (every weight still sums to the
    room)."""
    dwell = np.array([_dwell_for_radius(radius_m) * (1 + 1e-12)])
    exact = _annulus_pct(radius_m, ROOM)
    errors = []
    for levels in range(4):
        a = audit_dose(ROOM, STOP, dwell, LAMP, spacing_m=0.02, edge_levels=levels)
        assert a.sample_area_m2.sum() == pytest.approx(ROOM.area, rel=1e-9)
        assert a.edge_levels == levels and len(a.edge_cells_refined) == levels
        errors.append(abs(a.coverage_pct - exact))
    edge_m = 2 * math.pi * (radius_m + LAMP.shadow_radius_m)
    finest = 0.02 / 2**3
    assert errors[3] < errors[0]
    assert errors[3] <= 100.0 * edge_m * finest / ROOM.area
    a3 = audit_dose(ROOM, STOP, dwell, LAMP, spacing_m=0.02, edge_levels=3)
    assert a3.finest_spacing_m == pytest.approx(finest)
    assert a3.under_dosed_area_m2 == pytest.approx(ROOM.area * (1 - a3.coverage_pct / 100.0), rel=1e-9)


def test_the_refined_samples_carry_every_figure_and_dose_again_alike() -> None:
    """The refined audit's samples are a RoomSamples of the audit's raster: the
    under-dosed outline has the under-dosed area, the raster holds each cell's least
    ratio, and dosing the same samples again (as the run report doses what skipped
    stops would have given) gives the same dose at the same points."""
    outer = shapely.Polygon([(0.0, 0.0), (5.1, 0.0), (5.1, 2.9), (3.7, 4.2), (0.0, 4.2)])
    room = outer.difference(shapely.box(2.0, 1.6, 2.5, 2.1))
    assert isinstance(room, shapely.Polygon)
    stops = np.array([[1.0, 1.0], [4.0, 3.0]])
    dwell = np.array([_dwell_for_radius(1.9), _dwell_for_radius(1.4)])
    a = audit_dose(room, stops, dwell, LAMP, spacing_m=0.02, edge_levels=2)
    assert a.samples is not None and a.samples.n_samples == a.n_samples
    assert a.under_dosed.area == pytest.approx(a.under_dosed_area_m2, rel=1e-9)
    again = audit_dose(room, stops, dwell, LAMP, spacing_m=0.02, samples=a.samples)
    assert np.array_equal(again.dose_j_m2, a.dose_j_m2) and again.coverage_pct == a.coverage_pct
    assert np.nanmin(a.raster) <= a.min_ratio + 1e-12  # each cell's least ratio
    base = audit_dose(room, stops, dwell, LAMP, spacing_m=0.02)
    assert a.raster.shape == base.raster.shape
    assert np.array_equal(np.isnan(a.raster), np.isnan(base.raster))


def test_a_floor_dosed_everywhere_is_not_refined() -> None:
    room = shapely.box(2.0, 1.5, 4.0, 3.5)
    stops = np.array([[2.5, 2.0], [3.5, 3.0]])
    dwell = np.array([1e6, 1e6])
    a0 = audit_dose(room, stops, dwell, LAMP, spacing_m=0.02)
    assert a0.coverage_pct == pytest.approx(100.0)
    a2 = audit_dose(room, stops, dwell, LAMP, spacing_m=0.02, edge_levels=2)
    assert a2.edge_cells_refined == (0,) and a2.finest_spacing_m == 0.02
    assert a2.coverage_pct == a0.coverage_pct and a2.n_samples == a0.n_samples


def test_refinement_uses_only_the_audits_own_dose() -> None:
    """The cells cut are those the dose edge crosses: a cell whose samples and
    neighbours all agree is left as it is, whatever the plan claims."""
    samples = sample_room(ROOM, 0.02)
    dose = np.where(samples.xy[:, 0] < 2.005, 2.0, 0.0)  # a straight edge at x = 2.005
    called: list[int] = []

    def dose_of(s):  # type: ignore[no-untyped-def]
        called.append(s.n_samples)
        return np.where(s.xy[:, 0] < 2.005, 2.0, 0.0)

    ref = refine_dose_edges(samples, dose, 1.0, dose_of, levels=2)
    rows = len(np.unique(samples.row))
    assert ref.cells_refined[0] == 2 * rows  # the two columns of cells either side of the edge
    assert ref.samples.area_m2.sum() == pytest.approx(ROOM.area)
    dosed = float(ref.samples.area_m2[ref.dose_j_m2 >= 1.0].sum())
    assert abs(dosed - 2.005 * 5.0) <= 5.0 * 0.005  # within a band of the finest cell
    assert abs(float(samples.area_m2[dose >= 1.0].sum()) - 2.005 * 5.0) > abs(dosed - 2.005 * 5.0)
    assert called == [8 * rows, sum(ref.cells_refined[1:]) * 4]


def test_the_as_stopped_audit_is_refined_the_same_way() -> None:
    """The as-stopped audit at 2 cm refined twice agrees with the same audit taken
    uniformly at 5 mm (the same poses, so the cells are the only difference) far better
    than the 2 cm audit does."""
    room = shapely.box(1.5, 1.0, 4.5, 4.0)
    dwell = np.array([_dwell_for_radius(1.2)])
    kw = dict(position_error_m=0.15)
    a0 = audit_as_stopped(room, STOP, dwell, LAMP, spacing_m=0.02, **kw)  # type: ignore[arg-type]
    a2 = audit_as_stopped(room, STOP, dwell, LAMP, spacing_m=0.02, edge_levels=2, **kw)  # type: ignore[arg-type]
    fine = audit_as_stopped(room, STOP, dwell, LAMP, spacing_m=0.005, **kw)  # type: ignore[arg-type]
    assert a2.audit.edge_cells_refined[0] > 0 and a2.audit.finest_spacing_m == 0.005
    assert a2.audit.sample_area_m2.sum() == pytest.approx(room.area)
    assert abs(a2.coverage_pct - fine.coverage_pct) < 0.25 * abs(a0.coverage_pct - fine.coverage_pct)


@pytest.mark.parametrize("bad", [-1, 7, True, 1.5, "2"])
def test_bad_edge_levels_are_refused_naming_the_field(bad: object) -> None:
    with pytest.raises(InputError) as err:
        audit_dose(ROOM, STOP, np.array([10.0]), LAMP, edge_levels=bad)  # type: ignore[arg-type]
    assert err.value.field == "edge_levels"
    with pytest.raises(InputError) as err:
        audit_as_stopped(ROOM, STOP, np.array([10.0]), LAMP, position_error_m=0.1, edge_levels=bad)  # type: ignore[arg-type]
    assert err.value.field == "edge_levels"


def test_edge_levels_with_an_extra_dose_per_sample_are_refused() -> None:
    with pytest.raises(InputError) as err:
        audit_dose(ROOM, STOP, np.array([10.0]), LAMP, edge_levels=1, extra_dose_j_m2=lambda xy: np.zeros(len(xy)))
    assert err.value.field == "edge_levels" and "extra_dose_j_m2" in str(err.value)


def test_uvc_plan_refuses_a_bad_edge_level_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from mission import cli

    room = tmp_path / "room.geojson"
    room.write_text(json.dumps({"type": "Polygon", "coordinates": [[[0, 0], [4, 0], [4, 3], [0, 3], [0, 0]]]}))
    code = cli.main(["plan", str(room), "-o", str(tmp_path / "out"), "--eps-m", "0.4", "--room-eps-m", "0.1",
                     "--audit-edge-levels", "nine"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3 and len(err) == 1 and "--audit-edge-levels" in err[0] and "nine" in err[0]


def test_the_plans_audit_is_refined_by_default_and_says_so() -> None:
    """make_plan audits with the default refinement, and its summary names it."""
    from planning.dose.audit_edges import DEFAULT_EDGE_LEVELS
    from planning.dose.planner import PlanSettings
    from planning.pipeline import PlanRequest, RoomSpec, make_plan, summary

    src = Path(__file__).resolve().parents[1] / "sim_fixtures" / "maps" / "test_room.geojson"
    settings = PlanSettings(eps_m=0.4, room_eps_m=0.1, position_error_m=0.1)
    req = PlanRequest(room=RoomSpec(source=src), settings=settings, route=False)
    result = make_plan(dataclasses.replace(req, as_stopped_audit=True))
    assert result.audit is not None and result.audit.edge_levels == DEFAULT_EDGE_LEVELS == 2
    assert result.as_stopped is not None and result.as_stopped.audit.edge_levels == 2
    s = summary(result)
    assert s["audit_edge_levels"] == 2
    refined = result.audit.edge_cells_refined
    assert len(refined) >= 1 and s["audit_finest_spacing_m"] == 0.02 / 2 ** sum(1 for n in refined if n)
    plain = make_plan(dataclasses.replace(req, audit_edge_levels=0))
    assert plain.audit is not None and plain.audit.edge_cells_refined == ()
    assert summary(plain)["audit_finest_spacing_m"] == 0.02
    assert result.audit.n_samples > plain.audit.n_samples or refined[0] == 0


def test_refinement_at_shadow_edges_in_a_room_with_a_pillar_and_a_cut_corner() -> None:
    """Shadow lines of a pillar and clipped cells along a slanted wall: refined twice,
    the 2 cm audit agrees with the uniform 5 mm audit of the same plan far better than
    unrefined, point and as-stopped alike."""
    outer = shapely.Polygon([(0.0, 0.0), (5.1, 0.0), (5.1, 2.9), (3.7, 4.2), (0.0, 4.2)])
    room = outer.difference(shapely.box(2.0, 1.6, 2.5, 2.1))
    assert isinstance(room, shapely.Polygon) and len(room.interiors) == 1
    stops = np.array([[1.0, 1.0], [4.0, 3.0]])
    dwell = np.array([_dwell_for_radius(1.9), _dwell_for_radius(1.4)])
    base = audit_dose(room, stops, dwell, LAMP, spacing_m=0.02)
    ref = audit_dose(room, stops, dwell, LAMP, spacing_m=0.02, edge_levels=2)
    fine = audit_dose(room, stops, dwell, LAMP, spacing_m=0.005)
    assert ref.edge_cells_refined[0] > 0 and ref.sample_area_m2.sum() == pytest.approx(room.area, rel=1e-9)
    assert abs(base.coverage_pct - fine.coverage_pct) > 0.01
    assert abs(ref.coverage_pct - fine.coverage_pct) < 0.25 * abs(base.coverage_pct - fine.coverage_pct)
    kw = dict(position_error_m=0.1)
    st0 = audit_as_stopped(room, stops, dwell, LAMP, spacing_m=0.02, **kw)  # type: ignore[arg-type]
    st2 = audit_as_stopped(room, stops, dwell, LAMP, spacing_m=0.02, edge_levels=2, **kw)  # type: ignore[arg-type]
    stf = audit_as_stopped(room, stops, dwell, LAMP, spacing_m=0.005, **kw)  # type: ignore[arg-type]
    assert abs(st2.coverage_pct - stf.coverage_pct) < 0.25 * abs(st0.coverage_pct - stf.coverage_pct)


def test_edge_levels_may_be_a_numpy_integer() -> None:
    a = audit_dose(ROOM, STOP, np.array([100.0]), LAMP, edge_levels=np.int64(1))  # type: ignore[arg-type]
    assert a.edge_levels == 1 and isinstance(a.edge_levels, int)
