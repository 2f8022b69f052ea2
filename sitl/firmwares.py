"""The simulated firmware for a :class:`sitl.sim.Simulator`: PX4, ArduPlane or ArduCopter by its
configuration."""

from __future__ import annotations

from typing import TYPE_CHECKING

from sitl.arducopter import ArduCopter
from sitl.arduplane import ArduPlane
from sitl.autopilot import Firmware
from sitl.px4 import PX4

if TYPE_CHECKING:
    from sitl.sim import Simulator


def make_firmware(sim: Simulator) -> Firmware:
    if sim.config.autopilot == "px4":
        return PX4(sim)
    if sim.config.vehicle == "plane":
        return ArduPlane(sim)
    return ArduCopter(sim)
