"""The example field script (sitl/harness/field_script.py, standard library
only) drives dispatch and hold against a live `swarmcore run`.

Why: field scripts are how operators steer a mission; the example must work
against the real binary, and its commands must reach the vehicles on the
wire (UAV 3 flies to its new target, the others to theirs).
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

from conftest import MissionSpec, side_by_side_specs, to_mission

SCRIPT = Path(__file__).resolve().parent.parent / "field_script.py"


def test_field_script_dispatches_and_holds(make_run):
    specs = side_by_side_specs(3, origin_spacing_m=20.0, spacing_m=5.0)
    mission = MissionSpec(target=(40.0, 5.0))
    run = make_run(specs, mission)
    spec = {s.sysid: s for s in specs}
    to = (0.0, 40.0)
    try:
        p = subprocess.run(
            [sys.executable, str(SCRIPT), "--api", f"http://127.0.0.1:{run.commander.api_port}",
             "--uav", "3", "--to", f"{to[0]},{to[1]}", "--timeout", "100"],
            capture_output=True, text=True, timeout=240,
        )
    except subprocess.TimeoutExpired:
        run.fail("the field script did not finish within 240 s")
    out = p.stdout + p.stderr
    if p.returncode != 0:
        run.fail(f"field script exited {p.returncode}:\n{out}")
    for word in ("dispatched UAV 3", "holding:", "resumed:", "done:"):
        assert word in out, f"field script output lacks {word!r}:\n{out}"
    # On the wire: UAV 3's last setpoint is at its new target, the others' at the group's.
    for v in run.fleet:
        last = [r for r in v.setpoints() if int(r.msg.type_mask) & 7 != 7][-1].msg
        m = to_mission(spec[v.sysid], (last.x, last.y, last.z))
        goal = to if v.sysid == 3 else mission.target
        d = math.dist(m[:2], goal)
        assert d < 12.0, f"UAV {v.sysid}'s last setpoint {m[:2]} is {d:.1f} m from its target {goal}"
    st = run.commander.status() or {}
    groups = {int(u): g["id"] for g in st.get("groups", []) for u in g.get("members", [])}
    assert groups.get(3) is not None and groups.get(3) != groups.get(1), f"UAV 3 not in a group of its own: {groups}"
