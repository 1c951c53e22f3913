//! Fuzzing with proptest: hostile datagrams into the link, hostile text into
//! the mission-config parser. None of it may panic.
//!
//! Why: a GCS listens on UDP ports anyone on the network can reach, and
//! operators edit mission files by hand in the field. Malformed input must be
//! counted and dropped (datagrams) or refused with a message (configs),
//! never crash the commander that is holding a fleet in the air.
//!
//! The default pass is short (a few thousand cases in all, seconds). The
//! deep pass is `PROPTEST_CASES=1000000 cargo test --release --test
//! harness_fuzz` (every target at one million cases), or the ignored
//! `fuzz_one_million_datagrams` test: `cargo test --release --test
//! harness_fuzz -- --ignored`. See sitl/harness/README.md.

use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage};
use mavlink::{MavlinkVersion, Message};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use std::path::Path;
use swarmcore::commander::config::MissionConfig;
use swarmcore::frame::{Geodetic, NedFrame, Vec3};
use swarmcore::link::{encode_v2, Decoder, Session, SessionConfig, SigningConfig, SigningKey, Target};

const VEHICLE: u8 = 1;

/// Cases for one target: `PROPTEST_CASES` when set, else `default`.
fn cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}

fn config(n: u32) -> Config {
    // No regression files: the tree is shared and CI is a clean checkout;
    // a failure prints its minimal input instead.
    Config { cases: n, failure_persistence: None, ..Config::default() }
}

// ---------------------------------------------------------------- frames

/// A float that is often one a careless parser chokes on.
fn nasty_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        3 => -200.0f32..200.0,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => Just(f32::MAX),
        1 => Just(-f32::MAX),
        1 => Just(f32::MIN_POSITIVE),
        1 => any::<f32>(),
    ]
}

fn nasty_i32() -> impl Strategy<Value = i32> {
    prop_oneof![
        3 => -900_000_000i32..900_000_000,
        1 => Just(i32::MAX),
        1 => Just(i32::MIN),
        1 => any::<i32>(),
    ]
}

/// Payload bytes of a message the session cares about, with field values
/// chosen to hurt: the dialect's own parser turns them into a message.
fn payload() -> impl Strategy<Value = (u32, Vec<u8>)> {
    let heartbeat = (
        prop_oneof![
            Just(0u32),
            Just(4),
            Just(5),
            Just(6),
            Just(9),
            Just(17),
            Just(393_216),
            Just(0x0403_0000),
            any::<u32>()
        ],
        prop_oneof![Just(3u8), Just(12), any::<u8>()],
        prop_oneof![Just(0x01u8), Just(0x81), Just(0x89), any::<u8>()],
        0u8..9,
    )
        .prop_map(|(mode, ap, base, status)| {
            let mut p = mode.to_le_bytes().to_vec();
            p.extend_from_slice(&[2, ap, base, status, 3]);
            (0u32, p)
        });
    let local = (any::<u32>(), proptest::collection::vec(nasty_f32(), 6)).prop_map(|(t, v)| {
        let mut p = t.to_le_bytes().to_vec();
        for x in v {
            p.extend_from_slice(&x.to_le_bytes());
        }
        (32u32, p)
    });
    let global =
        (any::<u32>(), nasty_i32(), nasty_i32(), nasty_i32(), nasty_i32(), any::<[i16; 3]>(), any::<u16>())
            .prop_map(|(t, lat, lon, alt, rel, v, hdg)| {
                let mut p = t.to_le_bytes().to_vec();
                for x in [lat, lon, alt, rel] {
                    p.extend_from_slice(&x.to_le_bytes());
                }
                for x in v {
                    p.extend_from_slice(&x.to_le_bytes());
                }
                p.extend_from_slice(&hdg.to_le_bytes());
                (33u32, p)
            });
    let origin = (nasty_i32(), nasty_i32(), nasty_i32(), any::<u64>()).prop_map(|(lat, lon, alt, t)| {
        let mut p = Vec::new();
        for x in [lat, lon, alt] {
            p.extend_from_slice(&x.to_le_bytes());
        }
        p.extend_from_slice(&t.to_le_bytes());
        (49u32, p)
    });
    let ack = (
        prop_oneof![
            Just(176u16),
            Just(400),
            Just(22),
            Just(511),
            Just(512),
            Just(21),
            Just(20),
            any::<u16>()
        ],
        0u8..12,
        any::<u8>(),
        any::<i32>(),
        prop_oneof![Just(255u8), any::<u8>()],
        prop_oneof![Just(190u8), any::<u8>()],
    )
        .prop_map(|(cmd, res, prog, p2, ts, tc)| {
            let mut p = cmd.to_le_bytes().to_vec();
            p.extend_from_slice(&[res, prog]);
            p.extend_from_slice(&p2.to_le_bytes());
            p.extend_from_slice(&[ts, tc]);
            (77u32, p)
        });
    let text = (0u8..8, proptest::collection::vec(any::<u8>(), 0..50)).prop_map(|(sev, t)| {
        let mut p = vec![sev];
        let mut t = t;
        t.resize(50, 0);
        p.extend_from_slice(&t);
        (253u32, p)
    });
    let any_msg = (
        prop_oneof![
            Just(1u32),
            Just(24),
            Just(30),
            Just(74),
            Just(193),
            Just(242),
            Just(245),
            any::<u32>().prop_map(|x| x % 400)
        ],
        proptest::collection::vec(any::<u8>(), 0..80),
    );
    prop_oneof![4 => heartbeat, 4 => local, 2 => global, 2 => origin, 3 => ack, 1 => text, 2 => any_msg]
}

/// A valid MAVLink 2 frame (when the payload parses) from `sysid`.
fn frame_from(sysid: u8, compid: u8, seq: u8, msgid: u32, payload: &[u8]) -> Option<Vec<u8>> {
    let msg = MavMessage::parse(MavlinkVersion::V2, msgid, payload).ok()?;
    Some(encode_v2(sysid, compid, seq, &msg))
}

/// One datagram: garbage, valid frames, valid frames with a few bytes
/// changed or cut short, or a mix, as a radio link and an attacker make.
fn datagram() -> impl Strategy<Value = Vec<u8>> {
    let frame = (
        prop_oneof![8 => Just(VEHICLE), 1 => Just(2u8), 1 => any::<u8>()],
        prop_oneof![8 => Just(1u8), 1 => any::<u8>()],
        any::<u8>(),
        payload(),
    )
        .prop_map(|(s, c, q, (id, p))| frame_from(s, c, q, id, &p).unwrap_or(p))
        .boxed();
    let mutated = (
        frame.clone(),
        proptest::collection::vec((any::<usize>(), any::<u8>()), 0..4),
        any::<Option<usize>>(),
    )
        .prop_map(|(mut f, edits, cut)| {
            for (i, b) in edits {
                if !f.is_empty() {
                    let n = f.len();
                    f[i % n] = b;
                }
            }
            if let Some(c) = cut {
                let n = f.len() + 1;
                f.truncate(c % n);
            }
            f
        })
        .boxed();
    let garbage = proptest::collection::vec(
        prop_oneof![4 => any::<u8>(), 1 => Just(0xFDu8), 1 => Just(0xFEu8)],
        0..300,
    )
    .boxed();
    prop_oneof![
        3 => frame.clone(),
        3 => mutated.clone(),
        2 => garbage.clone(),
        2 => proptest::collection::vec(prop_oneof![frame, mutated, garbage], 1..5)
            .prop_map(|parts| parts.concat()),
    ]
}

#[test]
fn datagrams_into_the_decoder_never_panic() {
    let mut runner = TestRunner::new(config(cases(4096)));
    let key = SigningKey::from_passphrase("fuzz");
    runner
        .run(&datagram(), |d| {
            let mut plain = Decoder::new();
            let got = plain.decode(&d);
            prop_assert!(got.len() as u64 == plain.counters.frames);
            let mut signed = Decoder::with_signing(SigningConfig {
                require_signed: true,
                ..SigningConfig::new(key.clone())
            });
            let _ = signed.decode(&d);
            prop_assert_eq!(signed.counters.frames, 0, "an unsigned datagram got past require_signed");
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

/// A valid frame after stray bytes in the same datagram must still be found
/// (resync one byte on, as pymavlink does): a start byte whose declared
/// length runs past the datagram, or an unknown message id that cannot be
/// CRC-checked, must not swallow the good frame behind it.
#[test]
fn a_valid_frame_after_stray_bytes_is_found() {
    let mut runner = TestRunner::new(config(cases(4096)));
    runner
        .run(&(datagram(), any::<u8>(), payload()), |(d, seq, (id, p))| {
            if let Some(f) = frame_from(VEHICLE, 1, seq, id, &p) {
                let mut dec = Decoder::new();
                let mut buf = d.clone();
                buf.extend_from_slice(&f);
                let got = dec.decode(&buf);
                // The one legitimate loss: stray bytes that happen to form a
                // frame whose CRC-16 matches (p = 2^-16 per candidate, found
                // by the deep pass) and that runs into the good frame. Any
                // MAVLink parser, pymavlink's too, takes that frame.
                let straddles = |g: &swarmcore::link::Frame| {
                    let n = g.raw.len();
                    n > 0
                        && buf
                            .windows(n)
                            .enumerate()
                            .any(|(at, w)| at < d.len() && at + n > d.len() && w == g.raw.as_slice())
                };
                prop_assert!(
                    got.iter().any(|g| g.raw == f) || got.iter().any(straddles),
                    "a valid frame after {} bytes of other input was lost",
                    d.len()
                );
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

// ---------------------------------------------------------------- session

/// One thing that happens to a session.
#[derive(Debug, Clone)]
enum Step {
    Datagram(Vec<u8>),
    Advance(f64),
    Launch(f64),
    Hold,
    Land,
    Rtl,
    Disarm(bool),
    Rejoin,
    Setpoint(u8, [f64; 6]),
    Command(usize, [f32; 7]),
    Heartbeat,
    MissionFrame(f64, f64),
}

fn nasty_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -150.0f64..150.0,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(-1e300),
        1 => any::<f64>(),
    ]
}

const COMMANDS: [MavCmd; 6] = [
    MavCmd::MAV_CMD_DO_SET_MODE,
    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
    MavCmd::MAV_CMD_NAV_TAKEOFF,
    MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
    MavCmd::MAV_CMD_REQUEST_MESSAGE,
    MavCmd::MAV_CMD_NAV_LAND,
];

fn step() -> impl Strategy<Value = Step> {
    prop_oneof![
        12 => datagram().prop_map(Step::Datagram),
        6 => prop_oneof![9 => 0.0f64..1.5, 1 => 0.0f64..20.0, 1 => -2.0f64..0.0].prop_map(Step::Advance),
        1 => prop_oneof![Just(10.0f64), nasty_f64()].prop_map(Step::Launch),
        1 => Just(Step::Hold),
        1 => Just(Step::Land),
        1 => Just(Step::Rtl),
        1 => any::<bool>().prop_map(Step::Disarm),
        1 => Just(Step::Rejoin),
        4 => (0u8..3, proptest::array::uniform6(nasty_f64())).prop_map(|(k, v)| Step::Setpoint(k, v)),
        1 => (0usize..COMMANDS.len(), proptest::array::uniform7(nasty_f32())).prop_map(|(c, p)| Step::Command(c, p)),
        2 => Just(Step::Heartbeat),
        1 => (-91.0f64..91.0, -181.0f64..181.0).prop_map(|(a, b)| Step::MissionFrame(a, b)),
    ]
}

/// Every frame the session sends must be a valid MAVLink 2 frame from us,
/// and no setpoint may carry a non-finite value in a used field.
fn check_transmit(frames: Vec<Vec<u8>>) -> Result<(), TestCaseError> {
    for raw in frames {
        let mut dec = Decoder::new();
        let got = dec.decode(&raw);
        prop_assert_eq!(got.len(), 1, "the session sent a frame our own decoder rejects: {:?}", raw);
        let f = &got[0];
        prop_assert_eq!((f.sysid, f.compid), (255, 190));
        if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) = &f.message {
            prop_assert_eq!(sp.target_system, VEHICLE);
            let mask = sp.type_mask.bits();
            let mut used = Vec::new();
            if mask & 0b111 != 0b111 {
                used.extend([sp.x, sp.y, sp.z]);
            }
            if mask & 0b111000 != 0b111000 {
                used.extend([sp.vx, sp.vy, sp.vz]);
            }
            prop_assert!(used.iter().all(|v| v.is_finite()), "non-finite setpoint on the wire: {:?}", sp);
        }
    }
    Ok(())
}

fn run_session(steps: &[Step], signed: bool) -> Result<(), TestCaseError> {
    let mut cfg = SessionConfig::new(VEHICLE);
    if signed {
        cfg.signing = Some(SigningConfig::new(SigningKey::from_passphrase("fuzz")));
        cfg.unix_us_at_start = 1_700_000_000_000_000;
    }
    let mut now = 0.0f64;
    let mut s = Session::new(cfg, now);
    for st in steps {
        match st {
            Step::Datagram(d) => s.handle_datagram(now, d),
            Step::Advance(dt) => now += dt,
            Step::Launch(alt) => {
                let _ = s.launch(now, *alt);
            }
            Step::Hold => {
                let _ = s.hold(now);
            }
            Step::Land => {
                let _ = s.land(now);
            }
            Step::Rtl => {
                let _ = s.rtl(now);
            }
            Step::Disarm(force) => {
                let _ = s.disarm(now, *force);
            }
            Step::Rejoin => s.rejoin(),
            Step::Setpoint(kind, v) => {
                let p = Vec3::new(v[0], v[1], v[2]);
                let w = Vec3::new(v[3], v[4], v[5]);
                let t = match kind {
                    0 => Target::Position(p),
                    1 => Target::Velocity(w),
                    _ => Target::PositionVelocity(p, w),
                };
                let _ = s.send_setpoint(now, t);
            }
            Step::Command(c, p) => {
                let _ = s.command_long(now, COMMANDS[*c], *p);
            }
            Step::Heartbeat => s.send_gcs_heartbeat(now),
            Step::MissionFrame(lat, lon) => {
                s.set_mission_frame(NedFrame::new(Geodetic::new(*lat, *lon, 500.0)))
            }
        }
        s.poll(now);
        check_transmit(s.drain_transmit())?;
        let _ = s.drain_events();
        let _ = s.state(now);
        let _ = s.lifecycle();
    }
    Ok(())
}

/// A start that gets a session going: heartbeat, origin, positions.
fn happy_prefix() -> Vec<Step> {
    let hb = |mode: u32, base: u8| {
        let mut p = mode.to_le_bytes().to_vec();
        p.extend_from_slice(&[2, 3, base, 4, 3]);
        frame_from(VEHICLE, 1, 0, 0, &p).unwrap_or_default()
    };
    let origin = {
        let mut p = Vec::new();
        for x in [-353_632_610i32, 1_491_652_300, 584_000] {
            p.extend_from_slice(&x.to_le_bytes());
        }
        p.extend_from_slice(&0u64.to_le_bytes());
        frame_from(VEHICLE, 1, 1, 49, &p).unwrap_or_default()
    };
    let local = {
        let mut p = 1000u32.to_le_bytes().to_vec();
        for x in [0.0f32, 0.0, -10.0, 0.0, 0.0, 0.0] {
            p.extend_from_slice(&x.to_le_bytes());
        }
        frame_from(VEHICLE, 1, 2, 32, &p).unwrap_or_default()
    };
    vec![
        Step::Datagram(hb(0, 0x01)),
        Step::Advance(0.1),
        Step::Datagram(origin),
        Step::Datagram(local.clone()),
        Step::Launch(10.0),
        Step::Advance(0.2),
        Step::Datagram(hb(4, 0x81)),
        Step::Datagram(local),
    ]
}

#[test]
fn datagrams_and_calls_into_a_session_never_panic_nor_send_nan() {
    let mut runner = TestRunner::new(config(cases(1024)));
    let strat = (any::<bool>(), any::<bool>(), proptest::collection::vec(step(), 1..60));
    runner
        .run(&strat, |(prefix, signed, steps)| {
            let mut all = if prefix { happy_prefix() } else { Vec::new() };
            all.extend(steps);
            run_session(&all, signed)
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

#[test]
fn a_valid_heartbeat_is_heard_through_any_garbage() {
    // Guards the fuzz targets themselves: if the session ignored everything,
    // "no panic" would be trivially true.
    let mut runner = TestRunner::new(config(cases(512)));
    runner
        .run(&proptest::collection::vec(datagram(), 0..10), |noise| {
            let mut s = Session::new(SessionConfig::new(VEHICLE), 0.0);
            for d in &noise {
                s.handle_datagram(0.0, d);
            }
            let mut p = 0u32.to_le_bytes().to_vec();
            p.extend_from_slice(&[2, 3, 0x01, 3, 3]);
            let hb = frame_from(VEHICLE, 1, 9, 0, &p).unwrap_or_default();
            s.handle_datagram(0.5, &hb);
            s.poll(0.5);
            prop_assert!(s.autopilot().is_some(), "a heartbeat after garbage was not heard");
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

#[test]
#[ignore = "deep pass: one million datagrams into the decoder and a session (minutes)"]
fn fuzz_one_million_datagrams() {
    let n = cases(1_000_000);
    let mut runner = TestRunner::new(config(n));
    // One long-lived session sees every datagram, as a port open for hours does.
    let session = std::cell::RefCell::new((Session::new(SessionConfig::new(VEHICLE), 0.0), 0.0f64));
    runner
        .run(&datagram(), |d| {
            let mut dec = Decoder::new();
            let _ = dec.decode(&d);
            let mut g = session.borrow_mut();
            let (s, now) = &mut *g;
            *now += 0.01;
            s.handle_datagram(*now, &d);
            s.poll(*now);
            check_transmit(s.drain_transmit())?;
            let _ = s.drain_events();
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

// ---------------------------------------------------------------- configs

const MISSION_SEED: &str = r#"[mission]
name = "fuzz"
rate_hz = 10.0
origin = [-35.363261, 149.16523, 584.0]
start = "auto"
quorum = 2
connect_timeout_s = 30.0
on_arrival = "hold"
gcs_sysid = 255

[api]
bind = "127.0.0.1:8710"

[safety]
geofence = [[-50.0, -50.0], [-50.0, 150.0], [150.0, 150.0], [150.0, -50.0]]
geofence_margin_m = 2.0
alt_floor_m = 2.0
alt_ceiling_m = 120.0
link_timeout_s = 3.0
rejoin = "auto"

[[groups]]
id = 0
target = [95.0, 97.0]
cruise_alt_m = 10.0

[[vehicles]]
sysid = 1
endpoint = "udpin:127.0.0.1:14550"
group = 0

[[vehicles]]
sysid = 2
endpoint = "udpout:127.0.0.1:14551"
group = 0
"#;

const NASTY_VALUES: [&str; 24] = [
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1",
    "0",
    "256",
    "65536",
    "99999999999999999999",
    "-0.0",
    "\"\"",
    "\"x\"",
    "\"udpin:999.1.1.1:0\"",
    "\"udpout:0.0.0.0:0\"",
    "[]",
    "[1]",
    "[[1.0, 2.0]]",
    "{}",
    "true",
    "1979-05-27",
    "'''\n'''",
    "[nan, nan]",
    "\"udpin:[::1]:5\"",
    "{ lat_deg = 91.0, lon_deg = 0.0, alt_m = nan }",
];

/// The seed config with a few edits: values swapped for nasty ones, lines
/// dropped or doubled, raw bytes inserted.
fn mission_text() -> impl Strategy<Value = String> {
    mutated(MISSION_SEED)
}

/// `seed` with a few edits (see [`mission_text`]).
fn mutated(seed: &'static str) -> impl Strategy<Value = String> {
    #[derive(Debug, Clone)]
    enum Edit {
        Value(usize, usize),
        Drop(usize),
        Dup(usize),
        Insert(usize, String),
    }
    let edit = prop_oneof![
        4 => (any::<usize>(), 0..NASTY_VALUES.len()).prop_map(|(l, v)| Edit::Value(l, v)),
        2 => any::<usize>().prop_map(Edit::Drop),
        1 => any::<usize>().prop_map(Edit::Dup),
        1 => (any::<usize>(), "[\\x00-\\x7f]{0,12}").prop_map(|(l, s)| Edit::Insert(l, s)),
    ];
    prop_oneof![
        8 => proptest::collection::vec(edit, 0..6).prop_map(|edits| {
            let mut lines: Vec<String> = seed.lines().map(str::to_string).collect();
            for e in edits {
                let n = lines.len().max(1);
                match e {
                    Edit::Value(l, v) => {
                        let i = l % n;
                        if let Some((k, _)) = lines.get(i).and_then(|x| x.split_once(" = ")) {
                            lines[i] = format!("{k} = {}", NASTY_VALUES[v]);
                        }
                    }
                    Edit::Drop(l) => {
                        if !lines.is_empty() {
                            lines.remove(l % n);
                        }
                    }
                    Edit::Dup(l) => {
                        if let Some(x) = lines.get(l % n).cloned() {
                            lines.insert(l % n, x);
                        }
                    }
                    Edit::Insert(l, s) => lines.insert(l % (n + 1), s),
                }
            }
            lines.join("\n")
        }),
        1 => ".{0,200}",
    ]
}

#[test]
fn mission_config_parsing_never_panics_and_accepts_only_sane_missions() {
    assert!(MissionConfig::parse(MISSION_SEED, Path::new("seed.toml")).is_ok(), "the seed must parse");
    let mut runner = TestRunner::new(config(cases(2048)));
    runner
        .run(&mission_text(), |text| {
            if let Ok(c) = MissionConfig::parse(&text, Path::new("fuzz.toml")) {
                prop_assert!(
                    (1.0..=50.0).contains(&c.mission.rate_hz),
                    "rate {} accepted",
                    c.mission.rate_hz
                );
                prop_assert!(c.safety.link_timeout_s.is_finite() && c.safety.link_timeout_s > 0.0);
                prop_assert!(!c.groups.is_empty() && !c.vehicles.is_empty());
                let mut ids: Vec<u8> = c.vehicles.iter().map(|v| v.sysid).collect();
                ids.sort_unstable();
                ids.dedup();
                prop_assert_eq!(ids.len(), c.vehicles.len(), "duplicate sysid accepted");
                prop_assert!(c.groups.iter().all(|g| g.target.x.is_finite() && g.target.y.is_finite()));
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

/// A paper scenario (with a map include and every table the format has).
const SCENARIO_SEED: &str = include_str!("../../configs/paper/concave-group.toml");

#[test]
fn scenario_parsing_never_panics() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper/fuzz.toml");
    assert!(
        swarmcore::sim::scenario::Scenario::from_str_at(&path, SCENARIO_SEED).is_ok(),
        "the seed scenario must parse"
    );
    let mut runner = TestRunner::new(config(cases(1024)));
    runner
        .run(&mutated(SCENARIO_SEED), |text| {
            let _ = swarmcore::sim::scenario::Scenario::from_str_at(&path, &text);
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
}

/// The case the property above once found: stray bytes that start a
/// MAVLink 1 MISSION_COUNT whose CRC matches by chance but whose 97-byte
/// payload no message has, declared long enough to run over the good
/// GLOBAL_POSITION_INT behind them. The good frame must still be found.
#[test]
fn a_chance_crc_match_that_does_not_parse_does_not_swallow_the_next_frame() {
    let stray: Vec<u8> = vec![
        254, 97, 12, 148, 254, 44, 253, 165, 185, 253, 253, 140, 254, 254, 253, 165, 254, 175, 146, 149, 57,
        60, 254, 162, 254, 195, 253, 254, 203, 48, 254, 37, 253, 157, 109, 71, 254, 235, 254, 4, 253, 61,
        147, 254, 254, 122, 126, 254, 105, 149, 195, 55, 191, 240, 253, 254, 91, 222, 252, 74, 196, 59, 254,
        253, 229, 253, 254, 70, 69, 113, 89, 54, 253, 20,
    ];
    let payload: Vec<u8> = vec![
        198, 8, 71, 57, 255, 255, 255, 127, 255, 255, 255, 127, 212, 247, 137, 233, 219, 135, 108, 250, 127,
        147, 0, 0, 0, 0, 0, 1,
    ];
    let good = frame_from(VEHICLE, 1, 133, 33, &payload).expect("a GLOBAL_POSITION_INT");
    let mut buf = stray.clone();
    buf.extend_from_slice(&good);
    let mut dec = Decoder::new();
    let got = dec.decode(&buf);
    assert!(got.iter().any(|g| g.raw == good), "the good frame was lost: {:?}", dec.counters);
    assert!(dec.counters.unparseable >= 1, "the chance frame must be counted: {:?}", dec.counters);
}
