"""Helpers shared by the tests of issue 13 (``test_nights_*.py``): mission configs
written per test (the test room with some keys changed), ``uvc`` subprocesses, the
journal."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from .conftest import FIXTURES, REPO

TEST_ROOM = FIXTURES / "missions" / "test_room.toml"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(value)


def write_mission(path: Path, changes: Mapping[str, Mapping[str, Any]] | None = None,
                  *, source: Path = TEST_ROOM) -> Path:
    """``source`` (default the test room) with its relative paths made absolute and
    ``changes`` (section -> key -> value; a value of None removes the key) applied,
    written to ``path``."""
    doc = tomllib.loads(source.read_text())
    base = source.parent
    room = doc.setdefault("room", {})
    for key in ("polygon", "map", "zone"):
        if key in room:
            room[key] = str((base / room[key]).resolve())
    doc.setdefault("mission", {})["run_dir"] = str(path.parent / "runs" / "{name}")
    for section, keys in (changes or {}).items():
        table = doc
        for part in section.split("."):
            table = table.setdefault(part, {})
        for key, value in keys.items():
            if value is None:
                table.pop(key, None)
            else:
                table[key] = value
    lines: list[str] = []

    def emit(prefix: str, table: Mapping[str, Any]) -> None:
        plain = {k: v for k, v in table.items() if not isinstance(v, dict)}
        if prefix:
            lines.append(f"[{prefix}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in plain.items())
        for k, v in table.items():
            if isinstance(v, dict):
                emit(f"{prefix}.{k}" if prefix else k, v)

    emit("", doc)
    path.write_text("\n".join(lines) + "\n")
    return path


def copy_plan(plan_dir: Path, run_dir: Path) -> Path:
    """A run directory holding the cached plan of ``plan_dir`` (planning takes seconds)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    shutil.copytree(plan_dir, run_dir / "plan", dirs_exist_ok=True)
    return run_dir


def env() -> dict[str, str]:
    """The environment of a ``uvc`` subprocess: this checkout's code (and the test
    session's robot-lock folder, inherited through os.environ)."""
    return dict(os.environ, PYTHONPATH=str(REPO))


def uvc(*args: str, timeout_s: float = 300.0, **kw: Any) -> subprocess.CompletedProcess[str]:
    kw.setdefault("env", env())
    return subprocess.run([sys.executable, "-m", "mission", *args], capture_output=True, text=True,
                          cwd=REPO, timeout=timeout_s, **kw)


def spawn(*args: str, **kw: Any) -> subprocess.Popen[str]:
    kw.setdefault("env", env())
    return subprocess.Popen([sys.executable, "-m", "mission", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=REPO, **kw)


def wait_for(predicate: Callable[[], bool], timeout_s: float = 120.0, what: str = "the condition") -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def journal(run_dir: Path) -> list[dict[str, Any]]:
    """The journal's complete lines (a line being written is left out)."""
    path = run_dir / "journal.jsonl"
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def credited(run_dir: Path, min_s: float) -> bool:
    """Some stop has at least ``min_s`` of dwell credited (the lamp is on at a stop)."""
    return any(e.get("event") == "credit" and e["delivered_s"] >= min_s for e in journal(run_dir))


def stop(proc: subprocess.Popen[str]) -> None:
    """Kill a subprocess left running by a failed test."""
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=30)
