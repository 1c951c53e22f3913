//! The pure autopilot model on a simulated clock: what a GCS would see.

use mavlink::dialects::ardupilotmega::*;
use swarmcore::autopilot::{copter as copter_mode, px4 as px4_mode, Autopilot};
use swarmcore::emulator::config::key_from_passphrase;
use swarmcore::emulator::fault::{FaultConfig, FaultEvent, LinkFaults};
use swarmcore::emulator::vehicle::{EmulatedVehicle, VehicleSpec};
use swarmcore::frame::{Geodetic, NedFrame, Vec3};
use swarmcore::link::codec::{encode_v2, Decoder, Encoder, SigningConfig, SigningKey};

const HOME: Geodetic = Geodetic { lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0 };

/// A GCS on a simulated clock in front of one vehicle.
struct Bench {
    v: EmulatedVehicle,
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
            v: EmulatedVehicle::new(spec, 0.0),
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
    let mut v = EmulatedVehicle::new(spec, 0.0);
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

// ----- the geofence: upload, read-back, parameters, breach -----

const FENCE: MavMissionType = MavMissionType::MAV_MISSION_TYPE_FENCE;

/// A square fence `half_m` either side of home, as (lat_e7, lon_e7).
fn fence_square(half_m: f64) -> Vec<(i32, i32)> {
    [(-1.0, -1.0), (-1.0, 1.0), (1.0, 1.0), (1.0, -1.0)]
        .iter()
        .map(|(n, e)| {
            let (lat, lon, _) =
                NedFrame::new(HOME).to_geodetic(Vec3::new(n * half_m, e * half_m, 0.0)).to_mavlink();
            (lat, lon)
        })
        .collect()
}

fn vertex_item(seq: u16, n: usize, (x, y): (i32, i32)) -> MavMessage {
    MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
        param1: n as f32,
        x,
        y,
        z: 0.0,
        seq,
        command: MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        target_system: 1,
        target_component: 1,
        frame: MavFrame::MAV_FRAME_GLOBAL,
        mission_type: FENCE,
        ..Default::default()
    })
}

impl Bench {
    /// Sends `msg` and returns what the vehicle answered at once.
    fn exchange(&mut self, msg: MavMessage) -> Vec<MavMessage> {
        let n = self.rx.len();
        self.send(msg);
        self.rx[n..].iter().map(|(_, m)| m.clone()).collect()
    }

    /// The fence's mission-protocol answers among `msgs`.
    fn mission_replies(msgs: Vec<MavMessage>) -> Vec<MavMessage> {
        msgs.into_iter()
            .filter(|m| {
                matches!(
                    m,
                    MavMessage::MISSION_REQUEST_INT(_)
                        | MavMessage::MISSION_ACK(_)
                        | MavMessage::MISSION_COUNT(_)
                        | MavMessage::MISSION_ITEM_INT(_)
                )
            })
            .collect()
    }

    /// Uploads `vertices` as the commander will, answering every request;
    /// returns the final MISSION_ACK's result.
    fn upload_fence(&mut self, vertices: &[(i32, i32)]) -> MavMissionResult {
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: vertices.len() as u16,
            target_system: 1,
            target_component: 1,
            mission_type: FENCE,
            opaque_id: 0,
        });
        let mut replies = Self::mission_replies(self.exchange(count));
        for _ in 0..=vertices.len() {
            match replies.as_slice() {
                [MavMessage::MISSION_REQUEST_INT(r)] => {
                    assert_eq!(r.mission_type, FENCE);
                    assert_eq!((r.target_system, r.target_component), (255, 190), "addressed to the sender");
                    let item = vertex_item(r.seq, vertices.len(), vertices[usize::from(r.seq)]);
                    replies = Self::mission_replies(self.exchange(item));
                }
                [MavMessage::MISSION_ACK(a)] => {
                    assert_eq!(a.mission_type, FENCE);
                    return a.mavtype;
                }
                other => panic!("one request or ack at a time: {other:?}"),
            }
        }
        panic!("no ack after {} items", vertices.len())
    }

    /// Reads the fence back as the commander will (MISSION_REQUEST_LIST,
    /// then MISSION_REQUEST_INT per item, then MISSION_ACK).
    fn download_fence(&mut self) -> Vec<MISSION_ITEM_INT_DATA> {
        let list = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: FENCE,
        });
        let count = match Self::mission_replies(self.exchange(list)).as_slice() {
            [MavMessage::MISSION_COUNT(c)] if c.mission_type == FENCE => c.count,
            other => panic!("{other:?}"),
        };
        let mut items = Vec::new();
        for seq in 0..count {
            let req = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: 1,
                target_component: 1,
                mission_type: FENCE,
            });
            match Self::mission_replies(self.exchange(req)).as_slice() {
                [MavMessage::MISSION_ITEM_INT(i)] => items.push(i.clone()),
                other => panic!("{other:?}"),
            }
        }
        let done = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: 1,
            target_component: 1,
            mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
            mission_type: FENCE,
            opaque_id: 0,
        });
        assert!(Self::mission_replies(self.exchange(done)).is_empty());
        items
    }

    /// PARAM_SET and the PARAM_VALUE answers to it: (value, type).
    fn param_set(&mut self, name: &str, value: f32, ty: MavParamType) -> Vec<(f32, MavParamType)> {
        let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
            param_type: ty,
        });
        self.exchange(set)
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::PARAM_VALUE(p) if p.param_id.to_str().unwrap_or_default() == name => {
                    Some((p.param_value, p.param_type))
                }
                _ => None,
            })
            .collect()
    }

    /// ArduPilot's fence on: polygon and altitude, `alt_max_m`, `action`.
    fn ardupilot_fence_on(&mut self, alt_max_m: f32, action: f32) {
        use MavParamType::*;
        assert_eq!(self.param_set("FENCE_TYPE", 5.0, MAV_PARAM_TYPE_INT8), [(5.0, MAV_PARAM_TYPE_INT8)]);
        assert_eq!(
            self.param_set("FENCE_ALT_MAX", alt_max_m, MAV_PARAM_TYPE_REAL32),
            [(alt_max_m, MAV_PARAM_TYPE_REAL32)]
        );
        assert_eq!(
            self.param_set("FENCE_ACTION", action, MAV_PARAM_TYPE_INT8),
            [(action, MAV_PARAM_TYPE_INT8)]
        );
        assert_eq!(self.param_set("FENCE_ENABLE", 1.0, MAV_PARAM_TYPE_INT8), [(1.0, MAV_PARAM_TYPE_INT8)]);
    }
}

#[test]
fn a_fence_uploads_and_reads_back_identical_on_both_autopilots() {
    for ap in [Autopilot::ArduPilot, Autopilot::Px4] {
        let mut b = Bench::new(ap, 1.0);
        b.idle(1.5);
        let square = fence_square(30.0);
        assert_eq!(b.upload_fence(&square), MavMissionResult::MAV_MISSION_ACCEPTED, "{ap:?}");
        let back = b.download_fence();
        let sent: Vec<MISSION_ITEM_INT_DATA> = (0..4)
            .map(|i| match vertex_item(i as u16, 4, square[i]) {
                MavMessage::MISSION_ITEM_INT(mut it) => {
                    // Addressed back to the GCS that asked.
                    (it.target_system, it.target_component) = (255, 190);
                    it
                }
                _ => unreachable!(),
            })
            .collect();
        assert_eq!(back, sent, "{ap:?}");
        // The older MISSION_REQUEST gets the same MISSION_ITEM_INT.
        #[allow(deprecated)]
        let old = MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
            seq: 2,
            target_system: 1,
            target_component: 1,
            mission_type: FENCE,
        });
        assert_eq!(Bench::mission_replies(b.exchange(old)), [MavMessage::MISSION_ITEM_INT(sent[2].clone())]);
        // A count of 0 clears it, acked at once.
        assert_eq!(b.upload_fence(&[]), MavMissionResult::MAV_MISSION_ACCEPTED);
        assert!(b.download_fence().is_empty());
    }
}

#[test]
fn a_fence_upload_re_requests_out_of_sequence_and_lost_items_and_restarts_on_a_new_count() {
    let mut b = Bench::new(Autopilot::ArduPilot, 1.0);
    b.idle(1.5);
    let square = fence_square(30.0);
    let count = |n: u16| {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: n,
            target_system: 1,
            target_component: 1,
            mission_type: FENCE,
            opaque_id: 0,
        })
    };
    let requested = |msgs: Vec<MavMessage>| match Bench::mission_replies(msgs).as_slice() {
        [MavMessage::MISSION_REQUEST_INT(r)] => r.seq,
        other => panic!("{other:?}"),
    };
    assert_eq!(requested(b.exchange(count(4))), 0);
    assert_eq!(requested(b.exchange(vertex_item(0, 4, square[0]))), 1);
    // Item 2 before item 1: item 1 is asked for again.
    assert_eq!(requested(b.exchange(vertex_item(2, 4, square[2]))), 1);
    // Silence: item 1 is asked for again after a second.
    let t = b.t;
    b.idle(t + 1.5);
    let again =
        b.rx.iter()
            .filter(|(tt, m)| *tt > t && matches!(m, MavMessage::MISSION_REQUEST_INT(r) if r.seq == 1));
    assert_eq!(again.count(), 1);
    // A new count starts over from item 0.
    assert_eq!(requested(b.exchange(count(4))), 0);
    assert_eq!(b.upload_fence(&square), MavMissionResult::MAV_MISSION_ACCEPTED);
    assert_eq!(b.download_fence().len(), 4);
    // A vertex count in param1 that is not the polygon's is refused.
    let mut wrong = b.exchange(count(3));
    for (i, v) in square.iter().take(3).enumerate() {
        wrong = b.exchange(vertex_item(i as u16, 4, *v));
    }
    assert!(matches!(Bench::mission_replies(wrong).as_slice(),
        [MavMessage::MISSION_ACK(a)] if a.mavtype == MavMissionResult::MAV_MISSION_INVALID_PARAM1));
    assert_eq!(b.download_fence().len(), 4, "the fence before it is kept");
}

#[test]
fn fence_parameters_echo_ardupilot_as_floats_and_px4_integers_bytewise() {
    use MavParamType::*;
    let mut b = Bench::new(Autopilot::ArduPilot, 1.0);
    b.idle(1.5);
    b.ardupilot_fence_on(40.0, 2.0);
    assert!(b.param_set("NO_SUCH_PARAM", 1.0, MAV_PARAM_TYPE_INT8).is_empty(), "unknown: no answer");
    let read = b.exchange(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 1,
        param_id: "FENCE_ACTION".into(),
    }));
    assert!(read.iter().any(|m| matches!(m, MavMessage::PARAM_VALUE(p) if p.param_value == 2.0)));

    let mut b = Bench::new(Autopilot::Px4, 1.0);
    b.idle(1.5);
    let three = f32::from_bits(3);
    assert_eq!(b.param_set("GF_ACTION", three, MAV_PARAM_TYPE_INT32), [(three, MAV_PARAM_TYPE_INT32)]);
    assert_eq!(b.param_set("GF_MAX_VER_DIST", 40.0, MAV_PARAM_TYPE_REAL32), [(40.0, MAV_PARAM_TYPE_REAL32)]);
    // PX4 refuses a set of the wrong type (an INT32 sent as a float 5.0).
    let t = b.t;
    assert!(b.param_set("GF_ACTION", 5.0, MAV_PARAM_TYPE_REAL32).is_empty());
    assert!(b.texts_since(t).iter().any(|s| s.contains("param types mismatch")));
    let read = b.exchange(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 1,
        param_id: "GF_ACTION".into(),
    }));
    assert!(
        read.iter().any(|m| matches!(m, MavMessage::PARAM_VALUE(p) if p.param_value.to_bits() == 3)),
        "still 3"
    );
}

#[test]
fn ardupilot_flown_past_its_fence_returns_to_launch_on_its_own_once() {
    let mut b = Bench::new(Autopilot::ArduPilot, 1.0);
    b.airborne_guided(10.0);
    // Uploaded while armed and flying: accepted, as ArduPilot does.
    assert_eq!(b.upload_fence(&fence_square(30.0)), MavMissionResult::MAV_MISSION_ACCEPTED);
    b.ardupilot_fence_on(40.0, 1.0);
    let t0 = b.t;
    let mut furthest: f64 = 0.0;
    b.run(t0 + 20.0, |b| {
        b.setpoint(POS, Vec3::new(80.0, 0.0, -10.0), Vec3::zeros());
        furthest = furthest.max(b.v.local_position().x);
    });
    assert_eq!(b.last_heartbeat().custom_mode, copter_mode::RTL, "switched itself to RTL");
    assert!(furthest > 30.0 && furthest < 45.0, "turned back at the fence: {furthest} m north");
    b.idle(b.t + 60.0);
    let p = b.v.local_position();
    assert!(p.xy().norm() < 1.0 && b.v.landed(), "home and down: {p:?}");
    let breaches = b.texts_since(t0).iter().filter(|s| *s == "Fence Breached").count();
    assert_eq!(breaches, 1, "{:?}", b.texts_since(t0));
}

#[test]
fn ardupilot_above_its_fence_altitude_lands_when_told_to() {
    let mut b = Bench::new(Autopilot::ArduPilot, 1.0);
    b.airborne_guided(10.0);
    assert_eq!(b.upload_fence(&fence_square(30.0)), MavMissionResult::MAV_MISSION_ACCEPTED);
    b.ardupilot_fence_on(15.0, 2.0);
    let t0 = b.t;
    b.run(t0 + 10.0, |b| b.setpoint(POS, Vec3::new(0.0, 0.0, -25.0), Vec3::zeros()));
    assert_eq!(b.last_heartbeat().custom_mode, copter_mode::LAND);
    assert!(b.v.local_position().z > -18.0, "{:?}", b.v.local_position());
    assert!(b.texts_since(t0).contains(&"Fence Breached".to_string()));
}

#[test]
fn px4_flown_past_its_fence_returns_on_its_own() {
    use MavParamType::*;
    let mut b = Bench::new(Autopilot::Px4, 2.0);
    b.idle(2.5);
    assert_eq!(b.upload_fence(&fence_square(30.0)), MavMissionResult::MAV_MISSION_ACCEPTED);
    let return_mode = f32::from_bits(3);
    assert_eq!(b.param_set("GF_ACTION", return_mode, MAV_PARAM_TYPE_INT32).len(), 1);
    let hover = Vec3::new(0.0, 0.0, -8.0);
    b.run(b.t + 1.5, |b| b.setpoint(POS, hover, Vec3::zeros()));
    assert_eq!(b.set_px4_mode(6, 0), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(b.arm(), MavResult::MAV_RESULT_ACCEPTED);
    b.run(b.t + 8.0, |b| b.setpoint(POS, hover, Vec3::zeros()));
    let t0 = b.t;
    b.run(t0 + 20.0, |b| b.setpoint(POS, Vec3::new(0.0, -80.0, -8.0), Vec3::zeros()));
    assert_eq!(b.last_heartbeat().custom_mode, px4_mode::AUTO_RTL);
    assert!(b.v.local_position().y > -45.0, "{:?}", b.v.local_position());
    assert_eq!(b.texts_since(t0).iter().filter(|s| *s == "Geofence exceeded").count(), 1);
}
