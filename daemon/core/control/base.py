"""The one controller interface: tracking error + vehicle state + dt in, (v, omega) out."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

from daemon.core.guidance import TrackingError, wrap_angle


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Measured motion of the vehicle (from the pose estimate)."""

    speed: float  # m/s along the body x axis, positive forward
    yaw_rate: float  # rad/s, CCW positive
    lateral_velocity: float = 0.0  # m/s, body y (left positive), the estimator's drift state


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """Body-frame command: forward speed and yaw rate (CCW positive)."""

    v: float  # m/s
    omega: float  # rad/s


class Controller(ABC):
    """A path-tracking law.  ``step`` is pure apart from the controller's own memory."""

    name: str = ""

    @abstractmethod
    def step(self, err: TrackingError, state: VehicleState, dt: float) -> ControlOutput:
        """One control period; ``dt`` > 0 is the time since the previous step in seconds."""

    def reset(self) -> None:  # noqa: B027 -- a no-op default for stateless laws
        """Forget internal memory (integrators, filters); call when (re-)engaging."""


def clamp(x: float, limit: float) -> float:
    """Clamp x to [-limit, limit]."""
    return limit if x > limit else (-limit if x < -limit else x)


def speed_ratio(speed: float, schedule_speed: float) -> float:
    """The gain schedule's factor ``r = schedule_speed / |speed|``, 1 at or below it.

    The lateral kinematics are ``xte' = v sin(he)``, so ``xte'' ~ v*omega``: a yaw-rate
    law with a gain G on xte and H on the heading error gives
    ``xte'' = -v*G*xte - H*xte'``.  Its stiffness grows with v, its damping does not, and
    at field speed the lateral loop outruns the heading loop under it (and the
    actuator's lag and slew).  Multiplying every gain on xte by ``r`` keeps ``v*G`` at its
    value at ``schedule_speed``: the same lateral time constants at any speed above it
    (below it the gains stay as set; raising them would amplify the RTK noise).
    """
    v = abs(speed)
    return schedule_speed / v if v > schedule_speed else 1.0


CRAB_MIN_SPEED_MPS = 0.2  # below it the crab angle is taken at this speed (no division by 0)


def sliding_surface(err: TrackingError, speed: float, k_y: float,
                    lateral_velocity: float = 0.0) -> tuple[float, float]:
    """Position law of paper section 4.1 and its sliding variable.

    Desired course ``phi_d = path_heading - atan(k_y * xte)`` (steer back towards
    the path, saturating at 90 degrees far away).  Returns ``(s, dphi_d/dt)`` with
    ``s = heading + beta - phi_d`` (wrapped), where ``beta = atan(v_y / v)`` is the crab
    angle of a sideways velocity ``v_y`` (``lateral_velocity``; 0 gives the heading
    form: s = heading - phi_d), so that the paper's phi, the direction of the velocity,
    is what is steered.  ``dphi_d/dt`` is analytic along the Frenet kinematics with the
    sideways velocity, ``d(xte)/dt = v sin(he) + v_y cos(he)``,
    ``d(path_heading)/dt = kappa (v cos(he) - v_y sin(he)) / (1 - kappa xte)`` (no
    numerical differentiation, so no derivative noise); ``beta`` is taken as constant
    (the drift changes slowly against the heading loop).
    """
    he = err.heading_error
    ky_xte = k_y * err.xte
    beta = math.atan(lateral_velocity / max(abs(speed), CRAB_MIN_SPEED_MPS)) \
        if lateral_velocity else 0.0
    s = wrap_angle(he + beta + math.atan(ky_xte))
    denom = 1.0 - err.curvature * err.xte
    if denom < 0.2:  # inside the centre of curvature: the Frenet frame is singular
        denom = 0.2
    c, sn = math.cos(he), math.sin(he)
    dpath = err.curvature * (speed * c - lateral_velocity * sn) / denom
    dxte = speed * sn + lateral_velocity * c
    dphi_d = dpath - k_y * dxte / (1.0 + ky_xte * ky_xte)
    return s, dphi_d
