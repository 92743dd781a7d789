"""IMU frames -> records: IMU_ACCEL + IMU_GYRO pair into an ImuSample, IMU_ATTITUDE alone.

CRC and counter checks happen before these functions see a frame
(:class:`drivers.e2e.E2ECodec` and :class:`drivers.freshness.FrameMonitor`).
"""

from __future__ import annotations

from drivers.e2e import DecodedFrame
from drivers.values import ImuAttitude, ImuSample


def imu_attitude(frame: DecodedFrame, t_rx: float) -> ImuAttitude:
    s = frame.signals
    return ImuAttitude(t_rx=t_rx, heading_deg=float(s["Heading"]), roll_deg=float(s["Roll"]),
                       pitch_deg=float(s["Pitch"]), valid=bool(s["AttitudeValid"]))


class ImuAssembler:
    """Pairs an IMU_ACCEL with the IMU_GYRO of the same IMU cycle.

    The IMU sends both frames back to back every cycle; a pair is complete when
    the second one arrives within ``pair_window_s`` of the first.  An unpaired
    frame is replaced by the next frame of its kind.
    The sample's ``t_rx`` is the receive time of the later frame.

    Pairing compares ``stamp`` (default: ``t_rx``): the caller passes the bus's own
    receive timestamp there, because ``t_rx`` is the loop's poll time and a pair
    split across two polls would otherwise look a whole loop period apart.
    """

    def __init__(self, pair_window_s: float = 0.01):
        self.pair_window_s = pair_window_s
        # (stamp, t_rx, xyz) of the half waiting for its partner
        self._accel: tuple[float, float, tuple[float, float, float]] | None = None
        self._gyro: tuple[float, float, tuple[float, float, float]] | None = None

    def accel(self, frame: DecodedFrame, t_rx: float,
              stamp: float | None = None) -> ImuSample | None:
        s = frame.signals
        xyz = (float(s["AccelX"]), float(s["AccelY"]), float(s["AccelZ"]))
        self._accel = (t_rx if stamp is None else stamp, t_rx, xyz)
        return self._pair()

    def gyro(self, frame: DecodedFrame, t_rx: float,
             stamp: float | None = None) -> ImuSample | None:
        s = frame.signals
        xyz = (float(s["GyroX"]), float(s["GyroY"]), float(s["GyroZ"]))
        self._gyro = (t_rx if stamp is None else stamp, t_rx, xyz)
        return self._pair()

    def _pair(self) -> ImuSample | None:
        if self._accel is None or self._gyro is None:
            return None
        (s_a, t_a, accel), (s_g, t_g, gyro) = self._accel, self._gyro
        if abs(s_a - s_g) > self.pair_window_s:
            # keep only the newer half; the older one can no longer be paired
            if s_a < s_g:
                self._accel = None
            else:
                self._gyro = None
            return None
        self._accel = self._gyro = None
        return ImuSample(t_rx=max(t_a, t_g), accel=accel, gyro=gyro)
