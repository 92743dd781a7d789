"""Run plots from plain arrays (PNG via matplotlib's Agg canvas, no pyplot state).

Each ``plot_*`` takes ``target``: an existing matplotlib ``Axes`` to draw
into, or a file path to write a PNG to.  ``mowerctl report`` feeds them from
the telemetry store; ``mowerctl sim --report`` from in-memory arrays.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

Target = Axes | str | Path
ArrayLike = Sequence[float] | np.ndarray

FIX_NAMES = {0: "none", 1: "single", 2: "DGPS", 4: "RTK fixed", 5: "RTK float", 6: "DR"}


@contextlib.contextmanager
def _axes(target: Target, size: tuple[float, float] = (8.0, 4.5)) -> Iterator[Axes]:
    if isinstance(target, Axes):
        yield target
        return
    fig = Figure(figsize=size, dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    yield fig.add_subplot()
    fig.savefig(str(target), format="png")


def plot_path(target: Target, planned_xy: tuple[ArrayLike, ArrayLike] | None,
              driven_xy: tuple[ArrayLike, ArrayLike]) -> None:
    """Planned vs driven path in local ENU metres, equal axes."""
    with _axes(target, (7.0, 7.0)) as ax:
        if planned_xy is not None:
            ax.plot(planned_xy[0], planned_xy[1], "--", color="tab:blue", lw=1.2,
                    label="planned")
        ax.plot(driven_xy[0], driven_xy[1], color="tab:orange", lw=1.0, label="driven")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set(xlabel="east [m]", ylabel="north [m]", title="path")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best")


def plot_tracking_errors(target: Target, t: ArrayLike, xte_m: ArrayLike,
                         heading_err_rad: ArrayLike) -> None:
    with _axes(target) as ax:
        ax.plot(t, xte_m, color="tab:red", lw=0.8, label="cross-track [m]")
        ax.set(xlabel="t [s]", ylabel="cross-track error [m]", title="tracking errors")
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
    with _axes(target) as ax:
        ax.plot(t, left_cmd, color="tab:blue", lw=0.8, label="left command")
        ax.plot(t, right_cmd, color="tab:green", lw=0.8, label="right command")
        if left_fb is not None:
            ax.plot(t, left_fb, ":", color="tab:blue", lw=0.8, label="left feedback")
        if right_fb is not None:
            ax.plot(t, right_fb, ":", color="tab:green", lw=0.8, label="right feedback")
        ax.set(xlabel="t [s]", ylabel="track speed [m/s]", title="track speeds")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best")


def plot_fix_quality(target: Target, t: ArrayLike, fix_quality: ArrayLike) -> None:
    with _axes(target, (8.0, 3.0)) as ax:
        ax.step(t, fix_quality, where="post", color="tab:gray", lw=1.0)
        ax.set_yticks(list(FIX_NAMES), list(FIX_NAMES.values()))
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
        if mean_hz is not None:
            ax.axvline(mean_hz, ls="--", color="tab:red", label=f"mean {mean_hz:.2f} Hz")
            ax.legend(loc="best")
        ax.set(xlabel="frequency [Hz]", ylabel="PSD [(m/s²)²/Hz]", title="vibration spectrum")
        ax.grid(True, alpha=0.3, which="both")
