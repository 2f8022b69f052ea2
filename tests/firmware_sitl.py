"""Real autopilot firmware (``../shared/firmware``) started as SITL for one test.

``start_firmware("arducopter")`` launches ``$FORCEDLAND_FIRMWARE/sitl arducopter …`` in the
background in a fresh temporary workdir, on an instance whose ports are free (and reserved
against other test runs on this machine by a lock file), waits for the first HEARTBEAT with a
bounded timeout, optionally sets parameters (PARAM_SET, checked against the PARAM_VALUE echo),
and always kills the whole process group on exit. The firmware's stdout/stderr go to
``workdir/firmware.log``; its tail is in the error when it fails to start.

Ports (see ``../shared/firmware/README.md``):

- ArduPilot instance I: TCP servers 5760+10·I (SERIAL0, ``gcs_url``), 5762+10·I (SERIAL1,
  ``url``, the app's), 5763+10·I. One client per port. The firmware blocks its boot until
  something connects to SERIAL0, so the helper connects there, waits for HEARTBEAT, applies
  ``params`` and disconnects: every port is free again when the context yields.
- PX4 instance I: sends its onboard link to UDP 14540+I (``url`` ``udpin://0.0.0.0:14540+I``)
  and its GCS link to UDP 14550 (``gcs_url``, shared by all instances). The helper listens on
  ``url`` for the first HEARTBEAT and closes it before yielding.

Use ``requires_firmware`` on a test (decorator) or a module (``pytestmark = requires_firmware``):
marker ``firmware``, skipped with a reason when the folder or launcher is absent — except under
``CI=true``, where the absence is an error (``tests/conftest.py`` fails the session, and
``start_firmware`` raises ``FirmwareMissing``).
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import io
import os
import signal
import socket
import struct
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIRMWARE_DIR = Path(os.environ.get("FORCEDLAND_FIRMWARE", ROOT.parent / "shared" / "firmware"))
LAUNCHER = FIRMWARE_DIR / "sitl"
KINDS = ("arducopter", "arduplane", "px4")
ON_CI = os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


class FirmwareMissing(RuntimeError):
    """The firmware folder or its launcher is not there."""


class FirmwareStartError(RuntimeError):
    """The firmware did not come up (its log tail is in the message)."""


def firmware_missing_reason() -> str | None:
    """Why the real firmware cannot be run here, or None when it can."""
    if not FIRMWARE_DIR.is_dir():
        return (f"real firmware SITL not found at {FIRMWARE_DIR} "
                "(set FORCEDLAND_FIRMWARE to the folder with the 'sitl' launcher)")
    if not os.access(LAUNCHER, os.X_OK):
        return f"firmware launcher {LAUNCHER} missing or not executable (set FORCEDLAND_FIRMWARE)"
    return None


class MarkList(list):  # type: ignore[type-arg]
    """Several pytest marks usable as ``pytestmark = X`` (a list) and as ``@X`` (a decorator)."""

    def __call__(self, obj: Any) -> Any:
        for mark in self:
            obj = mark(obj)
        return obj


requires_firmware = MarkList([
    pytest.mark.firmware,
    pytest.mark.skipif(firmware_missing_reason() is not None and not ON_CI,
                       reason=firmware_missing_reason() or ""),
])


@dataclass
class Firmware:
    """A running firmware SITL: connect the app to ``url``; ``gcs_url`` is the GCS port."""

    kind: str
    instance: int
    url: str
    gcs_url: str
    workdir: Path
    log_path: Path
    proc: subprocess.Popen[bytes]

    def log_tail(self, lines: int = 30) -> str:
        return log_tail(self.log_path, lines)


def log_tail(path: Path, lines: int = 30) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def _ports(kind: str, i: int) -> tuple[list[int], list[int]]:
    """(tcp, udp) ports instance ``i`` of ``kind`` binds or is reached on."""
    if kind == "px4":
        return [], [14540 + i, 14580 + i, 18570 + i, 14280 + i, 13030 + i]
    base = 5760 + 10 * i
    return [base, base + 2, base + 3], [5501 + 10 * i]


@contextlib.contextmanager
def _reserve_instance(kind: str, instance: int | None) -> Iterator[int]:
    """Hold a lock file for a free instance (ports unbound, no other test run holding it)."""
    family = "px4" if kind == "px4" else "ardupilot"
    candidates = [instance] if instance is not None else list(range(10))
    deadline = time.monotonic() + 60.0
    while True:
        for i in candidates:
            path = Path(tempfile.gettempdir()) / f"forcedland-firmware-{family}-{i}.lock"
            fh: IO[str] = open(path, "a")  # noqa: SIM115 (held for the context's life)
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                fh.close()
                continue
            tcp, udp = _ports(kind, i)
            if all(_port_free(p, socket.SOCK_STREAM) for p in tcp) and all(
                    _port_free(p, socket.SOCK_DGRAM) for p in udp):
                try:
                    yield i
                finally:
                    fcntl.flock(fh, fcntl.LOCK_UN)
                    fh.close()
                return
            fh.close()
        if time.monotonic() > deadline:
            raise FirmwareStartError(f"no free {family} SITL instance among {candidates} "
                                     "(ports in use by other runs)")
        time.sleep(1.0)


def _kill_group(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is not None:
        return
    for sig, wait_s in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(wait_s)
            return
        except subprocess.TimeoutExpired:
            continue


def _set_params(mav: Any, params: dict[str, float], bytewise: bool, timeout_s: float) -> None:
    """PARAM_SET each and wait for the PARAM_VALUE echo with that value (PX4 encodes integer
    parameters bytewise in the float field; ArduPilot casts)."""
    from pymavlink import mavutil

    m = mavutil.mavlink
    for name, value in params.items():
        deadline = time.monotonic() + timeout_s
        ptype = m.MAV_PARAM_TYPE_REAL32
        if bytewise:  # learn the type: integer parameters are sent as their bytes
            while time.monotonic() < deadline:  # asked again each second (UDP, early boot)
                mav.mav.param_request_read_send(mav.target_system, mav.target_component,
                                                name.encode(), -1)
                msg = mav.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
                if msg is not None and msg.param_id == name:
                    ptype = msg.param_type
                    break
            else:
                raise FirmwareStartError(f"parameter {name} not found (no PARAM_VALUE)")
        int_type = ptype in (m.MAV_PARAM_TYPE_INT32, m.MAV_PARAM_TYPE_UINT8,
                             m.MAV_PARAM_TYPE_INT8, m.MAV_PARAM_TYPE_INT16,
                             m.MAV_PARAM_TYPE_UINT16, m.MAV_PARAM_TYPE_UINT32)
        wire = (struct.unpack("<f", struct.pack("<i", int(value)))[0]
                if bytewise and int_type else float(value))
        got: float | None = None
        while time.monotonic() < deadline:
            mav.mav.param_set_send(mav.target_system, mav.target_component, name.encode(),
                                   wire, ptype)
            msg = mav.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
            if msg is None or msg.param_id != name:
                continue
            got = msg.param_value
            if bytewise and int_type:
                got = float(struct.unpack("<i", struct.pack("<f", got))[0])
            if abs(got - float(value)) <= 1e-4 * max(1.0, abs(float(value))):
                break
        else:
            raise FirmwareStartError(f"PARAM_SET {name}={value} not confirmed (got {got})")


@contextlib.contextmanager
def start_firmware(kind: str, *, speedup: float = 5.0,
                   home: tuple[float, ...] | None = None, px4_model: str | None = None,
                   params: dict[str, float] | None = None, instance: int | None = None,
                   timeout_s: float = 60.0) -> Iterator[Firmware]:
    """Start ``kind`` (arducopter, arduplane, px4) and yield a ``Firmware`` once it sends
    HEARTBEAT (within ``timeout_s`` wall seconds). ``home`` = (lat_deg, lon_deg, alt_m[, hdg_deg]).
    The process group is killed on exit, whatever happened."""
    if kind not in KINDS:
        raise ValueError(f"firmware kind {kind!r}: want one of {KINDS}")
    reason = firmware_missing_reason()
    if reason is not None:
        raise FirmwareMissing(reason)
    with _reserve_instance(kind, instance) as inst, \
            tempfile.TemporaryDirectory(prefix=f"fw-{kind}-") as tmp:
        workdir = Path(tmp)
        cmd = [str(LAUNCHER), kind, "--instance", str(inst), "--speedup", f"{speedup:g}",
               "--workdir", str(workdir / "run")]
        if home is not None:
            if len(home) not in (3, 4):
                raise ValueError(f"home: want (lat, lon, alt_m[, hdg_deg]), got {home}")
            cmd += ["--home", ",".join(f"{v:g}" for v in (*home, 0.0)[:4])]
        if px4_model is not None:
            cmd += ["--px4-model", px4_model]
        log_path = workdir / "firmware.log"
        if kind == "px4":
            url, gcs_url = f"udpin://0.0.0.0:{14540 + inst}", "udpin://0.0.0.0:14550"
            probe = f"udpin:0.0.0.0:{14540 + inst}"
        else:
            base = 5760 + 10 * inst
            url, gcs_url = f"tcpout://127.0.0.1:{base + 2}", f"tcpout://127.0.0.1:{base}"
            probe = f"tcp:127.0.0.1:{base}"
        with open(log_path, "wb") as log_fh:
            proc = subprocess.Popen(cmd, stdout=log_fh, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            _wait_heartbeat(proc, probe, kind, params, timeout_s, log_path)
            yield Firmware(kind, inst, url, gcs_url, workdir, log_path, proc)
        finally:
            _kill_group(proc)


def _wait_heartbeat(proc: subprocess.Popen[bytes], probe: str, kind: str,
                    params: dict[str, float] | None, timeout_s: float, log_path: Path) -> None:
    from pymavlink import mavutil

    deadline = time.monotonic() + timeout_s
    mav: Any = None
    why = "no HEARTBEAT"
    try:
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                why = f"launcher exited with code {proc.returncode}"
                break
            if mav is None:
                try:  # ArduPilot's TCP port appears a moment after launch
                    with contextlib.redirect_stdout(io.StringIO()):  # pymavlink's retry chatter
                        mav = mavutil.mavlink_connection(probe, source_system=250,
                                                         source_component=190,
                                                         autoreconnect=False)
                except OSError:
                    time.sleep(0.2)
                    continue
            hb = mav.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None and hb.get_srcComponent() == 1:
                mav.target_system, mav.target_component = hb.get_srcSystem(), 1
                if params:
                    _set_params(mav, params, bytewise=kind == "px4",
                                timeout_s=max(5.0, deadline - time.monotonic()))
                return
        else:
            why = f"no HEARTBEAT within {timeout_s:g} s"
    finally:
        if mav is not None:
            mav.close()
    raise FirmwareStartError(f"{kind} SITL did not start ({why}); firmware log "
                             f"{log_path} ends:\n{log_tail(log_path)}")


async def wait_ground_hit(texts: Any, tracker: Any, deadline_s: float, got: list[str],
                          stop: Callable[[], bool] = lambda: False) -> tuple[Any, float] | None:
    """ArduPilot SITL's "SIM Hit ground at V m/s" from a STATUSTEXT subscription ``texts``:
    (the tracker's state then, V), or None at ``deadline_s`` (event-loop time) or once ``stop()``.
    Every text read is appended to ``got``."""
    loop = asyncio.get_running_loop()
    while loop.time() < deadline_s and not stop():
        try:
            t = await texts.get(timeout_s=1.0)
        except Exception:  # noqa: BLE001 - LinkTimeout: keep waiting
            continue
        got.append(t.text)
        if t.text.startswith("SIM Hit ground"):
            return tracker.state, float(t.text.split()[4])
    return None
