"""Per-vehicle random streams for one batch of many seeds.

:class:`vehicle_sim.wind.DrydenWind` draws its noise from one generator as
``rng.standard_normal((n, k))`` (row i for vehicle i). Batching the vehicles
of many seeds into one :class:`~vehicle_sim.sim.VehicleBatch` must not make a
seed's wind depend on which other seeds share the batch, so
:class:`PerVehicleNormals` stands in for that generator: row i of every draw
comes from vehicle i's own ``numpy.random.Generator``, seeded with
``SeedSequence((seed, vehicle_index))`` (independent across seeds and
vehicles; ``gcs run`` seeds vehicle i with ``seed + i`` instead, which makes
neighbouring seeds share gust series). Values are drawn in blocks: a stream's
numbers do not depend on the block size (numpy's generators produce the same
sequence however the draws are split).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

_BLOCK = 8192
"""Normals drawn per vehicle per refill."""


def vehicle_generator(seed: int, vehicle_index: int) -> np.random.Generator:
    """The generator of mission vehicle ``vehicle_index`` (0-based) in the run of ``seed``."""
    return np.random.default_rng(np.random.SeedSequence((int(seed), int(vehicle_index))))


class PerVehicleNormals:
    """Generator-like source of standard normals with one independent stream per row.

    ``generators``: one per batch row (vehicle). Only :meth:`standard_normal`
    with a size ``(n, k)`` (n = number of rows) is supported: it is all the
    Dryden model draws; :meth:`standard_normal_steps` gives many such draws
    at once (the fused batch step draws a whole stretch of steps).
    """

    def __init__(self, generators: Sequence[np.random.Generator], block: int = _BLOCK) -> None:
        self._gens = list(generators)
        self._block = int(block)
        self._buf = np.empty((len(self._gens), 0))
        self._pos = 0

    def _refill(self, need: int) -> None:
        size = max(self._block, need)
        rest = self._buf[:, self._pos :]
        fresh = np.stack([g.standard_normal(size) for g in self._gens])
        self._buf = np.concatenate((rest, fresh), axis=1)
        self._pos = 0

    def standard_normal(self, size=None, dtype=np.float64, out=None) -> np.ndarray:
        """(n, k) normals: row i continues stream i. Raises ValueError for any other shape."""
        shape = (size,) if isinstance(size, int) else tuple(size or ())
        n = len(self._gens)
        if len(shape) != 2 or shape[0] != n or out is not None or dtype is not np.float64:
            raise ValueError(f"PerVehicleNormals.standard_normal: expected size (n={n}, k), got {size!r}")
        k = shape[1]
        if self._buf.shape[1] - self._pos < k:
            self._refill(k)
        values = self._buf[:, self._pos : self._pos + k].copy()
        self._pos += k
        return values

    def standard_normal_steps(self, steps: int, k: int) -> np.ndarray:
        """(steps, n, k): the values of ``steps`` successive ``standard_normal((n, k))`` calls, in one draw."""
        steps, k = int(steps), int(k)
        n = len(self._gens)
        total = steps * k
        if self._buf.shape[1] - self._pos < total:
            self._refill(total)
        block = self._buf[:, self._pos : self._pos + total]
        self._pos += total
        return np.ascontiguousarray(block.reshape(n, steps, k).transpose(1, 0, 2))
