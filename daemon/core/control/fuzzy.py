"""FUZZY: a Mamdani PD controller on the F-SMC sliding variable."""

from __future__ import annotations

from daemon.config import ControlConfig
from daemon.core.control.base import (
    Controller,
    ControlOutput,
    VehicleState,
    clamp,
    sliding_surface,
    speed_ratio,
)
from daemon.core.control.mamdani import pd_table
from daemon.core.guidance import TrackingError


class FuzzyController(Controller):
    """Mamdani fuzzy control (paper's FUZZY baseline, same membership sets as F-SMC).

    Error ``e = s`` (heading relative to the desired heading of the F-SMC position law,
    with its own ``fuzzy_k_y``), rate ``de = yaw_rate - dphi_d/dt``; normalised
    ``e_n = fuzzy_lambda*e``,
    ``de_n = fuzzy_lambda_de*de``; ``omega = dphi_d/dt - fuzzy_gain*u(e_n, de_n)``
    with ``u`` the 7x7 PD rule base of :mod:`daemon.core.control.mamdani`.  The
    rate term feeds the measured yaw rate back directly, so keep
    ``fuzzy_gain*fuzzy_lambda_de < 1`` (discrete-time stability).
    """

    name = "fuzzy"

    def __init__(self, cfg: ControlConfig) -> None:
        self._k_y = cfg.fuzzy_k_y
        self._v_sched = cfg.schedule_speed_mps
        self._lam = cfg.fuzzy_lambda
        self._lam_de = cfg.fuzzy_lambda_de
        self._gain = cfg.fuzzy_gain
        self._omega_max = cfg.max_yaw_rate_rps
        self._table = pd_table()

    def step(self, err: TrackingError, state: VehicleState, dt: float) -> ControlOutput:
        s, dphi_d = sliding_surface(
            err, state.speed, self._k_y * speed_ratio(state.speed, self._v_sched))
        u = self._table(self._lam * s, self._lam_de * (state.yaw_rate - dphi_d))
        omega = dphi_d - self._gain * u
        return ControlOutput(err.target_speed, clamp(omega, self._omega_max))
