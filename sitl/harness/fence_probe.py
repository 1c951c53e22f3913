"""Asks a real ArduCopter, on a MAVLink port of its own, which fence it
carries, then tries to fly it out of that fence.

Used by tests/realsitl.rs (the fence flight) once the commander that put
the fence on the copter has been killed. Run with the harness's venv. It
connects to ``--connect`` (ArduCopter SITL's SERIAL2,
``tcp:127.0.0.1:5763+10*I``) as sysid ``--gcs-sysid`` and:

1. reads the fence back over the mission protocol (MISSION_REQUEST_LIST
   of MAV_MISSION_TYPE_FENCE, each vertex by MISSION_REQUEST_INT), and its
   FENCE_ENABLE, FENCE_TYPE, FENCE_ACTION and FENCE_ALT_MAX;
2. flies the copter, in GUIDED, north at ``--speed`` m/s
   (SET_POSITION_TARGET_LOCAL_NED, velocity only, 2 Hz: ArduCopter refuses
   a GUIDED destination outside its fence, so a position target past it
   would not move it) until its mode is no longer GUIDED (its own fence
   action) or ``--push-s`` pass;
3. watches it for ``--watch-s`` more.

Prints one JSON line: the vertices, the parameters, the modes seen (with
the time), the STATUSTEXTs, and the track (time, lat, lon, height above
home every 0.5 s). Exit 0 once it ran (the Rust test judges), 2 when the
vehicle never answered the read-back. No swarmcore code is imported.
Every loop is bounded by ``--max-s`` of wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set first)
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

FENCE = 1  # MAV_MISSION_TYPE_FENCE
PARAMS = ("FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION", "FENCE_ALT_MAX")
COPTER_GUIDED = 4
MAV_CMD_DO_SET_MODE = 176
# Velocity only (ignore position, acceleration, yaw, yaw rate).
VELOCITY_ONLY = 0b0000_1101_1100_0111


def recv(link, types, until: float):
    """The next message of `types` before the wall time `until`, or None."""
    while time.monotonic() < until:
        m = link.recv_match(type=list(types), blocking=True, timeout=0.2)
        if m is not None and m.get_srcSystem() == link.target_system:
            return m
    return None


def read_fence(link, deadline: float):
    """The fence's vertices [lat_e7, lon_e7, command], or None if unanswered."""
    for _ in range(5):
        link.mav.mission_request_list_send(link.target_system, link.target_component, FENCE)
        c = recv(link, ["MISSION_COUNT"], min(deadline, time.monotonic() + 2.0))
        if c is not None and c.mission_type == FENCE:
            break
    else:
        return None
    vertices = []
    for seq in range(c.count):
        item = None
        for _ in range(5):
            link.mav.mission_request_int_send(link.target_system, link.target_component, seq, FENCE)
            item = recv(link, ["MISSION_ITEM_INT"], min(deadline, time.monotonic() + 2.0))
            if item is not None and item.seq == seq and item.mission_type == FENCE:
                break
            item = None
        if item is None:
            return None
        vertices.append([item.x, item.y, item.command])
    link.mav.mission_ack_send(link.target_system, link.target_component, 0, FENCE)
    return vertices


def read_params(link, deadline: float) -> dict:
    out = {}
    for name in PARAMS:
        for _ in range(5):
            link.mav.param_request_read_send(link.target_system, link.target_component, name.encode(), -1)
            p = recv(link, ["PARAM_VALUE"], min(deadline, time.monotonic() + 1.5))
            if p is not None and p.param_id == name:
                out[name] = p.param_value
                break
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--sysid", type=int, required=True)
    ap.add_argument("--gcs-sysid", type=int, default=252)
    ap.add_argument("--speed", type=float, default=5.0)
    ap.add_argument("--push-s", type=float, default=40.0)
    ap.add_argument("--watch-s", type=float, default=20.0)
    ap.add_argument("--max-s", type=float, default=110.0)
    a = ap.parse_args()
    deadline = time.monotonic() + a.max_s
    link = mavutil.mavlink_connection(a.connect, source_system=a.gcs_sysid, source_component=190)
    link.target_system = a.sysid
    link.target_component = 1
    if recv(link, ["HEARTBEAT"], deadline) is None:
        print(json.dumps({"error": "no heartbeat"}))
        return 2
    vertices = read_fence(link, deadline)
    params = read_params(link, deadline)
    if vertices is None:
        print(json.dumps({"error": "no fence read-back", "params": params}))
        return 2
    link.mav.command_long_send(
        a.sysid, 1, MAV_CMD_DO_SET_MODE, 0, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_GUIDED, 0, 0, 0, 0, 0
    )
    t0 = time.monotonic()
    modes, texts, track = [], [], []
    mode, left_guided, last_sp, last_sample = None, None, 0.0, 0.0
    fix = None
    while time.monotonic() < deadline:
        now = time.monotonic()
        if left_guided is None and now - t0 > a.push_s:
            break
        if left_guided is not None and now - left_guided > a.watch_s:
            break
        if left_guided is None and now - last_sp >= 0.5:
            last_sp = now
            link.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            link.mav.set_position_target_local_ned_send(
                0, a.sysid, 1, mav.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY, 0, 0, 0, a.speed, 0, 0, 0, 0, 0, 0, 0
            )
        m = recv(link, ["HEARTBEAT", "STATUSTEXT", "GLOBAL_POSITION_INT", "COMMAND_ACK"], now + 0.2)
        if m is None:
            continue
        kind = m.get_type()
        if kind == "HEARTBEAT" and m.custom_mode != mode:
            mode = m.custom_mode
            modes.append([round(now - t0, 2), mode])
            if mode != COPTER_GUIDED and len(modes) > 1 and left_guided is None:
                left_guided = now
        elif kind == "STATUSTEXT":
            texts.append([round(now - t0, 2), m.text])
        elif kind == "COMMAND_ACK":
            texts.append([round(now - t0, 2), f"COMMAND_ACK {m.command} result {m.result}"])
        elif kind == "GLOBAL_POSITION_INT":
            fix = [m.lat, m.lon, m.relative_alt / 1000.0]
        if fix is not None and now - last_sample >= 0.5:
            last_sample = now
            track.append([round(now - t0, 2), *fix])
    print(json.dumps({"fence": vertices, "params": params, "modes": modes, "texts": texts, "track": track}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
