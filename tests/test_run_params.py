"""sitl.run_params (a campaign run's sampled dimensions) and the gps_noise / att_noise
failures of the simulator."""

from __future__ import annotations

import math
import statistics

import pytest

from sitl.failures import Failure, parse_failure
from sitl.run_params import RunParams
from sitl.sim import SimConfig, Simulator


def test_defaults_are_the_suite_breeze() -> None:
    for seed in (1, 2, 7):
        w = RunParams().wind(seed)
        ang = math.radians((seed * 73) % 360)
        assert w.mean_ned_mps[0] == pytest.approx(2.0 * math.cos(ang))
        assert w.mean_ned_mps[1] == pytest.approx(2.0 * math.sin(ang))
        assert w.gust_std_mps == 0.7
    assert RunParams().failures(30.0) == []
    assert RunParams().stamp_error(1) is None


def test_wind_from_is_where_it_blows_from() -> None:
    w = RunParams(wind_speed_mps=6.0, wind_from_deg=90.0, gust_std_mps=0.0).wind(3)
    # from the east: the air moves west
    assert w.mean_ned_mps[0] == pytest.approx(0.0, abs=1e-9)
    assert w.mean_ned_mps[1] == pytest.approx(-6.0)
    assert w.gust_std_mps == 0.0


def test_failures_of_a_run() -> None:
    p = RunParams(gps_noise_m=1.5, att_noise_deg=0.5, packet_loss_pct=20.0, ack_loss_pct=50.0,
                  combined=("gps_glitch", "link_loss"), glitch_m=5.0, link_loss_s=4.0,
                  combined_delay_s=3.0)
    f = {x.kind: x for x in p.failures(40.0)}
    assert f["gps_noise"].at_s == 0.0 and f["gps_noise"].num("sigma", 0) == 1.5
    assert f["att_noise"].num("sigma", 0) == 0.5
    assert f["packet_loss"].at_s == 40.0 and f["packet_loss"].num("pct", 0) == 20.0
    assert f["ack_drop"].num("pct", 0) == 50.0
    assert f["gps_glitch"].at_s == 43.0 and f["gps_glitch"].num("north", 0) == 5.0
    assert f["link_loss"].at_s == 43.0 and f["link_loss"].duration_s == 4.0


@pytest.mark.parametrize(("kw", "msg"), [
    ({"wind_speed_mps": 30.0}, "RunParams.wind_speed_mps"),
    ({"failure_agl_m": 2.0}, "RunParams.failure_agl_m"),
    ({"gps_noise_tau_s": 0.0}, "RunParams.gps_noise_tau_s: want a value in (0.0"),
    ({"combined": ("meteor",)}, "'meteor' unknown"),
    ({"world_seed": 1.5}, "world_seed: want an integer"),
    ({"packet_loss_pct": True}, "RunParams.packet_loss_pct: want a number"),
])
def test_bad_values_are_refused_by_name(kw, msg) -> None:
    with pytest.raises(ValueError, match=msg.replace("(", r"\(").replace("[", r"\[")):
        RunParams(**kw)
    with pytest.raises(ValueError, match="unknown parameter"):
        RunParams.from_dict({"wind": 3.0})


def test_stamp_error_is_seeded() -> None:
    p = RunParams(camera_latency_err_s=0.02, camera_jitter_s=0.005)
    a, b = p.stamp_error(4), p.stamp_error(4)
    assert a is not None and b is not None
    xs = [a() for _ in range(2000)]
    assert xs[:50] == [b() for _ in range(50)]
    assert statistics.mean(xs) == pytest.approx(0.02, abs=0.0005)
    assert statistics.stdev(xs) == pytest.approx(0.005, rel=0.1)


def test_gps_and_attitude_noise_in_the_sim() -> None:
    assert parse_failure("gps_noise@0:sigma=2,tau=5").spec() == "gps_noise@0:sigma=2,tau=5"
    with pytest.raises(ValueError, match="tau=0.0 must be > 0 s"):
        Failure.make("gps_noise", 0.0, sigma=1.0, tau=0.0)
    sim = Simulator(SimConfig(seed=3), failures=[Failure.make("gps_noise", 0.0, sigma=2.0,
                                                              tau=5.0),
                                                 Failure.make("att_noise", 0.0, sigma=1.0)])
    fw = sim.fw
    n, r = [], []
    for _ in range(3000):  # 300 s at 10 Hz samples
        sim.step(0.1)
        est = fw.est_pos_ned()
        tru = fw.truth_pos()
        n.append(est[0] - tru[0])
        r.append(math.degrees(fw.attitude()[0] - sim.copter.s.roll_rad))
    # Gauss-Markov: 1-sigma as asked (300 s = 60 correlation times: within ~20 %)
    assert statistics.pstdev(n) == pytest.approx(2.0, rel=0.25)
    assert statistics.pstdev(r) == pytest.approx(1.0, rel=0.25)
    # correlated over tau, not white: the step between samples 0.1 s apart has std
    # sigma sqrt(2 (1 - phi)), phi = exp(-dt / tau), so mean |step| = that * sqrt(2 / pi)
    # (0.32 m here; white noise would give 2.3 m)
    phi = math.exp(-0.1 / 5.0)
    want = 2.0 * math.sqrt(2 * (1 - phi)) * math.sqrt(2 / math.pi)
    steps = [abs(a - b) for a, b in zip(n, n[1:], strict=False)]
    assert statistics.mean(steps) == pytest.approx(want, rel=0.1)
    # the same seed, the same errors; another seed, others
    sim2 = Simulator(SimConfig(seed=3), failures=[Failure.make("gps_noise", 0.0, sigma=2.0,
                                                               tau=5.0)])
    sim2.step(1.0)
    sim3 = Simulator(SimConfig(seed=3), failures=[Failure.make("gps_noise", 0.0, sigma=2.0,
                                                               tau=5.0)])
    sim3.step(1.0)
    assert sim2.fw.gps_noise_ne == sim3.fw.gps_noise_ne != [0.0, 0.0]
