"""companion.config: defaults, TOML round trip, every bad value refused with key/value/range."""

from __future__ import annotations

import subprocess
import sys

import pytest
import tomllib

from companion.config import (
    AppConfig,
    ConfigError,
    SelectionConfig,
    VehicleConfig,
    config_from_dict,
    defaults_toml,
    load_config,
)


def test_defaults_are_a_small_quadcopter() -> None:
    c = AppConfig()
    assert c.vehicle.kind == "multicopter"
    assert (c.vehicle.footprint_length_m, c.vehicle.footprint_width_m) == (2.0, 2.0)
    assert c.selection.reverify_agl_m == (15.0, 8.0)
    assert c.selection.search_step_m == 6.0 and c.selection.search_max_agl_m == 25.0


def test_print_defaults_loads_back(tmp_path) -> None:
    text = defaults_toml()
    p = tmp_path / "c.toml"
    p.write_text(text)
    assert load_config(p) == AppConfig()
    assert config_from_dict(tomllib.loads(text)) == AppConfig()


def test_partial_file_overrides_and_int_for_float(tmp_path) -> None:
    p = tmp_path / "c.toml"
    p.write_text('[vehicle]\nfootprint_length_m = 3\nparachute = true\n'
                 '[selection]\nreverify_agl_m = [20, 10, 5]\n')
    c = load_config(p)
    assert c.vehicle.footprint_length_m == 3.0 and c.vehicle.parachute is True
    assert c.selection.reverify_agl_m == (20, 10, 5)
    assert c.camera == AppConfig().camera


@pytest.mark.parametrize(
    "data, key, value",
    [
        ({"vehicle": {"footprint_length_m": 0.0}}, "vehicle.footprint_length_m", 0.0),
        ({"vehicle": {"kind": "helicopter"}}, "vehicle.kind", "helicopter"),
        ({"vehicle": {"motor_count": 2.5}}, "vehicle.motor_count", 2.5),
        ({"vehicle": {"parachute": "yes"}}, "vehicle.parachute", "yes"),
        ({"camera": {"hfov_deg": float("nan")}}, "camera.hfov_deg", None),
        ({"triggers": {"cell_critical_v": 5.0}}, "triggers.cell_critical_v", 5.0),
        ({"selection": {"reverify_agl_m": [15, -1]}}, "selection.reverify_agl_m", (15, -1)),
        ({"autopilot": {"kind": "inav"}}, "autopilot.kind", "inav"),
        ({"selection": {"exclude_classes": ["road", "lava"]}}, "selection.exclude_classes",
         ("road", "lava")),
        ({"vehicle": {"wingspan_m": 2}}, "vehicle.wingspan_m", 2),
        ({"selection": {"last_resort_classes": ["water", "lava"]}},
         "selection.last_resort_classes", ("water", "lava")),
        ({"selection": {"max_unsafe_prob": 1.5}}, "selection.max_unsafe_prob", 1.5),
        ({"selection": {"confirm_frames": 0}}, "selection.confirm_frames", 0),
        ({"vehicle": {"drag_time_s": 0.0}}, "vehicle.drag_time_s", 0.0),
        ({"nonsense": {}}, "nonsense", {}),
    ],
)
def test_bad_values_refused_with_key_value_range(data, key, value) -> None:
    with pytest.raises(ConfigError) as ei:
        config_from_dict(data)
    assert ei.value.key == key
    if value is not None:
        assert ei.value.value == value
    assert "expected" in str(ei.value) and key in str(ei.value)


def test_range_message_names_the_range() -> None:
    with pytest.raises(ConfigError, match=r"\[0.2, 100.0\] m"):
        VehicleConfig(footprint_width_m=200.0)
    with pytest.raises(ConfigError, match="search_max_tries"):
        SelectionConfig(search_max_tries=-1)


def test_cross_field_rule() -> None:
    with pytest.raises(ConfigError, match="cell_critical_v"):
        config_from_dict({"triggers": {"cell_low_v": 3.4, "cell_critical_v": 3.5}})


def test_bad_toml_file(tmp_path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("[vehicle\n")
    with pytest.raises(ConfigError, match="valid TOML"):
        load_config(p)


def test_cli_print_defaults() -> None:
    out = subprocess.run([sys.executable, "-m", "companion.cli", "config", "--print-defaults"],
                         capture_output=True, text=True, check=True).stdout
    assert config_from_dict(tomllib.loads(out)) == AppConfig()
