"""Flight reports from the log alone (SPEC §6, §8).

Tracking errors, per vehicle, are **reference minus actual**, where the
reference is what the vehicle's own controller was tracking, as the vehicle
reported it (SPEC §6):

* attitude: ``ATTITUDE_TARGET.q`` (received) against ``ATTITUDE``;
* position: ``POSITION_TARGET_LOCAL_NED`` (received; samples whose
  ``type_mask`` ignores any position axis are skipped) against
  ``LOCAL_POSITION_NED``.

Both are converted to the thesis's frames before differencing: Euler
angles of the FLU body in world ENU (``phi, theta, psi``; roll unchanged,
pitch and yaw change sign/offset, SPEC §1) and positions in ENU
(``X`` east, ``Y`` north, ``Z`` up). The RMS values do not depend on the
frame (the conversion only flips signs and adds a constant to yaw).

Alignment: the actual signal is linearly interpolated at each reference
sample's ``time_boot_ms`` (angles unwrapped before interpolating, errors
wrapped to (-pi, pi]); reference samples outside the actual signal's time
span are dropped. If a vehicle's ``time_boot_ms`` runs backwards (a reboot)
the log time is used instead.

Window (the formation phase), per vehicle, on log time: from the first
valid position setpoint the vehicle echoed to the **landing start** — the
first of: its ``EXTENDED_SYS_STATE.landed_state`` turning LANDING (4), or a
coordinator-state stage whose name contains ``LAND`` or ``RTL`` — or the end
of the log. Within the window, samples while the vehicle reported ON_GROUND
(1) are excluded. Take-off is therefore included, as in the thesis's runs,
which start on the ground.

The numerical core (:mod:`gcs.tracking`; :func:`tracking_json`, :func:`merge_report`) is pure;
:func:`build_report` reads the file and writes
``report.md``, ``report.json`` and PNG figures.
"""

from __future__ import annotations

import itertools
import json
import math
import operator
import re
from array import array
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.recording.logread import counters_of, open_reader, scan_batches
from gcs.recording.recorder import COORDINATOR_TOPIC, RAW_TOPIC
from gcs.tracking import interp_at, rms, tracking_errors
from geoframes.frames import euler_from_quat_wxyz, euler_ned_to_enu, ned_to_enu

MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_LANDING = 4
ATTITUDE_TARGET_IGNORE_ATTITUDE = 128
POSITION_TARGET_IGNORE_POSITION = 0b111
_LANDING_STAGE = re.compile(r"LAND|RTL", re.IGNORECASE)

RMS_KEYS = ("phi", "theta", "psi", "x", "y", "z")

try:
    from orjson import loads as _loads
except ImportError:  # pragma: no cover
    _loads = json.loads


# ---------------------------------------------------------------- pure core
def in_window(log_t_ns: np.ndarray, start_ns: int, end_ns: int) -> np.ndarray:
    """Boolean mask of samples with ``start_ns <= t < end_ns``."""
    t = np.asarray(log_t_ns)
    return (t >= start_ns) & (t < end_ns)


def state_at(query_ns: np.ndarray, state_t_ns: np.ndarray, state: np.ndarray, default: int = 0) -> np.ndarray:
    """Zero-order hold: the latest ``state`` at or before each query time (``default`` before the first)."""
    q = np.asarray(query_ns)
    s = np.asarray(state)
    idx = np.searchsorted(np.asarray(state_t_ns), q, side="right") - 1
    out = np.full(q.shape, default, dtype=s.dtype if s.size else int)
    valid = idx >= 0
    out[valid] = s[idx[valid]]
    return out


# ------------------------------------------------------------ log extraction
@dataclass
class _Series:
    log_t: list | np.ndarray = field(default_factory=list)
    boot_ms: list | np.ndarray = field(default_factory=list)
    rows: list | np.ndarray = field(default_factory=list)

    def arrays(self, width: int):
        """``(log_t (k,) int ns, boot_ms (k,), rows (k, width))`` sorted by log time (stable)."""
        log_t = np.asarray(self.log_t, dtype=np.int64)
        order = np.argsort(log_t, kind="stable")
        rows = np.asarray(self.rows, dtype=float).reshape(-1, width)
        return log_t[order], np.asarray(self.boot_ms, dtype=float)[order], rows[order]


@dataclass
class VehicleLog:
    """Everything the report needs about one vehicle (lists filled while reading)."""

    sysid: int
    attitude: _Series = field(default_factory=_Series)  # actual phi, theta, psi (FLU/ENU)
    attitude_target: _Series = field(default_factory=_Series)  # reference phi, theta, psi
    position: _Series = field(default_factory=_Series)  # actual X, Y, Z (ENU, local origin)
    position_target: _Series = field(default_factory=_Series)  # reference X, Y, Z
    landed: _Series = field(default_factory=_Series)  # landed_state
    world_pose: _Series = field(default_factory=_Series)  # /vehicle<i>/pose position (world ENU)
    world_reference: _Series = field(default_factory=_Series)  # /vehicle<i>/reference position


_MAV_TOPIC = re.compile(
    r"^/mavlink/(\d+)/rx/(ATTITUDE|ATTITUDE_TARGET|LOCAL_POSITION_NED|"
    r"POSITION_TARGET_LOCAL_NED|EXTENDED_SYS_STATE)$"
)
_VEHICLE_TOPIC = re.compile(r"^/vehicle(\d+)/(pose|reference)$")


# What read_flight_log reads, one batch per kind and chunk (gcs.recording.logread.scan_batches ranks the
# channels by these): the vehicles' kinds (MAVLink messages, then the ground station's own channels),
# the coordinator's state, the formation records.
_MAV_KINDS = ("ATTITUDE", "ATTITUDE_TARGET", "LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "EXTENDED_SYS_STATE")
_VEHICLE_KINDS = (*_MAV_KINDS, "pose", "reference")
_COORD_RANK = len(_VEHICLE_KINDS)
_FORMATION_RANK = _COORD_RANK + 1
_SERIES_OF_KIND = {
    "ATTITUDE": "attitude",
    "ATTITUDE_TARGET": "attitude_target",
    "LOCAL_POSITION_NED": "position",
    "POSITION_TARGET_LOCAL_NED": "position_target",
    "EXTENDED_SYS_STATE": "landed",
    "pose": "world_pose",
    "reference": "world_reference",
}
_XYZ = operator.itemgetter("x", "y", "z")


def _loads_many(datas: list) -> list:
    """The JSON records ``datas`` decoded, in one parse of them as one array; a batch whose parse does not
    give one value per record is decoded record by record (which raises where a record is bad)."""
    if not datas:
        return []
    try:
        out = _loads(b"[" + b",".join(datas) + b"]")
    except ValueError:  # orjson's and json's decode errors
        out = None
    if type(out) is not list or len(out) != len(datas):
        out = [_loads(bytes(d)) for d in datas]
    return out


def _floats(values: list) -> np.ndarray:
    """``np.asarray(values, dtype=float)`` (None as NaN), through ``array`` when every value is a number
    (a sixth of NumPy's cost per item)."""
    try:
        return np.frombuffer(array("d", values), dtype=float)
    except TypeError:  # None (a NaN the recorder wrote as null) or another type: NumPy converts
        return np.asarray(values, dtype=float)


# A kind's row values: the fields of its records, or the landed state and the poses (see _Column.add).
_ROW_FIELDS = {
    "ATTITUDE": ("roll", "pitch", "yaw"),
    "LOCAL_POSITION_NED": ("x", "y", "z"),
    "POSITION_TARGET_LOCAL_NED": ("x", "y", "z"),
}


@dataclass
class _Column:
    """One kind's samples of every vehicle in file order: the vehicle (an index), log time, boot time and
    row values, gathered a batch at a time (plain lists of numbers: no object per sample)."""

    vehicle: list = field(default_factory=list)  # (k,) int arrays, one per batch
    log_t: list = field(default_factory=list)  # (k,) uint64 arrays
    boot_ms: list = field(default_factory=list)  # time_boot_ms values (NaN where absent)
    values: tuple[list, ...] = field(default_factory=lambda: ([], [], [], []))  # up to four per row, raw
    rows: list = field(default_factory=list)  # the landed states and the poses' (x, y, z), raw

    def add(self, kind: str, vehicle: np.ndarray, log_t: np.ndarray, ms: list) -> None:
        """Append one batch of decoded records of ``kind`` (raw MAVLink frames: :func:`_to_thesis_frames`
        converts); setpoints that ignore what the report compares are skipped."""
        if kind == "ATTITUDE_TARGET" or kind == "POSITION_TARGET_LOCAL_NED":
            ignore = ATTITUDE_TARGET_IGNORE_ATTITUDE if kind == "ATTITUDE_TARGET" else POSITION_TARGET_IGNORE_POSITION
            keep = [not int(m["type_mask"]) & ignore for m in ms]
            if not all(keep):
                mask = np.array(keep, dtype=bool)
                vehicle, log_t, ms = vehicle[mask], log_t[mask], list(itertools.compress(ms, keep))
        self.vehicle.append(vehicle)
        self.log_t.append(log_t)
        if kind == "EXTENDED_SYS_STATE":
            self.boot_ms += [np.nan] * len(ms)
            self.rows += [int(m["landed_state"]) for m in ms]
        elif kind == "pose" or kind == "reference":
            self.boot_ms += [np.nan] * len(ms)
            self.rows += [_XYZ(m["pose"]["position"]) for m in ms]
        else:
            self.boot_ms += [m.get("time_boot_ms", np.nan) for m in ms]
            values = self.values
            if kind == "ATTITUDE_TARGET":
                qs = [m["q"] for m in ms]
                for i in range(4):
                    values[i].extend([q[i] for q in qs])
            else:
                for i, name in enumerate(_ROW_FIELDS[kind]):
                    values[i].extend([m[name] for m in ms])

    def split(self, kind: str, n_vehicles: int):
        """Per vehicle index: ``(log_t (k,) int64, boot_ms (k,), rows)`` in file order, or None without
        samples; rows a float array ((k, 3), or (k, 4) for ATTITUDE_TARGET's quaternions) or, for the landed
        state and the ground station's poses, the list of raw values (the poses' truth value is what the
        figures test)."""
        out: list = [None] * n_vehicles
        if not self.vehicle:
            return out
        vehicle = np.concatenate(self.vehicle)
        order = np.argsort(vehicle, kind="stable")
        counts = np.bincount(vehicle, minlength=n_vehicles)
        log_t = np.concatenate(self.log_t).astype(np.int64)[order]
        boot = _floats(self.boot_ms)[order]
        if kind == "pose" or kind == "reference" or kind == "EXTENDED_SYS_STATE":
            rows: Any = [self.rows[i] for i in order.tolist()]
        else:
            width = 4 if kind == "ATTITUDE_TARGET" else 3
            rows = np.empty((len(vehicle), width))
            for i in range(width):
                rows[:, i] = _floats(self.values[i])
            rows = rows[order]
        at = 0
        for v, k in enumerate(counts.tolist()):
            if k:
                out[v] = (log_t[at : at + k], boot[at : at + k], rows[at : at + k])
            at += k
        return out


def _to_thesis_frames(vl: VehicleLog) -> None:
    """Convert the raw NED/FRD rows to ENU/FLU in place (SPEC §1), dropping unusable quaternions
    (the converted series hold arrays, the others lists: :meth:`_Series.arrays` reads both)."""
    att = np.asarray(vl.attitude.rows, dtype=float).reshape(-1, 3)
    vl.attitude.rows = np.stack(euler_ned_to_enu(att[:, 0], att[:, 1], att[:, 2]), axis=-1)
    q = np.asarray(vl.attitude_target.rows, dtype=float).reshape(-1, 4)
    norm = np.linalg.norm(q, axis=-1)
    ok = np.isfinite(norm) & (norm > 1e-6)
    s = vl.attitude_target
    s.log_t = np.asarray(s.log_t, dtype=np.int64)[ok]
    s.boot_ms = np.asarray(s.boot_ms, dtype=float)[ok]
    qn = q[ok] / norm[ok, None]
    s.rows = np.stack(euler_ned_to_enu(*euler_from_quat_wxyz(qn)), axis=-1).reshape(-1, 3)
    for series in (vl.position, vl.position_target):
        series.rows = ned_to_enu(np.asarray(series.rows, dtype=float).reshape(-1, 3))


@dataclass
class FlightLog:
    """What the report reads from a log, in one pass over its chunks (:func:`read_flight_log`)."""

    vehicles: dict[int, VehicleLog]
    stages: list[tuple[int, str]]
    """The coordinator's stages ``[(log_time_ns, stage)]`` in log-time order."""
    messages: dict[str, Any]
    """Message counts: ``logged_rx``, ``logged_tx``, ``raw``, ``log_start_ns``."""
    counters: dict[str, int]
    """The recorder's link counters (:func:`gcs.recording.logread.read_counters`)."""
    start_ns: int
    end_ns: int
    """First and last message's log time (0, 0 without statistics)."""
    formation_config: dict | None
    """``/formation/config`` (the last), ``/formation/check`` (every one, in log-time order) and
    ``/flight/outcome`` (the last); None / [] where the log has none."""
    formation_checks: list[dict]
    flight_outcome: dict | None


def read_flight_log(path: str | Path, vehicles: bool = True) -> FlightLog:
    """The log's vehicle series (with ``vehicles``; else none), coordinator stages, message counts,
    counters and formation records, from one open of the file and one pass over its chunks.

    Per chunk, the records the report reads are decoded a kind at a time (every vehicle's ATTITUDE in
    one JSON parse, and so on: :func:`gcs.recording.logread.scan_batches`) and their fields gathered
    per kind; each vehicle's series are split from them at the end, in file order, as record by record.
    The vehicles come in the order of their first record in the file."""
    from gcs.recording.recorder import FLIGHT_OUTCOME_TOPIC, FORMATION_CHECK_TOPIC, FORMATION_CONFIG_TOPIC

    formation_topics = (FORMATION_CONFIG_TOPIC, FORMATION_CHECK_TOPIC, FLIGHT_OUTCOME_TOPIC)
    stream, reader = open_reader(path)
    stages: list[tuple[int, str]] = []
    formation: list[tuple[int, str, dict]] = []
    sysids: list[int] = []  # vehicle index -> sysid
    index_of: dict[int, int] = {}
    columns = {kind: _Column() for kind in _VEHICLE_KINDS}
    with stream:
        summary = reader.get_summary()
        counters = counters_of(reader)
        stats = summary.statistics
        counts = stats.channel_message_counts if stats else {}
        logged = defaultdict(int)
        ranks: dict[int, int] = {}
        vehicle_of: dict[int, int] = {}  # channel id -> vehicle index
        topic_of: dict[int, str] = {}
        for cid, ch in summary.channels.items():
            d = ch.metadata.get("direction")
            if ch.topic.startswith("/mavlink/") and ch.topic != RAW_TOPIC and d in ("rx", "tx"):
                logged[d] += counts.get(cid, 0)
            sysid = None
            if ch.topic in formation_topics and ch.message_encoding == "json":
                ranks[cid] = _FORMATION_RANK
                topic_of[cid] = ch.topic
            elif not vehicles:
                continue
            elif (mm := _MAV_TOPIC.match(ch.topic)) is not None:
                ranks[cid] = _VEHICLE_KINDS.index(mm.group(2))
                sysid = int(ch.metadata.get("sysid", mm.group(1)))
            elif (mv := _VEHICLE_TOPIC.match(ch.topic)) is not None:
                ranks[cid] = _VEHICLE_KINDS.index(mv.group(2))
                sysid = int(ch.metadata.get("sysid", mv.group(1)))
            elif ch.topic == COORDINATOR_TOPIC:
                ranks[cid] = _COORD_RANK
            if sysid is not None:
                vehicle_of[cid] = index_of.setdefault(sysid, len(index_of))
        sysids = list(index_of)
        raw = sum(counts.get(cid, 0) for cid, ch in summary.channels.items() if ch.topic == RAW_TOPIC)
        vehicle_lookup = np.full(max(ranks, default=0) + 1, -1, dtype=np.int64)  # by channel id; -1: none
        vehicle_lookup[list(vehicle_of)] = list(vehicle_of.values())
        rank_lookup = np.zeros(len(vehicle_lookup), dtype=np.int64)
        rank_lookup[list(ranks)] = list(ranks.values())
        seen = np.zeros(len(sysids), dtype=bool)
        first_seen: list[int] = []  # vehicle indexes in the order of their first record
        for cids, times, offsets, datas in scan_batches(stream, summary, ranks, path):
            vehicle = vehicle_lookup[cids]
            new = vehicle >= 0
            new[new] = ~seen[vehicle[new]]
            if new.any():  # vehicles whose first record is in this chunk, in file order
                at = np.flatnonzero(new)
                arrivals = vehicle[at[np.argsort(offsets[at], kind="stable")]]
                _, first = np.unique(arrivals, return_index=True)
                first_seen += arrivals[np.sort(first)].tolist()
                seen[arrivals] = True
            rank = rank_lookup[cids]
            bounds = [0, *(np.flatnonzero(rank[1:] != rank[:-1]) + 1).tolist(), len(cids)]
            for a, b in zip(bounds[:-1], bounds[1:]):
                r = int(rank[a])
                ms = _loads_many(datas[a:b])
                if r == _FORMATION_RANK:
                    formation += zip(times[a:b].tolist(), [topic_of[c] for c in cids[a:b].tolist()], ms)
                elif r == _COORD_RANK:
                    stages += [(t, str(m.get("stage", ""))) for t, m in zip(times[a:b].tolist(), ms)]
                else:
                    kind = _VEHICLE_KINDS[r]
                    columns[kind].add(kind, vehicle[a:b], times[a:b], ms)
    series = {sysids[v]: VehicleLog(sysids[v]) for v in first_seen}
    for kind, column in columns.items():
        for v, found in enumerate(column.split(kind, len(sysids))):
            if found is not None:
                s = getattr(series[sysids[v]], _SERIES_OF_KIND[kind])
                s.log_t, s.boot_ms, s.rows = found
    stages.sort(key=lambda st: st[0])
    formation.sort(key=lambda rec: rec[0])  # stable: file order within one log time
    config = outcome = None
    checks = []
    for _, topic, m in formation:
        if topic == FORMATION_CHECK_TOPIC:
            checks.append(m)
        elif topic == FORMATION_CONFIG_TOPIC:
            config = m
        else:
            outcome = m
    for vl in series.values():
        _to_thesis_frames(vl)
    start, end = (stats.message_start_time, stats.message_end_time) if stats else (0, 0)
    msg_counts = {"logged_rx": logged["rx"], "logged_tx": logged["tx"], "raw": raw, "log_start_ns": start}
    return FlightLog(series, stages, msg_counts, counters, start, end, config, checks, outcome)


@dataclass(frozen=True)
class VehicleTracking:
    """Aligned reference/actual series of one vehicle within its window (times in s since log start)."""

    sysid: int
    window_ns: tuple[int, int]
    att_t_s: np.ndarray  # (m,)
    att_ref_rad: np.ndarray  # (m, 3) phi, theta, psi
    att_act_rad: np.ndarray  # (m, 3)
    pos_t_s: np.ndarray  # (k,)
    pos_ref_m: np.ndarray  # (k, 3) X east, Y north, Z up
    pos_act_m: np.ndarray  # (k, 3)

    def rms(self) -> dict[str, float]:
        """SPEC §6 RMS of reference minus actual: phi, theta, psi (rad), x, y, z (m)."""
        e_att = rms(tracking_errors(self.att_ref_rad, self.att_act_rad, angular=True))
        e_pos = rms(tracking_errors(self.pos_ref_m, self.pos_act_m))
        return dict(zip(RMS_KEYS, [float(v) for v in (*e_att, *e_pos)]))


def _window(vl: VehicleLog, stages: list[tuple[int, str]], end_of_log_ns: int) -> tuple[int, int] | None:
    t_sp, _, _ = vl.position_target.arrays(3)
    if len(t_sp) == 0:
        return None
    start = int(t_sp[0])
    end = end_of_log_ns + 1
    lt, _, ls = vl.landed.arrays(1)
    landing = lt[(ls[:, 0] == MAV_LANDED_STATE_LANDING) & (lt > start)]
    if len(landing):
        end = min(end, int(landing[0]))
    for t, stage in stages:
        if t > start and _LANDING_STAGE.search(stage):
            end = min(end, t)
            break
    return start, end


def _align(ref: _Series, act: _Series, window, landed: _Series, angular: bool, t0_ns: int):
    r_lt, r_boot, r_rows = ref.arrays(3)
    a_lt, a_boot, a_rows = act.arrays(3)
    keep = in_window(r_lt, *window)
    lt, ls = landed.arrays(1)[0], landed.arrays(1)[2][:, 0]
    if len(lt):
        keep &= state_at(r_lt, lt, ls, default=0) != MAV_LANDED_STATE_ON_GROUND
    r_lt, r_boot, r_rows = r_lt[keep], r_boot[keep], r_rows[keep]
    use_boot = (
        len(a_boot) > 1
        and np.all(np.isfinite(a_boot))
        and np.all(np.diff(a_boot) >= 0)
        and np.all(np.isfinite(r_boot))
        and (len(r_boot) < 2 or np.all(np.diff(r_boot) >= 0))
    )
    if use_boot:
        act_at = interp_at(r_boot, a_boot, a_rows, angular)
    else:
        act_at = interp_at(r_lt.astype(float), a_lt.astype(float), a_rows, angular)
    ok = ~np.isnan(act_at).any(axis=1)
    return (r_lt[ok] - t0_ns) * 1e-9, r_rows[ok], act_at[ok]


def vehicle_tracking(vl: VehicleLog, stages, end_of_log_ns: int, t0_ns: int) -> VehicleTracking | None:
    """Aligned series of one vehicle, or None without any valid position setpoint."""
    window = _window(vl, stages, end_of_log_ns)
    if window is None:
        return None
    at, aref, aact = _align(vl.attitude_target, vl.attitude, window, vl.landed, True, t0_ns)
    pt, pref, pact = _align(vl.position_target, vl.position, window, vl.landed, False, t0_ns)
    return VehicleTracking(vl.sysid, window, at, aref, aact, pt, pref, pact)


# ----------------------------------------------------------------- outputs
def _fmt(v: float) -> str:
    return "n/a" if not np.isfinite(v) else f"{v:.4f}"


def _markdown(
    log_path: Path,
    rows: dict[int, dict[str, float]],
    messages: dict,
    figures: list[str],
    samples: dict[int, tuple[int, int]],
) -> str:
    lines = [
        f"# Flight report: `{log_path.name}`",
        "",
        "RMS tracking errors, reference minus actual (SPEC §6; thesis Table 5.2 layout).",
        "Attitude in rad (FLU body in world ENU), position in m (X east, Y north, Z up).",
        "",
        "| Vehicle | e_phi | e_theta | e_psi | e_X | e_Y | e_Z |",
        "|---|---|---|---|---|---|---|",
    ]
    for sysid in sorted(rows):
        r = rows[sysid]
        lines.append(f"| {sysid} | " + " | ".join(_fmt(r[k]) for k in RMS_KEYS) + " |")
    lines += [
        "",
        "Window: from each vehicle's first echoed position setpoint to its landing start "
        "(EXTENDED_SYS_STATE LANDING or a LAND/RTL coordinator stage), excluding time on the ground.",
        "",
        "Samples (attitude, position): " + ", ".join(f"{s}: {a}, {p}" for s, (a, p) in sorted(samples.items()))
        if samples
        else "Samples: none",
        "",
        "## Messages",
        "",
        f"- received by the links: {messages['rx']}, sent: {messages['tx']} "
        f"({'link counters' if messages['source'] == 'link' else 'link counters unavailable: counted from the log'})",
        f"- logged: {messages['logged']} (rx {messages['logged_rx']}, tx {messages['logged_tx']}), "
        f"raw frames: {messages['raw']}",
        "",
    ]
    if figures:
        lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    return "\n".join(lines)


def merge_report(data: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    """``data`` (a report.json dict, changed in place and returned) with ``update`` merged in:
    ``vehicles.<sysid>`` entries are updated key by key, other top-level keys replaced."""
    vehicles = data.get("vehicles") if isinstance(data.get("vehicles"), dict) else {}
    for sysid, v in update["vehicles"].items():
        entry = vehicles.get(sysid) if isinstance(vehicles.get(sysid), dict) else {}
        entry.update(v)
        vehicles[sysid] = entry
    data["vehicles"] = vehicles
    data.update({k: v for k, v in update.items() if k != "vehicles"})
    return data


def _merge_json(path: Path, update: dict[str, Any]) -> dict[str, Any]:
    data: dict[str, Any] = {}
    if path.is_file():
        try:
            data = json.loads(path.read_text("utf-8"))
        except json.JSONDecodeError:
            data = {}
        if not isinstance(data, dict):
            data = {}
    return merge_report(data, update)


def tracking_json(tracks: dict[int, VehicleTracking], t0_ns: int, t_end_ns: int) -> dict[str, dict[str, Any]]:
    """report.json ``vehicles.<sysid>`` tracking fields of aligned series (pure):
    ``rms`` (SPEC §6, None where not finite), ``window_s`` (s since ``t0_ns``, the end
    capped at ``t_end_ns``) and ``samples`` (attitude, position counts)."""
    out: dict[str, dict[str, Any]] = {}
    for s in sorted(tracks):
        tr = tracks[s]
        out[str(s)] = {
            "rms": {k: (v if np.isfinite(v) else None) for k, v in tr.rms().items()},
            "window_s": [(tr.window_ns[0] - t0_ns) * 1e-9, (min(tr.window_ns[1], t_end_ns) - t0_ns) * 1e-9],
            "samples": {"attitude": len(tr.att_t_s), "position": len(tr.pos_t_s)},
        }
    return out


def formation_json(
    config: dict[str, Any] | None, checks: list[dict[str, Any]], outcome: dict[str, Any] | None
) -> dict[str, Any]:
    """report.json ``formation`` from the flight's records (pure): the convergence rule of
    :mod:`gcs.formation.convergence` replayed over the recorded checks with the recorded tolerances; the
    flight judged by the same rule on the same numbers and builds its section the same way
    (:func:`gcs.formation.convergence.formation_section`), so this equals what ``gcs run`` / ``gcs fly``
    concluded."""
    from gcs.formation.convergence import formation_section, replay

    separations = [c.get("min_separation_m") for c in checks] + [(outcome or {}).get("min_separation_m")]
    finite = [float(d) for d in separations if d is not None and math.isfinite(float(d))]
    verdict = replay(config, checks) if config is not None else None
    section = formation_section(config, verdict, outcome, min(finite) if finite else None)
    section["checks"] = len(checks)
    return section


def read_formation(path: str | Path) -> tuple[dict | None, list[dict], dict | None]:
    """The flight's formation records: ``/formation/config`` (the last), every ``/formation/check``
    in log order, ``/flight/outcome`` (the last); None / [] where the log has none."""
    log = read_flight_log(path, vehicles=False)
    return log.formation_config, log.formation_checks, log.flight_outcome


@dataclass(frozen=True)
class Report:
    """Result of :func:`build_report`."""

    rms: dict[int, dict[str, float]]
    messages: dict[str, Any]
    markdown_path: Path
    json_path: Path
    figures: list[Path]
    formation: dict[str, Any] | None = None
    """The formation section recomputed from the log (None: the log has no flight records)."""
    endings: dict[str, str] = field(default_factory=dict)
    """How each vehicle ended (sysid -> the ending's text), from the log."""


def build_report(log_path: str | Path, out_dir: str | Path, figures: bool = True) -> Report:
    """Compute the tracking errors of every vehicle in the log and write the report into ``out_dir``.

    Writes ``report.md``, ``report.json`` (merged into an existing one:
    ``vehicles.<sysid>.rms`` and ``messages`` are replaced, other fields kept)
    and, with ``figures``, PNGs. Raises UserError for unreadable logs.
    """
    log_path, out_dir = Path(log_path), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    log = read_flight_log(log_path)
    vehicles, stages, msg, counters = log.vehicles, log.stages, log.messages, log.counters
    t0, t_end = log.start_ns, log.end_ns
    tracks: dict[int, VehicleTracking] = {}
    for sysid, vl in vehicles.items():
        tr = vehicle_tracking(vl, stages, t_end, t0)
        if tr is not None:
            tracks[sysid] = tr
    rows = {s: tr.rms() for s, tr in tracks.items()}
    link_known = "link_rx" in counters and "link_tx" in counters
    messages = {
        "rx": counters["link_rx"] if link_known else msg["logged_rx"],
        "tx": counters["link_tx"] if link_known else msg["logged_tx"],
        "logged": msg["logged_rx"] + msg["logged_tx"],
        "logged_rx": msg["logged_rx"],
        "logged_tx": msg["logged_tx"],
        "raw": msg["raw"],
        "source": "link" if link_known else "log",
    }
    fig_paths: list[Path] = []
    if figures:
        from gcs.recording import figures as fig  # matplotlib only when asked

        fig_paths = fig.write_figures(out_dir, vehicles, tracks, t0)
    rel = [p.name for p in fig_paths]
    samples = {s: (len(tr.att_t_s), len(tr.pos_t_s)) for s, tr in tracks.items()}
    md_path = out_dir / "report.md"
    md_path.write_text(_markdown(log_path, rows, messages, rel, samples), "utf-8")
    json_path = out_dir / "report.json"
    config, checks, outcome = log.formation_config, log.formation_checks, log.flight_outcome
    vehicles_json = tracking_json(tracks, t0, t_end)
    for v in (outcome or {}).get("vehicles", []):
        vehicles_json.setdefault(str(v["sysid"]), {})["ending"] = v["ending"]
    update = {
        "vehicles": vehicles_json,
        "messages": messages,
        "log": str(log_path),
        "figures": rel,
    }
    if config is not None or outcome is not None:  # a log without the flight's records keeps what report.json had
        update["formation"] = formation_json(config, checks, outcome)
    if outcome is not None:
        update["completed"] = bool(outcome["completed"])
        update["stopped_by_user"] = bool(outcome.get("stopped_by_user", False))
    data = _merge_json(json_path, update)
    json_path.write_text(json.dumps(data, indent=2, allow_nan=False, default=_json_default) + "\n", "utf-8")
    endings = {str(v["sysid"]): v.get("ending_text") or v["ending"] for v in (outcome or {}).get("vehicles", [])}
    return Report(rows, messages, md_path, json_path, fig_paths, update.get("formation"), endings)


def _json_default(v):
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")
