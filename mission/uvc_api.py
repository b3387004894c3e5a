"""Our own API beside Open-RMF's: ``/uvc/v1`` (its OpenAPI at ``/openapi.json``, pages at ``/docs``).

* ``GET /uvc/v1/robots``: the robots and what each does;
* ``GET /uvc/v1/robots/{robot}/progress``: the mission's progress: stop k of n, the
  dwell delivered and still owed (the dose is delivered as dwell at the planned stops),
  the lamp (commanded and read), hazards, pause, the outcome;
* ``GET /uvc/v1/robots/{robot}/report``: the report of the robot's last run (``report.json``);
* ``GET /uvc/v1/robots/{robot}/mission``: the running (else last) mission's static view
  and latest snapshot (:mod:`mission.snapshot`), what ``uvc console --remote`` shows;
* ``POST /uvc/v1/robots/{robot}/pause`` | ``resume`` | ``abort`` | ``skip``: operator
  commands to the running mission (skip leaves the current stop to the compensation
  pass). Abort is always taken; resume re-arms under the mission's own rules
  (preflight, clear time, the unattended policy's confirmation, countdown), as the
  console's ``r`` does. There is no command that arms or switches the lamp on;
* ``GET /uvc/v1/robots/{robot}/events[?after_seq=N&follow=false]``: the journal of the
  robot's current (else last) run as server-sent events (``id`` the line's ``seq``,
  ``event`` its event name, ``data`` the JSON line); it follows new runs until the
  client goes away, or with ``follow=false`` ends after the lines written so far.

An unknown robot is a 404, a command with no mission running a 409.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

from fastapi import FastAPI, HTTPException, Query
from fastapi.responses import StreamingResponse

from mission.agent import Fleet, Refused, RobotAgent

PREFIX = "/uvc/v1"
#: How often the event stream looks for new journal lines (s).
EVENT_POLL_S = 0.2


def _agent(fleet: Fleet, robot: str) -> RobotAgent:
    try:
        return fleet.agent(robot)
    except Refused as err:
        raise HTTPException(status_code=404, detail=str(err)) from None


def progress(agent: RobotAgent) -> dict[str, Any]:
    status = agent.status()
    activity, last = agent.activity, agent.last_run
    snap = agent.snapshot()
    out: dict[str, Any] = {
        "robot": agent.name,
        "state": ("disinfecting" if activity is not None else "preparing" if agent.preparing is not None
                  else "driving" if agent.navigation is not None else "idle"),
        "room": activity.room if activity is not None else agent.preparing,
        "cmd_id": activity.cmd_id if activity is not None else None,
        "position": status["position"],
        "battery_percent": status["battery"],
        "last_completed_request": status["last_completed_request"],
        "dry_run": agent.entry.dry_run,
        "mission": None,
        "last_run": None if last is None else {"room": last.room, "cmd_id": last.cmd_id, "outcome": last.outcome,
                                               "exit_code": last.code, "run_dir": str(last.run_dir)},
    }
    if snap is not None:
        n = len(snap.stops)
        done = sum(1 for s in snap.stops if s.status in ("done", "skipped"))
        delivered = sum(s.delivered_s for s in snap.stops)
        planned = sum(s.planned_s for s in snap.stops)
        out["mission"] = {
            "phase": snap.phase,
            "stop": {"k": None if snap.current_stop is None else snap.current_stop + 1, "n": n, "finished": done},
            "dwell": {"delivered_s": delivered, "owed_s": max(0.0, planned - delivered), "planned_s": planned},
            "lamp": {"commanded": snap.lamp_commanded, "state": snap.lamp_state},
            "hazards": list(snap.hazards),
            "paused": snap.paused,
            "outcome": snap.outcome,
            "mission_time_s": snap.t_s,
        }
    return out


def _journal(agent: RobotAgent) -> Path | None:
    activity, last = agent.activity, agent.last_run
    run_dir = activity.run_dir if activity is not None else last.run_dir if last is not None else None
    return None if run_dir is None else run_dir / "journal.jsonl"


def _sse(line: str) -> str | None:
    try:
        doc = json.loads(line)
    except ValueError:
        return None
    seq = doc.get("seq")
    event = str(doc.get("event", "message")).replace("\n", " ")
    return f"id: {seq}\nevent: {event}\ndata: {json.dumps(doc, separators=(',', ':'))}\n\n"


async def journal_events(agent: RobotAgent, after_seq: int, follow: bool) -> AsyncIterator[str]:
    """The robot's journal lines as server-sent events (see the module docstring)."""
    current: tuple[Path, int] | None = None  # the file and its inode
    offset = 0
    pending = ""
    while True:
        path = _journal(agent)
        if path is not None:
            try:
                st = path.stat()
            except FileNotFoundError:
                st = None
            if st is not None:
                key = (path, st.st_ino)
                if key != current or st.st_size < offset:  # another run, or the journal rewritten
                    if current is not None:
                        after_seq = -1
                    current, offset, pending = key, 0, ""
                if st.st_size > offset:
                    with open(path, "rb") as fh:
                        fh.seek(offset)
                        chunk = fh.read(st.st_size - offset)
                    offset += len(chunk)
                    pending += chunk.decode("utf-8", errors="replace")
                    *lines, pending = pending.split("\n")
                    for line in lines:
                        event = _sse(line)
                        if event is None:
                            continue
                        seq = json.loads(line).get("seq")
                        if isinstance(seq, int) and seq <= after_seq:
                            continue
                        yield event
        if not follow:
            return
        await asyncio.sleep(EVENT_POLL_S)


def add_uvc_routes(app: FastAPI, fleet: Fleet) -> None:
    """Our routes on ``app`` (added to it directly: its route table lists them)."""
    tags: list[str | Any] = ["uvc"]

    @app.get(PREFIX + "/robots", tags=tags)
    async def robots() -> dict[str, Any]:
        return {"robots": [progress(a) for a in fleet.agents.values()]}

    @app.get(PREFIX + "/robots/{robot}/progress", tags=tags)
    async def robot_progress(robot: str) -> dict[str, Any]:
        return progress(_agent(fleet, robot))

    @app.get(PREFIX + "/robots/{robot}/report", tags=tags)
    def report(robot: str) -> dict[str, Any]:
        agent = _agent(fleet, robot)
        last = agent.last_run
        if last is None:
            raise HTTPException(status_code=404, detail=f"{robot} has no finished run yet")
        if last.report is not None:
            return last.report
        path = last.run_dir / "report.json"
        try:
            return dict(json.loads(path.read_text(encoding="utf-8")))
        except (OSError, ValueError):
            raise HTTPException(status_code=404,
                                detail=f"the last run ({last.outcome}) wrote no report at {path}") from None

    def command(name: str) -> Any:
        def send(robot: str) -> dict[str, Any]:
            agent = _agent(fleet, robot)
            try:
                agent.command(name)
            except Refused as err:
                raise HTTPException(status_code=409, detail=str(err)) from None
            return {"success": True, "msg": f"{name} sent"}
        send.__name__ = name
        return send

    @app.get(PREFIX + "/robots/{robot}/mission", tags=tags)
    async def mission_view(robot: str) -> dict[str, Any]:
        """The running (else last) mission's static view and latest snapshot, as the
        console shows them (``uvc console --remote``)."""
        static, snap = _agent(fleet, robot).view()
        if static is None:
            raise HTTPException(status_code=404, detail=f"{robot} has run no mission yet")
        return {"static": dataclasses.asdict(static), "snapshot": None if snap is None else dataclasses.asdict(snap)}

    for name in ("pause", "resume", "abort", "skip"):
        app.add_api_route(f"{PREFIX}/robots/{{robot}}/{name}", command(name), methods=["POST"], name=name, tags=tags)

    @app.get(PREFIX + "/robots/{robot}/events", response_class=StreamingResponse, tags=tags)
    async def events(robot: str, after_seq: int = Query(default=-1), follow: bool = True) -> StreamingResponse:
        agent = _agent(fleet, robot)

        async def body() -> AsyncIterator[str]:
            async for chunk in journal_events(agent, after_seq, follow):
                yield chunk

        return StreamingResponse(body(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

