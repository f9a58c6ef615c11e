"""Exact zero-order-hold discretisation of the Dryden filters, and their stationary covariance (SPEC §4).

Pure: no clock, no I/O; batched over a leading axis. The filters of
:mod:`vehicle_sim.wind.filters` are driven by white noise held constant over
each step (zero-order hold), for which the discretisation is exact::

    x[k+1] = Ad x[k] + Bd n[k],   Ad = e^(A dt),   Bd = integral_0^dt e^(A t) dt B

both read off the exponential of the augmented matrix ``[[A, B], [0, 0]] dt``.
The stationary covariance ``P = Ad P Ad^T + Qd`` of such a step is the discrete
Lyapunov equation.
"""

from __future__ import annotations

import numpy as np


def expm_batched(m: np.ndarray) -> np.ndarray:
    """Matrix exponential of a stack (k, d, d): scaling and squaring with a Taylor series.

    The matrices are scaled to a 1-norm <= 0.5 and the series is cut where the
    truncation bound ``norm^(q+1)/(q+1)!`` falls below 1e-17; accurate to
    rounding for the well-conditioned matrices of this module.
    """
    k, d, _ = m.shape
    if k == 0:
        return m.copy()
    norm = float(np.max(np.sum(np.abs(m), axis=-2)))
    squarings = int(np.ceil(np.log2(norm / 0.5))) if norm > 0.5 else 0
    x = m / 2.0**squarings
    scaled_norm = norm / 2.0**squarings
    order, bound = 1, scaled_norm
    while bound > 1e-17 and order < 30:
        order += 1
        bound *= scaled_norm / order
    eye = np.broadcast_to(np.eye(d), m.shape)
    t = eye + x / order
    for j in range(order - 1, 0, -1):
        t = eye + (x @ t) / j
    for _ in range(squarings):
        t = t @ t
    return t


# Block layout of the filter: (states, noise input) of each independent sub-filter.
_LAG_BLOCKS = ((0, 0), (7, 3))  # u and p: one first-order lag each
_CHAIN_BLOCKS = (((1, 2, 3), 1), ((4, 5, 6), 2))  # v -> r and w -> q: three states each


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
    e = expm_batched(aug)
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
    e = expm_batched(aug.reshape(-1, 4, 4)).reshape(aug.shape)
    for blk, (states, j) in enumerate(_CHAIN_BLOCKS):
        sl = slice(states[0], states[-1] + 1)
        ad[:, sl, sl] = e[blk, :, :3, :3]
        bd[:, sl, j] = e[blk, :, :3, 3]
    return ad, bd


def stationary_covariance(ad: np.ndarray, qd: np.ndarray, max_iter: int = 64) -> np.ndarray:
    """Solve ``P = Ad P Ad^T + Qd`` for stacks (k, d, d) by Smith's doubling."""
    p = qd.copy()
    a = ad.copy()
    for _ in range(max_iter):
        p = p + a @ p @ np.swapaxes(a, -1, -2)
        a = a @ a
        if float(np.max(np.abs(a), initial=0.0)) < 1e-14:
            break
    return 0.5 * (p + np.swapaxes(p, -1, -2))

