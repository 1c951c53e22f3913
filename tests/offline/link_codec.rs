//! Codec: MAVLink 1 and 2 input, signing round trip (and against
//! rust-mavlink's own verifier), hostile datagrams never panic.

use mavlink::dialects::ardupilotmega::*;
use proptest::prelude::*;
use swarmcore::link::codec::{signing_timestamp, Encoder};
use swarmcore::link::{
    encode_v2, Decoder, Lifecycle, MavMessage, Session, SessionConfig, SignatureStatus, SigningConfig,
    SigningKey,
};

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 4,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}

fn now_unix_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

fn signed(key: &SigningKey, n: usize) -> Vec<Vec<u8>> {
    let mut enc = Encoder::new(1, 1);
    enc.set_signing(Some(SigningConfig::new(key.clone())));
    let t = now_unix_us();
    (0..n).map(|i| enc.encode(&heartbeat(), t + i as u64)).collect()
}

fn required(key: &SigningKey) -> SigningConfig {
    SigningConfig { require_signed: true, ..SigningConfig::new(key.clone()) }
}

#[test]
fn mavlink1_frames_are_accepted() {
    let mut raw = mavlink::MAVLinkV1MessageRaw::new();
    raw.serialize_message(mavlink::MavHeader { system_id: 7, component_id: 1, sequence: 9 }, &heartbeat());
    let mut dec = Decoder::new();
    let f = dec.decode(raw.raw_bytes());
    assert_eq!(f.len(), 1);
    assert_eq!((f[0].sysid, f[0].seq, f[0].version), (7, 9, mavlink::MavlinkVersion::V1));
    assert_eq!(f[0].message, heartbeat());
}

#[test]
fn signed_frames_accepted_with_the_key_rejected_with_another_and_unsigned_rejected_when_required() {
    let key = SigningKey::from_passphrase("swarm field key");
    let frames = signed(&key, 3);

    let mut good = Decoder::with_signing(required(&key));
    for f in &frames {
        let out = good.decode(f);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].signature, SignatureStatus::Valid);
    }
    // The same frame again is a replay.
    assert!(good.decode(&frames[0]).is_empty());
    assert_eq!(good.counters.bad_signature, 1);

    let mut other = Decoder::with_signing(required(&SigningKey::from_passphrase("another key")));
    assert!(other.decode(&frames[0]).is_empty());
    assert_eq!(other.counters.bad_signature, 1);

    let mut strict = Decoder::with_signing(required(&key));
    assert!(strict.decode(&encode_v2(1, 1, 0, &heartbeat())).is_empty());
    assert_eq!(strict.counters.unsigned_rejected, 1);
    // Not required: unsigned passes.
    let mut lax = Decoder::with_signing(SigningConfig::new(key.clone()));
    assert_eq!(lax.decode(&encode_v2(1, 1, 0, &heartbeat())).len(), 1);
}

#[test]
fn our_signatures_verify_with_rust_mavlink_and_timestamps_increase() {
    let key = SigningKey::from_passphrase("swarm field key");
    let frames = signed(&key, 4);
    let data = mavlink::SigningData::from_config(mavlink::SigningConfig::new(key.0, 0, false, false));
    let mut last = 0;
    for f in &frames {
        let mut buf = [0u8; mavlink::consts::MAX_FRAME_SIZE];
        buf[..f.len()].copy_from_slice(f);
        let raw = mavlink::MAVLinkV2MessageRaw::from_bytes_unparsed(buf);
        assert!(data.verify_signature(&raw), "rust-mavlink rejects our signature");
        let ts = raw.signature_timestamp();
        assert!(ts > last);
        last = ts;
    }
    // 10 us units since 2015-01-01.
    let expect = signing_timestamp(now_unix_us());
    assert!(last.abs_diff(expect) < 100_000 * 60, "{last} vs {expect}");
}

#[test]
fn a_session_that_requires_signing_ignores_unsigned_vehicles() {
    let key = SigningKey::from_passphrase("k");
    let mut cfg = SessionConfig::new(1);
    cfg.signing = Some(required(&key));
    let mut s = Session::new(cfg, 0.0);
    s.handle_datagram(0.1, &encode_v2(1, 1, 0, &heartbeat()));
    s.poll(0.1);
    assert_eq!(s.lifecycle(), Lifecycle::Waiting);
    s.handle_datagram(0.2, &signed(&key, 1)[0]);
    s.poll(0.2);
    assert_eq!(s.lifecycle(), Lifecycle::Discovered);
    // And what it sends is signed.
    let out = s.drain_transmit();
    assert!(!out.is_empty());
    let mut dec = Decoder::with_signing(required(&key));
    for f in &out {
        assert_eq!(dec.decode(f).len(), 1);
    }
}

/// `setup_on_vehicle`: the session takes the vehicle's unsigned frames
/// until one comes signed with our key, sends SETUP_SIGNING (our key, its
/// sysid and compid, a timestamp of now) at the first heartbeat and again
/// every 2 s while none does, and from the first signed frame on refuses
/// unsigned ones (require_signed). Five unanswered attempts give up.
#[test]
fn a_session_sets_its_key_on_the_vehicle_then_refuses_unsigned_frames() {
    use swarmcore::link::session::{SessionEvent, SigningSetup};
    let key = SigningKey::from_passphrase("field key");
    let base = now_unix_us();
    let setups = |out: &[Vec<u8>]| -> Vec<SETUP_SIGNING_DATA> {
        let mut dec = Decoder::new();
        out.iter()
            .flat_map(|d| dec.decode(d))
            .filter_map(|f| match f.message {
                MavMessage::SETUP_SIGNING(d) => Some(d),
                _ => None,
            })
            .collect()
    };
    let events = |s: &mut Session| std::iter::from_fn(|| s.poll_event()).collect::<Vec<_>>();
    let new_session = || {
        let mut cfg = SessionConfig::new(1);
        cfg.signing = Some(required(&key));
        cfg.setup_signing_on_vehicle = true;
        cfg.unix_us_at_start = base;
        Session::new(cfg, 0.0)
    };

    let mut s = new_session();
    assert_eq!(s.signing_setup(), SigningSetup::Waiting);
    s.handle_datagram(0.1, &encode_v2(1, 1, 0, &heartbeat()));
    s.poll(0.1);
    assert_eq!(s.lifecycle(), Lifecycle::Discovered, "unsigned heartbeat taken before the setup");
    let sent = setups(&s.drain_transmit());
    assert_eq!(sent.len(), 1);
    assert_eq!((sent[0].target_system, sent[0].target_component), (1, 1));
    assert_eq!(sent[0].secret_key, key.0);
    let ts_now = signing_timestamp(base + 100_000);
    assert!(sent[0].initial_timestamp.abs_diff(ts_now) < 100, "timestamp of now");
    assert!(events(&mut s).contains(&SessionEvent::SigningSetupSent { attempt: 1 }));
    // No signed frame yet: again after 2 s, not before.
    s.poll(2.0);
    assert!(setups(&s.drain_transmit()).is_empty());
    assert_eq!(s.poll_timeout().map(|t| t <= 2.1), Some(true));
    s.poll(2.1);
    assert_eq!(setups(&s.drain_transmit()).len(), 1);
    // The vehicle signs with our key: confirmed, unsigned refused from now on.
    s.handle_datagram(2.5, &signed(&key, 1)[0]);
    assert_eq!(s.signing_setup(), SigningSetup::Confirmed);
    assert!(events(&mut s).contains(&SessionEvent::SigningConfirmed { attempts: 2 }));
    let before = s.counters();
    s.handle_datagram(2.6, &encode_v2(1, 1, 1, &heartbeat()));
    assert_eq!(s.counters().signing_rejected, before.signing_rejected + 1);
    assert_eq!(s.counters().frames_in, before.frames_in);
    s.poll(10.0);
    assert!(setups(&s.drain_transmit()).is_empty(), "no SETUP_SIGNING once confirmed");

    // A vehicle that never signs: five attempts, then unsigned frames refused.
    let mut s = new_session();
    s.handle_datagram(0.1, &encode_v2(1, 1, 0, &heartbeat()));
    let mut n = setups(&s.drain_transmit()).len();
    for i in 1..=8 {
        let t = 0.1 + 2.0 * i as f64 + 0.01;
        s.handle_datagram(t, &encode_v2(1, 1, i as u8, &heartbeat()));
        s.poll(t);
        n += setups(&s.drain_transmit()).len();
    }
    assert_eq!(n, 5);
    assert_eq!(s.signing_setup(), SigningSetup::Failed);
    assert!(events(&mut s).contains(&SessionEvent::SigningSetupFailed { attempts: 5 }));
    let before = s.counters().signing_rejected;
    s.handle_datagram(20.0, &encode_v2(1, 1, 9, &heartbeat()));
    assert_eq!(s.counters().signing_rejected, before + 1);
}

fn valid_frames() -> Vec<Vec<u8>> {
    let msgs = [
        heartbeat(),
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA { x: 1.0, z: -3.0, ..Default::default() }),
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_FAILED,
            ..Default::default()
        }),
        MavMessage::STATUSTEXT(STATUSTEXT_DATA { text: "PreArm: x".into(), ..Default::default() }),
        MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
            latitude: 473977420,
            longitude: 85455940,
            altitude: 488000,
            time_usec: 0,
        }),
    ];
    msgs.iter().map(|m| encode_v2(1, 1, 0, m)).collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_datagrams_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let mut dec = Decoder::new();
        let _ = dec.decode(&bytes);
        let mut s = Session::new(SessionConfig::new(1), 0.0);
        s.handle_datagram(0.0, &bytes);
        s.poll(1.0);
        let _ = s.state(1.0);
    }

    #[test]
    fn mutated_valid_frames_never_panic_and_are_counted(
        which in proptest::collection::vec(0usize..5, 1..6),
        flips in proptest::collection::vec((any::<u16>(), any::<u8>()), 0..6),
        cut in any::<u16>(),
    ) {
        let frames = valid_frames();
        let mut dgram: Vec<u8> = which.iter().flat_map(|&i| frames[i].clone()).collect();
        let n = dgram.len();
        for (pos, b) in &flips {
            dgram[*pos as usize % n] ^= b;
        }
        dgram.truncate(n - (cut as usize % n.min(20)));
        let mut dec = Decoder::new();
        let out = dec.decode(&dgram);
        let c = dec.counters;
        prop_assert!(out.len() as u64 == c.frames);
        if flips.iter().all(|(_, b)| *b == 0) && cut as usize % n.min(20) == 0 {
            prop_assert_eq!(out.len(), which.len());
        }
        let mut s = Session::new(SessionConfig::new(1), 0.0);
        for t in 0..3 {
            s.handle_datagram(t as f64, &dgram);
            s.poll(t as f64 + 0.5);
        }
    }
}

/// Runs a signed session against a built-in autopilot (sans-I/O) with
/// `vehicle_key`; returns (session lifecycle, vehicle's rejected count,
/// vehicle's setpoints flown count).
fn signed_session_against(vehicle_key: &SigningKey) -> (Lifecycle, u64, u64) {
    use swarmcore::autopilot::Autopilot;
    use swarmcore::emulator::vehicle::{EmulatedVehicle, VehicleSpec};
    use swarmcore::frame::{Geodetic, Vec3};
    use swarmcore::link::session::Target;
    let base = now_unix_us();
    let our_key = SigningKey::from_passphrase("swarm field key");
    let mut spec = VehicleSpec::new(1, Autopilot::ArduPilot, Geodetic::new(47.0, 8.0, 400.0));
    spec.signing_key = Some(vehicle_key.0);
    spec.signing_base_unix_us = base;
    let mut v = EmulatedVehicle::new(spec, 0.0);
    let mut cfg = SessionConfig::new(1);
    cfg.signing = Some(SigningConfig { require_signed: false, ..SigningConfig::new(our_key) });
    cfg.unix_us_at_start = base;
    // A configured origin offset lets setpoints go out before any reply.
    cfg.origin_offset_m = Some(Vec3::zeros());
    let mut s = Session::new(cfg, 0.0);
    // Let the session stream a setpoint every tick once it has an origin.
    let mut t = 0.0;
    while t < 8.0 {
        t += 0.05;
        let to_vehicle = s.drain_transmit();
        let refs: Vec<&[u8]> = to_vehicle.iter().map(|d| d.as_slice()).collect();
        for d in v.step(t, &refs) {
            s.handle_datagram(t, &d);
        }
        s.poll(t);
        let _ = s.send_setpoint(t, Target::Position(Vec3::new(0.0, 0.0, -5.0)));
        if (t * 20.0).round() as u64 % 20 == 0 {
            s.send_gcs_heartbeat(t);
        }
    }
    let c = v.counters();
    (s.lifecycle(), c.signing_rejected, c.setpoints)
}

#[test]
fn signed_commands_are_accepted_by_a_builtin_autopilot_with_the_key_and_rejected_with_another() {
    let (life, rejected, setpoints) = signed_session_against(&SigningKey::from_passphrase("swarm field key"));
    assert_eq!(rejected, 0);
    assert!(setpoints > 0, "signed setpoints reached the vehicle");
    assert!(matches!(life, Lifecycle::Ready | Lifecycle::Configured), "{life:?}");

    // Another key: the vehicle drops what we send, and we drop what it sends.
    let (life, rejected, setpoints) = signed_session_against(&SigningKey::from_passphrase("another key"));
    assert_eq!(life, Lifecycle::Waiting);
    assert!(rejected >= 100, "vehicle rejected {rejected} frames");
    assert_eq!(setpoints, 0);
}

#[test]
fn signing_keys_load_from_raw_or_hex_files_and_bad_files_are_named() {
    let dir = tempfile::tempdir().expect("tempdir");
    let key = SigningKey::from_passphrase("field");
    let raw = dir.path().join("raw.key");
    std::fs::write(&raw, key.0).expect("write");
    assert_eq!(SigningKey::from_file(&raw).expect("raw key"), key);
    let hex = dir.path().join("hex.key");
    let text: String = key.0.iter().map(|b| format!("{b:02x}")).collect();
    std::fs::write(&hex, format!("{text}\n")).expect("write");
    assert_eq!(SigningKey::from_file(&hex).expect("hex key"), key);
    let bad = dir.path().join("bad.key");
    std::fs::write(&bad, "too short").expect("write");
    let err = SigningKey::from_file(&bad).expect_err("bad key refused").to_string();
    assert!(err.contains("bad.key") && err.contains("32 raw bytes"), "{err}");
    assert!(SigningKey::from_file(&dir.path().join("missing.key")).is_err());
}
