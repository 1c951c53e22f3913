"""Takeoff against a Copter whose 1 Hz heartbeat lags its climb.

Why: a real ArduCopter acks ARM and NAV_TAKEOFF at once, spools up for about
half a second and climbs; its next HEARTBEAT (1 Hz, the only one that shows
it armed) can come after the climb has begun. A GCS that measures the ground
height when it first SEES the vehicle armed then thinks the vehicle is lower
than it is and never confirms the takeoff: the swarm never flies.

Found by this harness (2026-12-13): `link::session` set `ground_z` on the
armed heartbeat, so the fake stopped at 10 m while the session waited for
10 m above a ground it measured at ~1.5 m, and the mission aborted at its
takeoff timeout. Fixed in the link the same day (the ground is recorded when
the arm command is sent); this test keeps it fixed.
"""

from conftest import MissionSpec, side_by_side_specs


def test_takeoff_confirmed_with_faithful_heartbeat_timing(make_run):
    specs = side_by_side_specs(2, origin_spacing_m=10.0, spacing_m=6.0, prompt_heartbeat=False)
    run = make_run(specs, MissionSpec(target=(40.0, 3.0)))
    ok = all(v.wait_for(lambda v=v: len(v.setpoints()) >= 20, 35.0) for v in run.fleet)
    assert ok, f"no setpoint stream after takeoff: { {v.sysid: (len(v.setpoints()), v.state()['pos']) for v in run.fleet} }"
