"""What the formation law is tuned by (SPEC §5, thesis Table 5.1): its parameters and the geometry
of its target circle (pure).

:class:`CoordinatorParams` holds the spring law's coefficients, the optional short-range repulsion
(not in the thesis) and the limits that make the references flyable (SPEC §5 "References must be
flyable"); :func:`d_near_m` is the chord of ``n`` masses uniform on the circle (thesis eq. 4.4).
Everything here is plain Python and NumPy: the mission parser imports it without the compiled law.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields, replace

import numpy as np

__all__ = [
    "CoordinatorParams",
    "NeighbourRule",
    "REPEL_BRAKE_DECEL_FRACTION",
    "REPEL_STOP_FRACTION",
    "TargetDamper",
    "d_near_m",
    "repulsion_watch_radius_m",
    "uniform_circle_xy_m",
]

#: Relative deceleration a closing pair is assumed to have for braking, as a
#: fraction of ``a_max_mps2`` (each mass can brake at a_max, 2 a_max together;
#: the rest is margin for the jerk limit and for the springs' own demands).
#: 1/3 and REPEL_STOP_FRACTION 0.75 were chosen on the random-start sweep of
#: bench/coordinator_random_starts.py (1/2 and 0.5 came as close as 0.47 m).
REPEL_BRAKE_DECEL_FRACTION = 1.0 / 3.0

#: Where a closing pair's braking curve ends (its closing speed must be zero
#: there), as a fraction of ``d_repel_m``.
REPEL_STOP_FRACTION = 0.75


class TargetDamper(enum.Enum):
    """Form of the target damper in F_targ (SPEC §5)."""

    FULL = "full"
    """``-c_targ (Xdot_i - Xdot_T)``: opposes the whole relative velocity,
    including rigid rotation about T. SPEC default; converges."""

    RADIAL = "radial"
    """``c_targ ((Xdot_T - Xdot_i) . n_iT) n_iT``: the thesis eq. 4.2 form with its
    sign fixed; acts along ``n_iT`` only, so a rigid rotation of the formation
    about T is undamped (kept to demonstrate SPEC's claim)."""


class NeighbourRule(enum.Enum):
    """Which two masses each mass is bonded to (SPEC §5)."""

    NEAREST = "nearest"
    """The two nearest other active masses, re-chosen every step (SPEC §5, thesis §4.1). Default."""
    ANGULAR = "angular"
    """The previous and next active masses in bearing about T (a ring). Not in
    the thesis; offered because NEAREST has stable non-uniform equilibria for
    n >= 5 (an arc with a gap, where the two end masses bond to the same side)."""


@dataclass(frozen=True)
class CoordinatorParams:
    """Coordinator parameters. Defaults are thesis Table 5.1 plus SPEC §5 limits.

    Construction validates every field (see :meth:`validate`).
    """

    m_v: float = 1.0
    """Virtual point mass ``m_v``, kg (> 0)."""
    c_coord: float = 5.0
    """Coordination damper coefficient ``c_coord``, N s/m (>= 0), thesis eq. 4.1."""
    d_coord: float = 1.0
    """Coordination spring rest length in stage i (far), ``d_coord``, m (> 0)."""
    k_targ: float = 10.0
    """Target spring coefficient ``k_targ``, N/m (> 0), thesis eq. 4.2."""
    c_targ: float = 3.5
    """Target damper coefficient ``c_targ``, N s/m (>= 0), SPEC §5."""
    d_targ: float = 2.0
    """Formation circle radius about T, ``d_targ``, m (> 0)."""
    k_far: float = 10.0
    """Coordination spring coefficient in stage i (far from T), N/m (>= 0), eq. 4.5."""
    k_near: float = 2.0
    """Coordination spring coefficient in stage ii (near T), N/m (>= 0), eq. 4.5."""
    alpha: float = 10.0
    """Sigmoid steepness ``alpha``, 1/m (> 0), thesis eq. 4.5."""
    gamma: float = 0.5
    """Sigmoid offset ``gamma``, m (>= 0), thesis eq. 4.5: the switch is centred at
    ``d_iT = d_break + gamma``."""
    d_break: float | None = None
    """Stage-break distance from T, m (> 0). ``None`` means ``1.5 * d_targ``
    (Table 5.1); read the resolved value from :attr:`d_break_m`."""
    damper: TargetDamper = TargetDamper.FULL
    """Target-damper form; FULL (SPEC default) or RADIAL (thesis form, sign fixed)."""
    neighbour_rule: NeighbourRule = NeighbourRule.NEAREST
    """How the two bonded neighbours are chosen; NEAREST (SPEC default) or ANGULAR."""
    d_repel_m: float = 0.0
    """Radius of the repulsion zone between any two active masses, m (>= 0; 0 turns
    it off, the SPEC §5 law). Not in the thesis: inside the zone each pair is pushed
    apart by ``k_repel (d_repel - d_ij)`` plus ``c_repel`` times its closing speed
    (see :mod:`gcs.formation.law`). Keep it ``<= d_near`` for the largest formation flown,
    so the uniform circle stays an equilibrium (the mission file checks this)."""
    k_repel: float = 40.0
    """Repulsion spring coefficient, N/m (>= 0); only acts inside ``d_repel_m``."""
    c_repel: float = 20.0
    """Repulsion damper on the closing speed of a pair inside ``d_repel_m``, N s/m (>= 0);
    a separating pair is not held back."""
    v_max_mps: float = 2.0
    """Speed limit of each virtual mass (horizontal norm), m/s (> 0). SPEC §5."""
    a_max_mps2: float = 3.0
    """Acceleration limit of each virtual mass (horizontal norm), m/s^2 (> 0). SPEC §5."""
    j_max_mps3: float = 10.0
    """Jerk limit of each virtual mass (horizontal norm), m/s^3 (> 0). Our choice:
    for a quadrotor ``a ~ g tan(tilt)``, so 10 m/s^3 bounds the tilt-reference
    rate derived from the acceleration near 10/9.81 ~ 1 rad/s (58 deg/s), and a
    swing 0 -> a_max takes 0.3 s. Measured on the thesis 5-vehicle start (dt
    0.02 s, v_max 2, a_max 3): 5 m/s^3 settles (1 cm) after 32 s with a closest
    approach of 0.25 m, the jerk-limited response lagging the stiff springs;
    7 m/s^3: 26 s, 1.00 m; 10 m/s^3: 25 s, 1.38 m (SPEC: above 1.3 m)."""
    accel_time_constant_s: float = 0.0
    """Time constant with which the mass acceleration tracks the (limited) law
    acceleration, s (>= 0). The tracking jerk is ``(a_cmd - a) / max(tau, dt)``
    clipped to ``j_max_mps3``; 0 means reach it in one step when the jerk limit
    allows (deadbeat)."""

    def __post_init__(self) -> None:
        self.validate()

    @property
    def d_break_m(self) -> float:
        """Resolved stage-break distance, m (``1.5 d_targ`` when ``d_break`` is None)."""
        return 1.5 * self.d_targ if self.d_break is None else float(self.d_break)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field whose value is out of range."""
        positive = ("m_v", "d_coord", "k_targ", "d_targ", "alpha", "v_max_mps", "a_max_mps2", "j_max_mps3")
        non_negative = (
            "c_coord",
            "c_targ",
            "k_far",
            "k_near",
            "gamma",
            "accel_time_constant_s",
            "d_repel_m",
            "k_repel",
            "c_repel",
        )
        for f in fields(self):
            name = f.name
            value = getattr(self, name)
            if name == "damper":
                if not isinstance(value, TargetDamper):
                    raise ValueError(f"damper: must be a TargetDamper (FULL or RADIAL), got {value!r}")
                continue
            if name == "neighbour_rule":
                if not isinstance(value, NeighbourRule):
                    raise ValueError(f"neighbour_rule: must be a NeighbourRule (NEAREST or ANGULAR), got {value!r}")
                continue
            if name == "d_break" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{name}: must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{name}: must be finite, got {value!r}")
            if name in positive and not value > 0:
                raise ValueError(f"{name}: must be > 0, got {value!r}")
            if name in non_negative and not value >= 0:
                raise ValueError(f"{name}: must be >= 0, got {value!r}")
            if name == "d_break" and not value > 0:
                raise ValueError(f"d_break: must be > 0 (or None for 1.5 d_targ), got {value!r}")

    def with_changes(self, **changes) -> CoordinatorParams:
        """A validated copy with some fields replaced."""
        return replace(self, **changes)


def d_near_m(d_targ_m: float, n_active: int) -> float:
    """Chord between neighbours of ``n_active`` masses uniform on a circle of radius
    ``d_targ_m``, m. SPEC §5, thesis eq. 4.4. 0 for n <= 1, ``2 d_targ`` for n = 2."""
    if n_active <= 1:
        return 0.0
    return d_targ_m * math.sqrt(2.0 * (1.0 - math.cos(2.0 * math.pi / n_active)))


def uniform_circle_xy_m(n: int, d_targ_m: float, target_xy_m=(0.0, 0.0), phase_rad: float = 0.0) -> np.ndarray:
    """(n, 2) world ENU positions uniform on the circle of radius ``d_targ_m`` about the target, m."""
    angles = phase_rad + 2.0 * np.pi * np.arange(n) / max(n, 1)
    return np.asarray(target_xy_m, float) + d_targ_m * np.stack([np.cos(angles), np.sin(angles)], axis=1)


def repulsion_watch_radius_m(params: CoordinatorParams) -> float:
    """Distance within which a pair's closing speed is governed, m: the zone plus the
    distance two masses closing at ``2 v_max`` need to stop at ``2 a_max``."""
    p = params
    a_brake = REPEL_BRAKE_DECEL_FRACTION * p.a_max_mps2
    return p.d_repel_m + (2.0 * p.v_max_mps) ** 2 / (2.0 * a_brake) if p.d_repel_m > 0 else 0.0
