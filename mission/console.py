"""The operator console: a Textual app over a running mission.

The mission loop runs in its own thread (see :mod:`mission.runner`) and publishes
immutable :class:`~mission.snapshot.MissionSnapshot` s; this app reads
``controller.latest()`` on a 10 Hz timer, redraws only when ``seq`` changed, and sends
operator commands with ``controller.send(...)`` (a queue the loop drains). Nothing here
waits on the loop, and the loop never waits on the UI.

Panes: map (room outline, route, stops coloured by status and sized by dwell, the
delivered dose filling each stop in, robot pose; Unicode braille, scaled to the pane),
lamp (large), safety (door, motion, e-stop, battery, driver health), stop table,
mission tree and event log. Keys: ``a`` arm (after a confirmation that the room is clear
and the door shut), ``p`` pause, ``r`` resume, ``x`` abort (confirmed), ``s`` skip the
current stop, ``q`` quit (refused while the lamp is on; after an abort the console quits
by itself once the lamp reads off).

Preparation: the console is built over a :class:`~mission.preparation.Preparation` (the
lock, the plan, the previous run and the drivers made on a worker thread: a plan can take a
minute) and shows its steps and the planner's stage with a progress bar until the
controller is ready; the panes then take over and the controller is started. Only ``q``
(or ``ctrl+q`` / ``ctrl+c``) works meanwhile: it stops the preparation (the planning is
cancelled, the locks released; the lamp was never on). A failed preparation ends the app;
:attr:`ConsoleApp.preparation_error` is what failed, for the command line to report.

Safety: leaving the app by any path (quit, an exception in the UI, SIGHUP when the
terminal closes, SIGTERM) calls ``controller.shutdown()``, which switches the lamp off.
"""

from __future__ import annotations

import asyncio
import functools
import importlib
import logging
import math
import re
import signal
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import TYPE_CHECKING, ClassVar, TypedDict, Unpack

from rich.style import Style
from rich.text import Text
from textual import events
from textual.app import App, ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.geometry import Size
from textual.screen import ModalScreen
from textual.timer import Timer
from textual.widget import Widget
from textual.widgets import Button, Footer, Label, ProgressBar, Static

from mission.exitcodes import ExitCode
from mission.preparation import Preparation, PreparationView
from mission.snapshot import MissionController, MissionSnapshot, MissionStatic, StopView
from trees.progress import Outcome

if TYPE_CHECKING:
    import numpy as np

log = logging.getLogger(__name__)

#: How often the console reads the latest snapshot (it redraws only when ``seq`` changed).
REFRESH_S = 0.1
#: Below this size the console uses its compact layout.
COMPACT_BELOW = (100, 30)

STATUS_STYLE = {
    "pending": Style(color="grey70"),
    "active": Style(color="yellow", bold=True),
    "done": Style(color="green3", bold=True),
    "skipped": Style(color="red1", bold=True),
}


class WidgetOptions(TypedDict, total=False):
    """The keyword arguments of Textual's ``Widget`` (a view passes them on)."""

    name: str | None
    id: str | None
    classes: str | None
    disabled: bool
    markup: bool


class SizedView(Widget):
    """A widget whose drawing depends on its size: redrawn whenever it is resized (Textual
    would otherwise re-crop the drawing made for the old size)."""

    def on_resize(self) -> None:
        self.refresh()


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


class MapView(SizedView):
    """The map pane; redrawn from the latest snapshot at the pane's size."""

    def __init__(self, static: MissionStatic, **kwargs: Unpack[WidgetOptions]) -> None:
        super().__init__(**kwargs)
        self.static = static
        self.snap: MissionSnapshot | None = None
        self._cache: tuple[int, int, int, Text] | None = None
        self._base: tuple[int, int, tuple[BrailleCanvas, MapFrame] | None] | None = None

    def show(self, snap: MissionSnapshot) -> None:
        self.snap = snap
        self.refresh()

    def render(self) -> Text:
        cols, rows = self.content_size.width, self.content_size.height
        seq = self.snap.seq if self.snap is not None else -1
        if self._cache is None or self._cache[:3] != (cols, rows, seq):
            if self._base is None or self._base[:2] != (cols, rows):
                self._base = (cols, rows, map_base(self.static, cols, rows))
            base = self._base[2]
            text = draw_map(self.static, self.snap, cols, rows, base) if base is not None else Text("(no room)")
            self._cache = (cols, rows, seq, text)
        return self._cache[3]


MAP_TITLE = Text.assemble(
    "Map ", ("●", STATUS_STYLE["done"]), "done ", ("◉", STATUS_STYLE["active"]), "active ",
    ("○", STATUS_STYLE["pending"]), "pending ", ("✕", STATUS_STYLE["skipped"]), "skipped",
)


# ============================================================================ the lamp
# A 5-pixel-high block font, drawn with half blocks (3 text rows at scale 1).
_GLYPHS: dict[str, tuple[str, ...]] = {
    "L": ("X..", "X..", "X..", "X..", "XXX"),
    "A": (".X.", "X.X", "XXX", "X.X", "X.X"),
    "M": ("X...X", "XX.XX", "X.X.X", "X...X", "X...X"),
    "P": ("XX.", "X.X", "XX.", "X..", "X.."),
    "O": (".X.", "X.X", "X.X", "X.X", ".X."),
    "N": ("X..X", "XX.X", "X.XX", "X..X", "X..X"),
    "F": ("XXX", "X..", "XX.", "X..", "X.."),
    "?": ("XX.", "..X", ".X.", "...", ".X."),
    " ": ("..", "..", "..", "..", ".."),
}


def big_text(word: str, scale: int = 1) -> list[str]:
    """``word`` in the block font, ``scale`` times as large, as lines of text."""
    rows = ["" for _ in range(5)]
    for i, ch in enumerate(word):
        glyph = _GLYPHS[ch]
        for r in range(5):
            rows[r] += ("." if i else "") + glyph[r]
    px = [[c == "X" for c in "".join(ch * scale for ch in row)] for row in rows for _ in range(scale)]
    if len(px) % 2:
        px.append([False] * len(px[0]))
    halves = {(True, True): "█", (True, False): "▀", (False, True): "▄", (False, False): " "}
    return ["".join(halves[(a, b)] for a, b in zip(px[r], px[r + 1], strict=True)) for r in range(0, len(px), 2)]


def big_text_width(word: str, scale: int = 1) -> int:
    return scale * (sum(len(_GLYPHS[ch][0]) for ch in word) + len(word) - 1)


@dataclass(frozen=True)
class LampLook:
    word: str
    css_class: str
    detail: str


def lamp_look(snap: MissionSnapshot | None) -> LampLook:
    if snap is None:
        return LampLook("LAMP ?", "-unknown", "no telemetry yet")
    detail = f"commanded {snap.lamp_commanded} · reads {snap.lamp_state}"
    if snap.lamp_on:
        if snap.lamp_commanded == "off":
            detail = "commanded off but still reads ON"
        return LampLook("LAMP ON", "-on", detail)
    if snap.lamp_state != "off":
        return LampLook("LAMP ?", "-unknown", f"commanded off · read-back {snap.lamp_state}")
    return LampLook("LAMP OFF", "-off", detail)


class LampIndicator(SizedView):
    """The lamp state, large: "LAMP ON" on red, "LAMP OFF" on dark, "LAMP ?" on amber."""

    def __init__(self, **kwargs: Unpack[WidgetOptions]) -> None:
        super().__init__(**kwargs)
        self.look = lamp_look(None)

    def show(self, snap: MissionSnapshot) -> None:
        look = lamp_look(snap)
        if look != self.look:
            self.remove_class(self.look.css_class)
            self.look = look
            self.add_class(look.css_class)
            self.refresh()

    def on_mount(self) -> None:
        self.add_class(self.look.css_class)

    def render(self) -> Text:
        width, height = self.content_size.width, self.content_size.height
        word = self.look.word
        scale = 1
        while big_text_width(word, scale + 1) <= width and math.ceil(5 * (scale + 1) / 2) + 1 <= height:
            scale += 1
        text = Text(justify="center", no_wrap=True, overflow="ellipsis")
        if big_text_width(word, scale) <= width and math.ceil(5 * scale / 2) + 1 <= height:
            for line in big_text(word, scale):
                text.append(line + "\n", Style(bold=True))
        else:
            text.append(word + "\n", Style(bold=True))
        text.append(self.look.detail)
        return text


# ============================================================================ safety
def _flag(value: bool | None, ok_when: bool, ok_word: str, bad_word: str) -> Text:
    if value is None:
        return Text("n/a", Style(dim=True))
    if value == ok_when:
        return Text(ok_word, Style(color="green3"))
    return Text(f" {bad_word} ", Style(color="white", bgcolor="red3", bold=True))


def safety_text(snap: MissionSnapshot) -> Text:
    t = Text(no_wrap=False)
    rows: list[tuple[str, Text]] = [
        ("Door", _flag(snap.door_closed, True, "closed", "OPEN")),
        ("Motion", _flag(snap.motion, False, "none", "MOTION")),
        ("E-stop", _flag(snap.estop_pressed, False, "released", "PRESSED")),
    ]
    if snap.battery_fraction is None and snap.battery_volts is None:
        battery = Text("n/a", Style(dim=True))
    else:
        battery = Text()
        if snap.battery_fraction is not None:
            f = min(max(snap.battery_fraction, 0.0), 1.0)
            filled = int(round(8 * f))
            colour = "green3" if f >= 0.3 else "yellow" if f >= 0.15 else "red1"
            battery.append("█" * filled, Style(color=colour))
            battery.append("░" * (8 - filled), Style(dim=True))
            battery.append(f" {100 * f:3.0f}%")
        if snap.battery_volts is not None:
            battery.append(f" {snap.battery_volts:.1f} V")
    rows.append(("Battery", battery))
    for label, value in rows:
        t.append(f"{label:<8}", Style(bold=True))
        t.append_text(value)
        t.append("\n")
    t.append(f"{'Drivers':<8}", Style(bold=True))
    for i, d in enumerate(snap.drivers):
        ok = d.state == "ok"
        t.append(("" if i == 0 else " ") + d.name)
        t.append("✓" if ok else "✕", Style(color="green3" if ok else "red1", bold=True))
    bad = [d for d in snap.drivers if d.state != "ok"]
    for d in bad:
        t.append(f"\n  {d.name} ({d.kind}): {d.state}" + (f" — {d.reason}" if d.reason else ""), Style(color="red1"))
    if snap.hazards:
        t.append("\n")
        t.append(f"{'Hazard':<8}", Style(bold=True))
        t.append(", ".join(snap.hazards), Style(color="red1", bold=True))
    return t


# ============================================================================ tree and log
#: indent, node-type marker ("-->", "{-}", "[o]", ...) and name, status mark, " -- feedback"
_STATUS_RE = re.compile(r"^(?P<head>\s*\S+ .+?) \[(?P<mark>✓|✕|\*|-)\](?P<rest>(?: -- .*)?)$")
_MARK_STYLE = {
    "✓": Style(color="green3"),
    "✕": Style(color="red1"),
    "*": Style(color="yellow", bold=True),
    "-": Style(dim=True),
}


#: Terminal colour codes: py_trees' renderer adds them when the process's stdout is a tty.
_ANSI_RE = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def tree_lines(tree_text: str) -> list[Text]:
    """py_trees' unicode rendering, indentation halved and statuses coloured (any
    terminal colour codes in it are dropped first)."""
    out = []
    for raw in _ANSI_RE.sub("", tree_text).rstrip("\n").splitlines():
        indent = len(raw) - len(raw.lstrip(" "))
        line = " " * (indent // 2) + raw.lstrip(" ")
        m = _STATUS_RE.match(line)
        if m is None:
            out.append(Text(line, no_wrap=True, overflow="ellipsis"))
            continue
        st = _MARK_STYLE[m["mark"]]
        text = Text(no_wrap=True, overflow="ellipsis")
        text.append(m["head"], st if m["mark"] in "*✕" else None)
        text.append(f" [{m['mark']}]", st)
        text.append(m["rest"], Style(dim=True))
        out.append(text)
    return out


def window(n_lines: int, height: int, focus: int | None) -> tuple[int, int]:
    """The slice of ``n_lines`` to show in ``height`` rows keeping line ``focus`` in view."""
    if n_lines <= height or height <= 0:
        return 0, n_lines
    if focus is None:
        return 0, height
    start = min(max(focus - height // 2, 0), n_lines - height)
    return start, start + height


def _join(lines: Sequence[Text]) -> Text:
    text = Text("\n", no_wrap=True, overflow="ellipsis").join(lines)
    text.no_wrap, text.overflow = True, "ellipsis"
    return text


class TreeView(SizedView):
    """The mission tree, scrolled to keep the deepest running node in view."""

    def __init__(self, **kwargs: Unpack[WidgetOptions]) -> None:
        super().__init__(**kwargs)
        self.tree_text = ""

    def show(self, snap: MissionSnapshot) -> None:
        if snap.tree_text != self.tree_text:
            self.tree_text = snap.tree_text
            self.refresh()

    def render(self) -> Text:
        lines = tree_lines(self.tree_text) if self.tree_text else [Text("(no tree yet)", Style(dim=True))]
        running = [i for i, line in enumerate(lines) if "[*]" in line.plain]
        a, b = window(len(lines), self.content_size.height, running[-1] if running else None)
        shown = lines[a:b]
        indent = min((len(t.plain) - len(t.plain.lstrip(" ")) for t in shown), default=0)
        return _join([t[indent:] for t in shown])  # the window's common indentation dropped


#: An event naming one of these (lower case) is drawn as a warning (one with "lamp on": red).
_WARNING_WORDS = ("open", "hazard", "motion", "e-stop", "fault", "abort", "skipped")


class EventLog(SizedView):
    """The most recent events, newest at the bottom (as many as fit)."""

    def __init__(self, **kwargs: Unpack[WidgetOptions]) -> None:
        super().__init__(**kwargs)
        self.events: tuple[str, ...] = ()

    def show(self, snap: MissionSnapshot) -> None:
        if snap.events != self.events:
            self.events = snap.events
            self.refresh()

    def render(self) -> Text:
        h = max(self.content_size.height, 1)
        out = []
        for e in self.events[-h:]:
            e = _ANSI_RE.sub("", e)
            low = e.lower()
            style = (Style(color="red1", bold=True) if "lamp on" in low
                     else Style(color="yellow") if any(w in low for w in _WARNING_WORDS)
                     else None)
            out.append(Text(e, style or "", no_wrap=True, overflow="ellipsis"))
        return _join(out) if out else Text("(no events)", Style(dim=True))


# ============================================================================ stop table
def fmt_s(seconds: float) -> str:
    """Seconds as m:ss (or h:mm:ss)."""
    s = int(round(max(seconds, 0.0)))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


STOP_COLUMNS = ("#", "planned", "delivered", "left", "status")
_CURRENT_ROW = Style(reverse=True)


def stop_cells(i: int, s: StopView) -> tuple[str, str, str, str, str]:
    """One table row; stops are numbered from 0 in visiting order, as the runner's events
    and the report name them."""
    return (str(i), fmt_s(s.planned_s), fmt_s(s.delivered_s), fmt_s(s.remaining_s), s.status)


def stop_rows(stops: Sequence[StopView], current: int | None, height: int) -> Text:
    """The stop table as text: a header, then the rows that fit in ``height`` lines,
    scrolled to keep the current stop in view (it is drawn highlighted)."""
    cells = [stop_cells(i, s) for i, s in enumerate(stops)]
    widths = [max([len(STOP_COLUMNS[k])] + [len(row[k]) for row in cells]) for k in range(5)]
    text = Text(no_wrap=True, overflow="ellipsis")
    header = "  ".join(
        name.rjust(w) if k < 4 else name.ljust(w) for k, (name, w) in enumerate(zip(STOP_COLUMNS, widths, strict=True))
    )
    text.append(header, Style(bold=True, underline=True))
    a, b = window(len(cells), max(height - 1, 0), current)
    for i in range(a, b):
        row = cells[i]
        line = Text("  ".join(row[k].rjust(widths[k]) for k in range(4)) + "  ")
        line.append(row[4].ljust(widths[4]), STATUS_STYLE.get(row[4]))
        if i == current:
            line.stylize(_CURRENT_ROW)
        text.append("\n")
        text.append_text(line)
    if not cells:
        text.append("\n(no stops)", Style(dim=True))
    return text


class StopTable(SizedView):
    """Planned, delivered and remaining dwell per stop, scrolled to the current stop.
    (Drawn as one text: Textual's DataTable costs ~0.1 s a frame with 160 stops.)"""

    def __init__(self, **kwargs: Unpack[WidgetOptions]) -> None:
        super().__init__(**kwargs)
        self.stops: tuple[StopView, ...] = ()
        self.current: int | None = None

    def show(self, snap: MissionSnapshot) -> None:
        if (snap.stops, snap.current_stop) != (self.stops, self.current):
            self.stops, self.current = snap.stops, snap.current_stop
            self.refresh()
        done = sum(s.status == "done" for s in snap.stops)
        left_s = sum(s.remaining_s for s in snap.stops if s.status != "skipped")
        title = f"Stops {done}/{len(snap.stops)} done · {fmt_s(left_s)} left"
        parent = self.parent
        if isinstance(parent, Widget) and parent.border_title != title:
            parent.border_title = title

    def render(self) -> Text:
        return stop_rows(self.stops, self.current, self.content_size.height)


# ============================================================================ status bar
def status_text(static: MissionStatic, snap: MissionSnapshot | None) -> Text:
    t = Text(no_wrap=True, overflow="ellipsis")
    t.append(f" {static.name} ", Style(bold=True, reverse=True))
    if static.dry_run:
        t.append(" DRY RUN ", Style(color="black", bgcolor="cyan", bold=True))
    if snap is None:
        t.append("  waiting for the mission loop…")
        return t
    stop = (f" · stop #{snap.current_stop} of {len(snap.stops)}"
            if snap.current_stop is not None and snap.stops else "")
    t.append(f" {snap.phase}{stop} · t {fmt_s(snap.t_s)} ")
    if snap.finished:
        good = Outcome.of(snap.outcome) is Outcome.COMPLETE
        t.append(
            f" {str(snap.outcome).upper()} ", Style(color="black", bgcolor="green3" if good else "yellow", bold=True)
        )
    elif snap.paused:
        t.append(" PAUSED ", Style(color="black", bgcolor="yellow", bold=True))
    elif snap.awaiting_confirmation:
        t.append(" press a to arm ", Style(color="black", bgcolor="yellow", bold=True))
    return t


# ============================================================================ preparation
_STAGE_MARK = {"done": ("✓", STATUS_STYLE["done"]), "active": ("▸", STATUS_STYLE["active"]),
               "pending": (" ", STATUS_STYLE["pending"])}
_STAGE_LABEL = {"lock": "lock", "plan": "plan", "previous run": "previous run", "drivers": "drivers and tree"}


def preparation_status_text(name: str, dry_run: bool, view: PreparationView | None) -> Text:
    """The status bar while the mission is prepared."""
    t = Text(no_wrap=True, overflow="ellipsis")
    t.append(f" {name} ", Style(bold=True, reverse=True))
    if dry_run:
        t.append(" DRY RUN ", Style(color="black", bgcolor="cyan", bold=True))
    if view is not None and view.stopping:
        t.append("  stopping the preparation…")
        return t
    t.append("  preparing")
    if view is not None and view.current is not None:
        t.append(f" · {view.current}")
        if view.detail:
            t.append(f" · {view.detail}")
    t.append(" · lamp off")
    return t


def preparation_lines(view: PreparationView) -> Text:
    """One line per step: a mark (done, running, to come), its name, its time; the running
    step of the plan names the planner's stage."""
    text = Text(no_wrap=True, overflow="ellipsis")
    for i, stage in enumerate(view.stages):
        mark, style = _STAGE_MARK.get(stage.status, _STAGE_MARK["pending"])
        if i:
            text.append("\n")
        text.append(f" {mark} ", style)
        label = _STAGE_LABEL.get(stage.name, stage.name)
        text.append(f"{label:<17}", Style(bold=True) if stage.status == "active" else style)
        if stage.seconds is not None:
            text.append(f"{stage.seconds:6.1f} s")
        if stage.status == "active" and stage.name == "plan" and view.detail:
            text.append(f"  planner: {view.detail}", Style(color="cyan"))
    return text


class PreparationPane(Vertical):
    """The steps of the preparation and a progress bar of the planner's current stage."""

    def compose(self) -> ComposeResult:
        with Vertical(id="prep-box") as box:
            box.border_title = "Preparing the mission"
            yield Static(id="prep-stages")
            yield ProgressBar(total=1.0, show_eta=False, id="prep-bar")
            yield Static("The lamp stays off. q stops the preparation and quits.", id="prep-hint")

    def show(self, view: PreparationView) -> None:
        if not self.query("#prep-bar"):
            return  # not composed yet: the next refresh shows it
        self.query_one("#prep-stages", Static).update(preparation_lines(view))
        bar = self.query_one("#prep-bar", ProgressBar)
        fraction = view.fraction if view.current == "plan" and view.fraction is not None else 0.0
        if bar.progress != fraction:
            bar.update(progress=fraction)
        if view.stopping:
            self.query_one("#prep-hint", Static).update("Stopping the preparation…")


# ============================================================================ modals
class ConfirmScreen(ModalScreen[bool]):
    """A yes/no question; dismisses with True only on "yes" (``y`` or its button)."""

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("y", "answer(True)", "Yes"),
        Binding("n", "answer(False)", "No"),
        Binding("escape", "answer(False)", "No", show=False),
    ]

    def __init__(self, title: str, question: str, yes_label: str, no_label: str = "No",
                 *, name: str | None = None, id: str | None = None) -> None:
        super().__init__(name=name, id=id)
        self.title_text = title
        self.question = question
        self.yes_label = yes_label
        self.no_label = no_label

    def compose(self) -> ComposeResult:
        with Vertical(id="dialog"):
            yield Label(self.title_text, id="dialog-title")
            yield Static(self.question, id="question")
            yield from self.compose_extra()
            with Horizontal(id="buttons"):
                yield Button(self.yes_label, variant="error", id="yes")
                yield Button(self.no_label, variant="primary", id="no")

    def compose_extra(self) -> ComposeResult:
        yield from ()

    def on_mount(self) -> None:
        self.query_one("#no", Button).focus()  # the safe answer is the default

    def on_button_pressed(self, event: Button.Pressed) -> None:
        event.stop()
        self.action_answer(event.button.id == "yes")

    def action_answer(self, yes: bool) -> None:
        if yes and self.query_one("#yes", Button).disabled:
            return
        self.dismiss(yes)


class ArmConfirmScreen(ConfirmScreen):
    """Arming: the operator confirms the room is clear and the door shut. The live
    interlocks are shown, and "yes" is disabled while the door reads open, motion is
    seen or the e-stop is pressed."""

    def __init__(self, snap: MissionSnapshot | None) -> None:
        super().__init__(
            "Arm the UVC lamp?",
            "UVC light burns skin and eyes. Confirm that [b]nobody is in the room[/b] "
            "and that [b]the door is shut[/b]. The countdown starts when you answer yes.",
            "Yes, room clear (y)",
            "No (n)",
            id="arm-confirm",
        )
        self.snap = snap

    def compose_extra(self) -> ComposeResult:
        yield Static(id="interlocks")

    def on_mount(self) -> None:
        super().on_mount()
        if self.snap is not None:
            self.show(self.snap)

    def show(self, snap: MissionSnapshot) -> None:
        self.snap = snap
        if not (self.query("#interlocks") and self.query("#yes")):
            return  # not (fully) composed yet: on_mount shows the latest one
        blocked = snap.door_closed is False or snap.motion is True or snap.estop_pressed is True
        t = Text()
        t.append("Door ")
        t.append_text(_flag(snap.door_closed, True, "closed", "OPEN"))
        t.append("  Motion ")
        t.append_text(_flag(snap.motion, False, "none", "MOTION"))
        t.append("  E-stop ")
        t.append_text(_flag(snap.estop_pressed, False, "released", "PRESSED"))
        if blocked:
            t.append("\nClear the hazard before arming.", Style(color="red1", bold=True))
        self.query_one("#interlocks", Static).update(t)
        self.query_one("#yes", Button).disabled = blocked


# ============================================================================ the app
class ConsoleApp(App[None]):
    """The operator console; build it with :func:`create_app`."""

    CSS_PATH = "console.tcss"
    TITLE = "uvc console"
    ENABLE_COMMAND_PALETTE = False
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("a", "arm", "Arm"),
        Binding("p", "pause", "Pause"),
        Binding("r", "resume", "Resume"),
        Binding("x", "abort", "Abort"),
        Binding("s", "skip", "Skip stop"),
        Binding("q", "quit", "Quit"),
        Binding("ctrl+q", "quit", "Quit", show=False, priority=True),
        Binding("ctrl+c", "quit", "Quit", show=False, priority=True),
    ]

    def __init__(self, controller: MissionController | None = None, *, preparation: Preparation | None = None,
                 start: bool = True, refresh_s: float = REFRESH_S) -> None:
        super().__init__()
        if (controller is None) == (preparation is None):
            raise ValueError("the console runs over a controller or over its preparation (one of them)")
        self.controller: MissionController | None = controller
        self.static: MissionStatic | None = controller.static if controller is not None else None
        #: the controller being prepared, until it is ready (then it is the controller)
        self.preparation = preparation
        if preparation is not None:
            # py_trees reads sys.stdout (its encoding, whether it is a terminal) when it is
            # imported: here, not by the runner on the preparation's thread, once the app
            # runs and sys.stdout is Textual's capture (which has no encoding).
            importlib.import_module("py_trees")
        self.start_controller = start
        self.refresh_s = refresh_s
        self.snap: MissionSnapshot | None = None
        self.abort_sent = False
        self.quit_pending = False
        self.message = ""
        self._shutdown_done = False
        self._prep_seen: tuple[int, str] | None = None
        self._taking_over = False
        self._timer: Timer | None = None
        #: the signal (name) that ended the console, if one did
        self.ended_by_signal: str | None = None
        #: the operator quit before the preparation was done
        self.quit_while_preparing = False
        #: what made the preparation fail (the app ended; the command line reports it)
        self.preparation_error: BaseException | None = None

    @property
    def preparing(self) -> bool:
        """The controller is still being prepared (the preparation pane is shown)."""
        return self.controller is None

    # ------------------------------------------------------------ layout
    def compose(self) -> ComposeResult:
        if self.static is None:
            yield from self._compose_preparation()
            return
        # The panes are built here and kept: the 10 Hz refresh updates them directly.
        self.status_bar = Static(status_text(self.static, None), id="status")
        self.map_view = MapView(self.static, id="map")
        self.map_view.border_title = MAP_TITLE
        self.lamp = LampIndicator(id="lamp")
        self.safety = Static(id="safety")
        self.safety.border_title = "Safety"
        self.stop_table = StopTable(id="stops")
        self.tree_view = TreeView(id="tree")
        self.tree_view.border_title = "Mission tree"
        self.event_log = EventLog(id="log")
        self.event_log.border_title = "Events"
        self.message_bar = Static("", id="message")
        yield self.status_bar
        with Horizontal(id="top"):
            yield self.map_view
            with Vertical(id="side"):
                yield self.lamp
                yield self.safety
        with Horizontal(id="bottom"):
            with Vertical(id="stops-pane") as stops:
                stops.border_title = "Stops"
                yield self.stop_table
            with Vertical(id="right"):
                yield self.tree_view
                yield self.event_log
        yield self.message_bar
        yield Footer()

    def _compose_preparation(self) -> ComposeResult:
        prep = self.preparation
        if prep is None:  # __init__ takes a controller or a preparation: this has neither
            raise RuntimeError("the console has neither a controller nor a preparation to show")
        self.status_bar = Static(preparation_status_text(prep.name, prep.dry_run, None), id="status")
        self.prep_pane = PreparationPane(id="prep")
        self.message_bar = Static("", id="message")
        yield self.status_bar
        yield self.prep_pane
        yield self.message_bar
        yield Footer()

    def on_mount(self) -> None:
        self._apply_size()
        self._install_signal_handlers()
        if self.controller is None:
            # the worker starts once the preparation pane is on the screen
            self.call_after_refresh(self._start_preparation)
            self._timer = self.set_interval(self.refresh_s, self.poll_preparation)
            return
        if self.start_controller:
            self.controller.start()
        self._timer = self.set_interval(self.refresh_s, self.poll_snapshot)
        self.poll_snapshot()

    def on_resize(self, event: events.Resize) -> None:
        self._apply_size(event.size)

    def _apply_size(self, size: Size | None = None) -> None:
        w, h = size if size is not None else self.size
        self.screen_stack[0].set_class(w < COMPACT_BELOW[0] or h < COMPACT_BELOW[1], "-compact")

    # ------------------------------------------------------------ preparation
    def _start_preparation(self) -> None:
        if self.preparation is not None and not self._shutdown_done:
            self.preparation.start()

    async def poll_preparation(self) -> None:
        """Show the preparation's progress; when the controller is ready, the panes take
        over; when the preparation failed, the app ends."""
        prep = self.preparation
        if prep is None or self.controller is not None or self._taking_over:
            return
        view = prep.view()
        seen = (view.seq, f"{view.elapsed_s:.1f}")
        if seen != self._prep_seen:
            self._prep_seen = seen
            self.status_bar.update(preparation_status_text(prep.name, prep.dry_run, view))
            self.prep_pane.show(view)
        if not view.finished or prep.stopping:
            return
        if prep.error is not None:
            self.preparation_error = prep.error
            log.info("console: the preparation failed: %s: %s", type(prep.error).__name__, prep.error)
            code = getattr(prep.error, "code", None)  # CliError's; the command line maps the others
            self.exit(return_code=int(code) if isinstance(code, int) else int(ExitCode.INTERNAL))
            return
        controller = prep.take()
        if controller is not None:
            await self._take_over(controller)

    async def _take_over(self, controller: MissionController) -> None:
        """The controller is ready: the panes replace the preparation pane, and the
        controller starts."""
        self._taking_over = True
        self.controller = controller
        self.static = controller.static
        await self.recompose()
        self._apply_size()
        self.refresh_bindings()
        if self.start_controller:
            controller.start()
        self.poll_snapshot()
        self.call_later(self._poll_snapshots_from_now_on)

    def _poll_snapshots_from_now_on(self) -> None:
        if self._timer is not None:
            self._timer.stop()  # the preparation's (not from its own callback: that would cancel it)
        self._timer = self.set_interval(self.refresh_s, self.poll_snapshot)

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        """While the mission is prepared, only quitting works (the others are hidden)."""
        return not (self.controller is None and action in ("arm", "pause", "resume", "abort", "skip"))

    # ------------------------------------------------------------ telemetry
    def poll_snapshot(self) -> None:
        """Read the latest snapshot; redraw only when it is a new one."""
        if self.controller is None:
            return
        snap = self.controller.latest()
        if snap is not None and (self.snap is None or snap.seq != self.snap.seq):
            self.snap = snap
            self.show(snap)
        if self.quit_pending and not self._lamp_lit():
            self.exit()

    def show(self, snap: MissionSnapshot) -> None:
        if self.static is None:  # snapshots come from the controller, which brings the static view
            raise RuntimeError("a snapshot to show before the mission's static view is known")
        self.status_bar.update(status_text(self.static, snap))
        self.map_view.show(snap)
        self.lamp.show(snap)
        self.safety.update(safety_text(snap))
        self.stop_table.show(snap)
        self.tree_view.show(snap)
        self.event_log.show(snap)
        if isinstance(self.screen, ArmConfirmScreen):
            self.screen.show(snap)

    def say(self, message: str, *, warning: bool = False) -> None:
        """Show a one-line message to the operator (and log it)."""
        self.message = message
        log.info("console: %s", message)
        style = Style(color="black", bgcolor="yellow", bold=True) if warning else Style(color="cyan")
        self.message_bar.update(Text(f" {message} ", style))

    def _lamp_lit(self) -> bool:
        if self.controller is None:
            return False  # still preparing: nothing can have switched the lamp on
        snap = self.controller.latest()
        return snap is not None and snap.lamp_on

    def _modal_open(self) -> bool:
        return len(self.screen_stack) > 1

    # ------------------------------------------------------------ commands
    def _send(self, command: str, message: str) -> None:
        if self.controller is None:
            self.say("Still preparing the mission: only q works now.", warning=True)
            return
        self.controller.send(command)
        self.say(message)

    def action_arm(self) -> None:
        if self._modal_open():
            return
        snap = self.controller.latest() if self.controller is not None else None
        if snap is None or snap.finished:
            self.say("Nothing to arm: the mission is not running.", warning=True)
            return
        if not snap.awaiting_confirmation:
            self.say(f"Not waiting for arming (phase {snap.phase}).", warning=True)
            return

        def answered(yes: bool | None) -> None:
            if yes:
                self._send("arm", "Armed: countdown starting. p pauses, x aborts.")
            else:
                self.say("Arming cancelled; the lamp stays off.")

        self.push_screen(ArmConfirmScreen(snap), answered)

    def action_pause(self) -> None:
        self._send("pause", "Pause sent: lamp off, holding.")

    def action_resume(self) -> None:
        self._send("resume", "Resume sent.")

    def action_skip(self) -> None:
        self._send("skip", "Skip sent: moving on to the next stop.")

    def action_abort(self) -> None:
        if self._modal_open() or self.controller is None:
            return

        def answered(yes: bool | None) -> None:
            if yes:
                self.abort_sent = True
                self._send("abort", "Abort sent: lamp off, returning to the dock. q quits once the lamp reads off.")
            else:
                self.say("Abort cancelled.")

        self.push_screen(
            ConfirmScreen(
                "Abort the mission?",
                "The lamp goes off and the robot returns to the dock; the stops not done "
                "stay undosed. (To stop the lamp for a moment, press p to pause.)",
                "Yes, abort (y)",
                "No (n)",
                id="abort-confirm",
            ),
            answered,
        )

    async def action_quit(self) -> None:
        if self.controller is None:  # preparing: stop it first, so that nothing is started
            self.quit_while_preparing = True
            self.shutdown_controller()
            self.exit()
            return
        if not self._lamp_lit():
            self.exit()
            return
        if self.abort_sent:
            self.quit_pending = True
            self.say("Quitting as soon as the lamp reads off…", warning=True)
            return
        self.say("Quit refused: the lamp is on. Press p to pause or x to abort first.", warning=True)

    # ------------------------------------------------------------ never leave the lamp on
    def shutdown_controller(self, signum: int | None = None) -> None:
        """Stop the preparation (if it still runs) and shut the controller down (if it is
        ready): lamp off, motors stopped, locks released. Idempotent."""
        if self._shutdown_done:
            return
        self._shutdown_done = True
        if self.preparation is not None:
            try:
                # a controller it builds after this, or built and nobody took, it shuts down
                self.preparation.stop(signum)
            except Exception:
                log.exception("stopping the preparation failed")
        if self.controller is None:
            return
        try:
            self.controller.shutdown()
        except Exception:
            log.exception("controller shutdown failed")

    def on_unmount(self) -> None:
        self.shutdown_controller()

    def _handle_exception(self, error: Exception) -> None:
        # An exception anywhere in the UI ends the app; switch the lamp off first.
        self.shutdown_controller()
        super()._handle_exception(error)

    def _install_signal_handlers(self) -> None:
        """SIGHUP (the terminal closed), SIGTERM and SIGINT (``kill -INT``; the terminal
        sends ctrl+c as a key): lamp off, or the preparation stopped, then leave the app."""
        if self.is_headless or threading.current_thread() is not threading.main_thread():
            return
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGHUP, signal.SIGTERM, signal.SIGINT):
            try:
                loop.add_signal_handler(sig, self._on_signal, sig)
            except (NotImplementedError, RuntimeError, ValueError):  # pragma: no cover
                log.debug("cannot handle %s", sig)

    def _on_signal(self, sig: signal.Signals) -> None:
        log.warning("console: %s: shutting the mission down", signal.Signals(sig).name)
        self.ended_by_signal = signal.Signals(sig).name
        self.shutdown_controller(int(sig))
        self.exit(return_code=int(ExitCode.INTERRUPTED))


def create_app(controller: MissionController | None = None, *, preparation: Preparation | None = None,
               start: bool = True, refresh_s: float = REFRESH_S) -> ConsoleApp:
    """The console over ``controller``, or over the ``preparation`` that makes it; the
    app starts the controller when it mounts, or when it is ready (``start=False`` when
    the caller already did)."""
    return ConsoleApp(controller, preparation=preparation, start=start, refresh_s=refresh_s)


