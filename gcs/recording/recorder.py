"""The flight recorder: one MCAP file per ground-station run (SPEC §8).

This is an edge module: it owns a file and accepts MAVLink frames (``mavwire.WireFrame``,
or pymavlink message objects). Everything is written as JSON (message encoding ``json``, schema
encoding ``jsonschema``) into zstd-compressed, indexed chunks, and the file
ends with a summary (schemas, channels, statistics, chunk indexes).

Time: every record carries ``log_time`` (= ``publish_time``) in
nanoseconds since the Unix epoch. Callers pass it explicitly, or the
injected ``time_ns`` clock (default :func:`time.time_ns`) supplies it.

Crash safety: the chunk in progress lives in memory. It is closed, written
and handed to the operating system (``flush``, no ``fsync``) whenever
``flush_interval_s`` has passed on the injected monotonic clock — checked on
every write and, with ``background_flush=True``, by a daemon thread that
polls every ``flush_interval_s / 2``. A process killed with SIGKILL
therefore loses at most ``1.5 * flush_interval_s`` of messages (0.75 s with
the default 0.5 s); ``gcs recover`` turns such a file into a complete one.
The chunks are written by :class:`gcs.recording.mcap_writer.McapWriter`
(explicit chunk boundaries, about twice as fast as ``mcap.writer.Writer``).

Thread safety: all public methods may be called from any thread; writes
are serialised by one lock.
"""

from __future__ import annotations

import binascii
import contextlib
import json
import logging
import math
import operator
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

try:  # optional: ~5x faster JSON, and it writes NaN/inf as null (what MAVLink channels want)
    import orjson
except ImportError:  # pragma: no cover - exercised only without orjson
    orjson = None

from gcs.link.messages import Direction
from gcs.recording import foxglove as fx
from gcs.recording.mcap_writer import McapWriter
from gcs.recording.schemas import (
    ATTITUDE_ERROR_SCHEMA,
    ATTITUDE_ERROR_SCHEMA_NAME,
    COORDINATOR_STATE_SCHEMA,
    COORDINATOR_STATE_SCHEMA_NAME,
    FLIGHT_OUTCOME_SCHEMA,
    FLIGHT_OUTCOME_SCHEMA_NAME,
    FORMATION_CHECK_SCHEMA,
    FORMATION_CHECK_SCHEMA_NAME,
    FORMATION_CONFIG_SCHEMA,
    FORMATION_CONFIG_SCHEMA_NAME,
    JSON_MESSAGE_ENCODING,
    JSON_SCHEMA_ENCODING,
    MAVLINK_RAW_SCHEMA,
    MAVLINK_RAW_SCHEMA_NAME,
    POSITION_ERROR_SCHEMA,
    POSITION_ERROR_SCHEMA_NAME,
    WALL_CLOCK_SCHEMA,
    WALL_CLOCK_SCHEMA_NAME,
    FoxgloveSchema,
    foxglove_json_schema,
    mavlink_json_schema_bytes,
    mavlink_schema_name,
)
from gcs.tracking import TRACKED_MESSAGES, LiveTrackingErrors
from mavwire import WireFrame

if TYPE_CHECKING:
    from gcs.recording.live import LiveView

_log = logging.getLogger(__name__)

RAW_TOPIC = "/mavlink/raw"
TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"
LOG_TOPIC = "/log"
COORDINATOR_TOPIC = "/coordinator/state"
FORMATION_CONFIG_TOPIC = "/formation/config"
FORMATION_CHECK_TOPIC = "/formation/check"
FLIGHT_OUTCOME_TOPIC = "/flight/outcome"
WALL_CLOCK_TOPIC = "/clock/wall"
# Metadata record written at close with the counters (strings, as MCAP requires).
COUNTERS_METADATA_NAME = "formation_sitl.counters"
RUN_METADATA_NAME = "formation_sitl.run"
PROFILE = ""  # no ROS profile: plain JSON channels


def tracking_error_topic(sysid: int, kind: str) -> str:
    """``/vehicle<sysid>/tracking_error/<attitude|position>``."""
    return f"/vehicle{int(sysid)}/tracking_error/{kind}"


def mavlink_topic(vehicle_sysid: int, direction: Direction, msg_name: str) -> str:
    """``/mavlink/<sysid>/<rx|tx>/<MSGNAME>`` (SPEC §8)."""
    return f"/mavlink/{int(vehicle_sysid)}/{direction.value}/{msg_name}"


@dataclass(frozen=True)
class LinkCounts:
    """Messages the links themselves saw (counted by the transport, not the recorder)."""

    rx: int
    """MAVLink messages received by the ground station on all links."""
    tx: int
    """MAVLink messages sent by the ground station on all links."""


@dataclass(frozen=True)
class RecorderCounts:
    """What the recorder has written so far."""

    rx: int
    """MAVLink messages received (decoded channel written)."""
    tx: int
    """MAVLink messages sent (decoded channel written)."""
    raw: int
    """Frames written to ``/mavlink/raw`` (rx + tx minus messages without bytes)."""
    raw_missing: int
    """MAVLink messages recorded without their bytes (never packed)."""
    undecoded: int
    """Frames pymavlink could not decode (BAD_DATA / unknown id): raw only."""
    other: int
    """Messages on the non-MAVLink channels (Foxglove, coordinator, custom)."""
    rejected: int
    """Non-MAVLink messages refused because they held NaN/inf where JSON has none."""
    per_vehicle: Mapping[tuple[int, str], int] = field(default_factory=dict)
    """Recorded MAVLink messages per (vehicle sysid, ``"rx"|"tx"``)."""

    @property
    def logged(self) -> int:
        """All MAVLink messages in the log (rx + tx + undecoded)."""
        return self.rx + self.tx + self.undecoded


class _NonFinite(ValueError):
    pass


_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=True)


def _sanitize(value: Any, nan_to_null: bool) -> Any:
    """JSON-safe copy: NaN/inf -> None (or raise), bytes -> text, numpy -> Python."""
    if isinstance(value, float):
        if math.isfinite(value):
            return float(value)  # float subclasses (numpy.float64) -> float
        if nan_to_null:
            return None
        raise _NonFinite(value)
    if isinstance(value, str):
        return value.encode("utf-8", errors="replace").decode("utf-8")  # lone surrogates -> '?'
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, (bytes, bytearray)):
        return value.split(b"\x00", 1)[0].decode("utf-8", errors="replace")
    if isinstance(value, np.generic):
        return _sanitize(value.item(), nan_to_null)
    if isinstance(value, np.ndarray):
        return [_sanitize(v, nan_to_null) for v in value.tolist()]
    if isinstance(value, Mapping):
        return {str(k): _sanitize(v, nan_to_null) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_sanitize(v, nan_to_null) for v in value]
    raise TypeError(f"cannot encode {type(value).__name__} as JSON")


def json_safe(value: Any) -> Any:
    """``value`` as a JSON channel of the log holds it: NaN and inf as null, NumPy values as Python ones."""
    return _sanitize(value, True)


def _encode_json(obj: Any, nan_to_null: bool) -> bytes:
    """Compact JSON; NaN/inf become null (``nan_to_null``) or raise :class:`_NonFinite`."""
    try:
        text = _JSON.encode(obj)
    except TypeError:
        return _JSON.encode(_sanitize(obj, nan_to_null)).encode()
    # Fast path: a NaN/inf literal can only appear as these tokens (a string
    # containing them merely sends us down the exact path).
    if "NaN" in text or "Infinity" in text:
        text = _JSON.encode(_sanitize(obj, nan_to_null))
    return text.encode()


def _encode_json_strict(obj: Any) -> bytes:
    """Compact JSON that refuses NaN/inf (:class:`_NonFinite`); orjson first, the exact path if in doubt.

    orjson writes NaN/inf as ``null``, so output holding ``null`` (a NaN, or a genuine None) is
    re-encoded the exact way, which tells the two apart.
    """
    if orjson is not None:
        try:
            data = orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)
        except TypeError:
            data = None
        if data is not None and b"null" not in data:
            return data
    return _encode_json(obj, False)


def _raw_json(frame: bytes, direction: str, vehicle_sysid: int) -> bytes:
    """The ``/mavlink/raw`` record of one frame; header fields read from the frame itself."""
    if frame[0] == 0xFD and len(frame) >= 10:  # MAVLink 2
        seq, sysid, compid = frame[4], frame[5], frame[6]
        msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    elif len(frame) >= 6:  # MAVLink 1 (0xFE)
        seq, sysid, compid, msgid = frame[2], frame[3], frame[4], frame[5]
    else:
        seq = sysid = compid = msgid = 0
    return (
        f'{{"sysid":{sysid},"compid":{compid},"msgid":{msgid},"seq":{seq},'
        f'"direction":"{direction}","vehicle":{vehicle_sysid},'
        f'"data_base64":"{binascii.b2a_base64(frame, newline=False).decode("ascii")}"}}'
    ).encode()


def _raw_template(sysid: int, compid: int, msgid: int, direction: str, vehicle_sysid: int) -> tuple[bytes, bytes]:
    """The ``/mavlink/raw`` record of a frame with these header ids, in two parts: the record is
    ``head + seq + middle + base64 of the frame + '"}'`` (the bytes :func:`_raw_json` writes)."""
    return (
        f'{{"sysid":{sysid},"compid":{compid},"msgid":{msgid},"seq":'.encode(),
        f',"direction":"{direction}","vehicle":{vehicle_sysid},"data_base64":"'.encode(),
    )


_SEQ_TEXT = tuple(str(i).encode() for i in range(256))
"""A frame's sequence number as JSON text, by value."""


def frame_datas_py(
    items: Sequence[tuple[int, Any]],
    by_vehicle: Mapping[int, Mapping[bytes, tuple]],
    raw_cid: int,
    dumps: Callable[[Any], bytes],
    fallback: Callable[[Any], bytes],
) -> tuple[list[int], list[bytes], list, bool] | None:
    """The records of a datagram's frames (:meth:`FlightRecorder._record_frames`), or None if a
    channel entry is missing.

    ``items``: ``(vehicle_sysid, frame)`` pairs, each frame with ``.data`` (its bytes) and
    ``.fields`` (its decoded fields). ``by_vehicle[vehicle_sysid][frame.data[5:10]]`` (keyed by
    the header's sysid, compid and msgid) is the frame's channel entry: ``(decoded channel id, raw
    record head, raw record middle, message name, tracked?)``. On a missing entry nothing changes
    and None is returned: the caller adds the entries and calls again.

    Returns ``(channel ids, datas, tracked, single)``: per frame its decoded JSON (``dumps(fields)``,
    or ``fallback(fields)`` when ``dumps`` raises TypeError) on its channel, then its
    ``/mavlink/raw`` record (head + seq + middle + base64 of the frame + ``"}``, see
    :func:`_raw_template`) on ``raw_cid``; ``tracked`` is the flat list ``[sysid, name, fields, ...]``
    of the frames whose entry is tracked; ``single`` whether the frames are all one vehicle's.

    The reference of :func:`frame_datas`, which is this function compiled (``_framerecords.c``)
    unless the package was installed without its C extension.
    """
    b2a = binascii.b2a_base64
    join = b"".join
    seq_text = _SEQ_TEXT
    cids: list[int] = []
    datas: list[bytes] = []
    tracked: list = []
    last_sysid = per = None
    vehicles = 0
    for vehicle_sysid, frame in items:
        if vehicle_sysid != last_sysid:  # a datagram's frames are usually one vehicle's
            per = by_vehicle.get(vehicle_sysid)
            if per is None:
                return None
            last_sysid = vehicle_sysid
            vehicles += 1
        data = frame.data
        entry = per.get(data[5:10])
        if entry is None:
            return None
        cid, raw_head, raw_mid, name, is_tracked = entry
        fields = frame.fields
        try:
            decoded = dumps(fields)
        except TypeError:  # bytes, numpy scalars, bad text: take the exact path
            decoded = fallback(fields)
        cids += (cid, raw_cid)
        datas += (decoded, join((raw_head, seq_text[data[4]], raw_mid, b2a(data, newline=False), b'"}')))
        if is_tracked:
            tracked += (vehicle_sysid, name, fields)
    return cids, datas, tracked, vehicles <= 1


try:
    from gcs.recording._framerecords import frame_datas
except ImportError:  # pragma: no cover - installed without the C extension
    frame_datas = frame_datas_py


_TRACKING_KEYS = {"attitude": ("phi", "theta", "psi"), "position": ("x", "y", "z")}
_TRACKING_SCHEMAS = {
    "attitude": (ATTITUDE_ERROR_SCHEMA_NAME, ATTITUDE_ERROR_SCHEMA),
    "position": (POSITION_ERROR_SCHEMA_NAME, POSITION_ERROR_SCHEMA),
}


def _log_timestamp(t_ns: int) -> dict[str, int]:
    """The ``timestamp`` field of a record logged at ``t_ns`` (ns since the Unix epoch): ``{sec, nsec}``."""
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _derived_json(
    timestamp: Mapping[str, int], time_boot_ms: int, values: tuple[float, float, float], keys: tuple[str, str, str]
) -> bytes:
    """A tracking-error record: ``{timestamp, time_boot_ms, <keys>}``, non-finite values as null.

    ``timestamp``: :func:`_log_timestamp` of its log time (one dict for the records of a datagram).
    """
    a, b, c = values
    k1, k2, k3 = keys
    payload = {"timestamp": timestamp, "time_boot_ms": int(time_boot_ms), k1: float(a), k2: float(b), k3: float(c)}
    if orjson is not None:  # writes NaN/inf as null
        return orjson.dumps(payload)
    for k in keys:
        if not math.isfinite(payload[k]):
            payload[k] = None
    return _encode_json(payload, True)


def _fields_json(fields: Mapping[str, Any]) -> bytes:
    """A decoded fields dict as compact JSON, NaN/inf -> null."""
    if orjson is None:
        return _encode_json(fields, True)
    try:
        return orjson.dumps(fields)
    except TypeError:  # bytes, numpy scalars, bad text: take the exact path
        return orjson.dumps(_sanitize(fields, True))


class _MavlinkEncoder:
    """Per message class: the decoded fields as compact JSON, NaN/inf -> null."""

    __slots__ = ("names", "getter")

    def __init__(self, cls: type):
        self.names = tuple(cls.fieldnames)
        getter = operator.attrgetter(*self.names)
        self.getter = getter if len(self.names) > 1 else (lambda m: (getter(m),))

    def __call__(self, msg) -> bytes:
        return _fields_json(dict(zip(self.names, self.getter(msg))))


class FlightRecorder:
    """Writes one MCAP flight log. Use as a context manager or call :meth:`close`.

    ``path``: the file to create (overwritten). ``time_ns``: wall clock for
    ``log_time`` when a call passes none (ns since the Unix epoch).
    ``monotonic_s``: clock for the flush timer. ``flush_interval_s``: the
    longest a written message stays in memory (see the module docstring).
    ``metadata``: strings stored in a ``formation_sitl.run`` metadata record.
    ``tracking_error_channels``: also derive, from each vehicle's received
    ATTITUDE / LOCAL_POSITION_NED and the latest ATTITUDE_TARGET /
    POSITION_TARGET_LOCAL_NED, the live tracking errors on
    ``/vehicle<sysid>/tracking_error/{attitude,position}`` (for Foxglove plots).
    ``live``: a :class:`gcs.recording.live.LiveView` (owned by the caller)
    that also receives every non-MAVLink message, and the decoded MAVLink
    ones if it was created with ``mavlink=True``.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        time_ns: Callable[[], int] = time.time_ns,
        monotonic_s: Callable[[], float] = time.monotonic,
        flush_interval_s: float = 0.5,
        chunk_size_bytes: int = 1 << 20,
        background_flush: bool = True,
        metadata: Mapping[str, str] | None = None,
        tracking_error_channels: bool = True,
        live: LiveView | None = None,
    ):
        if not flush_interval_s > 0.0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        self.path = Path(path)
        self._time_ns = time_ns
        self._monotonic_s = monotonic_s
        self._flush_interval_s = float(flush_interval_s)
        self._stream = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = McapWriter(self._stream, chunk_size=chunk_size_bytes)
        self._writer.start(profile=PROFILE, library="formation-sitl gcs.recording")
        self._lock = threading.Lock()
        self._batch: list | None = None  # record_mavlink calls deferred by batched() (on _batch_thread)
        self._batch_thread: int | None = None
        self._closed = False
        self._schemas: dict[str, int] = {}
        self._schema_data: dict[str, bytes] = {}
        self._live = live
        self._topics: dict[str, int] = {}
        self._mav_channels: dict[tuple[int, str, str], int] = {}  # (sysid, "rx"|"tx", MSGNAME)
        self._encoders: dict[type, _MavlinkEncoder] = {}
        # Per direction and vehicle: frame header ids (sysid, compid, msgid bytes) -> _frame_entry's tuple.
        self._frame_channels: dict[str, dict[int, dict[bytes, tuple]]] = {"rx": {}, "tx": {}}
        # (sysid, "attitude"|"position") -> (topic, schema name, channel id, the record's error keys)
        self._tracking_channels: dict[tuple[int, str], tuple[str, str, int, tuple[str, str, str]]] = {}
        self._seq = 0
        self._n = Counter()
        self._per_vehicle: Counter = Counter()
        self._last_flush_s = monotonic_s()
        self._track_errors = bool(tracking_error_channels)
        self._tracking = LiveTrackingErrors()
        self._raw_channel = self._channel(RAW_TOPIC, MAVLINK_RAW_SCHEMA_NAME, MAVLINK_RAW_SCHEMA)
        if metadata:
            self._writer.add_metadata(RUN_METADATA_NAME, {str(k): str(v) for k, v in metadata.items()})
        self._stop = threading.Event()
        self._thread = None
        if background_flush:
            self._thread = threading.Thread(target=self._flush_loop, name="mcap-flush", daemon=True)
            self._thread.start()

    # ----------------------------------------------------------------- registry
    def _schema(self, name: str, schema: Mapping[str, Any] | bytes) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            data = schema if isinstance(schema, bytes) else json.dumps(schema, separators=(",", ":")).encode()
            sid = self._writer.register_schema(name=name, encoding=JSON_SCHEMA_ENCODING, data=data)
            self._schemas[name] = sid
            self._schema_data[name] = data
        return sid

    def _channel(
        self, topic: str, schema_name: str, schema: Mapping[str, Any] | bytes, metadata: Mapping[str, str] | None = None
    ) -> int:
        cid = self._topics.get(topic)
        if cid is None:
            cid = self._writer.register_channel(
                topic=topic,
                message_encoding=JSON_MESSAGE_ENCODING,
                schema_id=self._schema(schema_name, schema),
                metadata=dict(metadata or {}),
            )
            self._topics[topic] = cid
        return cid

    def _mav_channel(self, vehicle_sysid: int, direction: Direction, msg_name: str) -> int:
        key = (vehicle_sysid, direction.value, msg_name)
        cid = self._mav_channels.get(key)
        if cid is None:
            cid = self._channel(
                mavlink_topic(vehicle_sysid, direction, msg_name),
                mavlink_schema_name(msg_name),
                mavlink_json_schema_bytes(msg_name),
                {"sysid": str(vehicle_sysid), "direction": direction.value, "msgname": msg_name},
            )
            self._mav_channels[key] = cid
        return cid

    # ------------------------------------------------------------------- writes
    def _maybe_flush(self) -> None:
        # Caller holds the lock.
        now = self._monotonic_s()
        if now - self._last_flush_s >= self._flush_interval_s:
            self._writer.flush()
            self._last_flush_s = now

    def record_mavlink(self, direction: Direction, vehicle_sysid: int, msg, log_time_ns: int | None = None) -> None:
        """Record one MAVLink message in or out: a :class:`mavwire.WireFrame` or a pymavlink ``MAVLink_message``.

        ``vehicle_sysid``: the vehicle it came from (rx) or went to (tx).
        Writes the decoded fields on ``/mavlink/<sysid>/<rx|tx>/<MSGNAME>``
        and the exact frame on ``/mavlink/raw`` (when the message has bytes:
        received, or sent after packing). Frames pymavlink could not decode
        go to ``/mavlink/raw`` only. Non-blocking apart from the file write.
        """
        batch = self._batch
        if batch is not None and threading.get_ident() == self._batch_thread:
            batch.append((direction, vehicle_sysid, msg))
            return
        self.record_mavlink_many(direction, ((vehicle_sysid, msg),), log_time_ns)

    @contextlib.contextmanager
    def batched(self, log_time_ns: int | None = None):
        """Within the block, :meth:`record_mavlink` calls of this thread are recorded together at its end.

        One :meth:`record_mavlink_many` per direction, stamped with the block's start (or
        ``log_time_ns``): a setpoint tick's messages to every vehicle (each its own link) then cost
        one lock, one flush check and one pass instead of one each (recording a tick's five
        setpoints one by one costs 40 % of sending them). Nested blocks join the outer one.
        """
        if self._batch is not None:
            yield
            return
        t = self._time_ns() if log_time_ns is None else int(log_time_ns)
        batch: list = []
        self._batch, self._batch_thread = batch, threading.get_ident()
        try:
            yield
        finally:
            self._batch = self._batch_thread = None
            for direction in (Direction.TX, Direction.RX):
                items = [(sysid, msg) for d, sysid, msg in batch if d is direction]
                if items:
                    self.record_mavlink_many(direction, items, t)

    def record_mavlink_many(
        self, direction: Direction, items: Sequence[tuple[int, Any]], log_time_ns: int | None = None
    ) -> None:
        """:meth:`record_mavlink` for several messages at one time stamp (e.g. the frames of one datagram).

        ``items``: ``(vehicle_sysid, message)`` pairs. One lock, one flush check and one
        tracking-error pass for all of them; the records are the same as one call per message.
        """
        t = self._time_ns() if log_time_ns is None else int(log_time_ns)
        for _, msg in items:
            if type(msg) is not WireFrame:
                self._record_messages(direction, items, t)
                return
        self._record_frames(direction, items, t)

    def _record_frames(self, direction: Direction, items: Sequence[tuple[int, WireFrame]], t: int) -> None:
        """:meth:`record_mavlink_many` for frames only (every unsigned MAVLink 2 datagram): one pass.

        Per frame: its decoded channel, the ``/mavlink/raw`` record from a template of its channel
        (header fields and direction written once per channel, see :func:`_raw_template`), the
        tracking error of the hot messages; then the datagram's records go to the writer in one
        call (:meth:`McapWriter.add_messages_at`). The records, their order and their sequence
        numbers are those of :meth:`_record_messages`.
        """
        dv = direction._value_  # hot path: avoids Enum.__hash__
        tracking = self._tracking if self._track_errors and dv == "rx" else None
        by_vehicle = self._frame_channels[dv]
        dumps = orjson.dumps if orjson is not None else _fields_json
        derived = None
        with self._lock:
            if self._closed:
                raise RuntimeError(f"flight recorder {self.path} is closed")
            raw_cid = self._raw_channel
            built = frame_datas(items, by_vehicle, raw_cid, dumps, _fields_json)
            if built is None:  # a channel's first frame: add its entry, then the same call again
                for vehicle_sysid, frame in items:
                    per = by_vehicle.get(vehicle_sysid)
                    if per is None:
                        per = by_vehicle[vehicle_sysid] = {}
                    key = frame.data[5:10]  # sysid, compid, msgid: what the channel and the raw template depend on
                    if key not in per:
                        per[key] = self._frame_entry(int(vehicle_sysid), direction, frame)
                built = frame_datas(items, by_vehicle, raw_cid, dumps, _fields_json)
            cids, datas, tracked, single = built
            if tracking is not None:
                update = tracking.update
                for i in range(0, len(tracked), 3):
                    error = update(tracked[i], tracked[i + 1], tracked[i + 2])
                    if error is not None:
                        if derived is None:
                            derived = []
                        derived.append((tracked[i], error))
            n_frames = len(items)
            n = self._n
            n[dv] += n_frames
            n["raw"] += n_frames
            per_vehicle = self._per_vehicle
            if single and n_frames:
                per_vehicle[(items[0][0], dv)] += n_frames
            else:
                for vehicle_sysid, _ in items:
                    per_vehicle[(vehicle_sysid, dv)] += 1
            written = None
            if derived is not None:
                timestamp = _log_timestamp(t)
                tracking_channels = self._tracking_channels
                written = []
                for vehicle_sysid, (kind, boot_ms, (a, b, c)) in derived:
                    channel = tracking_channels.get((vehicle_sysid, kind))
                    if channel is None:
                        channel = self._tracking_channel(vehicle_sysid, kind)
                    topic, schema_name, cid, (k1, k2, k3) = channel
                    if orjson is not None:  # _derived_json, inline
                        data = orjson.dumps(
                            {
                                "timestamp": timestamp,
                                "time_boot_ms": int(boot_ms),
                                k1: float(a),
                                k2: float(b),
                                k3: float(c),
                            }
                        )
                    else:
                        data = _derived_json(timestamp, boot_ms, (a, b, c), (k1, k2, k3))
                    cids.append(cid)
                    datas.append(data)
                    written.append((topic, schema_name, vehicle_sysid, data))
                n["other"] += len(derived)
            self._seq = self._writer.add_messages_at(t, self._seq, cids, datas)
            self._maybe_flush()
        live = self._live
        if live is not None:
            if live.mavlink:
                for vehicle_sysid, frame in items:
                    name = frame.layout.name
                    live.publish(
                        mavlink_topic(vehicle_sysid, direction, name),
                        mavlink_schema_name(name),
                        mavlink_json_schema_bytes(name),
                        _fields_json(frame.fields),
                        t,
                    )
            for topic, schema_name, sysid, data in written or ():
                live.publish(topic, schema_name, self._schema_data[schema_name], data, t, {"sysid": str(sysid)})

    def _frame_entry(self, vehicle_sysid: int, direction: Direction, frame: WireFrame) -> tuple:
        """``(decoded channel id, raw template head, raw template middle, message name, tracked?)`` of the
        frames of ``vehicle_sysid`` in ``direction`` with ``frame``'s header ids. Caller holds the lock."""
        name = frame.layout.name
        data = frame.data
        head, mid = _raw_template(
            data[5], data[6], data[7] | (data[8] << 8) | (data[9] << 16), direction._value_, vehicle_sysid
        )
        return (self._mav_channel(vehicle_sysid, direction, name), head, mid, name, name in TRACKED_MESSAGES)

    def _tracking_channel(self, sysid: int, kind: str) -> tuple[str, str, int, tuple[str, str, str]]:
        """``(topic, schema name, channel id, error keys)`` of vehicle ``sysid``'s tracking errors of ``kind``.
        Caller holds the lock."""
        key = (sysid, kind)
        entry = self._tracking_channels.get(key)
        if entry is None:
            topic = tracking_error_topic(sysid, kind)
            schema_name, schema = _TRACKING_SCHEMAS[kind]
            entry = self._tracking_channels[key] = (
                topic,
                schema_name,
                self._channel(topic, schema_name, schema, {"sysid": str(int(sysid))}),
                _TRACKING_KEYS[kind],
            )
        return entry

    def _record_messages(self, direction: Direction, items: Sequence[tuple[int, Any]], t: int) -> None:
        """:meth:`record_mavlink_many` for any mix of frames and pymavlink messages (signed links,
        MAVLink 1, undecodable data)."""
        dv = direction._value_  # hot path: avoids Enum.__hash__
        prepared = []
        for vehicle_sysid, msg in items:
            sysid = int(vehicle_sysid)
            if type(msg) is WireFrame:  # the fast path: fields already a dict, bytes at hand
                name = msg.layout.name
                fields = msg.fields
                data = _fields_json(fields)
                buf = msg.data
            else:
                fields = None
                name = msg._type
                data = None
                if name != "BAD_DATA" and not name.startswith("UNKNOWN_"):
                    enc = self._encoders.get(type(msg))
                    if enc is None:
                        enc = self._encoders[type(msg)] = _MavlinkEncoder(type(msg))
                    data = enc(msg)
                buf = msg.get_msgbuf()
            prepared.append((sysid, name, data, _raw_json(bytes(buf), dv, sysid) if buf else None, fields, msg))
        derived = []
        if self._track_errors and dv == "rx":
            for sysid, name, data, _, fields, msg in prepared:
                if name in TRACKED_MESSAGES and data is not None:
                    entry = self._track(
                        sysid, name, fields if fields is not None else {f: getattr(msg, f) for f in msg.fieldnames}, t
                    )
                    if entry is not None:
                        derived.append(entry)
        n = self._n
        per_vehicle = self._per_vehicle
        channels = self._mav_channels
        raw_cid = self._raw_channel
        with self._lock:
            if self._closed:
                raise RuntimeError(f"flight recorder {self.path} is closed")
            records = []
            seq = self._seq
            n_raw = n_missing = 0
            for sysid, name, data, raw, _, _ in prepared:
                if data is not None:
                    cid = channels.get((sysid, dv, name))
                    if cid is None:
                        cid = self._mav_channel(sysid, direction, name)
                    seq = (seq + 1) & 0xFFFFFFFF
                    records.append((cid, t, t, data, seq))
                    per_vehicle[(sysid, dv)] += 1
                if raw is not None:
                    seq = (seq + 1) & 0xFFFFFFFF
                    records.append((raw_cid, t, t, raw, seq))
                    n_raw += 1
                elif data is not None:
                    n_missing += 1
            n_decoded = len(records) - n_raw
            n[dv] += n_decoded
            if len(prepared) > n_decoded:
                n["undecoded"] += len(prepared) - n_decoded
            n["raw"] += n_raw
            if n_missing:
                n["raw_missing"] += n_missing
            for topic, schema_name, schema, sysid, data in derived:
                cid = self._topics.get(topic)
                if cid is None:
                    cid = self._channel(topic, schema_name, schema, {"sysid": str(sysid)})
                seq = (seq + 1) & 0xFFFFFFFF
                records.append((cid, t, t, data, seq))
            n["other"] += len(derived)
            self._seq = seq
            self._writer.add_messages(records)
            self._maybe_flush()
        live = self._live
        if live is not None:
            if live.mavlink:
                for sysid, name, data, _, _, _ in prepared:
                    if data is not None:
                        live.publish(
                            mavlink_topic(sysid, direction, name),
                            mavlink_schema_name(name),
                            mavlink_json_schema_bytes(name),
                            data,
                            t,
                        )
            for topic, schema_name, _, sysid, data in derived:
                live.publish(topic, schema_name, self._schema_data[schema_name], data, t, {"sysid": str(sysid)})

    def _track(self, sysid: int, name: str, msg: Mapping[str, Any], t: int):
        """The live tracking-error record of ``msg`` (:class:`gcs.tracking.LiveTrackingErrors`):
        ``(topic, schema name, schema, sysid, JSON)`` to write, or None."""
        error = self._tracking.update(sysid, name, msg)
        if error is None:
            return None
        kind, boot_ms, values = error
        schema_name, schema = _TRACKING_SCHEMAS[kind]
        return (
            tracking_error_topic(sysid, kind),
            schema_name,
            schema,
            sysid,
            _derived_json(_log_timestamp(t), boot_ms, values, _TRACKING_KEYS[kind]),
        )

    def record_json(
        self,
        topic: str,
        schema_name: str,
        schema: Mapping[str, Any],
        payload: Mapping[str, Any],
        log_time_ns: int | None = None,
        metadata: Mapping[str, str] | None = None,
    ) -> bool:
        """Record ``payload`` on a JSON channel ``topic`` with a JSON ``schema`` named ``schema_name``.

        The channel and schema are created on first use (later schemas for
        the same name/topic are ignored). Returns False, and writes nothing,
        if the payload holds NaN/inf (JSON has no such numbers).
        """
        t = self._time_ns() if log_time_ns is None else int(log_time_ns)
        return self._record_json_many(((topic, schema_name, schema, payload, metadata),), t) == 1

    def _record_json_many(self, entries: Sequence[tuple], t: int) -> int:
        """:meth:`record_json` for ``(topic, schema_name, schema, payload, metadata)`` entries at one time.

        One lock, one flush check and one chunk append for all of them (the 10 Hz Foxglove records
        of a formation are a dozen small messages). Returns how many were written.
        """
        encoded = []
        rejected = 0
        for topic, schema_name, schema, payload, metadata in entries:
            try:
                encoded.append((topic, schema_name, schema, metadata, _encode_json_strict(payload)))
            except _NonFinite:
                rejected += 1
                _log.warning("not recording a message on %s: it holds NaN or inf", topic)
        with self._lock:
            if self._closed:
                raise RuntimeError(f"flight recorder {self.path} is closed")
            records = []
            seq = self._seq
            for topic, schema_name, schema, metadata, data in encoded:
                seq = (seq + 1) & 0xFFFFFFFF
                records.append((self._channel(topic, schema_name, schema, metadata), t, t, data, seq))
            self._seq = seq
            if records:
                self._writer.add_messages(records)
            self._n["other"] += len(records)
            if rejected:
                self._n["rejected"] += rejected
            self._maybe_flush()
        if self._live is not None:
            for topic, schema_name, _, metadata, data in encoded:
                self._live.publish(topic, schema_name, self._schema_data[schema_name], data, t, metadata)
        return len(encoded)

    def record_foxglove(
        self,
        schema: FoxgloveSchema,
        topic: str,
        payload: Mapping[str, Any],
        log_time_ns: int | None = None,
        metadata: Mapping[str, str] | None = None,
    ) -> bool:
        """Record a message laid out per the official Foxglove ``schema`` on ``topic``."""
        return self.record_json(topic, schema.value, foxglove_json_schema(schema), payload, log_time_ns, metadata)

    # -------------------------------------------------------- Foxglove helpers
    def record_vehicle_poses(
        self, log_time_ns: int, sysids: Sequence[int], pos_enu_m: np.ndarray, quat_wxyz: np.ndarray
    ) -> None:
        """``/tf`` (world -> vehicle<sysid>) and ``/vehicle<sysid>/pose``; (n, 3) world ENU m, (n, 4) wxyz."""
        pos = np.asarray(pos_enu_m, dtype=float).reshape(-1, 3)
        quat = np.asarray(quat_wxyz, dtype=float).reshape(-1, 4)
        t = int(log_time_ns)
        tf = FoxgloveSchema.FRAME_TRANSFORMS
        entries = [(TF_TOPIC, tf.value, foxglove_json_schema(tf), fx.frame_transforms(t, sysids, pos, quat), None)]
        entries += self._pose_entries(t, sysids, "pose", pos, quat)
        self._record_json_many(entries, t)

    def _pose_entries(self, t: int, sysids: Sequence[int], leaf: str, pos: np.ndarray, quat: np.ndarray) -> list:
        pose = FoxgloveSchema.POSE_IN_FRAME
        name, schema = pose.value, foxglove_json_schema(pose)
        return [
            (fx.vehicle_topic(s, leaf), name, schema, fx.pose_in_frame(t, p, q), {"sysid": str(int(s))})
            for s, p, q in zip(sysids, pos.tolist(), quat.tolist())
        ]

    def record_references(
        self, log_time_ns: int, sysids: Sequence[int], pos_enu_m: np.ndarray, quat_wxyz: np.ndarray
    ) -> None:
        """``/vehicle<sysid>/reference``: what each vehicle is commanded to track (world ENU)."""
        pos = np.asarray(pos_enu_m, dtype=float).reshape(-1, 3)
        quat = np.asarray(quat_wxyz, dtype=float).reshape(-1, 4)
        t = int(log_time_ns)
        self._record_json_many(self._pose_entries(t, sysids, "reference", pos, quat), t)

    def record_location(self, log_time_ns: int, sysid: int, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """``/vehicle<sysid>/location`` (foxglove.LocationFix for the Map panel)."""
        self.record_locations(log_time_ns, (sysid,), (lat_deg,), (lon_deg,), (alt_m,))

    def record_locations(
        self,
        log_time_ns: int,
        sysids: Sequence[int],
        lat_deg: Sequence[float],
        lon_deg: Sequence[float],
        alt_m: Sequence[float],
    ) -> None:
        """:meth:`record_location` for several vehicles at one time (one recorder pass)."""
        t = int(log_time_ns)
        fix = FoxgloveSchema.LOCATION_FIX
        name, schema = fix.value, foxglove_json_schema(fix)
        self._record_json_many(
            [
                (
                    fx.vehicle_topic(s, "location"),
                    name,
                    schema,
                    fx.location_fix(t, la, lo, al, s),
                    {"sysid": str(int(s))},
                )
                for s, la, lo, al in zip(sysids, lat_deg, lon_deg, alt_m)
            ],
            t,
        )

    def record_scene(
        self, log_time_ns: int, sysids: Sequence[int], pos_enu_m: np.ndarray, quat_wxyz: np.ndarray, **scene: Any
    ) -> None:
        """``/scene``; keyword arguments as :func:`gcs.recording.foxglove.scene_update`."""
        self.record_foxglove(
            FoxgloveSchema.SCENE_UPDATE,
            SCENE_TOPIC,
            fx.scene_update(log_time_ns, sysids, pos_enu_m, quat_wxyz, **scene),
            log_time_ns,
        )

    def record_log(self, log_time_ns: int, level: fx.LogLevel, message: str, name: str = "gcs") -> None:
        """``/log``: a ground-station event or a vehicle's STATUSTEXT (``name="vehicle<sysid>"``)."""
        self.record_foxglove(
            FoxgloveSchema.LOG, LOG_TOPIC, fx.log_entry(log_time_ns, level, message, name), log_time_ns
        )

    def record_coordinator_state(
        self, log_time_ns: int, stage: str, k_coord: float | None, sysids: Sequence[int], d_c_m: np.ndarray
    ) -> None:
        """``/coordinator/state`` (formation_sitl.CoordinatorState)."""
        self.record_json(
            COORDINATOR_TOPIC,
            COORDINATOR_STATE_SCHEMA_NAME,
            COORDINATOR_STATE_SCHEMA,
            fx.coordinator_state(log_time_ns, stage, k_coord, sysids, d_c_m),
            log_time_ns,
        )

    def record_formation_config(self, log_time_ns: int, payload: Mapping[str, Any]) -> None:
        """``/formation/config`` (formation_sitl.FormationConfig): what the formation is judged by."""
        self.record_json(
            FORMATION_CONFIG_TOPIC,
            FORMATION_CONFIG_SCHEMA_NAME,
            FORMATION_CONFIG_SCHEMA,
            json_safe(payload),
            log_time_ns,
        )

    def record_formation_check(self, log_time_ns: int, payload: Mapping[str, Any]) -> None:
        """``/formation/check`` (formation_sitl.FormationCheck): one convergence check (NaN/inf -> null)."""
        self.record_json(
            FORMATION_CHECK_TOPIC, FORMATION_CHECK_SCHEMA_NAME, FORMATION_CHECK_SCHEMA, json_safe(payload), log_time_ns
        )

    def record_wall_clock(self, wall_time_ns: int) -> None:
        """``/clock/wall`` (formation_sitl.WallClock): the wall-clock instant of the log's current time."""
        self.record_json(
            WALL_CLOCK_TOPIC, WALL_CLOCK_SCHEMA_NAME, WALL_CLOCK_SCHEMA, {"wall_time_ns": int(wall_time_ns)}
        )

    def record_flight_outcome(self, log_time_ns: int, payload: Mapping[str, Any]) -> None:
        """``/flight/outcome`` (formation_sitl.FlightOutcome): how the mission and each vehicle ended."""
        self.record_json(
            FLIGHT_OUTCOME_TOPIC, FLIGHT_OUTCOME_SCHEMA_NAME, FLIGHT_OUTCOME_SCHEMA, json_safe(payload), log_time_ns
        )

    # -------------------------------------------------------------- lifecycle
    def counts(self) -> RecorderCounts:
        """A snapshot of the counters."""
        with self._lock:
            n = dict(self._n)
            per = dict(self._per_vehicle)
        return RecorderCounts(
            rx=n.get("rx", 0),
            tx=n.get("tx", 0),
            raw=n.get("raw", 0),
            raw_missing=n.get("raw_missing", 0),
            undecoded=n.get("undecoded", 0),
            other=n.get("other", 0),
            rejected=n.get("rejected", 0),
            per_vehicle=per,
        )

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS now."""
        with self._lock:
            if not self._closed:
                self._writer.flush()
                self._last_flush_s = self._monotonic_s()

    def _flush_loop(self) -> None:
        period = self._flush_interval_s / 2.0
        while not self._stop.wait(period):
            with self._lock:
                if self._closed:
                    return
                self._maybe_flush()

    def close(self, link_counts: LinkCounts | None = None) -> RecorderCounts:
        """Write the counters (and the links' own counts), the summary and the footer; close the file.

        Idempotent. Returns the final counters.
        """
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        counts = self.counts()
        with self._lock:
            if self._closed:
                return counts
            meta = {
                "recorded_rx": str(counts.rx),
                "recorded_tx": str(counts.tx),
                "raw": str(counts.raw),
                "raw_missing": str(counts.raw_missing),
                "undecoded": str(counts.undecoded),
                "other": str(counts.other),
                "rejected": str(counts.rejected),
            }
            if link_counts is not None:
                meta.update(link_rx=str(int(link_counts.rx)), link_tx=str(int(link_counts.tx)))
            self._writer.add_metadata(COUNTERS_METADATA_NAME, meta)
            self._writer.finish()
            self._stream.close()
            self._closed = True
        return counts

    def __enter__(self) -> FlightRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
