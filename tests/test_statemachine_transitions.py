"""State machine: every transition, every refusal, latching, and a random-sequence property."""

from __future__ import annotations

import dataclasses

from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from daemon.config import Config
from daemon.core.modes import Refusal, StateMachine, Transition
from daemon.core.safety import SafetyAction, SafetyInputs, SafetySupervisor, SafetyVerdict
from drivers.freshness import LinkStatus as L
from drivers.values import RUN_STATES, FaultCode, MotorFaults
from drivers.values import MachineState as S


def verdict(**changes) -> SafetyVerdict:
    base = SafetyVerdict(action=SafetyAction.NONE, speed_limit_mps=1.0, fault=None,
                         ready=True, rtk_fix_held=True, active=(), reasons=())
    return dataclasses.replace(base, **changes)


def following() -> StateMachine:
    sm = StateMachine()
    assert sm.start(has_path=True).accepted
    assert sm.engage(True).accepted
    return sm


def test_initial_state_is_idle_and_still():
    sm = StateMachine()
    assert sm.state is S.IDLE and sm.fault_code is None and not sm.moving_allowed


def test_start_needs_a_path_and_no_fault_condition():
    sm = StateMachine()
    r = sm.start(has_path=False)
    assert isinstance(r, Refusal) and r.reason == "start refused: no active path"
    r = sm.start(has_path=True, active=(FaultCode.IMU_TIMEOUT, FaultCode.GNSS_TIMEOUT))
    assert r.reason == "start refused: IMU_TIMEOUT, GNSS_TIMEOUT active"
    assert sm.state is S.IDLE
    t = sm.start(has_path=True)
    assert t == Transition(S.IDLE, S.ARMED, "operator start")
    assert sm.start(has_path=True).reason == "start refused: state ARMED"


def test_armed_engages_only_when_ready():
    sm = StateMachine()
    sm.start(has_path=True)
    r = sm.engage(False, "waiting: RTK fix not yet held 1 s")
    assert r.reason == "engage refused: waiting: RTK fix not yet held 1 s"
    assert sm.state is S.ARMED and not sm.moving_allowed
    assert sm.engage(True) == Transition(S.ARMED, S.FOLLOWING, "inputs ready")
    assert sm.moving_allowed


def test_pause_resume_finish_stop():
    sm = following()
    assert sm.pause() == Transition(S.FOLLOWING, S.PAUSED, "operator pause")
    assert sm.pause().reason == "pause refused: state PAUSED"
    assert sm.resume(False, "RTK fix not yet held 1 s").reason == \
        "resume refused: RTK fix not yet held 1 s"
    assert sm.resume(False, "").reason == "resume refused: inputs not ready"
    assert sm.resume(True) == Transition(S.PAUSED, S.FOLLOWING, "operator resume")
    assert sm.finished() == Transition(S.FOLLOWING, S.FINISHED, "end of path")
    assert sm.resume(True).reason == "resume refused: state FINISHED"
    assert sm.start(has_path=True).accepted  # a finished run may be started again
    assert sm.stop() == Transition(S.ARMED, S.IDLE, "operator stop")
    assert sm.stop().reason == "stop refused: state IDLE"


def test_fault_latches_until_reset_and_reset_waits_for_the_cause():
    sm = following()
    t = sm.fault(FaultCode.IMU_TIMEOUT, "IMU link stale")
    assert t == Transition(S.FOLLOWING, S.FAULT, "fault IMU_TIMEOUT: IMU link stale",
                           FaultCode.IMU_TIMEOUT)
    for event in (lambda: sm.start(True), lambda: sm.resume(True), sm.pause, sm.stop,
                  lambda: sm.engage(True), sm.finished):
        assert not event().accepted and sm.state is S.FAULT
    assert sm.stop().reason == "stop refused: state FAULT (use reset)"
    assert sm.fault(FaultCode.OFF_PATH).reason == \
        "fault refused: OFF_PATH is a warning in state FAULT (latched IMU_TIMEOUT)"
    assert sm.fault_code is FaultCode.IMU_TIMEOUT
    assert sm.reset(active=(FaultCode.IMU_TIMEOUT,)).reason == \
        "reset refused: IMU_TIMEOUT persists"
    t = sm.reset(active=(FaultCode.OFF_PATH,))  # another condition: IDLE cannot move anyway
    assert t == Transition(S.FAULT, S.IDLE, "operator reset of IMU_TIMEOUT")
    assert sm.fault_code is None and not sm.moving_allowed


def test_faults_outside_a_run_are_warnings():
    sm = StateMachine()
    r = sm.fault(FaultCode.GNSS_TIMEOUT)
    assert r.reason == "fault refused: GNSS_TIMEOUT is a warning in state IDLE"
    assert sm.fault(FaultCode.ESTOP).reason.startswith("fault refused: ESTOP is not a fault")
    assert sm.reset(()).reason == "reset refused: state IDLE"


def test_estop_latches_from_every_state_until_released():
    for prepare in (StateMachine, following):
        sm = prepare()
        before = sm.state
        assert sm.estop("REMOTE_CMD e-stop") == Transition(before, S.ESTOP,
                                                           "e-stop: REMOTE_CMD e-stop",
                                                           FaultCode.ESTOP)
        assert sm.estop().reason == "estop refused: already in ESTOP"
        assert sm.fault(FaultCode.CAN_BUS).accepted is False and sm.state is S.ESTOP
        assert sm.reset(active=(FaultCode.ESTOP,)).reason == \
            "reset refused: e-stop still engaged"
        assert sm.reset(active=()).to_state is S.IDLE


def test_apply_latches_the_verdict():
    sm = StateMachine()
    sm.start(True)
    assert sm.apply(verdict(ready=False)) is None
    assert sm.apply(verdict()).to_state is S.FOLLOWING
    assert sm.apply(verdict()) is None
    t = sm.apply(verdict(action=SafetyAction.STOP, fault=FaultCode.OFF_PATH,
                         active=(FaultCode.OFF_PATH,), reasons=("cross-track 0.6 m",)))
    assert t.to_state is S.FAULT and t.fault is FaultCode.OFF_PATH
    assert sm.apply(verdict(action=SafetyAction.ESTOP, active=(FaultCode.ESTOP,))).to_state \
        is S.ESTOP


def test_supervisor_and_state_machine_together():
    """A stale IMU during a run latches, survives the IMU coming back, and needs reset + start."""
    cfg = Config()
    sup, sm = SafetySupervisor(cfg), StateMachine()
    inputs = SafetyInputs(state=S.IDLE, gnss_t_rx=0.0, fix_quality=4, correction_age_s=1.0,
                          imu=L.OK, track_fb=L.OK, remote=L.OK, motor_faults=MotorFaults.NONE,
                          remote_estop=False, can_bus_fault=False, estimator_valid=True,
                          gnss_jump_streak=0, overrun_streak=0)
    states = []
    for k in range(300):
        now = k * 0.02
        imu = L.STALE if 100 <= k < 110 else L.OK
        v = sup.evaluate(dataclasses.replace(inputs, state=sm.state, gnss_t_rx=now, imu=imu), now)
        if k == 1:
            assert sm.start(True, v.active).accepted
        sm.apply(v)
        states.append(sm.state)
    assert states[2] is S.ARMED and S.FOLLOWING in states[:100]
    assert states[100] is S.FAULT and states[-1] is S.FAULT  # latched after the IMU recovered
    assert sm.reset(v.active).to_state is S.IDLE


EVENTS = st.sampled_from(["start", "pause", "resume", "stop", "finished", "engage", "reset",
                         "align", "aligned"])


class RandomEvents(RuleBasedStateMachine):
    """Random event sequences never reach FOLLOWING without an operator start after a fault,
    an e-stop or a restart, and every refusal says why."""

    def __init__(self):
        super().__init__()
        self.sm = StateMachine()
        self.started = False  # an accepted operator start since the last fault/estop/restart

    def _check(self, before: S, out) -> None:
        if isinstance(out, Refusal):
            assert out.reason and out.reason.startswith(f"{out.event} refused: ")
            assert out.state is before and self.sm.state is before
        else:
            assert out.from_state is before and out.to_state is self.sm.state
            assert out.reason
        if self.sm.state not in (S.ARMED, S.FOLLOWING, S.PAUSED, S.ALIGNING):
            self.started = False  # a run ended: FOLLOWING again needs a new start

    @rule(event=EVENTS, has_path=st.booleans(), ready=st.booleans(),
          active=st.lists(st.sampled_from(list(FaultCode)[1:]), max_size=2))
    def operator_or_loop_event(self, event, has_path, ready, active):
        before = self.sm.state
        out = {
            "start": lambda: self.sm.start(has_path, active),
            "align": lambda: self.sm.align(has_path, active),
            "aligned": lambda: self.sm.aligned(0.0),
            "pause": self.sm.pause,
            "resume": lambda: self.sm.resume(ready),
            "stop": self.sm.stop,
            "finished": self.sm.finished,
            "engage": lambda: self.sm.engage(ready),
            "reset": lambda: self.sm.reset(active),
        }[event]()
        self._check(before, out)
        if event in ("start", "align") and out.accepted:
            assert before in (S.IDLE, S.FINISHED) and has_path and not active
            self.started = True
        if event == "aligned" and out.accepted:
            assert before is S.ALIGNING and self.sm.state is S.ARMED
        if event == "reset" and out.accepted:
            assert self.sm.state is S.IDLE

    @rule(code=st.sampled_from(list(FaultCode)))
    def fault(self, code):
        before = self.sm.state
        out = self.sm.fault(code)
        if out.accepted:
            assert before in RUN_STATES and self.sm.fault_code is code
        self._check(before, out)

    @rule()
    def estop(self):
        before = self.sm.state
        out = self.sm.estop()
        assert self.sm.state is S.ESTOP
        self._check(before, out)

    @precondition(lambda self: self.sm.state in (S.FAULT, S.ESTOP))
    @rule()
    def reset_while_cause_persists(self):
        cause = self.sm.fault_code
        assert not self.sm.reset(active=(cause,)).accepted

    @rule()
    def restart(self):
        self.sm = StateMachine()
        self.started = False

    @invariant()
    def motion_only_after_operator_start(self):
        if self.sm.moving_allowed:
            assert self.started and self.sm.state in (S.FOLLOWING, S.ALIGNING)
        if self.sm.state is S.FAULT:
            assert self.sm.fault_code not in (None, FaultCode.NONE, FaultCode.ESTOP)


RandomEvents.TestCase.settings = settings(max_examples=150, stateful_step_count=40,
                                          deadline=None)
test_random_event_sequences = RandomEvents.TestCase
