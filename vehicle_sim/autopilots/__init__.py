"""The autopilot personalities: every PX4 / ArduPilot difference lives here (CONTRIBUTING.md
"Autopilot quirks in one place")."""

from __future__ import annotations

from vehicle_sim.autopilots.ardupilot import ArduPilotPersonality
from vehicle_sim.autopilots.base import Personality
from vehicle_sim.autopilots.px4 import Px4Personality

PERSONALITIES: dict[str, type[Personality]] = {"px4": Px4Personality, "ardupilot": ArduPilotPersonality}


def make_personality(name: str, sysid: int) -> Personality:
    """Personality by profile name (``px4`` | ``ardupilot``); KeyError for anything else."""
    return PERSONALITIES[name](sysid)
