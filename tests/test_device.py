"""Device files: loading, defaults, and a clear error for every broken rule."""

from __future__ import annotations

import math

import pytest

from virco.design.device import (SCHEMA, DeviceError, default_device_path, device_from_mapping,
                                 load_device)

TABLE_I = {"m": 8.0e-6, "K_v": 7.32e-5, "K_m": -9.79e-4, "K_e": 3.73e-7, "K_m_c": 5.0e-3,
           "K_v_c": 2.2e-4, "w0": 140.0}


def minimal() -> dict:
    """Exactly the required keys: the identified plant, the target model, w0, K_i, i_max, Ts."""
    return {
        "plant": {"m": 8.0e-6, "K_v": 7.32e-5, "K_m": -9.79e-4, "K_e": 3.73e-7, "x_u": 0.0},
        "target": {"K_m_c": 5.0e-3, "K_v_c": 2.2e-4},
        "observer": {"w0": 140.0},
        "controller": {"K_i": 1.0e5, "i_max": 2.0},
        "sampling": {"Ts": 1.0e-3},
    }


def test_default_device_is_table_one(default_device):
    for key, value in TABLE_I.items():
        assert getattr(default_device, key) == value
    assert default_device.name == "eggsense_table1"


def test_minimal_file_is_complete_and_defaults_fill_in():
    d = device_from_mapping(minimal())
    assert d.gains == "paper" and d.method == "zoh"
    required = {f.name for f in SCHEMA if f.required}
    given = {f"{s}.{k}" for s, keys in minimal().items() for k in keys}
    assert required == given, "the required keys are exactly the identified and tuned ones"


@pytest.mark.parametrize("field", [f for f in SCHEMA if f.required], ids=lambda f: f.name)
def test_each_required_key_missing_is_named(field):
    data = minimal()
    del data[field.section][field.key]
    with pytest.raises(DeviceError, match=rf"missing required key {field.name}\b"):
        device_from_mapping(data, source="dev.toml")


@pytest.mark.parametrize("key,value,rule", [
    ("m", 0.0, "> 0"), ("m", -1e-6, "> 0"), ("K_e", 0.0, "> 0"), ("K_m_c", -5e-3, "> 0"),
    ("K_v_c", 0.0, "> 0"), ("w0", -140.0, "> 0"), ("Ts", 0.0, "> 0"), ("i_max", 0.0, "> 0"),
    ("K_i", -1.0, ">= 0"), ("K_v", math.inf, "finite"), ("K_m", math.nan, "finite"),
    ("x_u", -math.inf, "finite"), ("w0", math.inf, "finite"),
    # 0 would count the rounding of the reference's arithmetic as a move.
    ("freeze_ref_move", 0.0, "> 0"),
])
def test_rule_violations_name_file_key_value_rule(key, value, rule):
    data = minimal()
    section = next(f.section for f in SCHEMA if f.key == key)
    data.setdefault(section, {})[key] = value
    with pytest.raises(DeviceError) as err:
        device_from_mapping(data, source="dev.toml")
    text = str(err.value)
    assert "dev.toml" in text and f"{section}.{key}" in text and rule in text
    assert repr(float(value)) in text


def test_zero_integral_gain_is_allowed():
    data = minimal()
    data["controller"]["K_i"] = 0.0
    assert device_from_mapping(data).K_i == 0.0


@pytest.mark.parametrize("mutate,needle", [
    (lambda d: d["plant"].update(mass=8e-6), "unknown key plant.mass"),
    (lambda d: d.update(plnat={"m": 1.0}), "unknown section [plnat]"),
    (lambda d: d["observer"].update(w0="140"), "observer.w0 = '140' must be a number"),
    (lambda d: d["controller"].update(K_i=True), "controller.K_i = True must be a number"),
    (lambda d: d["observer"].update(gains="pole"), "observer.gains = 'pole'"),
    (lambda d: d["sampling"].update(method="rk4"), "sampling.method = 'rk4'"),
])
def test_typos_and_wrong_types_are_rejected(mutate, needle):
    data = minimal()
    mutate(data)
    with pytest.raises(DeviceError) as err:
        device_from_mapping(data, source="dev.toml")
    assert needle in str(err.value)


def test_toml_errors_and_unreadable_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\nm = 1\n")
    with pytest.raises(DeviceError, match="not valid TOML"):
        load_device(bad)
    with pytest.raises(DeviceError, match="cannot read device file"):
        load_device(tmp_path / "missing.toml")


def test_to_toml_round_trips_exactly(tmp_path, default_device):
    odd = default_device.with_overrides(w0=123.456789012345, x_u=-3.3e-4, gains="exact")
    path = tmp_path / "odd.toml"
    path.write_text(odd.to_toml())
    again = load_device(path)
    assert dict(again.values) == dict(odd.values)


def test_overrides_are_validated(default_device):
    assert default_device.with_overrides(w0=100.0).w0 == 100.0
    with pytest.raises(DeviceError, match=r"observer.w0 = -1.0 .*> 0"):
        default_device.with_overrides(w0=-1.0)
    with pytest.raises(DeviceError, match="unknown parameter 'w1'"):
        default_device.with_overrides(w1=1.0)


def test_default_device_file_loads_from_the_package():
    assert default_device_path().is_file()
    load_device(default_device_path())
