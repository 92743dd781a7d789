"""Prepared paths: vectorised tables, O(1) hand-over to the loop, bounded work per update."""

from __future__ import annotations

import math
import pickle
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import daemon.paths.model as model
from daemon.config import Config
from daemon.core.guidance import PathTracker, PoseInput
from daemon.core.loop import GuidanceCore
from daemon.paths.codec import dump_path
from daemon.paths.model import PreparedPath, ReferencePath, prepare_path, window_max
from daemon.paths.store import path_validator
from drivers.gnss.enu import GeoOrigin

CFG = Config()


def straight(points: int, step: float = 0.1) -> ReferencePath:
    s = np.arange(points) * step
    zeros = np.zeros(points)
    return ReferencePath(x=s, y=zeros, heading=zeros, curvature=zeros, s=s,
                         speed=np.full(points, 0.5), kind=("line",) * points,
                         origin=GeoOrigin(52.0, 5.0, 0.0), path_id=f"line-{points}")


def prepared(path: ReferencePath) -> PreparedPath:
    return prepare_path(path, CFG.guidance, CFG.vehicle, CFG.control.speed_mps)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.0, 10.0), min_size=1, max_size=80), st.data())
def test_window_max_matches_the_definition(values: list[float], data: st.DataObject) -> None:
    n = len(values)
    end = np.array(sorted(data.draw(st.lists(st.integers(0, n), min_size=n, max_size=n))))
    v = np.array(values)
    expected = [v[i:max(j, i + 1)].max() for i, j in enumerate(end)]
    assert window_max(v, end).tolist() == expected


def test_preview_and_speed_profile_as_before_on_a_curve() -> None:
    """The vectorised tables equal the former per-point definition."""
    t = np.linspace(0.0, math.pi, 300)
    x, y = 5 * np.sin(t), 5 - 5 * np.cos(t)
    s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))))
    kappa = np.where(t > 1.0, 0.2, 0.0)
    path = ReferencePath(x=x, y=y, heading=t, curvature=kappa, s=s, speed=np.full(300, 0.8),
                         kind=("curve",) * 300)
    p = prepared(path)
    end = np.searchsorted(s, s + CFG.guidance.curvature_preview_m, side="right")
    preview = np.array([kappa[i:max(j, i + 1)].max() for i, j in enumerate(end)])
    assert np.array_equal(p.preview, preview)
    v_curve = np.sqrt(CFG.vehicle.max_lateral_accel_mps2 / np.maximum(preview, 1e-9))
    assert np.array_equal(p.speed_profile, np.minimum(CFG.control.speed_mps, v_curve))


def test_speed_profile_keeps_the_outer_track_of_a_curve_within_its_limit() -> None:
    """At 1.5 m/s on a gentle curve (where v^2*kappa allows full speed) the outer track
    would run at v*(1 + kappa*B/2), above the 1.5 m/s track limit: the profile slows to
    the speed whose outer track is at the limit (a straight keeps full speed)."""
    vehicle = replace(CFG.vehicle, max_speed_mps=1.5, max_lateral_accel_mps2=1.0)
    n = 400
    s = np.arange(n) * 0.1
    kappa = np.where(s > 20.0, 0.1, 0.0)
    path = ReferencePath(x=s, y=np.zeros(n), heading=np.zeros(n), curvature=kappa, s=s,
                         speed=np.full(n, 1.5), kind=("curve",) * n)
    p = prepare_path(path, CFG.guidance, vehicle, 1.5)
    outer = p.speed_profile * (1.0 + 0.5 * vehicle.track_gauge_m * p.preview)
    assert outer.max() <= vehicle.max_track_speed_mps + 1e-12
    assert p.speed_profile[0] == 1.5
    assert p.speed_profile[-1] == pytest.approx(1.5 / (1.0 + 0.5 * 0.75 * 0.1))
    v_curve = math.sqrt(vehicle.max_lateral_accel_mps2 / 0.1)
    assert v_curve > 1.5  # v^2*kappa alone would allow full speed on this curve


def test_validated_path_is_prepared_for_its_config_and_pickles_compactly() -> None:
    data = dump_path(straight(9_000))
    path = path_validator(CFG)(data)
    assert isinstance(path, PreparedPath)
    assert path.prepared_for(CFG.guidance, CFG.vehicle, CFG.control.speed_mps)
    blob = pickle.dumps(path, protocol=pickle.HIGHEST_PROTOCOL)
    # 11 float arrays of N (or N - 1) values, 3 of the segments (N - 1: segment, stretch
    # end, stop); the kinds are one shared string object.
    assert len(blob) < 14 * 8 * 9_000 + 50_000
    back = pickle.loads(blob)
    for name in ("x", "s", "ux", "preview", "speed_profile"):
        assert np.array_equal(getattr(back, name), getattr(path, name))
    assert back.kind == path.kind and back.origin == path.origin
    assert not back.x.flags.writeable and not back.preview.flags.writeable
    assert back.prepared_for(CFG.guidance, CFG.vehicle, CFG.control.speed_mps)
    err = PathTracker.for_prepared(back).update(PoseInput(3.05, 0.2, 0.0, 0.5))
    assert math.isclose(err.xte, 0.2) and math.isclose(err.s, 3.05)


def test_set_path_and_tracker_do_no_per_path_work(monkeypatch: pytest.MonkeyPatch) -> None:
    """Handing a validated path to the core computes nothing: the tables travel with it."""
    path = path_validator(CFG)(dump_path(straight(5_000)))

    def forbidden(*_args: object) -> None:
        raise AssertionError("per-path work on the loop thread")

    monkeypatch.setattr(model, "window_max", forbidden)
    monkeypatch.setattr(model, "_frozen", forbidden)
    core = GuidanceCore(CFG, bus=None, gnss=None)  # type: ignore[arg-type]
    assert core.set_path(path) is None
    assert core.path is path
    tracker = PathTracker.for_prepared(core.path)
    assert tracker.path is path
    tracker.update(PoseInput(1.0, 0.0, 0.0, 0.5))


def test_plain_paths_are_still_accepted_and_prepared() -> None:
    core = GuidanceCore(CFG, bus=None, gnss=None)  # type: ignore[arg-type]
    assert core.set_path(straight(100)) is None
    assert isinstance(core.path, PreparedPath)
    other = Config().guidance.__class__(curvature_preview_m=3.0)
    stale = prepare_path(straight(100), other, CFG.vehicle, CFG.control.speed_mps)
    core.set_path(stale)  # prepared for another configuration: prepared again
    assert core.path is not stale and core.path.guidance == CFG.guidance


def _drive(tracker: PathTracker, distance_m: float, step_m: float) -> list[int]:
    """Examined segments per update while driving along x at a small lateral offset."""
    counts = []
    for k in range(int(distance_m / step_m)):
        tracker.update(PoseInput(k * step_m, 0.05 * math.sin(k), 0.0, 0.5))
        counts.append(tracker.examined)
    return counts


def test_work_per_update_does_not_grow_with_the_path() -> None:
    """Counted, not timed: a 1k and a 100k point path cost the same per update."""
    small = _drive(PathTracker.for_prepared(prepared(straight(1_000))), 50.0, 0.02)
    large = _drive(PathTracker.for_prepared(prepared(straight(100_000))), 50.0, 0.02)
    assert small == large
    g = CFG.guidance
    spacing = 0.1
    # The first update: the acquire window, then the search from the match.
    assert small[0] <= (g.acquire_window_m + g.search_window_m) / spacing + 4
    assert max(small[1:]) <= g.search_window_m / spacing + 2  # then: the search window


def test_work_per_update_is_bounded_by_the_spacing_limit() -> None:
    """At the minimum spacing the worst update examines search_window / spacing segments."""
    spacing = CFG.files.min_point_spacing_m
    tracker = PathTracker.for_prepared(prepared(straight(20_000, spacing)))
    far_ahead = PoseInput(150.0, 0.0, 0.0, 0.0)  # every step forward gets closer
    tracker.update(far_ahead)
    counts = []
    for _ in range(5):
        tracker.update(far_ahead)
        counts.append(tracker.examined)
    bound = CFG.guidance.search_window_m / spacing + 2
    assert all(bound - 3 < c <= bound for c in counts)
