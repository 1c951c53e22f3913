#!/usr/bin/env python3
"""Record a real autopilot's response to the setpoints swarmcore sends.

One vehicle (ArduCopter SITL or PX4 SITL, already running and sending to
ENDPOINT) is taken up to 10 m, then driven at 10 Hz with
SET_POSITION_TARGET_LOCAL_NED exactly as swarmcore's commander sends it
(MAV_FRAME_LOCAL_NED, type_mask 3576 for a position, 3520 for position +
velocity feed-forward, addressed (sysid, 1)):

  step:   a fixed target 20 m north of where the vehicle hovers, 20 s;
  moving: a target starting at the vehicle and moving north at 2.5 m/s with
          that velocity as feed-forward for 20 s, then standing still (velocity
          zero) at its last point for 10 s.

Every LOCAL_POSITION_NED is written to one CSV per phase
(OUT/<autopilot>-step.csv, OUT/<autopilot>-moving.csv) with the setpoint in
force when it arrived, all relative to the hover point at the start of the
phase (north, east, down, metres; host monotonic seconds since the phase
started). Nothing of swarmcore is imported: this is what the commander's
wire format asks of a vehicle, spoken by pymavlink.

  python record_response.py --autopilot ardupilot --endpoint udpin:127.0.0.1:16020 --out DIR
  python record_response.py --autopilot px4 --endpoint udpin:127.0.0.1:14549 --sysid 21 --out DIR
"""

import argparse
import csv
import os
import sys
import time

from pymavlink import mavutil

MASK_POSITION = 3576
MASK_POSITION_VELOCITY = 3520
RATE_HZ = 10.0
ALT_M = 10.0
COPTER_GUIDED = 4
PX4_OFFBOARD_MAIN = 6


class Vehicle:
    def __init__(self, endpoint, sysid, autopilot):
        self.m = mavutil.mavlink_connection(endpoint, source_system=255, source_component=190)
        self.sysid = sysid
        self.autopilot = autopilot
        self.t0 = time.monotonic()
        self.pos = None  # (t, n, e, d, vn, ve, vd)
        self.armed = False
        self.custom_mode = None
        self.last_hb = 0.0

    def gcs_heartbeat(self):
        now = time.monotonic()
        if now - self.last_hb >= 1.0:
            self.m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self.last_hb = now

    def pump(self, until_s, on_pos=None):
        """Reads frames until monotonic time until_s, keeping state."""
        while True:
            self.gcs_heartbeat()
            left = until_s - time.monotonic()
            if left <= 0:
                return
            msg = self.m.recv_match(blocking=True, timeout=min(left, 0.05))
            if msg is None:
                continue
            if msg.get_srcSystem() != self.sysid:
                continue
            t = msg.get_type()
            if t == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.custom_mode = msg.custom_mode
            elif t == "LOCAL_POSITION_NED":
                self.pos = (time.monotonic(), msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
                if on_pos is not None:
                    on_pos(self.pos)
            elif t == "STATUSTEXT":
                print(f"[{self.autopilot}] {msg.text}", file=sys.stderr)

    def command(self, cmd, *params):
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(self.sysid, 1, cmd, 0, *p)

    def ack(self, cmd, timeout_s):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.gcs_heartbeat()
            msg = self.m.recv_match(type=["COMMAND_ACK", "HEARTBEAT", "LOCAL_POSITION_NED", "STATUSTEXT"],
                                    blocking=True, timeout=0.1)
            if msg is None or msg.get_srcSystem() != self.sysid:
                continue
            if msg.get_type() == "LOCAL_POSITION_NED":
                self.pos = (time.monotonic(), msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
            elif msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.custom_mode = msg.custom_mode
            elif msg.get_type() == "STATUSTEXT":
                print(f"[{self.autopilot}] {msg.text}", file=sys.stderr)
            elif msg.command == cmd:
                return msg.result
        return None

    def setpoint(self, mask, n, e, d, vn=0.0, ve=0.0, vd=0.0):
        boot_ms = int((time.monotonic() - self.t0) * 1000) & 0xFFFFFFFF
        self.m.mav.set_position_target_local_ned_send(
            boot_ms, self.sysid, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, mask,
            n, e, d, vn, ve, vd, 0.0, 0.0, 0.0, 0.0, 0.0)


def wait_heartbeat(v, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v.gcs_heartbeat()
        msg = v.m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if msg is not None and msg.get_srcSystem() == v.sysid and msg.get_srcComponent() == 1:
            return
    sys.exit(f"no heartbeat from sysid {v.sysid} in {timeout_s} s")


def request_streams(v):
    # LOCAL_POSITION_NED (32) at 20 Hz; the commander asks for >= 5 Hz, the
    # recording wants the shape of the response.
    for _ in range(3):
        v.command(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 50000)
        if v.ack(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 2.0) == 0:
            return
    print("SET_MESSAGE_INTERVAL not acknowledged; relying on the default stream", file=sys.stderr)


def wait_pos(v, timeout_s):
    end = time.monotonic() + timeout_s
    while v.pos is None and time.monotonic() < end:
        v.pump(time.monotonic() + 0.2)
    if v.pos is None:
        sys.exit("no LOCAL_POSITION_NED")


def takeoff_ardupilot(v, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_GUIDED)
        v.ack(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1.0)
        v.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if v.ack(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 2.0) == 0:
            v.command(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, ALT_M)
            if v.ack(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 2.0) == 0:
                break
        v.pump(time.monotonic() + 2.0)
    else:
        sys.exit("ArduCopter never armed and took off")
    while time.monotonic() < end:
        v.pump(time.monotonic() + 0.2)
        if v.pos is not None and -v.pos[3] > ALT_M - 0.3:
            return
    sys.exit("ArduCopter never reached 10 m")


def takeoff_px4(v, timeout_s):
    wait_pos(v, 30.0)
    n0, e0 = v.pos[1], v.pos[2]
    end = time.monotonic() + timeout_s
    next_cmd = 0.0

    def stream_for(dt):
        stop = time.monotonic() + dt
        while time.monotonic() < stop:
            v.setpoint(MASK_POSITION, n0, e0, -ALT_M)
            v.pump(time.monotonic() + 1.0 / RATE_HZ)

    stream_for(1.5)
    while time.monotonic() < end:
        stream_for(0.3)
        if v.armed and v.custom_mode is not None and (v.custom_mode >> 16) & 0xFF == PX4_OFFBOARD_MAIN:
            break
        if time.monotonic() >= next_cmd:
            next_cmd = time.monotonic() + 2.0
            v.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                      PX4_OFFBOARD_MAIN)
            v.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    else:
        sys.exit("PX4 never armed in OFFBOARD")
    while time.monotonic() < end:
        stream_for(0.2)
        if -v.pos[3] > ALT_M - 0.3:
            return n0, e0
    sys.exit("PX4 never reached 10 m")


def settle(v, n, e, seconds):
    stop = time.monotonic() + seconds
    while time.monotonic() < stop:
        v.setpoint(MASK_POSITION, n, e, -ALT_M)
        v.pump(time.monotonic() + 1.0 / RATE_HZ)


def run_phase(v, path, duration_s, target_at):
    """Streams target_at(t) -> (mask, n, e, d, vn, ve, vd) at 10 Hz for duration_s,
    recording every LOCAL_POSITION_NED relative to the start hover point."""
    p0 = v.pos
    n0, e0, d0 = p0[1], p0[2], -ALT_M
    start = time.monotonic()
    current = [None]
    rows = []

    def on_pos(p):
        sp = current[0]
        if sp is None:
            return
        rows.append([round(p[0] - start, 4), sp[0], round(sp[1] - n0, 4), round(sp[2] - e0, 4), round(sp[3] - d0, 4),
                     round(sp[4], 4), round(sp[5], 4), round(sp[6], 4), round(p[1] - n0, 4), round(p[2] - e0, 4),
                     round(p[3] - d0, 4), round(p[4], 4), round(p[5], 4), round(p[6], 4)])

    k = 0
    while True:
        tick = start + k / RATE_HZ
        if tick - start > duration_s:
            break
        v.pump(tick, on_pos)
        mask, dn, de, dd, vn, ve, vd = target_at(tick - start)
        sp = (mask, n0 + dn, e0 + de, d0 + dd, vn, ve, vd)
        v.setpoint(*sp)
        current[0] = sp
        k += 1
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "mask", "sp_n", "sp_e", "sp_d", "sp_vn", "sp_ve", "sp_vd", "n", "e", "d", "vn", "ve", "vd"])
        w.writerows(rows)
    print(f"wrote {path}: {len(rows)} samples", file=sys.stderr)
    return n0, e0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--autopilot", choices=["ardupilot", "px4"], required=True)
    ap.add_argument("--endpoint", required=True)
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--out", required=True)
    ap.add_argument("--boot-timeout", type=float, default=150.0)
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    v = Vehicle(a.endpoint, a.sysid, a.autopilot)
    wait_heartbeat(v, 60.0)
    request_streams(v)
    # ArduCopter sends no LOCAL_POSITION_NED until its EKF has an origin (~30-40 s)
    wait_pos(v, a.boot_timeout)
    if a.autopilot == "ardupilot":
        takeoff_ardupilot(v, a.boot_timeout)
    else:
        takeoff_px4(v, a.boot_timeout)
    settle(v, v.pos[1], v.pos[2], 5.0)
    n, e = v.pos[1], v.pos[2]
    settle(v, n, e, 3.0)
    run_phase(v, os.path.join(a.out, f"{a.autopilot}-step.csv"), 20.0,
              lambda t: (MASK_POSITION, 20.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    settle(v, v.pos[1], v.pos[2], 5.0)

    def moving(t):
        if t < 20.0:
            return (MASK_POSITION_VELOCITY, 2.5 * t, 0.0, 0.0, 2.5, 0.0, 0.0)
        return (MASK_POSITION_VELOCITY, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    run_phase(v, os.path.join(a.out, f"{a.autopilot}-moving.csv"), 30.0, moving)
    settle(v, v.pos[1], v.pos[2], 2.0)


if __name__ == "__main__":
    main()
