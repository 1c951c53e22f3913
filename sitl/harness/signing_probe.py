"""Asks a real ArduCopter, on a MAVLink port of its own, whether it enforces
MAVLink 2 signing: what an intruder's ground station (no key, or another
key) and the operator's (the key) get from it.

Used by tests/realsitl.rs (the signed flight), beside the commander, which
flies the vehicle on its SERIAL0. Run with the harness's venv. It connects
to ``--connect`` (ArduCopter SITL's SERIAL2, ``tcp:127.0.0.1:5763+10*I``:
channel 2, which enforces signing once a key is stored; ArduPilot always
accepts unsigned frames on channel 0), as sysid ``--gcs-sysid`` (not the
commander's 255, not the truth channel's 253), and:

1. reads the vehicle's frames for ``--listen-s`` and counts them signed
   (signature verified with the key), signed with another key, unsigned;
2. reads ``--param`` (a harmless one) signed with the key: its value v0;
3. unsigned, then signed with ``--wrong-passphrase``: PARAM_SET of the
   parameter to another value, COMMAND_LONG MAV_CMD_REQUEST_MESSAGE
   (AUTOPILOT_VERSION) and MAV_CMD_DO_SET_MODE to LOITER; waits
   ``--quiet-s`` for any answer (a PARAM_VALUE of the parameter with the
   new value, a COMMAND_ACK to us, an AUTOPILOT_VERSION, a LOITER
   heartbeat), then reads the parameter back signed with the key;
4. as the positive control, signed with the key: the same PARAM_SET (must
   be answered with the new value) and REQUEST_MESSAGE (must be acked and
   answered), then the parameter set back to v0 (the mode change is not
   repeated: the vehicle is flying the commander's mission).

Prints one JSON line with every count and answer; exit 0 once it ran (the
Rust test judges), 2 when the vehicle never answered the keyed read. No
swarmcore code is imported: the signatures are pymavlink's own. Every loop
is bounded by ``--max-s`` of wall time.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set first)
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_DO_SET_MODE = 176
MSG_AUTOPILOT_VERSION = 148
COPTER_LOITER = 5
MAV_PARAM_TYPE_REAL32 = 9


def key_of(passphrase: str) -> bytes:
    # As MAVProxy's `signing setup` and swarmcore's `[signing] passphrase`.
    return hashlib.sha256(passphrase.encode()).digest()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--sysid", type=int, required=True)
    ap.add_argument("--passphrase", required=True)
    ap.add_argument("--wrong-passphrase", required=True)
    ap.add_argument("--gcs-sysid", type=int, default=252)
    ap.add_argument("--gcs-compid", type=int, default=190)
    ap.add_argument("--param", default="MIS_RESTART")
    ap.add_argument("--listen-s", type=float, default=3.0)
    ap.add_argument("--quiet-s", type=float, default=2.5)
    ap.add_argument("--max-s", type=float, default=60.0)
    a = ap.parse_args()
    deadline = time.monotonic() + a.max_s
    key, wrong = key_of(a.passphrase), key_of(a.wrong_passphrase)
    out: dict = {"sysid": a.sysid, "connect": a.connect, "param": a.param}

    conn = None
    while conn is None and time.monotonic() < deadline:
        try:
            conn = mavutil.mavlink_connection(
                a.connect, source_system=a.gcs_sysid, source_component=a.gcs_compid, autoreconnect=False
            )
        except OSError:
            time.sleep(0.5)
    if conn is None:
        out["error"] = "cannot connect"
        print(json.dumps(out), flush=True)
        return 2
    counts = {"unsigned": 0}

    def allow_unsigned(_mav, _msgid) -> bool:
        # Taken (so it can be counted), never trusted: every check below
        # looks at m.get_signed().
        counts["unsigned"] += 1
        return True

    # Incoming frames are verified with the key; ours are signed with it
    # unless sent raw through one of the encoders below.
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=allow_unsigned)
    plain = mav.MAVLink(None, srcSystem=a.gcs_sysid, srcComponent=a.gcs_compid)
    plain.robust_parsing = True
    intruder = mav.MAVLink(None, srcSystem=a.gcs_sysid, srcComponent=a.gcs_compid)
    intruder.signing.secret_key = wrong
    intruder.signing.sign_outgoing = True
    intruder.signing.link_id = 7
    intruder.signing.timestamp = int((time.time() - 1420070400) * 100 * 1000)

    seen = {"signed": 0, "mode": None}

    def pump(seconds: float, want=None):
        """Reads frames for `seconds` (or until `want(m)` is true); returns
        the wanted message or None."""
        end = min(time.monotonic() + seconds, deadline)
        while time.monotonic() < end:
            m = conn.recv_match(blocking=True, timeout=0.1)
            if m is None or m.get_srcSystem() != a.sysid:
                continue
            if m.get_type() == "BAD_DATA":
                continue
            if m.get_signed():
                seen["signed"] += 1
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                seen["mode"] = m.custom_mode
            if want is not None and want(m):
                return m
        return None

    def send_with(enc, msg) -> None:
        conn.write(msg.pack(enc))

    def param_set(value: float):
        return mav.MAVLink_param_set_message(
            a.sysid, 1, a.param.encode(), value, MAV_PARAM_TYPE_REAL32
        )

    def request_version():
        return mav.MAVLink_command_long_message(
            a.sysid, 1, MAV_CMD_REQUEST_MESSAGE, 0, MSG_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
        )

    def loiter():
        return mav.MAVLink_command_long_message(
            a.sysid, 1, MAV_CMD_DO_SET_MODE, 0, 1, COPTER_LOITER, 0, 0, 0, 0, 0
        )

    def is_param(m, value=None) -> bool:
        if m.get_type() != "PARAM_VALUE":
            return False
        name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
        return name.rstrip("\x00") == a.param and (value is None or abs(m.param_value - value) < 1e-6)

    def is_ack(cmd):
        return lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd and m.target_system == a.gcs_sysid

    def read_param():
        for _ in range(3):
            conn.mav.param_request_read_send(a.sysid, 1, a.param.encode(), -1)
            m = pump(1.5, is_param)
            if m is not None:
                return float(m.param_value)
        return None

    # 1. The vehicle's own frames.
    pump(a.listen_s)
    sig = conn.mav.signing
    out["frames"] = {
        "good_signature": sig.goodsig_count,
        "bad_signature": sig.badsig_count,
        "unsigned": counts["unsigned"],
        "signed_messages": seen["signed"],
    }

    # 2. The parameter as it is.
    v0 = read_param()
    out["v0"] = v0
    if v0 is None:
        out["error"] = f"no PARAM_VALUE for a keyed read of {a.param}"
        print(json.dumps(out), flush=True)
        return 2
    other = 1.0 if v0 == 0.0 else 0.0
    out["other"] = other
    mode_before = seen["mode"]

    # 3. The intruders: unsigned, then another key.
    for name, enc in (("unsigned", plain), ("wrong_key", intruder)):
        r: dict = {}
        acks = []
        send_with(enc, param_set(other))
        send_with(enc, request_version())
        send_with(enc, loiter())
        end = time.monotonic() + a.quiet_s
        answered_param = False
        version = False
        while time.monotonic() < min(end, deadline):
            m = pump(end - time.monotonic(), lambda m: m.get_type() in ("COMMAND_ACK", "PARAM_VALUE", "AUTOPILOT_VERSION"))
            if m is None:
                break
            if m.get_type() == "COMMAND_ACK" and m.target_system == a.gcs_sysid:
                acks.append([m.command, m.result])
            elif is_param(m, other):
                answered_param = True
            elif m.get_type() == "AUTOPILOT_VERSION":
                version = True
        r["acks"] = acks
        r["param_value_with_new_value"] = answered_param
        r["autopilot_version"] = version
        r["param_after"] = read_param()
        r["mode_before"] = mode_before
        r["mode_after"] = seen["mode"]
        out[name] = r

    # 4. The operator's key: accepted.
    r = {}
    conn.mav.send(param_set(other))
    m = pump(3.0, lambda m: is_param(m, other))
    r["param_value_with_new_value"] = m is not None
    r["param_after"] = read_param()
    conn.mav.send(request_version())
    ack = pump(3.0, is_ack(MAV_CMD_REQUEST_MESSAGE))
    r["ack"] = None if ack is None else int(ack.result)
    # Back as it was.
    conn.mav.send(param_set(v0))
    r["restored"] = pump(3.0, lambda m: is_param(m, v0)) is not None
    out["right_key"] = r
    out["frames_total"] = {
        "good_signature": sig.goodsig_count,
        "bad_signature": sig.badsig_count,
        "unsigned": counts["unsigned"],
    }
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
