"""``dose.png``: the audited dose of a plan as a picture.

A heat map of dose / threshold on the audit's sample grid (viridis from 0 to
:data:`RATIO_MAX`, under-dosed cells tinted red and outlined), the room's walls,
the stops as circles whose area is proportional to their dwell, the unreachable
area hatched, a colour bar with the legend and the audit's figures, and a scale bar.
For a map room (planned on its free cells) the simplified outline is drawn over the
heat map in magenta, so the free cells beyond it show with their dose; the legend
gives their area and the share of it dosed.
Drawn with OpenCV (no plotting library needed); text is ASCII.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry.base import BaseGeometry

from planning.dose.audit import AuditResult
from planning.dose.lamp import LampModel
from planning.drawing import draw_scale_bar
from planning.errors import InputError

log = logging.getLogger(__name__)

#: Dose ratios at or above this get the top colour of the scale.
RATIO_MAX = 3.0
#: Smallest accepted image width (the legend panel alone takes LEGEND_W_PX).
MIN_WIDTH_PX = 500

LEGEND_W_PX = 270
MARGIN_PX = 20
TITLE_H_PX = 36
SCALEBAR_H_PX = 36
MIN_HEIGHT_PX = 560
STOP_MIN_R_PX = 3
STOP_MAX_R_PX = 18

_WHITE = (255, 255, 255)
_BLACK = (0, 0, 0)
_RED = (40, 40, 220)  # BGR
_GREY = (120, 120, 120)
_MAGENTA = (200, 0, 200)  # BGR
_FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass(frozen=True)
class DoseFigureLayout:
    """Pixel layout of the figure: the map occupies ``map_w_px`` x ``map_h_px`` at
    (``map_x_px``, ``map_y_px``); ``px_per_m`` maps metres to pixels."""

    width_px: int
    height_px: int
    map_x_px: int
    map_y_px: int
    map_w_px: int
    map_h_px: int
    px_per_m: float
    view_minx_m: float
    view_maxy_m: float

    def to_px(self, xy: NDArray[np.float64]) -> NDArray[np.int32]:
        """Map metres (n, 2) -> integer pixel (n, 2) of the figure."""
        u = self.map_x_px + (xy[:, 0] - self.view_minx_m) * self.px_per_m
        v = self.map_y_px + (self.view_maxy_m - xy[:, 1]) * self.px_per_m
        return np.round(np.column_stack([u, v])).astype(np.int32)


def dose_png_layout(
    room: shapely.Polygon, *, width_px: int = 1200, title: str | None = None
) -> DoseFigureLayout:
    """The figure's layout for ``room``: ``width_px`` wide, the map at most as tall.

    The PNG written by :func:`render_dose_png` is exactly ``width_px`` x ``height_px``.
    """
    if not (isinstance(width_px, int) and width_px >= MIN_WIDTH_PX):
        raise InputError(
            f"must be an integer of at least {MIN_WIDTH_PX} pixels",
            field="width_px",
            value=width_px,
        )
    minx, miny, maxx, maxy = room.bounds
    pad_m = 0.02 * max(maxx - minx, maxy - miny)
    minx, miny, maxx, maxy = minx - pad_m, miny - pad_m, maxx + pad_m, maxy + pad_m
    # fit the room into (width - legend - margins) x width, keeping its aspect
    max_w = width_px - LEGEND_W_PX - 2 * MARGIN_PX
    ppm = min(max_w / (maxx - minx), width_px / (maxy - miny))
    map_w = min(max_w, int(math.ceil((maxx - minx) * ppm)))
    map_h = min(width_px, int(math.ceil((maxy - miny) * ppm)))
    top = TITLE_H_PX if title else MARGIN_PX
    height = max(top + map_h + SCALEBAR_H_PX + MARGIN_PX, MIN_HEIGHT_PX)
    return DoseFigureLayout(
        width_px=width_px,
        height_px=height,
        map_x_px=MARGIN_PX,
        map_y_px=top,
        map_w_px=map_w,
        map_h_px=map_h,
        px_per_m=ppm,
        view_minx_m=minx,
        view_maxy_m=maxy,
    )


def ratio_colours(ratio: NDArray[np.float64]) -> NDArray[np.uint8]:
    """BGR colours (n, 3) for dose ratios (finite)."""
    level = np.clip(ratio / RATIO_MAX, 0.0, 1.0)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(-1, 1), cv2.COLORMAP_VIRIDIS)
    bgr = lut[np.round(level * 255).astype(np.int64), 0].astype(np.float64)
    under = ratio < 1.0
    bgr[under] = 0.4 * bgr[under] + 0.6 * np.array(_RED, dtype=np.float64)
    out: NDArray[np.uint8] = np.round(bgr).astype(np.uint8)
    return out


def _rings(geom: BaseGeometry) -> list[NDArray[np.float64]]:
    """All rings (exterior and holes) of the polygons in ``geom``."""
    out: list[NDArray[np.float64]] = []
    for poly in shapely.get_parts(geom):
        if isinstance(poly, shapely.Polygon) and not poly.is_empty:
            out.append(np.asarray(poly.exterior.coords)[:, :2])
            out.extend(np.asarray(r.coords)[:, :2] for r in poly.interiors)
    return out


def _text(img: NDArray[np.uint8], text: str, x: int, y: int, scale: float = 0.45) -> None:
    cv2.putText(img, text, (x, y), _FONT, scale, _BLACK, 1, cv2.LINE_AA)


def _heat_map(img: NDArray[np.uint8], lay: DoseFigureLayout, audit: AuditResult) -> None:
    v, u = np.mgrid[0 : lay.map_h_px, 0 : lay.map_w_px]
    x = lay.view_minx_m + (u.ravel() + 0.5) / lay.px_per_m
    y = lay.view_maxy_m - (v.ravel() + 0.5) / lay.px_per_m
    t = audit.raster_transform
    row, col = t.cell_of(x, y)
    ok = (row >= 0) & (row < t.n_rows) & (col >= 0) & (col < t.n_cols)
    ratio = np.full(len(x), np.nan)
    ratio[ok] = audit.raster[row[ok], col[ok]]
    lit = np.isfinite(ratio)
    y0, x0 = lay.map_y_px, lay.map_x_px
    sub = img[y0 : y0 + lay.map_h_px, x0 : x0 + lay.map_w_px]
    flat = sub.reshape(-1, 3)
    flat[lit] = ratio_colours(ratio[lit])
    sub[...] = flat.reshape(sub.shape)


def _hatch(img: NDArray[np.uint8], lay: DoseFigureLayout, geom: BaseGeometry) -> None:
    rings = [lay.to_px(r) for r in _rings(geom)]
    if not rings:
        return
    mask = np.zeros(img.shape[:2], dtype=np.uint8)
    cv2.fillPoly(mask, rings, 255)  # even-odd over all rings: holes stay empty
    lines = np.zeros_like(mask)
    h, w = img.shape[:2]
    for k in range(-h, w, 8):
        cv2.line(lines, (k, h), (k + h, 0), 255, 1)
    sel = (mask > 0) & (lines > 0)
    img[sel] = _GREY
    cv2.polylines(img, rings, True, _GREY, 1, cv2.LINE_AA)


def _stop_radius_px(dwell_s: NDArray[np.float64], max_dwell_s: float) -> NDArray[np.int64]:
    frac = np.sqrt(np.clip(dwell_s / max_dwell_s, 0.0, 1.0))  # circle area ~ dwell
    radius: NDArray[np.int64] = np.round(STOP_MIN_R_PX + (STOP_MAX_R_PX - STOP_MIN_R_PX) * frac).astype(np.int64)
    return radius


def _legend(
    img: NDArray[np.uint8],
    lay: DoseFigureLayout,
    audit: AuditResult,
    lamp: LampModel,
    max_dwell_s: float,
    n_stops: int,
    unreachable_m2: float | None,
    beyond: tuple[float, float | None] | None = None,
) -> None:
    x0 = lay.width_px - LEGEND_W_PX + 10
    y = lay.map_y_px + 14
    _text(img, f"dose / threshold ({lamp.dose_j_m2:g} J/m^2)", x0, y)
    bar_top, bar_h, bar_w = y + 12, 220, 22
    levels = np.linspace(RATIO_MAX, 0.0, bar_h)
    colours = ratio_colours(levels)
    img[bar_top : bar_top + bar_h, x0 : x0 + bar_w] = colours[:, None, :]
    cv2.rectangle(img, (x0, bar_top), (x0 + bar_w, bar_top + bar_h), _BLACK, 1)
    for tick in np.arange(0.0, RATIO_MAX + 1e-9, 0.5):
        ty = int(round(bar_top + (RATIO_MAX - tick) / RATIO_MAX * (bar_h - 1)))
        cv2.line(img, (x0 + bar_w, ty), (x0 + bar_w + 5, ty), _BLACK, 1)
        label = f"{tick:.1f}" + ("+" if tick >= RATIO_MAX else "")
        if abs(tick - 1.0) < 1e-9:
            label += "  = dose"
        _text(img, label, x0 + bar_w + 9, ty + 4, 0.4)
    y = bar_top + bar_h + 26
    tint = tuple(int(c) for c in ratio_colours(np.array([0.5]))[0])
    cv2.rectangle(img, (x0, y - 10), (x0 + 18, y + 2), tint, -1)
    cv2.rectangle(img, (x0, y - 10), (x0 + 18, y + 2), _RED, 1)
    _text(img, f"under-dosed ({audit.under_dosed_area_m2:.3f} m^2)", x0 + 26, y)
    if unreachable_m2 is not None:
        y += 22
        box = img[y - 10 : y + 3, x0 : x0 + 19]
        box[:] = _WHITE
        for k in range(-13, 19, 4):
            cv2.line(box, (k, 13), (k + 13, 0), _GREY, 1)
        cv2.rectangle(img, (x0, y - 10), (x0 + 18, y + 2), _GREY, 1)
        _text(img, f"unreachable ({unreachable_m2:.3f} m^2)", x0 + 26, y)
    if beyond is not None:
        area_m2, dosed_pct = beyond
        y += 22
        cv2.line(img, (x0, y - 4), (x0 + 18, y - 4), _MAGENTA, 2, cv2.LINE_AA)
        _text(img, "simplified outline", x0 + 26, y)
        y += 18
        dosed = "-" if dosed_pct is None else f"{dosed_pct:.2f} % dosed"
        _text(img, f"free beyond it {area_m2:.3f} m^2, {dosed}", x0 + 26, y, 0.4)
    if n_stops:
        y += 30
        for frac in (1.0, 0.25):
            r = int(_stop_radius_px(np.array([frac * max_dwell_s]), max_dwell_s)[0])
            cy = y + r - 8
            cv2.circle(img, (x0 + STOP_MAX_R_PX, cy), r, _WHITE, -1, cv2.LINE_AA)
            cv2.circle(img, (x0 + STOP_MAX_R_PX, cy), r, _BLACK, 1, cv2.LINE_AA)
            label = f"stop, dwell {frac * max_dwell_s:,.0f} s"
            _text(img, label, x0 + 2 * STOP_MAX_R_PX + 8, cy + 4)
            y += 2 * r + 8
    y += 18
    lines = [
        f"audited coverage {audit.coverage_pct:.3f} %",
        f"min ratio {audit.min_ratio:.3f}, p1 ratio {audit.p1_ratio:.3f}",
        f"stops {n_stops}, total dwell {audit.total_dwell_s:,.0f} s",
        f"audit grid {audit.spacing_m * 100:g} cm, {audit.n_samples:,} samples",
    ]
    if audit.coverage_pct_with_extra is not None:
        lines.insert(1, f"with driving dose {audit.coverage_pct_with_extra:.3f} %")
    for line in lines:
        _text(img, line, x0, y, 0.42)
        y += 20


def render_dose_png(
    path: str | Path,
    room: shapely.Polygon,
    audit: AuditResult,
    stops_xy: ArrayLike,
    dwell_s: ArrayLike,
    *,
    lamp: LampModel,
    unreachable: object | None = None,
    title: str | None = None,
    width_px: int = 1200,
    outline: shapely.Polygon | None = None,
    beyond_outline: tuple[float, float | None] | None = None,
) -> None:
    """Write ``dose.png`` for an audited plan (see the module docstring).

    ``unreachable`` is a (Multi)Polygon in map metres to hatch (e.g. room area no
    stop can see), or None. ``outline``: a map room's simplified polygon, drawn over
    the heat map; ``beyond_outline``: (area m^2, % dosed) of the free cells outside it,
    for the legend. The image is ``width_px`` wide; its height follows the
    room's aspect (see :func:`dose_png_layout`). File system errors propagate.
    """
    stops = np.asarray(stops_xy, dtype=np.float64).reshape(-1, 2)
    dwell = np.asarray(dwell_s, dtype=np.float64).reshape(-1)
    if len(dwell) != len(stops):
        raise InputError(
            f"must have one dwell per stop ({len(stops)})", field="dwell_s", value=len(dwell)
        )
    if outline is not None and not isinstance(outline, shapely.Polygon):
        raise InputError("must be a shapely Polygon", field="outline", value=type(outline).__name__)
    if unreachable is not None and not isinstance(
        unreachable, (shapely.Polygon, shapely.MultiPolygon)
    ):
        raise InputError(
            "must be a shapely Polygon or MultiPolygon",
            field="unreachable",
            value=type(unreachable).__name__,
        )
    lay = dose_png_layout(room, width_px=width_px, title=title)
    img = np.full((lay.height_px, lay.width_px, 3), 255, dtype=np.uint8)
    _heat_map(img, lay, audit)
    under_rings = [lay.to_px(r) for r in _rings(audit.under_dosed)]
    if under_rings:
        cv2.polylines(img, under_rings, True, _RED, 1, cv2.LINE_8)
    unreachable_m2 = None
    if unreachable is not None:
        _hatch(img, lay, unreachable)
        unreachable_m2 = float(unreachable.area)
    if outline is not None:  # under the walls: it shows where it leaves the free cells' outline
        cv2.polylines(img, [lay.to_px(r) for r in _rings(outline)], True, _MAGENTA, 2, cv2.LINE_8)
    cv2.polylines(img, [lay.to_px(r) for r in _rings(room)], True, _BLACK, 1 if outline is not None else 2, cv2.LINE_AA)
    lit = dwell > 0
    max_dwell = float(dwell.max()) if np.any(lit) else 1.0
    centres = lay.to_px(stops[lit])
    radii = _stop_radius_px(dwell[lit], max_dwell)
    for (cx, cy), r in zip(centres, radii, strict=True):
        cv2.circle(img, (int(cx), int(cy)), int(r), _WHITE, -1, cv2.LINE_AA)
        cv2.circle(img, (int(cx), int(cy)), int(r), _BLACK, 1, cv2.LINE_AA)
    if title:
        _text(img, title, MARGIN_PX, 24, 0.6)
    _legend(img, lay, audit, lamp, max_dwell, int(lit.sum()), unreachable_m2,
            beyond_outline if outline is not None else None)
    draw_scale_bar(img, lay.map_x_px, lay.map_y_px + lay.map_h_px + 20, lay.map_w_px, lay.px_per_m, _BLACK)
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # OpenCV could not encode a plain BGR image: never expected
        raise RuntimeError("OpenCV failed to encode dose.png")
    Path(path).write_bytes(buf.tobytes())
    log.info("wrote %s (%d x %d px)", path, lay.width_px, lay.height_px)
