"""``uvc drivers check``: against fakes on ptys, sim drivers, and every error path."""

from __future__ import annotations

import json
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

import mission.cli
from drivers.clock import SimClock
from drivers.fakes import NumatoModel, PtyDevice, RoboteqModel
from drivers.protocols.numato import NumatoBeacon, NumatoLamp, NumatoSafety
from drivers.protocols.roboteq import RoboteqBattery, RoboteqDrive
from drivers.registry import DriverContext, create
from mission.cmd_drivers import check_drivers, load_driver_tables
from mission.exitcodes import ExitCode

FIXTURES = Path(__file__).resolve().parents[1] / "sim_fixtures" / "drivers"


@pytest.fixture(autouse=True)
def drivers_subcommand(monkeypatch: pytest.MonkeyPatch) -> None:
    """Until the lead lists mission.cmd_drivers in mission.cli.SUBCOMMAND_MODULES."""
    if "mission.cmd_drivers" not in mission.cli.SUBCOMMAND_MODULES:
        monkeypatch.setattr(mission.cli, "SUBCOMMAND_MODULES", ("mission.cmd_drivers",))


class Bench:
    def __init__(self, tmp_path: Path) -> None:
        self.clock = SimClock()
        self.numato = NumatoModel()
        self.roboteq = RoboteqModel(self.clock)
        self.numato_dev = PtyDevice(self.numato, link_path=tmp_path / "numato").start()
        self.roboteq_dev = PtyDevice(self.roboteq, link_path=tmp_path / "roboteq").start()
        self.config = tmp_path / "bench.toml"

    def write(self, extra: str = "", *, numato_url: str | None = None) -> Path:
        url = numato_url or self.numato_dev.url
        self.config.write_text(
            f"""
[drivers.lamp]
kind = "numato"
url = "{url}"
relay = 4
[drivers.safety]
kind = "numato"
url = "{url}"
door_closed_gpio = 0
motion_gpio = 1
estop_gpio = 2
estop_pressed_level = 0
[drivers.drive]
kind = "roboteq"
url = "{self.roboteq_dev.url}"
wheel_base_m = 0.4
wheel_diameter_m = 0.2
counts_per_rev = 1024
[drivers.battery]
kind = "roboteq"
url = "{self.roboteq_dev.url}"
empty_volts = 21.0
full_volts = 25.0
{extra}"""
        )
        return self.config

    def stop(self) -> None:
        self.numato_dev.stop()
        self.roboteq_dev.stop()


@pytest.fixture
def bench(tmp_path: Path) -> Iterator[Bench]:
    b = Bench(tmp_path)
    yield b
    b.stop()


def test_check_reports_health_and_values_as_json(bench: Bench, capsys: pytest.CaptureFixture[str]) -> None:
    bench.numato.set_input(0, 1)  # door closed
    bench.numato.set_input(2, 1)  # e-stop loop closed: not pressed
    bench.roboteq.battery_volts = 23.0
    code = mission.cli.main(["drivers", "check", str(bench.write()), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == ExitCode.OK and out["ok"] is True
    by_name = {d["name"]: d for d in out["drivers"]}
    assert [d["name"] for d in out["drivers"]] == ["lamp", "safety", "drive", "battery"]
    assert all(d["health"] == "ok" for d in out["drivers"]), out
    assert by_name["lamp"]["kind"] == "numato" and by_name["lamp"]["values"]["state"] == "off"
    safety = by_name["safety"]["values"]
    assert (safety["door_closed"], safety["motion"], safety["estop_pressed"]) == (True, False, False)
    assert safety["door_read_s"] is not None
    assert by_name["drive"]["values"]["encoder_counts"] == [0, 0] and by_name["drive"]["values"]["faults"] == []
    assert by_name["battery"]["values"]["volts"] == pytest.approx(23.0)


def test_check_never_switches_the_lamp_on(bench: Bench, capsys: pytest.CaptureFixture[str]) -> None:
    mission.cli.main(["drivers", "check", str(bench.write())])
    assert not any(c.startswith("relay on") for c in bench.numato.commands), bench.numato.commands
    assert not bench.numato.relays[4]
    assert not any(c.startswith("!") and not c.endswith(" 0") for c in bench.roboteq.commands)


def test_check_text_output_one_line_per_driver(bench: Bench, capsys: pytest.CaptureFixture[str]) -> None:
    code = mission.cli.main(["drivers", "check", str(bench.write())])
    lines = capsys.readouterr().out.splitlines()
    assert code == ExitCode.OK
    assert [line.split()[:3] for line in lines] == [
        ["lamp", "numato", "ok"],
        ["safety", "numato", "ok"],
        ["drive", "roboteq", "ok"],
        ["battery", "roboteq", "ok"],
    ]
    assert "state=off" in lines[0] and "door_closed=False" in lines[1]


def test_a_driver_that_cannot_open_is_reported_with_exit_5(
    bench: Bench, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    config = bench.write(numato_url=str(tmp_path / "unplugged"))
    code = mission.cli.main(["drivers", "check", str(config), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == ExitCode.DRIVER and out["ok"] is False
    by_name = {d["name"]: d for d in out["drivers"]}
    assert by_name["lamp"]["health"] == "disconnected" and "cannot open" in by_name["lamp"]["reason"]
    assert by_name["lamp"]["opened"] is False
    assert by_name["drive"]["health"] == "ok"  # the others are still checked


def test_an_unhealthy_driver_gives_exit_5(bench: Bench, capsys: pytest.CaptureFixture[str]) -> None:
    bench.roboteq.fault_flags = 1 << 4
    code = mission.cli.main(["drivers", "check", str(bench.write())])
    out = capsys.readouterr().out
    assert code == ExitCode.DRIVER
    assert "fault" in out and "emergency stop" in out


@pytest.mark.parametrize(
    "text, message",
    [
        ("[drivers.lamp]\nkind = 'numato'\nurl = 'x'\nrelay = 40\n", "drivers.lamp.relay = 40"),
        (
            "[drivers.lamp]\nkind = 'numato'\nurl = 'x'\nrelay = 1\ncolour = 'red'\n",
            "drivers.lamp.colour = 'red': unknown setting",
        ),
        ("[drivers.lamp]\nkind = 'laser'\n", "drivers.lamp.kind = 'laser': unknown lamp driver"),
        ("[drivers.lamp]\nurl = 'x'\n", "drivers.lamp: missing 'kind'"),
        ("[drivers.arm]\nkind = 'numato'\n", "drivers.arm: unknown driver role"),
        ("[drivers]\nlamp = 3\n", "drivers.lamp = 3: must be a table"),
        ("[mission]\nname = 'x'\n", "drivers: missing"),
        ("[drivers.lamp\nkind = 'numato'\n", "not valid TOML"),
    ],
)
def test_bad_config_is_one_line_and_exit_3(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str
) -> None:
    config = tmp_path / "bad.toml"
    config.write_text(text)
    code = mission.cli.main(["drivers", "check", str(config)])
    err = capsys.readouterr().err
    assert code == ExitCode.INPUT
    assert err.count("\n") == 1 and str(config) in err and message in err, err


def test_missing_config_file_is_exit_3(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = mission.cli.main(["drivers", "check", str(tmp_path / "none.toml")])
    assert code == ExitCode.INPUT and "no such file" in capsys.readouterr().err


def test_a_config_error_opens_nothing(bench: Bench, capsys: pytest.CaptureFixture[str]) -> None:
    config = bench.write("[drivers.beacon]\nkind = 'numato'\n")  # no url: fails to build
    code = mission.cli.main(["drivers", "check", str(config)])
    assert code == ExitCode.INPUT
    assert bench.numato.commands == [] and bench.roboteq.commands == []


def test_sim_fixture_checks_ok(capsys: pytest.CaptureFixture[str]) -> None:
    code = mission.cli.main(["drivers", "check", str(FIXTURES / "sim.toml"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == ExitCode.OK, out
    assert {d["name"] for d in out["drivers"]} == {"drive", "lamp", "safety", "battery", "beacon"}
    assert all(d["kind"] == "sim" and d["health"] == "ok" for d in out["drivers"])
    lamp = next(d for d in out["drivers"] if d["name"] == "lamp")
    assert lamp["values"]["commanded"] == "off"


def test_serial_bench_fixture_is_a_valid_config() -> None:
    path = FIXTURES / "serial_bench.toml"
    tables = load_driver_tables(path)
    assert {t["kind"] for t in tables.values()} == {"numato", "roboteq"}
    context = DriverContext(clock=SimClock(), config_file=str(path))
    drivers = {role: create(role, table, context) for role, table in tables.items()}  # builds, opens nothing
    lamp, safety, beacon = drivers["lamp"], drivers["safety"], drivers["beacon"]
    drive, battery = drivers["drive"], drivers["battery"]
    assert isinstance(lamp, NumatoLamp) and isinstance(safety, NumatoSafety) and isinstance(beacon, NumatoBeacon)
    assert isinstance(drive, RoboteqDrive) and isinstance(battery, RoboteqBattery)
    assert lamp.port is safety.port is beacon.port
    assert drive.port is battery.port
    assert not any(d.is_open for d in drivers.values())
    with path.open("rb") as f:
        assert "drivers" in tomllib.load(f)


def test_serial_bench_fixture_on_missing_hardware_reports_every_driver(capsys: pytest.CaptureFixture[str]) -> None:
    results = check_drivers(FIXTURES / "serial_bench.toml", clock=SimClock())
    assert [r.name for r in results] == ["lamp", "safety", "beacon", "drive", "battery"]
    assert all(not r.ok and "cannot open" in r.reason for r in results)
