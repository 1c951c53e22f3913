"""MAVLink 2 signing, checked by pymavlink's own verifier.

Why: a signature only our own code accepts is not a signature. The key is
configured as a passphrase (SHA-256, as MAVProxy derives it); every setpoint
the fakes receive must verify with that key in pymavlink and fail with any
other.
"""

from __future__ import annotations

from conftest import MissionSpec, side_by_side_specs
from fake_fleet import passphrase_key, verify_signed

PASSPHRASE = "harness-signing-passphrase"


def test_signed_setpoints_verify_with_pymavlink(make_run):
    specs = side_by_side_specs(2, origin_spacing_m=10.0, spacing_m=5.0)
    key = passphrase_key(PASSPHRASE)
    for s in specs:
        s.signing_key = key  # the vehicles sign too, as a signed fleet does
    run = make_run(specs, MissionSpec(target=(40.0, 2.5), signing_passphrase=PASSPHRASE))
    if not all(v.wait_for(lambda v=v: len(v.setpoints()) >= 30, 75.0) for v in run.fleet):
        run.fail(f"no setpoint stream: { {v.sysid: len(v.setpoints()) for v in run.fleet} }")
    for v in run.fleet:
        raws = [r.raw for r in v.setpoints()]
        good, bad, unsigned = verify_signed(raws, key)
        assert (bad, unsigned) == (0, 0), f"fake {v.sysid}: {bad} bad and {unsigned} unsigned of {len(raws)} setpoints"
        assert good == len(raws)
        g2, b2, _ = verify_signed(raws, passphrase_key("not-the-key"))
        assert g2 == 0 and b2 == len(raws), "setpoints verify with the wrong key: signature is not checked"
        hbs = [r.raw for r in v.frames("HEARTBEAT")]
        assert verify_signed(hbs, key)[0] == len(hbs), "GCS heartbeats must be signed too"
