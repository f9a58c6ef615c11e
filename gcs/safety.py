"""Separation guard: predict the closest approach of every vehicle pair and decide hold / fly / land.

Pure: positions and velocities in, a decision out; no I/O, no clock (the
caller passes mission time).

Prediction (constant velocity over a horizon ``h``): for vehicles ``i, j``
with horizontal relative position ``dp = p_i - p_j`` and velocity
``dv = v_i - v_j`` the distance ``|dp + dv t|`` is smallest over
``t in [0, h]`` at ``t* = clamp(-dp.dv / |dv|^2, 0, h)``. The separation is
horizontal, as ``formation.safety_distance_m`` (the coordinator works on the
horizontal projection, SPEC §5).

Rule (documented in docs/mission-format.md, ``[formation]``):

* FLY -> HOLD when the predicted minimum separation falls below
  ``safety_distance_m``: every vehicle holds its current position and the
  coordinator is frozen.
* HOLD -> FLY once the predicted separation (of the holding vehicles) has
  been at least ``safety_distance_m * (1 + RESUME_MARGIN)`` for
  ``resume_after_s``.
* The ``max_holds``-th hold is final: LAND (the formation is abandoned,
  every vehicle lands where it is).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

RESUME_MARGIN = 0.1
"""Hysteresis: resume only with 10 % more than the safety distance."""


def predicted_min_separation(pos_enu_m: np.ndarray, vel_enu_mps: np.ndarray,
                             horizon_s: float) -> tuple[float, int, int]:
    """Smallest horizontal pair distance over ``[0, horizon_s]`` at constant velocity, and the pair.

    ``pos_enu_m``, ``vel_enu_mps``: (n, 2) or (n, 3) world ENU (only x, y are used).
    Returns ``(inf, -1, -1)`` for fewer than two vehicles.
    """
    p = np.asarray(pos_enu_m, dtype=float)[:, :2]
    v = np.asarray(vel_enu_mps, dtype=float)[:, :2]
    n = len(p)
    if n < 2:
        return float("inf"), -1, -1
    dp = p[:, None, :] - p[None, :, :]  # (n, n, 2)
    dv = v[:, None, :] - v[None, :, :]
    dv2 = np.einsum("ijk,ijk->ij", dv, dv)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dv2 > 0.0, -np.einsum("ijk,ijk->ij", dp, dv) / dv2, 0.0)
    t = np.clip(t, 0.0, max(horizon_s, 0.0))
    d = np.linalg.norm(dp + dv * t[..., None], axis=2)
    d[np.diag_indices(n)] = np.inf
    d = np.where(np.isfinite(d), d, np.inf)  # a vehicle without a valid estimate is not judged here
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    return float(d[i, j]), int(min(i, j)), int(max(i, j))


class GuardAction(enum.Enum):
    FLY = "fly"
    HOLD = "hold"
    LAND = "land"


@dataclass(frozen=True)
class GuardConfig:
    safety_distance_m: float
    horizon_s: float = 1.0
    resume_after_s: float = 1.0
    max_holds: int = 3


@dataclass(frozen=True)
class GuardDecision:
    action: GuardAction
    changed: bool
    """True on the update that switched to ``action``."""
    separation_m: float
    pair: tuple[int, int]
    reason: str = ""


class SeparationGuard:
    """The FLY/HOLD/LAND state machine of the module docstring (indices are the caller's)."""

    def __init__(self, config: GuardConfig) -> None:
        self.config = config
        self.action = GuardAction.FLY
        self.holds = 0
        self._clear_since_s: float | None = None

    def update(self, t_s: float, pos_enu_m: np.ndarray, vel_enu_mps: np.ndarray,
               labels: list[int] | None = None) -> GuardDecision:
        c = self.config
        sep, i, j = predicted_min_separation(pos_enu_m, vel_enu_mps, c.horizon_s)
        name = (lambda k: str(labels[k]) if labels is not None else str(k))
        previous = self.action
        reason = ""
        if self.action is GuardAction.FLY and sep < c.safety_distance_m:
            self.holds += 1
            self.action = GuardAction.LAND if self.holds >= c.max_holds else GuardAction.HOLD
            self._clear_since_s = None
            reason = (f"separation guard: vehicles {name(i)} and {name(j)} predicted {sep:.2f} m apart within "
                      f"{c.horizon_s:g} s, below the safety distance {c.safety_distance_m:g} m; "
                      + ("holding every vehicle at its position" if self.action is GuardAction.HOLD
                         else f"hold {self.holds} of {c.max_holds}: landing the formation"))
        elif self.action is GuardAction.HOLD:
            if sep >= c.safety_distance_m * (1.0 + RESUME_MARGIN):
                if self._clear_since_s is None:
                    self._clear_since_s = t_s
                if t_s - self._clear_since_s >= c.resume_after_s:
                    self.action = GuardAction.FLY
                    reason = (f"separation guard: predicted separation {sep:.2f} m clear for "
                              f"{c.resume_after_s:g} s; resuming the formation")
            else:
                self._clear_since_s = None
        pair = (i, j) if labels is None or i < 0 else (labels[i], labels[j])
        return GuardDecision(self.action, self.action is not previous, sep, pair, reason)
