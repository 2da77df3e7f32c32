"""Security edges over real UDP: with signing required an unsigned HEARTBEAT is no ground station;
SETUP_SIGNING only over a link signed with the current key (a rotation), refused with a reason
otherwise; a stream of SET_POSITION_TARGET_GLOBAL_INT does not flood STATUSTEXT."""

from __future__ import annotations

import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.signing import key_from_passphrase
from tests import endpoint_support
from tests.endpoint_support import SYSID, Vehicle, command, heartbeat_now, recv
from vehicle.operator.commander import Failsafe

vehicle, gcs = endpoint_support.vehicle, endpoint_support.gcs  # the fixtures

KEY = key_from_passphrase("current-key")
NEW_KEY = key_from_passphrase("rotated-key")
HOME_LAT, HOME_LON = 59.9005, 10.7005


def gcs_heartbeat(conn: Any) -> None:
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


@pytest.mark.parametrize("vehicle", [KEY], indirect=True)
def test_unsigned_heartbeats_do_not_hold_off_the_gcs_loss_failsafe(vehicle: Vehicle, gcs: Any) -> None:
    ep = vehicle.endpoint
    vehicle.converged()
    assert ep.params.set("FS_GCS_ENABLE", 1) is None and ep.params.set("FS_GCS_TIMEOUT", 0.5) is None
    gcs.setup_signing(KEY, sign_outgoing=True)
    assert command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    gcs_heartbeat(gcs)  # signed: a ground station is there
    heartbeat_now(gcs)
    gcs.mav.signing.sign_outgoing = False  # from now on anyone's unsigned heartbeats
    deadline = time.monotonic() + 5.0
    while not ep.commander.failsafes and time.monotonic() < deadline:
        gcs_heartbeat(gcs)
        ep.commander.check(time.monotonic(), ep.nav_snapshot(), False, 1.0)  # the loop's check
        gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
    assert ep.commander.failsafes == {Failsafe.GCS_LOSS}


@pytest.mark.parametrize("vehicle", [KEY], indirect=True)
def test_setup_signing_rotates_the_key_only_when_signed(vehicle: Vehicle, gcs: Any) -> None:
    recv(gcs, "HEARTBEAT")
    gcs.mav.setup_signing_send(SYSID, 1, list(NEW_KEY), 0)  # unsigned: refused
    assert recv(gcs, "STATUSTEXT").text == "signing setup refused: not signed with the key"
    gcs.setup_signing(KEY, sign_outgoing=True)
    assert command(gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION).result == 0
    gcs.mav.setup_signing_send(SYSID, 1, list(NEW_KEY), 0)
    gcs.setup_signing(NEW_KEY, sign_outgoing=True)  # as MAVProxy's "signing setup" does, at once
    assert recv(gcs, "STATUSTEXT").text == "signing key changed"  # signed with the new key
    vehicle.converged()
    assert command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    hb = recv(gcs, "HEARTBEAT")
    assert hb.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED  # and the vehicle signs with the new key


def test_setup_signing_on_a_vehicle_without_signing_is_refused(vehicle: Vehicle, gcs: Any) -> None:
    recv(gcs, "HEARTBEAT")
    gcs.mav.setup_signing_send(SYSID, 1, list(NEW_KEY), 0)
    assert recv(gcs, "STATUSTEXT").text == "signing setup refused: vehicle has no signing key"
    hb = recv(gcs, "HEARTBEAT")
    assert not hb.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED


def texts_until_marker(conn: Any) -> list[str]:
    """STATUSTEXTs until the answer to a marker request (the vehicle handles a client in order)."""
    conn.mav.command_long_send(SYSID, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 31337, 0, 0, 0, 0, 0, 0)
    out = []
    while True:
        m = conn.recv_match(type=["STATUSTEXT", "MESSAGE_INTERVAL"], blocking=True, timeout=5.0)
        assert m is not None, "no answer to the marker"
        if m.get_type() == "MESSAGE_INTERVAL" and m.message_id == 31337:
            return out
        if m.get_type() == "STATUSTEXT":
            out.append(m.text)


def test_a_stream_of_position_targets_does_not_flood_statustext(vehicle: Vehicle, gcs: Any) -> None:
    """Twenty identical setpoints (a stream at 10 Hz, as offboard clients send): flown once, said
    once; twenty refused ones: said once."""
    vehicle.converged()
    for _ in range(20):
        gcs.mav.set_position_target_global_int_send(0, SYSID, 1, mavlink.MAV_FRAME_GLOBAL_INT, 0,
                                                    round(HOME_LAT * 1e7), round(HOME_LON * 1e7), -5.0,
                                                    0, 0, 0, 0, 0, 0, 0, 0)
    texts = texts_until_marker(gcs)
    assert len(texts) == 1 and texts[0].startswith("going to N ")
    for _ in range(20):
        gcs.mav.set_position_target_global_int_send(0, SYSID, 1, mavlink.MAV_FRAME_LOCAL_NED, 0,
                                                    0, 0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert texts_until_marker(gcs) == ["position target: frame 1 not supported"]
