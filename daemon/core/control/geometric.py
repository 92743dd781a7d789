"""Geometric trackers: regulated pure pursuit and Stanley, adapted to skid steer."""

from __future__ import annotations

import math

from daemon.config import ControlConfig
from daemon.core.control.base import Controller, ControlOutput, VehicleState, clamp
from daemon.core.guidance import TrackingError, wrap_angle


class PurePursuitController(Controller):
    """Regulated pure pursuit (after Nav2's RegulatedPurePursuitController).

    Curvature to the lookahead point (body frame x ahead, y left):
    ``gamma = 2*y / (x^2 + y^2)``, ``omega = gamma*v``.  Speed: the guidance
    target, reduced in proportion when the turn radius ``1/|gamma|`` is below
    ``pp_min_radius_m`` (floor ``pp_min_speed_mps``) and in proportion to the
    remaining distance within ``pp_approach_dist_m`` of the end; if omega hits
    the yaw-rate limit, v is lowered so the curvature is kept.
    """

    name = "purepursuit"

    def __init__(self, cfg: ControlConfig) -> None:
        self._min_radius = cfg.pp_min_radius_m
        self._min_speed = cfg.pp_min_speed_mps
        self._approach = cfg.pp_approach_dist_m
        self._omega_max = cfg.max_yaw_rate_rps

    def step(self, err: TrackingError, state: VehicleState, dt: float) -> ControlOutput:
        x, y = err.lookahead_forward_m, err.lookahead_left_m
        d2 = x * x + y * y
        gamma = 2.0 * y / d2 if d2 > 1e-9 else 0.0
        target = err.target_speed
        v = target
        if gamma != 0.0 and 1.0 / abs(gamma) < self._min_radius:
            v = max(v * (1.0 / abs(gamma)) / self._min_radius, self._min_speed)
        if err.remaining_m < self._approach:
            v = max(v * err.remaining_m / self._approach, self._min_speed)
        v = min(v, target)
        omega = gamma * v
        if abs(omega) > self._omega_max:
            v = self._omega_max / abs(gamma)
            omega = clamp(omega, self._omega_max)
        return ControlOutput(v, omega)


class StanleyController(Controller):
    """Stanley steering law with yaw rate as the actuator.

    The steering angle of the Stanley law,
    ``delta = -(heading_error + atan(k*xte / (k_soft + |v|)))``, becomes the
    heading correction to reach: ``omega = v*kappa + k_heading*delta``
    (skid steer has no steering angle; the yaw-rate loop closes it with the
    first-order gain ``k_heading``).  The error is taken at the rotation centre.
    """

    name = "stanley"

    def __init__(self, cfg: ControlConfig) -> None:
        self._k = cfg.stanley_k
        self._k_soft = cfg.stanley_k_soft
        self._k_heading = cfg.stanley_k_heading
        self._omega_max = cfg.max_yaw_rate_rps

    def step(self, err: TrackingError, state: VehicleState, dt: float) -> ControlOutput:
        v = err.target_speed
        delta = -wrap_angle(err.heading_error
                            + math.atan(self._k * err.xte / (self._k_soft + abs(state.speed))))
        omega = v * err.curvature + self._k_heading * delta
        return ControlOutput(v, clamp(omega, self._omega_max))
