"""A ground station beside swarmcore, written with pymavlink: what a
QGroundControl or MAVProxy user on a `[[forward]]` endpoint does.

Used by tests/loopback/forward_gcs.rs. It connects to swarmcore's forward endpoint
(``--connect udpin:127.0.0.1:P`` when swarmcore sends to us, i.e. a
``udpout`` forward; ``udpout:127.0.0.1:P`` for a ``udpin`` forward), sends
its own GCS HEARTBEAT at 1 Hz as sysid 255 (QGC's default), and prints one
line per fact to stdout:

* ``seen S1,S2,...`` once a HEARTBEAT (of a vehicle, not a GCS) and a
  position (GLOBAL_POSITION_INT or LOCAL_POSITION_NED) came from every
  sysid of ``--sysids`` (``timeout`` and exit 2 if not within ``--seen-s``);
* after a stdin line ``mode SYSID CUSTOM_MODE``: sends COMMAND_LONG
  MAV_CMD_DO_SET_MODE to that sysid (component 1) once a second until its
  HEARTBEAT shows the mode, then prints ``mode_seen SYSID MODE ACK`` (ACK:
  the MAV_RESULT of the COMMAND_ACK it got, waited for up to 3 s after
  the request, or -1), or ``mode_timeout``;
* on stdin ``quit`` or EOF: a last line of JSON (what it saw) and exit 0.

Every loop is bounded by ``--max-s`` of wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set first)

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_CMD_DO_SET_MODE = 176
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1


def say(line: str) -> None:
    print(line, flush=True)


def stdin_lines(q: "queue.Queue[str]") -> None:
    for line in sys.stdin:
        q.put(line.strip())
    q.put("quit")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--sysids", required=True)
    ap.add_argument("--gcs-sysid", type=int, default=255)
    ap.add_argument("--gcs-compid", type=int, default=190)
    ap.add_argument("--seen-s", type=float, default=60.0)
    ap.add_argument("--max-s", type=float, default=240.0)
    a = ap.parse_args()
    want = sorted(int(s) for s in a.sysids.split(","))
    conn = mavutil.mavlink_connection(
        a.connect, source_system=a.gcs_sysid, source_component=a.gcs_compid, dialect="ardupilotmega"
    )
    cmds: "queue.Queue[str]" = queue.Queue()
    threading.Thread(target=stdin_lines, args=(cmds,), daemon=True).start()

    heartbeats: dict = {}
    positions: dict = {}
    modes: dict = {}
    frames: dict = {}
    acks: list = []
    start = time.monotonic()
    last_hb = 0.0
    seen_said = False
    pending = None  # (sysid, mode, last sent, ack result, deadline)
    while time.monotonic() - start < a.max_s:
        now = time.monotonic()
        if now - last_hb >= 1.0:
            last_hb = now
            conn.mav.heartbeat_send(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 4)
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None and m.get_type() != "BAD_DATA":
            s = m.get_srcSystem()
            frames[s] = frames.get(s, 0) + 1
            t = m.get_type()
            if t == "HEARTBEAT" and m.type != MAV_TYPE_GCS and m.autopilot != MAV_AUTOPILOT_INVALID:
                heartbeats[s] = heartbeats.get(s, 0) + 1
                modes[s] = m.custom_mode
            elif t in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"):
                positions[s] = positions.get(s, 0) + 1
            elif t == "COMMAND_ACK" and m.command == MAV_CMD_DO_SET_MODE:
                acks.append({"from": s, "result": m.result, "to": [m.target_system, m.target_component]})
                if pending is not None and pending[0] == s:
                    pending = (pending[0], pending[1], pending[2], m.result, pending[4])
        if not seen_said:
            if all(s in heartbeats and s in positions for s in want):
                seen_said = True
                say("seen " + ",".join(str(s) for s in want))
            elif now - start > a.seen_s:
                say("timeout heartbeats=%s positions=%s" % (sorted(heartbeats), sorted(positions)))
                return 2
        if pending is not None:
            sysid, mode, sent, ack, deadline = pending
            if modes.get(sysid) == mode and (ack >= 0 or now > deadline - 17.0):
                # The ack may follow the HEARTBEAT that shows the mode: wait
                # for it (up to 3 s after the first request's deadline start).
                say("mode_seen %d %d %d" % (sysid, mode, ack))
                pending = None
            elif now > deadline:
                say("mode_timeout %d %d" % (sysid, mode))
                pending = None
            elif now - sent >= 1.0 and modes.get(sysid) != mode:
                conn.mav.command_long_send(
                    sysid, 1, MAV_CMD_DO_SET_MODE, 0, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode, 0, 0, 0, 0, 0
                )
                pending = (sysid, mode, now, ack, deadline)
        try:
            line = cmds.get_nowait()
        except queue.Empty:
            continue
        if line == "quit":
            break
        parts = line.split()
        if len(parts) == 3 and parts[0] == "mode":
            pending = (int(parts[1]), int(parts[2]), 0.0, -1, now + 20.0)
    say(
        json.dumps(
            {
                "heartbeats": heartbeats,
                "positions": positions,
                "frames": frames,
                "modes": modes,
                "acks": acks,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
