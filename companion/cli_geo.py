"""Subcommands of `forcedland` contributed by the geometry area (see companion/cli.py):

* ``geolocate`` — pixel -> ground point, GSD and 95 % ellipse for a hand-given pose (a tool to
  check a camera mount by hand).
* ``calibrate-mount`` — mount/boresight angles from ground control points (CSV columns:
  ``frame, x_px, y_px, lat_deg, lon_deg, alt_m, roll_deg, pitch_deg, yaw_deg``; see
  :func:`flight.resection.read_gcp_csv`).
"""

# Lazy imports by design: a handler imports inside itself whatever loads numpy, pymavlink,
# cv2, scipy, the app or the simulator, so `forcedland --help` (which imports every cli module)
# starts fast; tests/test_walls.py checks that companion.cli loads none of them and that only
# such imports are deferred.

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from flight.errors import TelemetryInvalid


def _floats(text: str, n: int, what: str) -> list[float]:
    parts = text.split(",")
    if len(parts) != n:
        raise argparse.ArgumentTypeError(f"{what} wants {n} comma-separated numbers, got {text!r}")
    try:
        vals = [float(p) for p in parts]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{what}: {exc}") from exc
    if not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{what}: values must be finite, got {text!r}")
    return vals


def register(sub: Any) -> None:
    """Add this area's subcommands to ``sub`` (an argparse subparsers object)."""
    p = sub.add_parser(
        "geolocate",
        help="pixel -> lat/lon on flat ground with GSD and 95 %% error ellipse",
        description="Ground point of a pixel for a given pose. The pose is the body (FRD) "
        "attitude in NED as ZYX Euler angles (degrees); --mount is the camera mount relative "
        "to nadir (image top toward the nose), ZYX degrees.",
    )
    p.add_argument("--camera", required=True, help="OpenCV calibration file (YAML/JSON)")
    p.add_argument("--pose", required=True, type=lambda s: _floats(s, 6, "--pose"),
                   metavar="LAT,LON,ALT_AMSL_M,ROLL_DEG,PITCH_DEG,YAW_DEG",
                   help="vehicle pose, e.g. --pose -35.363,149.165,624,0,0,353 (degrees, "
                        "negative south/west)")
    p.add_argument("--mount", type=lambda s: _floats(s, 3, "--mount"), default=[0.0, 0.0, 0.0],
                   metavar="ROLL,PITCH,YAW", help="mount angles, deg (default nadir 0,0,0; e.g. --mount -1.5,0,90)")
    p.add_argument("--ground-alt-m", type=float, default=None,
                   help="flat ground altitude AMSL (m); default: --agl-m below the vehicle")
    p.add_argument("--agl-m", type=float, default=None,
                   help="height above ground (rangefinder) instead of --ground-alt-m")
    p.add_argument("--px", required=True, type=lambda s: _floats(s, 2, "--px"), metavar="X,Y",
                   help="pixel column,row, e.g. --px 640,360 (0,0 = centre of the top-left pixel)")
    p.add_argument("--sigma-h-m", type=float, default=1.5, help="horizontal position 1-sigma, m (1.5)")
    p.add_argument("--sigma-v-m", type=float, default=3.0, help="vertical position 1-sigma, m (3.0)")
    p.add_argument("--sigma-att-deg", type=float, default=0.5, help="roll/pitch 1-sigma, deg (0.5)")
    p.add_argument("--sigma-yaw-deg", type=float, default=2.0, help="yaw 1-sigma, deg (2.0)")
    p.add_argument("--sigma-ground-m", type=float, default=1.0, help="ground height 1-sigma, m (1.0)")
    p.add_argument("--sigma-px", type=float, default=1.0, help="pixel 1-sigma, px (1.0)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_geolocate)

    c = sub.add_parser(
        "calibrate-mount",
        help="camera mount angles from ground control points (least squares)",
        description="GCPS.csv columns (header row required): frame,x_px,y_px,lat_deg,lon_deg,"
        "alt_m,roll_deg,pitch_deg,yaw_deg — one row per GCP observation, the autopilot body "
        "attitude at that frame's capture repeated on each of its rows; >= 4 GCPs per frame.",
    )
    c.add_argument("gcps", help="GCP CSV file")
    c.add_argument("--camera", required=True, help="OpenCV calibration file (YAML/JSON)")
    c.add_argument("--sigma-px", type=float, default=None,
                   help="pixel 1-sigma for the covariance (default: from the residuals)")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=_calibrate)


def _geolocate(args: argparse.Namespace) -> int:
    import numpy as np

    from flight.camera import CalibrationError, Mount, load_calibration
    from flight.geometry import AglGround, CameraPose, FlatGround, geolocate_pixel

    try:
        cam = load_calibration(args.camera)
        lat, lon, alt, r, pch, y = args.pose
        sv = [args.sigma_h_m, args.sigma_v_m, args.sigma_att_deg, args.sigma_yaw_deg,
              args.sigma_ground_m, args.sigma_px]
        if not all(math.isfinite(v) and v >= 0 for v in sv):
            raise ValueError(f"sigmas must be finite and >= 0, got {sv}")
        sa, syaw = math.radians(args.sigma_att_deg), math.radians(args.sigma_yaw_deg)
        pose = CameraPose.from_degrees(
            lat, lon, alt, r, pch, y,
            cov_pos_ned_m2=np.diag([args.sigma_h_m**2, args.sigma_h_m**2, args.sigma_v_m**2]),
            cov_att_rad2=np.diag([sa * sa, sa * sa, syaw * syaw]),
        )
        mr, mp, my = (math.radians(v) for v in args.mount)
        mount = Mount(mr, mp, my)
        if args.agl_m is not None:
            ground: Any = AglGround(args.agl_m, args.sigma_ground_m)
        elif args.ground_alt_m is not None:
            ground = FlatGround(args.ground_alt_m, args.sigma_ground_m)
        else:
            raise ValueError("give --ground-alt-m H (flat ground AMSL) or --agl-m")
    except (CalibrationError, TelemetryInvalid, ValueError) as exc:
        print(f"forcedland geolocate: {exc}", file=sys.stderr)
        return 2
    gp = geolocate_pixel(cam, mount, pose, (args.px[0], args.px[1]), ground,
                         pixel_sigma_px=args.sigma_px)
    if args.json:
        print(json.dumps({
            "valid": gp.valid, "reason": gp.reason,
            "lat_deg": gp.lat_deg if gp.valid else None,
            "lon_deg": gp.lon_deg if gp.valid else None,
            "alt_amsl_m": gp.alt_amsl_m if gp.valid else None,
            "gsd_m": gp.gsd_m if gp.valid else None,
            "range_m": gp.range_m if gp.valid else None,
            "ellipse_95_m": gp.ellipse_95.as_dict() if gp.valid else None,
            "ellipse_95_rel_m": gp.ellipse_95_rel.as_dict() if gp.valid else None,
        }))
        return 0 if gp.valid else 1
    if not gp.valid:
        print(f"no ground point: {gp.reason}")
        return 1
    e, er = gp.ellipse_95, gp.ellipse_95_rel
    print(f"ground point   lat {gp.lat_deg:.8f} deg  lon {gp.lon_deg:.8f} deg  alt {gp.alt_amsl_m:.2f} m")
    print(f"offset         N {gp.offset_ne_m[0]:+.2f} m  E {gp.offset_ne_m[1]:+.2f} m  range {gp.range_m:.2f} m")
    print(f"GSD            {gp.gsd_m * 100:.2f} cm/px")
    print(f"95% ellipse    {e.semi_major_m:.2f} x {e.semi_minor_m:.2f} m, major axis {e.orientation_deg:.1f} deg from north")
    print(f"  relative to the vehicle position: {er.semi_major_m:.2f} x {er.semi_minor_m:.2f} m, "
          f"{er.orientation_deg:.1f} deg")
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from flight.camera import CalibrationError, load_calibration
    from flight.geometry import GeometryError
    from flight.resection import calibrate_mount, read_gcp_csv

    try:
        cam = load_calibration(args.camera)
        frames = read_gcp_csv(args.gcps)
        cal = calibrate_mount(cam, frames, pixel_sigma_px=args.sigma_px)
    except (CalibrationError, GeometryError, ValueError, OSError) as exc:
        print(f"forcedland calibrate-mount: {exc}", file=sys.stderr)
        return 2
    m = cal.mount
    deg = [math.degrees(v) for v in (m.roll_rad, m.pitch_rad, m.yaw_rad)]
    sd = [math.degrees(v) for v in cal.sigma_rad]
    if args.json:
        print(json.dumps({"mount_deg": {"roll": deg[0], "pitch": deg[1], "yaw": deg[2]},
                          "sigma_deg": {"roll": sd[0], "pitch": sd[1], "yaw": sd[2]},
                          "rms_px": cal.rms_px, "frames": len(frames)}))
        return 0
    print(f"frames {len(frames)}, GCP observations {sum(len(f.gcps) for f in frames)}, "
          f"reprojection rms {cal.rms_px:.3f} px")
    for name, v, s in zip(("roll", "pitch", "yaw"), deg, sd, strict=True):
        print(f"mount {name:5s} {v:+9.4f} deg  (1-sigma {s:.4f} deg)")
    print(f"use: --mount {deg[0]:.4f},{deg[1]:.4f},{deg[2]:.4f}")
    return 0
