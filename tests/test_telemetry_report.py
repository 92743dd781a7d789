"""Run reports: what each plot shows (drawn into an Axes and inspected), and mowerctl report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from daemon.cli import main
from daemon.planning import load_map
from daemon.telemetry import TelemetryStore, TrackSample
from daemon.telemetry.plots import (
    plot_fix_quality,
    plot_path,
    plot_track_speeds,
    plot_tracking_errors,
    plot_vibration_spectrum,
)
from daemon.telemetry.report import ESTIMATE, TRUTH, planned_field

NOW = 1.8e9
FIELD = {  # 20 x 10 m, one tree of radius 1 m at (10, 5)
    "type": "FeatureCollection", "properties": {"frame": "local", "resolution_m": 0.5},
    "features": [
        {"type": "Feature", "properties": {"role": "boundary"}, "geometry": {
            "type": "Polygon", "coordinates": [[[0, 0], [20, 0], [20, 10], [0, 10], [0, 0]]]}},
        {"type": "Feature", "properties": {"role": "obstacle", "radius_m": 1.0},
         "geometry": {"type": "Point", "coordinates": [10, 5]}}]}


def _axes() -> Axes:
    fig = Figure()
    FigureCanvasAgg(fig)
    return fig.add_subplot()


def _legend(ax: Axes) -> list[str]:
    legend = ax.get_legend()
    assert legend is not None
    return [text.get_text() for text in legend.get_texts()]


@pytest.fixture
def field_file(tmp_path: Path) -> Path:
    file = tmp_path / "field.geojson"
    file.write_text(json.dumps(FIELD))
    return file


def _planner(field_file: Path) -> dict:
    return {"name": "iastar", "map_source": str(field_file), "map_resolution_m": 0.5,
            "map_sha256": load_map(field_file, 0.5).grid.checksum, "start": [2.0, 5.0],
            "goal": [18.0, 5.0], "vias": [[10.0, 8.5], [15, 2]]}


def test_planned_field_finds_and_checks_the_map(field_file: Path, tmp_path: Path) -> None:
    view, note = planned_field(_planner(field_file))
    assert note is None and view is not None
    assert view.blocked.shape == (20, 40) and view.extent_m == (0.0, 20.0, 0.0, 10.0)
    assert view.blocked[10, 20] and not view.blocked[10, 4]  # the tree; free ground
    assert view.start == (2.0, 5.0) and view.goal == (18.0, 5.0)
    assert view.vias == ((10.0, 8.5), (15.0, 2.0))
    # another map of the same name is not drawn; a moved one can be named
    other = tmp_path / "other.geojson"
    other.write_text(json.dumps({**FIELD, "features": FIELD["features"][:1]}))
    view, note = planned_field(_planner(field_file), other)
    assert view is None and note is not None and "not the map the path was planned on" in note
    moved = {**_planner(field_file), "map_source": str(tmp_path / "gone.geojson")}
    view, note = planned_field(moved)
    assert view is None and note is not None and "(--map FILE)" in note
    assert planned_field(moved, field_file)[0] is not None
    assert planned_field({"name": "scenario:straight"}) == (None, None)
    assert planned_field(None) == (None, None)


def test_path_plot_draws_the_field(field_file: Path) -> None:
    view, _ = planned_field(_planner(field_file))
    ax = _axes()
    plot_path(ax, ([2, 18], [5, 5]), ([2, 17.9], [5.1, 5.0]), view)
    # the map and a frame of one blocked cell around it (so that its edge is drawn)
    assert len(ax.images) == 1 and ax.images[0].get_extent() == [-0.5, 20.5, -0.5, 10.5]
    assert set(_legend(ax)) == {"blocked: outside the boundary, obstacles", "planned", "driven",
                                "via points", "start", "goal"}
    bare = _axes()
    plot_path(bare, None, ([0, 1], [0, 1]))
    assert not bare.images and _legend(bare) == ["driven"]


def test_track_speeds_feedback_and_command_look_different() -> None:
    ax = _axes()
    t = np.linspace(0, 10, 50)
    plot_track_speeds(ax, t, t * 0 + 0.5, t * 0 + 0.4, t * 0 + 0.5, t * 0 + 0.4)
    lines = {str(line.get_label()): line for line in ax.get_lines()}
    assert set(lines) == {"left command", "left feedback (measured)", "right command",
                          "right feedback (measured)"}
    colours = {label: line.get_color() for label, line in lines.items()}
    assert len(set(colours.values())) == 4  # no two lines alike
    for side in ("left", "right"):  # a wide band under a thin line: both stay visible
        band, line = lines[f"{side} feedback (measured)"], lines[f"{side} command"]
        assert band.get_zorder() < line.get_zorder()
        assert band.get_linewidth() > 3 * line.get_linewidth()


def test_track_speeds_png_has_a_panel_per_track(tmp_path: Path) -> None:
    png = tmp_path / "speeds.png"
    t = np.linspace(0, 10, 50)
    plot_track_speeds(png, t, t * 0 + 0.5, t * 0 + 0.4, t * 0 + 0.5, t * 0 + 0.4)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fix_quality_is_ordered_by_quality() -> None:
    ax = _axes()
    t = np.arange(6.0)
    plot_fix_quality(ax, t, [4, 5, 4, 1, 0, np.nan])
    labels = [tick.get_text() for tick in ax.get_yticklabels()]
    assert labels == ["none", "DR", "single", "DGPS", "RTK float", "RTK fixed"]  # bottom up
    ticks = dict(zip(labels, ax.get_yticks(), strict=True))
    y = ax.get_lines()[0].get_ydata()
    assert y[0] == ticks["RTK fixed"] > y[1] == ticks["RTK float"] > y[3] == ticks["single"]
    plot_fix_quality(other := _axes(), t, [4, 3, 4, 4, 4, 4])  # a rare code gets its place
    assert [tick.get_text() for tick in other.get_yticklabels()] == \
        ["none", "DR", "single", "PPS", "DGPS", "RTK float", "RTK fixed"]


def test_vibration_mean_says_what_it_is() -> None:
    ax = _axes()
    plot_vibration_spectrum(ax, np.arange(50.0), np.ones(50), 12.5)
    (label,) = _legend(ax)
    assert label.startswith("mean vibration frequency 12.50 Hz") and "not a peak" in label


def test_tracking_errors_say_whose_pose() -> None:
    for source, word in ((ESTIMATE, "estimate"), (TRUTH, "truth")):
        ax = _axes()
        plot_tracking_errors(ax, [0, 1], [0.01, 0.02], [0.0, 0.01], source=source)
        assert ax.get_title().startswith("tracking errors: ") and word in ax.get_title()


def _db_with_a_run(db: Path, planner: dict | None) -> None:
    with TelemetryStore.open(db) as store, store.transaction():
        store.insert_run(1, "0123456789abcdef", "fsmc", 0.0, NOW, ([2, 18], [5, 5]), planner)
        store.insert_samples(
            TrackSample(i * 0.1, 2 + i * 0.1, 5.0, 0.0, 0.5, 0.01, 0.0, i / 160, 0.5, 0.5,
                        0.49, 0.51, 4, 1.2).row(1) for i in range(160))
        store.finish_run(1, 16.0, "finished", None, 0)


def test_mowerctl_report_draws_the_field_of_the_run(field_file: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "t.sqlite"
    _db_with_a_run(db, _planner(field_file))
    with TelemetryStore.open(db) as store:
        assert store.path_planner(1) == _planner(field_file)
    out = tmp_path / "report"
    assert main(["report", "--db", str(db), "--run", "1", "-o", str(out)]) == 0
    assert capsys.readouterr().err == ""
    assert {p.name for p in out.iterdir()} >= {"path.png", "tracking_errors.png",
                                               "track_speeds.png", "fix_quality.png",
                                               "summary.json"}
    field_file.unlink()  # the map moved: the report still comes, and says why no field
    assert main(["report", "--db", str(db), "--run", "1", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert err.startswith("mowerctl report: field not drawn: ") and "--map FILE" in err


def test_a_run_without_a_planner_has_no_note(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    db = tmp_path / "t.sqlite"
    _db_with_a_run(db, None)
    with TelemetryStore.open(db) as store:
        assert store.path_planner(1) is None
    assert main(["report", "--db", str(db), "--run", "1", "-o", str(tmp_path / "r")]) == 0
    assert capsys.readouterr().err == ""

