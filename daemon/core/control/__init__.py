"""Path-tracking controllers behind one interface, and the skid-steer mixer.

``make_controller(name, cfg)`` builds one of
fsmc | smc | pid | fuzzy | purepursuit | stanley.
"""

from __future__ import annotations

from collections.abc import Callable

from daemon.config import ControlConfig, VehicleConfig
from daemon.core.control.base import Controller, ControlOutput, VehicleState
from daemon.core.control.fuzzy import FuzzyController
from daemon.core.control.geometric import PurePursuitController, StanleyController
from daemon.core.control.mixing import (
    TrackSpeeds,
    effective_gauge_m,
    limit_lateral_accel,
    mix,
    unmix,
)
from daemon.core.control.pid import PidController
from daemon.core.control.sliding import FsmcController, SmcController

CONTROLLERS: dict[str, Callable[[ControlConfig], Controller]] = {
    c.name: c
    for c in (FsmcController, SmcController, PidController, FuzzyController,
              PurePursuitController, StanleyController)
}


def make_controller(name: str, cfg: ControlConfig,
                    vehicle: VehicleConfig | None = None) -> Controller:
    """The controller called ``name``; ValueError naming the known ones otherwise.

    The vehicle's limits are applied after it (:func:`limit_lateral_accel`, :func:`mix`);
    F-SMC also keeps its command within ``vehicle``'s lateral-acceleration limit (none
    without ``vehicle``).
    """
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        known = ", ".join(CONTROLLERS)
        raise ValueError(f"control.controller: unknown controller {name!r} (known: {known})") \
            from None
    if cls is FsmcController and vehicle is not None:
        return FsmcController(cfg, vehicle.max_lateral_accel_mps2)
    return cls(cfg)


__all__ = [
    "CONTROLLERS",
    "ControlOutput",
    "Controller",
    "FsmcController",
    "FuzzyController",
    "PidController",
    "PurePursuitController",
    "SmcController",
    "StanleyController",
    "TrackSpeeds",
    "VehicleState",
    "effective_gauge_m",
    "limit_lateral_accel",
    "make_controller",
    "mix",
    "unmix",
]
