"""The track-drive port: the configured adapter behind it, the native one by default."""

from __future__ import annotations

import dataclasses

import pytest
from helpers import can_frame

from daemon.config import Config, ConfigError, TracksConfig, parse_config
from daemon.core.tracks import ADAPTERS, make_track_drive
from drivers.can_inputs import CanInputs, InputTimeouts
from drivers.freshness import LinkStatus
from drivers.values import DriveMode, FaultCode

INPUTS = InputTimeouts(imu_s=0.05, track_fb_s=0.1, remote_s=0.0)


def test_the_native_adapter_is_the_default_and_every_config_choice_has_a_builder() -> None:
    assert Config().tracks.adapter == "mowerd"
    choices = next(f for f in dataclasses.fields(TracksConfig)
                   if f.name == "adapter").metadata["choices"]
    assert set(choices) == set(ADAPTERS)


def test_an_unknown_adapter_is_a_config_error_naming_the_key() -> None:
    with pytest.raises(ConfigError, match=r"tracks\.adapter: 'x' is not one of"):
        parse_config({"tracks": {"adapter": "x"}})


def test_native_drive_commands_track_cmd_and_reads_track_fb_through_can_inputs() -> None:
    inputs = CanInputs(INPUTS)
    drive = make_track_drive(Config(), inputs)
    frames = drive.command(0.2, 0.2, DriveMode.DRIVE, 0.02)
    assert frames is not None and [f.arbitration_id for f in frames] == [0x100]
    assert drive.last.mode is DriveMode.DRIVE and 0.0 < drive.last.left_mps <= 0.2
    assert drive.status(0.0) is LinkStatus.NEVER and drive.feedback is None
    fb = can_frame("TRACK_FB", {"LeftSpeed": 0.1, "RightSpeed": 0.1, "ActualMode": 1,
                                "FaultOvercurrent": 0, "FaultStall": 0, "FaultOverTemp": 0,
                                "FaultCmdTimeout": 0}, 0)
    assert not drive.feed(fb, 1.0)  # a CanInputs frame
    inputs.feed(fb, 1.0)
    assert drive.feedback is not None and drive.feedback.left_mps == pytest.approx(0.1)
    assert drive.status(1.05) is LinkStatus.OK and drive.status(1.2) is LinkStatus.STALE
    assert drive.counters() == {"encode_errors": 0, "guard_trips": 0, "clamps": 0}


@pytest.mark.parametrize("adapter", ["odrive", "vesc", "cia402"])
def test_a_native_controller_on_the_bus_is_the_wrong_protocol_for_every_adapter(
        adapter: str) -> None:
    """A track controller that speaks dbc/mowerd.dbc sends TRACK_FB: each adapter names it
    (cia402 too: before, it only saw its SDO go unanswered, TRACK_UNKNOWN_NODE) and leaves
    the frame to CanInputs."""
    cfg = parse_config({"tracks": {"adapter": adapter, "drivetrain": {
        "gear_ratio": 20.0, "sprocket_radius_m": 0.1}}})
    drive = make_track_drive(cfg, CanInputs(INPUTS))
    fb = can_frame("TRACK_FB", {"LeftSpeed": 0.0, "RightSpeed": 0.0, "ActualMode": 0,
                                "FaultOvercurrent": 0, "FaultStall": 0, "FaultOverTemp": 0,
                                "FaultCmdTimeout": 0}, 0)
    assert not drive.feed(fb, 0.0)
    problem = drive.problem()
    assert problem is not None and problem[0] is FaultCode.TRACK_PROTOCOL
    assert 'set tracks.adapter = "mowerd"' in problem[1]
