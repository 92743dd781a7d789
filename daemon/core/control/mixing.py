"""Skid-steer mixing: body (v, omega) <-> left/right track speeds.

``v_l = v - omega*B/2``, ``v_r = v + omega*B/2`` with ``B`` the effective gauge
(the geometric gauge times ``control.effective_gauge_factor`` >= 1: slipping
tracks turn the body less than the ideal differential-drive model says, which
is the same as a wider instantaneous-centre-of-rotation spacing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from daemon.config import ControlConfig, VehicleConfig
from daemon.core.control.base import ControlOutput


@dataclass(frozen=True, slots=True)
class TrackSpeeds:
    left_mps: float
    right_mps: float
    scale: float  # 1.0 = unsaturated; < 1: v and omega were scaled down together


def effective_gauge_m(vehicle: VehicleConfig, control: ControlConfig) -> float:
    return vehicle.track_gauge_m * control.effective_gauge_factor


def mix(out: ControlOutput, gauge_m: float, max_track_speed_mps: float) -> TrackSpeeds:
    """Track speeds for ``out``; if a track would exceed the limit, scale v and omega
    by the same factor so the path curvature omega/v is preserved.  A non-finite
    command gives zero speeds (scale 0)."""
    half = 0.5 * out.omega * gauge_m
    left = out.v - half
    right = out.v + half
    peak = max(abs(left), abs(right))
    if not math.isfinite(peak):
        return TrackSpeeds(0.0, 0.0, 0.0)
    if peak <= max_track_speed_mps:
        return TrackSpeeds(left, right, 1.0)
    scale = max_track_speed_mps / peak
    return TrackSpeeds(left * scale, right * scale, scale)


def limit_lateral_accel(out: ControlOutput, max_lateral_accel_mps2: float) -> ControlOutput:
    """``out`` with v and omega scaled by the same factor (the curvature omega/v kept) so
    that the lateral acceleration ``|v*omega|`` stays within the limit.

    The speed profile keeps ``v^2*kappa`` of the *path* within it; this does the same
    for the curvature the controller asks for, which is larger while it steers back to
    the path (a 0.3 m offset start at 1.5 m/s asks for 0.67 /m, ~1 m/s^2 at full speed):
    the machine slows through the correction and speeds up again on the line
    (Nav2's regulated pure pursuit does this for its own curvature).  A pivot (v = 0)
    has no lateral acceleration and is left as it is.
    """
    a = abs(out.v * out.omega)
    if not a > max_lateral_accel_mps2:  # also a NaN: mix() turns it into zero speeds
        return out
    scale = math.sqrt(max_lateral_accel_mps2 / a)
    return ControlOutput(out.v * scale, out.omega * scale)


def unmix(left_mps: float, right_mps: float, gauge_m: float) -> ControlOutput:
    """Body motion of the given track speeds (inverse of :func:`mix` without limits)."""
    return ControlOutput(0.5 * (left_mps + right_mps), (right_mps - left_mps) / gauge_m)
