"""mowerd configuration: one TOML file, validated once at load.

Every section is a frozen dataclass; each field carries its allowed range or
choices in its metadata (see :func:`setting`).  :func:`load_config` walks the
tree, collects *every* error (naming the dotted key and the allowed range) and
raises :class:`ConfigError` with all of them, so an operator fixes a file in
one go.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from dbc import CIA402_EDS_PATH

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file that cannot be used; ``errors`` lists every problem."""

    def __init__(self, source: str, errors: list[str]):
        self.source = source
        self.errors = errors
        super().__init__(f"{source}: " + "; ".join(errors))


def setting(
    default: Any,
    doc: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    choices: tuple[Any, ...] | None = None,
) -> Any:
    """A config field with a default, a one-line doc and its allowed range/choices."""
    meta = {"doc": doc, "lo": lo, "hi": hi, "choices": choices}
    if isinstance(default, list | dict):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class VehicleConfig:
    track_gauge_m: float = setting(0.75, "distance between track centre lines", lo=0.2, hi=5.0)
    track_length_m: float = setting(0.60, "ground contact length of one track", lo=0.1, hi=5.0)
    track_width_m: float = setting(0.18, "width of one track", lo=0.02, hi=1.5)
    max_track_speed_mps: float = setting(1.5, "track speed limit (each side)", lo=0.05, hi=3.0)
    max_speed_mps: float = setting(1.0, "forward speed limit while following", lo=0.05, hi=3.0)
    max_accel_mps2: float = setting(0.5, "track acceleration limit", lo=0.01, hi=10.0)
    max_decel_mps2: float = setting(2.5, "track deceleration limit (stops)", lo=0.01, hi=20.0)
    min_turn_radius_m: float = setting(2.0, "smallest turning radius the path may ask for",
                                       lo=0.0, hi=100.0)
    max_lateral_accel_mps2: float = setting(0.3, "curve speed limit v^2*kappa", lo=0.01, hi=5.0)
    deck_width_m: float = setting(1.2, "cutting width of the deck (coverage planning)",
                                  lo=0.1, hi=20.0)
    pivot_turns: bool = setting(False, "coverage plans may turn on the spot (ground damage, "
                                "time)")
    reverse_turns: bool = setting(False, "coverage plans may reverse (fish-tail turns)")

    @property
    def half_width_m(self) -> float:
        return 0.5 * (self.track_gauge_m + self.track_width_m)


@dataclass(frozen=True)
class GnssConfig:
    port: str = setting("/dev/ttyACM0", "serial device of the RTK receiver (pyserial URL ok)")
    baud: int = setting(115200, "serial baud rate",
                        choices=(4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600))
    origin_lat_deg: float = setting(math.nan, "local ENU origin latitude (nan: from the path)",
                                    lo=-90.0, hi=90.0)
    origin_lon_deg: float = setting(math.nan, "local ENU origin longitude", lo=-180.0, hi=180.0)
    origin_alt_m: float = setting(0.0, "local ENU origin ellipsoid height", lo=-500.0, hi=9000.0)
    antenna_forward_m: float = setting(0.0, "antenna ahead of the rotation centre", lo=-5.0, hi=5.0)
    antenna_left_m: float = setting(0.0, "antenna left of the rotation centre", lo=-5.0, hi=5.0)
    latency_s: float = setting(0.05, "receiver output latency to compensate", lo=0.0, hi=0.5)
    reopen_backoff_s: float = setting(0.5, "first re-open delay when the port vanishes",
                                      lo=0.05, hi=30.0)
    reopen_backoff_max_s: float = setting(5.0, "longest re-open delay", lo=0.1, hi=300.0)
    max_line_bytes: int = setting(120, "longest NMEA sentence accepted (NMEA 0183 says 82)",
                                  lo=82, hi=4096)
    max_read_bytes: int = setting(2048, "bytes read and framed per loop period at most "
                                  "(50 Hz: 100 kB/s, above 921600 baud)", lo=256, hi=65536)
    max_backlog_bytes: int = setting(2048, "more than this still waiting after a full read: "
                                     "the backlog is discarded (counted)", lo=0, hi=1_000_000)
    max_records_per_poll: int = setting(32, "GNSS sentences parsed per loop period at most "
                                        "(the newest; older ones counted)", lo=4, hi=1024)
    corrections_state_file: str = setting("/run/mowerd-ntrip/state.json",
                                          "the NTRIP client's published state (mowerd-ntrip; "
                                          "read once a second for status and telemetry)")


@dataclass(frozen=True)
class CanConfig:
    interface: str = setting("socketcan", "python-can interface",
                             choices=("socketcan", "virtual", "pcan", "kvaser", "slcan",
                                      "gs_usb", "vector", "udp_multicast"))
    channel: str = setting("can0", "python-can channel (can0 on the mower, vcan0 in SIL)")
    bitrate: int = setting(500000, "CAN bitrate (for interfaces that set it)",
                           choices=(125000, 250000, 500000, 1000000))
    reopen_backoff_s: float = setting(0.2, "first bus re-open delay after an error",
                                      lo=0.01, hi=30.0)
    reopen_backoff_max_s: float = setting(5.0, "longest bus re-open delay", lo=0.1, hi=300.0)


@dataclass(frozen=True)
class LoopConfig:
    rate_hz: float = setting(50.0, "control loop rate", lo=20.0, hi=100.0)
    overrun_streak_limit: int = setting(5, "consecutive overruns that raise LOOP_OVERRUN",
                                        lo=1, hi=1000)
    reanchor_periods: int = setting(3, "an iteration later than this many periods re-anchors "
                                    "the schedule instead of catching up", lo=1, hi=1000)
    max_stall_s: float = setting(0.2, "an iteration starting this long after the previous one "
                                 "(the loop was stalled) -> LOOP_OVERRUN; by then the motor "
                                 "controller has stopped on its command timeout", lo=0.05,
                                 hi=10.0)
    realtime_priority: int = setting(0, "SCHED_FIFO priority of the loop thread (0: normal "
                                     "scheduling); the unit grants it with LimitRTPRIO=",
                                     lo=0, hi=99)
    gil_switch_interval_s: float = setting(
        0.005, "longest another thread of mowerd's process keeps the GIL once the loop "
        "waits for it (sys.setswitchinterval; Python's default 0.005)", lo=0.0005, hi=0.05)


@dataclass(frozen=True)
class TimeoutConfig:
    gnss_s: float = setting(0.25, "no GNSS epoch for this long -> GNSS_TIMEOUT", lo=0.05, hi=10.0)
    gnss_stale_s: float = setting(0.25, "GGA UTC time not advancing for this long (or going "
                                  "back) -> GNSS_STALE", lo=0.05, hi=10.0)
    imu_s: float = setting(0.05, "IMU frame age limit -> IMU_TIMEOUT", lo=0.005, hi=2.0)
    track_fb_s: float = setting(0.1, "TRACK_FB age limit -> TRACK_FB_TIMEOUT", lo=0.01, hi=2.0)
    remote_s: float = setting(0.0, "REMOTE_CMD age limit (0: remote optional)", lo=0.0, hi=10.0)


@dataclass(frozen=True)
class RtkConfig:
    policy: str = setting("creep", "reaction to a fix below RTK fixed", choices=("creep", "stop"))
    creep_speed_mps: float = setting(0.2, "speed limit while creeping on float", lo=0.0, hi=1.0)
    debounce_s: float = setting(1.0, "RTK fixed must hold this long before full speed again",
                                lo=1.0, hi=60.0)
    max_correction_age_s: float = setting(5.0, "older corrections count as float", lo=0.5,
                                          hi=120.0)


@dataclass(frozen=True)
class SafetyConfig:
    max_xte_m: float = setting(0.5, "cross-track error that raises OFF_PATH", lo=0.02, hi=10.0)
    stop_within_s: float = setting(1.0, "a controlled stop must reach rest within this time",
                                   lo=0.1, hi=10.0)
    gnss_jump_m: float = setting(0.5, "fix/odometry disagreement rejected as a GNSS jump",
                                 lo=0.05, hi=20.0)
    max_gnss_jumps: int = setting(3, "consecutive rejected GNSS jumps that raise GNSS_JUMP",
                                  lo=1, hi=100)
    engage_max_distance_m: float = setting(
        0.5, "start/resume refused farther than this from the path point it would engage at",
        lo=0.05, hi=20.0)
    engage_max_heading_deg: float = setting(
        30.0, "start/resume refused when the heading differs more from the path's there",
        lo=1.0, hi=180.0)
    engage_max_heading_std_deg: float = setting(
        10.0, "start/resume/engage refused while the heading estimate is less certain (1 sigma)",
        lo=0.1, hi=90.0)
    progress_window_s: float = setting(
        2.0, "NO_PROGRESS: progress is compared with the track odometry over this window",
        lo=0.2, hi=30.0)
    progress_min_ratio: float = setting(
        0.5, "NO_PROGRESS: progress below this fraction of what the tracks travelled",
        lo=0.05, hi=1.0)
    progress_min_travel_m: float = setting(
        0.3, "NO_PROGRESS: checked only when the tracks travelled this far in the window",
        lo=0.01, hi=20.0)
    progress_min_turn_deg: float = setting(
        15.0, "NO_PROGRESS on a turn-on-the-spot segment: checked from this much track yaw",
        lo=1.0, hi=180.0)
    motor_mode_grace_s: float = setting(
        0.3, "FOLLOWING: TRACK_FB ActualMode other than DRIVE for this long while DRIVE is "
        "commanded (the motor controller stopped on its own) -> NO_PROGRESS", lo=0.05, hi=5.0)
    past_end_margin_m: float = setting(
        0.5, "beyond the path's end by more than this while following -> PAST_PATH_END",
        lo=0.05, hi=10.0)


@dataclass(frozen=True)
class ControlConfig:
    controller: str = setting("fsmc", "path tracking controller",
                              choices=("fsmc", "smc", "pid", "fuzzy", "purepursuit", "stanley"))
    speed_mps: float = setting(0.5, "nominal path speed (paths may ask for less)", lo=0.05,
                               hi=3.0)
    effective_gauge_factor: float = setting(1.0, "effective/geometric gauge (skid-steer slip)",
                                            lo=1.0, hi=3.0)
    max_yaw_rate_rps: float = setting(1.0, "yaw-rate command limit of every controller",
                                      lo=0.05, hi=5.0)
    schedule_speed_mps: float = setting(
        0.5, "speed the cross-track gains are set for; above it SMC/F-SMC/FUZZY k_y and PID "
        "kp, ki, kd scale with this/speed, PID preview with speed/this", lo=0.05, hi=3.0)
    sliding_k_y: float = setting(2.3, "SMC/F-SMC position law phi_d = path - atan(k_y*xte), 1/m",
                                 lo=0.01, hi=20.0)
    sliding_k: float = setting(2.5, "SMC/F-SMC linear reaching gain k (V' <= -k s^2), 1/s",
                               lo=0.01, hi=20.0)
    smc_eta: float = setting(0.15, "SMC switching gain eta of eta*sign(s), rad/s", lo=0.0, hi=5.0)
    fsmc_lambda: float = setting(9.479, "F-SMC normalisation s_n = lambda*s, 1/rad",
                                 lo=0.1, hi=100.0)
    fsmc_eta1: float = setting(0.2056, "F-SMC weight of the fuzzy switching term epsilon, rad/s",
                               lo=0.0, hi=5.0)
    fsmc_eta2: float = setting(4.0, "F-SMC weight of the fuzzy exponential term kappa*s, 1/s",
                               lo=0.0, hi=20.0)
    fsmc_kappa_min: float = setting(0.0278, "F-SMC floor of the fuzzy kappa (keeps V' < 0)",
                                    lo=0.0, hi=0.75)
    fsmc_drift_filter_s: float = setting(1.0, "F-SMC: time constant of the first-order filter "
                                         "on the estimator's drift (the disturbance term)",
                                         lo=0.0, hi=10.0)
    fsmc_drift_gate_m: float = setting(
        0.15, "F-SMC: the drift term is weighted by the membership of |xte| in 'on the line' "
        "(1 on it, 0 from this far off): a drift estimate taken away from the line (a push, "
        "a slide, the start) is not fed forward", lo=0.01, hi=100.0)
    fsmc_min_authority_rps: float = setting(
        0.1, "F-SMC keeps its yaw rate within what the machine turns at without the "
        "lateral-acceleration limit slowing it (vehicle.max_lateral_accel_mps2 / speed at the "
        "target speed, more below it), but allows at least |dphi_d/dt| plus this, rad/s",
        lo=0.0, hi=5.0)
    pid_kp: float = setting(9.954, "PID proportional gain on the preview lateral error, rad/s/m",
                            lo=0.0, hi=20.0)
    pid_ki: float = setting(0.3166, "PID integral gain, rad/s/(m s)", lo=0.0, hi=20.0)
    pid_kd: float = setting(0.4781, "PID derivative gain, rad/(m)", lo=0.0, hi=20.0)
    pid_preview_m: float = setting(0.5493, "PID error e = xte + preview*sin(heading error)",
                                   lo=0.0, hi=10.0)
    pid_integral_limit: float = setting(0.5, "PID integrator clamp (anti-windup), m s",
                                        lo=0.0, hi=100.0)
    fuzzy_lambda_de: float = setting(1.003, "FUZZY normalisation of the error rate, s/rad",
                                     lo=0.01, hi=100.0)
    fuzzy_gain: float = setting(0.3767, "FUZZY output scale: omega = -gain*u, rad/s per unit",
                                lo=0.01, hi=5.0)
    fuzzy_k_y: float = setting(5.829, "FUZZY position law phi_d = path - atan(k_y*xte), 1/m",
                               lo=0.01, hi=20.0)
    fuzzy_lambda: float = setting(4.642, "FUZZY normalisation of the error e_n = lambda*s, 1/rad",
                                  lo=0.1, hi=100.0)
    pp_min_radius_m: float = setting(1.438, "pure pursuit: slow down below this turn radius",
                                     lo=0.0, hi=100.0)
    pp_min_speed_mps: float = setting(0.1, "pure pursuit: regulated speed floor", lo=0.0, hi=1.0)
    pp_approach_dist_m: float = setting(1.0, "pure pursuit: slow down within this of the end",
                                        lo=0.0, hi=20.0)
    stanley_k: float = setting(1.494, "Stanley cross-track gain, 1/s", lo=0.0, hi=20.0)
    stanley_k_soft: float = setting(0.5493, "Stanley softening speed, m/s", lo=0.01, hi=5.0)
    stanley_k_heading: float = setting(3.856, "Stanley heading-to-yaw-rate gain, 1/s", lo=0.01,
                                       hi=20.0)


@dataclass(frozen=True)
class GuidanceConfig:
    search_window_m: float = setting(3.0, "nearest-point search: path ahead of the last match",
                                     lo=0.2, hi=50.0)
    acquire_window_m: float = setting(5.0, "first match: path searched from the start", lo=0.2,
                                      hi=10_000.0)
    lookahead_time_s: float = setting(0.8055, "pure pursuit lookahead = time * speed", lo=0.0,
                                      hi=10.0)
    lookahead_min_m: float = setting(0.1015, "shortest lookahead distance", lo=0.05, hi=20.0)
    lookahead_max_m: float = setting(3.0, "longest lookahead distance", lo=0.05, hi=50.0)
    curvature_preview_m: float = setting(1.5, "curvature preview distance for the speed profile",
                                         lo=0.0, hi=50.0)
    approach_decel_mps2: float = setting(0.3, "approach to the end: v <= sqrt(2*a*remaining)",
                                         lo=0.01, hi=10.0)
    approach_min_speed_mps: float = setting(0.05, "approach speed floor (so it arrives)",
                                            lo=0.01, hi=1.0)
    goal_tolerance_m: float = setting(0.1, "within this of the end and stopped: finished",
                                      lo=0.01, hi=5.0)
    stopped_speed_mps: float = setting(0.02, "speed below which the vehicle counts as stopped",
                                       lo=0.001, hi=0.5)


@dataclass(frozen=True)
class EstimationConfig:
    std_rtk_fixed_m: float = setting(0.02, "GNSS position std at RTK fixed (quality 4)",
                                     lo=0.001, hi=1.0)
    std_rtk_float_m: float = setting(0.3, "GNSS position std at RTK float (quality 5)",
                                     lo=0.01, hi=10.0)
    std_dgps_m: float = setting(0.7, "GNSS position std at DGPS (quality 2)", lo=0.01, hi=20.0)
    std_single_m: float = setting(2.0, "GNSS position std at single point (quality 1)",
                                  lo=0.01, hi=50.0)
    odometry_std_per_sqrt_m: float = setting(0.005, "track odometry random walk (slip removed), "
                                             "m/sqrt(m)",
                                             lo=0.0, hi=1.0)
    gyro_std_per_sqrt_s: float = setting(0.0003, "heading random walk on the IMU, rad/sqrt(s)",
                                         lo=0.0, hi=1.0)
    track_yaw_std_per_sqrt_s: float = setting(0.05, "heading random walk on track differential",
                                              lo=0.0, hi=1.0)
    cog_min_speed_mps: float = setting(0.2, "use course over ground above this speed",
                                       lo=0.01, hi=5.0)
    cog_std_rad: float = setting(0.05, "course-over-ground heading std", lo=0.001, hi=1.0)
    hdt_std_rad: float = setting(0.01, "dual-antenna (HDT) heading std", lo=0.0001, hi=1.0)
    hdt_offset_deg: float = setting(0.0, "HDT reads heading + this (deg clockwise; baseline yaw)",
                                    lo=-180.0, hi=180.0)
    jump_sigma: float = setting(3.0, "jump gate = safety.gnss_jump_m + sigma*predicted std",
                                lo=0.0, hi=20.0)
    jump_reinit_count: int = setting(5, "consecutive rejected fixes that re-initialise",
                                     lo=1, hi=1000)
    max_predict_dt_s: float = setting(0.5, "larger prediction steps are skipped (counted)",
                                      lo=0.01, hi=10.0)
    history_s: float = setting(1.0, "odometry history kept for latency compensation",
                               lo=0.1, hi=5.0)
    # the EKF's drift, slip and gyro-bias states (docs/control.md, "The EKF")
    drift_std_mps: float = setting(0.02, "lateral drift (crab) velocity: stationary 1-sigma",
                                   lo=0.0, hi=1.0)
    drift_tau_s: float = setting(20.0, "lateral drift: correlation time", lo=0.1, hi=3600.0)
    slip_init_std: float = setting(0.05, "track slip ratio: initial 1-sigma", lo=0.0, hi=0.5)
    slip_std_per_sqrt_s: float = setting(0.002, "track slip ratio: random walk per sqrt(s)",
                                         lo=0.0, hi=0.1)
    gyro_bias_init_std_rps: float = setting(0.005, "gyro z bias: initial 1-sigma, rad/s",
                                            lo=0.0, hi=0.5)
    gyro_bias_walk_rps: float = setting(2e-5, "gyro z bias: random walk, rad/s per sqrt(s)",
                                        lo=0.0, hi=0.01)
    gyro_noise_rps: float = setting(0.002, "gyro z white noise per sample (standstill "
                                    "calibration), rad/s", lo=1e-5, hi=0.5)
    still_speed_mps: float = setting(0.02, "standstill: both track speeds below this",
                                     lo=0.001, hi=0.5)
    still_gyro_rps: float = setting(0.05, "standstill: gyro z (bias removed) below this",
                                    lo=0.001, hi=1.0)
    bias_calibration_s: float = setting(5.0, "standstill before the gyro bias counts as "
                                        "calibrated (single antenna: before the alignment)",
                                        lo=0.1, hi=120.0)
    still_settle_s: float = setting(0.3, "standstill this long before the zero-rate update and "
                                    "the heading hold (a reversal or a stop in passing is not "
                                    "one)", lo=0.0, hi=10.0)
    heading_baseline_m: float = setting(0.5, "single antenna: RTK displacement that sets the "
                                        "heading (AgOpenGPS 0.5 m, Sunray 0.1-0.3 m)",
                                        lo=0.05, hi=10.0)
    heading_max_turn_dps: float = setting(45.0, "single antenna: no displacement heading above "
                                          "this turn rate (Sunray 45 deg/s)", lo=0.1,
                                          hi=360.0)
    heading_min_speed_mps: float = setting(0.1, "single antenna: no displacement heading "
                                           "below this speed", lo=0.01, hi=5.0)
    innovation_sigma: float = setting(4.0, "a position innovation beyond this many sigma widens "
                                      "the position variance by it (a push, a slide)",
                                      lo=1.0, hi=100.0)
    velocity_std_mps: float = setting(0.02, "GNSS velocity (RMC/VTG speed and course) std per "
                                      "axis, m/s", lo=0.001, hi=5.0)
    drift_cusum_k: float = setting(1.0, "drift change CUSUM: reference (slack) per GNSS "
                                   "velocity, sigma of the lateral innovation", lo=0.0, hi=10.0)
    drift_cusum_h: float = setting(5.0, "drift change CUSUM: threshold, sigma; a change found "
                                   "widens the drift variance by it (a push, a slope)",
                                   lo=0.5, hi=100.0)


@dataclass(frozen=True)
class FilesConfig:
    state_dir: str = setting("/var/lib/mowerd", "paths, telemetry and recordings live here")
    control_socket: str = setting("/run/mowerd/control.sock", "Unix control socket")
    max_upload_bytes: int = setting(8_000_000, "largest path file accepted", lo=1024,
                                    hi=200_000_000)
    max_origin_distance_m: float = setting(500.0, "path origin must be this close to the fix",
                                           lo=1.0, hi=100_000.0)
    max_path_points: int = setting(200_000, "most points a path file may have", lo=2,
                                   hi=2_000_000)
    min_point_spacing_m: float = setting(0.01, "closest two consecutive path points may be "
                                         "(bounds the guidance search per period)", lo=0.001,
                                         hi=1.0)
    working_radius_m: float = setting(1000.0, "every path point must lie within this of the "
                                      "path origin and of the fix", lo=1.0, hi=100_000.0)
    max_stored_paths: int = setting(100, "most path files kept (oldest non-active evicted)",
                                    lo=1, hi=10_000)
    max_store_bytes: int = setting(400_000_000, "most bytes of path files kept (oldest "
                                   "non-active evicted)", lo=1024, hi=100_000_000_000)


@dataclass(frozen=True)
class TelemetryConfig:
    enabled: bool = setting(True, "record runs into the SQLite store")
    db: str = setting("telemetry.sqlite", "database file (relative: under state_dir)")
    sample_rate_hz: float = setting(10.0, "time-series sample rate", lo=0.1, hi=100.0)
    retention_days: float = setting(90.0, "delete runs older than this", lo=1.0, hi=3650.0)
    max_db_mb: float = setting(2000.0, "delete oldest runs above this size", lo=10.0,
                               hi=1_000_000.0)
    queue_size: int = setting(8192, "records buffered for the writer thread (then dropped)",
                              lo=64, hi=1_000_000)
    commit_interval_s: float = setting(0.25, "longest time a record waits for its commit",
                                       lo=0.01, hi=0.5)
    retention_check_s: float = setting(60.0, "how often the writer applies the retention policy",
                                       lo=1.0, hi=86400.0)
    fuel_full_height_m: float = setting(0.32, "H3: fuel level of a full tank (paper: 0.32 m)",
                                        lo=0.01, hi=5.0)
    fuel_tank_area_m2: float = setting(math.nan, "tank cross-section for litres (nan: unknown)",
                                       lo=1e-4, hi=10.0)
    fuel_settle_window_s: float = setting(10.0, "level median window at run start/end",
                                          lo=0.5, hi=600.0)
    vibration_window_s: float = setting(2.0, "IMU acceleration window per vibration result",
                                        lo=0.1, hi=60.0)
    vibration_segment: int = setting(128, "Welch segment length in IMU samples", lo=8, hi=65536)


@dataclass(frozen=True)
class RecordingConfig:
    enabled: bool = setting(False, "record all CAN frames and the raw GNSS bytes")
    directory: str = setting("recordings", "recording directory (relative: under state_dir)")
    format: str = setting("blf", "CAN log format (python-can logger)", choices=("blf", "log"))
    max_bytes: int = setting(50_000_000, "rotate a recording file above this size",
                             lo=10_000, hi=100_000_000_000)


@dataclass(frozen=True)
class ImuConfig:
    source: str = setting("can", "where the IMU comes from: the DBC's IMU frames on the bus, "
                          "or a WitMotion sensor on a serial port (docs/imu.md)",
                          choices=("can", "witmotion"))
    port: str = setting("/dev/ttyUSB0", "serial device of the WitMotion IMU (pyserial URL ok)")
    baud: int = setting(115200, "serial baud rate (the sensor's own setting)",
                        choices=(9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600))
    frozen_samples: int = setting(10, "the same acceleration and rate words this many samples "
                                  "in a row: frozen data -> IMU_COUNTER", lo=2, hi=1000)
    reopen_backoff_s: float = setting(0.5, "first re-open delay when the port vanishes",
                                      lo=0.05, hi=30.0)
    reopen_backoff_max_s: float = setting(5.0, "longest re-open delay", lo=0.1, hi=300.0)
    max_read_bytes: int = setting(1024, "bytes read and framed per loop period at most; a "
                                  "larger backlog is discarded (counted)", lo=64, hi=65536)


@dataclass(frozen=True)
class DrivetrainConfig:
    """The machine's track drive between motor and track: one for every adapter that
    commands motor units (odrive, vesc, cia402); the native controller takes m/s."""

    gear_ratio: float = setting(math.nan, "motor turns per sprocket turn (nan: not set; "
                                "required by tracks.adapter odrive, vesc, cia402)",
                                lo=0.1, hi=1000.0)
    sprocket_radius_m: float = setting(math.nan, "track drive sprocket pitch radius (nan: not "
                                       "set; required as gear_ratio)", lo=0.01, hi=1.0)
    left_sign: int = setting(1, "+1, or -1 when the left motor turns backwards for forward",
                             choices=(1, -1))
    right_sign: int = setting(-1, "+1, or -1 when the right motor turns backwards for forward",
                              choices=(1, -1))


DRIVETRAIN_KEYS = ("gear_ratio", "sprocket_radius_m", "left_sign", "right_sign")
# where the drivetrain keys were before [tracks.drivetrain]: named in the error, not read
MOVED_KEYS = {f"tracks.{adapter}.{key}": f"tracks.drivetrain.{key}"
              for adapter in ("odrive", "vesc", "cia402") for key in DRIVETRAIN_KEYS}


@dataclass(frozen=True)
class ODriveConfig:
    dbc: str = setting("shipped", "CANSimple DBC file; shipped: dbc/odrive-cansimple.dbc as "
                       "ODrive publishes it (firmware v0.5.6)")
    left_node_id: int = setting(0, "axis.config.can.node_id of the left track's axis", lo=0, hi=7)
    right_node_id: int = setting(1, "axis.config.can.node_id of the right track's axis",
                                 lo=0, hi=7)
    heartbeat_timeout_s: float = setting(0.25, "Heartbeat age limit (heartbeat_rate_ms 100) "
                                         "-> TRACK_FB_TIMEOUT", lo=0.02, hi=2.0)
    encoder_timeout_s: float = setting(0.1, "Get_Encoder_Estimates age limit (encoder_rate_ms "
                                       "10) -> TRACK_FB_TIMEOUT", lo=0.02, hi=2.0)
    watchdog_timeout_s: float = setting(0.2, "axis.config.watchdog_timeout set on the ODrive "
                                        "(the device-side stop; mowerd does not write it, the "
                                        "SIL model and `mowerctl bench timeout` use it)",
                                        lo=0.05, hi=2.0)


@dataclass(frozen=True)
class VescConfig:
    left_id: int = setting(1, "VESC controller id of the left track", lo=0, hi=254)
    right_id: int = setting(2, "VESC controller id of the right track", lo=0, hi=254)
    pole_pairs: int = setting(7, "motor pole pairs (ERPM = RPM x pole pairs)", lo=1, hi=64)
    status_timeout_s: float = setting(0.1, "STATUS age limit (send_can_status rate 50 Hz) "
                                      "-> TRACK_FB_TIMEOUT", lo=0.02, hi=2.0)
    app_timeout_s: float = setting(0.2, "App Settings timeout_msec set on the VESC (the "
                                   "device-side stop; mowerd does not write it)", lo=0.05,
                                   hi=2.0)
    brake_current_a: float = setting(20.0, "SET_CURRENT_BRAKE current of an e-stop", lo=0.0,
                                     hi=300.0)
    current_limit_a: float = setting(60.0, "STATUS total current above this -> "
                                     "MOTOR_OVERCURRENT", lo=1.0, hi=500.0)
    fet_temp_limit_c: float = setting(80.0, "STATUS_4 FET temperature above this -> "
                                      "MOTOR_OVERTEMP", lo=20.0, hi=150.0)
    motor_temp_limit_c: float = setting(100.0, "STATUS_4 motor temperature above this -> "
                                        "MOTOR_OVERTEMP", lo=20.0, hi=200.0)


@dataclass(frozen=True)
class Cia402Config:
    eds: str = setting("shipped", "EDS/DCF object dictionary of the drives; shipped: "
                       "dbc/cia402_drive.eds, the SIL drive's")
    left_node_id: int = setting(2, "CANopen node id of the left track's drive", lo=1, hi=127)
    right_node_id: int = setting(3, "CANopen node id of the right track's drive", lo=1, hi=127)
    master_node_id: int = setting(1, "mowerd's node id: its heartbeat is 0x700 + this",
                                  lo=1, hi=127)
    heartbeat_ms: int = setting(50, "mowerd's heartbeat period", lo=10, hi=1000)
    consumer_ms: int = setting(200, "written to the drives' heartbeat consumer (0x1016): they "
                               "fault (0x6007 = 1, EMCY 0x8130) and brake when mowerd's "
                               "heartbeat is older (the device-side stop)", lo=20, hi=5000)
    drive_heartbeat_ms: int = setting(100, "written to the drives' producer heartbeat time "
                                      "(0x1017)", lo=10, hi=1000)
    drive_heartbeat_timeout_s: float = setting(0.3, "a drive's heartbeat age limit -> "
                                               "TRACK_FB_TIMEOUT", lo=0.02, hi=2.0)
    tpdo_timeout_s: float = setting(0.1, "a drive's TPDO1 age limit (event timer 20 ms) -> "
                                    "TRACK_FB_TIMEOUT", lo=0.02, hi=2.0)
    sdo_timeout_s: float = setting(0.2, "bring-up: wait this long for each SDO answer",
                                   lo=0.01, hi=5.0)
    sdo_retries: int = setting(2, "bring-up: send an unanswered SDO request again this often "
                               "before TRACK_UNKNOWN_NODE", lo=0, hi=10)
    enable_timeout_s: float = setting(0.25, "TRACK_ENABLE_REFUSED when a drive is not "
                                      "OPERATION ENABLED this long after DRIVE was asked "
                                      "(below safety.motor_mode_grace_s)", lo=0.05, hi=10.0)

    @property
    def eds_path(self) -> Path:
        return CIA402_EDS_PATH if self.eds == "shipped" else Path(self.eds)


@dataclass(frozen=True)
class TracksConfig:
    adapter: str = setting("mowerd", "track-drive adapter: mowerd (the native dbc/mowerd.dbc "
                           "protocol, the reference), odrive (CANSimple), vesc, cia402 (CANopen "
                           "CiA 402 drives)",
                           choices=("mowerd", "odrive", "vesc", "cia402"))
    scale_tolerance: float = setting(0.3, "mean track speed / GNSS ground speed off 1 by more "
                                     "than this over scale_window_s -> TRACK_SCALE", lo=0.05,
                                     hi=5.0)
    scale_window_s: float = setting(3.0, "window of the speed scale check", lo=0.5, hi=60.0)
    scale_min_speed_mps: float = setting(0.2, "the scale check runs only above this GNSS "
                                         "ground speed", lo=0.05, hi=3.0)
    drivetrain: DrivetrainConfig = field(default_factory=DrivetrainConfig)
    odrive: ODriveConfig = field(default_factory=ODriveConfig)
    vesc: VescConfig = field(default_factory=VescConfig)
    cia402: Cia402Config = field(default_factory=Cia402Config)


@dataclass(frozen=True)
class AlignmentConfig:
    """The alignment creep of a single-antenna machine (``start`` with ``align``)."""

    distance_m: float = setting(1.95, "creep this far in all (with reverse_m: ahead, back, "
                                "ahead) to find the heading", lo=0.2, hi=10.0)
    speed_mps: float = setting(0.2, "creep speed", lo=0.05, hi=1.0)
    reverse_m: float = setting(0.5, "the creep goes this far ahead, as far back, then ahead "
                               "again (0: straight ahead); a reversal splits the heading from "
                               "the drift's crab", lo=0.0, hi=5.0)
    timeout_s: float = setting(20.0, "the creep must cover its distance within this time",
                               lo=1.0, hi=300.0)


@dataclass(frozen=True)
class Config:
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    gnss: GnssConfig = field(default_factory=GnssConfig)
    can: CanConfig = field(default_factory=CanConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    timeouts: TimeoutConfig = field(default_factory=TimeoutConfig)
    rtk: RtkConfig = field(default_factory=RtkConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    estimation: EstimationConfig = field(default_factory=EstimationConfig)
    files: FilesConfig = field(default_factory=FilesConfig)
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    tracks: TracksConfig = field(default_factory=TracksConfig)
    alignment: AlignmentConfig = field(default_factory=AlignmentConfig)


# --------------------------------------------------------------------------- loading

# The guidance windows in points (window / files.min_point_spacing_m) bound the work of one
# period: the forward search is a scalar loop, the first match one vectorised pass.
MAX_WINDOW_POINTS = {"search_window_m": 2_000, "acquire_window_m": 100_000}


def _resolved_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _check_value(key: str, value: Any, ftype: Any, meta: dict[str, Any], errors: list[str]) -> Any:
    origin = typing.get_origin(ftype)
    if ftype is bool:
        if not isinstance(value, bool):
            errors.append(f"{key}: expected true or false, got {value!r}")
            return None
        return value
    if ftype is int:
        if isinstance(value, bool) or not isinstance(value, int):
            errors.append(f"{key}: expected an integer, got {value!r}")
            return None
    elif ftype is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            errors.append(f"{key}: expected a number, got {value!r}")
            return None
        try:
            value = float(value)
        except OverflowError:  # an integer literal beyond the float range
            value = math.inf
        if math.isinf(value) or (math.isnan(value) and not meta.get("nan_ok")):
            errors.append(f"{key}: must be a finite number, got {value!r}")
            return None
    elif ftype is str:
        if not isinstance(value, str) or not value:
            errors.append(f"{key}: expected a non-empty string, got {value!r}")
            return None
    elif origin in (list, tuple) and not isinstance(value, list):
        errors.append(f"{key}: expected a list, got {value!r}")
        return None
    lo, hi, choices = meta.get("lo"), meta.get("hi"), meta.get("choices")
    if choices is not None and value not in choices:
        allowed = ", ".join(repr(c) for c in choices)
        errors.append(f"{key}: {value!r} is not one of {allowed}")
        return None
    numeric = isinstance(value, int) or (isinstance(value, float) and not math.isnan(value))
    if numeric and ((lo is not None and value < lo) or (hi is not None and value > hi)):
        errors.append(f"{key}: {value!r} is outside the allowed range [{lo}, {hi}]")
        return None
    return value


def _build(cls: type, data: Any, prefix: str, errors: list[str]) -> Any:
    if not isinstance(data, dict):
        errors.append(f"{prefix.rstrip('.') or 'top level'}: expected a table, got {data!r}")
        return cls()
    hints = _resolved_types(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for unknown in sorted(set(data) - set(fields)):
        if f"{prefix}{unknown}" in MOVED_KEYS:
            errors.append(f"{prefix}{unknown}: moved to {MOVED_KEYS[prefix + unknown]} (one "
                          "drivetrain for every adapter): set it there once and delete it here")
            continue
        errors.append(f"{prefix}{unknown}: unknown key (known: {', '.join(sorted(fields))})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if name not in data:
            continue
        ftype = hints[name]
        if isinstance(ftype, type) and dataclasses.is_dataclass(ftype):
            kwargs[name] = _build(ftype, data[name], f"{prefix}{name}.", errors)
            continue
        if isinstance(ftype, types.UnionType):
            ftype = next(a for a in typing.get_args(ftype) if a is not type(None))
        meta = dict(f.metadata)
        meta["nan_ok"] = isinstance(f.default, float) and math.isnan(f.default)
        checked = _check_value(f"{prefix}{name}", data[name], ftype, meta, errors)
        if checked is not None:
            kwargs[name] = checked
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        errors.append(f"{prefix.rstrip('.') or 'top level'}: {exc}")
        return cls()


def _cross_checks(cfg: Config, errors: list[str]) -> None:
    v = cfg.vehicle
    if v.max_speed_mps > v.max_track_speed_mps:
        errors.append("vehicle.max_speed_mps: must not exceed vehicle.max_track_speed_mps "
                      f"({v.max_speed_mps} > {v.max_track_speed_mps})")
    if cfg.control.speed_mps > v.max_speed_mps:
        errors.append("control.speed_mps: must not exceed vehicle.max_speed_mps "
                      f"({cfg.control.speed_mps} > {v.max_speed_mps})")
    if cfg.rtk.creep_speed_mps > v.max_speed_mps:
        errors.append("rtk.creep_speed_mps: must not exceed vehicle.max_speed_mps")
    if 2.0 * cfg.alignment.reverse_m >= cfg.alignment.distance_m:
        errors.append("alignment.reverse_m: ahead and back must leave a last leg ahead "
                      "(2 x reverse_m < alignment.distance_m)")
    if cfg.gnss.reopen_backoff_max_s < cfg.gnss.reopen_backoff_s:
        errors.append("gnss.reopen_backoff_max_s: must be >= gnss.reopen_backoff_s")
    if cfg.can.reopen_backoff_max_s < cfg.can.reopen_backoff_s:
        errors.append("can.reopen_backoff_max_s: must be >= can.reopen_backoff_s")
    if math.isnan(cfg.gnss.origin_lat_deg) != math.isnan(cfg.gnss.origin_lon_deg):
        errors.append("gnss.origin_lat_deg / gnss.origin_lon_deg: give both or neither")
    if cfg.loop.max_stall_s < 2.0 / cfg.loop.rate_hz:
        errors.append("loop.max_stall_s: must be at least two periods of loop.rate_hz")
    if cfg.guidance.lookahead_max_m < cfg.guidance.lookahead_min_m:
        errors.append("guidance.lookahead_max_m: must be >= guidance.lookahead_min_m")
    for name in ("search_window_m", "acquire_window_m"):
        points = getattr(cfg.guidance, name) / cfg.files.min_point_spacing_m
        if points > MAX_WINDOW_POINTS[name]:
            errors.append(f"guidance.{name}: {points:.0f} points at files.min_point_spacing_m, "
                          f"more than {MAX_WINDOW_POINTS[name]} in one period")
    if cfg.files.max_store_bytes < cfg.files.max_upload_bytes:
        errors.append("files.max_store_bytes: must be >= files.max_upload_bytes")
    if cfg.estimation.history_s <= cfg.gnss.latency_s:
        errors.append("estimation.history_s: must exceed gnss.latency_s")
    stop_time = v.max_track_speed_mps / v.max_decel_mps2
    if stop_time > cfg.safety.stop_within_s + 1e-9:
        errors.append("safety.stop_within_s: a stop from vehicle.max_track_speed_mps at "
                      f"vehicle.max_decel_mps2 takes {stop_time:g} s "
                      f"> {cfg.safety.stop_within_s:g} s")
    # A stop is measured from the moment an input goes silent: detection, then the ramp.
    t = cfg.timeouts
    slowest = max((t.gnss_s, "timeouts.gnss_s"), (t.gnss_stale_s, "timeouts.gnss_stale_s"),
                  (t.imu_s, "timeouts.imu_s"), (t.track_fb_s, "timeouts.track_fb_s"))
    stop_after_loss = slowest[0] + v.max_speed_mps / v.max_decel_mps2
    if stop_after_loss > cfg.safety.stop_within_s + 1e-9:
        errors.append(f"safety.stop_within_s: {slowest[1]} + a stop from vehicle.max_speed_mps "
                      f"at vehicle.max_decel_mps2 takes {stop_after_loss:g} s "
                      f"> {cfg.safety.stop_within_s:g} s")
    _tracks_checks(cfg, errors)
    period = 1.0 / cfg.loop.rate_hz
    for name in ("imu_s", "track_fb_s"):
        if getattr(cfg.timeouts, name) < 2 * period:
            errors.append(f"timeouts.{name}: must be at least two loop periods ({2 * period:g} s)")


def _tracks_checks(cfg: Config, errors: list[str]) -> None:
    """The adapter's files, node ids and timeouts (its feedback timeouts in the stop budget)."""
    tr, v = cfg.tracks, cfg.vehicle
    timeouts: tuple[tuple[float, str], ...] = ()
    if tr.adapter != "mowerd":
        for key in ("gear_ratio", "sprocket_radius_m"):
            if math.isnan(getattr(tr.drivetrain, key)):
                errors.append(f"tracks.drivetrain.{key}: required with tracks.adapter = "
                              f"{tr.adapter!r} (the motor units per m/s of track)")
    if tr.adapter == "odrive":
        od = tr.odrive
        if od.dbc != "shipped" and not Path(od.dbc).is_file():
            errors.append(f"tracks.odrive.dbc: no such file {od.dbc!r}")
        if od.left_node_id == od.right_node_id:
            errors.append("tracks.odrive.right_node_id: must differ from left_node_id")
        timeouts = ((od.heartbeat_timeout_s, "tracks.odrive.heartbeat_timeout_s"),
                    (od.encoder_timeout_s, "tracks.odrive.encoder_timeout_s"))
    elif tr.adapter == "vesc":
        if tr.vesc.left_id == tr.vesc.right_id:
            errors.append("tracks.vesc.right_id: must differ from left_id")
        timeouts = ((tr.vesc.status_timeout_s, "tracks.vesc.status_timeout_s"),)
    elif tr.adapter == "cia402":
        timeouts = _cia402_checks(cfg, errors)
    for timeout, key in timeouts:
        if timeout + v.max_speed_mps / v.max_decel_mps2 > cfg.safety.stop_within_s + 1e-9:
            errors.append(f"safety.stop_within_s: {key} + a stop from vehicle.max_speed_mps at "
                          f"vehicle.max_decel_mps2 takes more than {cfg.safety.stop_within_s:g} s")


def _cia402_checks(cfg: Config, errors: list[str]) -> tuple[tuple[float, str], ...]:
    c = cfg.tracks.cia402
    if not c.eds_path.is_file():
        errors.append(f"tracks.cia402.eds: no such file {c.eds!r}")
    if len({c.left_node_id, c.right_node_id, c.master_node_id}) < 3:
        errors.append("tracks.cia402.right_node_id: left, right and master_node_id must differ")
    if c.consumer_ms < 2 * c.heartbeat_ms:
        errors.append("tracks.cia402.consumer_ms: must be at least two heartbeat_ms")
    if c.enable_timeout_s >= cfg.safety.motor_mode_grace_s:
        errors.append("tracks.cia402.enable_timeout_s: must be below safety.motor_mode_grace_s "
                      "(a refused enable is named, not a NO_PROGRESS)")
    return ((c.tpdo_timeout_s, "tracks.cia402.tpdo_timeout_s"),
            (c.drive_heartbeat_timeout_s, "tracks.cia402.drive_heartbeat_timeout_s"))


def parse_config(data: dict[str, Any], source: str = "<config>") -> Config:
    """Validate an already-parsed TOML document; raise ConfigError listing every problem."""
    errors: list[str] = []
    cfg = _build(Config, data, "", errors)
    if not errors:
        _cross_checks(cfg, errors)
    if errors:
        raise ConfigError(source, errors)
    return cfg


def checked(cfg: Config, source: str) -> Config:
    """A config changed in code (``mowerctl sim --tracks``) through the cross-field checks
    of a file; raise ConfigError listing every problem."""
    errors: list[str] = []
    _cross_checks(cfg, errors)
    if errors:
        raise ConfigError(source, errors)
    return cfg


def load_config(path: str | Path) -> Config:
    """Read and validate a TOML config file; raise ConfigError naming every bad key."""
    return parse_config(_read_toml(Path(path)), str(path))


def load_settings(cls: type[T], path: str | Path) -> T:
    """Read a TOML file into any tree of :func:`setting` dataclasses (``mowerd-ntrip``'s
    config is one); raise ConfigError naming every bad key."""
    errors: list[str] = []
    settings = _build(cls, _read_toml(Path(path)), "", errors)
    if errors:
        raise ConfigError(str(path), errors)
    return typing.cast(T, settings)


def _read_toml(p: Path) -> dict[str, Any]:
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(str(p), [f"cannot read file: {exc.strerror or exc}"]) from exc
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), [f"not UTF-8 text: {exc}"]) from exc
    except ValueError as exc:  # TOMLDecodeError, or an integer literal over 4300 digits
        raise ConfigError(str(p), [f"TOML syntax error: {exc}"]) from exc
    return data


def describe(cls: type = Config, prefix: str = "") -> list[tuple[str, Any, str, str]]:
    """(key, default, allowed, doc) for every setting: the source of the README table."""
    rows: list[tuple[str, Any, str, str]] = []
    hints = _resolved_types(cls)
    for f in dataclasses.fields(cls):
        ftype = hints[f.name]
        if isinstance(ftype, type) and dataclasses.is_dataclass(ftype):
            rows.extend(describe(ftype, f"{prefix}{f.name}."))
            continue
        m = f.metadata
        if m.get("choices"):
            allowed = " | ".join(str(c) for c in m["choices"])
        elif m.get("lo") is not None or m.get("hi") is not None:
            allowed = f"[{m.get('lo')}, {m.get('hi')}]"
        else:
            allowed = ""
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            raise TypeError(f"config field {prefix}{f.name} has no default")
        rows.append((f"{prefix}{f.name}", default, allowed, m.get("doc", "")))
    return rows
