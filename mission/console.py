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
import importlib
import logging
import signal
import threading
from typing import TYPE_CHECKING, ClassVar

from rich.style import Style
from rich.text import Text
from textual import events
from textual.app import App, ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.geometry import Size
from textual.screen import ModalScreen
from textual.timer import Timer
from textual.widgets import Button, Footer, Label, Static

from mission.console_panes import (
    MAP_TITLE,
    EventLog,
    LampIndicator,
    MapView,
    PreparationPane,
    StopTable,
    TreeView,
    flag_text,
    preparation_status_text,
    safety_text,
    status_text,
)
from mission.exitcodes import ExitCode
from mission.preparation import Preparation
from mission.snapshot import MissionController, MissionSnapshot, MissionStatic

if TYPE_CHECKING:
    pass

log = logging.getLogger(__name__)

#: How often the console reads the latest snapshot (it redraws only when ``seq`` changed).
REFRESH_S = 0.1
#: Below this size the console uses its compact layout.
COMPACT_BELOW = (100, 30)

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
        t.append_text(flag_text(snap.door_closed, True, "closed", "OPEN"))
        t.append("  Motion ")
        t.append_text(flag_text(snap.motion, False, "none", "MOTION"))
        t.append("  E-stop ")
        t.append_text(flag_text(snap.estop_pressed, False, "released", "PRESSED"))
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


