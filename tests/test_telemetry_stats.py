"""RunStatistics: time per fix state, float->fix recoveries, jumps, ages, stops."""

from __future__ import annotations

from daemon.telemetry.stats import RunStatistics


def test_run_statistics_time_in_fix_states_recoveries_and_stops() -> None:
    s = RunStatistics()
    for i, q in enumerate([4, 4, 5, 5, 4, 1, 0, 0, 4]):
        s.tick(i * 0.5, q, 0.5 * i, 0.001 * (i % 4))
    s.gnss_jump_rejected()
    s.stopped("pause")
    s.stopped("pause")
    r = s.snapshot()
    assert (r.time_fixed_s, r.time_float_s, r.time_single_s, r.time_nofix_s) == (
        1.5, 1.0, 0.5, 1.0)
    assert r.float_fix_recoveries == 1 and r.gnss_jumps_rejected == 1
    assert r.max_correction_age_s == 4.0 and r.longest_iteration_s == 0.003
    assert r.stops_by_cause == {"pause": 2}
