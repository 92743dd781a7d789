"""A run's report: PNG plots and ``summary.json`` (T, G, distance, vibration, statistics)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from daemon.telemetry import plots
from daemon.telemetry.store import StoreError, TelemetryStore
from daemon.telemetry.vibration import mean_vibration_hz

_MAX_PLOT_POINTS = 50_000  # longer runs are plotted at every k-th sample
# whose pose the errors are measured from: telemetry has the daemon's, the SIL also the truth
ESTIMATE = "the daemon's estimate (its estimated pose against the path)"
TRUTH = "truth (the plant's true pose against the path, not what the daemon saw)"

SUMMARY_KEYS = ("path_id", "controller", "outcome", "distance_m", "time_fixed_s",
                "time_float_s", "time_single_s", "time_nofix_s", "float_fix_recoveries",
                "gnss_jumps_rejected", "max_correction_age_s", "longest_iteration_s",
                "stops_by_cause", "samples_dropped", "fuel_h1_m", "fuel_h2_m", "fuel_litres")


def _finite(v: Any) -> Any:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def run_summary(store: TelemetryStore, run_id: int) -> dict[str, Any]:
    """The paper's Table 5 figures for one run plus the run statistics."""
    run = store.run(run_id)
    if run is None:
        raise StoreError(f"{store.path}: no run {run_id}")
    mean_hz = run.get("mean_vibration_hz")
    if mean_hz is None:
        rows = store.conn.execute("SELECT mean_hz FROM vibration_windows WHERE run_id = ?",
                                  (run_id,)).fetchall()
        mean_hz = mean_vibration_hz([r[0] for r in rows])
    n_windows = store.conn.execute("SELECT count(*) FROM vibration_windows WHERE run_id = ?",
                                   (run_id,)).fetchone()[0]
    summary: dict[str, Any] = {
        "run_id": run_id,
        "start_utc": datetime.fromtimestamp(run["wall_start"], UTC).isoformat(),
        "T_s": run.get("duration_s"),
        "G_percent": run.get("fuel_g_percent"),
        "full_tank_height_m": store.cfg.fuel_full_height_m,
        "mean_vibration_hz": mean_hz,
        "vibration_windows": n_windows,
    }
    summary.update({k: run.get(k) for k in SUMMARY_KEYS})
    return {k: _finite(v) for k, v in summary.items()}


def planned_field(planner: Mapping[str, Any] | None, map_file: str | Path | None = None
                  ) -> tuple[plots.FieldView | None, str | None]:
    """The field a path was planned on, for ``plot_path``: ``(view, None)`` or ``(None, why)``.

    The map is ``map_file``, else the path file's ``planner.map_source`` (as given to
    ``mowerctl plan``, relative to the working directory); it is drawn only if it is the
    map the path was planned on (``planner.map_sha256``).  Start, goal and vias come
    from the planner object.  ``(None, None)``: nothing says where a map is (a SIL
    scenario, a hand-made path).
    """
    planner = planner or {}
    source = map_file if map_file is not None else planner.get("map_source")
    if not isinstance(source, str | Path) or not str(source):
        return None, None
    from daemon.planning import MapError, load_map  # numba and shapely: only when needed

    resolution = planner.get("map_resolution_m")
    try:
        grid = load_map(source, float(resolution) if isinstance(resolution, int | float)
                        else None).grid
    except MapError as exc:
        return None, f"field not drawn: {exc}" + ("" if map_file else " (--map FILE)")
    expected = planner.get("map_sha256")
    if expected is not None and grid.checksum != expected:
        return None, f"field not drawn: {source} is not the map the path was planned on " \
                     "(its checksum differs)"

    def point(value: Any) -> tuple[float, float] | None:
        ok = isinstance(value, list) and len(value) == 2 and all(
            isinstance(v, int | float) for v in value)
        return (float(value[0]), float(value[1])) if ok else None

    vias = planner.get("vias")
    res = grid.resolution_m
    return plots.FieldView(
        grid.blocked, (grid.origin_x_m, grid.origin_x_m + grid.cols * res,
                       grid.origin_y_m, grid.origin_y_m + grid.rows * res),
        point(planner.get("start")), point(planner.get("goal")),
        tuple(p for v in (vias if isinstance(vias, list) else []) if (p := point(v)))), None


def write_report(store: TelemetryStore, run_id: int, out_dir: str | Path,
                 field: plots.FieldView | None = None) -> dict[str, Any]:
    """Write the PNG plots and summary.json for a run into ``out_dir``; return the summary.

    ``field``: drawn under the paths (:func:`planned_field` of the run's planner).
    """
    summary = run_summary(store, run_id)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tr = store.track(run_id, max_points=_MAX_PLOT_POINTS)
    plots.plot_path(out / "path.png", store.planned_path(run_id), (tr["e"], tr["n"]), field)
    plots.plot_tracking_errors(out / "tracking_errors.png", tr["t"], tr["xte"],
                               tr["heading_err"], source=ESTIMATE)
    plots.plot_track_speeds(out / "track_speeds.png", tr["t"], tr["left_cmd"], tr["right_cmd"],
                            tr["left_fb"], tr["right_fb"])
    plots.plot_fix_quality(out / "fix_quality.png", tr["t"], tr["fix_quality"])
    fuel = store.fuel_levels(run_id)
    plots.plot_fuel_level(out / "fuel_level.png", fuel["t"], fuel["level_m"],
                          summary["fuel_h1_m"], summary["fuel_h2_m"])
    spectrum = store.mean_spectrum(run_id)
    freqs, psd = spectrum if spectrum is not None else (np.empty(0), np.empty(0))
    plots.plot_vibration_spectrum(out / "vibration_spectrum.png", freqs, psd,
                                  summary["mean_vibration_hz"])
    coverage = _driven_coverage(store, run_id, out / "coverage.png")
    if coverage is not None:
        summary["coverage"] = coverage
    (out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    return summary


def _driven_coverage(store: TelemetryStore, run_id: int, png: Path) -> dict[str, Any] | None:
    """A coverage mission's driven coverage from the daemon's estimated pose and deck
    command (``daemon.planning.coverage.driven``, the mission's deck width), and its map;
    None for any other path.  A field that cannot be found is a note in the summary."""
    from daemon.planning.coverage.driven import driven_coverage, missed_area, mission_field
    from daemon.planning.grid import MapError

    planner = store.path_planner(run_id) or {}
    try:
        model = mission_field(planner)
    except MapError as exc:
        return {"error": str(exc)}
    if model is None:
        return None
    tr = store.track(run_id)
    width = float(planner["deck_width_m"])
    cov = driven_coverage(tr["e"], tr["n"], np.nan_to_num(tr["deck_on"]) > 0.5, model, width)
    import shapely
    planned = store.planned_path(run_id)
    plots.plot_coverage(png, model.boundary, model.buffers, [] if planned is None else [planned],
                        shapely.union_all(cov.sweeps).intersection(model.boundary)
                        if cov.sweeps else shapely.Polygon(), missed_area(cov, model),
                        f"driven coverage (estimated pose): {cov.coverage_pct:.2f} % of "
                        f"{cov.mowable_m2:.0f} m², overlap {cov.overlap_pct:.1f} %",
                        lanes_label="planned path")
    return {**cov.as_json(), "source": ESTIMATE}
