"""``uvc schedule``: cron parsing, the crontab line run for real, --install through a fake
``crontab`` on PATH, systemd units checked by systemd-analyze."""

from __future__ import annotations

import argparse
import fcntl
import importlib.util
import os
import re
import shutil
import stat
import subprocess
import sys
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path

import pytest

from mission import cli
from mission.cmd_schedule import (
    CRON_LOCK,
    CRON_LOG,
    build_schedule,
    register,
    replace_block,
    resolve_uvc,
    systemd_quote,
    unit_name,
)
from mission.cron import CronExpr, parse_cron
from mission.errors import ConfigError
from mission.exitcodes import ExitCode

from .conftest import MAPS, REPO

FAKE_CRONTAB = """#!/bin/sh
PATH=/usr/bin:/bin
f="$FAKE_CRONTAB_FILE"
case "$1" in
  -l) if [ -f "$f" ]; then cat "$f"; else echo "no crontab for $(id -un)" >&2; exit 1; fi ;;
  -) cat > "$f" ;;
  *) echo "fake crontab: bad usage" >&2; exit 2 ;;
esac
"""

BROKEN_CRONTAB = """#!/bin/sh
echo "crontab: your UID isn't in the passwd file. bailing out." >&2
exit 1
"""

FAKE_UVC = """#!/bin/sh
PATH=/usr/bin:/bin
out="$(dirname "$0")/uvc-calls.txt"
{ echo "cwd=$PWD"; for a in "$@"; do echo "arg=$a"; done; } >> "$out"
echo "fake uvc ran"
echo "fake uvc stderr" >&2
exit "${FAKE_UVC_EXIT:-0}"
"""


def executable(path: Path, text: str) -> Path:
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return path


def write_mission(folder: Path, name: str = "hri-lab", schedule: str = "") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "mission.toml"
    path.write_text(
        f'[mission]\nname = "{name}"\n\n[room]\npolygon = "{MAPS / "hri_lab_polygon.geojson"}"\n\n'
        f"[start]\npose = [0.0, -3.0, 0.0]\n{schedule}"
    )
    return path


@pytest.fixture
def bin_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A PATH with a fake uvc, a fake crontab and the real flock/mkdir, nothing else."""
    folder = tmp_path / "bin"
    folder.mkdir()
    executable(folder / "uvc", FAKE_UVC)
    executable(folder / "crontab", FAKE_CRONTAB)
    for tool in ("flock", "mkdir"):
        real = shutil.which(tool)
        assert real is not None, f"{tool} is needed by these tests"
        (folder / tool).symlink_to(real)
    monkeypatch.setenv("PATH", str(folder))
    monkeypatch.setenv("FAKE_CRONTAB_FILE", str(tmp_path / "crontab.txt"))
    return folder


def uvc(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    """Run ``uvc`` (the real cli.main) with only the schedule subcommand registered."""
    monkeypatch.setattr(cli, "SUBCOMMAND_MODULES", ("mission.cmd_schedule",))
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# ------------------------------------------------------------------ cron parsing
def test_parse_sets_names_and_sunday_seven() -> None:
    expr = parse_cron("*/15 1-3 * JAN,mar-May mon-fri")
    assert expr.minutes == {0, 15, 30, 45}
    assert expr.hours == {1, 2, 3}
    assert expr.days == set(range(1, 32))
    assert expr.months == {1, 3, 4, 5}
    assert expr.weekdays == {1, 2, 3, 4, 5}
    assert parse_cron("0 0 * * 7").weekdays == {0}
    assert parse_cron("0 0 * * 5-7").weekdays == {5, 6, 0}
    assert parse_cron("0 0 * * */2").weekdays == {0, 2, 4, 6}
    assert parse_cron("10-50/20 0 1 1 *").minutes == {10, 30, 50}
    assert parse_cron("  0   2 * * *  ").text == "0   2 * * *"


@pytest.mark.parametrize(
    ("expr", "needle"),
    [
        ("60 2 * * *", "--cron minute = '60': 60 is out of range 0-59"),
        ("0 24 * * *", "--cron hour = '24': 24 is out of range 0-23"),
        ("0 2 0 * *", "--cron day-of-month = '0': 0 is out of range 1-31"),
        ("0 2 32 * *", "--cron day-of-month = '32': 32 is out of range 1-31"),
        ("0 2 * 13 *", "--cron month = '13': 13 is out of range 1-12"),
        ("0 2 * * 8", "--cron day-of-week = '8': 8 is out of range 0-7"),
        ("0 2 * smarch *", "--cron month = 'smarch': 'smarch' is not a number or a name (jan,"),
        ("jan 2 * * *", "--cron minute = 'jan': 'jan' is not a number"),
        ("0 2 * * mon-", "--cron day-of-week = 'mon-': '' is not a number"),
        ("*/0 2 * * *", "--cron minute = '*/0': step '0' must be a positive integer"),
        ("*/x 2 * * *", "--cron minute = '*/x': step 'x' must be a positive integer"),
        ("*/90 2 * * *", "--cron minute = '*/90': step 90 does not fit in 0-59"),
        ("0 5-2 * * *", "--cron hour = '5-2': range start 5 is after its end 2"),
        ("1,,2 2 * * *", "--cron minute = '1,,2': empty list item"),
        ("5/10 2 * * *", "--cron minute = '5/10': a step needs a range or '*' (e.g. '5-59/10')"),
        ("0 2 * * fri-mon", "--cron day-of-week = 'fri-mon': range start fri is after its end mon"),
        ("-1 2 * * *", "--cron minute = '-1': '' is not a number"),
        ("0 2 L * *", "--cron day-of-month = 'L': 'L' is not a number"),
        ("0 2 * * 1#2", "--cron day-of-week = '1#2': '1#2' is not a number"),
        ("@daily", "--cron = '@daily': macros are not accepted"),
        ("@reboot", "--cron = '@reboot': macros are not accepted"),
        ("0 2 * *", "--cron = '0 2 * *': expected 5 fields (minute hour day-of-month month day-of-week), got 4"),
        ("0 2 * * * *", "expected 5 fields (minute hour day-of-month month day-of-week), got 6"),
        ("", "expected 5 fields"),
        ("0 2 * * * echo %x", "without '%'"),
        ("0 2 30 2 *", "--cron = '0 2 30 2 *': never fires: no chosen day-of-month exists in the chosen months"),
        ("0 2 31 4,6,9,11 *", "never fires"),
        # both day fields ANDed (day-of-week starts with '*'): never either (accepted before croniter)
        ("0 2 30 2 */2", "--cron = '0 2 30 2 */2': never fires: no chosen day-of-month exists in the chosen months"),
        # croniter accepts these; the cron that runs the line does not
        ("0 2 * * ?", "--cron day-of-week = '?': '?' is not a number"),
        ("H 2 * * *", "--cron minute = 'H': 'H' is not a number"),
        ("0 2 15W * *", "--cron day-of-month = '15W': '15W' is not a number"),
        ("0 2 * * 5L", "--cron day-of-week = '5L': '5L' is not a number"),
        ("0 0 2 * * * 2030", "expected 5 fields (minute hour day-of-month month day-of-week), got 7"),
    ],
)
def test_bad_cron_is_one_line_naming_field_and_value(expr: str, needle: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_cron(expr)
    text = str(info.value)
    assert "\n" not in text
    assert needle in text


def test_bad_cron_through_uvc_exits_3_with_one_line(
    tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    mission = write_mission(tmp_path / "m")
    code, out, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 25 * * *")
    assert code == ExitCode.INPUT and code == 3
    assert out == ""
    assert err == "uvc: error: --cron hour = '25': 25 is out of range 0-23\n"


def test_cron_reads_as_the_cron_that_runs_the_line() -> None:
    """croniter computes the firings, read as Vixie cron / cronie read the line, where
    croniter's own reading differs: an equal range is one value (croniter: the whole
    field), a list holding '*' keeps cron's day rule (croniter: a bare '*')."""
    assert parse_cron("5-5 2 * * *").minutes == {5}
    assert parse_cron("0 2 * * 7-7").weekdays == {0}
    assert parse_cron("0 2 * JAN-JAN *").months == {1}
    # neither day field starts with '*': either day fires, and day-of-month is every day
    every_day = parse_cron("0 2 1-5,* * 1")
    assert not every_day.days_anded and every_day.days == set(range(1, 32))
    assert every_day.next_times(datetime(2026, 12, 14, 3, 0), 3) == [
        datetime(2026, 12, 15, 2, 0), datetime(2026, 12, 16, 2, 0), datetime(2026, 12, 17, 2, 0),
    ]
    with pytest.raises(ConfigError, match=r"write '\*' for '1-5,\*'"):  # other crons read it otherwise
        every_day.to_on_calendar()


def test_feb_29_still_fires() -> None:
    expr = parse_cron("0 12 29 2 *")
    assert expr.next_after(datetime(2026, 3, 1)) == datetime(2028, 2, 29, 12, 0)


def test_day_fields_or_when_both_restricted_and_when_star() -> None:
    friday_13 = parse_cron("0 3 13 * 5")  # the 13th OR any Friday
    assert not friday_13.days_anded
    assert friday_13.matches(datetime(2026, 12, 18, 3, 0))  # a Friday, not the 13th
    assert friday_13.matches(datetime(2026, 12, 13, 3, 0))  # a Sunday, the 13th
    assert not friday_13.matches(datetime(2026, 12, 14, 3, 0))
    odd_mondays = parse_cron("0 2 */2 * 1")  # Vixie/cronie: starts with '*' -> AND
    assert odd_mondays.days_anded
    assert odd_mondays.matches(datetime(2026, 12, 21, 2, 0))  # Monday the 21st
    assert not odd_mondays.matches(datetime(2026, 12, 14, 2, 0))  # Monday the 14th
    assert not odd_mondays.matches(datetime(2026, 12, 15, 2, 0))  # Tuesday the 15th
    assert parse_cron("0 2 * * 1").next_times(datetime(2026, 12, 14, 2, 0), 2) == [
        datetime(2026, 12, 21, 2, 0), datetime(2026, 12, 28, 2, 0),
    ]


# ------------------------------------------------------------------ systemd OnCalendar
@pytest.mark.parametrize(
    ("expr", "calendar"),
    [
        ("0 2 * * *", ["*-*-* 02:00:00"]),
        ("*/15 1-3 * * mon-fri", ["Mon..Fri *-*-* 01..03:00/15:00"]),
        ("5,35 22,23 * * sat,sun", ["Sat,Sun *-*-* 22,23:05,35:00"]),
        ("0 2 * * 0-6", ["*-*-* 02:00:00"]),
        ("30 4 */2 * *", ["*-*-01/2 04:30:00"]),
        ("0 0 1 */3 *", ["*-01/3-01 00:00:00"]),
        ("0 2 1,15 * 1", ["Mon *-*-* 02:00:00", "*-*-01,15 02:00:00"]),
        ("0 */6 * * 1,3,5", ["Mon,Wed,Fri *-*-* 00/6:00:00"]),
        ("0 2 * * 5-7", ["Fri..Sun *-*-* 02:00:00"]),
    ],
)
def test_on_calendar_translation(expr: str, calendar: list[str]) -> None:
    assert parse_cron(expr).to_on_calendar() == calendar


ELAPSE = re.compile(r"(?:Next elapse|Iter\. #\d+): \w{3} (\d{4}-\d\d-\d\d \d\d:\d\d:\d\d)")


def systemd_next(lines: list[str], base: datetime, count: int) -> list[datetime]:
    """The next ``count`` elapses of a timer with these OnCalendar lines, by systemd itself."""
    tool = shutil.which("systemd-analyze", path="/usr/bin:/bin")
    assert tool is not None, "systemd-analyze (Debian package systemd) is needed for this test"
    done = subprocess.run(
        [tool, "calendar", f"--iterations={count}", f"--base-time={base:%Y-%m-%d %H:%M:%S}", *lines],
        capture_output=True, text=True, env={**os.environ, "TZ": "UTC"}, timeout=60, check=True,
    )
    found = sorted({datetime.strptime(m, "%Y-%m-%d %H:%M:%S") for m in ELAPSE.findall(done.stdout)})
    return found[:count]


@pytest.mark.parametrize(
    "expr",
    [
        "0 2 * * *",
        "*/15 1-3 * * mon-fri",
        "0 2 1,15 * 1",
        "0 3 13 * 5",
        "30 4 */2 * *",
        "0 0 1 */3 *",
        "5,35 22-23,0-5 * * 6,0",
        "0 2 * jan-feb sun-mon",
        "10-50/20 */6 1-10 2,8 *",
        "0 12 29 2 *",
        "0 0 * * 7",
        "7 1 1-7 * *",
    ],
)
def test_systemd_fires_exactly_when_cron_does(expr: str) -> None:
    cron = parse_cron(expr)
    base = datetime(2026, 12, 14, 0, 0, 30)
    count = 3 if expr == "0 12 29 2 *" else 40
    assert systemd_next(cron.to_on_calendar(), base, count) == cron.next_times(base, count)


@pytest.mark.parametrize(
    ("expr", "hint"),
    [("0 2 */2 * 1", "write '1-31/2' for '*/2'"), ("0 2 1-31 * 1", "write '*' for '1-31'"),
     ("0 2 15 * 0-6", "write '*' for '0-6'"), ("0 2 1 * */2", "write '0-6/2' for '*/2'")],
)
def test_ambiguous_day_fields_have_no_systemd_translation(expr: str, hint: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_cron(expr).to_on_calendar()
    text = str(info.value)
    assert "\n" not in text and "no clean systemd OnCalendar translation" in text and hint in text


def test_ambiguous_day_fields_via_uvc(
    tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    mission = write_mission(tmp_path / "m")
    code, out, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 2 */2 * 1",
                         "--systemd", str(tmp_path / "units"))
    assert code == ExitCode.INPUT
    assert err.count("\n") == 1 and "no clean systemd OnCalendar translation" in err
    assert not (tmp_path / "units").exists() or not list((tmp_path / "units").iterdir())
    # For cron itself it is only a warning: cron here reads it as Vixie/cronie do.
    code, out, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 2 */2 * 1")
    assert code == 0 and "warning: day-of-month '*/2'" in err and out.count("\n") == 2


# ------------------------------------------------------------------ the crontab line
def cron_command(line: str, expr: str) -> str:
    """What cron hands to /bin/sh for this crontab line."""
    assert line.startswith(expr + " ")
    return line[len(expr) + 1 :].replace("\\%", "%")


def run_like_cron(command: str, home: Path) -> subprocess.CompletedProcess[str]:
    home.mkdir(exist_ok=True)
    return subprocess.run(["/bin/sh", "-c", command], cwd=home, capture_output=True, text=True, timeout=60,
                          env={"PATH": "/usr/bin:/bin", "HOME": str(home), "SHELL": "/bin/sh"})


def test_printed_entry_runs_for_real_under_a_cron_environment(
    tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "my missions %d"  # a blank and a '%' to quote and escape
    mission = write_mission(folder)
    code, out, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 2 * * *")
    assert code == 0
    marker, line = out.splitlines()
    assert marker.startswith(f"# uvc-schedule: {mission} (mission hri-lab;")
    assert "\\%d" in line and "uvc: next runs:" in err
    run_dir = folder / "runs" / "hri-lab"
    assert not run_dir.exists()  # printing has no side effects

    done = run_like_cron(cron_command(line, "0 2 * * *"), tmp_path / "home")
    assert done.returncode == 0, done.stderr
    assert done.stdout == "" and done.stderr == ""  # everything goes to the log
    assert (run_dir / CRON_LOG).read_text() == "fake uvc ran\nfake uvc stderr\n"
    calls = (bin_dir / "uvc-calls.txt").read_text().splitlines()
    assert calls[1:] == ["arg=run", f"arg={mission}", "arg=--headless"]
    assert (run_dir / CRON_LOCK).exists()

    # The run's exit code is cron's; output keeps being appended.
    monkeypatch.setenv("FAKE_UVC_EXIT", "10")
    done = subprocess.run(["/bin/sh", "-c", cron_command(line, "0 2 * * *")], capture_output=True, text=True,
                          timeout=60, env={"PATH": "/usr/bin:/bin", "FAKE_UVC_EXIT": "10"})
    assert done.returncode == 10
    assert (run_dir / CRON_LOG).read_text().count("fake uvc ran") == 2


def test_entry_is_busy_75_while_the_cron_lock_is_held(
    tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    mission = write_mission(tmp_path / "m")
    code, out, _ = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 2 * * *")
    line = out.splitlines()[1]
    run_dir = tmp_path / "m" / "runs" / "hri-lab"
    run_dir.mkdir(parents=True)
    with open(run_dir / CRON_LOCK, "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        done = run_like_cron(cron_command(line, "0 2 * * *"), tmp_path / "home")
    assert done.returncode == ExitCode.BUSY and done.returncode == 75
    assert not (bin_dir / "uvc-calls.txt").exists(), "the run must not start while the lock is held"


def test_uvc_resolution(tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert resolve_uvc(None).argv == [str(bin_dir / "uvc")]
    assert resolve_uvc(str(bin_dir / "uvc")).argv == [str(bin_dir / "uvc")]
    with pytest.raises(ConfigError, match=r"--uvc = '/nonexistent/uvc': not an executable file"):
        resolve_uvc("/nonexistent/uvc")
    plain = tmp_path / "not-executable"
    plain.write_text("")
    with pytest.raises(ConfigError, match="not an executable file"):
        resolve_uvc(str(plain))
    (bin_dir / "uvc").unlink()
    fallback = resolve_uvc(None)
    assert fallback.argv[0] == sys.executable and fallback.cwd == REPO
    if importlib.util.find_spec("mission.__main__") is not None:
        assert fallback.argv[1:] == ["-m", "mission"]
    else:
        assert fallback.argv[1] == "-c" and "from mission.cli import main" in fallback.argv[2]
    # From its folder, with no PYTHONPATH, that interpreter finds this very package.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    found = subprocess.run([sys.executable, "-c", "import mission; print(mission.__file__)"], cwd=fallback.cwd,
                           env=env, capture_output=True, text=True, timeout=60, check=True)
    assert Path(found.stdout.strip()).resolve() == (REPO / "mission" / "__init__.py").resolve()


def test_fallback_entry_cds_into_the_package(
    tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (bin_dir / "uvc").unlink()
    schedule = build_schedule(write_mission(tmp_path / "m"), "0 2 * * *", None)
    assert f"&& cd {REPO} && " in schedule.crontab_line()


def test_missing_mission_and_missing_flock(
    tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = uvc(monkeypatch, capsys, "schedule", str(tmp_path / "nope.toml"), "--cron", "0 2 * * *")
    assert code == ExitCode.INPUT and err == f"uvc: error: {tmp_path / 'nope.toml'}: no such file\n"
    mission = write_mission(tmp_path / "m")
    (bin_dir / "flock").unlink()
    code, _, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 2 * * *")
    assert code == ExitCode.DRIVER and err == "uvc: error: flock not found on PATH (needed by uvc schedule)\n"


def test_line_breaks_in_names_are_refused(
    tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    mission = write_mission(tmp_path / "m", name="a\\nb")  # TOML "a\nb": a real line break
    code, out, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 2 * * *")
    assert code == ExitCode.INPUT and out == ""
    assert err == "uvc: error: mission.name = 'a\\nb': contains a line break, which cron and systemd cannot run\n"


def test_cron_outside_the_mission_window(
    tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    mission = write_mission(tmp_path / "m", schedule='\n[schedule]\nnot_before = "22:00"\nnot_after = "06:00"\n')
    code, out, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 12 * * *")
    assert code == ExitCode.INPUT and out == "" and err.count("\n") == 1
    assert f"--cron = '0 12 * * *': never fires inside the mission's window 22:00..06:00 (crosses midnight), set by" \
        f" [schedule] in {mission}: every run would be refused" in err
    code, out, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 5-7 * * *")
    assert code == 0
    assert "warning: 2 of 3 daily firing times are outside" not in err
    assert ("warning: 1 of 3 daily firing times are outside the mission's window 22:00..06:00 (crosses midnight),"
            " first 07:00; those runs will be refused") in err
    code, _, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 6 * * *")
    assert code == 0 and "warning" not in err  # 06:00 is an allowed minute


# ------------------------------------------------------------------ --install
def test_install_adds_then_replaces_idempotently(
    tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    crontab = tmp_path / "crontab.txt"
    mission = write_mission(tmp_path / "m")
    code, out, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 2 * * *", "--install")
    assert code == 0 and "added an entry" in err
    assert crontab.read_text() == out  # the block, exactly, into an empty crontab

    # Someone else's entries and comments survive; re-installing replaces, never duplicates.
    crontab.write_text("MAILTO=ops@example.org\n# backups\n30 1 * * * /usr/bin/backup\n" + crontab.read_text()
                       + "15 * * * * /usr/bin/other\n")
    for expr in ("0 3 * * *", "0 3 * * *", "*/30 1-4 * * 1-5"):
        code, out, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", expr, "--install")
        assert code == 0 and "replaced the entry" in err
    lines = crontab.read_text().splitlines()
    assert lines[:3] == ["MAILTO=ops@example.org", "# backups", "30 1 * * * /usr/bin/backup"]
    assert "15 * * * * /usr/bin/other" in lines
    assert sum(line.startswith("# uvc-schedule: ") for line in lines) == 1
    assert sum(str(mission) in line and not line.startswith("#") for line in lines) == 1
    assert lines[-1].startswith("*/30 1-4 * * 1-5 ")
    assert crontab.read_text().endswith("\n")

    # Another mission gets an entry of its own.
    other = write_mission(tmp_path / "other", name="kitchen")
    code, _, err = uvc(monkeypatch, capsys, "schedule", str(other), "--cron", "0 4 * * *", "--install")
    assert code == 0 and "added an entry" in err
    lines = crontab.read_text().splitlines()
    assert sum(line.startswith("# uvc-schedule: ") for line in lines) == 2
    assert lines[-1].startswith("0 4 * * * ") and lines[-2].startswith(f"# uvc-schedule: {other} (mission kitchen;")


def test_replace_block_keeps_everything_else() -> None:
    key = "# uvc-schedule: /m.toml ("
    block = ["# uvc-schedule: /m.toml (mission m; x)", "0 2 * * * run"]
    text, replaced = replace_block("", key, block)
    assert (text, replaced) == ("# uvc-schedule: /m.toml (mission m; x)\n0 2 * * * run\n", False)
    current = "A=1\n# uvc-schedule: /m.toml (old)\n5 5 * * * old\n# uvc-schedule: /m.toml.bak (y)\n1 1 * * * bak\n\n"
    text, replaced = replace_block(current, key, block)
    assert replaced
    assert text == ("A=1\n# uvc-schedule: /m.toml.bak (y)\n1 1 * * * bak\n"
                    "# uvc-schedule: /m.toml (mission m; x)\n0 2 * * * run\n")
    # A marker whose entry line was deleted by hand: only the marker goes.
    text, _ = replace_block("# uvc-schedule: /m.toml (old)\n\nB=2\n", key, block)
    assert text == "\nB=2\n# uvc-schedule: /m.toml (mission m; x)\n0 2 * * * run\n"


def test_install_errors_exit_5_in_one_line(
    tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    mission = write_mission(tmp_path / "m")
    executable(bin_dir / "crontab", BROKEN_CRONTAB)
    code, _, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 2 * * *", "--install")
    assert code == ExitCode.DRIVER and code == 5
    assert err == "uvc: error: crontab -l failed (exit 1): crontab: your UID isn't in the passwd file. bailing out.\n"
    (bin_dir / "crontab").unlink()
    code, _, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 2 * * *", "--install")
    assert code == ExitCode.DRIVER
    assert err == "uvc: error: crontab not found on PATH (needed by uvc schedule)\n"


def test_install_error_when_crontab_refuses_to_write(
    tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    refuses = FAKE_CRONTAB.replace('-) cat > "$f" ;;', '-) echo "crontab: errors in crontab file" >&2; exit 1 ;;')
    executable(bin_dir / "crontab", refuses)
    code, _, err = uvc(monkeypatch, capsys, "schedule", str(write_mission(tmp_path / "m")), "--cron", "0 2 * * *",
                       "--install")
    assert code == ExitCode.DRIVER and err == "uvc: error: crontab - failed (exit 1): crontab: errors in crontab file\n"


def test_install_error_when_crontab_drops_the_entry(
    tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    executable(bin_dir / "crontab", FAKE_CRONTAB.replace('-) cat > "$f" ;;', '-) cat > /dev/null ;;'))
    code, _, err = uvc(monkeypatch, capsys, "schedule", str(write_mission(tmp_path / "m")), "--cron", "0 2 * * *",
                       "--install")
    assert code == ExitCode.DRIVER and "crontab did not keep the new entry" in err


def test_install_and_systemd_are_exclusive(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser(prog="uvc")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["schedule", "m.toml", "--cron", "0 2 * * *"])
    assert args.func.__module__ == "mission.cmd_schedule" and not args.install and args.systemd is None
    with pytest.raises(SystemExit) as info:
        parser.parse_args(["schedule", "m.toml", "--cron", "0 2 * * *", "--install", "--systemd", str(tmp_path)])
    assert info.value.code == 2
    with pytest.raises(SystemExit):
        parser.parse_args(["schedule", "m.toml"])  # --cron is required


# ------------------------------------------------------------------ --systemd
@pytest.fixture
def units(tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch,
          capsys: pytest.CaptureFixture[str]) -> Iterator[tuple[Path, Path, str, str]]:
    mission = write_mission(tmp_path / "m")
    folder = tmp_path / "units" / "user"
    code, out, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 2 1,15 * 1",
                         "--systemd", str(folder))
    assert code == 0, err
    assert out.splitlines() == [str(folder / "uvc-mission-hri-lab.service"), str(folder / "uvc-mission-hri-lab.timer")]
    assert "systemctl --user enable --now uvc-mission-hri-lab.timer" in err
    yield mission, folder, (folder / "uvc-mission-hri-lab.service").read_text(), (
        folder / "uvc-mission-hri-lab.timer").read_text()


def test_systemd_units_text(units: tuple[Path, Path, str, str], bin_dir: Path) -> None:
    mission, folder, service, timer = units
    run_dir = mission.parent / "runs" / "hri-lab"
    flock = str((bin_dir / "flock").absolute())
    assert "\nType=oneshot\n" in service
    assert f"\nExecStart={flock} -n -E 75 {run_dir / CRON_LOCK} {bin_dir / 'uvc'} run {mission} --headless\n" in service
    assert f"\nExecStartPre={bin_dir / 'mkdir'} -p {run_dir}\n" in service
    assert "\nKillSignal=SIGINT\n" in service and "\nTimeoutStartSec=infinity\n" in service
    assert "WorkingDirectory" not in service  # an installed uvc needs none
    assert "\nOnCalendar=Mon *-*-* 02:00:00\nOnCalendar=*-*-01,15 02:00:00\n" in timer
    assert "\nPersistent=false\n" in timer and "noon" in timer
    assert "\nUnit=uvc-mission-hri-lab.service\n" in timer and "\nWantedBy=timers.target\n" in timer
    assert not list(folder.glob("*.tmp"))


def test_systemd_units_pass_systemd_analyze_verify(units: tuple[Path, Path, str, str]) -> None:
    _, folder, _, _ = units
    tool = shutil.which("systemd-analyze", path="/usr/bin:/bin")
    assert tool is not None, "systemd-analyze (Debian package systemd) is needed for this test"
    done = subprocess.run(
        [tool, "verify", "--man=no", str(folder / "uvc-mission-hri-lab.timer"),
         str(folder / "uvc-mission-hri-lab.service")],
        capture_output=True, text=True, timeout=60,
    )
    assert done.returncode == 0 and done.stderr == "", done.stderr


def test_systemd_units_are_rewritten_in_place(
    units: tuple[Path, Path, str, str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    mission, folder, _, _ = units
    code, _, _ = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 3 * * *", "--systemd", str(folder))
    assert code == 0
    assert sorted(p.name for p in folder.iterdir()) == ["uvc-mission-hri-lab.service", "uvc-mission-hri-lab.timer"]
    assert "\nOnCalendar=*-*-* 03:00:00\n# Start on time" in (folder / "uvc-mission-hri-lab.timer").read_text()


def test_systemd_folder_that_cannot_be_created(
    tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    code, _, err = uvc(monkeypatch, capsys, "schedule", str(write_mission(tmp_path / "m")), "--cron", "0 2 * * *",
                       "--systemd", str(blocker / "units"))
    assert code == ExitCode.INPUT and err.count("\n") == 1 and f"--systemd = '{blocker / 'units'}'" in err


def test_unit_names_and_exec_quoting() -> None:
    assert unit_name("hri-lab") == "uvc-mission-hri-lab"
    assert unit_name("Ward 3/B") == "uvc-mission-Ward\\x203\\x2fB"
    assert unit_name("zürich") == "uvc-mission-z\\xc3\\xbcrich"
    assert systemd_quote("/opt/uvc") == "/opt/uvc"
    assert systemd_quote("/my missions/100%/$HOME") == '"/my missions/100%%/$$HOME"'
    assert systemd_quote('a"b\\c') == '"a\\"b\\\\c"'


def test_systemd_exec_line_with_blanks_verifies(
    tmp_path: Path, bin_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    mission = write_mission(tmp_path / "ward 3 100%", name="ward 3")
    folder = tmp_path / "units"
    code, out, err = uvc(monkeypatch, capsys, "schedule", str(mission), "--cron", "0 2 * * *", "--systemd", str(folder))
    assert code == 0, err
    service = folder / "uvc-mission-ward\\x203.service"
    assert f'run "{str(mission).replace("%", "%%")}" --headless' in service.read_text()
    tool = shutil.which("systemd-analyze", path="/usr/bin:/bin")
    assert tool is not None
    done = subprocess.run([tool, "verify", "--man=no", str(service)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stderr == "", done.stderr


def test_cron_expr_is_frozen_value() -> None:
    a, b = CronExpr.parse("0 2 * * *"), CronExpr.parse("0 2 * * *")
    assert a == b and a.minutes_of_day() == [120]
