//! The pure autopilot model on a simulated clock: what a GCS would see.

use mavlink::dialects::ardupilotmega::*;
use swarmcore::autopilot::{copter as copter_mode, px4 as px4_mode, Autopilot};
use swarmcore::frame::{Geodetic, NedFrame, Vec3};
use swarmcore::link::codec::{encode_v2, Decoder, Encoder, SigningConfig, SigningKey};
use swarmcore::sitl::config::key_from_passphrase;
use swarmcore::sitl::fault::{FaultConfig, FaultEvent, LinkFaults};
use swarmcore::sitl::vehicle::{SimVehicle, VehicleSpec};

const HOME: Geodetic = Geodetic { lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0 };

/// A GCS on a simulated clock in front of one vehicle.
struct Bench {
    v: SimVehicle,
    t: f64,
    seq: u8,
    key: Option<[u8; 32]>,
    signer: Option<Encoder>,
    decoder: Decoder,
    /// Everything received: (time, message).
    rx: Vec<(f64, MavMessage)>,
}

impl Bench {
    fn new(autopilot: Autopilot, startup_s: f64) -> Self {
        let mut spec = VehicleSpec::new(1, autopilot, HOME);
        spec.params.startup_s = startup_s;
        spec.params.origin_set_s = startup_s / 2.0;
        Self::with_spec(spec)
    }

    fn with_spec(spec: VehicleSpec) -> Self {
        let decoder = match spec.signing_key {
            Some(k) => Decoder::with_signing(SigningConfig::new(SigningKey(k))),
            None => Decoder::new(),
        };
        Self {
            v: SimVehicle::new(spec, 0.0),
            t: 0.0,
            seq: 0,
            key: None,
            signer: None,
            decoder,
            rx: Vec::new(),
        }
    }

    fn collect(&mut self, out: Vec<Vec<u8>>) {
        for d in out {
            let frames = self.decoder.decode(&d);
            assert_eq!(frames.len(), 1, "one valid frame per datagram");
            for f in frames {
                self.rx.push((self.t, f.message));
            }
        }
    }

    fn send(&mut self, msg: MavMessage) {
        self.seq = self.seq.wrapping_add(1);
        let bytes = match self.key {
            Some(k) => {
                // A new key means a new signer (its own timestamp stream).
                let s = self.signer.get_or_insert_with(|| Encoder::new(255, 190));
                s.set_signing(Some(SigningConfig::new(SigningKey(k))));
                s.encode(&msg, 1_700_000_000_000_000 + (self.t * 1e6) as u64)
            }
            None => encode_v2(255, 190, self.seq, &msg),
        };
        let out = self.v.step(self.t, &[&bytes]);
        self.collect(out);
    }

    /// Sends a command and returns its ack's result.
    fn cmd(&mut self, command: MavCmd, p: [f32; 7]) -> MavResult {
        let n = self.rx.len();
        self.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        }));
        self.rx[n..]
            .iter()
            .find_map(|(_, m)| match m {
                MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
                _ => None,
            })
            .expect("every command is acked")
    }

    fn set_mode(&mut self, mode: u32) -> MavResult {
        self.cmd(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, mode as f32, 0., 0., 0., 0., 0.])
    }
    fn set_px4_mode(&mut self, main: u32, sub: u32) -> MavResult {
        self.cmd(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, main as f32, sub as f32, 0., 0., 0., 0.])
    }
    fn arm(&mut self) -> MavResult {
        self.cmd(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0., 0., 0., 0., 0., 0.])
    }
    fn takeoff(&mut self, alt_m: f32) -> MavResult {
        self.cmd(MavCmd::MAV_CMD_NAV_TAKEOFF, [0., 0., 0., 0., 0., 0., alt_m])
    }

    fn setpoint(&mut self, mask: u16, p: Vec3, v: Vec3) {
        self.setpoint_to(1, mask, p, v)
    }

    fn setpoint_to(&mut self, target: u8, mask: u16, p: Vec3, v: Vec3) {
        self.send(MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: (self.t * 1000.0) as u32,
            x: p.x as f32,
            y: p.y as f32,
            z: p.z as f32,
            vx: v.x as f32,
            vy: v.y as f32,
            vz: v.z as f32,
            type_mask: PositionTargetTypemask::from_bits_truncate(mask),
            target_system: target,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        }));
    }

    /// Advances the clock to `t_end` in 50 ms steps, calling `each` per step.
    fn run(&mut self, t_end: f64, mut each: impl FnMut(&mut Self)) {
        let steps = ((t_end - self.t) / 0.05).ceil().max(0.0) as usize;
        for _ in 0..steps.min(100_000) {
            self.t += 0.05;
            each(self);
            let out = self.v.step(self.t, &[]);
            self.collect(out);
        }
    }

    fn idle(&mut self, t_end: f64) {
        self.run(t_end, |_| {});
    }

    fn last_heartbeat(&self) -> HEARTBEAT_DATA {
        self.rx
            .iter()
            .rev()
            .find_map(|(_, m)| if let MavMessage::HEARTBEAT(h) = m { Some(h.clone()) } else { None })
            .expect("heartbeats flow")
    }

    fn armed_by_heartbeat(&self) -> bool {
        self.last_heartbeat().base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    }

    fn texts_since(&self, t: f64) -> Vec<String> {
        self.rx
            .iter()
            .filter(|(tt, _)| *tt >= t)
            .filter_map(|(_, m)| match m {
                MavMessage::STATUSTEXT(s) => {
                    Some(s.text.to_str().unwrap_or("").trim_end_matches('\0').to_string())
                }
                _ => None,
            })
            .collect()
    }

    fn count_since(&self, t: f64, pred: impl Fn(&MavMessage) -> bool) -> usize {
        self.rx.iter().filter(|(tt, m)| *tt >= t && pred(m)).count()
    }

    /// ArduPilot to GUIDED, armed and at `alt_m`.
    fn airborne_guided(&mut self, alt_m: f32) {
        let t = self.v.spec().params.startup_s + 0.1;
        self.idle(t);
        assert_eq!(self.set_mode(copter_mode::GUIDED), MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(self.arm(), MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(self.takeoff(alt_m), MavResult::MAV_RESULT_ACCEPTED);
        self.idle(self.t + 15.0);
        assert!((self.v.local_position().z + alt_m as f64).abs() < 0.2, "{:?}", self.v.local_position());
    }
}

const POS: u16 = 3576;
const VEL: u16 = 3527;
const POS_VEL: u16 = 3520;

#[test]
fn ardupilot_refuses_to_arm_until_the_ekf_is_ready() {
    let mut b = Bench::new(Autopilot::ArduPilot, 5.0);
    b.idle(1.0);
    // GUIDED is accepted while disarmed, early on, as on the real SITL.
    assert_eq!(b.set_mode(copter_mode::GUIDED), MavResult::MAV_RESULT_ACCEPTED);
    let t = b.t;
    assert_eq!(b.arm(), MavResult::MAV_RESULT_FAILED);
    assert!(b.texts_since(t).contains(&"Arm: Need Position Estimate".to_string()));
    b.idle(4.9);
    assert_eq!(b.arm(), MavResult::MAV_RESULT_FAILED);
    assert!(!b.armed_by_heartbeat());
    b.idle(5.1);
    assert_eq!(b.arm(), MavResult::MAV_RESULT_ACCEPTED);
    b.idle(6.2);
    let hb = b.last_heartbeat();
    assert!(hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    assert_eq!(hb.custom_mode, copter_mode::GUIDED);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
}

#[test]
fn ardupilot_takes_off_only_in_guided_armed_and_landed() {
    let mut b = Bench::new(Autopilot::ArduPilot, 1.0);
    b.idle(1.5);
    assert_eq!(b.takeoff(10.0), MavResult::MAV_RESULT_FAILED, "disarmed");
    assert_eq!(b.arm(), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(b.takeoff(10.0), MavResult::MAV_RESULT_FAILED, "armed in STABILIZE");
    assert_eq!(b.set_mode(copter_mode::GUIDED), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(b.takeoff(10.0), MavResult::MAV_RESULT_ACCEPTED);
    b.idle(b.t + 15.0);
    assert!((b.v.local_position().z + 10.0).abs() < 0.2, "{:?}", b.v.local_position());
    assert_eq!(b.takeoff(20.0), MavResult::MAV_RESULT_FAILED, "already flying");
    assert_eq!(b.last_heartbeat().system_status, MavState::MAV_STATE_ACTIVE);
}

#[test]
fn ardupilot_disarms_itself_when_no_takeoff_follows() {
    let mut b = Bench::new(Autopilot::ArduPilot, 1.0);
    b.idle(1.5);
    b.set_mode(copter_mode::GUIDED);
    assert_eq!(b.arm(), MavResult::MAV_RESULT_ACCEPTED);
    let armed_at = b.t;
    b.idle(armed_at + 9.0);
    assert!(b.armed_by_heartbeat(), "still armed before DISARM_DELAY");
    b.idle(armed_at + 11.5);
    assert!(!b.armed_by_heartbeat(), "disarmed after DISARM_DELAY (10 s)");
    assert!(b.texts_since(armed_at).contains(&"Disarming motors".to_string()));
}

#[test]
fn a_target_while_still_on_the_ground_cancels_the_takeoff() {
    let mut b = Bench::new(Autopilot::ArduPilot, 1.0);
    b.idle(1.5);
    b.set_mode(copter_mode::GUIDED);
    b.arm();
    assert_eq!(b.takeoff(10.0), MavResult::MAV_RESULT_ACCEPTED);
    b.idle(b.t + 0.5);
    b.setpoint(POS, Vec3::new(5.0, 0.0, -10.0), Vec3::zeros());
    b.idle(b.t + 8.0);
    assert!(b.v.landed() && b.v.armed(), "stays landed and armed");
    assert!(b.v.local_position().z.abs() < 0.01);
}

#[test]
fn velocity_targets_time_out_after_guid_timeout_but_a_position_is_held_forever() {
    let mut b = Bench::new(Autopilot::ArduPilot, 1.0);
    b.airborne_guided(10.0);
    // 2 m/s north for 1 s of targets, then silence.
    let start = b.v.local_position();
    let t0 = b.t;
    b.run(t0 + 1.0, |b| b.setpoint(VEL, Vec3::zeros(), Vec3::new(2.0, 0.0, 0.0)));
    b.idle(t0 + 3.5);
    assert!(b.v.local_velocity().x > 1.5, "still flying the velocity within GUID_TIMEOUT");
    b.idle(t0 + 12.0);
    let travelled = (b.v.local_position() - start).norm();
    assert!(b.v.local_velocity().norm() < 0.05, "braked to a hover: {:?}", b.v.local_velocity());
    assert!(travelled > 6.0 && travelled < 12.0, "{travelled}");
    assert_eq!(b.last_heartbeat().custom_mode, copter_mode::GUIDED);

    // One position target, then 60 s of silence: held.
    let goal = Vec3::new(-20.0, 15.0, -12.0);
    b.setpoint(POS, goal, Vec3::zeros());
    b.idle(b.t + 60.0);
    assert!((b.v.local_position() - goal).norm() < 0.1, "{:?}", b.v.local_position());
    assert_eq!(b.last_heartbeat().custom_mode, copter_mode::GUIDED);

    // Position + velocity: ArduCopter runs the target forward by its
    // velocity until GUID_TIMEOUT (3 s), then holds where it had got to.
    let goal2 = Vec3::new(0.0, 0.0, -10.0);
    b.setpoint(POS_VEL, goal2, Vec3::new(1.0, 0.0, 0.0));
    b.idle(b.t + 30.0);
    let held = goal2 + Vec3::new(3.0, 0.0, 0.0);
    assert!((b.v.local_position() - held).norm() < 0.1, "{:?}", b.v.local_position());
}

#[test]
fn setpoints_for_another_sysid_are_ignored() {
    let mut b = Bench::new(Autopilot::ArduPilot, 1.0);
    b.airborne_guided(10.0);
    let here = b.v.local_position();
    b.run(b.t + 3.0, |b| b.setpoint_to(2, POS, Vec3::new(30.0, 0.0, -10.0), Vec3::zeros()));
    assert!((b.v.local_position() - here).norm() < 0.1);
    assert!(b.v.counters().not_for_us >= 50);
}

#[test]
fn land_lands_and_disarms_and_rtl_returns_home() {
    let mut b = Bench::new(Autopilot::ArduPilot, 1.0);
    b.airborne_guided(10.0);
    b.setpoint(POS, Vec3::new(25.0, -10.0, -10.0), Vec3::zeros());
    b.idle(b.t + 20.0);
    assert_eq!(b.set_mode(copter_mode::RTL), MavResult::MAV_RESULT_ACCEPTED);
    b.idle(b.t + 90.0);
    let p = b.v.local_position();
    assert!(p.xy().norm() < 1.0 && p.z.abs() < 0.01, "home and down: {p:?}");
    assert!(!b.armed_by_heartbeat(), "disarmed after RTL");

    let mut b = Bench::new(Autopilot::ArduPilot, 1.0);
    b.airborne_guided(8.0);
    assert_eq!(b.set_mode(copter_mode::LAND), MavResult::MAV_RESULT_ACCEPTED);
    b.idle(b.t + 25.0);
    assert!(b.v.landed() && !b.armed_by_heartbeat());
}

#[test]
fn ardupilot_streams_nothing_but_heartbeat_until_asked() {
    let mut b = Bench::new(Autopilot::ArduPilot, 2.0);
    b.idle(5.0);
    let pos =
        |m: &MavMessage| matches!(m, MavMessage::LOCAL_POSITION_NED(_) | MavMessage::GLOBAL_POSITION_INT(_));
    assert_eq!(b.count_since(0.0, pos), 0);
    let hb = b.count_since(0.0, |m| matches!(m, MavMessage::HEARTBEAT(_)));
    assert!((5..=7).contains(&hb), "1 Hz heartbeat: {hb}");
    assert_eq!(
        b.cmd(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [32.0, 100_000.0, 0., 0., 0., 0., 0.]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let t = b.t;
    b.idle(t + 5.0);
    let n = b.count_since(t, |m| matches!(m, MavMessage::LOCAL_POSITION_NED(_)));
    assert!((49..=51).contains(&n), "10 Hz for 5 s: {n}");
    // Asked for the origin: it is the vehicle's home.
    b.cmd(MavCmd::MAV_CMD_REQUEST_MESSAGE, [49.0, 0., 0., 0., 0., 0., 0.]);
    let o = b.rx.iter().rev().find_map(|(_, m)| {
        if let MavMessage::GPS_GLOBAL_ORIGIN(o) = m {
            Some(o.clone())
        } else {
            None
        }
    });
    let o = o.expect("origin sent");
    let g = Geodetic::from_mavlink(o.latitude, o.longitude, o.altitude);
    assert!(NedFrame::new(HOME).to_ned(g).norm() < 0.02);
}

#[test]
#[allow(deprecated)]
fn set_gps_global_origin_before_the_ekf_moves_the_local_frame() {
    let mut b = Bench::new(Autopilot::ArduPilot, 4.0);
    let origin = NedFrame::new(HOME).to_geodetic(Vec3::new(-10.0, 5.0, 0.0));
    let (lat, lon, alt) = origin.to_mavlink();
    b.send(MavMessage::SET_GPS_GLOBAL_ORIGIN(SET_GPS_GLOBAL_ORIGIN_DATA {
        latitude: lat,
        longitude: lon,
        altitude: alt,
        target_system: 1,
        time_usec: 0,
    }));
    b.idle(4.5);
    // On the ground at home, 10 m north and 5 m west of the origin.
    let p = b.v.local_position();
    assert!((p - Vec3::new(10.0, -5.0, 0.0)).norm() < 0.05, "{p:?}");
}

#[test]
fn px4_refuses_offboard_without_a_stream_and_accepts_after_one() {
    let mut b = Bench::new(Autopilot::Px4, 2.0);
    b.idle(2.5);
    assert_eq!(b.last_heartbeat().autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    let t = b.t;
    assert_eq!(b.set_px4_mode(6, 0), MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
    assert!(b.texts_since(t).iter().any(|s| s.contains("Offboard")));
    // Half a second of stream is not enough.
    let hold = Vec3::new(0.0, 0.0, -5.0);
    b.run(b.t + 0.5, |b| b.setpoint(POS, hold, Vec3::zeros()));
    assert_ne!(b.set_px4_mode(6, 0), MavResult::MAV_RESULT_ACCEPTED);
    b.run(b.t + 1.0, |b| b.setpoint(POS, hold, Vec3::zeros()));
    assert_eq!(b.set_px4_mode(6, 0), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(b.arm(), MavResult::MAV_RESULT_ACCEPTED);
    // In OFFBOARD a climbing position setpoint takes off.
    b.run(b.t + 10.0, |b| b.setpoint(POS, hold, Vec3::zeros()));
    assert!((b.v.local_position() - hold).norm() < 0.2, "{:?}", b.v.local_position());
    let hb = b.last_heartbeat();
    assert_eq!(hb.custom_mode, px4_mode::OFFBOARD);
    assert_eq!(hb.custom_mode, 393216);

    // The stream stops: hold after COM_OF_LOSS_T.
    let stop = b.t;
    b.idle(stop + 0.8);
    assert_eq!(b.last_heartbeat().custom_mode, px4_mode::OFFBOARD);
    b.idle(stop + 1.6);
    assert_eq!(b.last_heartbeat().custom_mode, px4_mode::HOLD, "AUTO.LOITER after offboard loss");
    b.idle(stop + 10.0);
    assert!((b.v.local_position() - hold).norm() < 0.5, "holds where it was");
}

#[test]
fn pilot_takeover_switches_to_the_hold_mode() {
    let mut b = Bench::new(Autopilot::ArduPilot, 1.0);
    b.airborne_guided(5.0);
    b.v.pilot_takeover(b.t);
    b.idle(b.t + 0.1);
    assert_eq!(b.last_heartbeat().custom_mode, copter_mode::LOITER);
    // Setpoints are no longer flown.
    let here = b.v.local_position();
    b.run(b.t + 3.0, |b| b.setpoint(POS, Vec3::new(20.0, 0.0, -5.0), Vec3::zeros()));
    assert!((b.v.local_position() - here).norm() < 0.2);
}

#[test]
fn signing_accepts_the_key_and_rejects_others() {
    let key = key_from_passphrase("swarm");
    let mut spec = VehicleSpec::new(1, Autopilot::ArduPilot, HOME);
    spec.params.startup_s = 1.0;
    spec.params.origin_set_s = 0.5;
    spec.signing_key = Some(key);
    let mut b = Bench::with_spec(spec);
    b.idle(1.5);
    // Unsigned commands are dropped: no ack at all.
    b.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 1.0,
        param2: copter_mode::GUIDED as f32,
        command: MavCmd::MAV_CMD_DO_SET_MODE,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }));
    assert_eq!(b.v.custom_mode(), copter_mode::STABILIZE);
    assert_eq!(b.v.counters().signing_rejected, 1);
    // Wrong key: dropped too.
    b.key = Some(key_from_passphrase("other"));
    b.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 1.0,
        param2: copter_mode::GUIDED as f32,
        command: MavCmd::MAV_CMD_DO_SET_MODE,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }));
    assert_eq!(b.v.counters().signing_rejected, 2);
    // The right key flies.
    b.key = Some(key);
    b.airborne_guided(5.0);
    let goal = Vec3::new(5.0, 5.0, -5.0);
    b.run(b.t + 8.0, |b| b.setpoint(POS, goal, Vec3::zeros()));
    assert!((b.v.local_position() - goal).norm() < 0.2);
    // Unsigned setpoints are not flown.
    b.key = None;
    b.run(b.t + 5.0, |b| b.setpoint(POS, Vec3::zeros(), Vec3::zeros()));
    assert!((b.v.local_position() - goal).norm() < 0.2);
    assert!(b.v.counters().signing_rejected > 50);
}

#[test]
fn loss_is_as_configured_over_a_seeded_run_and_repeats_with_the_seed() {
    let cfg = FaultConfig { loss: 0.2, duplicate: 0.05, ..Default::default() };
    let run = |seed| {
        let mut l = LinkFaults::new(cfg.clone(), seed);
        let mut got = 0usize;
        for i in 0..10_000 {
            let t = i as f64 * 0.01;
            l.submit(t, vec![i as u8]);
            got += l.due(t).len();
        }
        (got, l.counters)
    };
    let (got, c) = run(7);
    let loss = c.dropped as f64 / c.offered as f64;
    assert!((0.18..0.22).contains(&loss), "loss {loss}");
    let dup = c.duplicated as f64 / (c.offered - c.dropped) as f64;
    assert!((0.04..0.06).contains(&dup), "duplicates {dup}");
    assert_eq!(got as u64, c.offered - c.dropped + c.duplicated);
    assert_eq!(run(7), (got, c), "same seed, same faults");
    assert_ne!(run(8).1, c, "another seed, other faults");
}

#[test]
fn delay_jitter_reorder_cut_and_garbage_behave() {
    let cfg = FaultConfig {
        delay_ms: 100.0,
        jitter_ms: 20.0,
        reorder: 0.1,
        garbage_hz: 50.0,
        events: vec![FaultEvent::Cut { at_s: 5.0, until_s: Some(6.0) }],
        ..Default::default()
    };
    let mut l = LinkFaults::new(cfg, 1);
    let mut delivered: Vec<(f64, u32)> = Vec::new();
    for i in 0..1000u32 {
        let t = i as f64 * 0.01;
        l.submit(t, i.to_le_bytes().to_vec());
        for d in l.due(t) {
            let mut b = [0u8; 4];
            b.copy_from_slice(&d[..4]);
            delivered.push((t, u32::from_le_bytes(b)));
        }
    }
    for (t, i) in &delivered {
        let sent = *i as f64 * 0.01;
        assert!(t - sent >= 0.0999, "delivered {i} after {} s", t - sent);
        assert!(
            !(5.0..6.0).contains(&sent) && !(5.0..6.0).contains(t),
            "nothing crosses the cut: {i} at {t}"
        );
    }
    let out_of_order = delivered.windows(2).filter(|w| w[1].1 < w[0].1).count();
    assert!(out_of_order > 10, "reordering happens: {out_of_order}");
    // Garbage: about 50 per second.
    let mut g = 0;
    for i in 0..=100 {
        g += l.garbage(10.0 + i as f64 * 0.1).len();
    }
    assert!((495..=510).contains(&g), "garbage datagrams in 10 s: {g}");
}

/// As PX4 v1.15 SIH does: LOCAL_POSITION_NED from boot while its EKF has not
/// fused GPS, drifting, and ESTIMATOR_STATUS saying so. The link's session
/// in front of it must not call it Ready (armable, its position good for
/// the pre-flight check) until its estimator vouches for the position, and
/// has done so for the settle time.
#[test]
fn px4_reports_a_drifting_position_before_it_fuses_gps_and_the_session_waits_for_its_estimator() {
    use swarmcore::link::{Lifecycle, Session, SessionConfig};
    let mut spec = VehicleSpec::new(1, Autopilot::Px4, HOME);
    spec.params.startup_s = 20.0;
    spec.params.origin_set_s = 1.0;
    let mut v = SimVehicle::new(spec, 0.0);
    let cfg = SessionConfig::new(1);
    let settle_s = cfg.px4_estimate_settle_s;
    let mut s = Session::new(cfg, 0.0);
    let mut decoder = Decoder::new();
    let (mut ready_at, mut last_local, mut flags_seen) = (None, None, Vec::new());
    let mut most_east_before_ready: f32 = 0.0;
    let mut t = 0.0;
    for _ in 0..((30.0 + settle_s) / 0.05) as usize {
        t += 0.05;
        let mut inbound: Vec<Vec<u8>> = Vec::new();
        while let Some(out) = s.poll_transmit() {
            inbound.push(out);
        }
        let refs: Vec<&[u8]> = inbound.iter().map(|b| b.as_slice()).collect();
        for d in v.step(t, &refs) {
            for f in decoder.decode(&d) {
                match &f.message {
                    MavMessage::LOCAL_POSITION_NED(p) => {
                        last_local = Some((t, p.y));
                        if ready_at.is_none() {
                            most_east_before_ready = most_east_before_ready.max(p.y);
                        }
                    }
                    MavMessage::ESTIMATOR_STATUS(e) if flags_seen.last() != Some(&e.flags.bits()) => {
                        flags_seen.push(e.flags.bits())
                    }
                    _ => {}
                }
            }
            s.handle_datagram(t, &d);
        }
        s.poll(t);
        if ready_at.is_none() && s.lifecycle() == Lifecycle::Ready {
            ready_at = Some((t, last_local));
        }
    }
    // Positions came before fusion, drifting east: 0.15 m/s^2 for ~20 s.
    assert!(most_east_before_ready > 25.0, "drifted {most_east_before_ready} m east before fusion");
    let (t_ready, local) = ready_at.expect("ready once fused");
    let settled = 20.0 + settle_s;
    assert!(
        (settled..settled + 0.5).contains(&t_ready),
        "ready at {t_ready:.2} s, not before the estimate settled"
    );
    let (_, east) = local.expect("a position before it");
    assert!(east.abs() < 1.0, "the first position it is ready with is fused, not drifted: {east} m east");
    // No horizontal position and constant-position mode, then fused.
    let pos_abs = EstimatorStatusFlags::ESTIMATOR_POS_HORIZ_ABS.bits();
    let const_pos = EstimatorStatusFlags::ESTIMATOR_CONST_POS_MODE.bits();
    assert_eq!(flags_seen.len(), 2, "{flags_seen:?}");
    assert!(flags_seen[0] & pos_abs == 0 && flags_seen[0] & const_pos != 0, "{flags_seen:?}");
    assert!(flags_seen[1] & pos_abs != 0 && flags_seen[1] & const_pos == 0, "{flags_seen:?}");
}
