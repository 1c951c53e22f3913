"""swarmcore run against three fake ArduCopters, checked on the wire.

Why: a GCS that speaks MAVLink only to our own autopilots can be wrong in
ways both sides agree on. Here pymavlink decodes every frame, and the fakes
answer as ArduCopter does (docs/PROTOCOL.md). One flight is shared by the tests of
this module (it takes tens of seconds); the tlog test, last, stops it.

The three fakes stand 5 m apart in the mission frame but their EKF origins
are 40 m apart, so each one's local frame differs from the others' by 40 m:
a commander that forgot the origin would send them 40 m off.
"""

from __future__ import annotations

import glob
import math
import os
import time
from pathlib import Path

import pytest

from conftest import MissionSpec, side_by_side_specs, start_run, to_mission
from fake_fleet import (
    CMD_COMPONENT_ARM_DISARM,
    CMD_DO_SET_MODE,
    CMD_NAV_TAKEOFF,
    CMD_REQUEST_MESSAGE,
    CMD_SET_MESSAGE_INTERVAL,
    GUIDED,
)

GCS_SYSID, GCS_COMPID = 255, 190
DOCUMENTED_MASKS = {3576, 3527, 3520}  # position, velocity, position + velocity
WITHHELD = 2  # sysid of the fake that withholds its first mode and arm acks


def streaming(v, n: int) -> bool:
    return len(v.setpoints()) >= n


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    specs = side_by_side_specs(3, origin_spacing_m=40.0, spacing_m=5.0)
    specs[WITHHELD - 1].withhold_acks = {CMD_DO_SET_MODE: 1, CMD_COMPONENT_ARM_DISARM: 1}
    mission = MissionSpec(target=(60.0, 5.0), cruise_alt_m=10.0, rate_hz=10.0)
    run = start_run(tmp_path_factory.mktemp("wire"), specs, mission)
    try:
        ok = all(v.wait_for(lambda v=v: streaming(v, 60), 75.0) for v in run.fleet)
        if not ok:
            counts = {v.sysid: len(v.setpoints()) for v in run.fleet}
            run.fail(f"not every fake got 60 setpoints within 75 s: {counts}")
        time.sleep(3.0)  # a few seconds of steady streaming for the rate tests
        yield run
    finally:
        run.commander.stop()
        run.fleet.stop()


def gcs_heartbeats(v, since=0.0):
    return [r for r in v.frames("HEARTBEAT", since=since) if r.msg.get_srcSystem() == GCS_SYSID]


def test_gcs_heartbeat_1hz_type_gcs_our_ids(flight):
    for v in flight.fleet:
        hbs = [r for r in v.frames("HEARTBEAT")]
        assert hbs, f"fake {v.sysid} never heard a heartbeat"
        for r in hbs:
            assert (r.msg.get_srcSystem(), r.msg.get_srcComponent()) == (GCS_SYSID, GCS_COMPID)
            assert r.msg.type == 6, "HEARTBEAT.type must be MAV_TYPE_GCS"
            assert r.msg.autopilot == 8, "HEARTBEAT.autopilot must be MAV_AUTOPILOT_INVALID"
        # rate over the steady part of the flight: skip the first 2 s
        steady = [r.t for r in hbs if r.t > hbs[0].t + 2.0]
        assert len(steady) >= 6, f"fake {v.sysid}: only {len(steady)} heartbeats in the steady window"
        rate = (len(steady) - 1) / (steady[-1] - steady[0])
        assert 0.8 <= rate <= 1.2, f"fake {v.sysid}: GCS heartbeat at {rate:.2f} Hz"


def test_position_messages_requested(flight):
    for v in flight.fleet:
        asked = {}
        for r in v.commands(CMD_SET_MESSAGE_INTERVAL):
            assert r.msg.target_system == v.sysid
            asked[int(r.msg.param1)] = r.msg.param2
        # LOCAL_POSITION_NED, flown on: at the control rate, 5 Hz or faster.
        # GLOBAL_POSITION_INT, which only derives a fallback EKF origin and
        # places a vehicle before it is Ready: 1 Hz or faster. Intervals in us.
        for msg_id, slowest_us in ((32, 200_000), (33, 1_000_000)):
            assert msg_id in asked, f"fake {v.sysid}: no SET_MESSAGE_INTERVAL for message {msg_id}: {asked}"
            assert 0 < asked[msg_id] <= slowest_us, f"fake {v.sysid}: interval {asked[msg_id]} us for {msg_id}"


def test_origin_requested(flight):
    for v in flight.fleet:
        reqs = [r for r in v.commands(CMD_REQUEST_MESSAGE) if int(r.msg.param1) == 49]
        assert reqs, f"fake {v.sysid}: GPS_GLOBAL_ORIGIN never requested with MAV_CMD_REQUEST_MESSAGE"
        assert all(r.msg.target_system == v.sysid for r in reqs)


def first(v, cmd, pred=lambda r: True):
    rs = [r for r in v.commands(cmd) if pred(r)]
    return rs[0] if rs else None


def test_mode_arm_takeoff_commands(flight):
    for v in flight.fleet:
        mode = first(v, CMD_DO_SET_MODE, lambda r: int(r.msg.param2) == GUIDED)
        arm = first(v, CMD_COMPONENT_ARM_DISARM, lambda r: r.msg.param1 == 1.0)
        takeoff = first(v, CMD_NAV_TAKEOFF)
        assert mode is not None, f"fake {v.sysid}: no DO_SET_MODE GUIDED"
        assert int(mode.msg.param1) & 1 == 1, "DO_SET_MODE param1 must enable custom mode"
        assert arm is not None, f"fake {v.sysid}: never armed"
        assert takeoff is not None, f"fake {v.sysid}: no NAV_TAKEOFF"
        assert 0.5 <= takeoff.msg.param7 <= flight.mission.cruise_alt_m + 0.5, takeoff.msg.param7
        for r in (mode, arm, takeoff):
            assert r.msg.target_system == v.sysid and r.msg.target_component in (0, 1)
            assert (r.msg.get_srcSystem(), r.msg.get_srcComponent()) == (GCS_SYSID, GCS_COMPID)
        # ArduCopter takes off only in GUIDED, armed: the order matters.
        assert mode.t <= arm.t <= takeoff.t, f"fake {v.sysid}: mode/arm/takeoff out of order"


def test_withheld_acks_are_retried_then_not_resent(flight):
    for v in flight.fleet:
        modes = v.commands(CMD_DO_SET_MODE)
        arms = [r for r in v.commands(CMD_COMPONENT_ARM_DISARM) if r.msg.param1 == 1.0]
        takeoffs = v.commands(CMD_NAV_TAKEOFF)
        if v.sysid == WITHHELD:
            # the first of each went unanswered: retried, with confirmation counting up
            assert len(modes) == 2, f"DO_SET_MODE to the withholding fake: {len(modes)} sent, want 2"
            assert len(arms) == 2, f"ARM to the withholding fake: {len(arms)} sent, want 2"
            for rs in (modes, arms):
                assert rs[1].msg.confirmation > rs[0].msg.confirmation
                assert rs[1].t - rs[0].t >= 0.3, "retried before the ack could have come back"
        else:
            assert len(modes) == 1, f"fake {v.sysid}: DO_SET_MODE re-sent after its ack ({len(modes)})"
            assert len(arms) == 1, f"fake {v.sysid}: ARM re-sent after its ack ({len(arms)})"
        assert len(takeoffs) == 1, f"fake {v.sysid}: NAV_TAKEOFF sent {len(takeoffs)} times"


def used_values(m):
    mask = int(m.type_mask)
    vals = []
    if mask & 7 != 7:
        vals += [m.x, m.y, m.z]
    if mask & 56 != 56:
        vals += [m.vx, m.vy, m.vz]
    return vals


def test_setpoints_addressed_framed_masked_finite(flight):
    for v in flight.fleet:
        sps = v.setpoints()
        assert sps
        for r in sps:
            m = r.msg
            assert (m.get_srcSystem(), m.get_srcComponent()) == (GCS_SYSID, GCS_COMPID)
            assert (m.target_system, m.target_component) == (v.sysid, 1), "setpoint addressed elsewhere"
            assert m.coordinate_frame == 1, f"coordinate_frame {m.coordinate_frame}, want MAV_FRAME_LOCAL_NED"
            assert int(m.type_mask) in DOCUMENTED_MASKS, f"type_mask {m.type_mask} is not a documented one"
            assert all(math.isfinite(x) for x in used_values(m)), f"non-finite setpoint {m}"


def position_setpoints(v, since=0.0):
    return [r for r in v.setpoints(since) if int(r.msg.type_mask) & 7 != 7]


def test_setpoints_in_each_vehicles_own_local_frame(flight):
    # A position setpoint is a short lead ahead of the vehicle: in its OWN
    # local frame it is near where that vehicle says it is.
    for v in flight.fleet:
        sps = position_setpoints(v)
        assert sps, f"fake {v.sysid}: no position setpoints"
        late = [r for r in sps if r.pos[2] < -2.0]  # airborne
        assert late, f"fake {v.sysid}: no setpoint while airborne"
        worst = max(math.dist((r.msg.x, r.msg.y), r.pos[:2]) for r in late)
        assert worst < 15.0, f"fake {v.sysid}: a setpoint {worst:.1f} m from the vehicle in its own frame"
    # The fakes stand side by side but their origins are 40 m apart: the raw
    # local setpoints differ by about the origin offset, the mission-frame
    # ones do not.
    spec = {s.sysid: s for s in flight.specs}
    t_check = min(position_setpoints(v)[-1].t for v in flight.fleet)
    last = {}
    for v in flight.fleet:
        before = [r for r in position_setpoints(v) if r.t <= t_check]
        last[v.sysid] = before[-1].msg
    for a, b in ((1, 2), (2, 3)):
        ma = to_mission(spec[a], (last[a].x, last[a].y, last[a].z))
        mb = to_mission(spec[b], (last[b].x, last[b].y, last[b].z))
        d_mission = math.dist(ma[:2], mb[:2])
        assert d_mission < 20.0, f"setpoints of {a} and {b} are {d_mission:.1f} m apart in the mission frame"
        raw_de = last[b].y - last[a].y
        mission_de = mb[1] - ma[1]
        assert abs(raw_de - (mission_de - 40.0)) < 1.0, (raw_de, mission_de)
        assert raw_de < -20.0, f"local setpoints of {a},{b} differ by {raw_de:.1f} m east: origin ignored?"


def inside(poly, p):
    n, e = p
    inside_ = False
    for (n1, e1), (n2, e2) in zip(poly, list(poly[1:]) + [poly[0]]):
        if (e1 > e) != (e2 > e):
            n_cross = n1 + (e - e1) * (n2 - n1) / (e2 - e1)
            if n < n_cross:
                inside_ = not inside_
    return inside_


def test_setpoints_inside_geofence_and_altitude_band(flight):
    spec = {s.sysid: s for s in flight.specs}
    for v in flight.fleet:
        for r in position_setpoints(v):
            m = to_mission(spec[v.sysid], (r.msg.x, r.msg.y, r.msg.z))
            assert inside(flight.mission.geofence, m[:2]), f"fake {v.sysid}: setpoint {m} outside the geofence"
            assert -m[2] <= 120.0 + 0.5, f"fake {v.sysid}: setpoint above the ceiling: {m}"


def test_setpoint_rate_is_the_configured_rate(flight):
    rate = flight.mission.rate_hz
    for v in flight.fleet:
        sps = v.setpoints()
        t_end = sps[-1].t
        window = [r for r in sps if r.t > t_end - 4.0]
        got = (len(window) - 1) / (window[-1].t - window[0].t)
        assert 0.8 * rate <= got <= 1.2 * rate, f"fake {v.sysid}: setpoints at {got:.1f} Hz, configured {rate}"


def test_vehicles_fly_toward_the_target(flight):
    # A user notices this one: the swarm leaves the pads toward (60, 5).
    spec = {s.sysid: s for s in flight.specs}
    for v in flight.fleet:
        n, e, d = to_mission(spec[v.sysid], v.state()["pos"])
        assert n > 3.0, f"fake {v.sysid} is at north {n:.1f} m: not flying to the target"
        assert -d > 3.0, f"fake {v.sysid} at altitude {-d:.1f} m"


def test_zz_tlog_holds_frames_both_ways(flight):
    from pymavlink import mavutil

    flight.commander.stop()
    found = glob.glob(os.path.join(str(flight.commander.workdir), "**", "mission.tlog"), recursive=True)
    assert found, f"no mission.tlog under {flight.commander.workdir}\n{flight.commander.logs()}"
    tlog = found[0]
    mlog = mavutil.mavlink_connection(tlog, dialect="ardupilotmega")
    by_src = {}
    n = 0
    bad = 0
    stamps = []
    for _ in range(2_000_000):  # bounded
        m = mlog.recv_msg()
        if m is None:
            break
        if m.get_type() == "BAD_DATA":
            bad += 1
            continue
        n += 1
        stamps.append(m._timestamp)
        by_src.setdefault(m.get_srcSystem(), set()).add(m.get_type())
    assert n > 100, f"{tlog}: only {n} frames"
    assert bad == 0, f"{tlog}: {bad} undecodable chunks"
    assert {"HEARTBEAT", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"} <= by_src.get(GCS_SYSID, set())
    for v in flight.fleet:
        assert {"HEARTBEAT", "LOCAL_POSITION_NED", "COMMAND_ACK"} <= by_src.get(v.sysid, set()), by_src
    now = time.time()
    assert all(now - 3600 < t <= now + 1 for t in stamps), "tlog timestamps are not UNIX time"
