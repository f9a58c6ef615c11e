"""MAVLink 2 signing keys: loading and validating the key file (both sides' command lines take it).

Key file format (``--signing-key FILE``): either exactly 32 raw bytes, or 64
hexadecimal characters (optionally surrounded by whitespace, e.g. a trailing
newline). This is the 32-byte secret of the MAVLink 2 signing protocol; a
ground station signing with the same secret (MAVProxy ``signing setup``
derives it as SHA-256 of a passphrase) is accepted. Create one with::

    python -c "import os; print(os.urandom(32).hex())" > vehicle.key
    chmod 600 vehicle.key

The file must not be readable or writable by its group or other users
(mode 600 or 400), as ssh insists for private keys; anything looser is refused.
"""

from __future__ import annotations

import os
import stat
import string
from pathlib import Path

from clikit.errors import UserError

KEY_LEN = 32


def parse_key(data: bytes, *, source: str = "key") -> bytes:
    """32 raw bytes or 64 hex characters -> the 32-byte secret; raises :class:`UserError`."""
    if len(data) == KEY_LEN and not _is_hex_text(data):
        return bytes(data)
    text = data.strip()
    if len(text) == 2 * KEY_LEN and _is_hex_text(text):
        return bytes.fromhex(text.decode("ascii"))
    if len(data) == KEY_LEN:
        return bytes(data)
    raise UserError(f"{source}: a signing key must be 32 raw bytes or 64 hex characters, got {len(data)} bytes")


def _is_hex_text(data: bytes) -> bool:
    return bool(data) and all(chr(b) in string.hexdigits for b in data)


def load_key_file(path: str | Path) -> bytes:
    """Read and validate a key file (format and permissions, see module docstring)."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise UserError(f"--signing-key {p}: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise UserError(f"--signing-key {p}: not a regular file")
    if st.st_mode & (stat.S_IRGRP | stat.S_IWGRP | stat.S_IROTH | stat.S_IWOTH):
        raise UserError(
            f"--signing-key {p}: file is accessible by group or other users "
            f"(mode {stat.S_IMODE(st.st_mode):o}); run chmod 600 {p}"
        )
    try:
        with open(p, "rb") as fh:
            data = fh.read(4 * KEY_LEN + 1)
    except OSError as exc:
        raise UserError(f"--signing-key {p}: {exc.strerror}") from None
    return parse_key(data, source=f"--signing-key {os.fspath(p)}")
