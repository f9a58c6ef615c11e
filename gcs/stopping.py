"""What Ctrl-C and SIGTERM do to a flying ground station.

A ground station that exits while a vehicle it can hear is airborne leaves that vehicle to its own
failsafe, which on a real field may hold it in the air until its battery runs down. So the first
Ctrl-C (or SIGTERM) ends the mission and lands every vehicle (:meth:`gcs.flight.FlightRunner.request_stop`)
and the ground station exits once they are down; it says which vehicles are still up. The second
one (or the first, when nothing is airborne, or with ``land_on_stop`` off) exits at once: the vehicles
still up are left airborne, and the report says so.
"""

from __future__ import annotations

import signal
from collections.abc import Callable


class StopSwitch:
    """Decides, signal by signal, whether to land first or to exit now (see the module docstring).

    ``notice`` tells the user what is happening. :attr:`runner` is the flight that is flying
    (set by whoever starts it; None before and after)."""

    def __init__(self, notice: Callable[[str], None], *, land_on_stop: bool = True) -> None:
        self.notice = notice
        self.land_on_stop = land_on_stop
        self.runner = None
        self.signals: list[int] = []

    @property
    def exit_status(self) -> int | None:
        """128 + the first signal received (130 Ctrl-C, 143 SIGTERM), None if none was."""
        return 128 + self.signals[0] if self.signals else None

    def on_signal(self, signum: int) -> bool:
        """Handle one signal: True if the flight is landing its vehicles first (keep running),
        False if the ground station must exit now."""
        self.signals.append(signum)
        runner = self.runner
        if runner is None or not self.land_on_stop:
            return False
        if len(self.signals) > 1:
            airborne = runner.airborne_now()
            if airborne:
                self.notice(
                    f"exiting now: vehicle(s) {', '.join(map(str, airborne))} left airborne, to their own failsafes"
                )
            return False
        airborne = runner.airborne_now()
        if not airborne:
            return False
        runner.request_stop()
        name = "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name
        self.notice(
            f"{name}: landing vehicle(s) {', '.join(map(str, airborne))} before exiting; "
            "press Ctrl-C again to exit now and leave them to their own failsafes"
        )
        return True


__all__ = ["StopSwitch"]
