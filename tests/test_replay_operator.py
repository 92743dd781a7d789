"""Replay pieces without a recording: operator inference, the replay bus, the GNSS source."""

from __future__ import annotations

import can

from daemon.config import Config
from daemon.core.loop import GuidanceCore
from daemon.recording.replay import OperatorInference, ReadCounts, ReplayBus, ReplayGnss
from drivers.values import DriveMode, GnssFix
from drivers.values import MachineState as S

DRIVE, STOP = int(DriveMode.DRIVE), int(DriveMode.STOP)
GGA = b"$GNGGA,120000.00,3850.2560,N,11508.1120,E,4,12,0.8,20.0,M,-5.0,M,1.0,0000*7A\r\n"


def test_a_run_starts_once_at_the_first_sign_of_it() -> None:
    op = OperatorInference()
    assert op.requests(0.0, [STOP], [S.IDLE]) == []
    assert op.requests(0.5, [DRIVE], []) == [("start", "recorded TRACK_CMD DriveMode DRIVE")]
    assert op.requests(0.52, [DRIVE], [S.FOLLOWING]) == []  # the same run
    assert op.requests(0.6, [DRIVE], [S.FOLLOWING]) == []


def test_a_start_seen_only_in_the_status_and_stop_reset() -> None:
    op = OperatorInference()
    assert op.requests(0.0, [STOP], [S.IDLE]) == []
    assert op.requests(0.1, [STOP], [S.ARMED]) == [("start", "recorded State ARMED")]
    assert op.requests(0.2, [DRIVE], [S.FOLLOWING]) == []
    assert op.requests(3.0, [STOP], [S.FAULT]) == []
    assert op.requests(4.0, [STOP], [S.IDLE]) == [("reset", "recorded State FAULT -> IDLE")]
    assert op.requests(5.0, [DRIVE], [S.FOLLOWING]) == [
        ("start", "recorded TRACK_CMD DriveMode DRIVE")]
    assert op.requests(6.0, [STOP], [S.IDLE]) == [("stop", "recorded State FOLLOWING -> IDLE")]


def test_start_at_replaces_inferred_starts() -> None:
    op = OperatorInference(start_at=[2.0, 0.5])
    assert op.requests(0.0, [DRIVE], [S.FOLLOWING]) == []
    assert op.requests(0.5, [DRIVE], []) == [("start", "--start-at 0.5")]
    assert op.requests(1.0, [STOP], [S.IDLE]) == [("stop", "recorded State FOLLOWING -> IDLE")]
    assert op.requests(2.0, [], []) == [("start", "--start-at 2")]


def test_replay_bus_hands_out_frames_and_latches_error_frames() -> None:
    bus = ReplayBus()
    frames = [can.Message(arbitration_id=0x101, data=bytes(8), is_extended_id=False)
              for _ in range(300)]
    bus.deliver([can.Message(is_error_frame=True), *frames])
    assert len(bus.poll(0.0)) == 256 and bus.bus_fault and bus.counters.error_frames == 1
    assert len(bus.poll(0.02)) == 44 and bus.counters.frames_rx == 300
    bus.clear_fault()
    assert not bus.bus_fault
    assert bus.send(frames[0], 0.02) and bus.counters.frames_tx == 1
    assert bus.take_sent() == [frames[0]] and bus.take_sent() == []


def test_the_status_reply_counts_what_the_replay_bus_counted() -> None:
    bus = ReplayBus()
    core = GuidanceCore(Config(), bus, ReplayGnss(iter(()), ReadCounts(), base_s=0.0))
    core.step(0.0)  # TRACK_CMD, MOWERD_STATUS and IMPLEMENT_CMD go out on the first period
    reported = core.status()["counters"]["bus"]
    assert set(reported) == {"frames_rx", "frames_tx", "rx_errors", "tx_errors", "tx_buffer_full",
                             "error_frames", "bus_off", "opens", "open_failures"}
    assert reported["frames_tx"] == bus.counters.frames_tx == len(bus.take_sent()) > 0
    assert reported["opens"] == 1


def test_replay_gnss_gives_each_read_at_its_tick() -> None:
    counts = ReadCounts()
    reads = iter([(100.0, GGA[:40]), (float("nan"), b"x"), (100.02, GGA[40:]), (100.5, GGA)])
    gnss = ReplayGnss(reads, counts, base_s=100.0)
    assert gnss.poll(0.0) == [] and counts.bad_timestamps == 1
    fixes = gnss.poll(0.02)
    assert len(fixes) == 1 and isinstance(fixes[0], GnssFix) and fixes[0].t_rx == 0.02
    assert gnss.next_time() == 100.5 and gnss.poll(0.48) == []
    assert len(gnss.poll(0.5)) == 1 and gnss.exhausted and gnss.next_time() is None
    assert counts.gnss_reads == 3 and counts.gnss_bytes == 2 * len(GGA)
