"""Guidance after a motor failure: how close to a chosen ground point does a quad that lost
half a motor come down, per guidance strategy (ArduCopter flavour of the sitl simulator, whose
motor-failure loop is fitted to thrust_loss.tlog).

Each trial: hover at 25 m (seeded position), motor 1–4 at 50 %; 0.7 s later (about when the
app's trigger fires) the drift is predicted from the velocity and yaw-rate telemetry
(:func:`companion.reach.predict_touchdown`) and a goal is drawn within ``--radius`` m of the
predicted touchdown (the sites the app counts as reachable). Strategies:

- ``hold``: reposition to where it is (what "land in place" amounts to);
- ``straight``: reposition to the goal;
- ``aim``: reposition to the goal aimed off by the predicted drift, once;
- ``reaim``: the same re-predicted and re-sent every 0.5 s until touchdown (the app's default).

Usage: ``python bench/thrust_loss.py [--trials 30] [--radius 6]``. Last line:
``reaim_err_m_p50=… reaim_err_m_p90=… aim_err_m_p50=… straight_err_m_p50=… hold_err_m_p50=…``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import random  # noqa: E402
import sys  # noqa: E402

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_BENCH = os.path.join(_ROOT, "bench")
sys.path[:] = [_ROOT] + [p for p in sys.path if os.path.abspath(p or ".") not in (_ROOT, _BENCH)]

import numpy as np  # noqa: E402

from companion.reach import ThrustLossParams, estimate_kinematics, predict_touchdown  # noqa: E402
from sitl.harness import DirectLink  # noqa: E402
from sitl.sim import SimConfig, Simulator  # noqa: E402

STRATEGIES = ("hold", "straight", "aim", "reaim")


def _hover(alt_m: float, north_m: float) -> tuple[Simulator, DirectLink]:
    sim = Simulator(SimConfig())
    link = DirectLink(sim, keep=False)
    link.hb_period_s = 1.0
    link.run(1.0)
    link.guided_takeoff(alt_m)
    link.reposition(north_m, 0.0, alt_m)
    link.run(40, until=lambda: math.dist(sim.truth.pos_ned_m[:2], (north_m, 0.0)) < 0.2)
    link.run(3.0)
    return sim, link


def trial(seed: int, strategy: str, radius_m: float) -> float:
    """Distance (m) from the touchdown to the goal."""
    rnd = random.Random(seed)
    motor = rnd.choice((1, 2, 3, 4))
    north = rnd.uniform(20.0, 60.0)
    r = radius_m * math.sqrt(rnd.random())
    b = rnd.uniform(0.0, 2.0 * math.pi)
    sim, link = _hover(25.0, north)
    assert sim.copter is not None
    link.param_set("SIM_ENGINE_MUL", 0.5)
    link.param_set("SIM_ENGINE_FAIL", 1 << (motor - 1))
    t0 = sim.t_s
    samples: list[tuple[float, float, float, float]] = []
    goal: tuple[float, float] | None = None
    next_aim = t0 + 0.7
    params = ThrustLossParams()
    while not sim.copter.s.on_ground and sim.t_s - t0 < 20.0:
        link.run(0.1)
        v = sim.copter.s.vel_ned_mps
        samples.append((sim.t_s, v[0], v[1], v[2]))
        if sim.t_s < next_aim - 1e-9:
            continue
        n, e = sim.truth.pos_ned_m[0], sim.truth.pos_ned_m[1]
        agl = sim.truth.alt_rel_m
        k = estimate_kinematics(samples, 0.6)
        if k is None or agl < 1.0:
            break
        pred = predict_touchdown(k, agl, True, params, sim.copter.s.yaw_rate_rad_s)
        if goal is None:
            goal = (n + pred.drift_ne_m[0] + r * math.cos(b),
                    e + pred.drift_ne_m[1] + r * math.sin(b))
        if strategy == "hold":
            link.reposition(n, e, agl)
        elif strategy == "straight":
            link.reposition(goal[0], goal[1], agl)
        else:
            link.reposition(goal[0] - pred.drift_ne_m[0], goal[1] - pred.drift_ne_m[1], agl)
        next_aim = sim.t_s + 0.5 if strategy == "reaim" else math.inf
    assert goal is not None
    return math.dist(sim.truth.pos_ned_m[:2], goal)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--radius", type=float, default=6.0,
                    help="goals within this many m of the predicted touchdown")
    args = ap.parse_args()
    print(f"{args.trials} trials per strategy, goal within {args.radius:g} m of the predicted "
          "touchdown, ArduCopter flavour, 25 m AGL, one motor at 50 %")
    print(f"{'strategy':10s} {'p50 m':>7s} {'p90 m':>7s} {'max m':>7s}")
    res: dict[str, np.ndarray] = {}
    for s in STRATEGIES:
        e = np.array([trial(i, s, args.radius) for i in range(args.trials)])
        res[s] = e
        print(f"{s:10s} {np.median(e):7.2f} {np.percentile(e, 90):7.2f} {e.max():7.2f}",
              flush=True)
    print(f"reaim_err_m_p50={np.median(res['reaim']):.2f} "
          f"reaim_err_m_p90={np.percentile(res['reaim'], 90):.2f} "
          f"aim_err_m_p50={np.median(res['aim']):.2f} "
          f"straight_err_m_p50={np.median(res['straight']):.2f} "
          f"hold_err_m_p50={np.median(res['hold']):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
