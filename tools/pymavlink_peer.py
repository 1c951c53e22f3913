#!/usr/bin/env python3
"""The peer for the README's link figures: pymavlink doing the link's
per-frame work on the same frames as `cargo bench --bench link`.

- parse: LOCAL_POSITION_NED and HEARTBEAT MAVLink 2 datagrams (one frame
  each, the bench's field values) through `mavlink.MAVLink.parse_buffer`,
  which checks the CRC and unpacks the fields, as our Decoder does;
- build: a SET_POSITION_TARGET_LOCAL_NED (position only, the type mask the
  link sends) made and serialized with `pack`, as our setpoint encoder does.

Prints microseconds of CPU time (process_time: what a loaded machine's
other work does not add) per frame, min / median / max over --runs runs of
--n frames each. Run it with the harness venv's python (the pinned
pymavlink of sitl/harness/requirements.txt, bootstrapped by
`cargo test --release --test loopback -- harness::` under target/harness-venv):

    target/harness-venv/bin/python tools/pymavlink_peer.py
"""

import argparse
import os
import statistics
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

# POSITION_TARGET_TYPEMASK: ignore velocity, acceleration and yaw (position only).
POSITION_ONLY = 0b0000_1101_1111_1000


def link(sysid):
    m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    m.robust_parsing = True
    return m


def frames():
    tx = link(1)
    lpos = tx.local_position_ned_encode(1000, 1.0, 2.0, -10.0, 0.5, 0.0, 0.0).pack(tx)
    hb = tx.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        4,
        mavlink.MAV_STATE_STANDBY,
    ).pack(tx)
    return bytes(lpos), bytes(hb)


def time_parse(datagram, n):
    rx = link(255)
    t0 = time.process_time()
    got = 0
    for _ in range(n):
        msgs = rx.parse_buffer(datagram)
        got += len(msgs or ())
    dt = time.process_time() - t0
    if got != n:
        raise SystemExit(f"parsed {got} of {n} frames")
    return dt * 1e6 / n


def time_build(n):
    gcs = link(255)
    gcs.srcComponent = 190
    t0 = time.process_time()
    size = 0
    for i in range(n):
        x = 1.0 + i * 1e-3
        msg = gcs.set_position_target_local_ned_encode(
            i, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
            x, 2.0, -10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        )
        size += len(msg.pack(gcs))
    dt = time.process_time() - t0
    if size == 0:
        raise SystemExit("nothing built")
    return dt * 1e6 / n


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="frames per run")
    ap.add_argument("--runs", type=int, default=5)
    a = ap.parse_args()
    lpos, hb = frames()
    cases = [
        ("parse LOCAL_POSITION_NED", lambda: time_parse(lpos, a.n)),
        ("parse HEARTBEAT", lambda: time_parse(hb, a.n)),
        ("build + serialize SET_POSITION_TARGET_LOCAL_NED", lambda: time_build(a.n)),
    ]
    load = os.getloadavg()[0]
    print(f"pymavlink peer: {a.runs} runs of {a.n} frames, load {load:.2f}")
    for name, run in cases:
        run()  # warm-up
        us = sorted(run() for _ in range(a.runs))
        print(f"{name}: min {us[0]:.2f} / median {statistics.median(us):.2f} / max {us[-1]:.2f} us per frame")


if __name__ == "__main__":
    main()
