"""A ``gcs run`` of a mission text as a user would start it, for tests that fly one of their own."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def fly_mission(
    tmp_path: Path, name: str, mission_text: str, *args: str, timeout_s: float = 400.0
) -> tuple[dict, Path]:
    """Write ``mission_text`` to ``tmp_path/name.toml``, run ``gcs run`` on it (free ports, no figures,
    quiet, plus ``args``) and return its report.json and output directory; fails with the command's
    output if it wrote no report or exited non-zero."""
    mission_path = tmp_path / f"{name}.toml"
    mission_path.write_text(mission_text)
    out = tmp_path / "out"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "gcs",
            "run",
            str(mission_path),
            "--out",
            str(out),
            "--base-port",
            "0",
            "--no-figures",
            "-q",
            *args,
        ],
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    report_path = out / "report.json"
    assert report_path.exists(), proc.stdout[-3000:] + proc.stderr[-3000:]
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads(report_path.read_text()), out
