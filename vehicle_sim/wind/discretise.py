"""Exact zero-order-hold discretisation of the Dryden filters, and their stationary covariance (SPEC §4).

Pure: no clock, no I/O; batched over a leading axis. The filters of
:mod:`vehicle_sim.wind.filters` are driven by white noise held constant over
each step (zero-order hold), for which the discretisation is exact::

    x[k+1] = Ad x[k] + Bd n[k],   Ad = e^(A dt),   Bd = integral_0^dt e^(A t) dt B

both read off ``scipy.linalg.expm`` of the augmented matrix ``[[A, B], [0, 0]] dt``.
The stationary covariance ``P = Ad P Ad^T + Qd`` of such a step is the discrete
Lyapunov equation, solved by ``scipy.linalg.solve_discrete_lyapunov``.

These run on one BLAS thread (:func:`_one_blas_thread`): OpenBLAS hands even the
4 x 4 LU solve inside scipy's ``expm`` (``dgetrs``) to its thread pool, and
waking the pool on a busy machine costs milliseconds, a hundred times the
arithmetic, on every retune that meets a new grid cell.
"""

from __future__ import annotations

import functools
from contextlib import AbstractContextManager

import numpy as np
from scipy.linalg import expm, solve_discrete_lyapunov
from threadpoolctl import ThreadpoolController

# Block layout of the filter: (states, noise input) of each independent sub-filter.
_LAG_BLOCKS = ((0, 0), (7, 3))  # u and p: one first-order lag each
_CHAIN_BLOCKS = (((1, 2, 3), 1), ((4, 5, 6), 2))  # v -> r and w -> q: three states each


@functools.cache
def _blas_pools() -> ThreadpoolController:
    """The BLAS libraries loaded (scipy's and numpy's), found once, after scipy.linalg has loaded its own."""
    return ThreadpoolController().select(user_api="blas")


def _one_blas_thread() -> AbstractContextManager:
    """Context in which the loaded BLAS libraries use one thread (process-wide while it lasts)."""
    return _blas_pools().limit(limits=1)


def zoh_discretise(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of stacks ``A`` (k, d, d), ``B`` (k, d, m).

    ``Ad = e^(A dt)``, ``Bd = integral_0^dt e^(A t) dt B``, from the exponential
    of the augmented matrix ``[[A, B], [0, 0]] dt``.
    """
    k, d, _ = a.shape
    m_in = b.shape[2]
    aug = np.zeros((k, d + m_in, d + m_in))
    aug[:, :d, :d] = a * dt_s
    aug[:, :d, d:] = b * dt_s
    with _one_blas_thread():
        e = expm(aug)
    return e[:, :d, :d], e[:, :d, d:]


def _zoh_dryden(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`zoh_discretise` for the block-diagonal Dryden filter, block by block (cheaper)."""
    k = a.shape[0]
    ad = np.zeros_like(a)
    bd = np.zeros_like(b)
    for i, j in _LAG_BLOCKS:  # exact: x' = a x + b n -> e^(a dt), (e^(a dt) - 1) b / a
        decay = a[:, i, i] * dt_s
        ad[:, i, i] = np.exp(decay)
        bd[:, i, j] = np.expm1(decay) / a[:, i, i] * b[:, i, j]
    aug = np.zeros((len(_CHAIN_BLOCKS), k, 4, 4))
    for blk, (states, j) in enumerate(_CHAIN_BLOCKS):
        sl = slice(states[0], states[-1] + 1)
        aug[blk, :, :3, :3] = a[:, sl, sl] * dt_s
        aug[blk, :, :3, 3] = b[:, sl, j] * dt_s
    with _one_blas_thread():
        e = expm(aug)
    for blk, (states, j) in enumerate(_CHAIN_BLOCKS):
        sl = slice(states[0], states[-1] + 1)
        ad[:, sl, sl] = e[blk, :, :3, :3]
        bd[:, sl, j] = e[blk, :, :3, 3]
    return ad, bd


def stationary_covariance(ad: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Solve ``P = Ad P Ad^T + Qd`` for stacks (k, d, d); ``P`` is symmetric.

    ``Ad`` must be stable (spectral radius < 1), as every ZOH step of the
    Dryden filters is.
    """
    p = np.empty_like(qd, dtype=float)
    # One matrix at a time: the older scipy releases the project accepts (>= 1.11) take no stacks here.
    with _one_blas_thread():
        for i in range(ad.shape[0]):
            p[i] = solve_discrete_lyapunov(ad[i], qd[i])
    return 0.5 * (p + np.swapaxes(p, -1, -2))
