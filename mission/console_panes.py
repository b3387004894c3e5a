"""The console's panes: map, lamp, safety, stop table, mission tree, event log, status
line and the preparation pane; each draws from the latest snapshot at its size. The app
that lays them out is :mod:`mission.console`."""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypedDict, Unpack

from rich.style import Style
from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Vertical
from textual.widget import Widget
from textual.widgets import ProgressBar, Static

from mission.preparation import PreparationView
from mission.snapshot import MissionSnapshot, MissionStatic, StopView
from trees.progress import Outcome

if TYPE_CHECKING:
    pass

from mission.console_map import STATUS_STYLE, BrailleCanvas, MapFrame, draw_map, map_base

log = logging.getLogger(__name__)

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
# A 5-pixel-high block font (``#`` a lit pixel), drawn with half blocks (3 text rows at scale 1).
_GLYPHS: dict[str, tuple[str, ...]] = {
    "L": ("#..", "#..", "#..", "#..", "###"),
    "A": (".#.", "#.#", "###", "#.#", "#.#"),
    "M": ("#...#", "##.##", "#.#.#", "#...#", "#...#"),
    "P": ("##.", "#.#", "##.", "#..", "#.."),
    "O": (".#.", "#.#", "#.#", "#.#", ".#."),
    "N": ("#..#", "##.#", "#.##", "#..#", "#..#"),
    "F": ("###", "#..", "##.", "#..", "#.."),
    "?": ("##.", "..#", ".#.", "...", ".#."),
    " ": ("..", "..", "..", "..", ".."),
}


def big_text(word: str, scale: int = 1) -> list[str]:
    """``word`` in the block font, ``scale`` times as large, as lines of text."""
    rows = ["" for _ in range(5)]
    for i, ch in enumerate(word):
        glyph = _GLYPHS[ch]
        for r in range(5):
            rows[r] += ("." if i else "") + glyph[r]
    px = [[c == "#" for c in "".join(ch * scale for ch in row)] for row in rows for _ in range(scale)]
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
def flag_text(value: bool | None, ok_when: bool, ok_word: str, bad_word: str) -> Text:
    if value is None:
        return Text("n/a", Style(dim=True))
    if value == ok_when:
        return Text(ok_word, Style(color="green3"))
    return Text(f" {bad_word} ", Style(color="white", bgcolor="red3", bold=True))


def safety_text(snap: MissionSnapshot) -> Text:
    t = Text(no_wrap=False)
    rows: list[tuple[str, Text]] = [
        ("Door", flag_text(snap.door_closed, True, "closed", "OPEN")),
        ("Motion", flag_text(snap.motion, False, "none", "MOTION")),
        ("E-stop", flag_text(snap.estop_pressed, False, "released", "PRESSED")),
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
