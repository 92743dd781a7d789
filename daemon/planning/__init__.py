"""Path planning: maps, exact A*, IA* (Liu et al. 2024, section 2), path files.

One-call API::

    result = plan(grid, start, goal, vias, PlanOptions(...))   # -> PlanResult(path, stats)
    path = plan_demo_orchard(vehicle, speed_mps)               # the bundled demo orchard
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from daemon.config import VehicleConfig
from daemon.paths.codec import PathFileError, dump_path, load_path
from daemon.paths.model import ReferencePath
from daemon.planning.aco import AcoParams
from daemon.planning.grid import MapError, OccupancyGrid
from daemon.planning.maps import FieldMap, load_map
from daemon.planning.planner import (
    NoPathError,
    PlanError,
    PlanInputError,
    PlanOptions,
    PlanResult,
    PlanStats,
    plan,
)

__all__ = [
    "AcoParams", "FieldMap", "MapError", "NoPathError", "OccupancyGrid", "PathFileError",
    "PlanError", "PlanInputError", "PlanOptions", "PlanResult", "PlanStats", "ReferencePath",
    "demo_orchard_file", "dump_path", "load_map", "load_path", "plan", "plan_demo_orchard",
]


def demo_orchard_file() -> Path:
    return Path(str(resources.files("daemon") / "scenes" / "demo-orchard.geojson"))


def plan_demo_orchard(vehicle: VehicleConfig, speed_mps: float,
                      field_file: str | Path | None = None) -> ReferencePath:
    """IA* over the bundled demo orchard (mowing run between rows, U-turns at the ends), or
    over ``field_file``'s route (a GeoJSON field with ``properties.start``/``goal``/``vias``).

    Raises PlanError if the result is not collision-free or breaks the turning radius,
    MapError if the field cannot be read.
    """
    source = field_file or demo_orchard_file()
    field = load_map(source)
    if field.start is None or field.goal is None:
        raise PlanError(f"{source}: properties.start/goal missing")
    result = plan(field.grid, field.start, field.goal, field.vias,
                  PlanOptions.for_vehicle(vehicle, speed_mps))
    if not (result.stats.collision_free and result.stats.curvature_ok):
        raise PlanError(f"{source}: the plan is not drivable: {result.stats}")
    return result.path
