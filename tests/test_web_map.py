"""What the live map is sent: a mission's segments kept through the thinning, and the
mown trail the poller keeps (deck-on poses, runs, emptied when the active path changes)."""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

import numpy as np
from helpers import mission_path

from daemon.paths.codec import dump_path
from daemon.web import geometry
from daemon.web.poller import MOWN_STEP_M, StatusPoller


def test_a_mission_s_segments_index_the_points_drawn() -> None:
    m = mission_path("pivot")  # lane east, pivot by pi at point 50, lane west
    doc = geometry.path_json(dump_path(m))
    assert [(g["kind"], g["direction"], g["deck"]) for g in doc["segments"]] == [
        ("mow", "forward", True), ("turn", "pivot", False), ("mow", "forward", True)]
    pivot = doc["segments"][1]
    assert pivot["start"] == pivot["end"] and doc["points"][pivot["start"]] == [10.0, 0.0]


def test_thinning_keeps_every_segment_s_ends() -> None:
    n = 3 * geometry.MAX_PREVIEW_POINTS + 7
    x = list(np.linspace(0.0, 1000.0, n))
    cuts = [(0, 1001), (1001, 5003), (5003, n - 1)]
    segments = [{"kind": k, "deck": k == "mow", "direction": "forward", "start": a, "end": b}
                for k, (a, b) in zip(("transit", "mow", "turn"), cuts, strict=True)]
    doc = geometry.xy_json(x, [0.0] * n, "long", segments)
    assert len(doc["points"]) <= geometry.MAX_PREVIEW_POINTS + len(cuts) + 1
    for g, (a, b) in zip(doc["segments"], cuts, strict=True):
        assert doc["points"][g["start"]][0] == round(x[a], 3)
        assert doc["points"][g["end"]][0] == round(x[b], 3)


def test_a_version_1_path_has_no_segments() -> None:
    m = mission_path("u")
    doc = geometry.path_json(dump_path(dataclasses.replace(m, segments=())))
    assert doc["segments"] == [] and len(doc["points"]) == len(m.x)


def status(e: float, deck: bool, path: str = "a") -> dict[str, Any]:
    return {"active_path_id": path, "deck_on": deck,
            "pose": {"e_m": e, "n_m": 0.0, "heading_deg": 0.0}}


def test_the_mown_trail_holds_deck_on_runs_and_is_emptied_for_another_path() -> None:
    poller = StatusPoller("/nonexistent.sock")
    step = MOWN_STEP_M / 4
    for i in range(40):  # 10 steps of MOWN_STEP_M, deck on, off for 8 polls, on again
        poller._extend_mown(status(i * step, not 16 <= i < 24))
    points = list(poller.mown)
    assert [p[2] for p in points] == [0, 1, 1, 1, 0, 1, 1, 1]  # two runs
    assert all(b[0] - a[0] >= MOWN_STEP_M for a, b in itertools.pairwise(points))
    assert points[4][0] == 24 * step  # the second run starts where the deck came on
    poller._extend_mown(status(50.0, True, path="b"))
    assert list(poller.mown) == [(50.0, 0.0, 0)] and poller.mown_path == "b"
