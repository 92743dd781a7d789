"""Live coverage: the same figures as the post-run report, from samples as they come, with
bounded work and memory; the run bookkeeping of the coverage process."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import shapely
from test_coverage_driven import VEHICLE, deck_of, mission  # noqa: F401 (fixture)

from daemon.paths.codec import content_id, dump_path
from daemon.paths.model import ReferencePath
from daemon.planning.coverage.driven import driven_coverage, mission_field
from daemon.service.coverage_process import RunCoverage
from daemon.telemetry import live_coverage
from daemon.telemetry.live_coverage import LiveCoverage

RATE_HZ = 10.0  # the loop's status snapshots


def resampled(path: ReferencePath, speed_mps: float = 1.0, rate_hz: float = RATE_HZ
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The mission driven at ``speed_mps``, sampled at ``rate_hz``: t, x, y, deck."""
    s = np.arange(0.0, float(path.s[-1]), speed_mps / rate_hz)
    x, y = np.interp(s, path.s, path.x), np.interp(s, path.s, path.y)
    on = deck_of(path)
    chord_on = on[:-1] & on[1:]
    i = np.clip(np.searchsorted(path.s, s, side="right") - 1, 0, len(path) - 2)
    return s / speed_mps, x, y, chord_on[i]


def test_live_figures_agree_with_the_report_on_the_same_track(mission: tuple) -> None:  # noqa: F811
    _, path, _ = mission
    model = mission_field(path.planner)
    assert model is not None
    t, x, y, on = resampled(path)
    live = LiveCoverage(model, VEHICLE.deck_width_m)
    for k in range(len(t)):
        live.add(float(t[k]), float(x[k]), float(y[k]), bool(on[k]))
    live.flush(float(t[-1]))
    report = driven_coverage(x, y, on, model, VEHICLE.deck_width_m)
    fig = live.figures()
    assert fig["coverage_pct"] == pytest.approx(report.coverage_pct, abs=0.05)
    assert fig["mown_m2"] == pytest.approx(report.mown_m2, rel=1e-3)
    assert fig["deck_on_m"] == pytest.approx(report.deck_on_m, rel=1e-3)
    # the report counts every piece's shared chord twice; live does not
    assert 0.0 <= fig["overlap_pct"] <= report.overlap_pct
    assert live.as_of_t == pytest.approx(float(t[-1]))


def test_work_and_memory_stay_bounded_over_a_long_run(mission: tuple,  # noqa: F811
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """Ten passes over the mission (hours of samples): each piece unions into a few tiles
    only, the mown geometry does not grow with the passes, the open piece stays short."""
    _, path, _ = mission
    model = mission_field(path.planner)
    assert model is not None
    t, x, y, on = resampled(path)
    rng = np.random.default_rng(1)
    live = LiveCoverage(model, VEHICLE.deck_width_m)
    unions: list[int] = []
    real_union = shapely.union

    def counted(a: object, b: object) -> object:
        unions[-1] += 1
        return real_union(a, b)

    monkeypatch.setattr(live_coverage.shapely, "union", counted)
    vertices = []
    duration = float(t[-1]) + 1.0
    for rep in range(10):
        noise = rng.normal(0.0, 0.01, size=(2, len(t)))  # RTK noise on the estimate
        for k in range(len(t)):
            pieces = live.pieces
            unions.append(0)
            live.add(rep * duration + float(t[k]), float(x[k] + noise[0, k]),
                     float(y[k] + noise[1, k]), bool(on[k]))
            assert live.pieces == pieces or unions[-1] <= 9  # a piece touches <= 3 x 3 tiles
            assert live.open_points <= live_coverage.COMMIT_S * RATE_HZ + 2
        vertices.append(live.vertices())
    assert live.tiles <= live_coverage.MAX_TILES
    assert max(vertices[1:]) <= vertices[0]  # once mown, more passes add nothing
    fig = live.figures()
    assert fig["coverage_pct"] > 99.0 and fig["overlap_pct"] > 800.0  # mown ten times


def test_gaps_and_the_deck_off_are_not_swept(mission: tuple) -> None:  # noqa: F811
    _, path, _ = mission
    model = mission_field(path.planner)
    assert model is not None
    live = LiveCoverage(model, 1.0)
    x0, y0 = model.mowable.representative_point().coords[0]
    live.add(0.0, x0, y0, True)
    live.add(0.1, x0 + 0.1, y0, True)
    live.add(5.0, x0 + 1.0, y0, True)  # 4.9 s later: not joined
    live.add(5.1, x0 + 1.1, y0, False)
    assert live.figures()["mown_m2"] == pytest.approx(0.1, abs=0.01)  # the first chord only
    assert live.as_of_t == pytest.approx(5.1)


def stored(state: Path, path: ReferencePath) -> str:
    data = dump_path(path)
    (state / "paths").mkdir(parents=True, exist_ok=True)
    path_id = content_id(data)
    (state / "paths" / f"{path_id}.json").write_bytes(data)
    return path_id


def test_runs_begin_at_a_start_and_keep_their_figures_after_the_end(
        mission: tuple, tmp_path: Path) -> None:  # noqa: F811
    _, path, _ = mission
    path_id = stored(tmp_path, path)
    runs = RunCoverage(str(tmp_path))
    t, x, y, on = resampled(path)
    assert runs.sample(0.0, "IDLE", path_id, x[0], y[0], False) is False
    assert runs.shown()["state"] == "none"
    assert runs.sample(0.1, "ARMED", path_id, x[0], y[0], False)
    for k in range(300):
        runs.sample(1.0 + t[k], "PAUSED" if 100 <= k < 150 else "FOLLOWING", path_id,
                    x[k], y[k], bool(on[k]))
    assert runs.sample(100.0, "IDLE", path_id, x[299], y[299], False)  # stopped
    ended = runs.shown()
    assert ended["state"] == "ended" and ended["run"] == 1 and ended["mown_m2"] > 0
    assert runs.sample(101.0, "ARMED", path_id, x[0], y[0], False)  # a new start: from 0
    again = runs.shown()
    assert again["run"] == 2 and again["mown_m2"] == 0.0


def test_a_field_missing_on_the_mower_is_found_in_the_state_dir_or_named(
        mission: tuple, tmp_path: Path) -> None:  # noqa: F811
    _, path, field = mission
    moved = {**path.planner, "field": {**path.planner["field"],
                                       "source": "/nowhere/" + field.name}}
    path_id = stored(tmp_path, dataclasses.replace(path, planner=moved))
    runs = RunCoverage(str(tmp_path))
    runs.sample(0.0, "ARMED", path_id, 0.0, 0.0, False)
    assert runs.shown()["state"] == "unavailable" and "nowhere" in runs.shown()["error"]
    (tmp_path / "fields").mkdir()
    shutil.copy(field, tmp_path / "fields" / field.name)
    runs.sample(1.0, "IDLE", path_id, 0.0, 0.0, False)
    runs.sample(2.0, "ARMED", path_id, 0.0, 0.0, False)
    shown = runs.shown()
    assert shown["state"] == "running" and shown["mowable_m2"] > 0
    assert json.dumps(shown)  # JSON-ready for the status reply
