"""Progress lines for ``gcs run`` / ``gcs fly`` (the CLI decides what the user sees)."""

from __future__ import annotations

import sys
from typing import TextIO

from gcs.flight import Progress


class ProgressPrinter:
    """Prints one line per event and a status line about once a mission second, to ``stream``."""

    def __init__(self, stream: TextIO = sys.stderr, quiet: bool = False) -> None:
        self.stream = stream
        self.quiet = quiet

    def __call__(self, p: Progress) -> None:
        if self.quiet and not p.message.startswith("phase"):
            return
        distance = "" if p.distance_to_formation_m is None else f"  distance to formation {p.distance_to_formation_m:6.3f} m"
        line = (f"[{p.mission_time_s:7.1f} s] {p.phase.value:<18} {p.vehicles_connected}/{p.vehicles_expected} "
                f"vehicles{distance}")
        if p.message:
            line += f"  {p.message}"
        print(line, file=self.stream, flush=True)

    def notice(self, text: str) -> None:
        print(text, file=self.stream, flush=True)
