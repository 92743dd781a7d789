"""CanInputs: routes every received CAN frame to its decoder and its FrameMonitor.

The loop does ``for msg in bus.poll(now): inputs.feed(msg, now)`` and then reads
``latest_imu`` / ``feedback`` / ``remote`` / ``fuel`` (or drains the queues) and
the link statuses.  A frame that fails its CRC, length or range check is
counted on its monitor and dropped; nothing raises out of :meth:`feed`.

A serial IMU (``[imu] source = "witmotion"``) replaces the IMU frames: its events go
through :meth:`CanInputs.feed_serial_imu` into the same monitors, and IMU frames on the
bus are then ignored (counted in ``ignored``).

REMOTE_CMD is not queued but summarised: :meth:`CanInputs.drain_remote` returns
whether *any* valid frame since the last call asked for an e-stop, a pause or a
resume, so a pulse is never lost, however short and however many frames follow.
"""

from __future__ import annotations

import copy
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

import can
from cantools.database.can import Database

from dbc import load_database
from drivers.e2e import DecodedFrame, E2ECodec, FrameError
from drivers.freshness import FrameMonitor, LinkStatus, worst
from drivers.fuel import fuel_sample
from drivers.imu import ImuAssembler, imu_attitude
from drivers.remote import remote_command
from drivers.tracks import track_feedback
from drivers.values import FuelSample, ImuAttitude, ImuSample, RemoteCommand, TrackFeedback
from drivers.witmotion import ImuEvent

_IMU_FRAMES = ("IMU_ACCEL", "IMU_GYRO", "IMU_ATTITUDE")
_RECEIVED = (*_IMU_FRAMES, "TRACK_FB", "REMOTE_CMD", "FUEL")
# IMU samples kept for the estimator between two loop iterations (100 Hz IMU, >= 20 Hz loop)
_QUEUE = 32


@dataclass(frozen=True, slots=True)
class RemotePeriod:
    """The valid REMOTE_CMD frames since the last drain: the edges any of them asked for."""

    frames: int
    estop: bool  # some frame had EStop = 1
    pause: bool
    resume: bool
    last: RemoteCommand  # the newest frame: the level that holds until a frame changes it


@dataclass(frozen=True, slots=True)
class InputTimeouts:
    """Age limits of the received frames, s (REMOTE_CMD 0: the remote is optional)."""

    imu_s: float  # IMU_ACCEL, IMU_GYRO, IMU_ATTITUDE
    track_fb_s: float  # TRACK_FB
    remote_s: float  # REMOTE_CMD


class CanInputs:
    def __init__(self, timeouts: InputTimeouts, db: Database | None = None, *,
                 imu_on_can: bool = True):
        self._codec = E2ECodec(db or load_database())
        fuel_cycle_s = (self._codec.message("FUEL").cycle_time or 1000) / 1000.0
        limits = {
            "IMU_ACCEL": timeouts.imu_s, "IMU_GYRO": timeouts.imu_s,
            "IMU_ATTITUDE": timeouts.imu_s, "TRACK_FB": timeouts.track_fb_s,
            "REMOTE_CMD": timeouts.remote_s, "FUEL": 3.0 * fuel_cycle_s,
        }
        self.monitors: dict[str, FrameMonitor] = {n: FrameMonitor(n, limits[n]) for n in _RECEIVED}
        self._by_id = {self._codec.frame_id(n): n for n in _RECEIVED
                       if imu_on_can or n not in _IMU_FRAMES}
        imu_cycle_s = (self._codec.message("IMU_ACCEL").cycle_time or 10) / 1000.0
        self._imu = ImuAssembler(pair_window_s=imu_cycle_s / 2)
        self._imu_queue: deque[ImuSample] = deque(maxlen=_QUEUE)
        self._remote_period: RemotePeriod | None = None
        self.latest_imu: ImuSample | None = None
        self.attitude: ImuAttitude | None = None
        self.feedback: TrackFeedback | None = None
        self.remote: RemoteCommand | None = None
        self.fuel: FuelSample | None = None
        self.frames = 0
        self.ignored = 0  # frames that are not inputs of mowerd (its own TX frames, foreign IDs)
        self.error_frames = 0

    def feed(self, msg: can.Message, now: float) -> None:
        """Route one received frame; ``now`` (monotonic s) becomes the record's t_rx."""
        self.frames += 1
        if msg.is_error_frame:
            self.error_frames += 1
            return
        name = None if msg.is_extended_id or msg.is_remote_frame else \
            self._by_id.get(msg.arbitration_id)
        if name is None:
            self.ignored += 1
            return
        monitor = self.monitors[name]
        try:
            frame = self._codec.decode(msg.arbitration_id, bytes(msg.data))
        except FrameError as exc:
            if exc.reason == "crc":
                monitor.crc_error()
            else:
                monitor.decode_error()
            return
        if monitor.frame_ok(now, frame.counter):
            self._accept(name, frame, now, msg.timestamp or now)

    def _accept(self, name: str, frame: DecodedFrame, now: float, stamp: float) -> None:
        if name in ("IMU_ACCEL", "IMU_GYRO"):
            half = self._imu.accel if name == "IMU_ACCEL" else self._imu.gyro
            sample = half(frame, now, stamp)
            if sample is not None:
                self.latest_imu = sample
                self._imu_queue.append(sample)
        elif name == "IMU_ATTITUDE":
            self.attitude = imu_attitude(frame, now)
        elif name == "TRACK_FB":
            self.feedback = track_feedback(frame, now)
        elif name == "REMOTE_CMD":
            cmd = self.remote = remote_command(frame, now)
            seen = self._remote_period or RemotePeriod(0, False, False, False, cmd)
            self._remote_period = RemotePeriod(seen.frames + 1, seen.estop or cmd.estop,
                                               seen.pause or cmd.pause,
                                               seen.resume or cmd.resume, cmd)
        else:
            self.fuel = fuel_sample(frame, now)

    def feed_serial_imu(self, events: Iterable[ImuEvent], now: float) -> None:
        """The serial IMU's events of one poll, through the monitors of the IMU frames: a
        sample counts as a good IMU_ACCEL + IMU_GYRO pair, a damaged packet as a CRC error,
        a value out of range as an undecodable frame, frozen data as a repeated counter."""
        m = self.monitors
        accel, gyro = m["IMU_ACCEL"], m["IMU_GYRO"]
        for event in events:
            verdict, record = event
            if verdict == "sample" and isinstance(record, ImuSample):
                accel.frame_ok(now)
                gyro.frame_ok(now)
                self.latest_imu = record
                self._imu_queue.append(record)
            elif verdict == "attitude" and isinstance(record, ImuAttitude):
                m["IMU_ATTITUDE"].frame_ok(now)
                self.attitude = record
            elif verdict == "corrupt":
                accel.crc_error()
                gyro.crc_error()
            elif verdict == "range":
                accel.decode_error()
                gyro.decode_error()
            elif verdict == "attitude_range":
                m["IMU_ATTITUDE"].decode_error()
            elif verdict == "frozen":
                accel.stuck()
                gyro.stuck()

    def drain_imu(self) -> list[ImuSample]:
        """IMU samples received since the last call, oldest first."""
        out = list(self._imu_queue)
        self._imu_queue.clear()
        return out

    def drain_remote(self) -> RemotePeriod | None:
        """The REMOTE_CMD frames since the last call (None: none), e-stop/pause edges kept."""
        out, self._remote_period = self._remote_period, None
        return out

    def imu_status(self, now: float) -> LinkStatus:
        """Accel and gyro together: the estimator needs both."""
        m = self.monitors
        return worst(m["IMU_ACCEL"].status(now), m["IMU_GYRO"].status(now))

    def track_fb_status(self, now: float) -> LinkStatus:
        return self.monitors["TRACK_FB"].status(now)

    def remote_status(self, now: float) -> LinkStatus:
        return self.monitors["REMOTE_CMD"].status(now)

    def statuses_if_acknowledged(self, now: float) -> tuple[LinkStatus, LinkStatus, LinkStatus]:
        """(IMU, TRACK_FB, REMOTE_CMD) as they would be after :meth:`acknowledge`, which is
        not done: a reset decides on these and acknowledges only if it is accepted."""
        m = {n: copy.deepcopy(self.monitors[n])
             for n in ("IMU_ACCEL", "IMU_GYRO", "TRACK_FB", "REMOTE_CMD")}
        for monitor in m.values():
            monitor.acknowledge()
        return (worst(m["IMU_ACCEL"].status(now), m["IMU_GYRO"].status(now)),
                m["TRACK_FB"].status(now), m["REMOTE_CMD"].status(now))

    def attitude_status(self, now: float) -> LinkStatus:
        return self.monitors["IMU_ATTITUDE"].status(now)

    def fuel_status(self, now: float) -> LinkStatus:
        return self.monitors["FUEL"].status(now)

    def acknowledge(self, *names: str) -> None:
        """Clear the CRC/counter latches of the named monitors (all when none named)."""
        for name in names or _RECEIVED:
            self.monitors[name].acknowledge()
