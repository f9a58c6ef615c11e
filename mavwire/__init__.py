"""MAVLink 2 wire format, fast path, shared by both codecs (``gcs.link.codec``, ``vehicle_sim.mavlink.codec``).

Pure functions over bytes: no sockets, no clocks. See :mod:`mavwire.wire`.
"""

from mavwire.wire import WireFrame, WireLayout, decode_one_v2, encode_v2, layouts_of, split_v2

__all__ = ["WireLayout", "WireFrame", "decode_one_v2", "encode_v2", "layouts_of", "split_v2"]
