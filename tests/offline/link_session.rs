//! The sans-I/O session with no socket: bytes in, frames out, a simulated
//! clock, against a small scripted vehicle (ArduPilot-like and PX4-like)
//! built here from the codec.

use mavlink::dialects::ardupilotmega::*;
use swarmcore::autopilot::{copter as ardupilot_mode, px4 as px4_mode};
use swarmcore::frame::{Geodetic, NedFrame, Vec3};
use swarmcore::link::session::{OperationError, Target, TYPE_MASK_POSITION};
use swarmcore::link::{
    encode_v2, CommandOutcome, Decoder, Lifecycle, MavMessage, Operation, Session, SessionConfig,
    SessionEvent,
};

const DT: f64 = 0.05;

/// A scripted vehicle: enough of ArduCopter / PX4 on the wire to exercise
/// the session (the built-in autopilots of src/sitl are the full ones).
struct Vehicle {
    sysid: u8,
    px4: bool,
    seq: u8,
    origin: Geodetic,
    mode: u32,
    armed: bool,
    pos: Vec3,
    target: Option<Vec3>,
    climb_to: Option<f64>,
    arm_ready_s: f64,
    /// Times of received setpoints (PX4 OFFBOARD rule).
    setpoints: Vec<f64>,
    last_hb: f64,
    last_pos: f64,
    streaming: bool,
    silent: bool,
    /// Added to time_boot_ms (a reboot sets it back).
    boot_offset_ms: i64,
    /// Every message the GCS sent us, with its time.
    received: Vec<(f64, MavMessage)>,
    decoder: Decoder,
}

impl Vehicle {
    fn new(sysid: u8, px4: bool, origin: Geodetic) -> Self {
        Self {
            sysid,
            px4,
            seq: 0,
            origin,
            mode: if px4 { px4_mode::custom(3, 0) } else { 0 },
            armed: false,
            pos: Vec3::new(0.0, 0.0, 0.0),
            target: None,
            climb_to: None,
            arm_ready_s: 5.0,
            setpoints: Vec::new(),
            last_hb: f64::NEG_INFINITY,
            last_pos: f64::NEG_INFINITY,
            streaming: false,
            silent: false,
            boot_offset_ms: 1000,
            received: Vec::new(),
            decoder: Decoder::new(),
        }
    }

    fn frame(&mut self, out: &mut Vec<u8>, msg: MavMessage) {
        out.extend(encode_v2(self.sysid, 1, self.seq, &msg));
        self.seq = self.seq.wrapping_add(1);
    }

    fn ack(&mut self, out: &mut Vec<u8>, cmd: MavCmd, result: MavResult) {
        let msg = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: cmd,
            result,
            target_system: 255,
            target_component: 190,
            ..Default::default()
        });
        self.frame(out, msg);
    }

    fn text(&mut self, out: &mut Vec<u8>, s: &str) {
        let msg = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_CRITICAL,
            text: s.into(),
            ..Default::default()
        });
        self.frame(out, msg);
    }

    fn offboard_stream_ok(&self, now: f64) -> bool {
        let recent = self.setpoints.iter().filter(|&&t| now - t <= 1.0).count();
        recent >= 5 && self.setpoints.first().is_some_and(|&t| now - t >= 0.9)
    }

    /// Handles one datagram from the GCS; returns the reply datagram.
    fn receive(&mut self, now: f64, bytes: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        for f in self.decoder.decode(bytes) {
            assert_eq!((f.sysid, f.compid), (255, 190), "GCS header");
            self.received.push((now, f.message.clone()));
            match f.message {
                MavMessage::COMMAND_LONG(c) => {
                    assert_eq!((c.target_system, c.target_component), (self.sysid, 1));
                    self.command(now, &mut out, &c);
                }
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                    assert_eq!((sp.target_system, sp.target_component), (self.sysid, 1));
                    assert_eq!(sp.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
                    assert_eq!(sp.type_mask.bits(), TYPE_MASK_POSITION);
                    assert!([sp.x, sp.y, sp.z].iter().all(|v| v.is_finite()));
                    assert!((sp.time_boot_ms as f64 - now * 1000.0).abs() <= DT * 1000.0 + 1.0);
                    self.setpoints.push(now);
                    let guided = if self.px4 { px4_mode::OFFBOARD } else { ardupilot_mode::GUIDED };
                    // ArduPilot: a target while still on the ground cancels the takeoff.
                    let airborne = -self.pos.z > 1.0 || self.px4;
                    if self.mode == guided && self.armed && airborne {
                        self.target = Some(Vec3::new(sp.x as f64, sp.y as f64, sp.z as f64));
                        self.climb_to = None;
                    }
                }
                _ => {}
            }
        }
        out
    }

    fn command(&mut self, now: f64, out: &mut Vec<u8>, c: &COMMAND_LONG_DATA) {
        use MavResult::*;
        match c.command {
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                self.streaming = true;
                self.ack(out, c.command, MAV_RESULT_ACCEPTED);
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                self.ack(out, c.command, MAV_RESULT_ACCEPTED);
                let (lat, lon, alt) = self.origin.to_mavlink();
                let msg = MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
                    latitude: lat,
                    longitude: lon,
                    altitude: alt,
                    time_usec: 0,
                });
                self.frame(out, msg);
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let mode = if self.px4 {
                    px4_mode::custom(c.param2 as u32, c.param3 as u32)
                } else {
                    c.param2 as u32
                };
                if self.px4 && mode == px4_mode::OFFBOARD && !self.offboard_stream_ok(now) {
                    self.ack(out, c.command, MAV_RESULT_DENIED);
                    return;
                }
                self.mode = mode;
                self.ack(out, c.command, MAV_RESULT_ACCEPTED);
            }
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM if c.param1 == 1.0 => {
                if now < self.arm_ready_s {
                    self.ack(out, c.command, MAV_RESULT_FAILED);
                    self.text(out, "PreArm: Need Position Estimate");
                } else {
                    self.armed = true;
                    self.ack(out, c.command, MAV_RESULT_ACCEPTED);
                }
            }
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                self.armed = false;
                self.ack(out, c.command, MAV_RESULT_ACCEPTED);
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                if !self.px4 && self.mode == ardupilot_mode::GUIDED && self.armed && self.pos.z > -0.5 {
                    self.climb_to = Some(-(c.param7 as f64));
                    self.ack(out, c.command, MAV_RESULT_ACCEPTED);
                } else {
                    self.ack(out, c.command, MAV_RESULT_FAILED);
                }
            }
            _ => self.ack(out, c.command, MAV_RESULT_UNSUPPORTED),
        }
    }

    /// Advances the physics by DT and returns what the vehicle sends.
    fn step(&mut self, now: f64) -> Vec<u8> {
        let speed = 5.0 * DT;
        let land = if self.px4 { px4_mode::AUTO_LAND } else { ardupilot_mode::LAND };
        let goal = if !self.armed {
            None
        } else if self.mode == land {
            Some(Vec3::new(self.pos.x, self.pos.y, 0.0))
        } else if let Some(z) = self.climb_to {
            Some(Vec3::new(self.pos.x, self.pos.y, z))
        } else {
            let guided = if self.px4 { px4_mode::OFFBOARD } else { ardupilot_mode::GUIDED };
            if self.mode == guided {
                self.target
            } else {
                None
            }
        };
        if let Some(g) = goal {
            let d = g - self.pos;
            self.pos += if d.norm() <= speed { d } else { d * (speed / d.norm()) };
        }
        if self.armed && self.mode == land && self.pos.z >= -0.01 {
            self.armed = false;
        }
        if self.px4
            && self.mode == px4_mode::OFFBOARD
            && self.setpoints.last().is_some_and(|&t| now - t > 1.0)
        {
            self.mode = px4_mode::AUTO_LOITER; // COM_OF_LOSS_T
        }
        let mut out = Vec::new();
        if self.silent {
            return out;
        }
        if now - self.last_hb >= 1.0 {
            self.last_hb = now;
            let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
            if self.armed {
                base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
            }
            let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: self.mode,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: if self.px4 {
                    MavAutopilot::MAV_AUTOPILOT_PX4
                } else {
                    MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
                },
                base_mode: base,
                system_status: MavState::MAV_STATE_STANDBY,
                mavlink_version: 3,
            });
            self.frame(&mut out, msg);
        }
        if self.streaming && now - self.last_pos >= 0.1 - 1e-9 {
            self.last_pos = now;
            let msg = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: ((now * 1000.0) as i64 + self.boot_offset_ms).max(0) as u32,
                x: self.pos.x as f32,
                y: self.pos.y as f32,
                z: self.pos.z as f32,
                ..Default::default()
            });
            self.frame(&mut out, msg);
        }
        out
    }

    /// The vehicle itself switches mode (a pilot on RC).
    fn pilot_takes_over(&mut self) {
        self.mode = if self.px4 { px4_mode::AUTO_LOITER } else { ardupilot_mode::LOITER };
    }
}

struct Sim {
    v: Vehicle,
    s: Session,
    now: f64,
    events: Vec<(f64, SessionEvent)>,
}

impl Sim {
    fn new(px4: bool) -> Self {
        // The vehicle's EKF origin is 30 m north, 40 m east of the mission origin.
        let mission = Geodetic::new(47.397742, 8.545594, 488.0);
        let origin = NedFrame::new(mission).to_geodetic(Vec3::new(30.0, 40.0, 0.0));
        let mut cfg = SessionConfig::new(1);
        cfg.mission_origin = Some(mission);
        Self { v: Vehicle::new(1, px4, origin), s: Session::new(cfg, 0.0), now: 0.0, events: Vec::new() }
    }

    fn step(&mut self) {
        self.now += DT;
        let bytes = self.v.step(self.now);
        if !bytes.is_empty() {
            self.s.handle_datagram(self.now, &bytes);
        }
        self.s.poll(self.now);
        while let Some(out) = self.s.poll_transmit() {
            let reply = self.v.receive(self.now, &out);
            if !reply.is_empty() {
                self.s.handle_datagram(self.now, &reply);
            }
        }
        self.events.extend(self.s.drain_events().into_iter().map(|e| (self.now, e)));
    }

    /// Steps until `cond` holds, at most `max_s` simulated seconds.
    fn run_until(&mut self, max_s: f64, what: &str, mut cond: impl FnMut(&mut Self) -> bool) {
        let end = self.now + max_s;
        while self.now < end {
            self.step();
            if cond(self) {
                return;
            }
        }
        panic!(
            "{what} not reached within {max_s} s; lifecycle {:?}; vehicle at {:?} mode {} armed {}; state {:?}; events {:#?}",
            self.s.lifecycle(),
            self.v.pos,
            self.v.mode,
            self.v.armed,
            self.s.state(self.now),
            self.events
        );
    }

    fn launched(&self) -> Option<Result<(), OperationError>> {
        self.events.iter().find_map(|(_, e)| match e {
            SessionEvent::OperationFinished { op: Operation::Launch, result } => Some(result.clone()),
            _ => None,
        })
    }

    fn fly_to(&mut self, p: Vec3, max_s: f64) {
        let end = self.now + max_s;
        let mut next = self.now;
        while self.now < end {
            if self.now >= next {
                self.s.send_setpoint(self.now, Target::Position(p)).expect("setpoint sent");
                next += 0.1;
            }
            self.step();
            if self.s.position_m().is_some_and(|q| (q - p).norm() < 0.5) {
                return;
            }
        }
        panic!("not at {p:?} after {max_s} s: {:?}", self.s.position_m());
    }

    fn commands_sent_after(&self, t: f64, cmd: MavCmd) -> usize {
        self.v
            .received
            .iter()
            .filter(|(at, m)| *at > t && matches!(m, MavMessage::COMMAND_LONG(c) if c.command == cmd))
            .count()
    }
}

fn full_lifecycle(px4: bool) {
    let mut sim = Sim::new(px4);
    sim.run_until(3.0, "discovery", |s| s.s.lifecycle() != Lifecycle::Waiting);
    sim.run_until(5.0, "ready", |s| s.s.lifecycle() == Lifecycle::Ready);
    // Intervals were requested for LOCAL_POSITION_NED at the control rate
    // (10 Hz), GLOBAL_POSITION_INT at 2 Hz (nothing is flown on it),
    // SYS_STATUS (the battery) at 1 Hz, GPS_RAW_INT at 1 Hz, BATTERY_STATUS
    // at 0.5 Hz, and on ArduPilot for
    // EKF_STATUS_REPORT at 2 Hz (PX4 streams its estimator's status without
    // being asked, when it does).
    let intervals: Vec<(f32, f32)> = sim
        .v
        .received
        .iter()
        .filter_map(|(_, m)| match m {
            MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                Some((c.param1, c.param2))
            }
            _ => None,
        })
        .collect();
    let mut want = vec![
        (32.0, 100_000.0),
        (33.0, 500_000.0),
        (1.0, 1_000_000.0),
        (24.0, 1_000_000.0),
        (147.0, 2_000_000.0),
    ];
    if !px4 {
        want.push((193.0, 500_000.0));
    }
    assert_eq!(intervals, want);
    let off = sim.s.frame_map().expect("origin learned").offset();
    assert!((off - Vec3::new(30.0, 40.0, 0.0)).norm() < 0.01, "{off:?}");

    let t_launch = sim.now;
    sim.s.launch(sim.now, 10.0).expect("launch starts");
    sim.run_until(30.0, "airborne", |s| s.launched().is_some());
    assert_eq!(sim.launched(), Some(Ok(())));
    assert_eq!(sim.s.lifecycle(), Lifecycle::Airborne);
    let p = sim.s.position_m().expect("position");
    // Done within 1 m of 10 m (`reached_takeoff_altitude`), never early.
    assert!((-11.0..=-8.99).contains(&p.z), "climbed near 10 m: {p:?}");
    // It took off from its own origin, 30 m N / 40 m E in the mission frame.
    assert!((p.x - 30.0).abs() < 0.1 && (p.y - 40.0).abs() < 0.1, "{p:?}");

    if px4 {
        // OFFBOARD was asked only after >= 1 s of setpoints, then armed.
        let first_sp = sim
            .v
            .received
            .iter()
            .find(|(_, m)| matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)))
            .map(|(t, _)| *t)
            .expect("setpoints streamed");
        let first_mode = sim
            .v
            .received
            .iter()
            .find(
                |(_, m)| matches!(m, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE),
            )
            .map(|(t, m)| match m {
                MavMessage::COMMAND_LONG(c) => (*t, c.param1, c.param2),
                _ => unreachable!(),
            })
            .expect("OFFBOARD asked");
        assert!(
            first_mode.0 - first_sp >= 0.95,
            "OFFBOARD asked {:.2} s after the stream",
            first_mode.0 - first_sp
        );
        assert_eq!((first_mode.1, first_mode.2), (1.0, 6.0));
        assert_eq!(sim.v.mode, px4_mode::OFFBOARD);
    } else {
        // Arming was refused during start-up, with its reason, then retried.
        let refusals: Vec<_> = sim
            .events
            .iter()
            .filter_map(|(_, e)| match e {
                SessionEvent::CommandFinished {
                    command: 400,
                    outcome: CommandOutcome::Refused(4),
                    reason,
                    ..
                } => Some(reason.clone()),
                _ => None,
            })
            .collect();
        assert!(!refusals.is_empty(), "arm refused during start-up");
        assert!(
            refusals.iter().all(|r| r.as_deref() == Some("PreArm: Need Position Estimate")),
            "{refusals:?}"
        );
        // Takeoff came before any position target (a target on the ground cancels it).
        let takeoff = sim
            .v
            .received
            .iter()
            .find(
                |(_, m)| matches!(m, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_NAV_TAKEOFF),
            )
            .map(|(t, _)| *t)
            .expect("takeoff sent");
        assert!(takeoff > t_launch);
        assert!(!sim
            .v
            .received
            .iter()
            .any(|(_, m)| matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_))));
    }

    // In swarm: fly to a mission-frame point.
    sim.fly_to(Vec3::new(5.0, -3.0, -12.0), 30.0);
    assert_eq!(sim.s.lifecycle(), Lifecycle::InSwarm);
    let local = sim.v.pos;
    assert!((local - Vec3::new(-25.0, -43.0, -12.0)).norm() < 0.5, "vehicle-local {local:?}");
    let st = sim.s.state(sim.now);
    assert!(st.telemetry_age_s.is_some_and(|a| a < 0.5));
    assert!(st.armed);

    sim.s.hold(sim.now).expect("hold");
    sim.run_until(5.0, "holding", |s| s.s.lifecycle() == Lifecycle::Holding);
    let hold = if px4 { px4_mode::AUTO_LOITER } else { ardupilot_mode::LOITER };
    sim.run_until(5.0, "hold mode", |s| s.v.mode == hold);

    sim.s.land(sim.now).expect("land");
    sim.run_until(5.0, "landing", |s| s.s.lifecycle() == Lifecycle::Landing);
    sim.run_until(30.0, "landed", |s| s.s.lifecycle() == Lifecycle::Landed);
    assert!(!sim.v.armed);
}

#[test]
fn ardupilot_full_lifecycle_bytes_in_frames_out() {
    full_lifecycle(false);
}

#[test]
fn px4_full_lifecycle_bytes_in_frames_out() {
    full_lifecycle(true);
}

#[test]
fn px4_offboard_refused_without_stream_is_retried_after_streaming() {
    let mut sim = Sim::new(true);
    sim.run_until(5.0, "ready", |s| s.s.lifecycle() == Lifecycle::Ready);
    // Ask OFFBOARD directly, with no stream: refused.
    let id = sim.s.command_long(sim.now, MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    sim.run_until(2.0, "refusal", |s| {
        s.events.iter().any(|(_, e)| matches!(e, SessionEvent::CommandFinished { id: i, outcome: CommandOutcome::Refused(2), .. } if *i == id))
    });
    assert_ne!(sim.v.mode, px4_mode::OFFBOARD);
    // The launch streams first and gets OFFBOARD.
    sim.s.launch(sim.now, 5.0).expect("launch");
    sim.run_until(30.0, "airborne", |s| s.launched().is_some());
    assert_eq!(sim.launched(), Some(Ok(())));
}

#[test]
fn preempted_vehicle_is_reported_and_never_switched_back() {
    for px4 in [false, true] {
        let mut sim = Sim::new(px4);
        sim.run_until(5.0, "ready", |s| s.s.lifecycle() == Lifecycle::Ready);
        sim.s.launch(sim.now, 10.0).expect("launch");
        sim.run_until(30.0, "airborne", |s| s.launched().is_some());
        sim.fly_to(Vec3::new(30.0, 45.0, -10.0), 20.0);
        assert_eq!(sim.s.lifecycle(), Lifecycle::InSwarm);
        sim.v.pilot_takes_over();
        let t = sim.now;
        sim.run_until(3.0, "preempted", |s| s.s.lifecycle() == Lifecycle::Preempted);
        // The controller keeps trying to stream: refused, and no mode command goes out.
        for _ in 0..100 {
            assert!(sim.s.send_setpoint(sim.now, Target::Position(Vec3::new(30.0, 50.0, -10.0))).is_err());
            sim.step();
        }
        assert_eq!(sim.commands_sent_after(t, MavCmd::MAV_CMD_DO_SET_MODE), 0, "px4={px4}");
        assert_eq!(sim.s.lifecycle(), Lifecycle::Preempted);
        assert!(sim.events.iter().any(|(_, e)| matches!(e, SessionEvent::Preempted { .. })));
    }
}

#[test]
fn silent_vehicle_is_lost_after_timeout_and_recovered_with_intervals_requested_again() {
    let mut sim = Sim::new(false);
    sim.run_until(5.0, "ready", |s| s.s.lifecycle() == Lifecycle::Ready);
    sim.v.silent = true;
    let t_cut = sim.now;
    sim.run_until(5.0, "lost", |s| s.s.lifecycle() == Lifecycle::Lost);
    // Lost between the timeout (3 s after the last heartbeat) and timeout + 0.5 s of the cut.
    let lost_after = sim.now - t_cut;
    assert!(lost_after <= 3.0 + 0.5 + 1e-9, "lost {lost_after:.2} s after the cut");
    let before = sim.commands_sent_after(0.0, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
    sim.v.silent = false;
    sim.run_until(3.0, "recovered", |s| s.s.lifecycle() == Lifecycle::Recovered);
    sim.run_until(1.0, "intervals re-requested", |s| {
        s.commands_sent_after(0.0, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL) >= before + 2
    });
    assert!(sim.events.iter().any(|(_, e)| matches!(e, SessionEvent::Lost)));
    // Recovered stays until the operator lets it rejoin.
    for _ in 0..40 {
        sim.step();
    }
    assert_eq!(sim.s.lifecycle(), Lifecycle::Recovered);
    sim.s.rejoin();
    sim.step();
    assert_eq!(sim.s.lifecycle(), Lifecycle::Ready);
}

#[test]
fn non_finite_setpoints_are_refused_and_counted() {
    let mut sim = Sim::new(false);
    sim.run_until(5.0, "ready", |s| s.s.lifecycle() == Lifecycle::Ready);
    let n = sim.v.received.len();
    for bad in [f64::NAN, f64::INFINITY, 1e39] {
        assert!(sim.s.send_setpoint(sim.now, Target::Position(Vec3::new(bad, 0.0, -5.0))).is_err());
    }
    sim.step();
    assert_eq!(sim.s.counters().dropped, 3);
    assert!(!sim.v.received[n..]
        .iter()
        .any(|(_, m)| matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_))));
}

#[test]
fn reboot_is_detected_and_intervals_and_origin_are_requested_again() {
    let mut sim = Sim::new(false);
    sim.run_until(5.0, "ready", |s| s.s.lifecycle() == Lifecycle::Ready);
    sim.run_until(10.0, "a few seconds of uptime", |s| s.now > 8.0);
    let intervals = sim.commands_sent_after(0.0, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
    let t = sim.now;
    // The vehicle boots again: its time_boot_ms restarts near zero.
    sim.v.boot_offset_ms = -((sim.now * 1000.0) as i64) + 200;
    sim.run_until(1.0, "reboot seen", |s| s.events.iter().any(|(_, e)| matches!(e, SessionEvent::Rebooted)));
    sim.run_until(1.0, "intervals again", |s| {
        s.commands_sent_after(0.0, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL) >= intervals + 2
    });
    assert!(sim.commands_sent_after(t, MavCmd::MAV_CMD_REQUEST_MESSAGE) >= 1, "origin asked again");
    sim.run_until(2.0, "origin back", |s| s.s.origin().is_some());
}

#[test]
fn a_pilot_switching_mode_while_we_hold_is_preemption_and_launch_rejoins_in_the_air() {
    let mut sim = Sim::new(false);
    sim.run_until(5.0, "ready", |s| s.s.lifecycle() == Lifecycle::Ready);
    sim.s.launch(sim.now, 8.0).expect("launch");
    sim.run_until(30.0, "airborne", |s| s.launched().is_some());
    sim.s.hold(sim.now).expect("hold");
    sim.run_until(5.0, "holding", |s| {
        s.s.lifecycle() == Lifecycle::Holding && s.s.state(s.now).operation.is_none()
    });
    // The pilot takes the sticks: ALT_HOLD.
    sim.v.mode = 2;
    sim.run_until(3.0, "preempted", |s| s.s.lifecycle() == Lifecycle::Preempted);
    // The operator takes it back explicitly: GUIDED again, no new takeoff.
    let t = sim.now;
    sim.events.clear();
    sim.s.launch(sim.now, 8.0).expect("launch again");
    sim.run_until(5.0, "rejoined", |s| s.launched().is_some());
    assert_eq!(sim.launched(), Some(Ok(())));
    assert_eq!(sim.commands_sent_after(t, MavCmd::MAV_CMD_NAV_TAKEOFF), 0);
    assert_eq!(sim.v.mode, ardupilot_mode::GUIDED);
    sim.fly_to(Vec3::new(30.0, 35.0, -8.0), 20.0);
    assert_eq!(sim.s.lifecycle(), Lifecycle::InSwarm);
}
