"""Autopilot adapters (PX4, ArduPilot) behind one interface; see :mod:`gcs.autopilots.base`."""

from gcs.autopilots import ardupilot, px4  # noqa: F401  (each registers its adapter)
from gcs.autopilots.base import AdapterTimeouts, AutopilotAdapter, AutopilotKind, EngageError, adapter_for

__all__ = ["AdapterTimeouts", "AutopilotAdapter", "AutopilotKind", "EngageError", "adapter_for"]
