"""The fleet-manager API Open-RMF's demo fleet adapter calls (``rmf_demos_fleet_adapter``).

Paths, query parameters and JSON fields are those its ``RobotClientAPI`` sends and its
``fleet_manager`` answers (written here from that contract, not from its code):

* ``GET /open-rmf/rmf_demos_fm/status/[?robot_name=]``: ``{success, msg, data}``; per
  robot ``robot_name``, ``map_name``, ``position {x, y, yaw}``, ``battery`` (0-100),
  ``last_completed_request`` (a ``cmd_id``, null before any), ``destination_arrival``
  (``{cmd_id, duration}`` or null) and ``replan``; without a name ``data.all_robots``
  (also at the top level, ``all_robots``, where some versions of the client read it);
* ``POST .../navigate/?robot_name=&cmd_id=`` with ``{map_name, destination {x, y, yaw},
  speed_limit}``;
* ``GET .../stop_robot/?robot_name=&cmd_id=`` (older clients) or ``&running_cmd_id=&stop_cmd_id=``;
* ``POST .../start_activity/?robot_name=&cmd_id=`` with ``{activity, label}``: activity
  ``disinfect`` and a room label of the site runs that room's mission; ``data.path`` is
  the route (``{map_name, path: [[x, y, yaw], ...]}``); ``last_completed_request``
  becomes the ``cmd_id`` when the mission ends, whatever its outcome (our API has it);
* ``GET .../action_paths/?activity=&label=``: the route of a room's disinfection;
* ``POST .../toggle_teleop/?robot_name=`` with ``{toggle}``.

Every path answers with and without its trailing slash (the clients use both), so no
redirect ever carries the credentials elsewhere. As the reference fleet manager does, a
request the fleet cannot take (an unknown robot or room, a busy robot) is a 200 with
``success: false`` and the reason in ``msg`` (its client turns an HTTP error into
"retry"); a body that does not validate is a 422 naming the field.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from fastapi import FastAPI, Query
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from mission.agent import DISINFECT, Fleet, Refused

log = logging.getLogger(__name__)

PREFIX = "/open-rmf/rmf_demos_fm"


class Destination(BaseModel):
    model_config = ConfigDict(strict=False, allow_inf_nan=False)
    x: float
    y: float
    yaw: float


class NavigateRequest(BaseModel):
    model_config = ConfigDict(allow_inf_nan=False)
    map_name: str = Field(min_length=1)
    destination: Destination
    speed_limit: float | None = Field(default=None, ge=0.0)


class ActivityRequest(BaseModel):
    activity: str = Field(min_length=1)
    label: str = Field(min_length=1)


class TeleopRequest(BaseModel):
    toggle: bool


class Reply(BaseModel):
    success: bool
    msg: str = ""
    data: Any = None


def _reply(success: bool, msg: str = "", data: Any = None) -> dict[str, Any]:
    out: dict[str, Any] = {"success": success, "msg": msg}
    if data is not None:
        out["data"] = data
    return out


def _refusal(what: str, err: Exception) -> dict[str, Any]:
    msg = " ".join(str(err).split())
    log.warning("%s refused: %s", what, msg)
    return _reply(False, msg)


def add_fleet_routes(app: FastAPI, fleet: Fleet) -> None:
    """The fleet-manager routes on ``app`` (added to it directly: its route table lists them)."""
    tags: list[str | Any] = ["Open-RMF fleet manager"]

    def route(path: str, fn: Callable[..., Any], method: str) -> None:
        app.add_api_route(PREFIX + path, fn, methods=[method], tags=tags)
        app.add_api_route(PREFIX + path.rstrip("/"), fn, methods=[method], tags=tags, include_in_schema=False)

    async def status(robot_name: str | None = None) -> JSONResponse:
        # polled at 10 Hz by every adapter: plain JSON, past FastAPI's response encoding
        if robot_name is None:
            robots = [agent.status() for agent in fleet.agents.values()]
            out = _reply(True, data={"all_robots": robots})
            out["all_robots"] = robots
            return JSONResponse(out)
        try:
            agent = fleet.agent(robot_name)
        except Refused as err:
            return JSONResponse(_reply(False, str(err), data={}))
        return JSONResponse(_reply(True, data=agent.status()))

    def navigate(body: NavigateRequest, robot_name: str = Query(), cmd_id: int = Query()) -> dict[str, Any]:
        d = body.destination
        try:
            fleet.agent(robot_name).navigate(cmd_id, body.map_name, d.x, d.y, d.yaw)
        except Refused as err:
            return _refusal(f"navigate {robot_name}", err)
        return _reply(True)

    def stop_robot(robot_name: str = Query(), cmd_id: int | None = None, running_cmd_id: int | None = None,
                   stop_cmd_id: int | None = None) -> dict[str, Any]:
        stop_id = stop_cmd_id if stop_cmd_id is not None else cmd_id
        try:
            msg = fleet.agent(robot_name).stop(stop_id)
        except Refused as err:
            return _refusal(f"stop {robot_name}", err)
        return _reply(True, msg)

    def start_activity(body: ActivityRequest, robot_name: str = Query(), cmd_id: int = Query()) -> dict[str, Any]:
        if body.activity != DISINFECT:
            return _refusal(f"start_activity {robot_name}",
                            Refused(f"unknown activity {body.activity!r} (this fleet performs {DISINFECT!r})"))
        try:
            agent = fleet.agent(robot_name)
            path = agent.start_disinfection(cmd_id, body.label)
        except Refused as err:
            return _refusal(f"start_activity {robot_name}", err)
        except Exception as err:  # a refused run, a bad mission file, planning, drivers: one line
            return _refusal(f"start_activity {robot_name}", Refused(f"{type(err).__name__}: {err}"))
        return _reply(True, data={"path": path})

    def action_paths(activity: str = Query(), label: str = Query()) -> dict[str, Any]:
        if activity != DISINFECT:
            return _refusal("action_paths", Refused(f"unknown activity {activity!r}"))
        try:
            return _reply(True, data=fleet.room_route(label))
        except Refused as err:
            return _refusal("action_paths", err)
        except Exception as err:
            return _refusal("action_paths", Refused(f"{type(err).__name__}: {err}"))

    def toggle_teleop(body: TeleopRequest, robot_name: str = Query()) -> dict[str, Any]:
        try:
            agent = fleet.agent(robot_name)
        except Refused as err:
            return _refusal(f"toggle_teleop {robot_name}", err)
        agent.teleop = body.toggle
        return _reply(True, "recorded (uvc has no teleop mode: the robot is driven by its mission or navigate)")

    route("/status/", status, "GET")
    route("/navigate/", navigate, "POST")
    route("/stop_robot/", stop_robot, "GET")
    route("/start_activity/", start_activity, "POST")
    route("/action_paths/", action_paths, "GET")
    route("/toggle_teleop/", toggle_teleop, "POST")
