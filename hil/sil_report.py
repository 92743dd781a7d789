"""``mowerctl sim --report DIR``: the paper's Figs. 9-11 style plots of one SIL run, from truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import shapely

from daemon.atomicfile import atomic_write
from daemon.planning.coverage.driven import missed_area
from daemon.telemetry.plots import (
    FieldView,
    plot_coverage,
    plot_fix_quality,
    plot_path,
    plot_track_speeds,
    plot_tracking_errors,
)
from daemon.telemetry.report import TRUTH
from hil.sil import SilResult


def write_report(result: SilResult, out_dir: Path, field: FieldView | None = None
                 ) -> dict[str, Path]:
    """Write path.png, errors.png, track_speeds.png, fix_quality.png, summary.json and
    truth.csv, and for a coverage mission coverage.png (the driven coverage map, from truth).

    The errors are the truth's (the plant's pose), where ``mowerctl report`` plots the
    daemon's estimate from telemetry; ``field`` is drawn under the paths.  truth.csv has
    one row per loop tick: the plant's position, heading, speed and errors against the
    path, and the daemon's position estimate beside them (empty before it has one).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    a = result.series
    t = a["t"]
    files = {name: out_dir / f"{name}.png"
             for name in ("path", "errors", "track_speeds", "fix_quality")}
    plot_path(files["path"], (result.path.x, result.path.y), (a["e"], a["n"]), field)
    plot_tracking_errors(files["errors"], t, a["xte"], a["heading_err"], source=TRUTH)
    plot_track_speeds(files["track_speeds"], t, a["left_cmd"], a["right_cmd"],
                      np.nan_to_num(a["left_fb"], nan=0.0), np.nan_to_num(a["right_fb"], nan=0.0))
    plot_fix_quality(files["fix_quality"], t, a["fix_quality"])
    model, cov = result.field_model, result.coverage
    if model is not None and cov is not None:
        files["coverage"] = out_dir / "coverage.png"
        path = result.path
        lanes = [(path.x[g.start:g.end + 1], path.y[g.start:g.end + 1])
                 for g in path.segments if g.kind == "mow"]
        plot_coverage(files["coverage"], model.boundary, model.buffers, lanes,
                      shapely.union_all(cov.sweeps).intersection(model.boundary),
                      missed_area(cov, model),
                      f"driven coverage (truth): {cov.coverage_pct:.2f} % of "
                      f"{cov.mowable_m2:.0f} m², overlap {cov.overlap_pct:.1f} %, "
                      f"missed {cov.missed_m2:.1f} m²")
    files["summary"] = out_dir / "summary.json"
    atomic_write(files["summary"], (json.dumps(result.summary(), indent=2) + "\n").encode())
    files["truth"] = out_dir / "truth.csv"
    atomic_write(files["truth"], truth_csv(a).encode())
    return files


TRUTH_COLUMNS = ("t", "e", "n", "heading", "speed", "xte", "heading_err", "est_e", "est_n")


def truth_csv(a: dict[str, np.ndarray]) -> str:
    """The ticks as CSV: truth (plant) pose, errors, and the estimate's position."""
    rows = [",".join(TRUTH_COLUMNS)]
    cols = [a[c] for c in TRUTH_COLUMNS]
    for values in zip(*cols, strict=True):
        rows.append(",".join("" if not np.isfinite(v) else f"{v:.4f}" for v in values))
    return "\n".join(rows) + "\n"
