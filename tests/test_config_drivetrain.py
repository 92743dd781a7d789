"""``[tracks.drivetrain]``: the machine's gear ratio, sprocket radius and direction signs,
declared once for every adapter; the old per-adapter keys are errors that say where the
key went; an adapter that commands motor units needs the geometry set."""

from __future__ import annotations

import math

import pytest

from daemon.config import MOVED_KEYS, ConfigError, parse_config
from daemon.core.tracks import side_scales
from hil.plant.drive_models import drive_model_for

GEOMETRY = {"gear_ratio": 15.0, "sprocket_radius_m": 0.1, "left_sign": -1, "right_sign": 1}


def tracks(adapter: str, **sections: dict[str, object]) -> dict[str, object]:
    return {"tracks": {"adapter": adapter, **sections}}


@pytest.mark.parametrize("adapter", ["odrive", "vesc", "cia402"])
@pytest.mark.parametrize("key", ["gear_ratio", "sprocket_radius_m", "left_sign", "right_sign"])
def test_an_old_per_adapter_key_is_an_error_naming_both_places(adapter: str, key: str) -> None:
    """A config written before [tracks.drivetrain] does not start with its old keys ignored
    (a silently wrong speed scale): each one is named with the key that replaces it."""
    doc = tracks(adapter, drivetrain={"gear_ratio": 20.0, "sprocket_radius_m": 0.08},
                 **{adapter: {key: GEOMETRY[key]}})
    with pytest.raises(ConfigError) as err:
        parse_config(doc)
    assert err.value.errors == [f"tracks.{adapter}.{key}: moved to tracks.drivetrain.{key} "
                                "(one drivetrain for every adapter): set it there once and "
                                "delete it here"]


def test_every_old_key_is_reported_at_once() -> None:
    doc = {"tracks": {a: {k: v for k, v in GEOMETRY.items()} for a in ("odrive", "vesc",
                                                                      "cia402")}}
    with pytest.raises(ConfigError) as err:
        parse_config(doc)
    assert sorted(e.split(":")[0] for e in err.value.errors) == sorted(MOVED_KEYS)


@pytest.mark.parametrize("adapter", ["odrive", "vesc", "cia402"])
def test_an_adapter_in_motor_units_needs_the_geometry(adapter: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_config(tracks(adapter))
    assert err.value.errors == [
        f"tracks.drivetrain.{key}: required with tracks.adapter = '{adapter}' (the motor "
        "units per m/s of track)" for key in ("gear_ratio", "sprocket_radius_m")]


def test_the_native_adapter_needs_no_geometry() -> None:
    cfg = parse_config({})
    assert cfg.tracks.adapter == "mowerd" and math.isnan(cfg.tracks.drivetrain.gear_ratio)


@pytest.mark.parametrize(("adapter", "per_turn"), [("odrive", 1.0), ("vesc", 60.0 * 7),
                                                   ("cia402", 60.0)])
def test_one_drivetrain_scales_every_adapter_and_its_device_model(adapter: str,
                                                                  per_turn: float) -> None:
    """Motor rev/s, ERPM (7 pole pairs) and rpm per m/s all come from the one geometry, and
    the SIL device model is configured with the same scale and signs as the adapter."""
    cfg = parse_config(tracks(adapter, drivetrain=GEOMETRY, vesc={"pole_pairs": 7}))
    left, right = side_scales(cfg)
    k = per_turn * 15.0 / (2 * math.pi * 0.1)
    assert left.units_per_mps == pytest.approx(k) == right.units_per_mps
    assert (left.sign, right.sign) == (-1, 1)
    model = drive_model_for(cfg)
    assert model is not None
    assert (model.left_sign, model.right_sign) == (-1, 1)
    units = {"odrive": "turns_per_m", "vesc": "erpm_per_mps", "cia402": "rpm_per_mps"}[adapter]
    assert getattr(model, units) == pytest.approx(k)
