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
