"""The console's map of the room: a canvas of Unicode braille characters (2 x 4 dots a
cell), the frame from map metres to dots, and the drawing of a snapshot on it (room
outline, route, stops coloured by status and sized by dwell, the delivered dose filling
each stop in, the robot's pose)."""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import TYPE_CHECKING

from rich.style import Style
from rich.text import Text

from mission.snapshot import MissionSnapshot, MissionStatic

if TYPE_CHECKING:
    import numpy as np


log = logging.getLogger(__name__)

#: The colour of a stop by its status (map and stop table).
STATUS_STYLE = {
    "pending": Style(color="grey70"),
    "active": Style(color="yellow", bold=True),
    "done": Style(color="green3", bold=True),
    "skipped": Style(color="red1", bold=True),
}


# ============================================================================ the map
# numpy is imported where the map is drawn, not with this module: the console's first
# screen (the preparation) needs none of it, and is on the terminal 0.2 s sooner.


@functools.cache
def _braille_bits() -> np.ndarray:
    """Braille: a character cell holds 2 x 4 dots; the bit of dot (row dy, column dx)."""
    import numpy as np

    return np.array([[0x01, 0x08], [0x02, 0x10], [0x04, 0x20], [0x40, 0x80]], dtype=np.uint8)


@functools.cache
def _braille_chars() -> np.ndarray:
    import numpy as np

    return np.array([" "] + [chr(0x2800 + i) for i in range(1, 256)])


class BrailleCanvas:
    """A dot canvas of ``cols`` x ``rows`` character cells (2 x 4 dots each), one colour
    per cell: where layers overlap in a cell, the layer with the higher priority wins.
    Every drawing call is vectorized over all its dots (one numpy pass per call)."""

    def __init__(self, cols: int, rows: int, styles: Sequence[Style]) -> None:
        import numpy as np

        self.cols, self.rows = max(1, cols), max(1, rows)
        self.width_px, self.height_px = 2 * self.cols, 4 * self.rows
        self.styles = list(styles)  # index = priority; 0 = nothing drawn
        self.bits = np.zeros((self.rows, self.cols), dtype=np.uint8)
        self.layer = np.zeros((self.rows, self.cols), dtype=np.int16)
        self.overlay: dict[tuple[int, int], tuple[str, Style]] = {}

    def copy(self) -> BrailleCanvas:
        other = BrailleCanvas(self.cols, self.rows, self.styles)
        other.bits[:] = self.bits
        other.layer[:] = self.layer
        other.overlay = dict(self.overlay)
        return other

    def dots(self, px: np.ndarray, py: np.ndarray, layer: int | np.ndarray) -> None:
        """Set the dots at pixel coordinates (rounded; out-of-canvas ones are dropped);
        ``layer`` is one priority or one per dot."""
        import numpy as np

        px = np.rint(np.asarray(px, dtype=float)).astype(np.int64).ravel()
        py = np.rint(np.asarray(py, dtype=float)).astype(np.int64).ravel()
        layers = np.broadcast_to(np.asarray(layer, dtype=np.int16), px.shape) if np.ndim(layer) == 0 \
            else np.asarray(layer, dtype=np.int16).ravel()
        keep = (px >= 0) & (px < self.width_px) & (py >= 0) & (py < self.height_px)
        px, py, layers = px[keep], py[keep], layers[keep]
        rows, cols = py // 4, px // 2
        np.bitwise_or.at(self.bits, (rows, cols), _braille_bits()[py % 4, px % 2])
        np.maximum.at(self.layer, (rows, cols), layers)

    def segments(self, a: np.ndarray, b: np.ndarray, layer: int, *, dotted: bool = False) -> None:
        """Straight segments from the (M, 2) pixel points ``a`` to ``b``, sampled at
        about one dot per pixel (every other dot when ``dotted``), all in one pass."""
        import numpy as np

        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        if not len(a):
            return
        n = np.ceil(np.abs(b - a).max(axis=1)).astype(np.int64) + 1  # intervals per segment
        counts = n + 1
        seg = np.repeat(np.arange(len(a)), counts)
        k = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
        t = k / n[seg]
        if dotted:
            keep = k % 2 == 0
            seg, t = seg[keep], t[keep]
        self.dots(a[seg, 0] + t * (b[seg, 0] - a[seg, 0]), a[seg, 1] + t * (b[seg, 1] - a[seg, 1]), layer)

    def polylines(self, lines: Sequence[np.ndarray], layer: int, *, dotted: bool = False) -> None:
        """Every segment of every (N, 2) pixel polyline."""
        import numpy as np

        parts = [np.asarray(p, dtype=float).reshape(-1, 2) for p in lines]
        parts = [p for p in parts if len(p) > 1]
        if parts:
            self.segments(np.vstack([p[:-1] for p in parts]), np.vstack([p[1:] for p in parts]), layer,
                          dotted=dotted)

    def discs(self, cx: np.ndarray, cy: np.ndarray, radius_px: np.ndarray, fill_fraction: np.ndarray,
              layers: np.ndarray, cross: np.ndarray) -> None:
        """Outline circles, each filled from the centre out so that the filled area is its
        ``fill_fraction`` of the disc; ``cross`` draws an X through it. Arrays, one per disc."""
        import numpy as np

        cx, cy = np.asarray(cx, dtype=float), np.asarray(cy, dtype=float)
        if not cx.size:
            return
        r = np.maximum(np.asarray(radius_px, dtype=float), 0.8)[:, None, None]
        frac = np.clip(np.asarray(fill_fraction, dtype=float), 0.0, 1.0)[:, None, None]
        half = int(math.ceil(float(r.max()))) + 1
        off = np.arange(-half, half + 1, dtype=float)
        gx = np.rint(cx)[:, None, None] + off[None, None, :]
        gy = np.rint(cy)[:, None, None] + off[None, :, None]
        dx, dy = gx - cx[:, None, None], gy - cy[:, None, None]
        d = np.hypot(dx, dy)
        mask = (np.abs(d - r) <= 0.55) | (d <= r * np.sqrt(frac))
        mask |= np.asarray(cross, dtype=bool)[:, None, None] & (np.abs(np.abs(dx) - np.abs(dy)) <= 0.5) & (d <= r)
        shape = mask.shape
        gx, gy = np.broadcast_to(gx, shape), np.broadcast_to(gy, shape)
        lay = np.broadcast_to(np.asarray(layers, dtype=np.int16)[:, None, None], shape)
        self.dots(gx[mask], gy[mask], lay[mask])

    def put(self, px: float, py: float, char: str, style: Style) -> None:
        """Put a character over the cell holding pixel (px, py)."""
        col, row = int(round(px)) // 2, int(round(py)) // 4
        if 0 <= col < self.cols and 0 <= row < self.rows:
            self.overlay[(row, col)] = (char, style)

    def to_text(self) -> Text:
        import numpy as np

        chars = _braille_chars()[self.bits]
        runs = self.layer.astype(np.int32)
        for i, (r, c) in enumerate(self.overlay):
            runs[r, c] = -1 - i  # each overlaid character is a run of its own
        text = Text(no_wrap=True, overflow="crop")
        for r in range(self.rows):
            row = runs[r]
            starts = np.concatenate(([0], np.flatnonzero(row[1:] != row[:-1]) + 1, [self.cols]))
            for a, b in pairwise(starts):
                key = int(row[a])
                if key < 0:
                    ch, st = self.overlay[(r, int(a))]
                    text.append(ch, st)
                else:
                    text.append("".join(chars[r, a:b]), self.styles[key] if key else None)
            if r < self.rows - 1:
                text.append("\n")
        return text



# Layers of the map, lowest priority first (index 0 is "nothing").
_MAP_STYLES = (
    Style(),
    Style(color="blue", dim=True),  # 1 route
    Style(color="grey85"),  # 2 walls
    STATUS_STYLE["pending"],  # 3
    STATUS_STYLE["done"],  # 4
    STATUS_STYLE["skipped"],  # 5
    STATUS_STYLE["active"],  # 6
)
_LAYER = {"route": 1, "walls": 2, "pending": 3, "done": 4, "skipped": 5, "active": 6}
_ROBOT_STYLE = Style(color="bright_cyan", bold=True)
_ARROWS = "→↗↑↖←↙↓↘"


@dataclass(frozen=True)
class MapFrame:
    """Map-frame metres -> canvas dots for a pane: the room and route fitted with a
    margin, aspect kept (a braille dot is close to square on a usual terminal font)."""

    lo: np.ndarray
    hi: np.ndarray
    scale_px_per_m: float
    off_px: tuple[float, float]

    @classmethod
    def fit(cls, points: np.ndarray, width_px: int, height_px: int, margin_px: float = 2.0) -> MapFrame:
        import numpy as np

        lo, hi = points.min(axis=0), points.max(axis=0)
        span = np.maximum(hi - lo, 1e-6)
        scale = max(min((width_px - 1 - 2 * margin_px) / span[0], (height_px - 1 - 2 * margin_px) / span[1]), 1e-6)
        return cls(lo, hi, float(scale), ((width_px - 1 - span[0] * scale) / 2, (height_px - 1 - span[1] * scale) / 2))

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        import numpy as np

        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return np.column_stack((self.off_px[0] + (xy[:, 0] - self.lo[0]) * self.scale_px_per_m,
                                self.off_px[1] + (self.hi[1] - xy[:, 1]) * self.scale_px_per_m))


def map_base(static: MissionStatic, cols: int, rows: int) -> tuple[BrailleCanvas, MapFrame] | None:
    """What does not change during a run, drawn once per pane size: walls and route."""
    import numpy as np

    canvas = BrailleCanvas(cols, rows, _MAP_STYLES)
    rings = [np.asarray(ring, dtype=float) for ring in static.room_rings if len(ring) > 1]
    legs = [np.asarray(leg, dtype=float) for leg in static.legs if len(leg) > 1]
    if not rings and not legs:
        return None
    frame = MapFrame.fit(np.vstack(rings + legs), canvas.width_px, canvas.height_px)
    canvas.polylines([frame.to_px(leg) for leg in legs], _LAYER["route"], dotted=True)
    canvas.polylines([frame.to_px(ring) for ring in rings], _LAYER["walls"])
    return canvas, frame


def draw_map(static: MissionStatic, snap: MissionSnapshot | None, cols: int, rows: int,
             base: tuple[BrailleCanvas, MapFrame] | None = None) -> Text:
    """The room, route, stops (coloured by status, sized by dwell, filled in by the dwell
    delivered) and robot drawn into ``cols`` x ``rows`` cells; ``base`` is
    :func:`map_base` for this size (drawn here when not given)."""
    import numpy as np

    base = base if base is not None else map_base(static, cols, rows)
    if base is None:
        return Text("(no room)")
    canvas, frame = base[0].copy(), base[1]
    to_px = frame.to_px
    if snap is None:
        return canvas.to_text()
    if snap.stops:
        planned = np.array([s.planned_s for s in snap.stops], dtype=float)
        delivered = np.array([s.delivered_s for s in snap.stops], dtype=float)
        status = [s.status for s in snap.stops]
        centres = to_px(np.array([[s.x_m, s.y_m] for s in snap.stops], dtype=float))
        r_max_px = min(6.0, max(2.0, 0.05 * min(canvas.width_px, canvas.height_px)))
        max_planned_s = float(planned.max()) if planned.max() > 0 else 1.0
        radius_px = 0.8 + (r_max_px - 0.8) * np.sqrt(np.clip(planned, 0.0, None) / max_planned_s)
        frac = np.divide(delivered, planned, out=np.ones_like(planned), where=planned > 0)
        layers = np.array([_LAYER.get(st, _LAYER["pending"]) for st in status])
        canvas.discs(centres[:, 0], centres[:, 1], radius_px, frac, layers,
                     np.array([st == "skipped" for st in status]))
    (rx, ry), = to_px(np.array(snap.pose_xy_yaw[:2]))
    octant = int(round(snap.pose_xy_yaw[2] / (math.pi / 4))) % 8
    canvas.put(rx, ry, _ARROWS[octant], _ROBOT_STYLE)
    return canvas.to_text()
