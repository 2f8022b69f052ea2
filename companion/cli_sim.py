"""``forcedland sim``: run the simulated autopilot on real sockets (see sitl/server.py)."""

# Lazy imports by design: a handler imports inside itself whatever loads numpy, pymavlink,
# cv2, scipy, the app or the simulator, so `forcedland --help` (which imports every cli module)
# starts fast; tests/test_walls.py checks that companion.cli loads none of them and that only
# such imports are deferred.

from __future__ import annotations

import argparse
import asyncio
import math
import sys
from typing import Any

from sitl.failures import parse_failure


def register(sub: Any) -> None:
    """Add this area's subcommands to ``sub`` (an argparse subparsers object)."""
    p = sub.add_parser(
        "sim", help="simulated ArduPilot/PX4 vehicle speaking MAVLink",
        description="Simulated vehicle. Defaults mirror the real SITLs: ardupilot serves "
                    "tcpin://127.0.0.1:5760 (SERIAL0), :5762 and :5763 (SERIAL1/2); px4 sends "
                    "to udpout://127.0.0.1:14540 (onboard/API link) and :14550 (GCS link). "
                    "Packets are routed between the links like the firmware does. "
                    "Failure spec grammar: KIND@T[:k=v,...], see sitl/failures.py.")
    p.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot")
    p.add_argument("--vehicle", choices=("copter", "plane"), default="copter")
    p.add_argument("--mavlink", action="append", default=[], metavar="URL",
                   help="endpoint tcpin://H:P, udpout://H:P or udpin://H:P (repeatable)")
    p.add_argument("--world", default=None,
                   help="world (sitl.world.open_world spec): its elevation is the ground under "
                        "the vehicle; without --home the home is the world's origin")
    p.add_argument("--home", default=None, metavar="LAT,LON,ALT_M",
                   help="home position, degrees and m AMSL, e.g. --home -35.363261,149.165230,584 "
                        "(ArduPilot's SITL field)")
    p.add_argument("--speedup", type=float, default=1.0, help="x real time (0 = unpaced)")
    p.add_argument("--fail", action="append", default=[], metavar="SPEC",
                   help="e.g. motor@30:index=2,mul=0.5 (repeatable)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ekf-ready", type=float, default=2.0, metavar="S",
                   help="boot time until ready to arm (real ArduCopter ~41 s, PX4 SIH ~5 s; "
                        "inf = never)")
    p.add_argument("--cold-start", action="store_true",
                   help="ArduCopter: boot like the real firmware up to --ekf-ready (no home, "
                        "EKF converging, ARM FAILED with its 'Arm:'/'PreArm:' texts)")
    p.add_argument("--duration", type=float, default=None, help="stop after S simulated s")
    p.add_argument("--one-client-per-port", action="store_true",
                   help="like real ArduPilot SITL: each tcpin port serves one client at a time "
                        "(5760 SERIAL0, 5762 SERIAL1, 5763 SERIAL2); a second client waits")
    p.add_argument("--no-route", action="store_true",
                   help="do not forward packets between links (default: route like the "
                        "firmware, so a GCS on one port and a companion on another see each "
                        "other)")
    p.set_defaults(func=_handle)

    p = sub.add_parser(
        "make-world", help="write a seeded synthetic world (for --camera world:DIR)",
        description="Write a procedural world (image.png, labels.png, elevation.npy, "
                    "world.yaml) centred on ORIGIN, e.g. the SITL home: ArduPilot "
                    "-35.363261,149.165230,584; PX4 47.397743,8.545594,489. The origin is the "
                    "image centre and its ground altitude; a clear grass field is kept there.")
    p.add_argument("--out", required=True, metavar="DIR", help="directory to write")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--origin", default=None, metavar="LAT,LON,ALT_M",
                   help="image centre and ground altitude AMSL (default: PX4 SITL home), e.g. "
                        "--origin -35.363261,149.165230,584")
    p.add_argument("--size-m", default="300,300", metavar="W,H",
                   help="raster width,height in metres, each in [10, 5000] (default 300,300)")
    p.add_argument("--m-per-px", type=float, default=0.1, metavar="R",
                   help="ground sample distance in metres per pixel, [0.02, 5] (default 0.1)")
    p.set_defaults(func=_handle_make_world)


def _handle(args: argparse.Namespace) -> int:
    from sitl.server import DEFAULT_URLS, SimServer
    from sitl.sim import SimConfig, Simulator

    try:
        home: tuple[float | None, ...] = (None, None, None)
        if args.home:
            parts = [float(x) for x in args.home.split(",")]
            if len(parts) != 3:
                raise ValueError(f"--home {args.home!r}: expected LAT,LON,ALT_M")
            home = tuple(parts)
        failures = [parse_failure(s) for s in args.fail]
        world = None
        if args.world:
            from sitl.world import open_world

            world = open_world(args.world)
            if not args.home:
                home = (world.origin_lat_deg, world.origin_lon_deg,
                        world.elevation_at(world.origin_lat_deg, world.origin_lon_deg))
        cfg = SimConfig(autopilot=args.autopilot, vehicle=args.vehicle, home_lat_deg=home[0],
                        home_lon_deg=home[1], home_alt_amsl_m=home[2], seed=args.seed,
                        ekf_ready_s=args.ekf_ready, cold_start=args.cold_start)
        urls = args.mavlink or list(DEFAULT_URLS[args.autopilot])
        sim = Simulator(cfg, failures)
        if world is not None:
            frame, w = sim.frame, world

            def terrain(n: float, e: float) -> float:
                lat, lon, _ = frame.to_geodetic(n, e, 0.0)
                return w.elevation_at(lat, lon) - frame.alt0

            sim.terrain_height_m = terrain
        server = SimServer(sim, urls, speedup=args.speedup, route=not args.no_route,
                           one_client_per_port=args.one_client_per_port)
    except (ValueError, OSError) as e:
        print(f"forcedland sim: {e}", file=sys.stderr)
        return 2
    print(f"sim {args.autopilot} {args.vehicle} on {', '.join(urls)} speedup {args.speedup:g}"
          + (f" failures {', '.join(f.spec() for f in failures)}" if failures else ""))
    try:
        asyncio.run(server.run(args.duration))
    except OSError as e:
        print(f"forcedland sim: {e}", file=sys.stderr)
        return 1
    print(f"done t={sim.t_s:.1f} s achieved speedup {server.achieved_speedup:.1f}")
    return 0


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    """``n`` comma-separated finite floats from ``text``; ValueError naming ``what``."""
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"{what} {text!r}: not {n} comma-separated numbers") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{what} {text!r}: expected {n} finite comma-separated numbers")
    return vals


def _handle_make_world(args: argparse.Namespace) -> int:
    from sitl.world import generate_world, save_world

    try:
        kw: dict[str, float] = {}
        if args.origin:
            lat, lon, alt = _floats(args.origin, 3, "--origin LAT,LON,ALT_M")
            if not (-90 < lat < 90 and -180 <= lon <= 180):
                raise ValueError(f"--origin {args.origin!r}: LAT in (-90, 90), LON in "
                                 "[-180, 180] degrees")
            kw = {"origin_lat_deg": lat, "origin_lon_deg": lon, "ground_alt_amsl_m": alt}
        w_m, h_m = _floats(args.size_m, 2, "--size-m W,H")
        world = generate_world(args.seed, size_m=(w_m, h_m), m_per_px=args.m_per_px,
                               **kw)  # type: ignore[arg-type]
        path = save_world(world, args.out)
    except (ValueError, OSError) as e:
        print(f"forcedland make-world: {e}", file=sys.stderr)
        return 2
    print(f"world {world.width_px}x{world.height_px} px at {world.m_per_px:g} m/px, centre "
          f"{world.origin_lat_deg:.6f},{world.origin_lon_deg:.6f} ground "
          f"{world.ground_alt_amsl_m:g} m AMSL -> {path}")
    return 0
