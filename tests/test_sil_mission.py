"""A mission driven in the SIL, segment by segment: the deck only on mowing segments, a
reversing leg backed down facing the way the machine came, a pivot turned on the spot with
heading progress (no NO_PROGRESS while the machine stands and turns)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import mission_path
from sil_rig import BASE, S, configured, run

from hil import scenarios

CFG = configured(BASE, vehicle={"reverse_turns": True, "pivot_turns": True})


def drive(turn: str, controller: str = "fsmc") -> tuple[dict[str, np.ndarray], list, str]:
    cfg = configured(CFG, control={"controller": controller})
    r = run(cfg, scenario=scenarios.from_path(turn, mission_path(turn)), duration=80.0)
    states = [k.state for k in r.op.ticks]
    return r.result.series, states, r.result.stop_reason


@pytest.mark.parametrize("controller", ["fsmc", "smc", "pid", "fuzzy", "purepursuit", "stanley"])
def test_a_cusp_is_backed_down_in_reverse(controller: str) -> None:
    a, states, _ = drive("cusp", controller)
    assert S.FINISHED in states and S.FAULT not in states
    x, heading, xte = a["e"], a["heading"], a["xte"]
    end = int(np.argmax(x))
    assert x[end] > 9.5 and x[-1] < 0.6  # out to the cusp, back to the start
    back = slice(end + 25, len(x) - 25)
    facing = np.abs(np.angle(np.exp(1j * heading[back])))
    assert facing.max() < 0.2, "backing west, the machine faces east"
    assert np.nanmax(np.abs(xte[back])) < 0.1
    assert a["deck_on"][back].mean() > 0.9  # the reversing leg is a mow segment


def test_a_pivot_turns_on_the_spot_with_the_deck_off() -> None:
    a, states, _ = drive("pivot")
    assert S.FINISHED in states and S.FAULT not in states
    x, y, heading = a["e"], a["n"], a["heading"]
    turning = np.flatnonzero(np.abs(np.angle(np.exp(1j * (heading - math.pi / 2)))) < 0.3)
    assert len(turning)
    assert np.hypot(x[turning] - 10.0, y[turning]).max() < 0.3  # on the spot
    assert not a["deck_on"][turning].any()
    assert x[-1] < 0.6 and abs(np.angle(np.exp(1j * (heading[-1] - math.pi)))) < 0.15


def test_a_mission_s_turn_runs_with_the_deck_off() -> None:
    a, states, _ = drive("u")
    assert S.FINISHED in states
    turn = (a["e"] > 10.3) & (a["state"] == float(int(S.FOLLOWING)))
    lane = (a["e"] > 2) & (a["e"] < 8) & (a["state"] == float(int(S.FOLLOWING)))
    assert turn.any() and not a["deck_on"][turn].any()
    assert a["deck_on"][lane].mean() > 0.95
