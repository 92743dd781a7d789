"""Cutter deck interlock truth table."""

from __future__ import annotations

import itertools

from daemon.core.safety import deck_allowed
from drivers.values import MachineState as S


def test_deck_truth_table():
    """Of all 7 x 2 x 2 combinations exactly one lets the deck run."""
    combos = itertools.product(S, (False, True), (False, True))
    assert {c for c in combos if deck_allowed(*c)} == {(S.FOLLOWING, True, False)}
