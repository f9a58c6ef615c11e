"""Ground-station (data link) loss failsafe, in process: PX4 NAV_DLL_ACT / COM_DL_LOSS_T and ArduPilot
FS_GCS_ENABLE / FS_GCS_TIMEOUT / SYSID_MYGCS (simulated time, pymavlink ground station on a memory link)."""

from __future__ import annotations

import pytest

from tests.vehicle_sim.mavlink.harness import Harness
from tests.vehicle_sim.mavlink.test_node_ardupilot import guided_takeoff
from tests.vehicle_sim.mavlink.test_node_px4 import POS_ONLY, offboard, stream
from vehicle_sim.mavlink.codec import int32_bits_as_float

MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER = 6, 18


def gcs_heartbeat(h: Harness, mav_type: int = MAV_TYPE_GCS) -> None:
    h.send(h.dialect.MAVLink_heartbeat_message(mav_type, 8, 0, 0, 0, 3))


def set_int(h: Harness, name: str, value: int) -> None:
    bits = int32_bits_as_float(value) if h.profile == "px4" else float(value)
    h.send(h.dialect.MAVLink_param_set_message(1, 1, name.encode(), bits, 6))
    h.run(0.02)


def set_real(h: Harness, name: str, value: float) -> None:
    h.send(h.dialect.MAVLink_param_set_message(1, 1, name.encode(), value, 9))
    h.run(0.02)


def test_px4_default_nav_dll_act_disabled_keeps_holding():
    h = Harness()
    gcs_heartbeat(h)
    h.takeoff_px4()
    offboard(h, pos=(0, 0, -2.5))
    stream(h, 0.5, type_mask=POS_ONLY, pos=(0, 0, -2.5))
    h.run(15.0)  # > COM_DL_LOSS_T (10 s) without a heartbeat
    assert h.node.mode.name == "AUTO.LOITER"  # the offboard-loss hold, no data-link action
    assert h.node.armed and not h.node.landed
    assert not any("GCS connection lost" in t for t in h.texts())


@pytest.mark.parametrize("action, mode_after", [(1, "AUTO.LOITER"), (2, "AUTO.RTL"), (3, "AUTO.LAND")])
def test_px4_data_link_loss_after_com_dl_loss_t(action, mode_after):
    h = Harness()
    h.takeoff_px4()
    offboard(h, pos=(0, 0, -2.5))
    gcs_heartbeat(h)  # the first ground-station heartbeat arms the watch
    set_int(h, "NAV_DLL_ACT", action)
    set_real(h, "COM_DL_LOSS_T", 5.0)
    for _ in range(10):  # heartbeats at 1 Hz with the setpoints: no failsafe
        gcs_heartbeat(h)
        stream(h, 1.0, type_mask=POS_ONLY, pos=(0, 0, -2.5))
    assert h.node.mode.name == "OFFBOARD"
    gcs_heartbeat(h)
    h.run(0.1)
    h.clear()
    h.run(2.0)  # setpoints lost: COM_OF_LOSS_T (1 s) hold first
    assert h.node.mode.name == "AUTO.LOITER"
    h.run(2.5)  # 4.6 s of silence: still below COM_DL_LOSS_T
    assert not any("GCS connection lost" in t for t in h.texts())
    h.run(1.0)
    assert h.node.mode.name == mode_after
    assert any("Failsafe: GCS connection lost" in t for t in h.texts())
    assert h.last("HEARTBEAT").system_status == 5  # MAV_STATE_CRITICAL
    if action == 3:
        assert h.run_until(lambda: not h.node.armed, 30.0)  # lands, then COM_DISARM_LAND
        assert h.node.landed


def test_px4_heartbeat_of_other_type_does_not_keep_the_link():
    h = Harness()
    h.takeoff_px4()
    gcs_heartbeat(h)
    set_int(h, "NAV_DLL_ACT", 3)
    set_real(h, "COM_DL_LOSS_T", 5.0)
    for _ in range(4):
        gcs_heartbeat(h)
        h.run(1.0)
    assert h.node.mode.name == "AUTO.LOITER"
    for _ in range(8):
        gcs_heartbeat(h, MAV_TYPE_ONBOARD_CONTROLLER)
        h.run(1.0)
    assert h.node.mode.name == "AUTO.LAND"


def test_px4_no_failsafe_before_a_gcs_was_ever_heard():
    h = Harness()
    set_int(h, "NAV_DLL_ACT", 3)
    set_real(h, "COM_DL_LOSS_T", 5.0)
    h.takeoff_px4()
    h.run(8.0)
    assert h.node.mode.name == "AUTO.LOITER" and not h.node.landed


@pytest.mark.parametrize("enable, mode_after", [(1, "RTL"), (5, "LAND"), (7, "LAND")])
def test_ardupilot_gcs_failsafe_after_fs_gcs_timeout(enable, mode_after):
    h = Harness(profile="ardupilot")
    gcs_heartbeat(h)
    h.run(0.05)
    guided_takeoff(h, 3.0)
    gcs_heartbeat(h)
    set_int(h, "FS_GCS_ENABLE", enable)
    set_real(h, "FS_GCS_TIMEOUT", 3.0)
    h.send(
        h.dialect.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, POS_ONLY, 2.0, 0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    gcs_heartbeat(h)
    h.run(0.1)
    h.clear()
    h.run(2.5)  # silence below FS_GCS_TIMEOUT: the position target persists (holds there)
    assert h.node.mode.name == "GUIDED"
    h.run(1.0)
    assert h.node.mode.name == mode_after
    assert any("Failsafe: GCS connection lost" in t for t in h.texts())
    if mode_after == "LAND":
        assert h.run_until(lambda: not h.node.armed, 30.0)


def test_ardupilot_watches_sysid_mygcs_only_and_default_is_disabled():
    h = Harness(profile="ardupilot")
    gcs_heartbeat(h)
    h.run(0.05)
    guided_takeoff(h, 3.0)
    h.run(10.0)  # FS_GCS_ENABLE 0 (default): nothing happens
    assert h.node.mode.name == "GUIDED"
    gcs_heartbeat(h)
    set_int(h, "FS_GCS_ENABLE", 5)
    for _ in range(8):  # heartbeats from SYSID_MYGCS (255) keep it
        gcs_heartbeat(h)
        h.run(1.0)
    assert h.node.mode.name == "GUIDED"
    other = h.dialect.MAVLink(None, srcSystem=200, srcComponent=190)
    for _ in range(8):  # a heartbeat of type GCS but from another system id does not count
        h.send(h.dialect.MAVLink_heartbeat_message(MAV_TYPE_GCS, 8, 0, 0, 0, 3), mav=other)
        h.run(1.0)
    assert h.node.mode.name == "LAND"
