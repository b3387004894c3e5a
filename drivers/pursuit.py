"""The tuning of :class:`drivers.navigator.DiffDriveNavigator`: a mission's ``[navigator]``.

Kept apart from the navigator so that reading a mission file (:mod:`mission.config`)
loads no numpy, shapely or sim. Every setting is a positive number (SI units, named)
except ``poll_drive``; see :mod:`drivers.navigator` for what each one does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Annotated, Any, Literal

from pydantic import ConfigDict, Field, model_validator

from drivers.errors import DriverConfigError
from drivers.settings import Bool, Expect, PositiveFloat, Settings, Words, parse, refuse


class PursuitSettings(Settings):
    """Tuning of :class:`~drivers.navigator.DiffDriveNavigator` (SI units, named)."""

    model_config = ConfigDict(frozen=True)

    kind: Annotated[Literal["pursuit", "nav2"], Expect("pursuit or nav2")] = Field(
        default="pursuit",
        description="pursuit: pure pursuit on the drive's odometry; nav2: each leg's goal to Nav2 ([ros2] nav2_*)",
    )
    lookahead_m: PositiveFloat = Field(default=0.4, description="pure pursuit: how far ahead on the path it steers to")
    max_speed_mps: PositiveFloat = Field(default=0.3, description="top speed")
    min_speed_mps: PositiveFloat = Field(default=0.03, description="least speed while moving (at most max_speed_mps)")
    max_turn_radps: PositiveFloat = Field(default=1.0, description="top turn rate")
    min_turn_radps: PositiveFloat = Field(default=0.15, description="least turn rate while turning in place")
    accel_mps2: PositiveFloat = Field(default=0.5, description="linear acceleration limit")
    turn_accel_radps2: PositiveFloat = Field(default=2.0, description="angular acceleration limit")
    arrival_tolerance_m: PositiveFloat = Field(
        default=0.05, description="arrived within this of the goal (at most 1 m)"
    )
    heading_tolerance_rad: PositiveFloat = Field(default=0.05, description="goal heading reached within this")
    corner_angle_rad: PositiveFloat = Field(default=0.2, description="a turn of the path by more than this is a corner")
    corner_tolerance_m: PositiveFloat = Field(default=0.05, description="a corner is passed within this")
    rotate_threshold_rad: PositiveFloat = Field(
        default=0.5, description="turn in place when the lookahead point is this far off the heading (at most pi)"
    )
    rotate_exit_rad: PositiveFloat = Field(
        default=0.1, description="a turn in place ends within this (below rotate_threshold_rad)"
    )
    progress_timeout_s: PositiveFloat = Field(
        default=20.0, description="fail when the goal got no closer for this long"
    )
    progress_min_m: PositiveFloat = Field(default=0.05, description="what counts as closer (distance)")
    progress_min_rad: PositiveFloat = Field(default=0.05, description="what counts as closer (heading)")
    stall_timeout_s: PositiveFloat = Field(
        default=2.0, description="fail when commanded motion moved the odometry less than stall_min_m and stall_min_rad"
        " for this long"
    )
    stall_min_m: PositiveFloat = Field(default=0.01, description="stall minimum: distance")
    stall_min_rad: PositiveFloat = Field(default=0.02, description="stall minimum: turn")
    poll_drive: Bool = Field(default=True, description="poll the drive at every update (off when the caller polls it)")

    @model_validator(mode="after")
    def _consistent(self) -> PursuitSettings:
        if self.min_speed_mps > self.max_speed_mps:
            raise refuse("min_speed_mps", f"must not exceed max_speed_mps ({self.max_speed_mps:g})",
                         self.min_speed_mps)
        if self.min_turn_radps > self.max_turn_radps:
            raise refuse("min_turn_radps", f"must not exceed max_turn_radps ({self.max_turn_radps:g})",
                         self.min_turn_radps)
        if self.rotate_exit_rad >= self.rotate_threshold_rad:
            raise refuse("rotate_exit_rad", f"must be below rotate_threshold_rad ({self.rotate_threshold_rad:g})",
                         self.rotate_exit_rad)
        if self.rotate_threshold_rad > math.pi:
            raise refuse("rotate_threshold_rad", "must be at most pi", self.rotate_threshold_rad)
        if self.arrival_tolerance_m > 1.0:
            raise refuse("arrival_tolerance_m", "must be at most 1 m", self.arrival_tolerance_m)
        return self

    @classmethod
    def from_mapping(
        cls, settings: Mapping[str, Any], *, file: str | None = None, section: str = "navigator"
    ) -> PursuitSettings:
        """From a config table; a bad key or value raises a one-line DriverConfigError."""
        return parse(cls, settings, error=DriverConfigError, file=file, prefix=section,
                     words=Words(unknown="unknown setting", missing="missing", plain_types=True))
