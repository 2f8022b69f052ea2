"""A cold real ArduCopter's boot, as a table of time -> what it reports (``SimConfig.cold_start``).

Measured on the real firmware (``../shared/firmware/arducopter``, ArduCopter V4.7.0-dev
(90700977), ``--model +``, autotest ``copter.parm``, ``--wipe``, speed-up 1), a GCS connected
from launch that tried GUIDED + ARM every 2 s (the ``shared/data/sitl`` recordings start after
this period; their README says so). Times in s from launch:

=======  ===============================================================================
0        HEARTBEAT ``MAV_STATE_BOOT``; ARM → FAILED "Arm: System not initialised"
0.33     "Barometer 1 calibration complete", "Barometer 2 calibration complete"
0.86     "ArduPilot Ready", "AHRS: DCM active"; STANDBY; mode back to STABILIZE
2.05     EKF_STATUS_REPORT flags 0x400 (not initialised); ARM → "Arm: Need Alt Estimate",
         "Arm: Accels inconsistent", "Arm: EKF attitude is bad", "Arm: AHRS: waiting for home"
2.86     "EKF3 IMU0/IMU1 initialised", "AHRS: EKF3 active"
4.06     flags 0; 4.22 "EKF3 IMU0/IMU1 tilt alignment complete"; 4.31 "… MAG0 initial yaw
         alignment complete"; 4.55 flags 0xa7 (attitude, velocities, vertical position; no
         absolute horizontal position); ARM → "Arm: Accels inconsistent", "Arm: AHRS: waiting
         for home" (from 12.5 s "Arm: Gyros inconsistent" instead of the accels)
8.22     "GPS 1: probing for u-blox at 230400 baud", "GPS 1: detected u-blox"; 8.55 fix type 6
18.44    HOME_POSITION; "EKF3 IMU0 origin set", "Field Elevation Set: 584m", "EKF3 IMU1 origin
         set"; ARM → "Arm: Gyros inconsistent", "Arm: Need Position Estimate"
22.7     ARM → "Arm: Need Position Estimate" only
28.88    "PreArm: Need Position Estimate" (the 30-s periodic pre-arm report)
40.04    "EKF3 IMU0/IMU1 is using GPS"; flags 0x33f; 41.06 SYS_STATUS pre-arm bit healthy;
         41.27 ARM → ACCEPTED
=======  ===============================================================================

Every "Arm:"/"PreArm:" text is severity CRITICAL (2). "Need Position Estimate" is a check of
the modes that need a position (the client above sat in GUIDED): a second run in which the
client left the vehicle in STABILIZE (``forcedland check --fly-test`` waiting) saw the
SYS_STATUS pre-arm bit (present) turn healthy ≈ 21 s after launch, with the EKF still at 0xa7 —
in STABILIZE it would arm from then on, without a position. The periodic "PreArm: …" report
(the first failing check) comes every 30 s of firmware time from boot.

:class:`ColdStart` scales the table so that the vehicle is ready at ``ready_s`` (the sim's
``ekf_ready_s``; ``inf`` = never: it stays at "Need Position Estimate", like a vehicle whose GPS
never gets good enough).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

REAL_READY_S = 41.0  # measured: armable 41.3 s after launch (EKF good 40.0 s, pre-arm bit 41.1 s)
PREARM_PERIOD_S = 30.0
CRITICAL, INFO = 2, 6

# (real s from launch, severity, text) of the boot, before the final "using GPS" step
BOOT_TEXTS: tuple[tuple[float, int, str], ...] = (
    (0.33, INFO, "Barometer 1 calibration complete"),
    (0.34, INFO, "Barometer 2 calibration complete"),
    (0.86, INFO, "ArduPilot Ready"),
    (0.86, INFO, "AHRS: DCM active"),
    (2.86, INFO, "EKF3 IMU0 initialised"),
    (2.86, INFO, "EKF3 IMU1 initialised"),
    (2.87, INFO, "AHRS: EKF3 active"),
    (4.22, INFO, "EKF3 IMU0 tilt alignment complete"),
    (4.22, INFO, "EKF3 IMU1 tilt alignment complete"),
    (4.31, INFO, "EKF3 IMU0 MAG0 initial yaw alignment complete"),
    (4.31, INFO, "EKF3 IMU1 MAG0 initial yaw alignment complete"),
    (8.22, INFO, "GPS 1: probing for u-blox at 230400 baud"),
    (8.24, INFO, "GPS 1: detected u-blox"),
    (18.44, INFO, "EKF3 IMU0 origin set"),
    (18.47, INFO, "Field Elevation Set: {alt_m:.0f}m"),
    (18.63, INFO, "EKF3 IMU1 origin set"),
)
READY_TEXTS = ("EKF3 IMU0 is using GPS", "EKF3 IMU1 is using GPS")

# (real s from launch at which the phase starts, failing arming checks in the firmware's order)
ARM_FAILURES: tuple[tuple[float, tuple[str, ...]], ...] = (
    (0.0, ("System not initialised",)),
    (0.86, ("Need Alt Estimate", "Accels inconsistent", "EKF attitude is bad",
            "AHRS: waiting for home")),
    (4.55, ("Accels inconsistent", "AHRS: waiting for home")),
    (12.5, ("Gyros inconsistent", "AHRS: waiting for home")),
    (18.44, ("Gyros inconsistent", "Need Position Estimate")),
    (22.7, ("Need Position Estimate",)),
)
POSITION_CHECK = "Need Position Estimate"  # only in the modes that need a position
BOOTED_S, EKF_ZERO_S, EKF_TILT_S, GPS_FIX_S, HOME_S = 0.86, 4.06, 4.55, 8.55, 18.44
EKF_UNINITIALISED, EKF_NO_ABS_POS, EKF_GOOD = 0x400, 0xA7, 0x33F


@dataclass(frozen=True)
class ColdStart:
    """The measured boot table scaled to be ready at ``ready_s`` (s of simulated time from
    boot, > 0; ``math.inf`` = never ready)."""

    ready_s: float

    def __post_init__(self) -> None:
        if not (self.ready_s > 0.0 and not math.isnan(self.ready_s)):
            raise ValueError(f"ColdStart.ready_s: want > 0 s (inf = never), got {self.ready_s!r}")

    @property
    def k(self) -> float:
        """Time scale applied to the real table (1 when never ready)."""
        return 1.0 if math.isinf(self.ready_s) else self.ready_s / REAL_READY_S

    def at(self, real_s: float) -> float:
        """Simulated time of an event measured ``real_s`` after launch."""
        return real_s * self.k

    def ready(self, t_s: float) -> bool:
        return t_s >= self.ready_s

    def booting(self, t_s: float) -> bool:
        return t_s < self.at(BOOTED_S)

    def ekf_flags(self, t_s: float) -> int:
        if self.ready(t_s):
            return EKF_GOOD
        if t_s < self.at(EKF_ZERO_S):
            return EKF_UNINITIALISED
        return 0 if t_s < self.at(EKF_TILT_S) else EKF_NO_ABS_POS

    def gps_fixed(self, t_s: float) -> bool:
        return t_s >= self.at(GPS_FIX_S)

    def home_set(self, t_s: float) -> bool:
        return t_s >= self.at(HOME_S)

    def arm_failures(self, t_s: float, position_mode: bool = True) -> tuple[str, ...]:
        """The failing arming checks at ``t_s`` (empty once ready), as the firmware names them;
        ``position_mode``: the current mode needs a position (GUIDED, LOITER, AUTO, …)."""
        if self.ready(t_s):
            return ()
        current: tuple[str, ...] = ARM_FAILURES[0][1]
        for start, checks in ARM_FAILURES:
            if t_s >= self.at(start):
                current = checks
        return current if position_mode else tuple(c for c in current if c != POSITION_CHECK)

    def texts(self, home_alt_m: float) -> list[tuple[float, int, str]]:
        """(simulated s, severity, text) of the boot messages up to ready (if ever)."""
        out = [(self.at(t), sev, text.format(alt_m=home_alt_m)) for t, sev, text in BOOT_TEXTS]
        if not math.isinf(self.ready_s):
            out += [(max(0.0, self.ready_s - 0.02), INFO, text) for text in READY_TEXTS]
        return out
