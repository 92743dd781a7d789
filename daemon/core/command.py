"""Turning a safety action into the track command actually sent.

* STOP: a commanded deceleration to zero at ``vehicle.max_decel_mps2`` per
  track, both tracks scaled by the same factor so the machine keeps its
  curvature while it slows, then ``DriveMode.STOP``.  ``load_config`` checks
  that a stop from ``vehicle.max_track_speed_mps`` fits in ``safety.stop_within_s``.
* ESTOP: zero at once, ``DriveMode.ESTOP``.
* CREEP: forward speed capped, yaw rate scaled with it (curvature kept).
"""

from __future__ import annotations

from drivers.values import DriveMode, TrackCommand

STOPPED = TrackCommand(0.0, 0.0, DriveMode.STOP)
ESTOPPED = TrackCommand(0.0, 0.0, DriveMode.ESTOP)


def stop_step(last: TrackCommand, decel_mps2: float, dt: float) -> TrackCommand:
    """The next command of a controlled stop that began from (or continues) ``last``.

    The faster track loses ``decel_mps2 * dt`` of speed, the slower one the same
    fraction; once the faster one would reach zero the result is STOPPED.  A stop that
    has gone out in STOP mode stays STOPPED (the track driver ramps the speeds it carries
    down): a DRIVE after it would drive a motor controller that the STOP re-armed.
    """
    if last.mode is DriveMode.ESTOP:
        return ESTOPPED
    if last.mode is DriveMode.STOP:
        return STOPPED
    peak = max(abs(last.left_mps), abs(last.right_mps))
    step = decel_mps2 * dt
    if not peak > step:  # also catches NaN: never keep driving on a bad value
        return STOPPED
    scale = (peak - step) / peak
    return TrackCommand(last.left_mps * scale, last.right_mps * scale, DriveMode.DRIVE)


def stop_time_s(last: TrackCommand, decel_mps2: float) -> float:
    """How long :func:`stop_step` takes to bring ``last`` to rest."""
    return max(abs(last.left_mps), abs(last.right_mps)) / decel_mps2


def creep_limit(v_mps: float, omega_radps: float, v_max_mps: float) -> tuple[float, float]:
    """Cap |v| at ``v_max_mps`` and scale omega by the same factor, keeping curvature omega/v.

    A pivot turn (v == 0) keeps its omega: it does not move the machine off its spot.
    """
    speed = abs(v_mps)
    if speed <= v_max_mps:
        return v_mps, omega_radps
    scale = v_max_mps / speed
    return v_mps * scale, omega_radps * scale
