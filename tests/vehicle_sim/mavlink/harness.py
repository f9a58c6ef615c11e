"""In-process test harness: one vehicle node on an in-memory link, a pymavlink "ground station" on the other end.

No sockets and no clock: :meth:`Harness.run` calls the runtime's tick
directly, so a test controls simulated time exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common

from geoframes.geodesy import GeodeticPoint
from vehicle_sim.airframe import load_airframe
from vehicle_sim.autopilots import make_personality
from vehicle_sim.mavlink.codec import Codec
from vehicle_sim.mavlink.session import LinkSession
from vehicle_sim.mavlink.transport import Peer, Transport
from vehicle_sim.node import NodeConfig, VehicleNode
from vehicle_sim.runtime import PacedClock, Runner
from vehicle_sim.sim import VehicleBatch

HOME = GeodeticPoint(47.397742, 8.545594, 488.0)
GCS_PEER = ("127.0.0.1", 14550)
NAN = float("nan")


class MemoryTransport(Transport):
    """Datagram link held in lists: ``inbox`` is what the vehicle will read, ``outbox`` what it sent."""

    framed = True

    def __init__(self) -> None:
        self.inbox: list[tuple[bytes, Peer]] = []
        self.outbox: list[bytes] = []
        self.known_peers: list[Peer] = [GCS_PEER]

    def filenos(self) -> list[int]:
        return []

    def receive(self) -> list[tuple[bytes, Peer]]:
        out, self.inbox = self.inbox, []
        return out

    def send(self, data: bytes, peer: Peer) -> None:
        self.outbox.append(data)

    def peers(self) -> tuple[Peer, ...]:
        return tuple(self.known_peers)

    def close(self) -> None:
        pass


@dataclass
class Harness:
    profile: str = "px4"
    origin_delay_s: float = 0.0
    ready_delay_s: float = 0.0
    signing_key: bytes | None = None
    controller: str = "ib"
    estimator: Any = None
    """A :class:`vehicle_sim.estimator.Estimator` of one vehicle (or a stand-in with its interface);
    None: the vehicle reports and flies on the true state."""
    node: VehicleNode = field(init=False)
    received: list[Any] = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        self.dialect = common if self.profile == "px4" else apm
        # Facing north at boot (NED yaw 0), as PX4/ArduPilot SITL.
        batch = VehicleBatch(load_airframe("os4"), 1, rng=np.random.default_rng(0), start_yaw_enu_rad=math.pi / 2)
        self.autopilot = make_personality(self.profile, 1)
        self.transport = MemoryTransport()
        codec = Codec(self.autopilot.dialect, sysid=1, compid=1, signing_key=self.signing_key)
        self.session = LinkSession(self.transport, codec)
        self.node = VehicleNode(
            batch,
            0,
            self.autopilot,
            [self.session],
            NodeConfig(sysid=1, home=HOME, origin_delay_s=self.origin_delay_s, ready_delay_s=self.ready_delay_s),
            estimator=self.estimator,
        )
        self.runner = Runner(batch, [self.node], PacedClock(1.0))
        self.batch = batch
        self.gcs = self.dialect.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = self.dialect.MAVLink(None, srcSystem=0, srcComponent=0)
        self.rx.robust_parsing = True
        if self.signing_key is not None:
            self.rx.signing.secret_key = self.signing_key
            self.rx.signing.allow_unsigned_callback = lambda _m, _i: True

    # ------------------------------------------------------------ link
    def send(self, msg: Any, *, mav: Any | None = None) -> None:
        mav = mav or self.gcs
        self.send_raw(bytes(msg.pack(mav)))
        mav.seq = (mav.seq + 1) % 256

    def send_raw(self, data: bytes) -> None:
        self.transport.inbox.append((data, GCS_PEER))

    def _collect(self) -> None:
        for data in self.transport.outbox:
            msgs = self.rx.parse_buffer(data) or []
            for m in msgs:
                if m.get_type() != "BAD_DATA":
                    self.received.append(m)
        self.transport.outbox.clear()

    # ------------------------------------------------------------ time
    def run(self, sim_s: float) -> None:
        for _ in range(max(1, int(round(sim_s / self.runner.tick_s)))):
            self.runner.tick()
        self._collect()

    def run_until(self, predicate, timeout_sim_s: float, step_s: float = 0.1) -> bool:
        for _ in range(int(math.ceil(timeout_sim_s / step_s))):
            self.run(step_s)
            if predicate():
                return True
        return False

    def clear(self) -> None:
        self.received.clear()

    def of_type(self, name: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == name]

    def last(self, name: str) -> Any | None:
        msgs = self.of_type(name)
        return msgs[-1] if msgs else None

    def texts(self) -> list[str]:
        return [m.text for m in self.of_type("STATUSTEXT")]

    # ------------------------------------------------------------ commands
    def command(self, cmd: int, *params: float, settle_s: float = 0.02) -> int:
        """COMMAND_LONG to (1, 1); returns the COMMAND_ACK result (asserts exactly one ack arrives)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.clear()
        self.send(self.dialect.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        self.run(settle_s)
        acks = [a for a in self.of_type("COMMAND_ACK") if a.command == cmd]
        assert len(acks) == 1, f"expected one ack for {cmd}, got {acks}"
        return acks[0].result

    def command_int(self, cmd: int, frame: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0, x=0, y=0, z=0.0) -> int:
        self.clear()
        self.send(self.dialect.MAVLink_command_int_message(1, 1, frame, cmd, 0, 0, p1, p2, p3, p4, x, y, z))
        self.run(0.02)
        acks = [a for a in self.of_type("COMMAND_ACK") if a.command == cmd]
        assert len(acks) == 1
        return acks[0].result

    def setpoint_local(
        self,
        type_mask: int,
        frame: int = 1,
        pos=(NAN, NAN, NAN),
        vel=(NAN, NAN, NAN),
        acc=(NAN, NAN, NAN),
        yaw: float = NAN,
        yaw_rate: float = NAN,
    ) -> None:
        self.send(
            self.dialect.MAVLink_set_position_target_local_ned_message(
                int(self.node.t_s * 1000), 1, 1, frame, type_mask, *pos, *vel, *acc, yaw, yaw_rate
            )
        )

    def set_mode_px4(self, main: int, sub: int = 0) -> int:
        return self.command(176, 1, main, sub)

    def set_mode_apm(self, number: int) -> int:
        return self.command(176, 1, number)

    # ------------------------------------------------------------ state
    def pos_ned(self) -> np.ndarray:
        return self.node.pos_ned()

    def takeoff_px4(self, alt_m: float = 2.5) -> None:
        assert self.command(400, 1) == 0
        assert self.command(22, 0, 0, 0, NAN, NAN, NAN, HOME.alt_m + alt_m) == 0
        assert self.run_until(lambda: self.node.mode.name == "AUTO.LOITER", 20.0)
