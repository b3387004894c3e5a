"""The sim's config table (a mission's ``[sim]``) as a settings model, for
:meth:`drivers.sim.world.SimWorld.from_settings` and :class:`mission.config.MissionConfig`.

Light on purpose (pydantic only, no numpy or shapely): the mission file's model types
its ``[sim]`` with :class:`SimSettings` without loading the sim. A few keys default to
other sections of the mission file (``None`` here); a dry run fills them in
(:func:`mission.hardware.build_drivers`), and a world built from the table alone uses
:data:`STANDALONE`.
"""

from __future__ import annotations

from pydantic import Field, model_validator

from drivers.settings import Fraction, NonEmptyStr, NonNegativeFloat, PositiveFloat, Settings, computed_default, refuse

#: The defaults of the keys that default to other sections, for a world built from a
#: ``[sim]`` table alone (no mission file to take them from).
STANDALONE: dict[str, float] = {"robot_radius_m": 0.4, "battery_capacity_wh": 800.0, "arrival_error_m": 0.0}


class SimSettings(Settings):
    """``[sim]``: the dry-run world (robot, battery, odometry noise, start, scenario)."""

    robot_radius_m: PositiveFloat | None = Field(
        default=None, description="the sim robot's footprint radius (m)",
        json_schema_extra=computed_default("robot.radius_m - 0.05 (at least 0.05)"),
    )
    wheel_base_m: PositiveFloat = Field(default=0.5, description="distance between the wheels (m)")
    max_wheel_speed_mps: PositiveFloat = Field(default=0.5, description="top wheel speed (m/s)")
    wheel_accel_mps2: PositiveFloat = Field(default=2.0, description="wheel acceleration (m/s^2)")
    battery_capacity_wh: PositiveFloat | None = Field(
        default=None, description="battery capacity (Wh)", json_schema_extra=computed_default("safety.battery_wh")
    )
    battery_idle_w: NonNegativeFloat = Field(default=20.0, description="draw while idle (W)")
    battery_drive_w: NonNegativeFloat = Field(default=60.0, description="extra draw while driving (W)")
    battery_lamp_w: NonNegativeFloat = Field(default=70.0, description="extra draw while the lamp is on (W)")
    battery_full_v: PositiveFloat = Field(default=25.6, description="battery volts when full (above battery_empty_v)")
    battery_empty_v: PositiveFloat = Field(default=21.0, description="battery volts when empty")
    battery_fraction: Fraction = Field(default=1.0, description="state of charge at the start")
    wheel_noise_m_per_sqrt_m: NonNegativeFloat = Field(
        default=0.0, description="odometry noise per wheel (m per sqrt(m) travelled)"
    )
    seed: int = Field(default=0, description="seed of the odometry noise and the arrival error")
    arrival_error_m: NonNegativeFloat | None = Field(
        default=None, description="the sim navigator stops within this of each stop (m)",
        json_schema_extra=computed_default("robot.arrival_tolerance_m"),
    )
    start_x_m: float | None = Field(
        default=None, description="the sim robot's start (m; goes with start_y_m)",
        json_schema_extra=computed_default("start.pose"),
    )
    start_y_m: float | None = Field(
        default=None, description="the sim robot's start (m; goes with start_x_m)",
        json_schema_extra=computed_default("start.pose"),
    )
    start_yaw_rad: float | None = Field(
        default=None, description="the sim robot's start heading (rad)",
        json_schema_extra=computed_default("start.pose"),
    )
    scenario: NonEmptyStr | None = Field(
        default=None, description="a scenario file of scripted events (relative to the mission file)"
    )

    @model_validator(mode="after")
    def _battery(self) -> SimSettings:
        if self.battery_full_v <= self.battery_empty_v:
            raise refuse("battery_full_v", "must be above battery_empty_v", self.battery_full_v)
        return self
