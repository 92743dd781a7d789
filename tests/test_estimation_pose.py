"""PoseEstimator: initialisation, lever arm, latency, jumps, fix quality, heading sources."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.config import EstimationConfig, GnssConfig
from daemon.core.estimation import FixResult, GnssPositionENU, PoseEstimator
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


def estimator(forward: float = 0.0, left: float = 0.0, latency: float = 0.0,
              cfg: EstimationConfig = EST, jump_m: float = 0.5) -> PoseEstimator:
    gnss = GnssConfig(antenna_forward_m=forward, antenna_left_m=left, latency_s=latency)
    return PoseEstimator(cfg, gnss, jump_m, GAUGE, max_correction_age_s=5.0)


def hdt(t: float, heading_enu: float) -> GnssHeading:
    return GnssHeading(t, (90.0 - math.degrees(heading_enu)) % 360.0, True, "HDT")


@dataclass
class Truth:
    """Ideal vehicle: rotation centre e, n, heading h; a GNSS antenna at (fwd, left)."""

    e: float = 0.0
    n: float = 0.0
    h: float = 0.3
    fwd: float = 0.0
    left: float = 0.0

    def antenna(self) -> tuple[float, float]:
        c, s = math.cos(self.h), math.sin(self.h)
        return (self.e + self.fwd * c - self.left * s, self.n + self.fwd * s + self.left * c)

    def step(self, v: float, w: float, dt: float) -> None:
        hm = self.h + 0.5 * w * dt
        self.e += v * dt * math.cos(hm)
        self.n += v * dt * math.sin(hm)
        self.h += w * dt


def drive(est: PoseEstimator, truth: Truth, seconds: float, v: float, w: float,
          *, latency: float = 0.0, quality: int = 4, t0: float = 0.0,
          imu: bool = True, gnss_every: int = 5) -> float:
    """Drive the truth and feed the estimator; fixes are taken ``latency`` before t_rx."""
    pending: list[tuple[float, float, float]] = []
    t = t0
    for k in range(round(seconds / DT)):
        truth.step(v, w, DT)
        t += DT
        fb = TrackFeedback(t, v - w * GAUGE / 2, v + w * GAUGE / 2, MotorFaults.NONE,
                           DriveMode.DRIVE)
        sample = ImuSample(t, (0.0, 0.0, 9.81), (0.0, 0.0, w)) if imu else None
        est.predict(t, fb, sample)
        if k % gnss_every == 0:
            pending.append((t + latency, *truth.antenna()))
        while pending and pending[0][0] <= t + 1e-9:
            _, ae, an = pending.pop(0)
            est.correct_position(GnssPositionENU(t, ae, an, quality, 1.0))
    return t


def initialised(est: PoseEstimator, truth: Truth, t: float = 0.0) -> None:
    est.predict(t, None, None)
    est.correct_heading(hdt(t, truth.h))
    est.correct_position(GnssPositionENU(t, *truth.antenna(), 4))


def pos_error(est: PoseEstimator, truth: Truth) -> float:
    p = est.pose
    return math.hypot(p.e - truth.e, p.n - truth.n)


def test_uninitialised_until_fix_and_heading() -> None:
    est = estimator()
    assert not est.pose.valid
    est.predict(0.0, None, None)
    assert est.correct_position(GnssPositionENU(0.0, 1.0, 2.0, 4)) is FixResult.INITIALISED
    assert not est.pose.valid
    est.correct_heading(hdt(0.0, 0.5))
    pose = est.pose
    assert pose.valid
    assert math.isclose(pose.heading, 0.5, abs_tol=1e-9)
    assert (pose.e, pose.n) == (1.0, 2.0)


def test_no_position_quality_is_ignored() -> None:
    est = estimator()
    for q in (0, 6, 7, 8):
        assert est.correct_position(GnssPositionENU(0.0, 1.0, 2.0, q)) is FixResult.IGNORED
    assert est.counters.fixes_ignored == 4
    assert est.pose.std_pos_m == math.inf


def test_lever_arm_is_removed() -> None:
    for fwd, left in ((0.8, 0.3), (-0.5, -0.2)):
        truth = Truth(fwd=fwd, left=left)
        est = estimator(forward=fwd, left=left)
        initialised(est, truth)
        drive(est, truth, 10.0, 0.5, 0.2)
        assert pos_error(est, truth) < 0.02
        # the same antenna without the lever arm configured is off by about its length
        truth2 = Truth(fwd=fwd, left=left)
        naive = estimator()
        initialised(naive, truth2)
        drive(naive, truth2, 10.0, 0.5, 0.2)
        assert pos_error(naive, truth2) > 0.8 * math.hypot(fwd, left)


def test_latency_is_compensated() -> None:
    latency = 0.1
    truth = Truth()
    est = estimator(latency=latency)
    initialised(est, truth)
    drive(est, truth, 10.0, 1.0, 0.0, latency=latency)
    assert pos_error(est, truth) < 0.015
    truth2 = Truth()
    naive = estimator(latency=0.0)
    initialised(naive, truth2)
    drive(naive, truth2, 10.0, 1.0, 0.0, latency=latency)
    assert pos_error(naive, truth2) > 0.04  # lags by about speed * latency


def test_gnss_jump_rejected_then_reinitialised_after_n() -> None:
    truth = Truth()
    est = estimator()
    initialised(est, truth)
    t = drive(est, truth, 2.0, 0.5, 0.0)
    before = est.pose
    ae, an = truth.antenna()
    assert est.correct_position(GnssPositionENU(t, ae + 3.0, an, 4)) is FixResult.REJECTED_JUMP
    assert est.counters.jumps_rejected == 1
    assert est.pose.e == before.e and est.pose.n == before.n
    # a good fix in between resets the consecutive count
    assert est.correct_position(GnssPositionENU(t, ae, an, 4)) is FixResult.ACCEPTED
    results = [est.correct_position(GnssPositionENU(t, ae + 3.0, an, 4))
               for _ in range(EST.jump_reinit_count)]
    assert results[:-1] == [FixResult.REJECTED_JUMP] * (EST.jump_reinit_count - 1)
    assert results[-1] is FixResult.REINITIALISED
    assert est.counters.reinitialisations == 1
    assert math.isclose(est.pose.e, ae + 3.0, abs_tol=1e-9)


def test_float_and_single_inflate_the_uncertainty() -> None:
    stds = {}
    for quality in (4, 5, 1):
        truth = Truth()
        est = estimator()
        initialised(est, truth)
        drive(est, truth, 5.0, 0.5, 0.0, quality=quality)
        stds[quality] = est.pose.std_pos_m
    assert stds[4] < 0.03
    assert stds[4] < stds[5] < stds[1]


def test_stale_corrections_count_as_float() -> None:
    est = estimator()
    est.predict(0.0, None, None)
    est.correct_heading(hdt(0.0, 0.0))
    est.correct_position(GnssPositionENU(0.0, 0.0, 0.0, 4, age_s=30.0))
    assert math.isclose(est.pose.std_pos_m, EST.std_rtk_float_m)


def test_heading_from_course_over_ground_while_moving_and_turning() -> None:
    fwd, left = 0.8, 0.2
    truth = Truth(h=1.0, fwd=fwd, left=left)
    est = estimator(forward=fwd, left=left)
    est.predict(0.0, None, None)
    est.correct_position(GnssPositionENU(0.0, *truth.antenna(), 4))
    assert not est.pose.valid  # no heading yet: the first course over ground gives it
    t, v, w = 0.0, 0.6, 0.25
    for k in range(1, 501):
        truth.step(v, w, DT)
        t = k * DT
        est.predict(t, TrackFeedback(t, v - w * GAUGE / 2, v + w * GAUGE / 2,
                                     MotorFaults.NONE, DriveMode.DRIVE),
                    ImuSample(t, (0.0, 0.0, 9.81), (0.0, 0.0, w)))
        if k % 5 == 0:
            c, s = math.cos(truth.h), math.sin(truth.h)
            ve = v * c - w * (fwd * s + left * c)  # antenna velocity with the lever arm
            vn = v * s + w * (fwd * c - left * s)
            course = (90.0 - math.degrees(math.atan2(vn, ve))) % 360.0
            assert est.correct_course(GnssVelocity(t, course, math.hypot(ve, vn), True, "VTG"))
            est.correct_position(GnssPositionENU(t, *truth.antenna(), 4))
            assert est.pose.valid
    err = math.remainder(est.pose.heading - truth.h, 2 * math.pi)
    assert abs(err) < math.radians(0.5)
    assert pos_error(est, truth) < 0.03
    assert not est.correct_course(GnssVelocity(t, 0.0, 0.05, True, "VTG"))  # too slow


def test_heading_from_track_differential_without_imu() -> None:
    truth = Truth()
    est = estimator()
    initialised(est, truth)
    drive(est, truth, 4.0, 0.4, 0.3, imu=False, gnss_every=10_000)
    assert abs(math.remainder(est.pose.heading - truth.h, 2 * math.pi)) < 1e-6
    assert pos_error(est, truth) < 1e-6
    # heading uncertainty grows faster than with the gyro
    assert est.pose.std_heading_rad > EST.hdt_std_rad


def test_position_std_grows_between_fixes() -> None:
    truth = Truth()
    est = estimator()
    initialised(est, truth)
    s0 = est.pose.std_pos_m
    drive(est, truth, 5.0, 0.5, 0.0, gnss_every=10_000)
    assert est.pose.std_pos_m > 2 * s0


finite_or_not = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 4), finite_or_not, finite_or_not, finite_or_not),
                max_size=40))
def test_garbage_input_never_raises(events: list[tuple[int, float, float, float]]) -> None:
    est = estimator(forward=0.5, latency=0.05, cfg=replace(EST, jump_reinit_count=2))
    t = 0.0
    for kind, a, b, c in events:
        t += 0.02
        if kind == 0:
            est.predict(t, TrackFeedback(t, a, b, MotorFaults.NONE, DriveMode.DRIVE),
                        ImuSample(t, (0.0, 0.0, 0.0), (0.0, 0.0, c)))
        elif kind == 1:
            est.correct_position(GnssPositionENU(t, a, b, 4, c))
        elif kind == 2:
            est.correct_heading(GnssHeading(t, a, True, "HDT"))
        elif kind == 3:
            est.correct_course(GnssVelocity(t, a, b, True, "RMC"))
        else:
            est.predict(a, None, None)
    pose = est.pose
    if pose.valid:
        assert math.isfinite(pose.heading) and -math.pi <= pose.heading < math.pi
