"""The supervisor's watches, run every control tick by :class:`companion.app.ForcedLandingApp`,
and its vision requests: our own touchdown detector, the response watch on the first command,
re-aim after a thrust loss, the re-send after a link loss, the journal's ``track`` record, the
re-checks on the way down and the monitoring pre-selection. Each decides through a pure policy
of :mod:`companion.policies` (or :class:`companion.thrust_loss.ThrustLossGuidance`) and acts by
dispatching an event or sending a command through the app. A mixin of the app.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from companion import statemachine as sm
from companion.decision import model as dm
from companion.observe import ground_alt_m
from companion.policies import (
    closing,
    preselect_due,
    preselect_usable,
    recheck_due,
    resend_after_link,
)
from companion.stats import track_data
from flight.telemetry import LandedState, VehicleState

if TYPE_CHECKING:
    from companion.camera_source import FrameSource
    from companion.config import AppConfig
    from companion.controllability import ResponseCheck
    from companion.executor import Motion
    from companion.journal import Journal
    from companion.policies import Touchdown
    from companion.reachable import ReachSnapshot
    from companion.stats import AppStats
    from companion.thrust_loss import ThrustLossGuidance
    from companion.vision_worker import VisionWorker
    from flight.state import StateTracker


class _TickWatches:
    """The per-tick watches and vision requests; the state lives on the app."""

    if TYPE_CHECKING:  # provided by ForcedLandingApp
        cfg: AppConfig
        machine: sm.Machine
        tracker: StateTracker
        camera: FrameSource | None
        journal: Journal
        stats: AppStats
        thrust: ThrustLossGuidance
        vision: VisionWorker
        _silenced: bool
        _response: ResponseCheck | None
        _touch: Touchdown
        _last_recheck_t: float
        _last_preselect_t: float

        @property
        def camera_ok(self) -> bool: ...
        def now(self) -> float: ...
        def _vehicle(self, st: VehicleState) -> dm.Vehicle | None: ...
        def _urgent(self) -> bool: ...
        def _ctx(self) -> sm.Context: ...
        def _truth(self) -> dict[str, Any] | None: ...
        def _dispatch(self, ev: Any) -> None: ...
        def _command(self, a: Motion, t: float) -> None: ...
        def reach_snapshot(self) -> ReachSnapshot: ...

    def _watch_touchdown(self, st: VehicleState, now: float) -> None:
        """Our own land detector (:class:`companion.policies.Touchdown`)."""
        p = st.position
        if p is None:
            return
        g = ground_alt_m(st)
        agl = p.alt_amsl_m - g if g is not None else p.alt_rel_m
        self._touch, landed = self._touch.update(now, agl, p.vel_ned_mps,
                                                 self.machine.state in sm.ACTIVE)
        if landed:
            self.journal.write("note", now, text=(
                "touchdown detected from telemetry (still on the ground for 3 s); the "
                f"autopilot reports {st.landed_state.name if st.landed_state else 'nothing'}"))

    def _maybe_reaim(self, now: float) -> None:
        """After a thrust loss, while going for a site: every ``motor_failure_reaim_s`` the
        drift is predicted afresh and the aimed-off reposition sent again."""
        v = self._vehicle(self.tracker.state)
        site_repo = self.thrust.site_reposition
        if site_repo is None or not self.thrust.reaim_due(
                now, self._urgent(), self._silenced, self.machine.state, v,
                self._ctx().link_ok):
            return
        self._command(site_repo, now)

    def _track(self, st: VehicleState, now: float) -> None:
        data = track_data(st, self.machine.state, self._truth())
        if data is not None:
            self.journal.write("track", now, **data)

    def _resend_after_link(self) -> None:
        if self._silenced:
            return
        self.journal.write("note", self.now(), text="link back: re-sending the last command")
        a = resend_after_link(self.machine, self.tracker.state.mode)
        if a is not None:
            self._command(a, self.now())

    def _watch_response(self, st: VehicleState, now: float) -> None:
        """Does the vehicle respond to the first command (:class:`ResponseCheck`)?"""
        r, m = self._response, self.machine
        if r is None or r.done or m.target is None or m.state not in sm.COMMANDING:
            return
        v = self._vehicle(st)
        if v is None or st.position is None:
            return
        tg = m.target
        d, closing_mps = closing(v.lat_deg, v.lon_deg, tg.lat_deg, tg.lon_deg,
                                 st.position.vel_ned_mps)
        if not self._ctx().link_ok:
            return
        if r.update(now, d, closing_mps) is False:
            self.journal.write("controllability", now, ok=False,
                               detail="no response to the first command")
            self._dispatch(sm.Controllability(False, "no response to first command"))

    # ------------------------------------------------------------------ vision
    def _maybe_recheck(self, now: float) -> None:
        """Fresh frames on the way to the site and a watch over the footprint in the final
        descent (:func:`companion.policies.recheck_due`): two frames in a row with an
        obstacle in it abort the landing (climb, next site)."""
        m = self.machine
        if m.site is None or not self.camera_ok or self.vision.busy():
            return
        v = self._vehicle(self.tracker.state) if m.state == sm.State.DESCENDING else None
        purpose = recheck_due(m, now, self._last_recheck_t, v.agl_m if v else None,
                              self.cfg.selection.min_agl_m)
        if purpose is None:
            return
        self._last_recheck_t = now
        self._request_vision(dm.RequestSelection(purpose, m.site))

    def _request_vision(self, req: dm.RequestSelection) -> None:
        if req.purpose is dm.Purpose.SELECT and self._use_preselect():
            return
        self.vision.request(req)

    def _use_preselect(self) -> bool:
        """At a trigger: the monitoring selection, if fresh, answers at once (re-evaluated from
        where the vehicle is now); a fresh frame confirms the site on the way."""
        pre = self.vision.preselect
        now = self.now()
        v = self._vehicle(self.tracker.state)
        if pre is None or not preselect_usable(
                pre[0], now, self.cfg.selection.preselect_max_age_s, self._urgent(),
                v is not None and v.position_ok):
            return False
        assert v is not None
        self.stats.preselected = True
        return self.vision.answer_from_preselect(v, self.reach_snapshot().reaches, now)

    def _maybe_preselect(self, now: float) -> None:
        if self.camera is None or self.vision.busy():
            return
        st = self.tracker.state
        flying = st.armed and st.landed_state != LandedState.ON_GROUND
        v = self._vehicle(st)
        if not preselect_due(self.cfg.selection.preselect_hz, self.machine.state, now,
                             self._last_preselect_t, flying, v.agl_m if v else None,
                             self.cfg.selection.min_agl_m):
            return
        self._last_preselect_t = now
        self.vision.start_preselect()
