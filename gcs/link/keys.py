"""MAVLink 2 signing keys from files (the CLI's edge; the codec takes the bytes).

A key file holds the 32-byte secret either raw or as 64 hexadecimal
characters (surrounding whitespace ignored), the same format ``vehicle-sim
run --signing-key`` reads. Files accessible by the group or other users are refused (mode 600 or 400).
"""

from __future__ import annotations

import stat
from pathlib import Path

from gcs.errors import UserError

KEY_BYTES = 32


def load_signing_key(path: str | Path) -> bytes:
    """Read and validate a signing key file; :class:`UserError` naming the file and the problem."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
        data = p.read_bytes()[: 4 * KEY_BYTES + 1]
    except OSError as exc:
        raise UserError(f"--signing-key {p}: {exc.strerror}") from None
    if mode & (stat.S_IRGRP | stat.S_IWGRP | stat.S_IROTH | stat.S_IWOTH):
        raise UserError(f"--signing-key {p}: accessible by group or other users (mode {stat.S_IMODE(mode):o}); "
                        f"run chmod 600 {p}")
    if len(data) == KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise UserError(f"--signing-key {p}: expected {KEY_BYTES} raw bytes or {2 * KEY_BYTES} hex characters")
