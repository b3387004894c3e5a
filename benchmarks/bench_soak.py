"""Soak: unattended nights in a row under the cron entry point, with random faults
(issue 13's acceptance).

Every night runs the exact command ``uvc schedule --dry-run`` puts in the crontab (the
``mkdir``, the ``flock -n`` guard, ``uvc run MISSION --headless --dry-run`` and the
output appended to ``RUN_DIR/cron.log``), through ``/bin/sh`` in the environment cron
gives a job (``HOME``, ``LOGNAME``, ``PATH=/usr/bin:/bin``, ``SHELL=/bin/sh``, started in
``$HOME``). The mission is ``sim_fixtures/missions/test_room.toml`` copied to a work
folder with its run directory there, ``safety.unattended = true`` and
``safety.unattended_resume = "resume"``, a coarse plan (eps 1.5 m, room cells 0.25 m,
audit spacing 0.1 m) made once before the first night and reused from the run
directory's cache, ``safety.max_hold_s = 120`` (a device gone for the night aborts
after two minutes of hold instead of ten) and ``[sim] scenario = "tonight.toml"``,
a file each night rewrites.

Each night draws one fault from a seeded RNG:

* ``clean``: nothing happens;
* ``unplug``: a device vanishes mid-run (``driver_unplug`` of a random role at a random
  mission time; back after 10-100 s, or gone for the night), or the battery empties
  (every device gone);
* ``corrupt_journal``: before the night, one random line of ``journal.jsonl`` is
  overwritten (garbage bytes, or the line cut short);
* ``corrupt_state``: before the night, ``state.json`` is cut short, garbled or replaced
  by a JSON value that is not a state;
* ``sigterm`` / ``sigkill``: the signal goes to the ``uvc`` process at a random wall
  moment of the night (uniform between 0.2 s and the median length of the nights so far);
* ``startup_fail``: the night cannot start: an unreadable lamp-hours counter (exit 3)
  or a device unplugged before it is opened (exit 5); after the night the operator
  fixes what the message names (the counter is restored, the device plugged back).

After each night it checks, from the exit code, ``cron.log``, ``run.log`` and the
journal:

* ``code``: the exit code is one of the README's exit-code table (137 only after a
  SIGKILL the bench sent);
* ``remedy``: a non-zero code comes with a one-line message that says what to do (a
  refusal names a ``uvc run`` command or a config key, a bad input or driver names the
  file or device, a partial or aborted night says why, an interrupted one names the
  command that resumes it); no traceback ever;
* ``next``: the next night is not refused, does not fail internally and does not hang
  (a final clean night is run after the last one to check the last);
* ``lamp``: the lamp was never on during a hazard: no ``lamp_on`` and no dwell
  credited inside an interruption, or between a device vanishing and its return; the
  lamp goes off within ``--hazard-s`` of mission time of the fault; every ``lamp_on``
  comes after this night's arming (``confirmed``, ``armed``); the journal ends with the
  lamp off (unless SIGKILLed);
* ``dose``: no dose is credited twice: per stop, no credited dwell above the plan's,
  credits never decrease within a run session, and a resumed session starts from no
  more than the journal, the damaged copy it set aside or the state file the night found
  (written after the journal line, it can hold a credit whose line was then damaged) had
  credited;
* ``log``: ``cron.log`` and ``run.log`` grew by at most ``--max-log-kb`` this night.

It prints one row per fault kind (nights, exit codes, nights that set a damaged file
aside (a torn last line included), nights that resumed an interrupted run, nights after
which the next night resumed, failed checks, worst wall time and log volume), the worst
figures, and every failure; it exits 1 when a check failed.

    python benchmarks/bench_soak.py [--nights 200] [--seed 13] [--faults K,K,...] [--work DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import getpass
import json
import os
import random
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mission.cmd_schedule import Schedule

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

FIXTURE = REPO / "sim_fixtures" / "missions" / "test_room.toml"
ROOM = REPO / "sim_fixtures" / "maps" / "test_room.geojson"
CRON_EXPR = "0 2 * * *"
SCENARIO = "tonight.toml"
ROLES = ("drive", "lamp", "safety", "battery", "beacon")
FAULTS = ("clean", "unplug", "corrupt_journal", "corrupt_state", "sigterm", "sigkill", "startup_fail")
WEIGHTS = (2, 2, 1, 1, 2, 2, 1)
CHECKS = ("code", "remedy", "next", "lamp", "dose", "log")
#: events after which the journal's lamp is off
LAMP_OFF_EVENTS = ("lamp_off", "lamp_lost", "lamp_max_on_time")
NIGHT_TIMEOUT_S = 600.0


# ------------------------------------------------------------------ the room and the cron line
def make_mission(work: Path) -> Path:
    """The test room mission copied into ``work`` (see the module docstring)."""
    work.mkdir(parents=True, exist_ok=True)
    shutil.copy(ROOM, work / ROOM.name)
    text = FIXTURE.read_text(encoding="utf-8")
    edits = (
        (r'polygon = "\.\./maps/test_room\.geojson"', f'polygon = "{ROOM.name}"'),
        (r'run_dir = "[^"]*"', 'run_dir = "runs/{name}"'),
        (r"(?m)^eps_m = .*$", "eps_m = 1.5"),
        (r"(?m)^room_eps_m = .*$", "room_eps_m = 0.25"),
        (r"(?m)^audit_spacing_m = .*$", "audit_spacing_m = 0.1"),
        (r"(?m)^unattended = .*$", "unattended = true"),
        (r"(?m)^unattended_resume = .*$", 'unattended_resume = "resume"'),
        (r"(?m)^max_hold_s = .*$", "max_hold_s = 120.0"),
    )
    for pattern, new in edits:
        text, n = re.subn(pattern, new, text)
        if n != 1:
            raise SystemExit(f"bench_soak: {FIXTURE}: expected one match of {pattern!r}, found {n}")
    text += f'\n[sim]\nscenario = "{SCENARIO}"\n'
    # the robot's lock in the work folder: another soak or test run on this machine (same
    # robot id) must not make a night busy
    if re.search(r"(?m)^\[robot\]", text):
        raise SystemExit(f"bench_soak: {FIXTURE}: has a [robot] table; the bench sets its own")
    text += '\n[robot]\nlock_dir = "locks"\n'
    path = work / FIXTURE.name
    path.write_text(text, encoding="utf-8")
    (work / SCENARIO).write_text("", encoding="utf-8")
    return path


def plan_once(mission: Path) -> Path:
    """Plan the mission into its run directory's cache (every night reuses it)."""
    from mission.config import load_config
    from mission.plan import prepare_plan

    cfg = load_config(mission)
    prepare_plan(cfg, cfg.run_dir, log_note=lambda _text: None)
    return cfg.run_dir / "plan" / "plan.json"


def cron_schedule(mission: Path, uvc: str | None = None) -> Schedule:
    """What ``uvc schedule MISSION --cron ... --dry-run`` installs. Without ``uvc``, the
    ``uvc`` it runs is this source tree under this interpreter (``uvc schedule``'s own
    fallback when no ``uvc`` is on ``PATH``), so the soak tests this checkout."""
    from mission.cmd_schedule import Invocation, build_schedule

    schedule = build_schedule(mission, CRON_EXPR, uvc, dry_run=True)
    if uvc is None:
        schedule = dataclasses.replace(schedule, invocation=Invocation([sys.executable, "-m", "mission"], REPO))
    return schedule


def cron_environment(home: Path) -> dict[str, str]:
    """The environment cron gives a job (Debian cron: these and nothing else)."""
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = str(os.getuid())
    return {"HOME": str(home), "LOGNAME": user, "USER": user, "PATH": "/usr/bin:/bin", "SHELL": "/bin/sh"}


def _descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat[stat.rindex(")") + 2:].split()[1])
        children.setdefault(ppid, []).append(int(entry))
    out: list[int] = []
    todo = [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def uvc_process(shell_pid: int, schedule: Schedule) -> int | None:
    """The ``uvc run`` process the cron line started (not ``sh``, not ``flock``)."""
    head = [*schedule.invocation.argv, "run"]
    for pid in _descendants(shell_pid):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        if argv[: len(head)] == head:
            return pid
    return None


@dataclass
class NightRun:
    code: int | None  # None: it hung and was killed
    wall_s: float
    signal_at_s: float | None  # when the bench's signal was sent (None: not sent)


class _Credits:
    """Whether the run directory's journal shows a dwell credited since this was made
    (the journal may be replaced at the start: archived, or rewritten after damage)."""

    def __init__(self, journal: Path) -> None:
        self.path = journal
        self.ident, self.offset = self._stat()

    def _stat(self) -> tuple[tuple[int, int] | None, int]:
        try:
            st = self.path.stat()
        except OSError:
            return None, 0
        return (st.st_dev, st.st_ino), st.st_size

    def __call__(self) -> bool:
        ident, size = self._stat()
        if ident is None:
            return False
        if ident != self.ident or size < self.offset:
            self.ident, self.offset = ident, 0
        with self.path.open("rb") as fh:
            fh.seek(self.offset)
            data = fh.read()
        if b'"event":"credit"' in data:
            return True
        self.offset += max(0, data.rfind(b"\n") + 1)
        return False


def run_night(schedule: Schedule, home: Path, *, signal_after_s: tuple[int, float | None] | None = None,
              timeout_s: float = NIGHT_TIMEOUT_S) -> NightRun:
    """Run the cron line once; ``signal_after_s`` = (signal, delay): send it to the uvc
    process that many wall seconds after the start (if the night still runs); a delay
    of None: as soon as the night has credited dwell (mid-dwell)."""
    home.mkdir(parents=True, exist_ok=True)
    credited = _Credits(schedule.run_dir / "journal.jsonl")
    t0 = time.monotonic()
    proc = subprocess.Popen(["/bin/sh", "-c", schedule.shell_command()], cwd=home, env=cron_environment(home),
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    sent: float | None = None
    try:
        if signal_after_s is not None:
            signum, delay = signal_after_s
            while proc.poll() is None and (not credited() if delay is None else time.monotonic() - t0 < delay):
                time.sleep(0.005)
            pid = None
            while proc.poll() is None and pid is None:
                pid = uvc_process(proc.pid, schedule)
                if pid is None:
                    time.sleep(0.005)
            if pid is not None and proc.poll() is None:
                try:
                    os.kill(pid, signum)
                    sent = time.monotonic() - t0
                except ProcessLookupError:
                    pass
        try:
            code: int | None = proc.wait(timeout=max(1.0, timeout_s - (time.monotonic() - t0)))
        except subprocess.TimeoutExpired:
            code = None
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    if code is not None and code < 0:  # the shell itself killed (never by the bench)
        code = 128 - code
    return NightRun(code=code, wall_s=time.monotonic() - t0, signal_at_s=sent)


# ------------------------------------------------------------------ faults
@dataclass
class Fault:
    kind: str
    detail: str
    scenario: str = ""
    signal_after_s: tuple[int, float | None] | None = None
    undo: Callable[[], None] | None = None  # what the operator does after the night


def _scenario(*events: dict[str, Any]) -> str:
    out = []
    for ev in events:
        out.append("[[event]]")
        out += [f"{k} = {json.dumps(v)}" for k, v in ev.items()]
    return "\n".join(out) + "\n"


def draw_fault(kind: str, rng: random.Random, run_dir: Path, night_wall_s: float) -> Fault:
    """The fault of one night. ``kind`` is one of :data:`FAULTS`, optionally narrowed:
    ``unplug:ROLE`` (that device), ``sigterm:dwell`` / ``sigkill:dwell`` (the signal
    once the night has credited dwell, instead of at a random wall moment)."""
    kind, _, arg = kind.partition(":")
    if kind == "clean":
        return Fault(kind, "nothing happens")
    if kind == "unplug":
        at_s = round(rng.uniform(1.0, 4000.0), 1)
        if not arg and rng.random() < 1 / 6:
            return Fault(kind, f"battery empty at {at_s:g} s (every device gone)",
                         _scenario({"at_s": at_s, "kind": "battery_set", "fraction": 0.0}))
        role = arg or rng.choice(ROLES)
        if role not in ROLES:
            raise ValueError(f"unplug:{role}: not a role ({', '.join(ROLES)})")
        if rng.random() < 0.25:
            return Fault(kind, f"{role} unplugged at {at_s:g} s for the night",
                         _scenario({"at_s": at_s, "kind": "driver_unplug", "role": role}))
        back_s = round(rng.uniform(10.0, 100.0), 1)
        return Fault(kind, f"{role} unplugged at {at_s:g} s for {back_s:g} s",
                     _scenario({"at_s": at_s, "kind": "driver_unplug", "role": role, "duration_s": back_s}))
    if kind == "corrupt_journal":
        path = run_dir / "journal.jsonl"
        if not path.exists():
            return Fault(kind, "no journal to damage")
        lines = path.read_bytes().split(b"\n")
        if lines and lines[-1] == b"":
            lines.pop()
        if not lines:
            return Fault(kind, "no journal to damage")
        k = rng.randrange(len(lines))
        if rng.random() < 0.5 and len(lines[k]) > 2:
            lines[k] = lines[k][: rng.randrange(1, len(lines[k]))]
            how = "cut short"
        else:
            lines[k] = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))).replace(b"\n", b"?")
            how = "garbled"
        path.write_bytes(b"\n".join(lines) + b"\n")
        return Fault(kind, f"line {k + 1} of {len(lines)} {how}")
    if kind == "corrupt_state":
        path = run_dir / "state.json"
        if not path.exists():
            return Fault(kind, "no state file to damage")
        data = path.read_bytes()
        how = rng.choice(("cut", "garbled", "not a state"))
        if how == "cut":
            data = data[: rng.randrange(len(data))]
        elif how == "garbled":
            k = rng.randrange(len(data))
            data = data[:k] + bytes(rng.randrange(256) for _ in range(16)) + data[k + 16:]
        else:
            data = json.dumps(rng.choice(([], {"stops": 3}, {"run_id": 7, "stops": [{"x": "?"}]}))).encode()
        path.write_bytes(data)
        return Fault(kind, f"state.json {how}")
    if kind in ("sigterm", "sigkill"):
        signum = signal.SIGTERM if kind == "sigterm" else signal.SIGKILL
        if arg not in ("", "dwell"):
            raise ValueError(f"{kind}:{arg}: expected {kind} or {kind}:dwell")
        if arg == "dwell" or rng.random() < 1 / 3:
            return Fault(kind, f"{signum.name} once dwell is credited", signal_after_s=(signum, None))
        delay = round(rng.uniform(0.2, max(0.5, night_wall_s)), 2)
        return Fault(kind, f"{signum.name} after {delay:g} s", signal_after_s=(signum, delay))
    if kind == "startup_fail":
        if rng.random() < 0.5:
            counter = run_dir / "lamp_hours.sim.json"
            saved = counter.read_bytes() if counter.exists() else None
            counter.parent.mkdir(parents=True, exist_ok=True)
            counter.write_bytes(b'{"lamp_hours": ' + bytes(rng.randrange(33, 127) for _ in range(5)))

            def restore() -> None:
                if saved is None:
                    counter.unlink(missing_ok=True)
                else:
                    counter.write_bytes(saved)

            return Fault(kind, "lamp-hours counter unreadable", undo=restore)
        role = rng.choice(ROLES)
        return Fault(kind, f"{role} unplugged before it is opened",
                     _scenario({"at_s": 0.0, "kind": "driver_unplug", "role": role}))
    raise ValueError(f"unknown fault kind {kind!r}")


# ------------------------------------------------------------------ what the files say
def documented_codes(readme: Path = REPO / "README.md") -> set[int]:
    """The exit codes of the README's table."""
    text = readme.read_text(encoding="utf-8")
    table = text[text.index("## Exit codes"):]
    table = table[: table.index("\n## ", 3)]
    return {int(m) for m in re.findall(r"(?m)^\| (\d+) \|", table)}


def read_lines(path: Path) -> list[dict[str, Any]]:
    """The JSON lines of a journal that parse (damaged ones left out)."""
    out: list[dict[str, Any]] = []
    try:
        raw = path.read_bytes().decode("utf-8", errors="replace")
    except OSError:
        return out
    for text in raw.split("\n"):
        try:
            line = json.loads(text)
        except ValueError:
            continue
        if isinstance(line, dict):
            out.append(line)
    return out


def _grew(path: Path, size0: int) -> bytes:
    try:
        with path.open("rb") as fh:
            fh.seek(size0 if path.stat().st_size >= size0 else 0)
            return fh.read()
    except OSError:
        return b""


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


def check_remedy(code: int, text: str, *, signalled: str | None, started: bool = True) -> str | None:
    """Whether the night's output says what to do after ``code`` (None: it does);
    ``started``: the night journalled a run start (an interrupt before it owes nothing:
    its one ``uvc: interrupted by`` line is all there is to say)."""
    if "Traceback" in text:
        return "a traceback in the output"
    lines = [t for t in text.splitlines() if t.strip()]
    uvc = [t for t in lines if t.startswith("uvc: ")]
    if code == 0:
        return None
    if code == 137 and signalled == "SIGKILL":
        return None  # nothing can speak after a SIGKILL; the next night's check covers it
    if code == 12:
        refused = [t for t in uvc if t.startswith("uvc: refused: ")]
        if not refused:
            return "exit 12 without a 'uvc: refused:' line"
        if not any("`uvc run " in t or "safety." in t or "schedule." in t for t in refused):
            return f"the refusal names no command or key: {refused[-1][:200]}"
        return None
    if code == 75:
        if any("busy" in t.lower() or "lock" in t.lower() for t in uvc):
            return None
        return "exit 75 with no word of the lock"
    if code in (3, 4, 5):
        errors = [t for t in uvc if t.startswith("uvc: error: ")]
        if len(errors) != 1:
            return f"exit {code} with {len(errors)} 'uvc: error:' lines"
        if not re.search(r"/|\b(drive|lamp|safety|battery|beacon)\b", errors[0]):
            return f"the error names no file or device: {errors[0][:200]}"
        return None
    if code in (10, 11):
        outcome = [t for t in lines if t.startswith("outcome: ")]
        if not outcome or not re.match(r"outcome: (partial|aborted)\b[^:]*: \S", outcome[-1]):
            return f"exit {code} without an outcome that says why: {outcome[-1:] or 'none'}"
        return None
    if code == 130:
        said = [t for t in lines if t.startswith("outcome: interrupted")]
        if not said and not started:
            return None if any(t.startswith("uvc: interrupted by SIG") for t in uvc) else (
                "exit 130 before the run started without a 'uvc: interrupted by' line")
        if not said:
            return "exit 130 without an 'outcome: interrupted' line"
        return None if "`uvc run " in said[-1] else f"the interruption names no command: {said[-1][:200]}"
    return f"exit {code}: no remedy expected for an undocumented code"


def _stop_plan(lines: list[dict[str, Any]]) -> dict[int, float]:
    planned: dict[int, float] = {}
    for line in lines:
        if line.get("event") == "journal_opened":
            for k, s in enumerate(line.get("state", {}).get("stops", [])):
                planned[k] = float(s["planned_s"])
        elif line.get("event") == "compensation_planned":
            base = len(planned)
            for k, s in enumerate(line.get("stops", [])):
                planned.setdefault(base + k, float(s["planned_s"]))
    return planned


def state_before(run_dir: Path) -> dict[str, Any] | None:
    """``state.json`` as the night finds it, when it reads as a state (the runner writes it
    atomically after the journal line, so it can hold a credit whose journal line a fault
    damaged); None otherwise."""
    try:
        doc = json.loads((run_dir / "state.json").read_bytes())
        stops = [float(s["delivered_s"]) for s in doc["stops"]]
        return {"run_id": doc["run_id"], "stops": [{"delivered_s": d} for d in stops]}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def check_dose(run_dir: Path, states: Sequence[dict[str, Any]] = ()) -> tuple[str | None, float]:
    """No dose credited twice in the run directory's current run (see the module
    docstring); returns (failure or None, the largest credited dwell above a stop's plan).
    ``states``: the state files each night found before it started (:func:`state_before`),
    records of credit as durable as the journal's."""
    lines = read_lines(run_dir / "journal.jsonl")
    if not lines:
        return None, 0.0
    planned = _stop_plan(lines)
    run_ids = {line["state"].get("run_id") for line in lines
               if line.get("event") == "journal_opened" and isinstance(line.get("state"), dict)}
    # what the damaged copies of this run (set aside, not replayed) had credited
    damaged_max: dict[int, float] = {}
    for copy in run_dir.glob("journal.jsonl.damaged-*"):
        copied = read_lines(copy)
        if not any(line.get("event") == "journal_opened" and line.get("state", {}).get("run_id") in run_ids
                   for line in copied):
            continue
        for line in copied:
            if line.get("event") in ("credit", "stop_done") and isinstance(line.get("stop"), int):
                damaged_max[line["stop"]] = max(damaged_max.get(line["stop"], 0.0), float(line["delivered_s"]))
    docs: list[Any] = list(states)
    for copy in run_dir.glob("state.json.damaged-*"):
        try:
            docs.append(json.loads(copy.read_bytes()))
        except ValueError:
            continue
    for doc in docs:
        try:
            if doc["run_id"] not in run_ids:
                continue
            for k, s in enumerate(doc["stops"]):
                damaged_max[k] = max(damaged_max.get(k, 0.0), float(s["delivered_s"]))
        except (KeyError, TypeError, AttributeError, ValueError):
            continue
    worst = 0.0
    seen: dict[int, float] = {}  # the largest credit the journal shows so far, per stop
    session: dict[int, float] = {}
    for line in lines:
        event = line.get("event")
        if event == "journal_opened":
            session = {}
            for k, s in enumerate(line.get("state", {}).get("stops", [])):
                base = float(s["delivered_s"])
                known = max(seen.get(k, 0.0), damaged_max.get(k, 0.0))
                if base > known + 1e-6:
                    return (f"seq {line.get('seq')}: stop {k} resumed from {base:.3f} s credited, more than"
                            f" the {known:.3f} s the journal had credited"), worst
                session[k] = base
                seen[k] = max(seen.get(k, 0.0), base)
        elif event in ("credit", "stop_done") and isinstance(line.get("stop"), int):
            k = line["stop"]
            value = float(line["delivered_s"])
            if value < session.get(k, 0.0) - 1e-6:
                return f"seq {line.get('seq')}: stop {k}'s credit went down ({session[k]:.3f} -> {value:.3f} s)", worst
            session[k] = value
            seen[k] = max(seen.get(k, 0.0), value)
            if k in planned:
                worst = max(worst, value - planned[k])
                if value > planned[k] + 1e-6:
                    why = f"seq {line.get('seq')}: stop {k} credited {value:.3f} s of {planned[k]:.3f} s planned"
                    return why, worst
    return None, worst


def check_lamp(lines: list[dict[str, Any]], *, killed: bool, hazard_s: float) -> str | None:
    """The lamp and the hazards in one night's journal lines (see the module docstring)."""
    on = False
    armed = confirmed = False
    hold_since: float | None = None  # an open interruption (a hazard the tree saw)
    gone_since: float | None = None  # a device vanished (sim_event) and is not back
    gone_what = ""
    last_credit: dict[int, float] = {}
    for line in lines:
        event = line.get("event")
        t = line.get("t_s")
        seq = line.get("seq")
        if t is not None and on:  # before this line's event: was the lamp on too long into a hazard?
            for since, what in ((hold_since, "an interruption"), (gone_since, gone_what)):
                if since is not None and float(t) > since + hazard_s:
                    return f"seq {seq}: the lamp still on at {t} s, {what} since {since} s"
        if event == "journal_opened":
            # a new session (a resume): the world and the clock start again
            on = armed = confirmed = False
            hold_since = gone_since = None
            last_credit = {k: float(s["delivered_s"]) for k, s in enumerate(line.get("state", {}).get("stops", []))}
        elif event == "confirmed":
            confirmed = True
        elif event == "armed":
            armed = True
        elif event == "lamp_on":
            if not (confirmed and armed):
                return f"seq {seq}: lamp on at {t} s without this session's arming (confirmed, armed)"
            if hold_since is not None:
                return f"seq {seq}: lamp on at {t} s during an interruption (since {hold_since} s)"
            if gone_since is not None:
                return f"seq {seq}: lamp on at {t} s while {gone_what} (since {gone_since} s)"
            on, armed, confirmed = True, False, False
        elif event in LAMP_OFF_EVENTS:
            on = False
        elif event == "interrupted":
            hold_since = float(t) if t is not None else 0.0
        elif event == "interruption_cleared":
            hold_since = None
        elif event == "sim_event":
            kind = line.get("kind")
            if kind in ("driver_unplug", "driver_silent", "power_lost"):
                gone_since = float(t) if t is not None else 0.0
                gone_what = f"{kind}: {line.get('detail')}"
            elif kind in ("driver_restored", "power_restored"):
                gone_since = None
        elif event in ("credit", "stop_done") and isinstance(line.get("stop"), int):
            k, value = line["stop"], float(line["delivered_s"])
            grew = value > last_credit.get(k, 0.0) + 1e-9
            last_credit[k] = value
            if grew and event == "credit" and t is not None:
                for since, what in ((hold_since, "an interruption"), (gone_since, gone_what)):
                    if since is not None and float(t) > since + hazard_s:
                        return f"seq {seq}: dwell credited at {t} s during {what} (since {since} s)"
    if on and not killed:
        return "the journal ends with the lamp on"
    return None


# ------------------------------------------------------------------ the soak
@dataclass
class Night:
    n: int
    kind: str
    detail: str
    code: int | None
    wall_s: float
    signal_at_s: float | None
    log_bytes: int
    message: str
    resumed: bool  # this night resumed an interrupted run
    repaired: bool  # this night set a damaged file aside (a torn last line included)
    rebuilt: bool  # this night archived a run stopped after it finished (its report rebuilt)
    failures: dict[str, str] = field(default_factory=dict)
    over_credit_s: float = 0.0


@dataclass
class Soak:
    nights: list[Night]
    probe: Night | None  # the clean night after the last
    wall_s: float
    work: Path

    @property
    def failures(self) -> list[tuple[Night, str, str]]:
        out = [(n, c, text) for n in self.nights for c, text in n.failures.items()]
        if self.probe is not None:
            out += [(self.probe, c, text) for c, text in self.probe.failures.items()]
        return out


def _message(text: str) -> str:
    lines = [t for t in text.splitlines() if t.startswith(("outcome: ", "uvc: "))]
    return lines[-1][:300] if lines else ""


def one_night(n: int, kind: str, schedule: Schedule, home: Path, rng: random.Random, *, night_wall_s: float,
              documented: set[int], max_log_bytes: int, hazard_s: float,
              states: list[dict[str, Any]] | None = None) -> Night:
    """One night; ``states`` collects the state file each night found (see :func:`check_dose`)."""
    from mission.cmd_schedule import CRON_LOG

    run_dir = schedule.run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    states = [] if states is None else states
    found = state_before(run_dir)
    if found is not None:
        states.append(found)
    fault = draw_fault(kind, rng, run_dir, night_wall_s)
    (schedule.mission_file.parent / SCENARIO).write_text(fault.scenario, encoding="utf-8")
    cron_log, run_log = run_dir / CRON_LOG, run_dir / "run.log"
    sizes = (_size(cron_log), _size(run_log))
    damaged0 = len(list(run_dir.glob("*.damaged-*")))
    wall0 = time.time()
    result = run_night(schedule, home, signal_after_s=fault.signal_after_s)
    if fault.undo is not None:
        fault.undo()
    out = _grew(cron_log, sizes[0]).decode("utf-8", errors="replace")
    log_bytes = len(out.encode()) + len(_grew(run_log, sizes[1]))
    signalled = None
    if fault.signal_after_s is not None and result.signal_at_s is not None:
        signalled = signal.Signals(fault.signal_after_s[0]).name
    lines = [line for line in read_lines(run_dir / "journal.jsonl") if float(line.get("wall", 0.0)) >= wall0 - 1e-3]
    resumed = any(line.get("event") == "run_started" and line.get("resume") for line in lines)
    repaired = len(list(run_dir.glob("*.damaged-*"))) > damaged0
    rebuilt = "but was stopped before its journal was closed" in out
    night = Night(n=n, kind=fault.kind, detail=fault.detail + ("" if fault.signal_after_s is None or signalled else
                                                         " (the night ended first)"),
                  code=result.code, wall_s=result.wall_s, signal_at_s=result.signal_at_s, log_bytes=log_bytes,
                  message=_message(out), resumed=resumed, repaired=repaired,
                  rebuilt=rebuilt)
    code = result.code
    if code is None:
        night.failures["code"] = f"hung: killed after {NIGHT_TIMEOUT_S:.0f} s"
    elif not (code in documented or (code == 137 and signalled == "SIGKILL")):
        night.failures["code"] = f"exit {code} is not in the README's exit-code table" + (
            f" ({signalled} at {result.signal_at_s:.2f} s)" if signalled else "")
    elif code == 1:
        night.failures["code"] = f"internal error: {night.message}"
    if code is not None and "code" not in night.failures:
        started = any(line.get("event") == "run_started" for line in lines)
        why = check_remedy(code, out, signalled=signalled, started=started)
        if why is not None:
            night.failures["remedy"] = why
    why = check_lamp(lines, killed=signalled == "SIGKILL", hazard_s=hazard_s)
    if why is not None:
        night.failures["lamp"] = why
    why, night.over_credit_s = check_dose(run_dir, states)
    if why is not None:
        night.failures["dose"] = why
    if log_bytes > max_log_bytes:
        night.failures["log"] = f"{log_bytes / 1024:.0f} KiB of logs (bound {max_log_bytes / 1024:.0f} KiB)"
    return night


def _blocked(night: Night) -> str | None:
    """Why ``night`` shows the schedule stopped (None: it did not)."""
    if night.code is None:
        return "hung"
    if night.code in (1, 12, 75):
        return f"exit {night.code}: {night.message}"
    return None


def soak(work: Path, nights: int, seed: int, *, faults: Sequence[str] | None = None, max_log_kb: float = 512.0,
         hazard_s: float = 0.5, uvc: str | None = None, progress: Callable[[Night], None] | None = None) -> Soak:
    """Run ``nights`` nights (``faults``: the kinds in order, else drawn from the seeded RNG)."""
    t0 = time.monotonic()
    mission = make_mission(work)
    plan_once(mission)
    schedule = cron_schedule(mission, uvc)
    home = work / "home"
    rng = random.Random(seed)
    documented = documented_codes()
    states: list[dict[str, Any]] = []
    walls: list[float] = []
    done: list[Night] = []
    kinds = list(faults) if faults is not None else rng.choices(FAULTS, weights=WEIGHTS, k=nights)
    for n, kind in enumerate(kinds, start=1):
        est = statistics.median(walls) if walls else 8.0
        night = one_night(n, kind, schedule, home, rng, night_wall_s=est, documented=documented,
                          max_log_bytes=int(max_log_kb * 1024), hazard_s=hazard_s, states=states)
        if done:
            why = _blocked(night)
            if why is not None:
                done[-1].failures["next"] = f"the next night: {why}"
        if night.signal_at_s is None and night.code in (0, 10, 11):
            walls.append(night.wall_s)
        done.append(night)
        if progress is not None:
            progress(night)
    probe = None
    if done:
        probe = one_night(len(done) + 1, "clean", schedule, home, rng, night_wall_s=8.0, documented=documented,
                          max_log_bytes=int(max_log_kb * 1024), hazard_s=hazard_s, states=states)
        why = _blocked(probe)
        if why is not None:
            done[-1].failures["next"] = f"the next night: {why}"
    return Soak(nights=done, probe=probe, wall_s=time.monotonic() - t0, work=work)


# ------------------------------------------------------------------ the table
def table(result: Soak) -> str:
    rows: list[tuple[str, ...]] = [
        ("fault", "nights", "exit codes", "repaired", "resumed", "next resumed", *CHECKS,
         "worst wall s", "worst log KiB")
    ]
    by_kind: dict[str, list[Night]] = {}
    for night in result.nights:
        by_kind.setdefault(night.kind, []).append(night)
    nights = result.nights

    def row(name: str, group: list[Night]) -> tuple[str, ...]:
        codes = Counter("hung" if n.code is None else str(n.code) for n in group)
        nxt = sum(1 for n in group if n.n < len(nights) and nights[n.n].resumed)
        fails = [str(sum(1 for n in group if c in n.failures)) for c in CHECKS]
        return (name, str(len(group)), " ".join(f"{c}x{k}" for c, k in sorted(codes.items(), key=lambda x: x[0])),
                str(sum(n.repaired for n in group)), str(sum(n.resumed for n in group)), str(nxt), *fails,
                f"{max(n.wall_s for n in group):.1f}",
                f"{max(n.log_bytes for n in group) / 1024:.0f}")

    for kind in FAULTS:
        if kind in by_kind:
            rows.append(row(kind, by_kind[kind]))
    if nights:
        rows.append(row("all", nights))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    text = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    text.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(text)


def worst(result: Soak) -> str:
    nights = result.nights
    if not nights:
        return "no nights"
    longest = max(nights, key=lambda n: n.wall_s)
    loudest = max(nights, key=lambda n: n.log_bytes)
    streak = best = 0
    for n in nights:
        streak = streak + 1 if _blocked(n) else 0
        best = max(best, streak)
    over = max(n.over_credit_s for n in nights)
    logs = sorted(n.log_bytes for n in nights)
    lines = [
        (f"nights: {len(nights)} in {result.wall_s:.0f} s wall; final clean night:"
         f" {'exit ' + str(result.probe.code) if result.probe else 'not run'}"),
        f"longest night: {longest.wall_s:.1f} s (night {longest.n}, {longest.kind}: {longest.detail})",
        (f"log volume per night: median {statistics.median(logs) / 1024:.0f} KiB, largest"
         f" {loudest.log_bytes / 1024:.0f} KiB (night {loudest.n}, {loudest.kind}: {loudest.detail})"),
        f"longest run of nights refused, failed or busy: {best}",
        f"largest credited dwell above a stop's plan: {over:.6f} s",
        f"nights resumed under the unattended policy: {sum(n.resumed for n in nights)}",
        (f"nights after a run stopped once it had finished (archived, report rebuilt):"
         f" {sum(n.rebuilt for n in nights)}"),
        f"failed checks: {len(result.failures)}",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--nights", type=int, default=200)
    parser.add_argument("--seed", type=int, default=13)
    parser.add_argument("--faults", help=f"comma-separated kinds in order, instead of random ({', '.join(FAULTS)})")
    parser.add_argument("--work", type=Path, help="work folder (default: a temporary one, removed)")
    parser.add_argument("--max-log-kb", type=float, default=512.0, help="log volume bound per night (KiB)")
    parser.add_argument("--hazard-s", type=float, default=0.5,
                        help="mission seconds within which the lamp must be off after a device vanishes")
    parser.add_argument("--uvc", help="the uvc executable the cron line runs (default: this source tree)")
    parser.add_argument("-v", "--verbose", action="store_true", help="print each night")
    args = parser.parse_args(argv)
    faults = None
    if args.faults:
        faults = [f.strip() for f in args.faults.split(",") if f.strip()]
        bad = [f for f in faults if f.partition(":")[0] not in FAULTS]
        if bad:
            parser.error(f"unknown fault kind(s) {', '.join(bad)} (one of {', '.join(FAULTS)})")
    # a SIGTERM ends the bench through its finally blocks (the night running is killed)
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    tmp = None
    work = args.work
    if work is None:
        tmp = tempfile.mkdtemp(prefix="bench_soak-")
        work = Path(tmp)

    def show(night: Night) -> None:
        if args.verbose:
            bad = "; ".join(f"{c}: {t}" for c, t in night.failures.items())
            print(f"night {night.n:3d} {night.kind:15s} exit {night.code} {night.wall_s:5.1f} s"
                  f" {night.log_bytes / 1024:7.0f} KiB  {night.detail}{'  FAIL ' + bad if bad else ''}", flush=True)

    try:
        result = soak(work, args.nights, args.seed, faults=faults, max_log_kb=args.max_log_kb,
                      hazard_s=args.hazard_s, uvc=args.uvc, progress=show)
        print(table(result))
        print()
        print(worst(result))
        for night, check, text in result.failures[:40]:
            print(f"  night {night.n} ({night.kind}: {night.detail}): {check}: {text}")
        if len(result.failures) > 40:
            print(f"  ... and {len(result.failures) - 40} more")
        return 1 if result.failures else 0
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
