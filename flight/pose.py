"""The one vehicle pose record: where the vehicle is and how it is turned.

:class:`GeoPose` holds the six numbers every pose in the system shares — the vehicle reference
point (``lat_deg``, ``lon_deg`` WGS84 degrees; ``alt_amsl_m`` the autopilot's AMSL height, m)
and its attitude (``roll_rad``, ``pitch_rad``, ``yaw_rad``: body FRD in NED, ZYX Euler as the
autopilot's ATTITUDE). The records that carry a pose with more (a capture-time pose with its
covariance, the simulator's truth, a rendered frame) extend it, so the fields, their names and
their units are written once.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True, eq=False)
class GeoPose:
    """Vehicle position (WGS84 deg, AMSL m) and attitude (body FRD in NED, ZYX Euler, rad)."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
