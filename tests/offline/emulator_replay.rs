//! The built-in ArduPilot-like autopilot, driven by the GCS side of two real
//! ArduCopter SITL sessions, answers every command as the real one did.

use mavlink::dialects::ardupilotmega::*;
use swarmcore::autopilot::{copter as copter_mode, Autopilot};
use swarmcore::emulator::vehicle::{EmulatedVehicle, VehicleSpec};
use swarmcore::frame::Geodetic;
use swarmcore::link::codec::Decoder;
use swarmcore::link::tlog::{parse_tlog, TlogRecord};

fn tlog(name: &str) -> Vec<TlogRecord> {
    let path = format!("{}/tests/data/ardupilot-copter-sitl/{name}", env!("CARGO_MANIFEST_DIR"));
    let data = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    parse_tlog(&data).unwrap_or_else(|e| panic!("{path}: {e}"))
}

struct Replay {
    /// (command, result) of every COMMAND_ACK, in order.
    acks: Vec<(MavCmd, MavResult)>,
    texts: Vec<(f64, String)>,
    modes: Vec<(f64, u32, bool)>,
    first_local_s: Option<f64>,
    origins: Vec<Geodetic>,
    vehicle: EmulatedVehicle,
}

fn collect(out: &[Vec<u8>], t: f64, r: &mut Replay) {
    for d in out {
        let frames = Decoder::new().decode(d);
        assert_eq!(frames.len(), 1, "the built-in autopilot sends one valid frame per datagram");
        for f in frames {
            match f.message {
                MavMessage::COMMAND_ACK(a) => r.acks.push((a.command, a.result)),
                MavMessage::STATUSTEXT(s) => {
                    r.texts.push((t, s.text.to_str().unwrap_or("").trim_end_matches('\0').to_string()))
                }
                MavMessage::HEARTBEAT(h) => {
                    let armed = h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                    if r.modes.last().map(|m| (m.1, m.2)) != Some((h.custom_mode, armed)) {
                        r.modes.push((t, h.custom_mode, armed));
                    }
                }
                MavMessage::LOCAL_POSITION_NED(_) => {
                    r.first_local_s.get_or_insert(t);
                }
                MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                    r.origins.push(Geodetic::from_mavlink(o.latitude, o.longitude, o.altitude))
                }
                _ => {}
            }
        }
    }
}

/// Replays the GCS frames of `name` into a built-in vehicle and returns what
/// it did, plus the real vehicle's acks from the same tlog.
fn replay(name: &str, sysid: u8) -> (Replay, Vec<(MavCmd, MavResult)>) {
    let recs = tlog(name);
    assert!(recs.len() > 2000, "{name}: {} records", recs.len());
    let t0 = recs[0].unix_us;
    let mut real_acks = Vec::new();
    let mut home = None;
    let mut origin_s = None;
    let (mut last_arm_refusal_s, mut arm_accepted_s) = (None, None);
    for rec in &recs {
        let t = (rec.unix_us - t0) as f64 * 1e-6;
        let frames = Decoder::new().decode(&rec.frame);
        assert_eq!(frames.len(), 1, "every recorded frame parses");
        let f = &frames[0];
        match &f.message {
            MavMessage::COMMAND_ACK(a) if f.sysid == sysid => {
                real_acks.push((a.command, a.result));
                if a.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM && arm_accepted_s.is_none() {
                    match a.result {
                        MavResult::MAV_RESULT_ACCEPTED => arm_accepted_s = Some(t),
                        _ => last_arm_refusal_s = Some(t),
                    }
                }
            }
            MavMessage::GPS_GLOBAL_ORIGIN(o) if home.is_none() => {
                home = Some(Geodetic::from_mavlink(o.latitude, o.longitude, o.altitude));
                origin_s = Some(t);
            }
            _ => {}
        }
    }
    let home = home.expect("the real vehicle announced its origin");
    let mut spec = VehicleSpec::new(sysid, Autopilot::ArduPilot, home);
    // The real vehicle's start-up as seen from the GCS: between its last arm
    // refusal (~38.5 s) and its acceptance (~39.5 s); origin at ~17.7 s.
    let (refused, accepted) = (last_arm_refusal_s.expect("refusals"), arm_accepted_s.expect("acceptance"));
    assert!(accepted - refused < 1.5 && (35.0..45.0).contains(&accepted), "{refused} {accepted}");
    spec.params.startup_s = (refused + accepted) / 2.0;
    spec.params.origin_set_s = origin_s.expect("origin announced");
    let mut r = Replay {
        acks: Vec::new(),
        texts: Vec::new(),
        modes: Vec::new(),
        first_local_s: None,
        origins: Vec::new(),
        vehicle: EmulatedVehicle::new(spec, 0.0),
    };
    for rec in &recs {
        let t = (rec.unix_us - t0) as f64 * 1e-6;
        let from_gcs = rec.frame.len() > 6 && rec.frame[0] == 0xFD && rec.frame[5] == 255;
        let out = if from_gcs { r.vehicle.step(t, &[&rec.frame]) } else { r.vehicle.step(t, &[]) };
        collect(&out, t, &mut r);
    }
    (r, real_acks)
}

fn check(name: &str, sysid: u8) {
    let (r, real) = replay(name, sysid);
    assert_eq!(real.len(), 49, "{name}: the real session has 49 acks");
    assert_eq!(r.acks, real, "{name}: same MAV_RESULT per command, in order");
    let refusals = real.iter().filter(|a| a.1 == MavResult::MAV_RESULT_FAILED).count();
    assert!(refusals > 30, "{name}: {refusals} arm refusals");
    // Each refusal carried its reason, as on the real vehicle.
    let reasons = r.texts.iter().filter(|t| t.1 == "Arm: Need Position Estimate").count();
    assert_eq!(reasons, refusals, "{name}");
    // Position only once the EKF uses GPS; the origin is the real one.
    let first_local = r.first_local_s.expect("LOCAL_POSITION_NED once asked and ready");
    assert!((39.0..40.0).contains(&first_local), "{name}: first LOCAL_POSITION_NED at {first_local}");
    assert!(!r.origins.is_empty());
    // GUIDED (disarmed), armed, LOITER, GUIDED, LAND as the marks describe.
    let seq: Vec<(u32, bool)> = r.modes.iter().map(|m| (m.1, m.2)).collect();
    use copter_mode::*;
    let want =
        [(STABILIZE, false), (GUIDED, false), (GUIDED, true), (LOITER, true), (GUIDED, true), (LAND, true)];
    assert_eq!(&seq[..want.len()], &want, "{name}: {:?}", r.modes);
    // It flew the position targets: (20, 10, -10) then (30, 10, -10) + v, then
    // vy = 2 for 4 s and held after GUID_TIMEOUT, still in GUIDED.
    let p = r.vehicle.local_position();
    assert!(p.z < -1.0, "{name}: still in the air while landing at the log's end: {p:?}");
    assert!((p.x - 30.0).abs() < 3.5, "{name}: {p:?}");
    assert!(p.y > 14.0 && p.y < 26.0, "{name}: {p:?}");
}

#[test]
fn copter1_commands_answered_like_the_real_one() {
    check("copter1.tlog", 1);
}

#[test]
fn copter2_commands_answered_like_the_real_one() {
    check("copter2.tlog", 2);
}

#[test]
fn the_two_origins_are_eight_metres_apart_east() {
    let (a, _) = replay("copter1.tlog", 1);
    let (b, _) = replay("copter2.tlog", 2);
    let frame = swarmcore::frame::NedFrame::new(a.origins[0]);
    let d = frame.to_ned(b.origins[0]);
    assert!((d.y - 8.0).abs() < 0.1 && d.x.abs() < 0.1, "{d:?}");
}
