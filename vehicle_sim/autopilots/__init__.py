"""Autopilot personalities: every PX4 / ArduPilot difference lives here (CONTRIBUTING.md "Autopilot quirks in one place")."""

from __future__ import annotations

from vehicle_sim.autopilots.ardupilot import ArduPilot
from vehicle_sim.autopilots.base import Autopilot
from vehicle_sim.autopilots.px4 import Px4

PERSONALITIES: dict[str, type[Autopilot]] = {"px4": Px4, "ardupilot": ArduPilot}


def make_autopilot(name: str, sysid: int) -> Autopilot:
    """Personality by profile name (``px4`` | ``ardupilot``); KeyError for anything else."""
    return PERSONALITIES[name](sysid)
