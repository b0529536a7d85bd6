"""A vehicle's ``plant`` table: what moves it (the world's unicycle, a ROS 2 robot, a MAVLink autopilot)."""

from __future__ import annotations

from typing import Annotated, Union

from pydantic import Field

from fleet.config.mavlink import MavlinkPlantConfig
from fleet.config.ros2 import Ros2PlantConfig, UnicyclePlantConfig

PlantConfig = Annotated[Union[UnicyclePlantConfig, Ros2PlantConfig, MavlinkPlantConfig], Field(discriminator="kind")]
