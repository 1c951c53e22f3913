"""Faults a field sees, injected by the fakes, judged on the wire and the API.

Why: a lost link is a UAV failure the swarm must reconfigure around, and a
pilot who takes a vehicle over on RC must never be fought. Four fakes fly;
fake 4 goes silent (link cut both ways, it keeps hovering), is dropped, then
comes back and must be handled as configured (``rejoin = "auto"``: it flies
with the swarm again); fake 1 is then switched to LOITER by its "pilot" and
must never be switched back.
"""

from __future__ import annotations

import math
import time

from conftest import MissionSpec, side_by_side_specs, to_mission
from fake_fleet import CMD_DO_SET_MODE, GUIDED, LOITER

SILENT, PILOT = 4, 1


def vehicle_status(st: dict, sysid: int) -> dict:
    for v in st.get("vehicles", []):
        if int(v.get("sysid", -1)) == sysid:
            return v
    return {}


def words(v: dict) -> str:
    """Every string the status says about a vehicle, lower-cased, for
    tolerant matching of its lifecycle state ("lost", "preempted", ...)."""
    out = []
    for k, x in v.items():
        if isinstance(x, str):
            out.append(x.lower())
        elif isinstance(x, dict):
            out.append(words(x))
    return " ".join(out)


def is_lost(v: dict) -> bool:
    return v.get("link", {}).get("lost") is True or "lost" in words(v)


def group_members(st: dict):
    members = set()
    for g in st.get("groups", []):
        for m in g.get("members", g.get("uavs", [])):
            members.add(int(m))
    return members


def test_silent_dropped_back_rejoins_and_pilot_is_never_fought(make_run):
    specs = side_by_side_specs(4, origin_spacing_m=15.0, spacing_m=5.0)
    mission = MissionSpec(target=(80.0, 7.5), cruise_alt_m=10.0, link_timeout_s=3.0, rejoin="auto")
    run = make_run(specs, mission)
    fleet, cmd = run.fleet, run.commander
    spec = {s.sysid: s for s in specs}
    if not all(v.wait_for(lambda v=v: len(v.setpoints()) >= 40, 75.0) for v in fleet):
        run.fail("the fleet never streamed setpoints")
    st = cmd.wait_status(lambda s: {1, 2, 3, 4} <= group_members(s), 10.0)
    if st is None:
        run.fail(f"status never showed all four in a group: {cmd.status()}")

    # --- fake 4 goes silent: out of its group within the link timeout (the
    # commander may take it out earlier on stale telemetry), declared lost
    # once its heartbeat is older than the timeout, not before.
    t_cut = time.monotonic()
    fleet[SILENT].go_silent()
    st = cmd.wait_status(lambda s: SILENT not in group_members(s), mission.link_timeout_s + 1.0)
    if st is None:
        run.fail(f"fake {SILENT} still in a group {mission.link_timeout_s + 1.0} s after going silent: {cmd.status()}")
    st = cmd.wait_status(lambda s: is_lost(vehicle_status(s, SILENT)), mission.link_timeout_s + 1.5)
    t_lost = time.monotonic()
    if st is None:
        run.fail(f"fake {SILENT} not declared lost {mission.link_timeout_s + 1.5} s after going silent: {cmd.status()}")
    last_hb = fleet[SILENT].last_heartbeat_sent
    assert t_lost - last_hb >= mission.link_timeout_s - 0.3, (
        f"declared lost {t_lost - last_hb:.2f} s after its last heartbeat: before the link timeout (false loss)"
    )
    assert {1, 2, 3} <= group_members(st), "the others must stay in the swarm"
    # the others' setpoints carry on without it: they fly on, it is left behind
    hover = to_mission(spec[SILENT], fleet[SILENT].state()["pos"])
    time.sleep(4.0)
    for sysid in (1, 2, 3):
        r = [x for x in fleet[sysid].setpoints() if int(x.msg.type_mask) & 7 != 7][-1]
        m = to_mission(spec[sysid], (r.msg.x, r.msg.y, r.msg.z))
        assert m[0] > hover[0] + 5.0, f"fake {sysid}'s setpoint {m} is not leaving the lost one at {hover}"

    # --- fake 4 comes back: rejoin = auto, it flies with the swarm again
    t_back = time.monotonic()
    fleet[SILENT].come_back()
    st = cmd.wait_status(lambda s: SILENT in group_members(s), 15.0)
    if st is None:
        run.fail(f"fake {SILENT} came back but never rejoined (rejoin = auto): {cmd.status()}")
    ok = fleet[SILENT].wait_for(lambda: len(fleet[SILENT].setpoints(since=t_back)) >= 10, 10.0)
    assert ok, "no setpoints to the vehicle that came back"

    # --- fake 1's pilot switches it to LOITER: never switched back
    t_pilot = time.monotonic()
    fleet[PILOT].pilot_switch(LOITER)
    st = cmd.wait_status(lambda s: PILOT not in group_members(s), 5.0)
    if st is None:
        run.fail(f"fake {PILOT} switched to LOITER by its pilot but stayed in a group: {cmd.status()}")
    assert "preempt" in words(vehicle_status(st, PILOT)), vehicle_status(st, PILOT)
    time.sleep(6.0)
    fought = [
        r
        for r in fleet[PILOT].commands(CMD_DO_SET_MODE, since=t_pilot)
        if int(r.msg.param2) != LOITER
    ]
    fought += [r for r in fleet[PILOT].frames("SET_MODE", since=t_pilot)]
    assert not fought, f"the commander switched the pilot's vehicle back: {[str(r.msg) for r in fought]}"
    assert fleet[PILOT].state()["mode"] == LOITER
    # the rest still fly
    assert {2, 3} <= group_members(cmd.status() or {})
    assert all(math.isfinite(x) for x in fleet[2].state()["pos"])
    assert GUIDED == fleet[2].state()["mode"]
