"""Mission files: TOML parsed into frozen dataclasses (CONTRIBUTING.md "Configuration files").

A mission says where the formation flies (the geodetic origin of the world
ENU frame and the target T), how (coordinator parameters, altitude profile,
setpoint rate, convergence and safety limits), with whom (the vehicles: system
id, start position, link, autopilot) and, for ``gcs run``, how the simulator
is set up. ``docs/mission-format.md`` is the field reference and
``missions/example.toml`` a commented example.

Every bad input raises :class:`clikit.errors.UserError` with one line naming the
file, the field path (``vehicles[2].sysid``, 0-based indices) and the
problem. The first problem found is reported; nothing is printed.

Defaults live in one place: the field defaults of the dataclasses below (and,
for ``[coordinator]``, of :class:`gcs.formation.params.CoordinatorParams`, whose
fields the section maps one to one, ``target_damper`` -> ``damper`` and
``jerk_max_mps3`` -> ``j_max_mps3``).
"""

from __future__ import annotations

import difflib
import enum
import math
import re
import tomllib
import types
import typing
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from clikit.errors import UserError
from gcs.formation.params import CoordinatorParams, TargetDamper, d_near_m
from geoframes.geodesy import GeodeticPoint, geodetic_from_enu
from mavwire.urls import LinkUrl, url_problem

__all__ = [
    "BUILTIN_AIRFRAMES",
    "DEFAULT_LINK_HOST",
    "Altitude",
    "Autopilot",
    "Controller",
    "CoordinatorParams",
    "Formation",
    "GeneratorPattern",
    "Mavlink",
    "Mission",
    "Origin",
    "Setpoints",
    "Simulation",
    "StateEstimator",
    "Target",
    "TargetDamper",
    "Vehicle",
    "VehicleLimits",
    "VehiclesGenerate",
    "WindIntensity",
    "check_link_url",
    "generated_starts_enu_m",
    "load_mission",
    "parse_mission",
    "section_keys",
]

#: Airframe names the simulator ships (``vehicle_sim.airframe.AIRFRAME_NAMES``; the
#: ground station must not import the simulator, a test keeps the two equal).
BUILTIN_AIRFRAMES: tuple[str, ...] = ("os4", "x500", "crazyflie", "os4_thesis")

#: Host of the default per-vehicle links ``udpin:127.0.0.1:<base_port + i>`` (SPEC §7,
#: PX4 SITL ports; loopback, so a default mission never listens on a network).
DEFAULT_LINK_HOST = "127.0.0.1"

MAX_VEHICLES = 250


# --- enums ------------------------------------------------------------------------------------


class Autopilot(enum.Enum):
    """Autopilot personality of a vehicle (SPEC §7)."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"
    AUTO = "auto"
    """Detect from the vehicle's HEARTBEAT (real vehicles); the simulator uses ``[simulation].autopilot``."""


class VehicleLimits(enum.Enum):
    """What the ground station does with the vehicles' own kinematic limits (their parameters)."""

    RESPECT = "respect"
    """Plan within the slowest vehicle's limits: the coordinator's speed, acceleration and jerk
    limits and the climb are lowered to what every vehicle flies as planned."""
    RAISE = "raise"
    """Raise every vehicle's limiting parameters to what the mission's plan needs (PARAM_SET),
    then fly the plan as the mission gives it."""


class Controller(enum.Enum):
    """Onboard controller the simulator runs (SPEC §3)."""

    IB = "ib"
    """Integral backstepping (thesis §3.2)."""
    PID = "pid"
    """PID baseline (SPEC §3.3)."""


class WindIntensity(enum.Enum):
    """Dryden turbulence intensity (SPEC §4)."""

    NONE = "none"
    LIGHT = "light"
    MODERATE = "moderate"
    SEVERE = "severe"


class StateEstimator(enum.Enum):
    """What the simulated autopilots report and fly on (``vehicle-sim run --estimator``)."""

    REALISTIC = "realistic"
    """The true state plus a modelled EKF error (GPS wander and noise, barometer drift, a small
    heading error; about 2-3 cm horizontal, as PX4/ArduPilot SITL hover; vehicle-sim's SPEC §7.1)."""
    PERFECT = "perfect"
    """The true state (the thesis's perfect-state assumption)."""


class GeneratorPattern(enum.Enum):
    """Layout of generated start positions (``[vehicles_generate]``)."""

    RING = "ring"
    """``count`` vehicles evenly on a circle of ``radius_m``, the first at ``start_angle_deg``."""
    GRID = "grid"
    """Rows of ``columns`` vehicles ``spacing_m`` apart, centred on the centre, filled row by row
    from the south-west corner."""


# --- range checks (field metadata) --------------------------------------------------------------

Check = Callable[[Any], "str | None"]


def _range(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, hi_open: bool = False) -> Check:
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    text = f"{left}{'-inf' if lo is None else _fmt(lo)}, {'inf' if hi is None else _fmt(hi)}{right}"

    def check(value):
        ok = True
        if lo is not None:
            ok = ok and (value > lo if lo_open else value >= lo)
        if hi is not None:
            ok = ok and (value < hi if hi_open else value <= hi)
        return None if ok else f"{_fmt(value)} is out of range {text}"

    return check


def _fmt(value) -> str:
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return str(int(value)) if abs(value) >= 1e4 else f"{value:g}"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _spec(default=MISSING, check: Check | None = None):
    """A dataclass field with a default (or required when omitted) and a range check."""
    meta = {"check": check} if check else {}
    return field(default=default, metadata=meta)


# --- sections ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Origin:
    """``[origin]``: geodetic origin of the world ENU frame (required)."""

    lat_deg: float = _spec(check=_range(-90.0, 90.0))
    """Latitude, degrees north, WGS-84. Required."""
    lon_deg: float = _spec(check=_range(-180.0, 180.0))
    """Longitude, degrees east, WGS-84. Required."""
    alt_m: float = _spec(0.0, _range(-1000.0, 10000.0))
    """Height of the origin above the WGS-84 ellipsoid, m (world z = 0 here)."""

    def point(self) -> GeodeticPoint:
        """The origin as a :class:`geoframes.geodesy.GeodeticPoint`."""
        return GeodeticPoint(self.lat_deg, self.lon_deg, self.alt_m)


@dataclass(frozen=True)
class Target:
    """``[target]``: the target T the formation circles, world ENU (on the ground, z = 0)."""

    x_m: float = _spec(0.0, _range(-100_000.0, 100_000.0))
    """East coordinate of T, m."""
    y_m: float = _spec(0.0, _range(-100_000.0, 100_000.0))
    """North coordinate of T, m."""


@dataclass(frozen=True)
class Altitude:
    """``[altitude]``: the vertical reference, a quintic climb (SPEC §5)."""

    target_m: float = _spec(5.0, _range(0.0, 1000.0, lo_open=True))
    """Final altitude, m above T (world z); 5 m in the thesis."""
    start_m: float | None = _spec(None, _range(-100.0, 1000.0))
    """Altitude the climb starts from, world z, m. Omitted: each vehicle's measured altitude
    when the climb starts."""
    climb_time_s: float = _spec(5.0, _range(0.0, 600.0, lo_open=True))
    """Duration of the quintic climb (zero velocity and acceleration at both ends), s."""
    overlap: bool = _spec(False)
    """Whether the horizontal formation motion starts together with the climb (true) or only
    once the climb is over (false, the thesis: take off first, then move)."""


@dataclass(frozen=True)
class Setpoints:
    """``[setpoints]``: what the ground station streams to each vehicle."""

    rate_hz: float = _spec(50.0, _range(2.0, 500.0))
    """Setpoint stream rate, Hz (PX4 leaves OFFBOARD below 2 Hz)."""
    yaw_deg: float = _spec(0.0, _range(-360.0, 360.0))
    """Constant yaw of every vehicle in the world ENU frame, degrees counter-clockwise from
    east (0 faces east, 90 north; compass heading = 90 - yaw_deg)."""
    vehicle_limits: VehicleLimits = _spec(VehicleLimits.RESPECT)
    """``"respect"``: the ground station reads each vehicle's speed, acceleration and jerk limits
    (ArduPilot ``WPNAV_*``, ``PSC_JERK_*``; PX4 ``MPC_XY_VEL_MAX``, ``MPC_TILTMAX_AIR``, ...) and
    plans within the slowest vehicle's; ``"raise"``: it sets those parameters up to what the
    mission's plan needs instead (the user's consent to change the vehicles' parameters)."""

    @property
    def yaw_enu_rad(self) -> float:
        """:attr:`yaw_deg` in radians (ENU)."""
        return math.radians(self.yaw_deg)

    @property
    def period_s(self) -> float:
        """Setpoint period, s."""
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class Formation:
    """``[formation]``: convergence test, timeout and the safety guard."""

    hold_time_s: float = _spec(5.0, _range(0.0, 3600.0))
    """Time the formation is held after it has converged before the mission ends, s."""
    radius_tolerance_m: float = _spec(0.02, _range(0.0, 10.0, lo_open=True))
    """Converged when every vehicle's reference (the virtual structure the ground station flies,
    SPEC §5) is within this of ``coordinator.d_targ`` from T, and at the target altitude within
    this, m (:mod:`gcs.formation.convergence`)."""
    spacing_tolerance_m: float = _spec(0.02, _range(0.0, 10.0, lo_open=True))
    """... and every neighbour spacing of the references within this of the circle's chord
    ``d_near``, m."""
    tracking_tolerance_m: float = _spec(0.1, _range(0.0, 10.0, lo_open=True))
    """... and every vehicle's reported position within this of its reference (3-D distance), m.
    Real autopilots' estimates wander by a few centimetres in a hover, so this is looser than the
    reference tolerances; the report gives the tracking error reached."""
    tracking_tolerance_from_accuracy: bool = _spec(True)
    """Whether the tracking tolerance is widened to the worst horizontal position accuracy the
    vehicles report (GPS_RAW_INT ``h_acc``; PX4 SITL reports 0.9 m): a vehicle that knows its own
    position only to that is not judged tighter. The ground station states the tolerance it uses
    when the formation starts."""
    timeout_s: float = _spec(120.0, _range(0.0, 86400.0, lo_open=True))
    """Give up (every vehicle lands) if not converged this long after the formation started, s."""
    safety_distance_m: float = _spec(0.5, _range(0.0, 100.0))
    """Minimum horizontal separation guard, m: start positions, the final circle's spacing and
    the coordinator's far-stage spacing must respect it; flight below it is reported."""
    land_fallback_rtl: bool = _spec(False)
    """Whether a vehicle that refuses every way of landing where it is is sent home to land
    (return to launch) instead; off: the ground station keeps asking it to land where it is."""
    separation_horizon_s: float = _spec(1.0, _range(0.0, 10.0))
    """Separation guard look-ahead, s: hold the formation if two vehicles would come closer than
    ``safety_distance_m`` within this time both flying on at their measured velocities and, while
    the formation flies, along the coordinator's plan (:mod:`gcs.formation.safety`)."""


@dataclass(frozen=True)
class Mavlink:
    """``[mavlink]``: the ground station's identity and the default links."""

    gcs_sysid: int = _spec(255, _range(1, 255))
    """System id the ground station sends with (SPEC §7: 255)."""
    gcs_compid: int = _spec(190, _range(1, 255))
    """Component id the ground station sends with (190 = MAV_COMP_ID_MISSIONPLANNER)."""
    link: str | None = _spec(None)
    """One link shared by every vehicle without its own ``link`` (pymavlink URL). Omitted:
    vehicle ``i`` (0-based) gets ``udpin:127.0.0.1:<base_port + i>``."""
    base_port: int = _spec(14540, _range(1024, 65535))
    """First UDP port of the default per-vehicle links (PX4 SITL convention)."""


@dataclass(frozen=True)
class Vehicle:
    """One ``[[vehicles]]`` entry (or one generated by ``[vehicles_generate]``)."""

    sysid: int = _spec(check=_range(1, MAX_VEHICLES))
    """MAVLink system id, 1..250, unique. Required."""
    x_m: float = _spec(check=_range(-100_000.0, 100_000.0))
    """Start position east, world ENU, m (the simulator spawns here). Required."""
    y_m: float = _spec(check=_range(-100_000.0, 100_000.0))
    """Start position north, world ENU, m. Required."""
    z_m: float = _spec(0.0, _range(-100.0, 1000.0))
    """Start position up, world ENU, m (0: on the ground at the origin's height)."""
    link: str | None = _spec(None)
    """pymavlink connection URL of this vehicle (``udpin:HOST:PORT``, ``udpout:``, ``tcp:``,
    ``tcpin:``, ``udpbcast:`` or a serial device ``/dev/ttyACM0:57600``). Omitted:
    ``[mavlink].link`` or the default port."""
    autopilot: Autopilot | None = _spec(None)
    """``"px4"``, ``"ardupilot"`` or ``"auto"`` (detect from HEARTBEAT). Omitted: auto for the
    ground station, ``[simulation].autopilot`` for the simulator."""
    airframe: str | None = _spec(None)
    """Simulated airframe (``os4``, ``x500``, ``crazyflie``, ``os4_thesis`` or a path to an airframe TOML,
    relative to the mission file). Omitted: ``[simulation].airframe``."""
    controller: Controller | None = _spec(None)
    """Simulated onboard controller, ``"ib"`` or ``"pid"``. Omitted: ``[simulation].controller``."""

    @property
    def start_enu_m(self) -> np.ndarray:
        """(3,) start position, world ENU, m."""
        return np.array([self.x_m, self.y_m, self.z_m])


@dataclass(frozen=True)
class VehiclesGenerate:
    """``[vehicles_generate]``: start positions for big formations, appended after ``[[vehicles]]``."""

    pattern: GeneratorPattern = _spec()
    """``"ring"`` or ``"grid"``. Required."""
    count: int = _spec(check=_range(1, MAX_VEHICLES))
    """Number of vehicles to generate, 1..250. Required."""
    first_sysid: int = _spec(1, _range(1, MAX_VEHICLES))
    """System id of the first generated vehicle; the rest count up from it."""
    radius_m: float | None = _spec(None, _range(0.0, 10_000.0, lo_open=True))
    """Ring radius, m. Required for ``ring``, not allowed for ``grid``."""
    start_angle_deg: float = _spec(0.0, _range(-360.0, 360.0))
    """Angle of the first ring vehicle, degrees counter-clockwise from east (``ring`` only)."""
    spacing_m: float | None = _spec(None, _range(0.0, 10_000.0, lo_open=True))
    """Grid spacing between rows and columns, m. Required for ``grid``, not allowed for ``ring``."""
    columns: int | None = _spec(None, _range(1, MAX_VEHICLES))
    """Vehicles per grid row (``grid`` only). Omitted: ceil(sqrt(count))."""
    center_x_m: float = _spec(0.0, _range(-100_000.0, 100_000.0))
    """East coordinate of the pattern's centre, world ENU, m."""
    center_y_m: float = _spec(0.0, _range(-100_000.0, 100_000.0))
    """North coordinate of the pattern's centre, world ENU, m."""
    z_m: float = _spec(0.0, _range(-100.0, 1000.0))
    """Start height of every generated vehicle, world ENU, m."""


@dataclass(frozen=True)
class Simulation:
    """``[simulation]``: how ``gcs run`` sets up the simulator (ignored for real vehicles)."""

    airframe: str = _spec("os4")
    """Default airframe: ``os4`` (the thesis quadrotor), ``x500``, ``crazyflie``, ``os4_thesis`` (ideal
    motors) or a path to an airframe TOML relative to the mission file."""
    controller: Controller = _spec(Controller.IB)
    """Default onboard controller, ``"ib"`` or ``"pid"``."""
    autopilot: Autopilot = _spec(Autopilot.PX4)
    """Default personality the simulator wears, ``"px4"`` or ``"ardupilot"``."""
    wind: WindIntensity = _spec(WindIntensity.NONE)
    """Dryden turbulence intensity: ``"none"``, ``"light"``, ``"moderate"`` or ``"severe"``."""
    wind_mean_mps: float = _spec(0.0, _range(0.0, 50.0))
    """Mean wind speed, m/s."""
    wind_from_deg: float = _spec(0.0, _range(0.0, 360.0, hi_open=True))
    """Direction the mean wind blows FROM, degrees clockwise from north (meteorological)."""
    seed: int = _spec(0, _range(0, 2**63 - 1))
    """Seed of the simulator's random generators (turbulence, sensor noise)."""
    speedup: float = _spec(1.0, _range(0.0, 1000.0, lo_open=True))
    """Simulated seconds per wall-clock second (1: real time)."""
    estimator: StateEstimator = _spec(StateEstimator.REALISTIC)
    """What the simulated autopilots report and their controllers fly on: ``"realistic"`` (the
    true state plus a modelled estimator error of a few centimetres, as real autopilots hover) or
    ``"perfect"`` (the true state, as the thesis assumes). ``gcs simulate`` always flies the
    perfect state."""
    estimator_warmup_s: float | None = _spec(None, _range(0.0, 600.0))
    """Simulated time before the estimator has an origin and arming is allowed, s. Omitted:
    the personality's realistic default (SPEC §7, ArduPilot ~42 s); 0 for quick tests."""
    params: tuple[tuple[str, float], ...] = _spec(())
    """``[simulation.params]``: autopilot parameters every simulator sets at boot, as a ground
    station's PARAM_SET would (``vehicle-sim run --param``; e.g. ``COM_OF_LOSS_T = 2.0``), in file
    order. Names are checked here for their form only; the simulator refuses unknown names and
    out-of-range values, naming them. ``gcs run --vehicle-param`` overrides a name given here."""


@dataclass(frozen=True)
class Mission:
    """A validated mission (build with :func:`load_mission` or :func:`parse_mission`)."""

    source: str
    """Where the mission came from (file path as given, or ``<string>``)."""
    name: str
    """Short name (top-level ``name``; default the file's stem)."""
    description: str
    """Free text (top-level ``description``)."""
    origin: Origin
    """Geodetic origin of the world ENU frame."""
    target: Target
    """The target T."""
    altitude: Altitude
    """Altitude profile."""
    coordinator: CoordinatorParams
    """Virtual-structure coordinator parameters (SPEC §5, thesis Table 5.1)."""
    setpoints: Setpoints
    """Setpoint stream."""
    formation: Formation
    """Convergence, timeout, safety distance."""
    mavlink: Mavlink
    """Ground-station identity and default links."""
    simulation: Simulation
    """Simulator defaults for ``gcs run``."""
    vehicles: tuple[Vehicle, ...]
    """Every vehicle: the ``[[vehicles]]`` entries in file order, then the generated ones."""
    vehicles_generate: VehiclesGenerate | None = None
    """The generator, when the file has one (its vehicles are already in :attr:`vehicles`)."""

    @property
    def n_vehicles(self) -> int:
        """Number of vehicles."""
        return len(self.vehicles)

    @property
    def sysids(self) -> tuple[int, ...]:
        """System ids in vehicle order."""
        return tuple(v.sysid for v in self.vehicles)

    def start_pos_enu_m(self) -> np.ndarray:
        """(n, 3) start positions, world ENU, m (a new array)."""
        return np.array([[v.x_m, v.y_m, v.z_m] for v in self.vehicles], dtype=float).reshape(-1, 3)

    def start_geodetic(self) -> np.ndarray:
        """(n, 3) start positions as ``[lat_deg, lon_deg, alt_m]`` (WGS-84 ellipsoid) rows.

        The simulator's per-vehicle origin (its spawn point), through the exact geodesy of
        :mod:`geoframes.geodesy` about :attr:`origin`.
        """
        lat, lon, alt = geodetic_from_enu(self.start_pos_enu_m(), self.origin.point())
        return np.stack([lat, lon, alt], axis=-1).reshape(-1, 3)

    def target_enu_m(self) -> np.ndarray:
        """(3,) the target T, world ENU, m (on the ground: z = 0)."""
        return np.array([self.target.x_m, self.target.y_m, 0.0])

    def link_url(self, index: int) -> str:
        """pymavlink URL of vehicle ``index`` (0-based): its own, the shared one, or the default."""
        v = self.vehicles[index]
        if v.link is not None:
            return v.link
        if self.mavlink.link is not None:
            return self.mavlink.link
        return f"udpin:{DEFAULT_LINK_HOST}:{self.mavlink.base_port + index}"

    def expected_autopilot(self, index: int) -> Autopilot:
        """Autopilot the ground station expects on vehicle ``index`` (AUTO: detect)."""
        return self.vehicles[index].autopilot or Autopilot.AUTO

    def simulated_autopilot(self, index: int) -> Autopilot:
        """Personality the simulator wears for vehicle ``index`` (never AUTO)."""
        a = self.vehicles[index].autopilot
        return self.simulation.autopilot if a in (None, Autopilot.AUTO) else a

    def airframe_for(self, index: int) -> str:
        """Airframe of simulated vehicle ``index``: a built-in name or an absolute TOML path."""
        return self.vehicles[index].airframe or self.simulation.airframe

    def controller_for(self, index: int) -> Controller:
        """Onboard controller of simulated vehicle ``index``."""
        return self.vehicles[index].controller or self.simulation.controller

    def d_near_m(self) -> float:
        """Neighbour spacing on the final circle for all vehicles, m (SPEC §5, thesis eq. 4.4)."""
        return d_near_m(self.coordinator.d_targ, self.n_vehicles)


# --- parsing ----------------------------------------------------------------------------------

# [coordinator] TOML key -> CoordinatorParams field, where they differ.
_COORDINATOR_KEYS = {"target_damper": "damper", "jerk_max_mps3": "j_max_mps3"}

_SECTIONS: dict[str, type] = {
    "origin": Origin,
    "target": Target,
    "altitude": Altitude,
    "coordinator": CoordinatorParams,
    "setpoints": Setpoints,
    "formation": Formation,
    "mavlink": Mavlink,
    "simulation": Simulation,
}
_TOP_LEVEL_KEYS = ("name", "description", *_SECTIONS, "vehicles", "vehicles_generate")


def check_link_url(url: str) -> str | None:
    """The problem with a pymavlink connection URL of a vehicle, or None if it is well formed
    (:func:`mavwire.urls.url_problem`; a vehicle's link also names a real port, never 0)."""
    problem = url_problem(url)
    if problem is None and LinkUrl.parse(url).port == 0:
        return f"{url!r}: port '0' is out of range 1..65535"
    return problem


class _Context:
    """Where errors are reported from (the file) and what relative paths resolve against."""

    def __init__(self, source: str, base_dir: Path) -> None:
        self.source = source
        self.base_dir = base_dir

    def fail(self, path: str, problem: str) -> typing.NoReturn:
        where = f"{self.source}: {path}: " if path else f"{self.source}: "
        raise UserError(where + problem)


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _describe(value: Any) -> str:
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, int):
        return f"an integer ({value})"
    if isinstance(value, float):
        return f"a float ({value!r})"
    if isinstance(value, str):
        return f"a string ({value!r})"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "an array"
    return f"a {type(value).__name__} ({value})"


def _unwrap_optional(tp: Any) -> Any:
    if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _convert(tp: Any, value: Any, path: str, ctx: _Context) -> Any:
    """Type-check one TOML value against a field type (TOML has no null, so never None)."""
    tp = _unwrap_optional(tp)
    if tp is bool:
        if not isinstance(value, bool):
            ctx.fail(path, f"expected true or false, got {_describe(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            ctx.fail(path, f"expected an integer, got {_describe(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            ctx.fail(path, f"expected a number, got {_describe(value)}")
        if not math.isfinite(value):
            ctx.fail(path, f"expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            ctx.fail(path, f"expected a string, got {_describe(value)}")
        return value
    if tp == tuple[tuple[str, float], ...]:  # a table of parameter names -> numbers
        return _convert_params(value, path, ctx)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        choices = ", ".join(f'"{m.value}"' for m in tp)
        if not isinstance(value, str):
            ctx.fail(path, f"expected one of {choices}, got {_describe(value)}")
        try:
            return tp(value)
        except ValueError:
            ctx.fail(path, f'"{value}" is not one of {choices}')
    raise TypeError(f"mission schema: unsupported field type {tp!r} at {path}")  # programming error


#: A MAVLink parameter id: at most 16 characters (PARAM_SET.param_id), letters, digits and underscores.
_PARAM_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,15}")


def _convert_params(value: Any, path: str, ctx: _Context) -> tuple[tuple[str, float], ...]:
    if not isinstance(value, dict):
        ctx.fail(
            path,
            f"expected a table of parameter names and numbers, e.g. [simulation.params] "
            f"COM_OF_LOSS_T = 2.0, got {_describe(value)}",
        )
    out = []
    for name, number in value.items():
        if not _PARAM_NAME.fullmatch(name):
            ctx.fail(
                _join(path, name),
                "not a MAVLink parameter name (a letter, then up to 15 letters, digits or underscores)",
            )
        out.append((name, _convert(float, number, _join(path, name), ctx)))
    return tuple(out)


def _toml_keys(cls: type) -> dict[str, str]:
    """TOML key -> dataclass field name for a section."""
    renames = _COORDINATOR_KEYS if cls is CoordinatorParams else {}
    by_field = {v: k for k, v in renames.items()}
    return {by_field.get(f.name, f.name): f.name for f in fields(cls) if f.init}


def section_keys(cls: type) -> tuple[str, ...]:
    """The TOML keys a section accepts, in declaration order (for docs and tests)."""
    return tuple(_toml_keys(cls))


def _unknown_key(ctx: _Context, path: str, key: str, valid) -> typing.NoReturn:
    close = difflib.get_close_matches(key, list(valid), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    ctx.fail(_join(path, key), f"unknown key{hint}; valid keys here: {', '.join(valid)}")


def _parse_table(cls: type, raw: Any, path: str, ctx: _Context) -> Any:
    if not isinstance(raw, dict):
        ctx.fail(path, f"expected a table, got {_describe(raw)}")
    keys = _toml_keys(cls)
    for key in raw:
        if key not in keys:
            _unknown_key(ctx, path, key, keys)
    hints = typing.get_type_hints(cls)
    by_name = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, name in keys.items():
        f = by_name[name]
        key_path = _join(path, key)
        if key not in raw:
            if f.default is MISSING and f.default_factory is MISSING:
                ctx.fail(key_path, "missing required key")
            continue
        value = _convert(hints[name], raw[key], key_path, ctx)
        check = f.metadata.get("check")
        problem = check(value) if check else None
        if problem:
            ctx.fail(key_path, problem)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except ValueError as exc:  # CoordinatorParams validates itself: "field: problem"
        name, _, problem = str(exc).partition(": ")
        toml_key = {v: k for k, v in keys.items()}.get(name)
        if toml_key is None:
            ctx.fail(path, str(exc))
        ctx.fail(_join(path, toml_key), problem)


def _resolve_airframe(value: str, path: str, ctx: _Context) -> str:
    if value in BUILTIN_AIRFRAMES:
        return value
    if value.endswith(".toml"):
        p = Path(value)
        if not p.is_absolute():
            p = ctx.base_dir / p
        if not p.is_file():
            ctx.fail(path, f"airframe file {str(p)!r} does not exist")
        return str(p.resolve())
    ctx.fail(
        path,
        f"unknown airframe {value!r} (expected one of {', '.join(BUILTIN_AIRFRAMES)} or a path to an airframe .toml)",
    )


def generated_starts_enu_m(gen: VehiclesGenerate) -> np.ndarray:
    """(count, 3) world ENU start positions of a generator, m (pure)."""
    c = np.array([gen.center_x_m, gen.center_y_m])
    k = np.arange(gen.count)
    if gen.pattern is GeneratorPattern.RING:
        assert gen.radius_m is not None
        ang = np.radians(gen.start_angle_deg) + 2.0 * np.pi * k / gen.count
        xy = c + gen.radius_m * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    else:
        assert gen.spacing_m is not None
        cols = gen.columns or math.ceil(math.sqrt(gen.count))
        rows = math.ceil(gen.count / cols)
        col, row = k % cols, k // cols
        xy = c + gen.spacing_m * np.stack([col - (cols - 1) / 2.0, row - (rows - 1) / 2.0], axis=-1)
    return np.column_stack([xy, np.full(gen.count, gen.z_m)])


def _parse_generator(raw: Any, ctx: _Context) -> VehiclesGenerate:
    path = "vehicles_generate"
    gen = _parse_table(VehiclesGenerate, raw, path, ctx)
    only = {
        GeneratorPattern.RING: ("radius_m", ("spacing_m", "columns")),
        GeneratorPattern.GRID: ("spacing_m", ("radius_m", "start_angle_deg")),
    }
    needed, foreign = only[gen.pattern]
    if needed not in raw:
        ctx.fail(_join(path, needed), f'missing required key (pattern "{gen.pattern.value}" needs it)')
    for key in foreign:
        if key in raw:
            ctx.fail(_join(path, key), f'not used by pattern "{gen.pattern.value}"')
    last = gen.first_sysid + gen.count - 1
    if last > MAX_VEHICLES:
        ctx.fail(
            _join(path, "count"),
            f"{gen.count} vehicles from sysid {gen.first_sysid} run to sysid {last}, past {MAX_VEHICLES}",
        )
    return gen


def _parse_vehicles(raw: Any, ctx: _Context) -> list[Vehicle]:
    if not isinstance(raw, list):
        ctx.fail("vehicles", f"expected an array of tables ([[vehicles]]), got {_describe(raw)}")
    out = []
    for i, entry in enumerate(raw):
        path = f"vehicles[{i}]"
        v = _parse_table(Vehicle, entry, path, ctx)
        if v.link is not None:
            problem = check_link_url(v.link)
            if problem:
                ctx.fail(_join(path, "link"), problem)
        if v.airframe is not None:
            v = replace(v, airframe=_resolve_airframe(v.airframe, _join(path, "airframe"), ctx))
        out.append(v)
    return out


def _check_mission(m: Mission, labels: list[str], ctx: _Context) -> None:
    """Cross-field checks, after every field is valid on its own."""
    n = m.n_vehicles
    if n == 0:
        ctx.fail("vehicles", "no vehicles: add [[vehicles]] entries or a [vehicles_generate] table")
    if n > MAX_VEHICLES:
        ctx.fail("vehicles", f"{n} vehicles, more than the {MAX_VEHICLES} MAVLink system ids allow")
    gen_path = "vehicles_generate"
    seen: dict[int, str] = {}
    for v, label in zip(m.vehicles, labels):
        if v.sysid in seen:
            where = _join(gen_path, "first_sysid") if label.startswith(gen_path) else _join(label, "sysid")
            ctx.fail(where, f"sysid {v.sysid} is already used by {seen[v.sysid]}")
        seen[v.sysid] = label
    if m.mavlink.gcs_sysid in seen:
        ctx.fail("mavlink.gcs_sysid", f"{m.mavlink.gcs_sysid} is also the sysid of {seen[m.mavlink.gcs_sysid]}")
    if m.mavlink.link is not None and (problem := check_link_url(m.mavlink.link)):
        ctx.fail("mavlink.link", problem)
    last_port = m.mavlink.base_port + n - 1
    if m.mavlink.link is None and last_port > 65535:
        ctx.fail("mavlink.base_port", f"{m.mavlink.base_port} + {n} vehicles runs past port 65535")
    if m.simulation.autopilot is Autopilot.AUTO:
        ctx.fail("simulation.autopilot", '"auto" detects a real autopilot; the simulator needs "px4" or "ardupilot"')

    # Safety distance: start positions (horizontal, as the coordinator works on the projection).
    safety = m.formation.safety_distance_m
    xy = m.start_pos_enu_m()[:, :2]
    if n > 1 and safety > 0.0:
        diff = xy[:, None, :] - xy[None, :, :]
        dist = np.hypot(diff[..., 0], diff[..., 1])
        dist[np.triu_indices(n)] = np.inf  # pairs (j, i) with i < j
        j, i = np.unravel_index(np.argmin(dist), dist.shape)
        if dist[j, i] < safety:
            a, b = labels[i], labels[j]
            if a.startswith(gen_path) and b.startswith(gen_path):
                size_key = "radius_m" if m.vehicles_generate.pattern is GeneratorPattern.RING else "spacing_m"
                ctx.fail(
                    _join(gen_path, size_key),
                    f"generated start positions are {dist[j, i]:.3g} m apart, closer than "
                    f"formation.safety_distance_m = {_fmt(safety)} m",
                )
            where = b if not b.startswith(gen_path) else a
            other = a if where == b else b
            ctx.fail(
                where,
                f"start ({xy[labels.index(where)][0]:g}, {xy[labels.index(where)][1]:g}) is "
                f"{dist[j, i]:.3g} m from {other}, closer than formation.safety_distance_m = "
                f"{_fmt(safety)} m",
            )

    # Safety distance: the final circle and the far-stage spacing (SPEC §5).
    c = m.coordinator
    if n > 1 and m.d_near_m() < safety:
        ctx.fail(
            "coordinator.d_targ",
            f"{n} vehicles on a circle of radius d_targ = {_fmt(c.d_targ)} m end up "
            f"{m.d_near_m():.3g} m apart, closer than formation.safety_distance_m = {_fmt(safety)} m "
            f"(too many vehicles for this circle: increase d_targ, remove vehicles or lower the "
            f"safety distance)",
        )
    if n > 1 and c.d_repel_m > m.d_near_m():
        ctx.fail(
            "coordinator.d_repel_m",
            f"{_fmt(c.d_repel_m)} m is wider than the {m.d_near_m():.3g} m that {n} vehicles end up apart on "
            f"the circle of radius d_targ = {_fmt(c.d_targ)} m, so the repulsion would keep them off the "
            f"uniform circle (lower d_repel_m or increase d_targ)",
        )
    if n > 1 and c.d_coord < safety:
        ctx.fail(
            "coordinator.d_coord", f"{_fmt(c.d_coord)} m is closer than formation.safety_distance_m = {_fmt(safety)} m"
        )

    # Altitude: the climb goes up.
    alt = m.altitude
    if alt.start_m is not None and alt.start_m >= alt.target_m:
        ctx.fail("altitude.start_m", f"{_fmt(alt.start_m)} m is not below altitude.target_m = {_fmt(alt.target_m)} m")
    for v, label in zip(m.vehicles, labels):
        if v.z_m >= alt.target_m:
            where = _join(gen_path, "z_m") if label.startswith(gen_path) else _join(label, "z_m")
            ctx.fail(where, f"start height {_fmt(v.z_m)} m is not below altitude.target_m = {_fmt(alt.target_m)} m")


def _quote_line(text: str, message: str) -> str:
    """``: <the offending line>`` for a tomllib message ending in ``(at line N, column M)``."""
    found = re.search(r"at line (\d+)", message)
    lines = text.splitlines()
    if not found or not 1 <= int(found.group(1)) <= len(lines):
        return ""
    return f": {lines[int(found.group(1)) - 1].strip()!r}"


def parse_mission(text: str, source: str | Path = "<string>", *, base_dir: Path | None = None) -> Mission:
    """Parse and validate mission TOML text. Raises :class:`UserError` naming ``source``.

    ``base_dir`` resolves relative airframe paths (default: the directory of ``source``,
    or the working directory for ``<string>``).
    """
    source = str(source)
    if base_dir is None:
        base_dir = Path(source).parent if source != "<string>" else Path.cwd()
    ctx = _Context(source, base_dir)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        ctx.fail("", f"TOML syntax error: {exc}{_quote_line(text, str(exc))}")

    for key in raw:
        if key not in _TOP_LEVEL_KEYS:
            _unknown_key(ctx, "", key, _TOP_LEVEL_KEYS)
    if "origin" not in raw:
        ctx.fail("origin", "missing required table [origin] (lat_deg, lon_deg, alt_m of the world frame)")

    name = raw.get("name", Path(source).stem if source != "<string>" else "mission")
    name = _convert(str, name, "name", ctx)
    description = _convert(str, raw.get("description", ""), "description", ctx)
    sections = {key: _parse_table(cls, raw.get(key, {}), key, ctx) for key, cls in _SECTIONS.items()}
    sim = sections["simulation"]
    sections["simulation"] = replace(sim, airframe=_resolve_airframe(sim.airframe, "simulation.airframe", ctx))

    vehicles = _parse_vehicles(raw.get("vehicles", []), ctx)
    labels = [f"vehicles[{i}]" for i in range(len(vehicles))]
    gen = None
    if "vehicles_generate" in raw:
        gen = _parse_generator(raw["vehicles_generate"], ctx)
        for k, pos in enumerate(generated_starts_enu_m(gen)):
            vehicles.append(Vehicle(sysid=gen.first_sysid + k, x_m=float(pos[0]), y_m=float(pos[1]), z_m=float(pos[2])))
            labels.append(f"vehicles_generate (vehicle {k}, sysid {gen.first_sysid + k})")

    mission = Mission(
        source=source, name=name, description=description, vehicles=tuple(vehicles), vehicles_generate=gen, **sections
    )
    _check_mission(mission, labels, ctx)
    return mission


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file. Raises :class:`UserError` naming the file and field."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise UserError(f"{path}: cannot read mission file: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    return parse_mission(text, str(path))
