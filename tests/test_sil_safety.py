"""In-process SIL: every row of the safety table, against the plant, on the simulated clock.

Each test runs the daemon's real loop (``GuidanceCore`` over a python-can
``virtual`` bus and NMEA bytes through a pty) on a straight 60 m path at
0.5 m/s, injects one fault at ``T_FAULT`` while the machine follows at full
speed, and checks with the plant's ground truth that

* the named fault latches (and stays latched, even after the cause is gone),
* the machine is at rest (true speed < 0.01 m/s) within ``safety.stop_within_s``
  of the tick that detected it,
* TRACK_CMD carries the expected drive mode (STOP after a controlled stop,
  ESTOP at once for an e-stop) and the deck got IMPLEMENT_CMD DeckOn = 0,
* nothing moves again until the operator's reset + start, after which the run
  resumes.

The limit of each row comes from the loaded ``daemon/examples/sil.toml`` with
``dataclasses.replace``; where a row has a limit it is varied and the detection
time is checked against it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from sil_rig import (
    AT_REST,
    BASE,
    PERIOD,
    T_FAULT,
    Action,
    Operator,
    Run,
    S,
    TickRecord,
    assert_latched_stop,
    configured,
    plant_fault,
    reset_and_start,
    run,
)

from daemon.core.loop import GuidanceCore
from drivers.values import DriveMode, FaultCode
from hil import scenarios
from hil.plant.plant import DECK_TIMEOUT_S, Plant
from hil.sil import REMOTE_PERIOD_S

# ---------------------------------------------------------------- GNSS


@pytest.mark.parametrize("limit", [0.3, 1.0])
def test_gnss_timeout_stops_and_latches(limit: float) -> None:
    op = Operator([])
    op.actions = [(10.0, reset_and_start(op))]
    cfg = configured(timeouts={"gnss_s": limit})
    r = run(cfg, faults=(f"gnss-dropout@{T_FAULT}+3",), op=op, duration=14.0)
    det = assert_latched_stop(r, FaultCode.GNSS_TIMEOUT, restart_at=10.0)
    silence = r.t[det] - r.op.ticks[det].position_fix_t
    assert limit < silence <= limit + PERIOD + 1e-9


# ---------------------------------------------------------------- RTK

CREEP = 0.15
DEBOUNCE = 2.0


def _speed_cmd(k: TickRecord) -> float:
    return 0.5 * (k.left + k.right)


def _fix_spells(r: Run) -> tuple[int, int]:
    """Indices of the first degraded tick after T_FAULT and of the next RTK-fixed one."""
    q = r.result.series["fix_quality"]
    bad = r.index(T_FAULT) + int(np.argmax(q[r.index(T_FAULT):] != 4))
    good = bad + int(np.argmax(q[bad:] == 4))
    assert q[bad] != 4 and q[good] == 4 and good > bad
    return bad, good


@pytest.mark.parametrize("kind", ["rtk-float", "rtk-single"])
def test_rtk_degraded_policy_creep_caps_speed_without_fault(kind: str) -> None:
    cfg = configured(rtk={"policy": "creep", "creep_speed_mps": CREEP, "debounce_s": DEBOUNCE})
    r = run(cfg, faults=(f"{kind}@{T_FAULT}+3",), duration=14.0)
    ticks, t, speed = r.op.ticks, r.t, r.speed
    bad, good = _fix_spells(r)
    engaged = r.first(lambda k: k.state is S.FOLLOWING)
    assert all(k.state is S.FOLLOWING and k.fault is None for k in ticks[engaged:])

    full_again = r.first(lambda k: _speed_cmd(k) > CREEP + 0.05, after=t[bad])
    assert t[full_again] - t[good] >= DEBOUNCE - PERIOD, "full speed before the fix held"
    assert t[full_again] - t[good] <= DEBOUNCE + 2 * PERIOD
    assert all(_speed_cmd(k) <= CREEP + 1e-9 for k in ticks[bad:full_again])
    settled = r.index(t[bad] + 1.0)
    assert np.all(speed[settled:full_again] <= CREEP + 0.03)
    assert np.all(speed[settled:full_again] > 0.5 * CREEP), "creep stopped the machine"
    deck = r.result.series["deck_on"]
    assert not np.any(deck[bad:full_again]) and deck[-1] == 1.0
    assert speed[-1] > 0.4


@pytest.mark.parametrize("kind", ["rtk-float", "rtk-single"])
def test_rtk_degraded_policy_stop_latches_rtk_lost(kind: str) -> None:
    op = Operator([])
    restart = 7.0  # the fix is back at ~6.05 s: ARMED must wait until it held DEBOUNCE
    op.actions = [(restart, reset_and_start(op))]
    cfg = configured(rtk={"policy": "stop", "debounce_s": DEBOUNCE})
    r = run(cfg, faults=(f"{kind}@{T_FAULT}+2",), op=op, duration=14.0)
    det = assert_latched_stop(r, FaultCode.RTK_LOST, restart_at=restart)
    bad, good = _fix_spells(r)
    assert det - bad <= 1  # the first degraded epoch stops the machine
    engage = r.first(lambda k: k.state is S.FOLLOWING, after=restart)
    assert r.op.ticks[r.index(restart) + 1].state is S.ARMED
    assert r.t[engage] - r.t[good] >= DEBOUNCE - PERIOD


def test_rtk_flapping_never_full_speed_never_stop_go() -> None:
    """Fixed/float alternating every 0.5 s: creeps the whole time, back to full speed after."""
    cfg = configured(rtk={"policy": "creep", "creep_speed_mps": CREEP, "debounce_s": 1.0})
    flap_end = 10.0
    actions = [(T_FAULT + 0.5 * i, plant_fault("rtk-float", i % 2 == 0))
               for i in range(int((flap_end - T_FAULT) / 0.5))]
    r = run(cfg, actions=actions, duration=14.0)
    ticks, t, speed = r.op.ticks, r.t, r.speed
    q = r.result.series["fix_quality"]
    bad = r.index(T_FAULT) + int(np.argmax(q[r.index(T_FAULT):] != 4))
    flips = np.count_nonzero(np.diff(q[bad:r.index(flap_end)]) != 0)
    assert flips >= 10, "the fix did not flap"
    last_good = 1 + int(np.nonzero(q != 4)[0][-1])  # the fix is back for good
    assert T_FAULT < r.t[last_good] < flap_end + 0.2
    engaged = r.first(lambda k: k.state is S.FOLLOWING)
    assert all(k.state is S.FOLLOWING and k.fault is None for k in ticks[engaged:])
    full_again = r.first(lambda k: _speed_cmd(k) > CREEP + 0.05, after=t[bad])
    assert t[full_again] >= t[last_good] + 1.0 - PERIOD
    assert all(_speed_cmd(k) <= CREEP + 1e-9 for k in ticks[bad:full_again])
    settled = r.index(t[bad] + 1.0)
    assert np.all(speed[settled:full_again] <= CREEP + 0.03)
    assert np.all(speed[settled:full_again] > 0.5 * CREEP), "stop-go"
    assert speed[-1] > 0.4


@pytest.mark.parametrize("max_age", [2.0, 4.0])
def test_correction_age_policy_creep_acts_as_float(max_age: float) -> None:
    cfg = configured(rtk={"policy": "creep", "creep_speed_mps": CREEP,
                          "max_correction_age_s": max_age})
    r = run(cfg, faults=(f"correction-loss@{T_FAULT}",), duration=T_FAULT + max_age + 3.0)
    ticks, t = r.op.ticks, r.t
    slow = r.first(lambda k: _speed_cmd(k) <= CREEP + 1e-9, after=T_FAULT)
    # the plant still reports RTK fixed (it drops to float only after 10 s of lost corrections)
    assert np.all(r.result.series["fix_quality"][r.index(T_FAULT):] == 4)
    # the age was 0.2 .. 1.2 s when the corrections stopped (saw-tooth) and grows from there
    assert T_FAULT + max_age - 1.2 - PERIOD <= t[slow] <= T_FAULT + max_age + 0.2
    assert all(_speed_cmd(k) <= CREEP + 1e-9 for k in ticks[slow:])
    assert all(k.state is S.FOLLOWING and k.fault is None for k in ticks[slow:])
    assert not np.any(r.result.series["deck_on"][slow:])


def test_correction_age_policy_stop_latches() -> None:
    op = Operator([])
    op.actions = [(8.0, plant_fault("correction-loss", False)), (10.0, reset_and_start(op))]
    cfg = configured(rtk={"policy": "stop", "max_correction_age_s": 2.0})
    r = run(cfg, faults=(f"correction-loss@{T_FAULT}",), op=op, duration=15.0)
    assert_latched_stop(r, FaultCode.CORRECTION_AGE, restart_at=10.0)


# ---------------------------------------------------------------- CAN links


@pytest.mark.parametrize(("kind", "key", "code"), [
    ("imu-timeout", "imu_s", FaultCode.IMU_TIMEOUT),
    ("feedback-loss", "track_fb_s", FaultCode.TRACK_FB_TIMEOUT),
])
@pytest.mark.parametrize("scale", [1.0, 3.0])
def test_stale_link_stops(kind: str, key: str, code: FaultCode, scale: float) -> None:
    limit = getattr(BASE.timeouts, key) * scale
    op = Operator([])
    op.actions = [(8.0, reset_and_start(op))]
    r = run(configured(timeouts={key: limit}), faults=(f"{kind}@{T_FAULT}+1",), op=op)
    det = assert_latched_stop(r, code, restart_at=8.0)
    # last frame at <= T_FAULT (IMU 100 Hz, TRACK_FB 50 Hz); stale once older than the limit
    assert limit - 0.02 - PERIOD <= r.t[det] - T_FAULT <= limit + 2 * PERIOD


def _inject(what: str, frame: str) -> Action:
    def act(_core: GuidanceCore, plant: Plant, _now: float) -> None:
        if what == "crc":
            plant.inject_bad_crc(frame)
        else:
            plant.inject_counter_jump(frame)
    return act


@pytest.mark.parametrize(("what", "frame", "code"), [
    ("crc", "IMU_ACCEL", FaultCode.IMU_CRC),
    ("crc", "IMU_GYRO", FaultCode.IMU_CRC),
    ("counter", "IMU_ACCEL", FaultCode.IMU_COUNTER),
    ("counter", "IMU_GYRO", FaultCode.IMU_COUNTER),
    ("crc", "TRACK_FB", FaultCode.TRACK_FB_CRC),
    ("counter", "TRACK_FB", FaultCode.TRACK_FB_COUNTER),
    ("crc", "REMOTE_CMD", FaultCode.REMOTE_CRC),
    ("counter", "REMOTE_CMD", FaultCode.REMOTE_COUNTER),
])
def test_one_corrupt_frame_stops(what: str, frame: str, code: FaultCode) -> None:
    """One bad frame is enough (no limit to configure): it latches until reset."""
    op = Operator([])
    op.actions = [(T_FAULT, _inject(what, frame)), (7.0, reset_and_start(op))]
    r = run(BASE, op=op, duration=11.0)
    det = assert_latched_stop(r, code, restart_at=7.0)
    cycle = REMOTE_PERIOD_S if frame == "REMOTE_CMD" else 0.02
    assert r.t[det] - T_FAULT <= cycle + 2 * PERIOD  # the next frame of that kind


# ---------------------------------------------------------------- motor controller


@pytest.mark.parametrize(("kind", "code"), [
    ("motor-overcurrent", FaultCode.MOTOR_OVERCURRENT),
    ("motor-stall", FaultCode.MOTOR_STALL),
    ("motor-overtemp", FaultCode.MOTOR_OVERTEMP),
])
def test_motor_fault_bits_stop(kind: str, code: FaultCode) -> None:
    op = Operator([])
    op.actions = [(T_FAULT, plant_fault(kind, True)), (5.5, op.request("reset")),
                  (6.0, plant_fault(kind, False)), (8.0, reset_and_start(op))]
    r = run(BASE, op=op)
    det = assert_latched_stop(r, code, restart_at=8.0)
    assert r.t[det] - T_FAULT <= 0.02 + 2 * PERIOD  # the next TRACK_FB
    assert r.reply("reset", 5.5) == {"ok": False, "state": "FAULT",
                                    "error": f"reset refused: {code.name} persists"}


def test_can_bus_off_stops_and_motor_controller_times_out() -> None:
    """The plant drops off the bus: the daemon sees its inputs go stale (IMU first, 50 ms)
    and the motor controller, hearing no TRACK_CMD, brakes the tracks after 200 ms."""
    op = Operator([])
    op.actions = [(8.0, reset_and_start(op))]
    r = run(BASE, faults=(f"can-bus-off@{T_FAULT}+1",), op=op)
    # the deck receiver hears nothing while the bus is off: no DeckOn=0 can reach it, so
    # the deck controller's own command timeout switches it off
    assert_latched_stop(r, FaultCode.IMU_TIMEOUT, restart_at=8.0, deck_via_bus=False)
    deck_off = r.first(lambda k: not k.plant_deck_on, after=T_FAULT)
    assert r.t[deck_off] - T_FAULT <= DECK_TIMEOUT_S + 2 * PERIOD
    timeout = r.first(lambda k: k.motor_cmd_timeout, after=T_FAULT)
    assert 0.2 - PERIOD <= r.t[timeout] - T_FAULT <= 0.2 + PERIOD
    assert r.speed[timeout] > 0.4  # the tracks ran on commands until then
    rest = timeout + int(np.argmax(r.speed[timeout:] < AT_REST))
    v0 = 0.5  # at 1.5 m/s^2 (motor stop decel) plus the track lag
    assert r.t[rest] - r.t[timeout] <= v0 / 1.5 + 0.15


def test_daemon_dies_motor_controller_stops_tracks() -> None:
    """No more TRACK_CMD at all (the daemon process is gone): the tracks stop on the
    motor controller's 200 ms command timeout."""
    def die(core: GuidanceCore, _plant: Plant, _now: float) -> None:
        core.step = lambda now: None  # type: ignore[method-assign]
    r = run(BASE, actions=[(T_FAULT, die)], duration=6.0)
    timeout = r.first(lambda k: k.motor_cmd_timeout, after=T_FAULT)
    assert 0.2 - PERIOD <= r.t[timeout] - T_FAULT <= 0.2 + PERIOD
    rest = timeout + int(np.argmax(r.speed[timeout:] < AT_REST))
    assert r.speed[rest] < AT_REST and r.t[rest] - r.t[timeout] <= 0.5 / 1.5 + 0.15
    assert np.all(r.speed[rest:] < AT_REST)


# ---------------------------------------------------------------- guidance


def _slope(lateral: float) -> Action:
    """A wet side slope: the machine slides sideways at ``lateral`` m/s while it moves."""
    def act(_core: GuidanceCore, plant: Plant, _now: float) -> None:
        plant.vehicle.p = dataclasses.replace(plant.vehicle.p, lateral_disturbance_mps=lateral)
    return act


@pytest.mark.parametrize("limit", [0.2, 0.4])
def test_cross_track_error_stops_off_path(limit: float) -> None:
    """From T_FAULT the machine slides sideways faster than any controller can hold it.

    Nobody drives it back, so after a reset the start far off the path is refused with the
    distance as its reason (the engagement check) instead of driving."""
    op = Operator([])
    op.actions = [(T_FAULT, _slope(0.6)), (6.0, _slope(0.0)), (8.0, reset_and_start(op))]
    # engage limit below where the stop leaves it (0.44 m off at the 0.2 m limit)
    r = run(configured(safety={"max_xte_m": limit, "engage_max_distance_m": 0.3}), op=op,
            duration=10.0)
    det = assert_latched_stop(r, FaultCode.OFF_PATH, restart_at=8.0, resume=False)
    before = r.op.ticks[det - 1].xte
    assert before is not None and abs(before) <= limit < abs(r.op.ticks[det].xte)
    # the true error is larger: the slide is not in the odometry, only GNSS (10 Hz, 50 ms
    # latency) sees it, so the estimate trails the truth (the EKF's innovation check lets
    # the slide in within a few fixes)
    assert limit <= abs(r.result.series["xte"][det]) <= limit + 0.25
    assert r.reply("reset", 8.0)["ok"]
    refused = r.reply("start", 8.0)
    assert not refused["ok"] and "m from the path" in refused["error"], refused
    assert r.op.ticks[-1].state is S.IDLE
    assert np.all(r.speed[det + int(np.argmax(r.speed[det:] < AT_REST)):] < AT_REST)


# ---------------------------------------------------------------- loop timing


@pytest.mark.parametrize("limit", [3, 8])
def test_loop_overrun_streak_stops(limit: int) -> None:
    """Honest overruns: the harness makes each iteration's (simulated) work take 1.5 periods,
    the daemon's RateKeeper counts the streak and the loop hands it to the supervisor."""
    op = Operator([])
    op.actions = [(8.0, reset_and_start(op))]
    cfg = configured(loop={"overrun_streak_limit": limit})
    r = run(cfg, faults=(f"loop-overrun@{T_FAULT}+1",), op=op)
    det = assert_latched_stop(r, FaultCode.LOOP_OVERRUN, restart_at=8.0)
    # the streak the loop hands over is the one at the end of the previous iteration:
    # the (limit + 1)-th slow iteration sees `limit` overruns in a row
    assert det - r.index(T_FAULT) == limit


STALL_CODES = {"mowerd": FaultCode.MOTOR_CMD_TIMEOUT, "odrive": FaultCode.MOTOR_CMD_TIMEOUT,
               "cia402": FaultCode.MOTOR_CMD_TIMEOUT,
               "vesc": FaultCode.LOOP_OVERRUN}  # a VESC does not report its app timeout


@pytest.mark.parametrize("adapter", list(STALL_CODES))
@pytest.mark.parametrize(("speed", "stall"), [(0.5, 1.0), (1.0, 0.5), (1.0, 1.0)],
                         ids=["0.5mps-1s", "1mps-0.5s", "1mps-1s"])
def test_a_stalled_daemon_latches_and_does_not_drive_the_stopped_tracks_again(
        adapter: str, speed: float, stall: float) -> None:
    """The daemon stopped while driving (SIGSTOP) for longer than the drive's own command
    timeout, which stops the tracks (or is stopping them); once mowerd runs again it latches
    the first fault of that iteration (LOOP_OVERRUN among them) and stops, and from then on
    the tracks only slow down.

    The observed case (CI's vcan tier, native adapter): the stop ramp resumed from the speed
    last commanded, so it sent STOP carrying that speed, which re-armed the latched motor
    controller, then DRIVE at the ramp's next speed: the tracks moved.  A VESC, which does
    not latch, and an ODrive, which a STOP re-armed, followed even the STOP frame's speed
    (0.76 m/s after a stall at 1 m/s)."""
    op = Operator([])
    op.actions = [(8.0, reset_and_start(op))]
    cfg = configured(control={"speed_mps": speed}, tracks={"adapter": adapter})
    r = run(cfg, faults=(f"loop-stall@{T_FAULT}+{stall}",), op=op,
            scenario=scenarios.straight(speed_mps=speed))
    det = assert_latched_stop(r, STALL_CODES[adapter], restart_at=8.0)
    assert r.t[det] - T_FAULT >= stall  # the first iteration after the stall
    slowing = r.speed[det:r.index(8.0)]
    assert float(np.max(np.diff(slowing))) < 1e-3, "the tracks sped up after the stall"


# ---------------------------------------------------------------- e-stop


@pytest.mark.parametrize("remote_s", [0.0, 0.5])
def test_remote_estop_zero_at_once_latched(remote_s: float) -> None:
    op = Operator([])
    op.actions = [(5.0, op.request("reset")), (7.0, op.request("reset", "start"))]
    cfg = configured(timeouts={"remote_s": remote_s})
    r = run(cfg, faults=(f"estop@{T_FAULT}+2",), op=op)
    det = assert_latched_stop(r, FaultCode.ESTOP, restart_at=7.0, mode=DriveMode.ESTOP,
                              state=S.ESTOP)
    assert r.t[det] - T_FAULT <= REMOTE_PERIOD_S + PERIOD + 1e-9
    assert r.reply("reset", 5.0) == {"ok": False, "state": "ESTOP",
                                    "error": "reset refused: e-stop still engaged"}
    rest = det + int(np.argmax(r.speed[det:] < AT_REST))
    print(f"e-stop: at rest {r.t[rest] - r.t[det]:.3f} s after detection")
    assert r.t[rest] - r.t[det] <= 0.4  # ESTOP: 6 m/s^2 behind the 80 ms track lag
