"""The in-process SIL harness of the tests/test_sil_*.py: the daemon's real loop against the
plant on the simulated clock, an operator that records every tick and runs timed actions, the
checks every latched stop shares, and the long run (conftest.py's ``ten_minute_run``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from helpers import SIL_TOML

from daemon.config import Config, load_config
from daemon.core.loop import GuidanceCore
from drivers.values import DriveMode, FaultCode, MachineState
from hil import scenarios
from hil.plant.plant import Plant
from hil.plant.vehicle import PlantParams
from hil.sil import SilOptions, SilResult, parse_faults, run_sil

BASE = load_config(SIL_TOML)
PERIOD = 1.0 / BASE.loop.rate_hz
T_FAULT = 4.0  # the machine follows at full speed by then (start at 0.5 s, engage ~1.5 s)
AT_REST = 0.01  # m/s of true speed
S = MachineState


def configured(cfg: Config = BASE, **sections: dict[str, Any]) -> Config:
    """``cfg`` with some keys replaced: ``configured(timeouts={"gnss_s": 0.3})``."""
    return dataclasses.replace(cfg, **{
        name: dataclasses.replace(getattr(cfg, name), **keys) for name, keys in sections.items()})


@dataclass(frozen=True)
class TickRecord:
    """What the daemon decided and what the plant received, once per loop iteration."""

    t: float
    state: MachineState
    fault: FaultCode | None
    mode: DriveMode  # the TRACK_CMD mode sent this tick
    left: float
    right: float
    plant_deck_on: bool  # the deck as the plant's IMPLEMENT_CMD receiver has it
    motor_cmd_timeout: bool  # the plant's motor controller saw no command for 200 ms
    position_fix_t: float | None
    xte: float | None  # the daemon's own cross-track error estimate while it tracks


Action = Callable[[GuidanceCore, Plant, float], None]


@dataclass
class Operator:
    """The ``on_tick`` callback: records every tick and runs timed actions once each."""

    actions: list[tuple[float, Action]]
    ticks: list[TickRecord] = field(default_factory=list)
    replies: list[tuple[float, str, dict[str, Any]]] = field(default_factory=list)

    def __call__(self, core: GuidanceCore, plant: Plant, now: float) -> None:
        while self.actions and now >= self.actions[0][0] - 1e-9:
            self.actions.pop(0)[1](core, plant, now)
        cmd = core.tick.command
        self.ticks.append(TickRecord(now, core.sm.state, core.sm.fault_code, cmd.mode,
                                     cmd.left_mps, cmd.right_mps, plant.deck_on,
                                     plant.motor.cmd_timeout, core.tick.position_fix_t,
                                     core.tick.tracking.xte if core.tick.tracking else None))

    def request(self, *cmds: str) -> Action:
        def act(core: GuidanceCore, _plant: Plant, now: float) -> None:
            for cmd in cmds:
                self.replies.append((now, cmd, core.request(cmd, now, peer="test")))
        return act


def plant_fault(kind: str, on: bool) -> Action:
    def act(_core: GuidanceCore, plant: Plant, _now: float) -> None:
        plant.set_fault(kind, on)
    return act


@dataclass
class Run:
    result: SilResult
    op: Operator
    cfg: Config

    @property
    def t(self) -> np.ndarray:
        return self.result.series["t"]

    @property
    def speed(self) -> np.ndarray:
        return self.result.series["speed"]

    def index(self, t: float) -> int:
        return int(np.searchsorted(self.t, t - 1e-9))

    def first(self, pred: Callable[[TickRecord], bool], after: float = 0.0) -> int:
        for i in range(self.index(after), len(self.op.ticks)):
            if pred(self.op.ticks[i]):
                return i
        raise AssertionError("condition never met")

    def reply(self, cmd: str, t: float) -> dict[str, Any]:
        return next(r for tr, c, r in self.op.replies if c == cmd and abs(tr - t) < PERIOD)


def run(cfg: Config, *, faults: tuple[str, ...] = (), actions: Sequence[tuple[float, Action]] = (),
        duration: float = 12.0, scenario: scenarios.Scenario | None = None,
        plant: PlantParams | None = None, op: Operator | None = None, **options: Any) -> Run:
    op = op or Operator(sorted(actions, key=lambda a: a[0]))
    result = run_sil(cfg, scenario or scenarios.straight(speed_mps=0.5),
                     plant or PlantParams.g33(),
                     SilOptions(seed=1, faults=parse_faults(faults), max_duration_s=duration,
                                end_at_rest_s=None, **options),
                     on_tick=op)
    assert len(op.ticks) == len(result.series["t"])
    return Run(result, op, cfg)


def reset_and_start(op: Operator) -> Action:
    return op.request("reset", "start")


def assert_latched_stop(r: Run, code: FaultCode, *, restart_at: float, resume: bool = True,
                        mode: DriveMode = DriveMode.STOP, state: MachineState = S.FAULT,
                        deck_via_bus: bool = True) -> int:
    """The checks every row shares; returns the index of the detecting tick."""
    ticks, speed, t = r.op.ticks, r.speed, r.t
    i0 = r.index(T_FAULT)
    assert ticks[i0].state is S.FOLLOWING and speed[i0] > 0.4, "not at full speed before"
    assert all(k.state is not S.FAULT and k.state is not S.ESTOP for k in ticks[:i0])

    det = r.first(lambda k: k.state in (S.FAULT, S.ESTOP), after=T_FAULT)
    t_det = t[det]
    assert ticks[det].state is state
    assert ticks[det].fault is code, f"latched {ticks[det].fault}, expected {code.name}"
    i_restart = r.index(restart_at)
    held = ticks[det:i_restart]
    assert all(k.state is state and k.fault is code for k in held), "fault not latched"

    # at rest within stop_within_s of the detection, and still until the operator restarts
    i_rest = det + int(np.argmax(speed[det:] < AT_REST))
    assert speed[i_rest] < AT_REST
    assert t[i_rest] - t_det <= r.cfg.safety.stop_within_s, (
        f"at rest {t[i_rest] - t_det:.3f} s after detection")
    assert np.all(speed[i_rest:i_restart] < AT_REST), "moved again without reset + start"

    # TRACK_CMD mode: ESTOP at once for an e-stop; otherwise the ramp ends in STOP in time
    if mode is DriveMode.ESTOP:
        assert ticks[det].mode is DriveMode.ESTOP
        assert ticks[det].left == 0.0 and ticks[det].right == 0.0
        assert all(k.mode is DriveMode.ESTOP for k in held)
    else:
        i_mode = r.index(t_det + r.cfg.safety.stop_within_s)
        assert all(k.mode is DriveMode.STOP for k in ticks[i_mode:i_restart])
        assert all(abs(k.left) <= abs(ticks[det - 1].left) + 1e-9 for k in held), "sped up"
    assert not any(k.mode is DriveMode.DRIVE for k in ticks[i_rest:i_restart])

    # the deck: off in the daemon at the detecting tick, and at the plant's IMPLEMENT receiver
    deck = r.result.series["deck_on"]
    assert deck[i0] == 1.0 and not np.any(deck[det:i_restart])
    if deck_via_bus:  # the frame takes effect at the plant's next physics step
        assert not any(k.plant_deck_on for k in ticks[det + 1:i_restart])

    if not resume:
        return det
    # reset + start resumes
    assert r.reply("reset", restart_at)["ok"], r.reply("reset", restart_at)
    assert r.reply("start", restart_at)["ok"], r.reply("start", restart_at)
    assert ticks[-1].state is S.FOLLOWING and speed[-1] > 0.3, "did not resume"
    return det


@dataclass(frozen=True)
class LongRun:
    cfg: Config
    scenario: scenarios.Scenario
    result: SilResult
    cpu_s: float  # the process's CPU time for the run (printed by a test, never asserted)


def long_run() -> LongRun:
    """The ``laps`` scenario to its end (ten laps of the 5 m circle, 314 m at 0.5 m/s: ~11
    simulated minutes) with the real daemon loop over python-can ``virtual`` and NMEA through
    a pty, on the example SIL config (BASE), seed 3."""
    scenario = scenarios.laps(speed_mps=BASE.control.speed_mps,
                              lat_accel=BASE.vehicle.max_lateral_accel_mps2)
    cpu = time.process_time()
    result = run_sil(BASE, scenario, PlantParams.g33(), SilOptions(seed=3))
    return LongRun(BASE, scenario, result, time.process_time() - cpu)
