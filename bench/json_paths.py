"""Two ways to write the decoded JSON of the hot received messages, side by side in one process.

The ground station writes each received frame's fields as JSON on its decoded channel. Today the
decoder builds one fields dict per frame (:func:`mavwire.split_v2`) and the recorder hands it to
orjson. The alternative keeps a message type's values in arrays (one row per frame) and writes
the same JSON from them: orjson over the arrays for the number text, which is then spliced into
one keyed template per message type. This bench times both on the frames ``bench/gcs_rx.py`` feeds
the ground station (its four fast messages: ATTITUDE, LOCAL_POSITION_NED, ATTITUDE_TARGET,
POSITION_TARGET_LOCAL_NED), checks that both give the same bytes, and prints per message:

* ``decode_to_dicts_us``: splitting the datagrams and decoding every frame into its fields dict
  (what the receive path does now, for every message);
* ``dicts_to_json_us``: orjson over those dicts (the recorder's JSON now): a pass that decodes and
  writes, datagram by datagram as the receive path does, less the decoding alone;
* ``payloads_to_arrays_us``: the same frames' payloads into one structured NumPy array per message
  type (frame boundaries taken as known: the cheapest the array path could be);
* ``arrays_to_json_us``: orjson over those arrays and the splice into the keyed template;
* ``loadavg_before`` / ``loadavg_after``.

The rounds run with the garbage collector set as ``gcs run`` sets it for a flight and alternate the
two paths; each figure is the median of ``--rounds``. Asserts that both
paths write the same JSON, nothing about speed. Usage::

    python bench/json_paths.py [--n 100] [--ticks 50] [--rounds 15] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import orjson
from pymavlink.dialects.v20 import ardupilotmega

from gcs.commands.run import quiet_garbage_collector
from mavwire import layouts_of, split_v2
from mavwire.wire import CRC_LEN, HEADER_LEN_V2

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gcs_rx import vehicle_datagrams  # noqa: E402 - the same datagrams as the receive-path bench

FAST = ("ATTITUDE", "LOCAL_POSITION_NED", "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED")
LAYOUTS = {layout.name: layout for layout in layouts_of(ardupilotmega).values()}
_CODES = {"f": "<f4", "d": "<f8", "B": "u1", "b": "i1", "H": "<u2", "h": "<i2", "I": "<u4", "i": "<i4"}


def payload_dtype(layout) -> np.dtype:
    """The structured dtype of ``layout``'s full payload, fields in wire order (numeric fields only)."""
    codes = re.findall(r"(\d*)([a-zA-Z])", ardupilotmega.mavlink_map[layout.msgid].unpacker.format[1:])
    fields = []
    for name, (count, code) in zip(layout.wire_names, codes):
        fields.append((name, _CODES[code]) if not count else (name, _CODES[code], (int(count),)))
    return np.dtype(fields)


def full_payloads(frames) -> bytes:
    """The frames' payloads (all of one message type), each with its truncated trailing zeros
    restored, end to end: what ``np.frombuffer`` with :func:`payload_dtype` reads as rows."""
    parts = []
    for f in frames:
        body = f.data[HEADER_LEN_V2:-CRC_LEN]
        parts.append(body + bytes(f.layout.size - len(body)))
    return b"".join(parts)


class ArrayJson:
    """One message type's JSON objects written from its structured rows, as orjson writes the dicts.

    Every value's text comes from orjson over a float64 (or int64) column, as orjson writes the
    Python float (or int) the decoder would have made; the texts are spliced into one ``bytes %``
    template per message type in declared order.
    """

    def __init__(self, layout, dtype: np.dtype) -> None:
        slots, self.columns = [], []  # columns: (field, element or None, is float), in declared order
        for name in layout.names:
            sub = dtype[name]
            is_float = sub.base.kind == "f"
            if sub.shape:
                slots.append(b'"' + name.encode() + b'":[' + b",".join([b"%b"] * sub.shape[0]) + b"]")
                self.columns += [(name, j, is_float) for j in range(sub.shape[0])]
            else:
                slots.append(b'"' + name.encode() + b'":%b')
                self.columns.append((name, None, is_float))
        self.template = b"{" + b",".join(slots) + b"}"

    def __call__(self, rows: np.ndarray) -> list[bytes]:
        k = len(rows)
        texts = []
        for kind, dtype in ((True, np.float64), (False, np.int64)):
            cols = [rows[n] if j is None else rows[n][:, j] for n, j, f in self.columns if f is kind]
            if cols:
                flat = np.stack(cols).astype(dtype).ravel()  # column after column
                texts.append(orjson.dumps(flat, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b","))
            else:
                texts.append([])
        at = {True: 0, False: 0}
        per_column = []
        for _, _, f in self.columns:
            j = at[f]
            per_column.append(texts[0 if f else 1][j * k : (j + 1) * k])
            at[f] = j + 1
        template = self.template
        return [template % values for values in zip(*per_column)]


def _median_us(samples: list[float], count: int) -> float:
    return round(statistics.median(samples) / count * 1e6, 3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=100, help="vehicles")
    ap.add_argument("--ticks", type=int, default=50, help="20 ms ticks of telemetry per vehicle")
    ap.add_argument("--rounds", type=int, default=15, help="rounds per path (the median is reported)")
    ap.add_argument("--out", type=Path, help="also write the JSON here")
    opts = ap.parse_args()
    datagrams = [d for i in range(opts.n) for d in vehicle_datagrams(i + 1, opts.ticks, 50.0) if d]
    table = layouts_of(ardupilotmega)
    frames = [f for d in datagrams for f in split_v2(d, table) if f.layout.name in FAST]
    dtypes = {name: payload_dtype(LAYOUTS[name]) for name in FAST}
    writers = {name: ArrayJson(LAYOUTS[name], dtypes[name]) for name in FAST}
    # What the array path is handed: each type's full payloads, frame boundaries known.
    joined = {name: full_payloads([f for f in frames if f.layout.name == name]) for name in FAST}
    count = len(frames)

    def decode_to_dicts():  # datagram by datagram, as the receive path does (the dicts die young)
        for d in datagrams:
            split_v2(d, table)

    def decode_and_dump():
        dumps = orjson.dumps
        for d in datagrams:
            for f in split_v2(d, table):
                if f.layout.name in FAST:
                    dumps(f.fields)

    def payloads_to_arrays():
        return {name: np.frombuffer(joined[name], dtype=dtypes[name]) for name in FAST}

    def arrays_to_json(arrays):
        return {name: writers[name](arrays[name]) for name in FAST}

    # the same bytes both ways, message type by message type
    by_type = {name: [orjson.dumps(f.fields) for f in frames if f.layout.name == name] for name in FAST}
    assert arrays_to_json(payloads_to_arrays()) == by_type
    timings: dict[str, list[float]] = {k: [] for k in ("decode", "decode_dump", "arrays", "splice")}
    load_before = [round(x, 2) for x in os.getloadavg()]
    with quiet_garbage_collector():  # as gcs run flies
        for _ in range(opts.rounds):  # the paths alternate within each round
            t0 = time.process_time()
            decode_to_dicts()
            t1 = time.process_time()
            decode_and_dump()
            t2 = time.process_time()
            arrays = payloads_to_arrays()
            t3 = time.process_time()
            arrays_to_json(arrays)
            t4 = time.process_time()
            for key, dt in zip(timings, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                timings[key].append(dt)
    every = sum(len(split_v2(d, table)) for d in datagrams)
    result = {
        "n": opts.n,
        "ticks": opts.ticks,
        "rounds": opts.rounds,
        "fast_messages": count,
        "messages_decoded": every,
        "decode_to_dicts_us": _median_us(timings["decode"], every),
        "dicts_to_json_us": round(
            _median_us(timings["decode_dump"], count) - _median_us(timings["decode"], every) * every / count, 3
        ),
        "payloads_to_arrays_us": _median_us(timings["arrays"], count),
        "arrays_to_json_us": _median_us(timings["splice"], count),
        "same_bytes": True,
        "loadavg_before": load_before,
        "loadavg_after": [round(x, 2) for x in os.getloadavg()],
    }
    text = json.dumps(result, indent=2)
    print(text)
    if opts.out is not None:
        opts.out.write_text(text + "\n", "utf-8")


if __name__ == "__main__":
    main()
