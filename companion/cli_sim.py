"""``forcedland sim``: run the simulated autopilot on real sockets (see sitl/server.py)."""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any) -> None:
    """Add this area's subcommands to ``sub`` (an argparse subparsers object)."""
    p = sub.add_parser(
        "sim", help="simulated ArduPilot/PX4 vehicle speaking MAVLink",
        description="Simulated vehicle. Defaults mirror the real SITLs: ardupilot serves "
                    "tcpin://127.0.0.1:5760, px4 sends to udpout://127.0.0.1:14540. "
                    "Failure spec grammar: KIND@T[:k=v,...], see sitl/failures.py.")
    p.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot")
    p.add_argument("--vehicle", choices=("copter", "plane"), default="copter")
    p.add_argument("--mavlink", action="append", default=[], metavar="URL",
                   help="endpoint tcpin://H:P, udpout://H:P or udpin://H:P (repeatable)")
    p.add_argument("--world", default=None,
                   help="world (sitl.world.open_world spec): its elevation is the ground under "
                        "the vehicle; without --home the home is the world's origin")
    p.add_argument("--home", default=None, metavar="LAT,LON,ALT_M",
                   help="home position (write --home=-35.36,149.16,584 for a negative LAT)")
    p.add_argument("--speedup", type=float, default=1.0, help="x real time (0 = unpaced)")
    p.add_argument("--fail", action="append", default=[], metavar="SPEC",
                   help="e.g. motor@30:index=2,mul=0.5 (repeatable)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ekf-ready", type=float, default=2.0, metavar="S",
                   help="boot time until ready to arm (real ArduPilot ~42 s, PX4 ~10 s)")
    p.add_argument("--duration", type=float, default=None, help="stop after S simulated s")
    p.set_defaults(func=_handle)


def _handle(args: argparse.Namespace) -> int:
    import asyncio
    import sys

    from sitl.failures import parse_failure
    from sitl.server import DEFAULT_URL, SimServer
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
                        ekf_ready_s=args.ekf_ready)
        urls = args.mavlink or [DEFAULT_URL[args.autopilot]]
        sim = Simulator(cfg, failures)
        if world is not None:
            frame, w = sim.frame, world

            def terrain(n: float, e: float) -> float:
                lat, lon, _ = frame.to_geodetic(n, e, 0.0)
                return w.elevation_at(lat, lon) - frame.alt0

            sim.terrain_height_m = terrain
        server = SimServer(sim, urls, speedup=args.speedup)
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
