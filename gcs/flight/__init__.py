"""The flight: one formation mission flown over already-open links (``gcs run``, ``gcs fly``).

:class:`FlightRunner` (:mod:`gcs.flight.phases`) sequences the phases and wires its collaborators,
each with one job:

* :mod:`gcs.flight.roster`: the mission's members and the formation they fly in; loss, rejoin and
  taking back control.
* :mod:`gcs.flight.stream`: the setpoint stream (the coordinator stepped on a fixed grid, the quintic
  climb, the hold setpoints).
* :mod:`gcs.flight.monitor`: convergence checks, the separation guard, the measured separation.
* :mod:`gcs.flight.landing`: land and disarm goals, the user's stop request, the endings.
* :mod:`gcs.flight.results`: what a flight reports (phases, progress, outcomes, the result).

The Foxglove scene it records is built by :mod:`gcs.recording.scene`.
"""

from gcs.flight.monitor import accuracy_statement, reported_accuracy_m
from gcs.flight.phases import TELEMETRY_RATES_HZ, FlightRunner
from gcs.flight.results import Ending, FlightResult, FlightTimeouts, Phase, Progress, ProgressFn, VehicleOutcome
from gcs.flight.stream import coordinator_steps_due, next_record_due_s

__all__ = [
    "TELEMETRY_RATES_HZ",
    "Ending",
    "FlightResult",
    "FlightRunner",
    "FlightTimeouts",
    "Phase",
    "Progress",
    "ProgressFn",
    "VehicleOutcome",
    "accuracy_statement",
    "coordinator_steps_due",
    "next_record_due_s",
    "reported_accuracy_m",
]
