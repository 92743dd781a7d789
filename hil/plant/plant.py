"""The SIL plant: vehicle, motor controller and sensors behind a clock-free interface.

Time is simulated and passed in: ``receive(frame_id, data, t)`` queues a frame from
the bus; ``advance(t_until)`` integrates the physics on a fixed grid
(``physics_rate_hz``, >= 200 Hz) up to ``t_until`` and returns every CAN frame and
NMEA sentence the machine put on its wires, each stamped with its time.  A frame
received at t takes effect at the first physics step starting at or after t.
Sensor rates must divide the physics rate.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from dbc import load_database
from drivers.e2e import E2ECodec, FrameError
from drivers.values import MotorFaults
from hil.plant.fuel import FuelParams, FuelTank
from hil.plant.gnss import QUALITY_NONE, QUALITY_RTK_FLOAT, QUALITY_SINGLE, GnssParams, GnssReceiver
from hil.plant.imu import Imu, ImuParams
from hil.plant.injection import PLANT_FAULTS, FaultSpec
from hil.plant.motor_controller import MotorController
from hil.plant.noise import NormalStream
from hil.plant.truth import TruthLog, TruthState
from hil.plant.vehicle import PlantParams, TrackedVehicle
from hil.plant.vibration import Vibration, VibrationParams

DECK_TIMEOUT_S = 0.3  # deck controller: no valid IMPLEMENT_CMD (10 Hz) for 3 cycles -> off
_MOTOR_FAULTS = {"motor-overcurrent": MotorFaults.OVERCURRENT, "motor-stall": MotorFaults.STALL,
                 "motor-overtemp": MotorFaults.OVERTEMP}
_FORCED_QUALITY = {"rtk-float": QUALITY_RTK_FLOAT, "rtk-single": QUALITY_SINGLE,
                   "gnss-no-fix": QUALITY_NONE}


@dataclass(frozen=True)
class SensorsConfig:
    gnss: GnssParams = field(default_factory=GnssParams)
    imu: ImuParams = field(default_factory=ImuParams)
    vibration: VibrationParams = field(default_factory=VibrationParams)
    fuel: FuelParams = field(default_factory=FuelParams)
    truth_rate_hz: float = 50.0


@dataclass(frozen=True, slots=True)
class PlantOutput:
    can_frames: list[tuple[float, int, bytes]]  # (t, frame_id, data)
    nmea: list[tuple[float, bytes]]  # (t, one sentence incl. CR LF)


@dataclass
class PlantStats:
    rx_frames: int = 0
    rx_ignored: int = 0  # frames for other nodes (REMOTE_CMD, MOWERD_STATUS, ...)
    rx_invalid: int = 0  # undecodable IMPLEMENT_CMD or unknown id
    rx_dropped_bus_off: int = 0


class Plant:
    def __init__(self, params: PlantParams, sensors_cfg: SensorsConfig | None = None,
                 seed: int = 0, start: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 keep_truth: bool = True):
        """``start`` = (east m, north m, heading rad) of the rotation centre at t = 0."""
        cfg = sensors_cfg or SensorsConfig()
        self.params, self.sensors_cfg = params, cfg
        rate = params.physics_rate_hz
        self.dt = 1.0 / rate
        self._n_fb = _divider(rate, params.motor.feedback_rate_hz, "motor.feedback_rate_hz")
        self._n_imu = _divider(rate, cfg.imu.rate_hz, "imu.rate_hz")
        self._n_gnss = _divider(rate, cfg.gnss.rate_hz, "gnss.rate_hz")
        self._n_fuel = _divider(rate, cfg.fuel.rate_hz, "fuel.rate_hz")
        self._n_truth = _divider(rate, cfg.truth_rate_hz, "truth_rate_hz")
        rng = np.random.default_rng(seed)
        streams = [NormalStream(g) for g in rng.spawn(6)]
        self.codec = E2ECodec(load_database())
        self.vehicle = TrackedVehicle(params, streams[5], *start)
        self.motor = MotorController(params.motor, self.codec, streams[0])
        self.gnss = GnssReceiver(cfg.gnss, streams[1])
        self.imu = Imu(cfg.imu, streams[2])
        self.vibration = Vibration(cfg.vibration, streams[3])
        self.fuel = FuelTank(cfg.fuel, streams[4])
        self.truth_log = TruthLog(keep=keep_truth)
        self.stats = PlantStats()
        self.deck_on = False
        self._deck_t = -float("inf")  # time of the last valid IMPLEMENT_CMD
        self.active_faults: set[str] = set()
        self._k = 0  # physics steps done; plant time = k * dt
        self._rx: deque[tuple[float, int, bytes]] = deque()
        self._nmea: deque[tuple[float, bytes]] = deque()
        self._fault_events: list[tuple[float, str, bool]] = []
        self._tx_counter: dict[str, int] = {}
        self._bad_crc: dict[str, int] = {}
        self._counter_jump: dict[str, int] = {}
        self._vib = (0.0, 0.0, 0.0)
        self._prev_belt = (0.0, 0.0)
        self._ids = {name: self.codec.frame_id(name) for name in (
            "TRACK_CMD", "TRACK_FB", "IMU_ACCEL", "IMU_GYRO", "IMU_ATTITUDE", "FUEL",
            "REMOTE_CMD", "IMPLEMENT_CMD")}
        self._known_ids = frozenset(m.frame_id for m in load_database().messages)

    # ------------------------------------------------------------------ bus side

    @property
    def t(self) -> float:
        return self._k * self.dt

    def receive(self, frame_id: int, data: bytes, t: float) -> None:
        """A frame from the bus at time ``t``; applied when the physics reaches ``t``."""
        self._rx.append((t, frame_id, bytes(data)))

    def advance(self, t_until: float) -> PlantOutput:
        """Integrate up to ``t_until``; everything emitted in (previous t, t_until]."""
        frames: list[tuple[float, int, bytes]] = []
        veh, motor, dt = self.vehicle, self.motor, self.dt
        rx, events = self._rx, self._fault_events
        limit = t_until + 1e-9
        while (self._k + 1) * dt <= limit:
            t0 = self._k * dt
            while rx and rx[0][0] <= t0 + 1e-9:
                self._apply_frame(*rx.popleft())
            while events and events[0][0] <= t0 + 1e-9:
                _, kind, on = events.pop(0)
                self.set_fault(kind, on)
            if self.deck_on and t0 - self._deck_t > DECK_TIMEOUT_S:
                self.deck_on = False  # the deck controller's own command timeout
            target_l, target_r, rate, brake = motor.targets(t0)
            veh.step(target_l, target_r, rate, brake)
            k = self._k = self._k + 1
            t = k * dt
            if k % self._n_imu == 0:
                self._imu_tick(t, frames)
            if k % self._n_fb == 0 and "feedback-loss" not in self.active_faults:
                self._send(frames, t, "TRACK_FB",
                           motor.feedback_signals(veh.v_left, veh.v_right))
            if k % self._n_gnss == 0:
                self._gnss_tick(t)
            if k % self._n_fuel == 0:
                self._send(frames, t, "FUEL", self.fuel.signals())
            if k % self._n_truth == 0:
                self.truth_log.append(self.truth)
        nmea: list[tuple[float, bytes]] = []
        while self._nmea and self._nmea[0][0] <= limit:
            nmea.append(self._nmea.popleft())
        return PlantOutput(frames, nmea)

    def _apply_frame(self, t: float, frame_id: int, data: bytes) -> None:
        self.stats.rx_frames += 1
        if "can-bus-off" in self.active_faults:
            self.stats.rx_dropped_bus_off += 1
            return
        if frame_id == self._ids["TRACK_CMD"]:
            before = (self.motor.cmd_left, self.motor.cmd_right)
            self.motor.receive(data, t)
            step = max(abs(self.motor.cmd_left - before[0]), abs(self.motor.cmd_right - before[1]))
            if step:
                self.vibration.excite(step)
        elif frame_id == self._ids["IMPLEMENT_CMD"]:
            try:
                self.deck_on = bool(self.codec.decode(frame_id, data).signals["DeckOn"])
                self._deck_t = t
            except FrameError:
                self.stats.rx_invalid += 1
        elif frame_id in self._known_ids:
            self.stats.rx_ignored += 1
        else:
            self.stats.rx_invalid += 1

    def _send(self, frames: list[tuple[float, int, bytes]], t: float, name: str,
              signals: dict) -> None:
        if "can-bus-off" not in self.active_faults:
            frames.append((t, self._ids[name], self._encode(name, signals)))

    def _encode(self, name: str, signals: dict) -> bytes:
        """Encode with this sender's rolling counter, applying injected CRC/counter errors."""
        counter = None
        if self.codec.is_protected(name):
            counter = self._tx_counter.get(name, 0)
            if self._counter_jump.get(name):
                self._counter_jump[name] -= 1
                counter = (counter + 1) & 0xF
            self._tx_counter[name] = (counter + 1) & 0xF
        data = self.codec.encode(name, signals, counter)
        if self._bad_crc.get(name):
            self._bad_crc[name] -= 1
            data = bytes([data[0] ^ 0xFF]) + data[1:]
        return data

    def _imu_tick(self, t: float, frames: list[tuple[float, int, bytes]]) -> None:
        veh, dt = self.vehicle, self._n_imu * self.dt
        belt = (veh.v_left, veh.v_right)
        accel_l = (belt[0] - self._prev_belt[0]) / dt
        accel_r = (belt[1] - self._prev_belt[1]) / dt
        self._prev_belt = belt
        engine_on = self.fuel.engine_running
        self._vib = self.vibration.sample(dt, 0.5 * (abs(belt[0]) + abs(belt[1])), engine_on)
        accel, gyro = self.imu.sample(dt, veh.vx, veh.vy, veh.omega, self._vib)
        self.fuel.update(dt, veh.traction_power_w(accel_l, accel_r), self.deck_on,
                         self.imu.body_accel[0])
        if "imu-timeout" in self.active_faults:
            return
        self._send(frames, t, "IMU_ACCEL", accel)
        self._send(frames, t, "IMU_GYRO", gyro)
        if self.sensors_cfg.imu.attitude:
            self._send(frames, t, "IMU_ATTITUDE", self.imu.attitude(veh.heading))

    def _gnss_tick(self, t: float) -> None:
        veh = self.vehicle
        ve, vn = veh.velocity_enu
        sentences = self.gnss.epoch(t, veh.e, veh.n, veh.heading, ve, vn, veh.omega)
        if "gnss-dropout" not in self.active_faults:
            self._nmea.extend(sentences)

    # ------------------------------------------------------------------ state

    @property
    def truth(self) -> TruthState:
        v, m = self.vehicle, self.motor
        return TruthState(self.t, v.e, v.n, v.heading, v.v_left, v.v_right, v.vx, v.vy,
                          v.omega, m.cmd_left, m.cmd_right, int(m.mode), self.gnss.quality,
                          self.fuel.level_mm, self._vib[2])

    # ------------------------------------------------------------------ faults & remote

    def schedule_fault(self, spec: FaultSpec) -> None:
        """Switch ``spec.kind`` on at ``spec.t_start`` (and off after ``spec.duration``)."""
        if spec.kind not in PLANT_FAULTS:
            raise ValueError(f"unknown plant fault {spec.kind!r}")
        self._fault_events.append((spec.t_start, spec.kind, True))
        if spec.duration is not None:
            self._fault_events.append((spec.t_start + spec.duration, spec.kind, False))
        self._fault_events.sort(key=lambda ev: ev[0])

    def set_fault(self, kind: str, active: bool) -> None:
        """Switch a fault on/off now (see ``PLANT_FAULTS``)."""
        if kind not in PLANT_FAULTS:
            raise ValueError(f"unknown plant fault {kind!r}")
        if active:
            self.active_faults.add(kind)
        else:
            self.active_faults.discard(kind)
        if kind in _MOTOR_FAULTS:
            flag = _MOTOR_FAULTS[kind]
            self.motor.injected = self.motor.injected | flag if active \
                else self.motor.injected & ~flag
        elif kind in _FORCED_QUALITY:
            forced = [_FORCED_QUALITY[k] for k in _FORCED_QUALITY if k in self.active_faults]
            self.gnss.forced_quality = min(forced) if forced else None
        elif kind == "gnss-position-frozen":
            self.gnss.freeze_position = active
        elif kind == "correction-loss":
            self.gnss.corrections_lost_at = self.t if active else None
        elif kind == "lateral-push":
            self.vehicle.push_mps = self.params.push_mps if active else 0.0

    def inject_bad_crc(self, frame_name: str, count: int = 1) -> None:
        """The next ``count`` ``frame_name`` frames the plant sends carry a wrong CRC."""
        self._check_protected(frame_name)
        self._bad_crc[frame_name] = self._bad_crc.get(frame_name, 0) + count

    def inject_counter_jump(self, frame_name: str) -> None:
        """The next ``frame_name`` frame skips one counter value."""
        self._check_protected(frame_name)
        self._counter_jump[frame_name] = self._counter_jump.get(frame_name, 0) + 1

    def _check_protected(self, frame_name: str) -> None:
        if frame_name not in self._ids or not self.codec.is_protected(frame_name):
            raise ValueError(f"{frame_name!r} is not an E2E-protected frame the plant sends")

    def remote_frame(self, estop: bool, pause: bool, resume: bool,
                     t: float) -> tuple[float, int, bytes]:
        """A REMOTE_CMD frame as the operator remote sends it (own counter, CRC)."""
        signals = {"EStop": int(estop), "Pause": int(pause), "Resume": int(resume)}
        return t, self._ids["REMOTE_CMD"], self._encode("REMOTE_CMD", signals)


def _divider(physics_hz: float, rate_hz: float, name: str) -> int:
    n = physics_hz / rate_hz
    if rate_hz <= 0.0 or abs(n - round(n)) > 1e-9:
        raise ValueError(f"{name} = {rate_hz} Hz must divide physics_rate_hz = {physics_hz} Hz")
    return round(n)

