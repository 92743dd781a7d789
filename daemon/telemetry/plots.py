"""Run plots from plain arrays (PNG via matplotlib's Agg canvas, no pyplot state).

Each ``plot_*`` takes ``target``: an existing matplotlib ``Axes`` to draw
into, or a file path to write a PNG to.  ``mowerctl report`` feeds them from
the telemetry store; ``mowerctl sim --report`` from in-memory arrays.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from shapely.geometry.base import BaseGeometry

from drivers.values import FIX_QUALITY_NAMES, FIX_QUALITY_ORDER

Target = Axes | str | Path
ArrayLike = Sequence[float] | np.ndarray
Point = tuple[float, float]

# fix qualities always on the axis (others only when they occur), worst at the bottom
_FIX_AXIS = (0, 6, 1, 2, 5, 4)


@dataclass(frozen=True)
class FieldView:
    """The field under a path: the map's blocked cells and the planner's start, goal, vias."""

    blocked: np.ndarray  # bool [rows, cols], row 0 = north: outside the boundary, obstacles
    extent_m: tuple[float, float, float, float]  # west, east, south, north edges (local m)
    start: Point | None = None
    goal: Point | None = None
    vias: tuple[Point, ...] = ()


@contextlib.contextmanager
def _axes(target: Target, size: tuple[float, float] = (8.0, 4.5)) -> Iterator[Axes]:
    if isinstance(target, Axes):
        yield target
        return
    fig = Figure(figsize=size, dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    yield fig.add_subplot()
    fig.savefig(str(target), format="png")


@contextlib.contextmanager
def _axes_grid(target: Target, rows: int, size: tuple[float, float]) -> Iterator[list[Axes]]:
    """``rows`` stacked panels sharing t for a PNG; an ``Axes`` target ``rows`` times."""
    if isinstance(target, Axes):
        yield [target] * rows
        return
    fig = Figure(figsize=size, dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    yield list(fig.subplots(rows, 1, sharex=True))
    fig.savefig(str(target), format="png")


def plot_path(target: Target, planned_xy: tuple[ArrayLike, ArrayLike] | None,
              driven_xy: tuple[ArrayLike, ArrayLike], field: FieldView | None = None) -> None:
    """Planned vs driven path in local ENU metres, equal axes, over the field if known."""
    with _axes(target, (7.0, 7.0)) as ax:
        if field is not None:  # a frame of blocked cells around the map: its edge shows too
            blocked = np.pad(field.blocked, 1, constant_values=True)
            west, east, south, north = field.extent_m
            dx = (east - west) / field.blocked.shape[1]
            dy = (north - south) / field.blocked.shape[0]
            extent = (west - dx, east + dx, south - dy, north + dy)
            ax.imshow(blocked, extent=extent, origin="upper", cmap="Greys", vmin=0.0,
                      vmax=2.5, interpolation="nearest", zorder=0)
            ax.contour(blocked, levels=[0.5], colors="dimgray", linewidths=0.6,
                       origin="upper", extent=extent, zorder=0.5)
            ax.fill([], [], facecolor=matplotlib.colormaps["Greys"](0.4), edgecolor="dimgray",
                    label="blocked: outside the boundary, obstacles")
        if planned_xy is not None:
            ax.plot(planned_xy[0], planned_xy[1], "--", color="tab:blue", lw=1.2,
                    label="planned")
        ax.plot(driven_xy[0], driven_xy[1], color="tab:orange", lw=1.0, label="driven")
        if field is not None:
            if field.vias:
                ax.plot(*zip(*field.vias, strict=True), "o", mfc="none", mec="black", ms=7,
                        label="via points", zorder=3)
            if field.start is not None:
                ax.plot(*field.start, "^", color="tab:green", ms=10, label="start", zorder=4)
            if field.goal is not None:
                ax.plot(*field.goal, "s", color="tab:red", ms=8, label="goal", zorder=4)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set(xlabel="east [m]", ylabel="north [m]", title="path")
        ax.grid(True, alpha=0.3)
        # below the axes: inside, it would hide a part of the field
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), ncols=3, fontsize="small")


def plot_tracking_errors(target: Target, t: ArrayLike, xte_m: ArrayLike,
                         heading_err_rad: ArrayLike, *, source: str) -> None:
    """Cross-track and heading error; ``source`` says whose pose they are measured from."""
    with _axes(target) as ax:
        ax.plot(t, xte_m, color="tab:red", lw=0.8, label="cross-track [m]")
        ax.set(xlabel="t [s]", ylabel="cross-track error [m]",
               title=f"tracking errors: {source}")
        ax.grid(True, alpha=0.3)
        ax2 = ax.twinx()
        ax2.plot(t, np.degrees(np.asarray(heading_err_rad, dtype=float)), color="tab:purple",
                 lw=0.8, label="heading [deg]")
        ax2.set_ylabel("heading error [deg]")
        lines = ax.get_lines() + ax2.get_lines()
        ax.legend(lines, [str(line.get_label()) for line in lines], loc="upper right")


def plot_track_speeds(target: Target, t: ArrayLike, left_cmd: ArrayLike, right_cmd: ArrayLike,
                      left_fb: ArrayLike | None = None, right_fb: ArrayLike | None = None
                      ) -> None:
    """Commanded (a thin dark line) and measured (a wide pale band under it) track speeds.

    Where the tracks follow their command the band shows around the line.  A PNG gets one
    panel per track; an ``Axes`` target gets all four lines.
    """
    sides = (("left", left_cmd, left_fb, "navy", "tab:cyan"),
             ("right", right_cmd, right_fb, "darkred", "tab:orange"))
    with _axes_grid(target, len(sides), (8.0, 6.0)) as axes:
        for ax, (side, cmd, fb, dark, pale) in zip(axes, sides, strict=True):
            if fb is not None:
                ax.plot(t, fb, color=pale, lw=2.5, alpha=0.6, zorder=1,
                        label=f"{side} feedback (measured)")
            ax.plot(t, cmd, color=dark, lw=0.6, zorder=2, label=f"{side} command")
            ax.set(ylabel="track speed [m/s]")
            ax.grid(True, alpha=0.3)
            ax.legend(loc="lower center", fontsize="small")
        axes[0].set_title("track speeds: command and feedback")
        axes[-1].set_xlabel("t [s]")


def plot_fix_quality(target: Target, t: ArrayLike, fix_quality: ArrayLike) -> None:
    """The GGA fix quality over time, the categories ordered by quality (RTK fixed on top)."""
    codes = np.asarray(fix_quality, dtype=float)
    seen = {int(q) for q in np.unique(codes[np.isfinite(codes)])}
    shown = [q for q in FIX_QUALITY_ORDER if q in _FIX_AXIS or q in seen]
    level = {q: i for i, q in enumerate(shown)}
    y = np.array([level.get(int(q), np.nan) if np.isfinite(q) else np.nan for q in codes])
    with _axes(target, (8.0, 3.0)) as ax:
        ax.step(t, y, where="post", color="tab:gray", lw=1.0)
        ax.set_yticks(range(len(shown)), [FIX_QUALITY_NAMES[q] for q in shown])
        ax.set(xlabel="t [s]", title="GNSS fix quality")
        ax.grid(True, alpha=0.3)


def plot_fuel_level(target: Target, t: ArrayLike, level_m: ArrayLike,
                    h1_m: float | None = None, h2_m: float | None = None) -> None:
    with _axes(target) as ax:
        ax.plot(t, level_m, color="tab:brown", lw=0.8, label="level")
        for h, name in ((h1_m, "H1"), (h2_m, "H2")):
            if h is not None:
                ax.axhline(h, ls="--", lw=0.8, color="black")
                ax.annotate(f"{name} = {h:.4f} m", (0, h), textcoords="offset points",
                            xytext=(4, 3), xycoords=("axes fraction", "data"))
        ax.set(xlabel="t [s]", ylabel="fuel level [m]", title="fuel level")
        ax.grid(True, alpha=0.3)


def plot_vibration_spectrum(target: Target, freqs_hz: ArrayLike, psd: ArrayLike,
                            mean_hz: float | None = None) -> None:
    with _axes(target) as ax:
        ax.semilogy(freqs_hz, np.maximum(np.asarray(psd, dtype=float), 1e-12), lw=0.9)
        if mean_hz is not None:  # a weighted mean: it may well fall between two peaks
            ax.axvline(mean_hz, ls="--", color="tab:red",
                       label=f"mean vibration frequency {mean_hz:.2f} Hz\n"
                             "(PSD-weighted: the run's mean of\nthe windows' centroids "
                             "Σf·P/ΣP, not a peak)")
            ax.legend(loc="best", fontsize="small")
        ax.set(xlabel="frequency [Hz]", ylabel="PSD [(m/s²)²/Hz]", title="vibration spectrum")
        ax.grid(True, alpha=0.3, which="both")


def _fill(ax: Axes, geom: BaseGeometry, **style: object) -> None:
    """Fill a shapely (multi)polygon, holes left open (one path per polygon)."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath

    for poly in getattr(geom, "geoms", [geom]):
        if poly.geom_type != "Polygon" or poly.is_empty:
            continue
        rings = [np.asarray(poly.exterior.coords)] + [np.asarray(r.coords)
                                                      for r in poly.interiors]
        verts = np.concatenate(rings)
        codes = np.concatenate([[MplPath.MOVETO] + [MplPath.LINETO] * (len(r) - 2)
                                + [MplPath.CLOSEPOLY] for r in rings])
        ax.add_patch(PathPatch(MplPath(verts, codes), **style))


def plot_coverage(target: Target, boundary: BaseGeometry, keepouts: BaseGeometry,
                  lanes: Sequence[tuple[ArrayLike, ArrayLike]], mown: BaseGeometry,
                  missed: BaseGeometry, title: str, lanes_label: str = "planned lanes") -> None:
    """The coverage map: the field, its keep-out buffers, the planned lanes, the ground
    the deck swept and the mowable patches it missed."""
    with _axes(target, (7.0, 7.0)) as ax:
        _fill(ax, boundary, facecolor="white", edgecolor="black", lw=1.0, zorder=0)
        _fill(ax, mown, facecolor="tab:green", alpha=0.45, edgecolor="none", zorder=1)
        _fill(ax, keepouts, facecolor="dimgray", edgecolor="black", lw=0.5, zorder=2)
        _fill(ax, missed, facecolor="tab:red", edgecolor="darkred", lw=0.4, zorder=3)
        for x, y in lanes:
            ax.plot(x, y, color="tab:blue", lw=0.4, alpha=0.7, zorder=4)
        ax.fill([], [], facecolor="tab:green", alpha=0.45, label="mown (deck on)")
        ax.fill([], [], facecolor="dimgray", label="keep-out buffers")
        ax.fill([], [], facecolor="tab:red", label="missed")
        ax.plot([], [], color="tab:blue", lw=0.8, label=lanes_label)
        ax.autoscale_view()
        ax.set_aspect("equal", adjustable="datalim")
        ax.set(xlabel="east [m]", ylabel="north [m]", title=title)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), ncols=4, fontsize="small")
