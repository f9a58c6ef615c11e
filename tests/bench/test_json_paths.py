"""bench/json_paths.py: the array path it times writes the same JSON as orjson over the decoder's dicts
(else its figures would compare two different outputs)."""

from __future__ import annotations

import numpy as np
import orjson
from pymavlink.dialects.v20 import ardupilotmega

from mavwire import encode_v2, layouts_of, split_v2
from tests.benchmodules import load_bench

json_paths = load_bench("json_paths.py")
TABLE = layouts_of(ardupilotmega)


def _rows(frames, name):
    return np.frombuffer(json_paths.full_payloads(frames), dtype=json_paths.payload_dtype(json_paths.LAYOUTS[name]))


def test_the_array_path_writes_what_orjson_writes_for_the_dicts():
    datagrams = [d for sysid in (1, 2, 3) for d in json_paths.vehicle_datagrams(sysid, 20, 50.0) if d]
    frames = [f for d in datagrams for f in split_v2(d, TABLE)]
    for name in json_paths.FAST:
        of_type = [f for f in frames if f.layout.name == name]
        assert len(of_type) == 60
        writer = json_paths.ArrayJson(json_paths.LAYOUTS[name], json_paths.payload_dtype(json_paths.LAYOUTS[name]))
        assert writer(_rows(of_type, name)) == [orjson.dumps(f.fields) for f in of_type], name


def test_the_array_path_writes_nan_zero_and_extremes_as_the_dicts_do():
    layout = json_paths.LAYOUTS["LOCAL_POSITION_NED"]
    values = [float("nan"), 0.0, -0.0, 1e-30, 3.0e38, -1.5, 0.1]
    data = b"".join(
        encode_v2(
            layout,
            {"time_boot_ms": 4_000_000_000 + k, "x": v, "y": -v, "z": v, "vx": 0.0, "vy": 1.0, "vz": v},
            seq=k,
            sysid=1,
            compid=1,
        )
        for k, v in enumerate(values)
    )
    frames = split_v2(data, TABLE)
    assert len(frames) == len(values)
    got = json_paths.ArrayJson(layout, json_paths.payload_dtype(layout))(_rows(frames, "LOCAL_POSITION_NED"))
    assert got == [orjson.dumps(f.fields) for f in frames]
    assert b'"x":null' in got[0]  # NaN, as orjson writes a float NaN
