"""Simulator speed: a scripted 3-minute flight (takeoff, repositions, hover, land) per
firmware flavour, un-paced, with the streams a companion subscribes to; or ``--paced`` to run
the socket server at 1x (or ``--speedup X``) for external tools and report the achieved rate.

    .venv/bin/python bench/sim.py            # un-paced, both flavours (target: >= 60x)
    .venv/bin/python bench/sim.py --paced --seconds 10 --autopilot px4

Last line: ``speedup=<slowest flavour> ardupilot_speedup=... px4_speedup=...``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import asyncio  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

# `python bench/NAME.py` puts bench/ first on sys.path, where bench/vision.py shadows the
# vision package: drop bench/ from the path and put the project root first
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_BENCH = os.path.join(_ROOT, "bench")
sys.path[:] = [_ROOT] + [p for p in sys.path if os.path.abspath(p or ".") not in (_ROOT, _BENCH)]

from pymavlink.dialects.v20 import all as M  # noqa: E402

from sitl.harness import DirectLink  # noqa: E402
from sitl.sim import SimConfig, Simulator  # noqa: E402

FLIGHT_S = 180.0


def flight(autopilot: str, parse: bool) -> tuple[float, float, int, int]:
    """Fly 180 s of simulated time; returns (sim s, wall s, messages parsed, bytes). With
    ``parse`` False the client only counts bytes: the simulator's own speed."""
    sim = Simulator(SimConfig(autopilot=autopilot))
    link = DirectLink(sim, sysid=255 if autopilot == "ardupilot" else 245, keep=False,
                      parse=parse)
    link.hb_period_s = 1.0
    n = 0
    t_wall = time.perf_counter()

    def run(dt: float, until=None) -> None:
        nonlocal n
        n += len(link.run(dt, tick_s=0.02, until=until))

    run(1.0)
    if autopilot == "ardupilot":
        link.send(link.mav.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 2, 1))
        for name, hz in (("ATTITUDE", 10), ("GLOBAL_POSITION_INT", 10), ("GPS_RAW_INT", 5),
                         ("LOCAL_POSITION_NED", 5), ("VFR_HUD", 5), ("HOME_POSITION", 0.5)):
            link.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL,
                              getattr(M, f"MAVLINK_MSG_ID_{name}"), 1e6 / hz)
        link.command_long(M.MAV_CMD_DO_SET_MODE, 1, 4)
    link.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    run(0.5)
    alt = 20.0 if autopilot == "ardupilot" else sim.frame.alt0 + 20.0
    link.command_long(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, alt)
    run(40.0, until=lambda: sim.truth.alt_rel_m > 19.8)
    for n_m, e_m in ((60.0, 0.0), (60.0, 60.0), (0.0, 60.0), (0.0, 0.0)):
        lat, lon, amsl = sim.frame.to_geodetic(n_m, e_m, -20.0)
        frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT if autopilot == "ardupilot" else \
            M.MAV_FRAME_GLOBAL
        z = 20.0 if autopilot == "ardupilot" else amsl
        link.command_int(M.MAV_CMD_DO_REPOSITION, frame, -1, 1, 0, math.nan, int(lat * 1e7),
                         int(lon * 1e7), z)
        run(30.0, until=lambda n_m=n_m, e_m=e_m: math.dist(sim.truth.pos_ned_m[:2],
                                                           (n_m, e_m)) < 0.5)
    run(max(0.0, FLIGHT_S - 45.0 - sim.t_s))
    link.command_long(M.MAV_CMD_NAV_LAND)
    run(FLIGHT_S - sim.t_s)
    return sim.t_s, time.perf_counter() - t_wall, n, link.rx_bytes


def paced(autopilot: str, seconds: float, speedup: float) -> float:
    from sitl.server import DEFAULT_URL, SimServer

    sim = Simulator(SimConfig(autopilot=autopilot))
    server = SimServer(sim, [DEFAULT_URL[autopilot] if autopilot == "px4" else
                             "tcpin://127.0.0.1:0"], speedup=speedup)
    asyncio.run(server.run(seconds * speedup))
    return server.achieved_speedup


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paced", action="store_true")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--seconds", type=float, default=5.0, help="wall seconds when paced")
    ap.add_argument("--autopilot", choices=("ardupilot", "px4", "both"), default="both")
    args = ap.parse_args()
    flavours = ("ardupilot", "px4") if args.autopilot == "both" else (args.autopilot,)
    results: dict[str, float] = {}
    if args.paced:
        print(f"{'flavour':<10} {'requested':>9} {'achieved':>9}")
        for f in flavours:
            results[f] = paced(f, args.seconds, args.speedup)
            print(f"{f:<10} {args.speedup:>9.1f} {results[f]:>9.2f}")
    else:
        print(f"{'flavour':<10} {'client':<14} {'sim_s':>6} {'wall_s':>7} {'speedup':>8} "
              f"{'msgs':>7} {'kB':>7}")
        for f in flavours:
            for parse in (False, True):
                sim_s, wall_s, n, nbytes = flight(f, parse)
                sp = sim_s / wall_s
                if not parse:
                    results[f] = sp
                print(f"{f:<10} {'pymavlink' if parse else 'bytes only':<14} {sim_s:>6.1f} "
                      f"{wall_s:>7.2f} {sp:>8.1f} {n if parse else '-':>7} {nbytes / 1e3:>7.0f}")
        print(f"target: the simulator flies {FLIGHT_S:.0f} s in < 3 s wall (>= 60x); the "
              "'pymavlink' rows add the client's own parsing of every message")
    worst = min(results.values())
    print(f"speedup={worst:.1f} " + " ".join(f"{k}_speedup={v:.1f}" for k, v in results.items()))


if __name__ == "__main__":
    main()
