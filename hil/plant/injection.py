"""Plant-side fault injection: kinds and the ``KIND@T[+DUR]`` schedule syntax."""

from __future__ import annotations

from dataclasses import dataclass

PLANT_FAULTS = {
    "gnss-dropout": "the receiver sends nothing",
    "rtk-float": "fix quality 5 (float noise and wandering bias)",
    "rtk-single": "fix quality 1 (metre-level error)",
    "gnss-no-fix": "GGA with quality 0 and empty position fields",
    "gnss-position-frozen": "the position stays where it was while the UTC time advances",
    "correction-loss": "RTK corrections stop: age grows, fixed -> float -> single",
    "imu-timeout": "IMU frames stop",
    "feedback-loss": "TRACK_FB frames stop (the motor controller still acts)",
    "motor-overcurrent": "motor controller reports overcurrent and brakes to rest",
    "motor-stall": "motor controller reports a stall and brakes to rest",
    "motor-overtemp": "motor controller reports over-temperature and brakes to rest",
    "can-bus-off": "the plant neither sends nor receives CAN frames",
    "lateral-push": "the machine is pushed sideways, to its left, at PlantParams.push_mps "
                    "(a bump or a slide on a slope; give a duration)",
}
DISTURBANCES = ("lateral-push",)  # no failure: the daemon is to ride these out, not stop


@dataclass(frozen=True, slots=True)
class FaultSpec:
    kind: str
    t_start: float
    duration: float | None = None  # None: until cleared

    @classmethod
    def parse(cls, text: str, known: tuple[str, ...] = tuple(PLANT_FAULTS)) -> FaultSpec:
        """``KIND@T`` or ``KIND@T+DUR`` (seconds); ValueError naming the problem."""
        kind, at, when = text.partition("@")
        if not at:
            raise ValueError(f"fault {text!r}: expected KIND@T[+DUR]")
        if kind not in known:
            raise ValueError(f"fault {text!r}: unknown kind {kind!r} (known: {', '.join(known)})")
        start_s, plus, dur_s = when.partition("+")
        try:
            t_start = float(start_s)
            duration = float(dur_s) if plus else None
        except ValueError:
            raise ValueError(f"fault {text!r}: T and DUR must be seconds") from None
        if not t_start >= 0.0 or (duration is not None and not duration > 0.0):
            raise ValueError(f"fault {text!r}: need T >= 0 and DUR > 0")
        return cls(kind, t_start, duration)
