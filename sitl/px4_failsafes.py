"""PX4 v1.16 failsafes as recorded (``BEHAVIOUR.md``): the battery sequence (low / critical /
emergency at BAT_*_THR with its texts and delays, Hold for COM_FAIL_ACT_T then
COM_LOW_BAT_ACT), offboard loss (COM_OF_LOSS_T -> COM_OBL_RC_ACT), RC loss (COM_RC_LOSS_T ->
NAV_RCL_ACT), data-link loss (COM_DL_LOSS_T -> NAV_DLL_ACT), position loss (-> LAND), and the
user override that ends a failsafe action. A mixin of :class:`sitl.px4.PX4`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from sitl.autopilot import Firmware, M

if TYPE_CHECKING:
    from sitl.sim import Simulator


class _PX4Failsafes(Firmware):
    """Failsafe state and checks; the mode machinery lives on :class:`sitl.px4.PX4`."""

    if TYPE_CHECKING:  # provided by PX4
        offboard_sp_t: float | None

        def schedule_mode(self, name: str, delay_s: float, user: bool = True) -> None: ...
        def set_mode_now(self, name: str, user: bool = True) -> None: ...

    def __init__(self, sim: Simulator) -> None:
        super().__init__(sim)
        self.failsafe_active = False
        self.had_failsafe = False
        # battery failsafe state
        self._batt_fail_t: float | None = None
        self._batt_level = 0  # 0 ok, 1 low, 2 critical, 3 emergency
        self._batt_est = 1.0
        self._timeline: list[tuple[float, str, Any]] = []
        self._fs_hold_end: float | None = None
        self._fs_user_override = False
        self._fs_action_active = False
        self._of_loss_fs = False
        self._dl_fs = False
        self._rc_fs = False
        self._rc_lost_t: float | None = None
        self._pos_fs = False

    def user_takes_over(self) -> None:
        """A user command during a failsafe action ends that action (PX4 user override)."""
        if self._fs_action_active:
            self._fs_action_active = False
            self._fs_user_override = True
            self.failsafe_active = False
        if self._of_loss_fs:
            self._of_loss_fs = False
            self.failsafe_active = False
        if self._rc_fs:  # stays latched (no second RC-loss action) until RC is back
            self.failsafe_active = False

    # ------------------------------------------------------------ battery failsafe

    def battery_off(self) -> None:
        b = self.sim.battery
        b.forced_voltage_v = b.params.cells * b.params.v_empty_cell
        self._batt_fail_t = self.t

    def battery_remaining(self) -> float:
        """PX4's filtered state-of-charge estimate (falls fast after a battery failure)."""
        r = self.sim.battery.remaining_frac
        if self._batt_fail_t is not None:
            age = self.t - self._batt_fail_t
            if age < 1.31:
                r = min(r, math.exp(-age / 0.68))
            else:
                r = min(r, 0.146 * math.exp(-(age - 1.31) / 1.3))
        return r

    def _say_later(self, delay_s: float, severity: int, text: str) -> None:
        self._timeline.append((self.t + delay_s, "text", (severity, text)))

    def check_battery(self) -> None:
        r = self.battery_remaining()
        self._batt_est = r
        level = 0
        if r < self.p("BAT_EMERGEN_THR"):
            level = 3
        elif r < self.p("BAT_CRIT_THR"):
            level = 2
        elif r < self.p("BAT_LOW_THR"):
            level = 1
        if level <= self._batt_level:
            return
        prev, self._batt_level = self._batt_level, level
        act = int(self.p("COM_LOW_BAT_ACT"))
        if prev == 0:
            self.statustext(M.MAV_SEVERITY_EMERGENCY, "Low battery")
            if self.armed and not self.landed and act:
                self._say_later(0.05, M.MAV_SEVERITY_CRITICAL, "Failsafe activated")
                hold_t = self.p("COM_FAIL_ACT_T")
                self._timeline.append((self.t + 0.79, "hold", hold_t))
        if level >= 2 and self.armed and act:
            self.failsafe_active = True
            self.had_failsafe = True
        if level == 3 and prev < 3:
            self._say_later(0.0, M.MAV_SEVERITY_CRITICAL, "System does not support shutdown")
            self._say_later(1.75, M.MAV_SEVERITY_EMERGENCY, "Emergency battery level")

    def _run_timeline(self) -> None:
        due = [ev for ev in self._timeline if ev[0] <= self.t]
        if not due:
            return
        self._timeline = [ev for ev in self._timeline if ev[0] > self.t]
        for _, kind, arg in due:
            if kind == "text":
                self.statustext(*arg)
            elif kind == "hold":
                self.statustext(M.MAV_SEVERITY_CRITICAL,
                                f"Failsafe activated: entering Hold for {arg:g} seconds")
                if self.mode_name not in ("AUTO.LOITER",):
                    self.set_mode_now("AUTO.LOITER", user=False)
                self._fs_hold_end = self.t + arg + 0.08

    def _failsafe_action(self) -> None:
        if self._fs_hold_end is None or self.t < self._fs_hold_end:
            return
        self._fs_hold_end = None
        if not self.armed or self.landed:
            return
        act = int(self.p("COM_LOW_BAT_ACT"))
        self.statustext(M.MAV_SEVERITY_CRITICAL, "Failsafe activated")
        self.failsafe_active = True
        self.had_failsafe = True
        self._fs_action_active = True
        if self._batt_level >= 3 or act == 2:
            self.schedule_mode("AUTO.LAND", 0.07, user=False)
        elif act in (1, 3):
            self.schedule_mode("AUTO.RTL", 0.07, user=False)

    def check_offboard(self) -> None:
        if self.mode_name != "OFFBOARD" or not self.armed or self._of_loss_fs:
            return
        if self.offboard_sp_t is not None and self.t - self.offboard_sp_t <= self.p("COM_OF_LOSS_T"):
            return
        if self.offboard_sp_t is not None and self.t - self.offboard_sp_t < \
                self.p("COM_OF_LOSS_T") + 0.09:
            return
        self._of_loss_fs = True
        self.failsafe_active = True
        self.had_failsafe = True
        self.statustext(M.MAV_SEVERITY_CRITICAL, "Failsafe activated")
        act = int(self.p("COM_OBL_RC_ACT"))
        target = {0: "POSCTL", 1: "ALTCTL", 2: "MANUAL", 3: "AUTO.RTL", 4: "AUTO.LAND",
                  5: "AUTO.LOITER"}.get(act, "POSCTL")
        self.schedule_mode(target, 0.68, user=False)

    @property
    def rc_failsafe_active(self) -> bool:
        """The firmware's RC-loss failsafe is on (for scenario directors)."""
        return self._rc_fs

    def rc_lost(self) -> None:
        """The pilot's manual control (RC or the ground station's joystick MANUAL_CONTROL)
        stops: after COM_RC_LOSS_T, "Failsafe activated" and NAV_RCL_ACT (default 2: Return),
        MAV_STATE_CRITICAL — like PX4's other failsafes here."""
        super().rc_lost()
        self._rc_lost_t = self.t

    def rc_regained(self) -> None:
        super().rc_regained()
        self._rc_lost_t = None
        if self._rc_fs:
            self._rc_fs = False
            self.failsafe_active = self._fs_action_active or self._dl_fs or self._of_loss_fs

    def check_rc_loss(self) -> None:
        act = int(self.p("NAV_RCL_ACT"))
        if not act or self._rc_fs or self._rc_lost_t is None or not self.armed or self.landed:
            return
        if self.t - self._rc_lost_t > self.p("COM_RC_LOSS_T"):
            self._rc_fs = True
            self._link_loss_action(act, "AUTO.RTL")

    def check_datalink(self) -> None:
        act = int(self.p("NAV_DLL_ACT"))
        if not act or self._dl_fs or self.last_gcs_hb_t is None or not self.armed or self.landed:
            return
        if self.t - self.last_gcs_hb_t > self.p("COM_DL_LOSS_T"):
            self._dl_fs = True
            self._link_loss_action(act, "AUTO.LOITER")

    def _link_loss_action(self, act: int, default: str) -> None:
        """RC or data-link loss: "Failsafe activated" and the NAV_RCL_ACT / NAV_DLL_ACT mode
        (1 Hold, 2 Return, 3 Land; else ``default``) 0.1 s later."""
        self.failsafe_active = True
        self.had_failsafe = True
        self.statustext(M.MAV_SEVERITY_CRITICAL, "Failsafe activated")
        target = {1: "AUTO.LOITER", 2: "AUTO.RTL", 3: "AUTO.LAND"}.get(act, default)
        self.schedule_mode(target, 0.1, user=False)

    def check_position(self) -> None:
        if self.pos_ok or not self.armed or self.landed or self._pos_fs:
            return
        if self.gps_lost_t is not None and self.t - self.gps_lost_t < 8.0:
            return
        self._pos_fs = True
        self.failsafe_active = True
        self.had_failsafe = True
        self.statustext(M.MAV_SEVERITY_CRITICAL, "Failsafe activated")
        self.schedule_mode("AUTO.LAND", 0.1, user=False)

