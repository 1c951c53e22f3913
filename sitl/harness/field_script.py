#!/usr/bin/env python3
"""An example field script for a running swarmcore commander (standard
library only): wait for the swarm to fly, send one UAV to a second target,
retarget the main group, hold and resume everyone, then print the events.

    swarmcore demo &                       # or: swarmcore run --config ...
    python3 sitl/harness/field_script.py --uav 3 --to 0,90

Every refusal comes back as HTTP 4xx with {"error": "..."}; this script
prints it and stops, as a field script should.
"""

import argparse
import json
import sys
import time
import urllib.error
import urllib.request


class Api:
    """A tiny client of the commander's HTTP API."""

    def __init__(self, base, token=None, timeout_s=5.0):
        self.base = base.rstrip("/")
        self.token = token
        self.timeout_s = timeout_s

    def call(self, method, path, body=None):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method)
        req.add_header("Content-Type", "application/json")
        if self.token:
            req.add_header("Authorization", "Bearer " + self.token)
        try:
            with urllib.request.urlopen(req, timeout=self.timeout_s) as r:
                return r.status, json.loads(r.read() or b"null")
        except urllib.error.HTTPError as e:
            raw = e.read()
            try:
                return e.code, json.loads(raw)
            except ValueError:
                return e.code, {"error": raw.decode(errors="replace")}

    def status(self):
        code, body = self.call("GET", "/v1/status")
        if code != 200:
            raise RuntimeError(f"status: HTTP {code}: {body}")
        return body

    def post(self, path, body=None):
        code, reply = self.call("POST", path, body or {})
        if code >= 400:
            raise RuntimeError(f"POST {path} {body}: HTTP {code}: {reply.get('error')}")
        return reply

    def wait(self, pred, timeout_s, what):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                st = self.status()
            except OSError:
                st = None
            if st is not None and pred(st):
                return st
            time.sleep(0.5)
        raise RuntimeError(f"timed out waiting for {what}")


def line(st):
    m = st["mission"]
    parts = [f"t={m['t_s']:.1f}s {m['phase']}"]
    for v in st["vehicles"]:
        d = v.get("distance_to_target_m")
        parts.append(f"#{v['sysid']} {v['state']} {'-' if d is None else f'{d:.0f}m'}")
    return " | ".join(parts)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--api", default="http://127.0.0.1:8710")
    ap.add_argument("--token", default=None)
    ap.add_argument("--uav", type=int, default=3, help="UAV to dispatch")
    ap.add_argument("--to", default="0,90", help="its new target NORTH,EAST")
    ap.add_argument("--timeout", type=float, default=120.0)
    a = ap.parse_args()
    api = Api(a.api, a.token)
    to = [float(x) for x in a.to.split(",")]
    try:
        st = api.wait(lambda s: s["mission"]["phase"] in ("flying", "waiting_start"), a.timeout, "the mission")
        if st["mission"]["phase"] == "waiting_start":
            api.post("/v1/start")
            st = api.wait(lambda s: s["mission"]["phase"] == "flying", a.timeout, "takeoff")
        print("flying:", line(st))
        reply = api.post("/v1/dispatch", {"uavs": [a.uav], "target": to})
        print(f"dispatched UAV {a.uav} to {to}: group {reply['group']}")
        time.sleep(3.0)
        api.post("/v1/hold")
        print("holding:", line(api.status()))
        time.sleep(2.0)
        api.post("/v1/resume")
        print("resumed:", line(api.status()))
        st = api.wait(lambda s: s["mission"]["phase"] == "done", a.timeout, "arrival")
        print("done:", line(st))
        for g in st["groups"]:
            print(f"  group {g['id']}: members {g['members']} target {g['target']} phase {g['phase']}")
    except RuntimeError as e:
        print("field script stopped:", e, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
