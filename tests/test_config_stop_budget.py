"""The config refuses limits under which a stop after an input loss cannot fit in time."""

import pytest

from daemon.config import ConfigError, parse_config


def test_defaults_fit_the_stop_budget() -> None:
    cfg = parse_config({})
    detect = max(cfg.timeouts.gnss_s, cfg.timeouts.imu_s, cfg.timeouts.track_fb_s)
    assert detect + cfg.vehicle.max_speed_mps / cfg.vehicle.max_decel_mps2 \
        <= cfg.safety.stop_within_s


def test_slow_gnss_timeout_is_refused_naming_the_keys() -> None:
    with pytest.raises(ConfigError) as err:
        parse_config({"timeouts": {"gnss_s": 0.8}})
    (msg,) = err.value.errors
    assert msg.startswith("safety.stop_within_s: timeouts.gnss_s")
    assert "1.2 s > 1 s" in msg


def test_a_longer_stop_budget_accepts_it() -> None:
    cfg = parse_config({"timeouts": {"gnss_s": 0.8}, "safety": {"stop_within_s": 1.5}})
    assert cfg.timeouts.gnss_s == 0.8
