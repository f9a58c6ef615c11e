"""Builders for the Foxglove-native channels (SPEC §8).

Pure functions from numpy state to plain dicts laid out exactly as the
official Foxglove JSON schemas (``foxglove_schemas/``) define them; they do
no I/O. Positions are world ENU metres, attitudes scalar-first ``wxyz``
quaternions body FLU -> world ENU (SPEC §1); Foxglove quaternions are
written as ``{x, y, z, w}``. Times are nanoseconds since the Unix epoch and
become ``{sec, nsec}``.

Frames: ``world`` (ENU, origin at the mission origin) and ``vehicle<sysid>``
(FLU body of the vehicle with that MAVLink system id).

The dicts returned share their constant parts between calls (the palette's colours, the
formation circle): treat them as read-only (they are meant to be JSON-encoded).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from enum import IntEnum
from typing import Any

import numpy as np

WORLD_FRAME = "world"
FORMATION_FRAME = "formation"  # at the vehicles' centroid, axes of world: the 3-D panel follows it

_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_ZERO_DURATION = {"sec": 0, "nsec": 0}


class LogLevel(IntEnum):
    """foxglove.LogLevel."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


class LineType(IntEnum):
    """foxglove.LineType."""

    LINE_STRIP = 0
    LINE_LOOP = 1
    LINE_LIST = 2


# foxglove.PositionCovarianceType
COVARIANCE_UNKNOWN = 0
COVARIANCE_DIAGONAL_KNOWN = 2

# Colours (r, g, b, a) of the scene.
VEHICLE_COLOR = (0.10, 0.45, 0.90, 1.0)
VIRTUAL_MASS_COLOR = (1.00, 0.60, 0.05, 0.8)
SPRING_COLOR = (0.55, 0.55, 0.55, 0.9)
TARGET_COLOR = (0.85, 0.10, 0.10, 1.0)
CIRCLE_COLOR = (0.15, 0.70, 0.25, 0.9)


def vehicle_frame(sysid: int) -> str:
    """Frame id of a vehicle's body: ``vehicle<sysid>``."""
    return f"vehicle{int(sysid)}"


def vehicle_topic(sysid: int, leaf: str) -> str:
    """``/vehicle<sysid>/<leaf>`` (leaf: ``pose``, ``reference``, ``location``)."""
    return f"/vehicle{int(sysid)}/{leaf}"


def time_dict(time_ns: int) -> dict[str, int]:
    """Nanoseconds since the epoch -> foxglove ``{sec, nsec}``."""
    sec, nsec = divmod(int(time_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _vec3(v) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(q_wxyz) -> dict[str, float]:
    return {"x": float(q_wxyz[1]), "y": float(q_wxyz[2]), "z": float(q_wxyz[3]), "w": float(q_wxyz[0])}


def _color(rgba) -> dict[str, float]:
    # The palette's constants (tuples): one shared dict each (never mutated); anything else built anew.
    return _color_of(rgba) if type(rgba) is tuple else _color_of.__wrapped__(rgba)


@functools.lru_cache(maxsize=64)
def _color_of(rgba) -> dict[str, float]:
    return {"r": float(rgba[0]), "g": float(rgba[1]), "b": float(rgba[2]), "a": float(rgba[3])}


def _pose(pos_m, quat_wxyz=None) -> dict[str, Any]:
    return {"position": _vec3(pos_m), "orientation": _IDENTITY if quat_wxyz is None else _quat(quat_wxyz)}


def frame_transforms(
    time_ns: int, sysids: Sequence[int], pos_enu_m: np.ndarray, quat_wxyz: np.ndarray, formation_frame: bool = True
) -> dict[str, Any]:
    """foxglove.FrameTransforms ``world -> vehicle<sysid>`` for every vehicle.

    ``pos_enu_m`` (n, 3) world ENU, m; ``quat_wxyz`` (n, 4) body FLU -> world ENU.
    With ``formation_frame``, also ``world -> formation`` at the centroid of
    the vehicles (identity rotation), which the shipped layout follows.
    """
    stamp = time_dict(time_ns)
    pos_arr = np.asarray(pos_enu_m, dtype=float).reshape(-1, 3)
    pos = pos_arr.tolist()  # rows of Python floats: indexing NumPy scalars costs more than the rest
    quat = np.asarray(quat_wxyz, dtype=float).reshape(-1, 4).tolist()
    extra = []
    if formation_frame and pos:
        extra.append(
            {
                "timestamp": stamp,
                "parent_frame_id": WORLD_FRAME,
                "child_frame_id": FORMATION_FRAME,
                "translation": _vec3(pos_arr.mean(axis=0).tolist()),
                "rotation": _IDENTITY,
            }
        )
    return {
        "transforms": extra
        + [
            {
                "timestamp": stamp,
                "parent_frame_id": WORLD_FRAME,
                "child_frame_id": vehicle_frame(sysid),
                "translation": _vec3(pos[i]),
                "rotation": _quat(quat[i]),
            }
            for i, sysid in enumerate(sysids)
        ]
    }


def pose_in_frame(time_ns: int, pos_enu_m, quat_wxyz, frame_id: str = WORLD_FRAME) -> dict[str, Any]:
    """foxglove.PoseInFrame. ``pos_enu_m`` (3,) m; ``quat_wxyz`` (4,)."""
    return {"timestamp": time_dict(time_ns), "frame_id": frame_id, "pose": _pose(pos_enu_m, quat_wxyz)}


def location_fix(
    time_ns: int,
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    sysid: int,
    horizontal_sigma_m: float | None = None,
    vertical_sigma_m: float | None = None,
    color_rgba=VEHICLE_COLOR,
) -> dict[str, Any]:
    """foxglove.LocationFix for the Map panel (WGS-84 degrees, altitude m)."""
    if horizontal_sigma_m is None or vertical_sigma_m is None:
        covariance = [0.0] * 9
        cov_type = COVARIANCE_UNKNOWN
    else:
        h2, v2 = float(horizontal_sigma_m) ** 2, float(vertical_sigma_m) ** 2
        covariance = [h2, 0.0, 0.0, 0.0, h2, 0.0, 0.0, 0.0, v2]
        cov_type = COVARIANCE_DIAGONAL_KNOWN
    return {
        "timestamp": time_dict(time_ns),
        "frame_id": vehicle_frame(sysid),
        "latitude": float(lat_deg),
        "longitude": float(lon_deg),
        "altitude": float(alt_m),
        "position_covariance": covariance,
        "position_covariance_type": cov_type,
        "color": _color(color_rgba),
    }


def log_entry(time_ns: int, level: LogLevel, message: str, name: str, file: str = "", line: int = 0) -> dict[str, Any]:
    """foxglove.Log (``name``: e.g. ``vehicle1`` for STATUSTEXT, ``gcs`` for events)."""
    return {
        "timestamp": time_dict(time_ns),
        "level": int(level),
        "message": str(message),
        "name": str(name),
        "file": str(file),
        "line": int(line),
    }


def mav_severity_to_log_level(severity: int) -> LogLevel:
    """MAV_SEVERITY (0 EMERGENCY .. 7 DEBUG) -> foxglove.LogLevel."""
    if severity <= 2:  # EMERGENCY, ALERT, CRITICAL
        return LogLevel.FATAL
    if severity == 3:
        return LogLevel.ERROR
    if severity == 4:
        return LogLevel.WARNING
    if severity <= 6:  # NOTICE, INFO
        return LogLevel.INFO
    return LogLevel.DEBUG


def _entity(time_ns: int, entity_id: str, frame_id: str = WORLD_FRAME, **primitives) -> dict[str, Any]:
    entity = {
        "timestamp": time_dict(time_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": _ZERO_DURATION,
        "frame_locked": False,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": [],
        "triangles": [],
        "texts": [],
        "models": [],
    }
    entity.update(primitives)
    return entity


def _sphere(pos_m, diameter_m: float, rgba) -> dict[str, Any]:
    d = float(diameter_m)
    return {"pose": _pose(pos_m), "size": {"x": d, "y": d, "z": d}, "color": _color(rgba)}


def _text(pos_m, text: str, rgba=(1.0, 1.0, 1.0, 1.0)) -> dict[str, Any]:
    return {
        "pose": _pose(pos_m),
        "billboard": True,
        "font_size": 14.0,
        "scale_invariant": True,
        "color": _color(rgba),
        "text": text,
    }


def _line(points_m: np.ndarray, line_type: LineType, thickness: float, rgba) -> dict[str, Any]:
    return {
        "type": int(line_type),
        "pose": _pose((0.0, 0.0, 0.0)),
        "thickness": float(thickness),
        "scale_invariant": True,
        "points": [{"x": x, "y": y, "z": z} for x, y, z in np.asarray(points_m, dtype=float).reshape(-1, 3).tolist()],
        "color": _color(rgba),
        "colors": [],
        "indices": [],
    }


@functools.lru_cache(maxsize=16)
def _circle_line(center: tuple[float, float, float], radius_m: float, segments: int) -> dict[str, Any]:
    """The formation circle's line loop (the same every call of a flight: built once; never mutated)."""
    a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    pts = np.stack(
        [center[0] + radius_m * np.cos(a), center[1] + radius_m * np.sin(a), np.full_like(a, center[2])], axis=-1
    )
    return _line(pts, LineType.LINE_LOOP, 2.0, CIRCLE_COLOR)


def scene_update(
    time_ns: int,
    sysids: Sequence[int],
    pos_enu_m: np.ndarray,
    quat_wxyz: np.ndarray,
    *,
    virtual_mass_enu_m: np.ndarray | None = None,
    springs: Sequence[tuple[int, int]] = (),
    target_enu_m=None,
    circle_center_enu_m=None,
    circle_radius_m: float | None = None,
    vehicle_size_m: float = 0.6,
    circle_segments: int = 72,
) -> dict[str, Any]:
    """foxglove.SceneUpdate of the formation.

    ``pos_enu_m`` (n, 3), ``quat_wxyz`` (n, 4): vehicles, drawn as a flat box
    with a forward arrow in each vehicle's body frame placed in ``world``.
    ``virtual_mass_enu_m`` (n, 3): virtual masses, drawn as spheres.
    ``springs``: index pairs ``(i, j)`` into the vehicle axis; each is a line
    from vehicle i to vehicle j. ``target_enu_m`` (3,): the target point.
    ``circle_center_enu_m`` (3,) and ``circle_radius_m``: the formation
    circle, a horizontal line loop.
    """
    pos_arr = np.asarray(pos_enu_m, dtype=float).reshape(-1, 3)
    pos = pos_arr.tolist()  # rows of Python floats (indexing NumPy scalars costs more than the rest)
    quat = np.asarray(quat_wxyz, dtype=float).reshape(-1, 4).tolist()
    size = float(vehicle_size_m)
    cube_size = {"x": size, "y": size, "z": 0.1 * size}
    entities = []
    for i, sysid in enumerate(sysids):
        body = _pose(pos[i], quat[i])
        x, y, z = pos[i]
        entities.append(
            _entity(
                time_ns,
                f"vehicle{int(sysid)}",
                cubes=[{"pose": body, "size": cube_size, "color": _color(VEHICLE_COLOR)}],
                arrows=[
                    {
                        "pose": body,
                        "shaft_length": 0.5 * size,
                        "shaft_diameter": 0.05 * size,
                        "head_length": 0.2 * size,
                        "head_diameter": 0.12 * size,
                        "color": _color(VEHICLE_COLOR),
                    }
                ],
                texts=[_text((x, y, z + 0.5 * size), f"{int(sysid)}")],
            )
        )
    if virtual_mass_enu_m is not None:
        vm = np.asarray(virtual_mass_enu_m, dtype=float).reshape(-1, 3).tolist()
        entities.append(
            _entity(
                time_ns,
                "virtual_masses",
                spheres=[_sphere(p, 0.3 * size, VIRTUAL_MASS_COLOR) for p in vm],
            )
        )
    if springs:
        seg = pos_arr[np.asarray(springs, dtype=int).reshape(-1)]  # (i, j) pairs -> 2 points each
        entities.append(_entity(time_ns, "springs", lines=[_line(seg, LineType.LINE_LIST, 2.0, SPRING_COLOR)]))
    if target_enu_m is not None:
        tx, ty, tz = np.asarray(target_enu_m, dtype=float).reshape(3).tolist()
        entities.append(
            _entity(
                time_ns,
                "target",
                spheres=[_sphere((tx, ty, tz), 0.4, TARGET_COLOR)],
                texts=[_text((tx, ty, tz + 0.4), "T")],
            )
        )
    if circle_center_enu_m is not None and circle_radius_m is not None:
        center = tuple(np.asarray(circle_center_enu_m, dtype=float).reshape(3).tolist())
        entities.append(
            _entity(
                time_ns, "formation_circle", lines=[_circle_line(center, float(circle_radius_m), int(circle_segments))]
            )
        )
    return {"deletions": [], "entities": entities}


def coordinator_state(
    time_ns: int, stage: str, k_coord: float | None, sysids: Sequence[int], d_c_m: np.ndarray
) -> dict[str, Any]:
    """formation_sitl.CoordinatorState: stage, ``k_coord`` and ``d_c`` (n,) m per vehicle."""
    d = np.asarray(d_c_m, dtype=float).reshape(-1)
    finite = d[np.isfinite(d)]
    return {
        "timestamp": time_dict(time_ns),
        "stage": str(stage),
        "k_coord": None if k_coord is None or not np.isfinite(k_coord) else float(k_coord),
        "vehicles": [
            {"sysid": int(s), "d_c_m": float(d[i]) if np.isfinite(d[i]) else None} for i, s in enumerate(sysids)
        ],
        "max_d_c_m": float(finite.max()) if finite.size else None,
    }
