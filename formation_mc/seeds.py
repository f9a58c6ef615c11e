"""Seed lists on the command line: ``1-100``, ``1-10,20``, ``7``."""

from __future__ import annotations

MAX_SEED = 2**63 - 1
"""Largest seed a mission accepts (gcs.mission Simulation.seed)."""
MAX_SEEDS = 100_000
"""Most seeds one run may ask for."""


def parse_seeds(spec: str) -> tuple[int, ...]:
    """Seeds of ``spec``: comma-separated integers and inclusive ranges ``a-b``, in the given order.

    Raises ValueError with a one-line reason for anything else (empty items,
    negative or too large numbers, ``b < a``, a seed listed twice, more than
    :data:`MAX_SEEDS`).
    """
    text = spec.strip()
    if not text:
        raise ValueError("empty seed list (expected e.g. 1-100 or 1-10,20)")
    seeds: list[int] = []
    seen: set[int] = set()
    for item in text.split(","):
        part = item.strip()
        lo_text, sep, hi_text = part.partition("-")
        try:
            lo = int(lo_text)
            hi = int(hi_text) if sep else lo
        except ValueError:
            raise ValueError(
                f"{part!r} is not a seed or a range a-b of seeds (expected e.g. 1-100 or 1-10,20)"
            ) from None
        if not (lo_text.strip().isdigit() and (not sep or hi_text.strip().isdigit())):
            raise ValueError(f"{part!r}: seeds are non-negative integers")
        if hi < lo:
            raise ValueError(f"{part!r}: range end {hi} is below its start {lo}")
        if hi > MAX_SEED:
            raise ValueError(f"{part!r}: seeds must be at most {MAX_SEED}")
        if len(seeds) + (hi - lo + 1) > MAX_SEEDS:
            raise ValueError(f"more than {MAX_SEEDS} seeds")
        for s in range(lo, hi + 1):
            if s in seen:
                raise ValueError(f"seed {s} is listed twice")
            seen.add(s)
            seeds.append(s)
    return tuple(seeds)
