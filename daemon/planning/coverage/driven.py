"""Driven coverage: the ground the deck swept while it ran, against the mission's field.

The same definition as the planned coverage (:mod:`daemon.core.metrics`: coverage and
overlap of deck sweeps over the field's mowable area), applied to a driven track: the
positions (the plant's truth in the SIL, the estimated pose on the mower) where the deck
was on, cut into pieces of about :data:`PIECE_M` (a sweep is a buffered line, whose
self-overlap a union would hide: a headland loop driven twice counts twice) that share one
chord at each cut (counted as overlap: the chord is 2 cm or more long), each swept
``width_m`` wide.  The field is the one the mission was planned for (its path file's
``planner.field``), rebuilt with the planner's deck width and keep-out margin
(:func:`mission_field`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from daemon.core import metrics
from daemon.planning.coverage.region import FieldModel, Machine
from daemon.planning.fields import load_field
from daemon.planning.grid import MapError

PIECE_M = 5.0  # longest piece of a deck-on run swept as one buffered line
MIN_STEP_M = 0.02  # samples closer than this to the last kept one are skipped


@dataclass(frozen=True)
class DrivenCoverage:
    mowable_m2: float
    mown_m2: float  # swept, within the field
    coverage_pct: float  # of the mowable area
    overlap_pct: float  # of the mown area
    missed_m2: float
    missed_patches: list[dict[str, float]]  # the largest: centroid (local m), area
    deck_on_m: float  # distance driven with the deck on
    sweeps: list[BaseGeometry] = field(repr=False, default_factory=list)

    def as_json(self) -> dict[str, Any]:
        return {"mowable_m2": round(self.mowable_m2, 2), "mown_m2": round(self.mown_m2, 2),
                "coverage_pct": round(self.coverage_pct, 3),
                "overlap_pct": round(self.overlap_pct, 3), "missed_m2": round(self.missed_m2, 2),
                "missed_patches": self.missed_patches, "deck_on_m": round(self.deck_on_m, 1)}


def mission_field(planner: Mapping[str, Any]) -> FieldModel | None:
    """The field a coverage mission was planned for, as the planner modelled it; None when
    the path is not a coverage mission.  MapError when its field file is missing or is not
    the one planned on (its sha256 differs)."""
    info = planner.get("field")
    if planner.get("name") != "coverage" or not isinstance(info, Mapping):
        return None
    source = info.get("source")
    if not isinstance(source, str) or not source:
        raise MapError("the mission names no field file (planner.field.source)")
    fld = load_field(source)
    if info.get("sha256") is not None and fld.sha256 != info["sha256"]:
        raise MapError(f"{source} is not the field the mission was planned on (its checksum "
                       "differs)")
    reach = float(planner["reach_m"])
    machine = Machine(float(planner["deck_width_m"]), float(planner["overlap_m"]), reach,
                      float(planner["min_turn_radius_m"]), float(planner["margin_m"]))
    return FieldModel(fld, machine)


def deck_sweeps(x: np.ndarray, y: np.ndarray, deck_on: np.ndarray, width_m: float
                ) -> tuple[list[BaseGeometry], float]:
    """The sweeps of every deck-on run of the track (pieces of at most PIECE_M), and the
    distance driven with the deck on."""
    on = np.asarray(deck_on, dtype=bool) & np.isfinite(x) & np.isfinite(y)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], on.astype(np.int8), [0]))))
    sweeps: list[BaseGeometry] = []
    travelled = 0.0
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        px, py = _thinned(x[a:b], y[a:b])
        if len(px) < 2:
            continue
        s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(px), np.diff(py)))))
        travelled += float(s[-1])
        cuts = np.searchsorted(s, np.arange(PIECE_M, s[-1], PIECE_M))
        # each piece begins with the last one's last chord: their flat ends then lie across
        # the same chord (abutting ends across two chords of slightly different directions
        # would leave a wedge unswept at every cut: ~0.2 % of a field "missed")
        for lo, hi in zip((0, *(c - 1 for c in cuts)), (*cuts, len(px) - 1), strict=True):
            if hi > lo:
                sweeps.append(metrics.deck_sweep(px[lo:hi + 1], py[lo:hi + 1], width_m))
    return sweeps, travelled


def _thinned(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    keep = [0]
    for i in range(1, len(x)):
        if (x[i] - x[keep[-1]]) ** 2 + (y[i] - y[keep[-1]]) ** 2 >= MIN_STEP_M ** 2:
            keep.append(i)
    return x[keep], y[keep]


def driven_coverage(x: np.ndarray, y: np.ndarray, deck_on: np.ndarray, model: FieldModel,
                    width_m: float) -> DrivenCoverage:
    """Coverage, overlap and missed area of a driven track with a ``width_m`` deck."""
    sweeps, travelled = deck_sweeps(x, y, deck_on, width_m)
    cov = metrics.coverage(sweeps, model.boundary, model.mowable)
    return DrivenCoverage(model.mowable.area, cov.mown_m2, cov.coverage_pct, cov.overlap_pct,
                          cov.missed_m2, metrics.missed_patches(sweeps, model.mowable),
                          travelled, sweeps)


def missed_area(cov: DrivenCoverage, model: FieldModel) -> BaseGeometry:
    """The mowable ground no sweep reached (for the coverage map)."""
    return model.mowable.difference(shapely.union_all(cov.sweeps)) if cov.sweeps \
        else model.mowable
