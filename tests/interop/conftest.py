"""Fixtures of the interoperability tests: the real autopilot binaries, or a skip that names the variable."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.interop import autopilots


@pytest.fixture(scope="session")
def px4_sitl() -> Path:
    """The px4 SITL binary (``PX4_SITL`` or the default path), else the test is skipped."""
    binary, why = autopilots.px4_binary()
    if binary is None:
        pytest.skip(f"PX4 SITL not found: {why}")
    return binary


@pytest.fixture(scope="session")
def ardupilot_sitl() -> tuple[Path, Path]:
    """(arducopter SITL binary, its defaults file), else the test is skipped."""
    binary, why = autopilots.ardupilot_binary()
    if binary is None:
        pytest.skip(f"ArduCopter SITL not found: {why}")
    defaults, why = autopilots.ardupilot_defaults(binary)
    if defaults is None:
        pytest.skip(f"ArduCopter SITL defaults not found: {why}")
    return binary, defaults
