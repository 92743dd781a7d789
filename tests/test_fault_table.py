"""The fault reaction table: complete, used by the supervisor, and shown in docs/safety.md."""

from __future__ import annotations

import dataclasses

import pytest
from test_safety_rules import NOW, RULES, healthy, warmed

from daemon import config_docs
from daemon.config import Config
from daemon.core.modes import StateMachine
from daemon.core.safety import FAULT_TABLE, FAULTS, ResetRule, SafetyAction
from drivers.freshness import LinkStatus
from drivers.values import FaultCode
from drivers.values import MachineState as S


def test_every_fault_code_has_exactly_one_row() -> None:
    codes = [row.code for row in FAULT_TABLE]
    assert sorted(codes) == sorted(FaultCode) and len(codes) == len(set(codes))
    assert all(row.condition and row.reaction for row in FAULT_TABLE)


def test_an_estop_always_latches_and_no_fault_does_nothing() -> None:
    assert all(row.latches for row in FAULT_TABLE if row.action is SafetyAction.ESTOP)
    none = FAULTS[FaultCode.NONE]
    assert none.action is SafetyAction.NONE and not none.latches and none.reaction == "-"


def test_reserved_codes_have_their_rows() -> None:
    for code in (FaultCode.GNSS_STALE, FaultCode.NO_PROGRESS, FaultCode.PAST_PATH_END):
        assert FAULTS[code].action is SafetyAction.STOP


@pytest.mark.parametrize(("change", "code"), [r[1:] for r in RULES], ids=[r[0] for r in RULES])
def test_each_rule_acts_as_its_row_says(change, code) -> None:
    v = warmed().evaluate(healthy(**change), NOW)
    assert v.active[0] is code and v.action is FAULTS[code].action


def test_a_changed_row_changes_the_reaction(monkeypatch: pytest.MonkeyPatch) -> None:
    """The table is the one copy: make IMU_TIMEOUT an e-stop and the supervisor e-stops."""
    row = dataclasses.replace(FAULTS[FaultCode.IMU_TIMEOUT], action=SafetyAction.ESTOP)
    monkeypatch.setitem(FAULTS, FaultCode.IMU_TIMEOUT, row)
    v = warmed().evaluate(healthy(imu=LinkStatus.STALE), NOW)
    assert v.action is SafetyAction.ESTOP and v.fault is None


def _change_row(monkeypatch: pytest.MonkeyPatch, code: FaultCode, **change: object) -> None:
    monkeypatch.setitem(FAULTS, code, dataclasses.replace(FAULTS[code], **change))


def test_a_row_that_does_not_latch_stops_only_while_present(
        monkeypatch: pytest.MonkeyPatch) -> None:
    _change_row(monkeypatch, FaultCode.IMU_CRC, latches=False)
    sup = warmed()
    v = sup.evaluate(healthy(imu=LinkStatus.CRC), NOW)
    assert v.action is SafetyAction.STOP and v.active == (FaultCode.IMU_CRC,) and v.fault is None
    assert "while present, not latched" in FAULTS[FaultCode.IMU_CRC].reaction
    v = sup.evaluate(healthy(imu=LinkStatus.CRC, gnss_jump_streak=3), NOW)
    assert v.fault is FaultCode.GNSS_JUMP  # the first that latches


def test_a_row_that_creeps_caps_the_speed(monkeypatch: pytest.MonkeyPatch) -> None:
    _change_row(monkeypatch, FaultCode.GNSS_STALE, action=SafetyAction.CREEP, latches=False)
    v = warmed().evaluate(healthy(gnss_stale="UTC time repeating"), NOW)
    assert v.action is SafetyAction.CREEP and v.fault is None
    assert v.speed_limit_mps == Config().rtk.creep_speed_mps
    assert v.reasons == ("UTC time repeating",) and not v.ready


def test_reset_wording_follows_the_reset_rule() -> None:
    assert FAULTS[FaultCode.ESTOP].reset is ResetRule.ESTOP_RELEASED
    sm = StateMachine()
    sm.estop("test")
    assert sm.reset([FaultCode.ESTOP]).reason == "reset refused: e-stop still engaged"
    sm = StateMachine()
    sm.start(True)
    sm.fault(FaultCode.IMU_TIMEOUT)
    assert sm.state is S.FAULT
    assert sm.reset([FaultCode.IMU_TIMEOUT]).reason == "reset refused: IMU_TIMEOUT persists"


def test_docs_safety_md_is_current() -> None:
    assert config_docs.main(["--check"]) == 0, "run: python -m daemon.config_docs"
    doc = config_docs.SAFETY_DOC_PATH.read_text()
    for row in FAULT_TABLE:
        assert f"| {int(row.code)} | {row.code.name} |" in doc


def test_updated_doc_replaces_only_the_block() -> None:
    begin, end = config_docs.SAFETY_BEGIN, config_docs.SAFETY_END
    text = f"# Safety\n\nprose before\n\n{begin}\nSTALE BLOCK\n{end}\n\nafter\n"
    new = config_docs.updated_safety_doc(text)
    assert new.startswith("# Safety\n\nprose before\n\n") and new.endswith("\n\nafter\n")
    assert "STALE BLOCK" not in new and config_docs.updated_safety_doc(new) == new
    assert config_docs.SAFETY_BEGIN in config_docs.updated_safety_doc("# Safety\n")
