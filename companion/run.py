"""``forcedland run``: the companion beside a real autopilot — the link, the adapter, the camera
source and the operator socket around one :class:`companion.app.ForcedLandingApp`."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
from pathlib import Path

import pymap3d

from companion.app import ForcedLandingApp, camera_from_config
from companion.camera_source import open_source, render_pose
from companion.config import AppConfig, ConfigError
from companion.journal import Journal
from companion.operator import send_operator_trigger, serve_operator_socket
from flight.adapters import make_adapter
from flight.errors import LinkTimeout
from flight.link import LinkConfig, MavLink
from flight.telemetry import Autopilot

log = logging.getLogger(__name__)

__all__ = ["run_app", "send_operator_trigger"]  # the client stays importable from here


# ---------------------------------------------------------------------- forcedland run
async def run_app(cfg: AppConfig, duration_s: float | None = None) -> int:
    """``forcedland run``: real link + camera on the normal asyncio loop."""

    if cfg.vehicle.kind != "multicopter":
        raise ConfigError("vehicle.kind", cfg.vehicle.kind,
                          "'multicopter' (fixed-wing glide landings are not implemented yet)")
    intr, mount = camera_from_config(cfg)  # a bad calibration file is refused before flying
    log_dir = Path(cfg.log.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    key = bytes.fromhex(cfg.autopilot.signing_key) if cfg.autopilot.signing_key else None
    # sysid_from_target: send as (vehicle sysid, 191) so a GCS's USER_1 to (1, 191) reaches us
    link = MavLink(cfg.autopilot.connect, LinkConfig(signing_key=key, sysid_from_target=True,
                                                     tlog_path=str(log_dir / "link.tlog"),
                                                     link_loss_timeout_s=cfg.triggers.link_timeout_s))
    await link.start()
    journal = Journal(log_dir, cfg.log.max_overlays)
    try:
        kind = None if cfg.autopilot.kind == "auto" else cfg.autopilot.kind
        while True:  # a SITL or autopilot may take minutes to boot: wait, say so every 30 s
            try:
                adapter = await make_adapter(link, kind, timeout_s=30.0)
                break
            except LinkTimeout as e:
                log.warning("still waiting for the autopilot: %s", e)
        holder: dict[str, ForcedLandingApp] = {}

        synthetic = cfg.camera.source.strip().startswith("world:")
        if synthetic:  # beside a SITL: ask for the simulator's truth to render at
            truth_msg = "SIM_STATE" if adapter.state.autopilot is Autopilot.ARDUPILOT \
                else "HIL_STATE_QUATERNION"
            try:
                ack = await adapter.cmd.set_message_interval(truth_msg, 20.0, timeout_s=1.0,
                                                             retries=1, check=False)
                log.info("simulator truth %s at 20 Hz: %s", truth_msg, ack.result_name)
            except LinkTimeout:
                log.warning("simulator truth %s: no answer", truth_msg)
        seen_source, journalled_t = [""], [-1e9]

        def pose_fn(t: float) -> tuple[float, float, float, float, float, float] | None:
            st = adapter.state
            pose, source = render_pose(st, t)
            if pose is None:
                return None
            if source != seen_source[0]:
                seen_source[0] = source
                log.log(logging.WARNING if source == "estimate" else logging.INFO,
                        "synthetic camera renders at the %s pose", source)
            p = st.position
            if source == "truth" and p is not None and t - journalled_t[0] >= 1.0:
                journalled_t[0] = t  # truth vs the autopilot's estimate, once a second
                n, e, d = pymap3d.geodetic2ned(p.lat_deg, p.lon_deg, p.alt_amsl_m, *pose[:3])
                journal.write("truth", t, truth=pose, estimate=(p.lat_deg, p.lon_deg,
                                                                p.alt_amsl_m),
                              est_err_ne_m=(float(n), float(e)), est_err_down_m=float(d))
            return pose

        camera = open_source(cfg.camera.source, intr, mount, pose_fn, cfg.camera.latency_s)
        app = ForcedLandingApp(cfg, link, adapter, camera, journal, intrinsics=intr, mount=mount)
        holder["app"] = app
        server = None
        try:
            server = await serve_operator_socket(
                app.request_operator, lambda: app.machine.state.value,
                cfg.triggers.operator_socket)
        except OSError as e:
            log.warning("operator socket %s not available: %s", cfg.triggers.operator_socket, e)
        link.send_statustext("FL: companion monitoring", 6)
        # systemctl stop / kill -TERM: stop cleanly so the journal gets its "end" and is flushed
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGHUP):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(sig, app.stop)
        try:
            await app.run(duration_s)
        finally:
            if server is not None:
                server.close()
                with contextlib.suppress(FileNotFoundError):
                    Path(cfg.triggers.operator_socket).unlink()
            if camera is not None:
                camera.close()
    finally:
        journal.close()
        await link.close()
    return 0


