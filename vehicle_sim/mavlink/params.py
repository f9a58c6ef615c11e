"""Parameter store behind the MAVLink parameter protocol.

Each parameter has a MAVLink name (<= 16 characters), a type (INT32 or
REAL32), a default, a range and an optional setter hook that pushes the
value into the simulation (controller gains, wind). The store is the single
owner of the values; the vehicle node and the personalities read them
through the personalities' typed accessors, never by scattering names.

Wire encoding of integer parameters is a personality quirk
(:class:`ParamEncoding`): PX4 puts the int32's *bytes* into PARAM_VALUE's
float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot casts the
integer to float (PARAM_ENCODE_C_CAST).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Callable, Iterator

from mavwire.enums import MavParamType
from vehicle_sim.mavlink.codec import float_bits_as_int32, int32_bits_as_float

PARAM_ID_MAX_LEN = 16


class ParamKind(Enum):
    INT32 = MavParamType.INT32
    REAL32 = MavParamType.REAL32


class ParamEncoding(Enum):
    BYTEWISE = "bytewise"
    C_CAST = "c_cast"


@dataclass(frozen=True)
class ParamDef:
    """One parameter's definition."""

    name: str
    kind: ParamKind
    default: float
    min_value: float = -math.inf
    max_value: float = math.inf
    description: str = ""
    on_set: Callable[[float], None] | None = None
    """Called with the new (validated) value; may raise ValueError to refuse it."""

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= PARAM_ID_MAX_LEN:
            raise ValueError(f"parameter name {self.name!r} must have 1..{PARAM_ID_MAX_LEN} characters")


class ParamSetError(ValueError):
    """A PARAM_SET was refused; the message says why (sent as STATUSTEXT)."""


class ParamStore:
    """Ordered, typed parameter values (index = definition order)."""

    def __init__(self, defs: list[ParamDef], encoding: ParamEncoding) -> None:
        self._defs: dict[str, ParamDef] = {}
        for d in defs:
            if d.name in self._defs:
                raise ValueError(f"duplicate parameter {d.name}")
            self._defs[d.name] = d
        self._names = list(self._defs)
        self._index = {n: i for i, n in enumerate(self._names)}
        self._values: dict[str, float] = {d.name: self._coerce(d, d.default) for d in defs}
        self.encoding = encoding
        self.version = 0
        """Incremented on every change (lets readers cache derived values)."""

    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: str) -> bool:
        return name in self._defs

    def names(self) -> Iterator[str]:
        return iter(self._names)

    def name_at(self, index: int) -> str | None:
        return self._names[index] if 0 <= index < len(self._names) else None

    def index_of(self, name: str) -> int:
        return self._index[name]

    def definition(self, name: str) -> ParamDef:
        return self._defs[name]

    def get(self, name: str) -> float:
        """Current value (int-valued float for INT32)."""
        return self._values[name]

    @staticmethod
    def _coerce(d: ParamDef, value: float) -> float:
        if d.kind is ParamKind.INT32:
            return float(int(round(value)))
        return float(value)

    def set(self, name: str, value: float) -> float:
        """Validate, apply (hook) and store; return the stored value. Raises KeyError / ParamSetError."""
        d = self._defs[name]
        if not math.isfinite(value):
            raise ParamSetError(f"{name}: value must be finite")
        v = self._coerce(d, value)
        if not d.min_value <= v <= d.max_value:
            raise ParamSetError(f"{name}: {v:g} outside [{d.min_value:g}, {d.max_value:g}]")
        old = self._values[name]
        self._values[name] = v
        self.version += 1
        if d.on_set is not None:
            try:
                d.on_set(v)
            except ValueError as exc:
                self._values[name] = old
                raise ParamSetError(f"{name}: {exc}") from None
        return v

    def wire_value(self, name: str) -> tuple[float, MavParamType]:
        """``(param_value, param_type)`` as this personality puts them in PARAM_VALUE."""
        d = self._defs[name]
        v = self._values[name]
        if d.kind is ParamKind.INT32 and self.encoding is ParamEncoding.BYTEWISE:
            return int32_bits_as_float(int(v)), MavParamType.INT32
        return v, d.kind.value

    def from_wire(self, name: str, param_value: float, param_type: int) -> float:
        """Interpret PARAM_SET's float for parameter ``name`` (sender's type tells bytewise ints apart)."""
        d = self._defs[name]
        if (
            self.encoding is ParamEncoding.BYTEWISE
            and d.kind is ParamKind.INT32
            and param_type
            in (
                MavParamType.INT32,
                MavParamType.UINT32,
                MavParamType.INT16,
                MavParamType.UINT16,
                MavParamType.INT8,
                MavParamType.UINT8,
            )
        ):
            return float(float_bits_as_int32(param_value))
        return float(param_value)
