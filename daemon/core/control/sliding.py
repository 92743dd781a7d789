"""Sliding-mode path tracking: F-SMC (paper section 4) and plain SMC.

Both use the position law of section 4.1 (see
:func:`daemon.core.control.base.sliding_surface`): desired heading
``phi_d = path_heading - atan(k_y * xte)``, sliding variable
``s = heading - phi_d``, and the attitude law of section 4.2 on top.
"""

from __future__ import annotations

import math

from daemon.config import ControlConfig
from daemon.core.control.base import (
    Controller,
    ControlOutput,
    VehicleState,
    clamp,
    sliding_surface,
    speed_ratio,
)
from daemon.core.control.mamdani import epsilon_table, kappa_table
from daemon.core.guidance import TrackingError


class FsmcController(Controller):
    """Fuzzy sliding-mode control (F-SMC).

    ``omega = dphi_d/dt - k*s - eta1*epsilon(s_n) - eta2*kappa(s_n)*s`` with
    ``s_n = lambda*s``; ``epsilon`` (odd, |epsilon| <= 3/4: a fuzzy boundary-layer
    replacement of ``sign(s)``) and ``kappa`` (>= ``fsmc_kappa_min`` > 0, large far
    from the surface) come from the Mamdani tables of
    :mod:`daemon.core.control.mamdani`.  The model/disturbance term of the paper's
    ``u = (CB)^-1(eta1*epsilon + eta2*kappa*s + C*f_hat)`` is the measured sideways
    velocity ``state.lateral_velocity`` (the estimator's drift state): it turns the
    sliding variable into the course (velocity direction) error and enters
    ``dphi_d/dt`` (:func:`~daemon.core.control.base.sliding_surface`); ``CB = 1``
    (omega drives ``s`` directly).  With ``s*epsilon >= 0`` and ``kappa >= 0``,
    ``V = s^2/2`` gives ``V' <= -k s^2`` while omega is not saturated and the drift
    estimate is exact (docs/control.md).  Speed: the guidance target speed.

    The drift estimate enters through a first-order filter (``fsmc_drift_filter_s``, the
    Q-filter of a disturbance observer): the EKF's drift state settles within about 0.1 s
    of moving off, and fed raw, that step turned the machine while it was still
    accelerating, so that the curvature-keeping ramp held its speed back.  Before the
    filter it is weighted by ``w = max(0, 1 - |xte| / fsmc_drift_gate_m)``, the membership
    of the position error in "on the line" (a triangular ZE set): the model term is what
    holds the line against a drift the feedback would leave (``v_y / (v k_y)``, 1-2 cm);
    away from the line the position law's correction outweighs any drift, and the estimate
    is least to be trusted, since a large xte comes from motion the drift model does not
    have (a push, a slide, an offset start) and the EKF's drift state lags it
    (docs/control.md, row 10).

    Given the vehicle's lateral-acceleration limit ``a_lat`` (``make_controller`` with the
    vehicle), the command is kept within what the machine turns at without that limit
    slowing it (:meth:`_limit`): the reaching law asks for no more than the tracks give, so
    a lateral push is corrected at speed instead of by a slowed, tighter turn.
    """

    name = "fsmc"

    def __init__(self, cfg: ControlConfig, max_lateral_accel_mps2: float = math.inf) -> None:
        self._k_y = cfg.sliding_k_y
        self._v_sched = cfg.schedule_speed_mps
        self._k = cfg.sliding_k
        self._lam = cfg.fsmc_lambda
        self._a_lat = max_lateral_accel_mps2
        self._authority = cfg.fsmc_min_authority_rps
        self._eta1 = cfg.fsmc_eta1
        self._eta2 = cfg.fsmc_eta2
        self._kappa_min = cfg.fsmc_kappa_min
        self._omega_max = cfg.max_yaw_rate_rps
        self._epsilon = epsilon_table()
        self._kappa = kappa_table()
        self._drift_tau = cfg.fsmc_drift_filter_s
        self._drift_gate = cfg.fsmc_drift_gate_m
        self._drift = 0.0  # the filtered, gated lateral_velocity

    def step(self, err: TrackingError, state: VehicleState, dt: float) -> ControlOutput:
        on_line = max(0.0, 1.0 - abs(err.xte) / self._drift_gate)
        self._drift += dt / (self._drift_tau + dt) * (on_line * state.lateral_velocity
                                                      - self._drift)
        s, dphi_d = sliding_surface(
            err, state.speed, self._k_y * speed_ratio(state.speed, self._v_sched),
            self._drift)
        sn = self._lam * s
        kappa = max(self._kappa(sn), self._kappa_min)
        omega = dphi_d - (self._k + self._eta2 * kappa) * s - self._eta1 * self._epsilon(sn)
        limit = self._limit(state.speed, err.target_speed, dphi_d)
        return ControlOutput(err.target_speed, clamp(omega, limit))

    def _limit(self, speed: float, target_speed: float, dphi_d: float) -> float:
        """The yaw rate the command is kept within: at the target speed, what the machine
        turns at without the lateral-acceleration limit slowing it, ``a_lat / |v|``; below
        it, where the ramp and not the lateral acceleration limits the turn, more, as
        ``a_lat |v_target| / v^2``; at least ``|dphi_d/dt| + fsmc_min_authority_rps`` (so
        that the reaching condition ``s s' < 0`` still holds at the limit, on a curve driven
        at the speed profile's limit too), and at most ``max_yaw_rate_rps``."""
        v = abs(speed)
        envelope = self._a_lat * max(abs(target_speed), v) / (v * v) if v > 0.0 else math.inf
        return min(self._omega_max, max(envelope, abs(dphi_d) + self._authority))

    def reset(self) -> None:
        self._drift = 0.0


class SmcController(Controller):
    """Plain sliding-mode control: ``omega = dphi_d/dt - k*s - eta*sign(s)``.

    Fixed gains and a discontinuous switching term: it chatters at the loop
    rate once on the surface; F-SMC exists to remove that.
    """

    name = "smc"

    def __init__(self, cfg: ControlConfig) -> None:
        self._k_y = cfg.sliding_k_y
        self._v_sched = cfg.schedule_speed_mps
        self._k = cfg.sliding_k
        self._eta = cfg.smc_eta
        self._omega_max = cfg.max_yaw_rate_rps

    def step(self, err: TrackingError, state: VehicleState, dt: float) -> ControlOutput:
        s, dphi_d = sliding_surface(
            err, state.speed, self._k_y * speed_ratio(state.speed, self._v_sched))
        sign = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
        omega = dphi_d - self._k * s - self._eta * sign
        return ControlOutput(err.target_speed, clamp(omega, self._omega_max))
