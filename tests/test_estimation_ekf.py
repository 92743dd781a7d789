"""The EKF's drift, slip and gyro-bias states; standstill calibration; the displacement heading.

A pure truth model (no plant, no SIL): a skid-steer body with a known slip ratio, a
known lateral drift velocity (body y) and a gyro with a known bias, seen through
noisy RTK fixes.  The estimator must find what was injected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from daemon.config import EstimationConfig, GnssConfig
from daemon.core.estimation import GnssPositionENU, PoseEstimator
from drivers.values import (
    DriveMode,
    GnssHeading,
    GnssVelocity,
    ImuSample,
    MotorFaults,
    TrackFeedback,
)

GAUGE = 0.68
DT = 0.02
EST = EstimationConfig()
RTK_STD = 0.015


@dataclass
class Body:
    """Truth: the rotation centre moves at (1 - slip) * belt speed forward and ``drift``
    sideways (body y); the gyro reads the yaw rate + ``bias``."""

    slip: float = 0.0
    drift: float = 0.0
    bias: float = 0.0
    e: float = 0.0
    n: float = 0.0
    h: float = 0.4
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(7))

    def step(self, v: float, w: float) -> None:
        u = v * (1.0 - self.slip)
        vy = self.drift if v != 0.0 else 0.0
        hm = self.h + 0.5 * w * DT
        self.e += (u * math.cos(hm) - vy * math.sin(hm)) * DT
        self.n += (u * math.sin(hm) + vy * math.cos(hm)) * DT
        self.h += w * DT

    def fix(self, t: float) -> GnssPositionENU:
        ne, nn = self.rng.normal(0.0, RTK_STD, 2)
        return GnssPositionENU(t, self.e + ne, self.n + nn, 4, 1.0)

    def velocity(self, t: float, v: float) -> GnssVelocity:
        """The GNSS velocity (course and speed over ground), 2 cm/s noise per axis."""
        u, vy = v * (1.0 - self.slip), self.drift if v != 0.0 else 0.0
        c, s = math.cos(self.h), math.sin(self.h)
        ve, vn = np.array([u * c - vy * s, u * s + vy * c]) + self.rng.normal(0.0, 0.02, 2)
        return GnssVelocity(t, math.degrees(math.atan2(ve, vn)) % 360.0, math.hypot(ve, vn),
                            True, "VTG")


def estimator(cfg: EstimationConfig = EST) -> PoseEstimator:
    return PoseEstimator(cfg, GnssConfig(latency_s=0.0), 0.5, GAUGE, max_correction_age_s=5.0)


def run(est: PoseEstimator, body: Body, seconds: float, v: float, w: float = 0.0, *,
        t0: float = 0.0, hdt: bool = True, gnss_every: int = 5,
        velocity: bool = False) -> float:
    t = t0
    for k in range(round(seconds / DT)):
        body.step(v, w)
        t += DT
        est.predict(t, TrackFeedback(t, v - w * GAUGE / 2, v + w * GAUGE / 2,
                                     MotorFaults.NONE, DriveMode.DRIVE),
                    ImuSample(t, (0.0, 0.0, 9.81),
                              (0.0, 0.0, w + body.bias + body.rng.normal(0.0, 0.002))))
        if k % gnss_every == 0:
            est.correct_position(body.fix(t))
            if velocity:
                est.correct_course(body.velocity(t, v))
            if hdt:
                hdg = (90.0 - math.degrees(body.h) + body.rng.normal(0.0, 0.15)) % 360.0
                est.correct_heading(GnssHeading(t, hdg, True, "HDT"))
    return t


def lateral_error(est: PoseEstimator, body: Body) -> float:
    p = est.pose
    return -(p.e - body.e) * math.sin(body.h) + (p.n - body.n) * math.cos(body.h)


def test_the_ekf_converges_to_an_injected_drift_slip_and_gyro_bias() -> None:
    body = Body(slip=0.04, drift=0.03, bias=0.004)
    est = estimator()
    t = run(est, body, 1.0, 0.0)
    # speed changes and gentle turns, as a mower drives
    for v, w in ((0.5, 0.0), (1.0, 0.05), (0.7, -0.05), (1.2, 0.0)):
        t = run(est, body, 20.0, v, w, t0=t)
    p = est.pose
    assert p.valid
    assert abs(p.lateral_velocity - 0.03) < 0.004
    assert abs(p.slip - 0.04) < 0.005
    assert abs(p.gyro_bias - 0.004) < 4e-4
    assert abs(lateral_error(est, body)) < 0.01


def test_without_the_drift_state_the_estimate_lags_the_drift() -> None:
    """The same run with the drift state pinned at zero (drift_std_mps = 0): the estimate
    trails the crabbing machine by several millimetres (what the EKF's state removes)."""
    errors = {}
    for std in (EST.drift_std_mps, 0.0):
        body = Body(drift=0.05, rng=np.random.default_rng(3))
        est = estimator(replace(EST, drift_std_mps=std))
        t = run(est, body, 1.0, 0.0)
        lat = []
        for _ in range(300):
            t = run(est, body, 0.1, 0.5, t0=t)
            lat.append(lateral_error(est, body))
        errors[std] = math.sqrt(float(np.mean(np.square(lat[100:]))))
    assert errors[EST.drift_std_mps] < 0.006
    assert errors[0.0] > 1.5 * errors[EST.drift_std_mps]


def test_the_drift_estimate_follows_a_push_and_its_end() -> None:
    """A lateral push (0.25 m/s sideways for 1 s) on a machine crabbing at 0.03 m/s: the
    drift state follows both steps within half a second (the CUSUM on the lateral
    velocity innovation widens its variance), where its 20 s correlation time alone
    took more than a second each way; and a steady drift finds no change."""
    body = Body(drift=0.03, rng=np.random.default_rng(5))
    est = estimator()
    t = run(est, body, 1.0, 0.0)
    t = run(est, body, 30.0, 1.0, t0=t, velocity=True)
    assert abs(est.pose.lateral_velocity - 0.03) < 0.01
    body.drift = 0.25
    t = run(est, body, 0.5, 1.0, t0=t, velocity=True)
    assert abs(est.pose.lateral_velocity - 0.25) < 0.03
    t = run(est, body, 0.5, 1.0, t0=t, velocity=True)
    body.drift = 0.03
    run(est, body, 0.5, 1.0, t0=t, velocity=True)
    assert abs(est.pose.lateral_velocity - 0.03) < 0.03
    assert est.counters.drift_changes == 2  # the two steps, nothing in the steady 30 s


def test_standstill_calibrates_the_gyro_bias_and_holds_the_heading() -> None:
    body = Body(bias=-0.006)
    est = estimator()
    run(est, body, 0.5, 0.0, hdt=False, gnss_every=10_000)
    assert not est.pose.bias_calibrated
    t = run(est, body, EST.bias_calibration_s, 0.0, t0=0.5, hdt=False, gnss_every=10_000)
    p = est.pose
    assert p.bias_calibrated
    assert abs(p.gyro_bias + 0.006) < 5e-4  # 4 sigma of the mean of 275 samples
    assert p.lateral_velocity == 0.0
    # moving again: the calibration stays (it was done), the standstill count restarts
    run(est, body, 1.0, 0.3, t0=t, hdt=False, gnss_every=10_000)
    assert est.pose.bias_calibrated


def test_a_reversal_is_not_a_standstill() -> None:
    """A creep's reversal passes both tracks through zero for a tick or two while the body
    still turns (the plant: 10-20 mrad/s).  Taken for a standstill, those ticks fed the
    turn to the gyro's zero-rate update as bias (0.1 mrad/s at each reversal, which a
    single antenna then integrates into its heading for the rest of the run: 0.3 deg a
    minute) and held the heading while it turned.  Only a standstill that lasts
    ``still_settle_s`` calibrates and holds."""
    body = Body(bias=0.003, rng=np.random.default_rng(11))
    est = estimator()
    t = run(est, body, EST.bias_calibration_s + 0.5, 0.0, hdt=False, gnss_every=10_000)
    t = run(est, body, 1.0, 0.2, t0=t, hdt=False, gnss_every=10_000)  # the creep's first leg
    bias, h0 = est.pose.gyro_bias, est.pose.heading
    turn = 0.02  # rad/s, with both tracks below still_speed_mps for 0.1 s
    run(est, body, 0.1, 0.01, turn, t0=t, hdt=False, gnss_every=10_000)
    p = est.pose
    assert abs(p.gyro_bias - bias) < 2e-5
    assert abs(math.remainder(p.heading - h0 - 0.1 * turn, 2 * math.pi)) < 3e-4


def test_single_antenna_heading_from_the_rtk_displacement() -> None:
    body = Body(h=0.7)
    est = estimator()
    t = run(est, body, 1.0, 0.0, hdt=False)
    assert not est.pose.valid  # standing still: no heading from one antenna
    # creep until the baseline is covered: the heading appears, within a few degrees
    t = run(est, body, 0.9 * EST.heading_baseline_m / 0.2, 0.2, t0=t, hdt=False)
    assert not est.pose.valid
    t = run(est, body, 0.3 * EST.heading_baseline_m / 0.2, 0.2, t0=t, hdt=False)
    p = est.pose
    assert p.valid and est.counters.displacement_headings == 1
    assert abs(math.remainder(p.heading - body.h, 2 * math.pi)) < math.radians(4.0)
    assert math.degrees(p.std_heading_rad) < 10.0
    # driving on, the position updates refine it
    run(est, body, 10.0, 0.5, t0=t, hdt=False)
    assert abs(math.remainder(est.pose.heading - body.h, 2 * math.pi)) < math.radians(1.0)


def test_no_displacement_heading_while_turning_fast() -> None:
    body = Body()
    est = estimator()
    t = run(est, body, 1.0, 0.0, hdt=False)
    fast = math.radians(EST.heading_max_turn_dps) * 1.2
    run(est, body, 4.0, 0.3, fast, t0=t, hdt=False)
    assert not est.pose.valid
    assert est.counters.displacement_headings == 0



def test_single_antenna_first_course_heading_is_as_uncertain_as_the_crab() -> None:
    """One antenna measures the course, heading + atan(v_y / u).  A first heading taken
    from the course at the creep's speed carries the crab angle the drift allows, and
    the drift stays tied to it (their covariance), not just the course's own noise."""
    body = Body(h=0.7, drift=0.03)
    est = estimator()
    t = run(est, body, 1.0, 0.0, hdt=False)
    t = run(est, body, 0.5, 0.2, t0=t, hdt=False, gnss_every=10_000)
    course = body.h + math.atan2(body.drift, 0.2)  # the crab: 8.5 deg
    assert est.correct_course(GnssVelocity(t, (90.0 - math.degrees(course)) % 360.0,
                                           math.hypot(0.2, body.drift), True, "VTG"))
    p = est.pose
    crab_prior = math.atan2(EST.drift_std_mps, 0.2)
    assert p.valid and p.std_heading_rad >= crab_prior
    assert abs(math.remainder(p.heading - body.h, 2 * math.pi)) < 2.0 * p.std_heading_rad
