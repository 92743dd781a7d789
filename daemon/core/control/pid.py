"""PID path tracking (the paper's baseline controller)."""

from __future__ import annotations

import math

from daemon.config import ControlConfig
from daemon.core.control.base import Controller, ControlOutput, VehicleState, clamp, speed_ratio
from daemon.core.guidance import TrackingError


class PidController(Controller):
    """PID on the lateral error of a preview point, plus curvature feed-forward.

    ``e = xte + L*sin(heading_error)`` (L = ``pid_preview_m``: blends cross-track
    and heading error), ``omega = v*kappa - (kp*e + ki*integral(e) + kd*de/dt)``.
    ``de/dt`` is analytic from the measured motion
    (``v*sin(he) + L*cos(he)*(yaw_rate - kappa*v)``), not a noisy difference.
    Anti-windup: the integrator is clamped to ``pid_integral_limit`` and frozen
    while the output is saturated in the direction the error would push it.
    Speed schedule (:func:`~daemon.core.control.base.speed_ratio`, ``r``): kp, ki and kd
    times r and L divided by r, which leaves ``xte'' = v*omega`` with the same
    coefficients as at ``schedule_speed_mps``.
    """

    name = "pid"

    def __init__(self, cfg: ControlConfig) -> None:
        self._kp = cfg.pid_kp
        self._ki = cfg.pid_ki
        self._kd = cfg.pid_kd
        self._preview = cfg.pid_preview_m
        self._i_limit = cfg.pid_integral_limit
        self._v_sched = cfg.schedule_speed_mps
        self._omega_max = cfg.max_yaw_rate_rps
        self._integral = 0.0

    def reset(self) -> None:
        self._integral = 0.0

    def step(self, err: TrackingError, state: VehicleState, dt: float) -> ControlOutput:
        he = err.heading_error
        v = state.speed
        r = speed_ratio(v, self._v_sched)
        preview = self._preview / r
        e = err.xte + preview * math.sin(he)
        de = v * math.sin(he) + preview * math.cos(he) * (state.yaw_rate - err.curvature * v)
        feedforward = err.target_speed * err.curvature
        pd = r * (self._kp * e + self._kd * de)
        ki = r * self._ki
        candidate = clamp(self._integral + e * dt, self._i_limit)
        raw = feedforward - pd - ki * candidate
        saturated = abs(raw) > self._omega_max
        # conditional integration: keep the new integral unless it deepens the saturation
        if not saturated or abs(candidate) < abs(self._integral):
            self._integral = candidate
        omega = feedforward - pd - ki * self._integral
        return ControlOutput(err.target_speed, clamp(omega, self._omega_max))
