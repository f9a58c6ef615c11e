"""What a flight reports: its phases, the progress line, each vehicle's outcome and ending, the
mission's result, and the phases' time limits.

Plain records with no behaviour beyond describing themselves: every collaborator of
:mod:`gcs.flight` and ``gcs simulate`` (:mod:`formation_mc.engine`) speaks in them.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from gcs.formation.convergence import CheckFigures, Tolerances, Verdict, formation_section
from gcs.formation.metrics import FormationMetrics


class Phase(enum.Enum):
    CONNECT = "connect"
    PREFLIGHT = "pre-flight checks"
    ARM = "arm"
    FORMATION = "formation"
    HOLD = "hold"
    LAND = "land"
    DISARM = "disarm"
    DONE = "done"


@dataclass(frozen=True)
class Progress:
    """What the CLI shows while a mission runs."""

    phase: Phase
    mission_time_s: float
    vehicles_connected: int
    vehicles_expected: int
    distance_to_formation_m: float | None
    """Largest of the radius, spacing and altitude errors of the references, m (None before the
    formation starts)."""
    message: str = ""
    tracking_error_m: float | None = None
    """Largest distance of a vehicle's reported position from its reference, m (None before the
    formation starts)."""


ProgressFn = Callable[[Progress], None]


class EventFn(Protocol):
    """Tells the user and the log what happened (the runner's progress line and ``/log``)."""

    def __call__(self, message: str, *, warning: bool = False) -> None: ...


class Ending(enum.Enum):
    """How a vehicle ended the mission."""

    LANDED_DISARMED = "landed and disarmed"
    LANDED_BY_FAILSAFE = "landed by its own failsafe"
    """Its link was lost; it was heard again on the ground (or disarmed)."""
    LOST_AIRBORNE = "lost while airborne, left to its own failsafe"
    LEFT_AIRBORNE = "left airborne by the user"
    LANDED_ARMED = "landed, still armed"
    """The user stopped the ground station before the vehicle disarmed."""
    NEVER_FLEW = "never flew"
    """Not found, refused its pre-flight checks or arming, or the mission ended before it armed."""


@dataclass(frozen=True)
class FlightTimeouts:
    """Mission-time limits of the phases that wait on vehicles, s."""

    connect_s: float = 60.0
    preflight_s: float = 120.0
    """Origin and local position (ArduPilot SITL sets its origin after ~20 s)."""
    arm_s: float = 120.0
    """Estimator warm-up: arming is retried this long (ArduPilot SITL ~42 s)."""
    land_s: float = 60.0
    """A vehicle still airborne this long after its landing began is reported and asked again
    (the ground station never gives up on a vehicle it hears)."""
    disarm_s: float = 3.0
    """On the ground and still armed this long: the ground station asks it to disarm (autopilots
    disarm by themselves after landing, PX4 ``COM_DISARM_LAND``, ArduPilot's LAND mode)."""


@dataclass
class VehicleOutcome:
    """How one vehicle fared."""

    sysid: int
    autopilot: str = ""
    connected: bool = False
    engaged: bool = False
    lost: bool = False
    """Out of the formation at the end (link lost, or back but landed during its failsafe)."""
    times_lost: int = 0
    """How often the ground station declared the vehicle lost."""
    rejoined: int = 0
    """How often it rejoined the formation after its link came back."""
    landed_in_failsafe: bool = False
    """Its link came back with it on the ground or disarmed: it stayed out."""
    landed: bool = False
    disarmed: bool = False
    error: str | None = None
    final_position_enu_m: list[float] | None = None
    ending: Ending = Ending.NEVER_FLEW
    """How it ended (set when the mission ends)."""
    land_requests: int = 0
    """Land requests sent to it (each retried by the session when its acknowledgement is lost)."""


@dataclass
class FlightResult:
    """Outcome of a mission (see :meth:`completed`)."""

    vehicles: dict[int, VehicleOutcome]
    converged: bool = False
    final_metrics: FormationMetrics | None = None
    time_to_converge_s: float | None = None
    """Mission seconds from the start of the formation phase to first convergence."""
    min_separation_m: float = math.inf
    """Smallest 3-D distance between two flying vehicles, measured, over the whole flight, m."""
    mission_time_s: float = 0.0
    """Mission (simulated) seconds from the first vehicle heard to the end (from the start of the
    connect phase if none was heard)."""
    final_check: CheckFigures | None = None
    """The convergence rule's figures at the last check (references and tracking)."""
    tolerances: Tolerances | None = None
    """The tolerances the formation was judged by."""
    config: dict | None = None
    """The ``/formation/config`` record (None: the formation never started)."""
    verdict: Verdict | None = None
    """The convergence rule's state at the end (its ``final`` check record holds the figures)."""
    stopped_by_user: bool = False
    """The user stopped the mission (first Ctrl-C): it ended early and every vehicle was landed."""
    first_heard_wall_s: float | None = None
    """Monotonic wall time at which the first vehicle was heard (None: none was)."""
    wall_time_s: float | None = None
    """Wall seconds from the first vehicle heard to the end (None: none was heard). Before it the
    clock has no vehicle to follow and runs at the nominal speed-up while simulators start."""
    errors: list[str] = field(default_factory=list)

    @property
    def completed(self) -> bool:
        """Every vehicle flew and every vehicle still linked landed and disarmed (a lost one may
        have been left to its own failsafe)."""
        return (
            not self.errors
            and not self.stopped_by_user
            and all(
                v.engaged and v.ending in (Ending.LANDED_DISARMED, Ending.LANDED_BY_FAILSAFE, Ending.LOST_AIRBORNE)
                for v in self.vehicles.values()
            )
        )

    @property
    def lost_sysids(self) -> list[int]:
        """Vehicles out of the formation at the end (lost and not rejoined)."""
        return sorted(s for s, v in self.vehicles.items() if v.lost)

    @property
    def in_formation_sysids(self) -> list[int]:
        """Vehicles that flew and were in the formation at the end."""
        return sorted(s for s, v in self.vehicles.items() if v.engaged and not v.lost)

    @property
    def success(self) -> bool:
        """Exit status 0: completed, converged, no vehicle lost at the end (a formation that
        converged with k < n vehicles is reported, but is not success) and every vehicle landed
        and disarmed by the ground station."""
        return (
            self.completed
            and self.converged
            and not self.lost_sysids
            and all(v.ending is Ending.LANDED_DISARMED for v in self.vehicles.values())
        )

    def airborne_sysids(self) -> list[int]:
        """Vehicles whose ending says they may still be in the air."""
        return sorted(s for s, v in self.vehicles.items() if v.ending in (Ending.LOST_AIRBORNE, Ending.LEFT_AIRBORNE))

    def outcome_record(self) -> dict:
        """``/flight/outcome`` (without the separation since the last check): how it ended."""
        return {
            "completed": self.completed,
            "stopped_by_user": self.stopped_by_user,
            "errors": list(self.errors),
            "vehicles": [
                {
                    "sysid": sysid,
                    "ending": o.ending.name.lower(),
                    "ending_text": o.ending.value,
                    "engaged": o.engaged,
                    "lost": o.lost,
                    "error": o.error,
                }
                for sysid, o in self.vehicles.items()
            ],
        }

    def formation_section(self) -> dict:
        """report.json ``formation``, as :func:`gcs.recording.report.formation_json` rebuilds it from the log."""
        return formation_section(self.config, self.verdict, self.outcome_record(), self.min_separation_m)

    def convergence_text(self) -> str:
        """``converged``, ``converged with k of n`` (vehicles lost) or ``NOT converged``."""
        if not self.converged:
            return "NOT converged"
        n, k = len(self.vehicles), len(self.in_formation_sysids)
        return "converged" if k == n else f"converged with {k} of {n}"


__all__ = ["Ending", "EventFn", "FlightResult", "FlightTimeouts", "Phase", "Progress", "ProgressFn", "VehicleOutcome"]
