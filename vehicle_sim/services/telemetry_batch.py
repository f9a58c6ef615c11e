"""The fast telemetry streams of a runner's nodes, built and packed for all vehicles in one pass per tick.

At tens of hertz per vehicle, ATTITUDE, LOCAL_POSITION_NED, ATTITUDE_TARGET and
POSITION_TARGET_LOCAL_NED are most of what a simulator sends. :class:`TelemetryBatch` does
:meth:`~vehicle_sim.services.telemetry.Telemetry.send_due` for every node of a runner: each
node's stream schedule says what is due, and on a tick where only these four are due the
messages' fields come from the batch's arrays (:class:`~vehicle_sim.estimates.EstimateTable`, the
controllers' setpoints, the smoothers' references) through :func:`fast_fields_kernel`, their
frames from :func:`~mavwire.framepack.pack_frames_kernel`, and each node sends its
tick's frames as one datagram, byte for byte what its own
:class:`~vehicle_sim.services.telemetry.Telemetry` builders and codec send. Any other tick of a
node (a slower stream due too, no origin yet) and any node the fast path does not cover (several
links, signing) goes through its own :meth:`~vehicle_sim.services.telemetry.Telemetry.send_due`.
"""

from __future__ import annotations

import math
from itertools import chain
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from geoframes.frames import wrap_pi_one
from mavwire.framepack import MAX_FRAME_BYTES, FrameKind, kind_tables, pack_frames_kernel
from vehicle_sim.estimates import PITCH, RATE_P, RATE_Q, RATE_R, ROLL, YAW, estimate_table
from vehicle_sim.services.telemetry import (
    _ATTITUDE_TARGET_RATES_IGNORED,
    _MAV_FRAME_LOCAL_NED,
    attitude_target_values,
    received_target_values,
)

if TYPE_CHECKING:
    from vehicle_sim.node import SmootherBank, VehicleNode

ATTITUDE, LOCAL_POSITION_NED, ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED = range(4)
FAST_MESSAGES = ("ATTITUDE", "LOCAL_POSITION_NED", "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED")
"""The messages of the fast path, by their index in :func:`fast_fields_kernel`."""
_T = (("time_boot_ms", 0),)
COLUMNS: dict[str, tuple[tuple[str, int], ...]] = {
    "ATTITUDE": _T + tuple((f, 0) for f in ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")),
    "LOCAL_POSITION_NED": _T + tuple((f, 0) for f in ("x", "y", "z", "vx", "vy", "vz")),
    "ATTITUDE_TARGET": _T + (("type_mask", 0), ("q", 0), ("q", 1), ("q", 2), ("q", 3), ("thrust", 0)),
    "POSITION_TARGET_LOCAL_NED": _T
    + (("coordinate_frame", 0), ("type_mask", 0))
    + tuple((f, 0) for f in ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")),
}
"""The value columns :func:`fast_fields_kernel` fills per message (fields not listed are zero)."""
WIDTH = max(len(c) for c in COLUMNS.values())
_UNSEEN = object()


@njit(cache=True)
def fast_fields_kernel(
    message,
    slot,
    t_s,
    index,
    row,
    thrust_max_n,
    received,
    target_age_s,
    target_timeout_s,
    spawn_enu_m,
    with_estimator,
    angles,
    pos_ned_m,
    vel_ned_mps,
    attitude_setpoint_rad,
    thrust_setpoint_n,
    yaw_offset_rad,
    written,
    ref_ned,
    ref_yaw_ned,
    ref_yaw_rate_ned,
    cmd_ned,
    ref_pos_enu_m,
    ref_vel_enu_mps,
    ref_acc_enu_mps2,
    ref_yaw_enu_rad,
    ref_yaw_rate_enu_radps,
    values,
):
    """Frame ``f``'s field values (:data:`COLUMNS` of message ``message[f]``) into ``values[f]``, for the
    vehicle in slot ``slot[f]``: node time ``t_s``, batch ``index``, smoother ``row``, full thrust
    ``thrust_max_n``, whether it reports its external target as received (``received``: that
    target's age and time-out; the target is the smoother row's command) -- the same numbers the
    node's :class:`~vehicle_sim.services.telemetry.Telemetry` builders send (see them for the frames:
    SPEC §1, §6, §7.1, §7.2)."""
    tmp = np.empty(9)
    for f in range(message.shape[0]):
        k = slot[f]
        i = index[k]
        r = row[k]
        out = values[f]
        out[0] = (np.int64(t_s[k] * 1000.0 + 0.5)) & 0xFFFFFFFF
        m = message[f]
        if m == ATTITUDE:
            out[1] = angles[i, ROLL]
            out[2] = angles[i, PITCH]
            out[3] = angles[i, YAW]
            out[4] = angles[i, RATE_P]
            out[5] = angles[i, RATE_Q]
            out[6] = angles[i, RATE_R]
        elif m == LOCAL_POSITION_NED:
            for a in range(3):
                out[1 + a] = pos_ned_m[i, a]
                out[4 + a] = vel_ned_mps[i, a]
        elif m == ATTITUDE_TARGET:
            out[1] = _ATTITUDE_TARGET_RATES_IGNORED
            out[2], out[3], out[4], out[5], out[6] = attitude_target_values(
                attitude_setpoint_rad[i, 0],
                attitude_setpoint_rad[i, 1],
                attitude_setpoint_rad[i, 2],
                with_estimator,
                yaw_offset_rad[r],
                thrust_setpoint_n[i],
                thrust_max_n[k],
            )
        else:  # POSITION_TARGET_LOCAL_NED
            out[1] = _MAV_FRAME_LOCAL_NED
            if received[k]:  # the external target as received, moved on to now
                out[2] = received_target_values(
                    cmd_ned[0, r], cmd_ned[1, r], cmd_ned[2, r], target_age_s[k], target_timeout_s[k], tmp
                )
                for a in range(9):
                    out[3 + a] = tmp[a]
                out[12] = 0.0
                out[13] = 0.0
            elif with_estimator and written[r]:  # the reference as the autopilot holds it, about its estimate
                out[2] = 0
                for a in range(3):
                    out[3 + a] = ref_ned[0, r, a]
                    out[6 + a] = ref_ned[1, r, a]
                    out[9 + a] = ref_ned[2, r, a]
                out[12] = wrap_pi_one(ref_yaw_ned[r])
                out[13] = ref_yaw_rate_ned[r]
            else:  # the batch's reference, about the spawn point; SPEC §1: NED = (N, E, -U)
                out[2] = 0
                pe = ref_pos_enu_m[i, 0] - spawn_enu_m[k, 0]
                pn = ref_pos_enu_m[i, 1] - spawn_enu_m[k, 1]
                pu = ref_pos_enu_m[i, 2] - spawn_enu_m[k, 2]
                out[3], out[4], out[5] = pn, pe, -pu
                out[6], out[7], out[8] = ref_vel_enu_mps[i, 1], ref_vel_enu_mps[i, 0], -ref_vel_enu_mps[i, 2]
                out[9], out[10], out[11] = ref_acc_enu_mps2[i, 1], ref_acc_enu_mps2[i, 0], -ref_acc_enu_mps2[i, 2]
                out[12] = wrap_pi_one(math.pi / 2.0 - ref_yaw_enu_rad[i])
                out[13] = -ref_yaw_rate_enu_radps[i]


class TelemetryBatch:
    """:meth:`~vehicle_sim.services.telemetry.Telemetry.send_due` for every node of a runner (module
    docstring). The nodes share a batch, its estimator and the smoother ``bank``."""

    def __init__(self, nodes: list[VehicleNode], bank: SmootherBank) -> None:
        self.nodes = nodes
        self.bank = bank
        batch, est = nodes[0].batch, nodes[0].estimator
        self.batch, self.estimator = batch, est
        self._table = estimate_table(batch, est)
        kinds: list[FrameKind] = []
        base_of: dict[int, int] = {}
        covered_of: list[bool] = []
        kind_base: list[int] = []
        for node in nodes:
            codec = node.links[0].session.codec if len(node.links) == 1 else None
            covered = (
                codec is not None
                and node.links[0].streams is not None
                and not codec.signing
                and node.batch is batch
                and node.estimator is est
                and node._ref.bank is bank
                and all(codec.has_message(name) for name in FAST_MESSAGES)
            )
            base = -1
            if covered:
                key = id(codec.dialect)
                if key not in base_of:
                    base_of[key] = len(kinds)
                    kinds.extend(codec.frame_kind(name, COLUMNS[name]) for name in FAST_MESSAGES)
                base = base_of[key]
            covered_of.append(covered)
            kind_base.append(base)
        self._tables = kind_tables(kinds) if kinds else None
        self._fast = frozenset(FAST_MESSAGES)
        self._message_of = {name: j for j, name in enumerate(FAST_MESSAGES)}
        self._codes_of: dict[tuple[str, ...], tuple[int, ...] | None] = {}
        """Per due list seen: its messages' codes if all are fast ones, else None."""
        self._kind_base_arr = np.array(kind_base, np.int64)
        n = len(nodes)
        self._index = np.array([node.index for node in nodes], np.int64)
        self._row = np.array([node._ref.row for node in nodes], np.int64)
        self._thrust_max_n = np.array([node.telemetry._thrust_max_n for node in nodes], np.float64)
        self._spawn_enu_m = np.array([node.spawn_enu_m for node in nodes], np.float64).reshape(n, 3)
        # Per node, what the tick reads of it: (node, its link's streams -- None: not covered --,
        # session, codec, whether its personality streams only once the link is heard, whether it
        # reports its external target as received).
        self._entries = [
            (
                node,
                node.links[0].streams if covered else None,
                node.links[0].session if covered else None,
                node.links[0].session.codec if covered else None,
                node.ap.streams_need_inbound,
                node.ap.reports_received_target(),
            )
            for node, covered in zip(nodes, covered_of)
        ]
        self._t_s = np.zeros(n)
        self._received = np.zeros(n, np.bool_)
        self._age_s = np.zeros(n)
        self._timeout_s = np.zeros(n)
        self._out = np.zeros(0, np.uint8)

    def send_due(self) -> None:
        """Every node's streams due now, in the order its schedule lists them: the fast messages'
        frames packed together for all nodes, the others encoded by the node's codec."""
        t_batch = self.batch.t_s
        message_of, codes_of = self._message_of, self._codes_of
        # Runs of a node's consecutive packed frames: node slot, first sequence number, messages, ids.
        runs: list[tuple[int, int, tuple[int, ...], int, int]] = []
        frames = 0
        # Per node with frames to send: (node, its link's session, its frames in order -- an index
        # into this tick's packed frames, or bytes -- or None: its next ``count`` packed frames,
        # count, its time, whether a frame tells the time).
        senders: list[tuple[VehicleNode, object, list | None, int, float, bool]] = []
        t_arr, received = self._t_s, self._received
        for k, (node, streams, session, codec, need_inbound, reports_received) in enumerate(self._entries):
            if streams is None:  # not covered
                node.telemetry.send_due()
                continue
            t = t_batch - node._boot_t_s
            due = streams.due(t)
            if not due:
                continue
            key = tuple(due)
            codes = codes_of.get(key, _UNSEEN)
            if codes is _UNSEEN:  # the fast messages only (their codes), or None
                codes = codes_of[key] = tuple(message_of[n] for n in due) if self._fast.issuperset(due) else None
            heard = session.heard_from_peer or not need_inbound
            plain = codes is not None and heard and node.origin_set  # the common tick
            if not plain and not heard and "HEARTBEAT" not in due:
                continue  # only HEARTBEAT goes out before the link is heard
            t_arr[k] = t
            external = node._external_cmd
            if external is not None and reports_received:
                shaping = node.ap.motion_limits().target_shaping
                received[k] = True
                self._age_s[k] = t - external.received_t_s
                self._timeout_s[k] = shaping.target_timeout_s if shaping is not None else math.inf
            else:
                received[k] = False
            sysid, compid = codec.ids()
            if plain:
                runs.append((k, codec.take_seq(len(codes)), codes, sysid, compid))
                frames += len(codes)
                senders.append((node, session, None, len(codes), t, True))
                continue
            # A slower stream due too, or no origin yet: what Telemetry.send_names sends, in order.
            parts: list = []
            stamped = False
            builders = node.telemetry.builders
            for name in due:
                if name != "HEARTBEAT" and not heard:
                    continue
                m = message_of.get(name)
                if m is not None:
                    if not node.origin_set and m in (LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED):
                        continue  # no local position without an origin (the builders send none)
                    runs.append((k, codec.take_seq(1), (m,), sysid, compid))
                    parts.append(frames)
                    frames += 1
                    stamped = True
                    continue
                spec = builders[name]()
                if spec is None:
                    continue
                stamped = stamped or "time_boot_ms" in spec.fields
                data = session.encode(spec)
                if data is not None:
                    parts.append(data)
            if parts:
                senders.append((node, session, parts, 0, t, stamped))
            elif stamped:
                node.telemetry.last_stamped_t_s = t
        if not senders:
            return
        data, ends = self._pack(runs, frames)
        f = 0  # the next packed frame (each node's are contiguous, in node order)
        for node, session, parts, count, t, stamped in senders:
            if parts is None:  # a plain tick: the node's next ``count`` frames, one datagram
                start = ends[f - 1] if f else 0
                f += count
                session.send_packed(data[start : ends[f - 1]], count)
            else:
                out = []
                for part in parts:
                    if type(part) is int:
                        out.append(data[(ends[part - 1] if part else 0) : ends[part]])
                        f = part + 1
                    else:
                        out.append(part)
                session.send_frames(out)
            if stamped:
                node.telemetry.last_stamped_t_s = t

    def _pack(self, runs: list[tuple[int, int, tuple[int, ...], int, int]], frames: int) -> tuple[bytes, list[int]]:
        """This tick's fast frames (``runs`` of consecutive frames of a node), packed: their bytes and
        each one's end."""
        if not frames:
            return b"", []
        slot_of_run, seq0, codes, sysid, compid = zip(*runs)
        counts = np.fromiter((len(c) for c in codes), np.int64, len(runs))
        messages = np.fromiter(chain.from_iterable(codes), np.int64, frames)
        slots = np.repeat(np.array(slot_of_run, np.int64), counts)
        first = np.repeat(np.cumsum(counts) - counts, counts)
        seqs = np.repeat(np.array(seq0, np.int64), counts) + (np.arange(frames, dtype=np.int64) - first)
        kinds = self._kind_base_arr[slots] + messages
        sysids = np.repeat(np.array(sysid, np.int64), counts)
        compids = np.repeat(np.array(compid, np.int64), counts)
        values = np.zeros((frames, WIDTH))
        batch, bank = self.batch, self.bank
        table = self._table.at(batch.step_count)
        ref = batch.reference
        fast_fields_kernel(
            messages,
            slots,
            self._t_s,
            self._index,
            self._row,
            self._thrust_max_n,
            self._received,
            self._age_s,
            self._timeout_s,
            self._spawn_enu_m,
            self.estimator is not None,
            table.angles,
            table.pos_ned_m,
            table.vel_ned_mps,
            batch.attitude_setpoint_rad,
            batch.thrust_setpoint_n,
            bank.yaw_offset,
            bank.written,
            bank.out,
            bank.ref_yaw,
            bank.ref_yaw_rate,
            bank.cmd,
            ref.pos_enu_m,
            ref.vel_enu_mps,
            ref.acc_enu_mps2,
            ref.yaw_enu_rad,
            ref.yaw_rate_enu_radps,
            values,
        )
        if self._out.shape[0] < frames * MAX_FRAME_BYTES:
            self._out = np.zeros(2 * frames * MAX_FRAME_BYTES, np.uint8)
        out = self._out
        end = np.zeros(frames, np.int64)
        pack_frames_kernel(
            values,
            kinds,
            seqs,
            sysids,
            compids,
            *self._tables,
            out,
            end,
        )
        return out[: int(end[-1])].tobytes(), end.tolist()
