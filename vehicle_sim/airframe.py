"""Airframes as data: TOML files with a value, a unit and a source per number (SPEC §2).

A file holds ``name`` and ``description`` strings and one table per
parameter in :data:`FIELDS`, e.g.::

    [mass]
    value = 0.650
    unit = "kg"
    source = "Bouabdallah & Siegwart, ICRA 2005, Table I"

Loading rejects a missing, unknown, mistyped, wrongly-united or
out-of-range field with a :class:`~clikit.errors.UserError` naming the
file and the field.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from clikit.errors import UserError
from geoframes.geodesy import STANDARD_GRAVITY_MPS2


@dataclass(frozen=True)
class FieldSpec:
    """What one airframe parameter must be: its unit and its physical range."""

    unit: str
    min_value: float
    max_value: float
    doc: str


# name in the file -> spec. Ranges are generous physical bounds, from a 10 g
# nano-quadrotor to a 50 kg heavy-lifter; they catch typos and unit slips.
FIELDS: dict[str, FieldSpec] = {
    "mass": FieldSpec("kg", 0.005, 50.0, "total mass m"),
    "inertia_xx": FieldSpec("kg m^2", 1e-7, 10.0, "principal moment of inertia about body x (FLU)"),
    "inertia_yy": FieldSpec("kg m^2", 1e-7, 10.0, "principal moment of inertia about body y (FLU)"),
    "inertia_zz": FieldSpec("kg m^2", 1e-7, 10.0, "principal moment of inertia about body z (FLU)"),
    "arm_length": FieldSpec("m", 0.01, 2.0, "l: centre of mass to rotor axis"),
    "thrust_coeff": FieldSpec("N s^2", 1e-10, 1e-2, "k: rotor thrust F = k w^2"),
    "drag_coeff": FieldSpec("N m s^2", 1e-13, 1e-3, "d: rotor reaction torque d w^2"),
    "rotor_inertia": FieldSpec("kg m^2", 0.0, 1e-2, "J_r: rotor moment of inertia about its axis"),
    "rotor_speed_min": FieldSpec("rad/s", 0.0, 5000.0, "armed idle rotor speed"),
    "rotor_speed_max": FieldSpec("rad/s", 10.0, 10000.0, "saturation rotor speed"),
    "motor_time_constant": FieldSpec("s", 0.0, 1.0, "tau_m: first-order motor lag (0: ideal motor, no lag)"),
    "body_drag_x": FieldSpec("N s^2/m^2", 0.0, 10.0, "C_D along body x: F = -|v_a| C_D v_a"),
    "body_drag_y": FieldSpec("N s^2/m^2", 0.0, 10.0, "C_D along body y"),
    "body_drag_z": FieldSpec("N s^2/m^2", 0.0, 10.0, "C_D along body z"),
    "rot_damping_x": FieldSpec("N m s/rad", 0.0, 10.0, "C_M about body x: M = -C_M (omega - omega_gust)"),
    "rot_damping_y": FieldSpec("N m s/rad", 0.0, 10.0, "C_M about body y"),
    "rot_damping_z": FieldSpec("N m s/rad", 0.0, 10.0, "C_M about body z"),
    "rotor_span": FieldSpec("m", 0.02, 5.0, "b: rotor tip-to-tip span (Dryden rotational gusts)"),
}

AIRFRAME_NAMES: tuple[str, ...] = ("os4", "x500", "crazyflie", "os4_thesis")
DEFAULT_AIRFRAME = "os4"


@dataclass(frozen=True)
class Airframe:
    """Physical parameters of one plus-configuration quadrotor (SPEC §2).

    Rotors 1-4 sit on +x, +y, -x, -y of the FLU body at ``arm_length_m``;
    1 and 3 spin clockwise seen from above, 2 and 4 counter-clockwise.
    """

    name: str
    description: str
    mass_kg: float
    inertia_kgm2: tuple[float, float, float]
    """Ixx, Iyy, Izz, principal, FLU body."""
    arm_length_m: float
    thrust_coeff_n_s2: float
    """k in F_i = k w_i^2."""
    drag_coeff_nm_s2: float
    """d in the reaction torque d w_i^2."""
    rotor_inertia_kgm2: float
    rotor_speed_min_radps: float
    rotor_speed_max_radps: float
    motor_time_constant_s: float
    drag_coeff_body: tuple[float, float, float]
    """C_D per body axis, N s^2/m^2: F_aero = R (-|v_a| C_D v_a) (SPEC §4)."""
    rot_damping_nms: tuple[float, float, float]
    """C_M per body axis, N m s/rad: M_aero = -C_M (omega - omega_gust) (SPEC §4)."""
    rotor_span_m: float
    source: str
    """Where the file came from, and the per-number sources, for reports."""

    @property
    def hover_rotor_speed_radps(self) -> float:
        """Rotor speed at which four rotors carry the weight: 4 k w^2 = m g."""
        return math.sqrt(self.mass_kg * STANDARD_GRAVITY_MPS2 / (4.0 * self.thrust_coeff_n_s2))

    @property
    def thrust_to_weight(self) -> float:
        return 4.0 * self.thrust_coeff_n_s2 * self.rotor_speed_max_radps**2 / (self.mass_kg * STANDARD_GRAVITY_MPS2)


def load_airframe(name_or_path: str | Path) -> Airframe:
    """Load a shipped airframe by name (``os4``, ``x500``, ``crazyflie``, ``os4_thesis``) or a TOML file by path.

    Raises :class:`UserError` naming the file and the field for any problem.
    """
    text_name = str(name_or_path)
    if text_name in AIRFRAME_NAMES:
        resource = resources.files("vehicle_sim").joinpath("airframes", f"{text_name}.toml")
        return parse_airframe(resource.read_text(encoding="utf-8"), f"<airframe {text_name}> {resource}")
    path = Path(name_or_path)
    if not path.is_file():
        raise UserError(
            f"airframe {text_name!r}: not a shipped airframe ({', '.join(AIRFRAME_NAMES)}) and no such file"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise UserError(f"{path}: cannot read airframe file: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise UserError(f"{path}: not a UTF-8 text (TOML) file: byte {exc.start} is invalid") from None
    return parse_airframe(text, str(path))


def parse_airframe(text: str, origin: str) -> Airframe:
    """Parse airframe TOML ``text``; ``origin`` names the file in error messages."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{origin}: TOML syntax error: {exc}") from exc

    allowed = set(FIELDS) | {"name", "description"}
    for key in data:
        if key not in allowed:
            raise UserError(f"{origin}: unknown field {key!r} (allowed: {', '.join(sorted(allowed))})")
    for key in ("name", "description"):
        if key not in data:
            raise UserError(f"{origin}: missing field {key!r}")
        if not isinstance(data[key], str) or not data[key].strip():
            raise UserError(f"{origin}: field {key!r} must be a non-empty string")

    values: dict[str, float] = {}
    sources: list[str] = []
    for key, spec in FIELDS.items():
        values[key] = _read_number(data, key, spec, origin)
        sources.append(f"{key}: {data[key]['source']}")

    if values["rotor_speed_min"] >= values["rotor_speed_max"]:
        raise UserError(
            f"{origin}: field 'rotor_speed_min' ({values['rotor_speed_min']}) must be below "
            f"'rotor_speed_max' ({values['rotor_speed_max']})"
        )
    ixx, iyy, izz = values["inertia_xx"], values["inertia_yy"], values["inertia_zz"]
    if ixx + iyy < izz or iyy + izz < ixx or izz + ixx < iyy:
        raise UserError(f"{origin}: fields 'inertia_xx/yy/zz' violate the triangle inequality of a rigid body")
    thrust_to_weight = (
        4.0 * values["thrust_coeff"] * values["rotor_speed_max"] ** 2 / (values["mass"] * STANDARD_GRAVITY_MPS2)
    )
    if thrust_to_weight <= 1.05:
        raise UserError(
            f"{origin}: fields 'thrust_coeff'/'rotor_speed_max' give thrust-to-weight "
            f"{thrust_to_weight:.2f}, the vehicle cannot hover (need > 1.05)"
        )

    return Airframe(
        name=data["name"],
        description=data["description"],
        mass_kg=values["mass"],
        inertia_kgm2=(ixx, iyy, izz),
        arm_length_m=values["arm_length"],
        thrust_coeff_n_s2=values["thrust_coeff"],
        drag_coeff_nm_s2=values["drag_coeff"],
        rotor_inertia_kgm2=values["rotor_inertia"],
        rotor_speed_min_radps=values["rotor_speed_min"],
        rotor_speed_max_radps=values["rotor_speed_max"],
        motor_time_constant_s=values["motor_time_constant"],
        drag_coeff_body=(values["body_drag_x"], values["body_drag_y"], values["body_drag_z"]),
        rot_damping_nms=(values["rot_damping_x"], values["rot_damping_y"], values["rot_damping_z"]),
        rotor_span_m=values["rotor_span"],
        source=f"{origin}; " + "; ".join(sources),
    )


def _read_number(data: dict, key: str, spec: FieldSpec, origin: str) -> float:
    if key not in data:
        raise UserError(f"{origin}: missing field {key!r} ({spec.doc}, in {spec.unit})")
    entry = data[key]
    if not isinstance(entry, dict):
        raise UserError(
            f"{origin}: field {key!r} must be a table with value, unit and source "
            f'(e.g. [{key}] value = ..., unit = "{spec.unit}", source = "...")'
        )
    for sub in entry:
        if sub not in ("value", "unit", "source"):
            raise UserError(f"{origin}: unknown field '{key}.{sub}' (allowed: value, unit, source)")
    for sub in ("value", "unit", "source"):
        if sub not in entry:
            raise UserError(f"{origin}: missing field '{key}.{sub}'")
    value = entry["value"]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise UserError(f"{origin}: field '{key}.value' must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise UserError(f"{origin}: field '{key}.value' must be finite, got {value}")
    if entry["unit"] != spec.unit:
        raise UserError(f"{origin}: field '{key}.unit' must be {spec.unit!r}, got {entry['unit']!r}")
    if not isinstance(entry["source"], str) or not entry["source"].strip():
        raise UserError(f"{origin}: field '{key}.source' must name where the number comes from")
    if not spec.min_value <= value <= spec.max_value:
        raise UserError(
            f"{origin}: field '{key}.value' = {value} {spec.unit} is out of range "
            f"[{spec.min_value}, {spec.max_value}] ({spec.doc})"
        )
    return value
