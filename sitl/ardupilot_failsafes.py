"""ArduPilot failsafes as recorded (``../shared/data/sitl/BEHAVIOUR.md``): battery (BATT_LOW /
CRT by voltage or mAh with BATT_LOW_TIMER, BATT_FS_*_ACT), GCS heartbeat loss (FS_GCS_*),
radio loss (FS_THR_ENABLE, 1 s), with the firmware's texts ("Battery Failsafe", "GCS Failsafe
Cleared", ...), the SYS_STATUS health bits they clear and LAND with its 4 s pause. A mixin of
:class:`sitl.ardupilot.ArduPilotBase`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from sitl.ardupilot_modes import COPTER_MODES
from sitl.autopilot import Firmware, M

if TYPE_CHECKING:
    from sitl.sim import Simulator


class _ArduPilotFailsafes(Firmware):
    """Failsafe state and checks; the modes live on :class:`sitl.ardupilot.ArduPilotBase`."""

    if TYPE_CHECKING:  # provided by ArduPilotBase
        MODES: dict[int, str]
        RTL_MODE: int
        mode: int
        rc: list[int]

        def try_set_mode(self, num: int, reason: str = "GCS") -> int: ...

    def __init__(self, sim: Simulator) -> None:
        super().__init__(sim)
        self.failsafe_critical = False
        self.health_clear = 0  # SYS_STATUS health bits cleared by failsafes
        self._rc_lost_t: float | None = None
        self._rc_failsafe = False
        self._gcs_failsafe = False
        self._batt_below_t: list[float | None] = [None, None]  # low, critical
        self._batt_level = 0  # 0 ok, 1 low, 2 critical
        self.ekf_failsafe = False

    def on_gcs_heartbeat(self, msg: Any) -> None:
        if msg.get_srcSystem() == int(self.p("SYSID_MYGCS")):
            self.last_gcs_hb_t = self.t
            if self._gcs_failsafe:
                self._gcs_failsafe = False
                self.statustext(M.MAV_SEVERITY_WARNING, "GCS Failsafe Cleared")
                self._recompute_critical()

    @property
    def rc_failsafe_active(self) -> bool:
        """The firmware's RC-loss failsafe is on (for scenario directors)."""
        return self._rc_failsafe

    def rc_lost(self, throttle_950: bool = False) -> None:
        super().rc_lost()
        self._rc_lost_t = self.t - (0.99 if throttle_950 else 0.0)
        if throttle_950:
            self.rc[2] = 950

    def rc_regained(self) -> None:
        super().rc_regained()
        self._rc_lost_t = None
        self.rc[2] = 1000
        if self._rc_failsafe:
            self._rc_failsafe = False
            self.statustext(M.MAV_SEVERITY_WARNING, "Radio Failsafe Cleared")
            self.health_clear &= ~M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
            self._recompute_critical()

    def _recompute_critical(self) -> None:
        self.failsafe_critical = bool(self._batt_level or self._gcs_failsafe or
                                      self._rc_failsafe or self.ekf_failsafe)

    def failsafe_action(self, action_mode: int) -> None:
        """Failsafes enter LAND with ArduPilot's 4 s pause (set_mode_land_with_pause)."""
        if self.mode != action_mode:
            r = self.try_set_mode(action_mode, reason="failsafe")
            if r != M.MAV_RESULT_ACCEPTED and action_mode != 9:
                self.try_set_mode(9 if self.MODES is COPTER_MODES else self.RTL_MODE)
            if self.mode == 9:
                self.land_pause_until = self.t + 4.0

    land_pause_until = 0.0

    def check_battery(self) -> None:
        if int(self.p("BATT_MONITOR")) == 0:
            return
        v = self.sim.battery.voltage_v
        used = self.sim.battery.consumed_mah
        timer = self.p("BATT_LOW_TIMER")
        for level, vname, mname in ((2, "BATT_CRT_VOLT", "BATT_CRT_MAH"),
                                    (1, "BATT_LOW_VOLT", "BATT_LOW_MAH")):
            thr = self.p(vname)
            below = thr > 0 and v < thr
            idx = level - 1
            if below:
                if self._batt_below_t[idx] is None:
                    self._batt_below_t[idx] = self.t
            else:
                self._batt_below_t[idx] = None
            mah = self.p(mname)
            cap = self.p("BATT_CAPACITY")
            by_mah = mah > 0 and cap - used < mah
            t0 = self._batt_below_t[idx]
            fired = by_mah or (t0 is not None and self.t - t0 >= timer)
            if fired and self._batt_level < level:
                self._batt_level = level
                word = "critical" if level == 2 else "low"
                self.statustext(M.MAV_SEVERITY_WARNING,
                                f"Battery 1 is {word} {v:.2f}V used {used:.0f} mAh")
                self.statustext(M.MAV_SEVERITY_WARNING, "Battery Failsafe")
                self.health_clear |= M.MAV_SYS_STATUS_SENSOR_BATTERY
                self._recompute_critical()
                act = int(self.p("BATT_FS_CRT_ACT" if level == 2 else "BATT_FS_LOW_ACT"))
                if self.armed and not self.landed and act:
                    self.failsafe_action(self.batt_action_mode(act))
                break

    def batt_action_mode(self, act: int) -> int:
        return {1: 9, 2: 6, 3: 21, 4: 21, 5: 9}.get(act, 9)

    def check_gcs(self) -> None:
        en = int(self.p("FS_GCS_ENABLE"))
        if not en or self.last_gcs_hb_t is None or not self.armed or self._gcs_failsafe:
            return
        if self.t - self.last_gcs_hb_t > self.p("FS_GCS_TIMEOUT"):
            self._gcs_failsafe = True
            self.statustext(M.MAV_SEVERITY_WARNING, "GCS Failsafe")
            self._recompute_critical()
            if not self.landed:
                self.failsafe_action(9 if en == 5 else self.RTL_MODE)

    def check_rc(self) -> None:
        if self._rc_lost_t is None or self._rc_failsafe:
            return
        if self.t - self._rc_lost_t >= 1.0 and int(self.p("FS_THR_ENABLE")):
            self._rc_failsafe = True
            self.statustext(M.MAV_SEVERITY_WARNING, "Radio Failsafe")
            self._recompute_critical()
            if self.armed and not self.landed:
                self.failsafe_action(self.RTL_MODE)
        if self._rc_failsafe:
            self.health_clear |= M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
