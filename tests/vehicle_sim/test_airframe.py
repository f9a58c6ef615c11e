"""Airframe TOML loading and validation (SPEC §2)."""

import re
from importlib import resources

import pytest

from clikit.errors import UserError
from vehicle_sim.airframe import AIRFRAME_NAMES, FIELDS, load_airframe


@pytest.mark.parametrize("name", AIRFRAME_NAMES)
def test_shipped_airframes_load(name):
    airframe = load_airframe(name)
    assert airframe.name == name
    assert airframe.thrust_to_weight > 1.5
    assert airframe.rotor_speed_min_radps < airframe.hover_rotor_speed_radps < airframe.rotor_speed_max_radps


def test_os4_numbers_are_the_spec_numbers():
    a = load_airframe("os4")
    assert a.mass_kg == 0.650
    assert a.inertia_kgm2 == (7.5e-3, 7.5e-3, 1.3e-2)
    assert (a.arm_length_m, a.thrust_coeff_n_s2, a.drag_coeff_nm_s2, a.rotor_inertia_kgm2) == (
        0.23,
        3.13e-5,
        7.5e-7,
        6e-5,
    )
    assert a.thrust_to_weight == pytest.approx(2.0, abs=0.01)
    assert a.motor_time_constant_s == 0.02


def os4_text():
    return resources.files("vehicle_sim").joinpath("airframes", "os4.toml").read_text()


def with_field(text, field, replacement_block):
    """Replace the table of ``field`` by ``replacement_block``."""
    pattern = re.compile(rf"^\[{field}\]\n(?:[^\[\n].*\n|\n)*", re.M)
    assert pattern.search(text), field
    return pattern.sub(replacement_block, text, count=1)


BROKEN = [
    ("missing", lambda t: with_field(t, "mass", ""), "missing field 'mass'"),
    ("unknown", lambda t: t + '\n[wingspan]\nvalue = 1.0\nunit = "m"\nsource = "x"\n', "unknown field 'wingspan'"),
    (
        "range",
        lambda t: with_field(t, "mass", '[mass]\nvalue = -1.0\nunit = "kg"\nsource = "x"\n\n'),
        "'mass.value' = -1.0 kg is out of range",
    ),
    (
        "type",
        lambda t: with_field(t, "arm_length", '[arm_length]\nvalue = "long"\nunit = "m"\nsource = "x"\n\n'),
        "'arm_length.value' must be a number",
    ),
    (
        "unit",
        lambda t: with_field(t, "arm_length", '[arm_length]\nvalue = 23.0\nunit = "cm"\nsource = "x"\n\n'),
        "'arm_length.unit' must be 'm'",
    ),
    (
        "no source",
        lambda t: with_field(t, "arm_length", '[arm_length]\nvalue = 0.2\nunit = "m"\n\n'),
        "missing field 'arm_length.source'",
    ),
    (
        "not a table",
        lambda t: "arm_length = 0.2\n" + with_field(t, "arm_length", ""),
        "field 'arm_length' must be a table",
    ),
    ("syntax", lambda t: t + "\n[broken\n", "TOML syntax error"),
    (
        "cannot hover",
        lambda t: with_field(
            t, "rotor_speed_max", '[rotor_speed_max]\nvalue = 200.0\nunit = "rad/s"\nsource = "x"\n\n'
        ),
        "cannot hover",
    ),
]


@pytest.mark.parametrize("label,mutate,message", BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_airframe_names_file_and_field(tmp_path, label, mutate, message):
    path = tmp_path / f"{label.replace(' ', '_')}.toml"
    path.write_text(mutate(os4_text()))
    with pytest.raises(UserError) as info:
        load_airframe(path)
    text = str(info.value)
    assert str(path) in text
    assert message in text


def test_unknown_name_is_a_clear_error():
    with pytest.raises(UserError, match="not a shipped airframe"):
        load_airframe("concorde")


def test_every_field_is_documented_with_unit():
    for key, spec in FIELDS.items():
        assert spec.unit and spec.doc, key
