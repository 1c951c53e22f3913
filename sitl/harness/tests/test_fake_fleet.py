"""The fake vehicles themselves, checked against a pymavlink GCS.

Why: every swarmcore assertion in this harness rests on the fakes behaving
like ArduCopter on the wire; these tests hold the fakes to that with
pymavlink on both ends and no swarmcore at all.
"""

import math
import time

from fake_fleet import (
    CMD_COMPONENT_ARM_DISARM,
    CMD_DO_SET_MODE,
    CMD_NAV_TAKEOFF,
    CMD_REQUEST_MESSAGE,
    CMD_SET_MESSAGE_INTERVAL,
    GUIDED,
    LOITER,
    RTL,
    MAV_RESULT_ACCEPTED,
    BASE_ORIGIN,
    FakeFleet,
    VehicleSpec,
    free_udp_port,
    passphrase_key,
    verify_signed,
)
from pymavlink import mavutil


def gcs(port):
    return mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="ardupilotmega"
    )


def recv_until(conn, pred, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(blocking=True, timeout=0.1)
        if m is not None and pred(m):
            return m
    return None


def command(conn, sysid, cmd, params, timeout_s=2.0):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(sysid, 1, cmd, 0, *p)
    return recv_until(conn, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd and m.get_srcSystem() == sysid, timeout_s)


def test_fake_answers_like_a_copter_and_flies_setpoints():
    port = free_udp_port()
    g = gcs(port)
    origin = BASE_ORIGIN.ned_to_geodetic((0.0, 40.0, 0.0))
    with FakeFleet([VehicleSpec(sysid=7, port=port, origin=origin, takeoff_spoolup_s=0.2)]) as fleet:
        hb = recv_until(g, lambda m: m.get_type() == "HEARTBEAT", 3.0)
        assert hb is not None and hb.get_srcSystem() == 7 and hb.autopilot == 3
        # nothing but heartbeat/sys_status streams before it is asked
        assert recv_until(g, lambda m: m.get_type() == "LOCAL_POSITION_NED", 0.5) is None
        ack = command(g, 7, CMD_SET_MESSAGE_INTERVAL, [32, 100000])
        assert ack is not None and ack.result == MAV_RESULT_ACCEPTED
        assert recv_until(g, lambda m: m.get_type() == "LOCAL_POSITION_NED", 1.0) is not None
        g.mav.command_long_send(7, 1, CMD_REQUEST_MESSAGE, 0, 49, 0, 0, 0, 0, 0, 0)
        o = recv_until(g, lambda m: m.get_type() == "GPS_GLOBAL_ORIGIN", 2.0)
        assert o is not None and abs(o.latitude / 1e7 - origin.lat_deg) < 1e-6
        assert command(g, 7, CMD_DO_SET_MODE, [1, GUIDED]).result == 0
        assert command(g, 7, CMD_COMPONENT_ARM_DISARM, [1]).result == 0
        assert command(g, 7, CMD_NAV_TAKEOFF, [0, 0, 0, 0, 0, 0, 5.0]).result == 0
        v = fleet[7]
        assert v.wait_for(lambda: v.state()["pos"][2] < -4.8, 8.0)
        for _ in range(60):
            g.mav.set_position_target_local_ned_send(0, 7, 1, 1, 3576, 10.0, 0.0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0)
            time.sleep(0.05)
        assert v.wait_for(lambda: math.dist(v.state()["pos"], [10.0, 0.0, -5.0]) < 1.0, 10.0)
        # commands were recorded
        assert [r.msg.command for r in v.commands()][:1] == [CMD_SET_MESSAGE_INTERVAL]
        assert len(v.setpoints()) >= 50
        v.pilot_switch(LOITER)
        hb = recv_until(g, lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == LOITER, 2.5)
        assert hb is not None
    g.close()


def test_withheld_ack_and_silence():
    port = free_udp_port()
    g = gcs(port)
    with FakeFleet([VehicleSpec(sysid=3, port=port, withhold_acks={CMD_DO_SET_MODE: 1})]) as fleet:
        assert recv_until(g, lambda m: m.get_type() == "HEARTBEAT", 3.0) is not None
        assert command(g, 3, CMD_DO_SET_MODE, [1, GUIDED], timeout_s=1.0) is None
        assert fleet[3].state()["mode"] != GUIDED
        assert command(g, 3, CMD_DO_SET_MODE, [1, GUIDED]).result == 0
        fleet[3].go_silent()
        time.sleep(0.3)
        while g.recv_match(blocking=False) is not None:
            pass
        assert recv_until(g, lambda m: m.get_srcSystem() == 3, 1.5) is None
        fleet[3].come_back()
        assert recv_until(g, lambda m: m.get_type() == "HEARTBEAT", 2.5) is not None
    g.close()


def test_signature_verifier_uses_the_key():
    port = free_udp_port()
    g = gcs(port)
    key = passphrase_key("swarm")
    with FakeFleet([VehicleSpec(sysid=4, port=port, signing_key=key)]):
        frames = []
        deadline = time.monotonic() + 3.0
        while len(frames) < 2 and time.monotonic() < deadline:
            m = g.recv_match(blocking=True, timeout=0.2)
            if m is not None and m.get_type() == "HEARTBEAT":
                frames.append(bytes(m.get_msgbuf()))
        assert len(frames) == 2
        assert verify_signed(frames, key) == (2, 0, 0)
        good, bad, _ = verify_signed(frames, passphrase_key("other"))
        assert good == 0 and bad == 2
    g.close()


def fence_square(half_m):
    """(lat_e7, lon_e7) of a square ``half_m`` either side of BASE_ORIGIN."""
    out = []
    for n, e in [(-1, -1), (-1, 1), (1, 1), (1, -1)]:
        g = BASE_ORIGIN.ned_to_geodetic((n * half_m, e * half_m, 0.0))
        out.append((int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7))))
    return out


def is_from(sysid, mtype):
    return lambda m: m.get_type() == mtype and m.get_srcSystem() == sysid


def upload_fence(g, sysid, vertices):
    """Plays the commander's upload: MISSION_COUNT, an item per request; the final ack."""
    g.mav.mission_count_send(sysid, 1, len(vertices), 1)
    for _ in range(len(vertices) + 1):
        m = recv_until(
            g, lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK") and m.get_srcSystem() == sysid, 2.0
        )
        assert m is not None and m.mission_type == 1
        if m.get_type() == "MISSION_ACK":
            return m
        x, y = vertices[m.seq]
        g.mav.mission_item_int_send(sysid, 1, m.seq, 0, 5001, 0, 0, len(vertices), 0, 0, 0, x, y, 0.0, 1)
    return None


def download_fence(g, sysid):
    g.mav.mission_request_list_send(sysid, 1, 1)
    c = recv_until(g, is_from(sysid, "MISSION_COUNT"), 2.0)
    assert c is not None and c.mission_type == 1
    items = []
    for seq in range(c.count):
        g.mav.mission_request_int_send(sysid, 1, seq, 1)
        it = recv_until(g, lambda m: is_from(sysid, "MISSION_ITEM_INT")(m) and m.seq == seq, 2.0)
        assert it is not None
        items.append(it)
    g.mav.mission_ack_send(sysid, 1, 0, 1)
    return items


def param_set(g, sysid, name, value, ptype):
    g.mav.param_set_send(sysid, 1, name.encode(), value, ptype)
    return recv_until(g, lambda m: is_from(sysid, "PARAM_VALUE")(m) and m.param_id == name, 1.0)


def test_fake_takes_a_fence_reads_it_back_and_returns_when_flown_past_it():
    port = free_udp_port()
    g = gcs(port)
    with FakeFleet([VehicleSpec(sysid=5, port=port, takeoff_spoolup_s=0.2)]) as fleet:
        assert recv_until(g, lambda m: m.get_type() == "HEARTBEAT", 3.0) is not None
        square = fence_square(20.0)
        ack = upload_fence(g, 5, square)
        assert ack is not None and ack.type == 0
        back = download_fence(g, 5)
        assert [(i.seq, i.command, i.frame, i.param1, i.x, i.y) for i in back] == [
            (k, 5001, 0, 4.0, x, y) for k, (x, y) in enumerate(square)
        ]
        assert fleet[5].fence_items()[0][9:11] == square[0]
        # INT8 (2) as plain floats, FENCE_ALT_MAX REAL32 (9), each echoed.
        sets = [("FENCE_TYPE", 5.0, 2), ("FENCE_ALT_MAX", 30.0, 9), ("FENCE_ACTION", 1.0, 2), ("FENCE_ENABLE", 1.0, 2)]
        for name, value, ptype in sets:
            pv = param_set(g, 5, name, value, ptype)
            assert pv is not None and (pv.param_value, pv.param_type) == (value, ptype), name
        assert param_set(g, 5, "NO_SUCH_PARAM", 1.0, 2) is None
        assert command(g, 5, CMD_DO_SET_MODE, [1, GUIDED]).result == 0
        assert command(g, 5, CMD_COMPONENT_ARM_DISARM, [1]).result == 0
        assert command(g, 5, CMD_NAV_TAKEOFF, [0, 0, 0, 0, 0, 0, 5.0]).result == 0
        v = fleet[5]
        assert v.wait_for(lambda: v.state()["pos"][2] < -4.8, 8.0)
        text = None
        deadline = time.monotonic() + 10.0
        while text is None and time.monotonic() < deadline:
            g.mav.set_position_target_local_ned_send(0, 5, 1, 1, 3576, 50.0, 0.0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0)
            text = recv_until(g, lambda m: is_from(5, "STATUSTEXT")(m) and m.text == "Fence Breached", 0.05)
        assert text is not None
        assert v.state()["mode"] == RTL
        assert v.state()["pos"][0] < 25.0
    g.close()
