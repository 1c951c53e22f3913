//! The sans-I/O per-vehicle session: frames and a time in, events and frames
//! out. No sockets, no clock reads: every entry point takes `now_s`, seconds
//! since swarmcore started on a monotonic clock (it is also the
//! `time_boot_ms` of our setpoints), so tests drive it with a simulated clock.
//!
//! The lifecycle is derived from facts (heartbeat, mode, armed flag,
//! altitude, origin, our operation in progress) rather than from a chain of
//! transitions, so a missed frame never wedges it; side states (lost,
//! recovered, preempted) are sticky until the operator acts.

use std::collections::VecDeque;

use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavFrame, MavModeFlag, MavResult, MavState, MavType, PositionTargetTypemask,
    COMMAND_LONG_DATA, GLOBAL_POSITION_INT_DATA, GPS_GLOBAL_ORIGIN_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::MessageData;

use super::codec::{
    Decoder, Encoder, Frame, MavMessage, SigningConfig, GCS_COMPID_DEFAULT, GCS_SYSID_DEFAULT,
};
use super::estimator::{self, EstimateReport};
use crate::frame::{FrameMap, Geodetic, NedFrame, Vec3};

/// type_mask for a position-only target (bits = ignore): 0x0DF8.
pub const TYPE_MASK_POSITION: u16 = 3576;
/// type_mask for a velocity-only target: 0x0DC7.
pub const TYPE_MASK_VELOCITY: u16 = 3527;
/// type_mask for position + velocity feed-forward: 0x0DC0.
pub const TYPE_MASK_POSITION_VELOCITY: u16 = 3520;

/// Message ids we ask for (rust-mavlink's).
const MSG_LOCAL_POSITION_NED: u32 = LOCAL_POSITION_NED_DATA::ID;
const MSG_GLOBAL_POSITION_INT: u32 = GLOBAL_POSITION_INT_DATA::ID;
const MSG_GPS_GLOBAL_ORIGIN: u32 = GPS_GLOBAL_ORIGIN_DATA::ID;

use crate::autopilot::{copter, px4, Autopilot};

/// A vehicle's place in the lifecycle of docs/ARCHITECTURE.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Lifecycle {
    /// Expected from config, no heartbeat yet.
    Waiting,
    /// Heartbeat seen, autopilot known.
    Discovered,
    /// Message intervals requested and the EKF origin known.
    Configured,
    /// Configured and with a position estimate: armable as far as we can tell.
    Ready,
    /// Armed, on the ground.
    Armed,
    /// Armed and climbed to the takeoff altitude; not yet streaming targets.
    Airborne,
    /// In GUIDED / OFFBOARD, following our setpoints.
    InSwarm,
    /// In a hold mode we asked for.
    Holding,
    /// Landing (LAND or RTL), by our request.
    Landing,
    /// Disarmed after a flight.
    Landed,
    /// Link timeout: a failure for the swarm.
    Lost,
    /// Heartbeat back after a loss; rejoins only when the operator allows.
    Recovered,
    /// Someone else changed the mode; we never switch it back.
    Preempted,
}

/// A high-level operation the session runs on the operator's behalf.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Operation {
    /// Mode for external control, arm, take off, climb to altitude.
    Launch,
    /// Hold position (ArduPilot LOITER/BRAKE, PX4 AUTO.LOITER).
    Hold,
    /// Land here.
    Land,
    /// Return to launch.
    Rtl,
    /// Disarm (or kill when forced).
    Disarm,
}

/// Identifies one command sent with [`Session::command_long`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub struct CommandId(pub u64);

/// How a command ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum CommandOutcome {
    /// COMMAND_ACK MAV_RESULT_ACCEPTED.
    Accepted,
    /// COMMAND_ACK with another result (the raw MAV_RESULT value: 1
    /// temporarily rejected, 2 denied, 3 unsupported, 4 failed, ...).
    Refused(u8),
    /// No ack after every attempt.
    TimedOut,
    /// Replaced by a newer command with the same id, or the link was lost.
    Cancelled,
}

/// Where the EKF origin came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum OriginSource {
    /// GPS_GLOBAL_ORIGIN from the vehicle.
    GpsGlobalOrigin,
    /// Derived from a GLOBAL_POSITION_INT / LOCAL_POSITION_NED pair.
    GlobalVsLocal,
    /// A configured offset (GPS-less setups).
    ConfiguredOffset,
}

/// A setpoint in the mission frame (NED metres, m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// Go to and hold a position.
    Position(Vec3),
    /// Fly a velocity (ArduPilot stops after GUID_TIMEOUT without a new one).
    Velocity(Vec3),
    /// Position with a velocity feed-forward.
    PositionVelocity(Vec3, Vec3),
}

/// What happened, for the caller to act on.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum SessionEvent {
    /// First heartbeat (or first after a reboot).
    Discovered {
        /// The flight stack.
        autopilot: Autopilot,
    },
    /// The lifecycle changed.
    Lifecycle {
        /// Before.
        from: Lifecycle,
        /// After.
        to: Lifecycle,
    },
    /// The EKF origin is known (or changed).
    OriginLearned {
        /// The origin.
        origin: Option<Geodetic>,
        /// Where it came from.
        source: OriginSource,
        /// The vehicle's EKF origin in the mission frame, metres.
        offset_m: [f64; 3],
    },
    /// A command finished.
    CommandFinished {
        /// Its handle.
        id: CommandId,
        /// MAV_CMD value.
        command: u32,
        /// How it ended.
        outcome: CommandOutcome,
        /// Attempts sent.
        attempts: u32,
        /// The vehicle's STATUSTEXT reason for a refusal, when it gave one.
        reason: Option<String>,
    },
    /// An operation finished.
    OperationFinished {
        /// Which.
        op: Operation,
        /// Ok, or the reason it failed (with the vehicle's STATUSTEXT if any).
        result: Result<(), OperationError>,
    },
    /// Mode or armed state changed, seen in HEARTBEAT.
    ModeChanged {
        /// custom_mode.
        custom_mode: u32,
        /// Human name.
        mode: String,
        /// Armed flag.
        armed: bool,
    },
    /// A STATUSTEXT from the vehicle.
    StatusText {
        /// MAV_SEVERITY.
        severity: u8,
        /// The text.
        text: String,
    },
    /// No heartbeat within the link timeout.
    Lost,
    /// Heartbeat back after a loss.
    Recovered,
    /// Someone else changed the mode while we were in control.
    Preempted {
        /// The mode it is in now.
        mode: String,
    },
    /// The vehicle's boot time went backwards: it rebooted.
    Rebooted,
}

/// Everything the session counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SessionCounters {
    /// Frames from this vehicle handled.
    pub frames_in: u64,
    /// Frames queued for sending.
    pub frames_out: u64,
    /// Bad CRC (from [`Session::handle_datagram`]).
    pub bad_crc: u64,
    /// Unparseable bytes or frames.
    pub unparseable: u64,
    /// Valid frames from another sysid (or a non-autopilot component's
    /// position messages), ignored.
    pub unknown_sender: u64,
    /// Setpoints refused (non-finite, no origin) or frames not sent.
    pub dropped: u64,
    /// Command retries sent.
    pub command_retries: u64,
}

/// A snapshot of one vehicle, for the controller and the API.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct VehicleState {
    /// Vehicle sysid.
    pub sysid: u8,
    /// Lifecycle.
    pub lifecycle: Lifecycle,
    /// Flight stack, once a heartbeat was seen.
    pub autopilot: Option<Autopilot>,
    /// custom_mode from the last heartbeat.
    pub custom_mode: Option<u32>,
    /// Mode name.
    pub mode: String,
    /// Armed flag from the last heartbeat.
    pub armed: bool,
    /// Position in the mission frame, NED metres.
    pub position_m: Option<[f64; 3]>,
    /// Velocity in mission axes, m/s.
    pub velocity_mps: Option<[f64; 3]>,
    /// Age of the position telemetry, seconds.
    pub telemetry_age_s: Option<f64>,
    /// Age of the last heartbeat, seconds.
    pub heartbeat_age_s: Option<f64>,
    /// Height above the ground where it armed (before arming: above its
    /// EKF origin), metres, from the vehicle's own telemetry: what says it
    /// has taken off, whatever the mission frame makes of its position.
    pub height_m: Option<f64>,
    /// The EKF origin, when known as a geodetic point.
    pub origin: Option<Geodetic>,
    /// Where the origin came from.
    pub origin_source: Option<OriginSource>,
    /// The last STATUSTEXT.
    pub last_statustext: Option<String>,
    /// Operation in progress.
    pub operation: Option<Operation>,
    /// The estimator's last health report, if the vehicle sends one.
    pub estimate: Option<EstimateReport>,
    /// Counters.
    pub counters: SessionCounters,
}

/// Per-vehicle settings.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    /// The vehicle's sysid.
    pub sysid: u8,
    /// Component we address (the autopilot, 1).
    pub target_compid: u8,
    /// Our sysid (255: what ArduPilot's GCS failsafe counts).
    pub gcs_sysid: u8,
    /// Our compid (190).
    pub gcs_compid: u8,
    /// LOCAL_POSITION_NED / GLOBAL_POSITION_INT rate to request: the control rate.
    pub telemetry_rate_hz: f64,
    /// Silence after which the vehicle is lost: no valid frame at all from
    /// its sysid (heartbeat or telemetry) for this long. Judging by the 1 Hz
    /// heartbeat alone declares a healthy vehicle lost whenever three
    /// heartbeats in a row are dropped (p = 0.8% per second at 20% loss),
    /// while its 10 Hz telemetry is still arriving.
    pub link_timeout_s: f64,
    /// Command retry period.
    pub command_retry_s: f64,
    /// Attempts per command before TimedOut.
    pub command_attempts: u32,
    /// Time a refusal waits for the STATUSTEXT that explains it.
    pub refusal_reason_grace_s: f64,
    /// Arming retry period while refused during start-up.
    pub arm_retry_s: f64,
    /// Give up arming after this long.
    pub arm_give_up_s: f64,
    /// Give up a takeoff that has not climbed after this long.
    pub takeoff_timeout_s: f64,
    /// Re-ask GPS_GLOBAL_ORIGIN this often until known.
    pub origin_retry_s: f64,
    /// Use the GLOBAL_POSITION_INT / LOCAL_POSITION_NED fallback after this
    /// long without GPS_GLOBAL_ORIGIN once both stream.
    pub origin_fallback_after_s: f64,
    /// The vehicle's EKF origin in the mission frame, for GPS-less setups.
    pub origin_offset_m: Option<Vec3>,
    /// The mission origin (else: this vehicle's own origin, until the fleet
    /// sets one with [`Session::set_mission_frame`]).
    pub mission_origin: Option<Geodetic>,
    /// ArduPilot hold mode: LOITER (5) or BRAKE (17).
    pub ardupilot_hold_mode: u32,
    /// PX4: stream setpoints this long before asking OFFBOARD.
    pub px4_prestream_s: f64,
    /// Rate of the session's own setpoint stream during a PX4 launch.
    pub px4_stream_rate_hz: f64,
    /// Mode change confirmation timeout (HEARTBEAT).
    pub mode_confirm_timeout_s: f64,
    /// Rejoin automatically after recovery.
    pub auto_rejoin: bool,
    /// MAVLink 2 signing for this vehicle.
    pub signing: Option<SigningConfig>,
    /// UNIX time (us) at `now_s = 0`, for signing timestamps only.
    pub unix_us_at_start: u64,
}

impl SessionConfig {
    /// Defaults for vehicle `sysid`.
    pub fn new(sysid: u8) -> Self {
        Self {
            sysid,
            target_compid: 1,
            gcs_sysid: GCS_SYSID_DEFAULT,
            gcs_compid: GCS_COMPID_DEFAULT,
            telemetry_rate_hz: 10.0,
            link_timeout_s: 3.0,
            command_retry_s: 1.0,
            command_attempts: 5,
            refusal_reason_grace_s: 0.25,
            arm_retry_s: 1.0,
            arm_give_up_s: 90.0,
            takeoff_timeout_s: 60.0,
            origin_retry_s: 5.0,
            origin_fallback_after_s: 5.0,
            origin_offset_m: None,
            mission_origin: None,
            ardupilot_hold_mode: copter::LOITER,
            px4_prestream_s: 1.0,
            px4_stream_rate_hz: 10.0,
            mode_confirm_timeout_s: 3.0,
            auto_rejoin: false,
            signing: None,
            unix_us_at_start: 0,
        }
    }
}

#[derive(Debug, Clone)]
enum CmdPurpose {
    User,
    Interval,
    OriginRequest,
    Op,
}

#[derive(Debug, Clone)]
struct Pending {
    id: CommandId,
    cmd: MavCmd,
    params: [f32; 7],
    attempts: u32,
    sent_s: f64,
    purpose: CmdPurpose,
    /// Refused: result and when; waits `refusal_reason_grace_s` for STATUSTEXT.
    refused: Option<(u8, f64)>,
    reasons: Vec<String>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum LaunchStage {
    /// ArduPilot: GUIDED requested, waiting for HEARTBEAT.
    SetGuided,
    /// PX4: streaming setpoints before OFFBOARD.
    PreStream { since_s: f64 },
    /// PX4: OFFBOARD requested.
    SetOffboard,
    /// Arm requested (or waiting to retry at `retry_s`).
    Arm { retry_s: Option<f64> },
    /// ArduPilot: NAV_TAKEOFF sent; PX4: climbing setpoint streaming.
    Climb { since_s: f64 },
}

#[derive(Debug, Clone)]
struct OpState {
    op: Operation,
    started_s: f64,
    launch: Option<LaunchStage>,
    alt_m: f64,
    /// Mode we wait to see in HEARTBEAT.
    want_mode: Option<u32>,
    last_reason: Option<String>,
    /// A launch that takes a vehicle already flying (never arms or takes
    /// off): done once in GUIDED / OFFBOARD.
    take_over: bool,
}

/// One vehicle's link state machine.
#[derive(Debug)]
pub struct Session {
    cfg: SessionConfig,
    encoder: Encoder,
    decoder: Decoder,
    tx: VecDeque<Vec<u8>>,
    events: VecDeque<SessionEvent>,
    next_cmd: u64,
    pending: Vec<Pending>,
    /// Commands waiting for an earlier command of the same id to finish.
    /// COMMAND_ACK names only the command, so two of one id in flight (the
    /// two SET_MESSAGE_INTERVAL requests) cannot be told apart: an ack for
    /// the second would settle the first, which may have been lost.
    deferred: VecDeque<Pending>,
    counters: SessionCounters,

    autopilot: Option<Autopilot>,
    autopilot_compid: u8,
    last_heartbeat_s: Option<f64>,
    /// Last valid frame of any kind from the vehicle's autopilot: the link monitor's evidence.
    last_frame_s: Option<f64>,
    custom_mode: Option<u32>,
    armed: bool,
    lost: bool,
    recovered: bool,
    preempted: bool,
    /// Mode we set and expect to stay in.
    controlled_mode: Option<u32>,
    /// Mode requested and not yet confirmed, with the request time.
    requested_mode: Option<(u32, f64)>,
    in_swarm: bool,
    has_flown: bool,
    flying: bool,
    ground_z: Option<f64>,
    lifecycle: Lifecycle,
    op: Option<OpState>,
    caller_streams: bool,
    last_stream_s: f64,
    launch_target_local: Option<Vec3>,

    intervals_done: u8,
    intervals_sent: bool,
    pending_configure: bool,
    origin: Option<Geodetic>,
    origin_source: Option<OriginSource>,
    origin_asked_s: Option<f64>,
    first_pair_s: Option<f64>,
    mission: Option<NedFrame>,
    map: Option<FrameMap>,

    local_pos: Option<(Vec3, Vec3, f64, u32)>,
    global_pos: Option<(Geodetic, f64, u32, i32)>,
    last_boot_ms: Option<u32>,
    last_statustext: Option<String>,
    last_now_s: f64,
    /// The estimator's last health report (EKF_STATUS_REPORT / ESTIMATOR_STATUS).
    estimate: Option<EstimateReport>,
}

impl Session {
    /// A session for `cfg.sysid`, created at `now_s` (before or at its first heartbeat).
    pub fn new(cfg: SessionConfig, _now_s: f64) -> Self {
        let mut encoder = Encoder::new(cfg.gcs_sysid, cfg.gcs_compid);
        encoder.set_signing(cfg.signing.clone());
        let decoder = match &cfg.signing {
            Some(s) => Decoder::with_signing(s.clone()),
            None => Decoder::new(),
        };
        let mission = cfg.mission_origin.map(NedFrame::new);
        let mut s = Self {
            encoder,
            decoder,
            tx: VecDeque::new(),
            events: VecDeque::new(),
            next_cmd: 1,
            pending: Vec::new(),
            deferred: VecDeque::new(),
            counters: SessionCounters::default(),
            autopilot: None,
            autopilot_compid: cfg.target_compid,
            last_heartbeat_s: None,
            last_frame_s: None,
            custom_mode: None,
            armed: false,
            lost: false,
            recovered: false,
            preempted: false,
            controlled_mode: None,
            requested_mode: None,
            in_swarm: false,
            has_flown: false,
            flying: false,
            ground_z: None,
            lifecycle: Lifecycle::Waiting,
            op: None,
            caller_streams: false,
            last_stream_s: f64::NEG_INFINITY,
            launch_target_local: None,
            intervals_done: 0,
            intervals_sent: false,
            pending_configure: false,
            origin: None,
            origin_source: None,
            origin_asked_s: None,
            first_pair_s: None,
            mission,
            map: None,
            local_pos: None,
            global_pos: None,
            last_boot_ms: None,
            last_statustext: None,
            last_now_s: 0.0,
            estimate: None,
            cfg,
        };
        if let Some(off) = s.cfg.origin_offset_m {
            s.map = Some(FrameMap::from_offset(off));
            s.origin_source = Some(OriginSource::ConfiguredOffset);
        }
        s
    }

    /// The vehicle's sysid.
    pub fn sysid(&self) -> u8 {
        self.cfg.sysid
    }

    /// The session's settings.
    pub fn config(&self) -> &SessionConfig {
        &self.cfg
    }

    /// Current lifecycle.
    pub fn lifecycle(&self) -> Lifecycle {
        self.lifecycle
    }

    /// The flight stack, once known.
    pub fn autopilot(&self) -> Option<Autopilot> {
        self.autopilot
    }

    /// The map from this vehicle's local NED frame to the mission frame, once
    /// its origin is known.
    pub fn frame_map(&self) -> Option<FrameMap> {
        self.map
    }

    /// The learned EKF origin.
    pub fn origin(&self) -> Option<Geodetic> {
        self.origin
    }

    /// Sets the mission frame (the fleet's common origin); recomputes the map.
    pub fn set_mission_frame(&mut self, mission: NedFrame) {
        self.mission = Some(mission);
        if let Some(o) = self.origin {
            self.map = Some(FrameMap::new(&mission, o));
        }
    }

    /// The mission frame, when set.
    pub fn mission_frame(&self) -> Option<NedFrame> {
        self.mission
    }

    // ----- input -----

    /// Parses a datagram (with this session's own decoder and signing
    /// policy) and handles the frames of this vehicle.
    pub fn handle_datagram(&mut self, now_s: f64, datagram: &[u8]) {
        let before = self.decoder.counters;
        let frames = self.decoder.decode(datagram);
        let after = self.decoder.counters;
        self.counters.bad_crc += after.bad_crc - before.bad_crc;
        self.counters.unparseable +=
            (after.unparseable - before.unparseable) + (after.unknown_message - before.unknown_message);
        self.counters.dropped += (after.bad_signature - before.bad_signature)
            + (after.unsigned_rejected - before.unsigned_rejected);
        for f in &frames {
            self.handle_frame(now_s, f);
        }
    }

    /// Checks a raw frame against this vehicle's signing policy with its own
    /// decoder (counting rejections) and returns the accepted frames; the
    /// socket layer calls it before trusting a frame's sender address.
    pub fn verify_datagram(&mut self, datagram: &[u8]) -> Vec<Frame> {
        let before = self.decoder.counters;
        let frames = self.decoder.decode(datagram);
        let after = self.decoder.counters;
        self.counters.dropped += (after.bad_signature - before.bad_signature)
            + (after.unsigned_rejected - before.unsigned_rejected);
        frames
    }

    /// Handles one already checked frame. Frames of other sysids are counted
    /// as unknown sender and ignored.
    pub fn handle_frame(&mut self, now_s: f64, frame: &Frame) {
        if frame.sysid != self.cfg.sysid {
            self.counters.unknown_sender += 1;
            return;
        }
        self.handle_message(now_s, frame.compid, &frame.message);
    }

    /// Handles one message from (this vehicle's sysid, `compid`).
    pub fn handle_message(&mut self, now_s: f64, compid: u8, msg: &MavMessage) {
        self.counters.frames_in += 1;
        if self.autopilot.is_some() && compid == self.autopilot_compid {
            self.last_frame_s = Some(now_s);
        }
        match msg {
            MavMessage::HEARTBEAT(hb) => self.on_heartbeat(now_s, compid, hb),
            MavMessage::COMMAND_ACK(ack) => {
                self.on_ack(now_s, ack.command as u32, ack.result as u8);
            }
            MavMessage::STATUSTEXT(st) => {
                let text =
                    String::from_utf8_lossy(st.text.as_ref()).trim_end_matches('\0').trim().to_string();
                let severity = st.severity as u8;
                if severity <= 4 {
                    // The reason for a refusal follows its ack.
                    for p in self.pending.iter_mut().filter(|p| p.refused.is_some()) {
                        p.reasons.push(text.clone());
                    }
                    if let Some(op) = &mut self.op {
                        op.last_reason = Some(text.clone());
                    }
                }
                self.last_statustext = Some(text.clone());
                self.events.push_back(SessionEvent::StatusText { severity, text });
            }
            MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                let g = Geodetic::from_mavlink(o.latitude, o.longitude, o.altitude);
                if g.is_valid() && (o.latitude != 0 || o.longitude != 0) {
                    self.set_origin(g, OriginSource::GpsGlobalOrigin);
                }
            }
            MavMessage::LOCAL_POSITION_NED(p) if compid == self.autopilot_compid => {
                let pos = Vec3::new(p.x as f64, p.y as f64, p.z as f64);
                let vel = Vec3::new(p.vx as f64, p.vy as f64, p.vz as f64);
                if pos.iter().chain(vel.iter()).all(|v| v.is_finite()) {
                    self.check_reboot(p.time_boot_ms);
                    self.local_pos = Some((pos, vel, now_s, p.time_boot_ms));
                    self.try_fallback_origin(now_s);
                }
            }
            MavMessage::GLOBAL_POSITION_INT(p) if compid == self.autopilot_compid => {
                let g = Geodetic::from_mavlink(p.lat, p.lon, p.alt);
                if g.is_valid() && (p.lat != 0 || p.lon != 0) {
                    self.check_reboot(p.time_boot_ms);
                    self.global_pos = Some((g, now_s, p.time_boot_ms, p.relative_alt));
                    self.try_fallback_origin(now_s);
                }
            }
            MavMessage::LOCAL_POSITION_NED(_) | MavMessage::GLOBAL_POSITION_INT(_) => {
                self.counters.unknown_sender += 1;
            }
            MavMessage::EKF_STATUS_REPORT(r) => {
                self.estimate = Some(EstimateReport::from_ekf_status(r, now_s))
            }
            MavMessage::ESTIMATOR_STATUS(r) => {
                self.estimate = Some(EstimateReport::from_estimator_status(r, now_s))
            }
            _ => {}
        }
        self.progress(now_s);
    }

    fn on_heartbeat(&mut self, now_s: f64, compid: u8, hb: &HEARTBEAT_DATA) {
        if hb.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID || hb.mavtype == MavType::MAV_TYPE_GCS {
            return; // a camera, gimbal or another GCS on the vehicle's sysid
        }
        let first = self.autopilot.is_none();
        self.autopilot_compid = compid;
        self.last_heartbeat_s = Some(now_s);
        self.last_frame_s = Some(now_s);
        if first {
            let ap = Autopilot::from_heartbeat(hb.autopilot).unwrap_or_else(|| {
                // Neither ArduPilot nor PX4: flown by ArduPilot's rules and
                // mode numbers, as before the stack had a name of its own.
                tracing::warn!(
                    sysid = self.cfg.sysid,
                    heartbeat_autopilot = hb.autopilot as u8,
                    "unknown autopilot: treated as ArduPilot"
                );
                Autopilot::ArduPilot
            });
            self.autopilot = Some(ap);
            self.events.push_back(SessionEvent::Discovered { autopilot: ap });
            self.configure(now_s);
        }
        if self.lost {
            self.lost = false;
            self.recovered = !self.cfg.auto_rejoin;
            self.events.push_back(SessionEvent::Recovered);
            self.configure(now_s);
        }
        let armed = hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        let mode = hb.custom_mode;
        let changed = self.custom_mode != Some(mode) || self.armed != armed;
        let was_armed = self.armed;
        self.custom_mode = Some(mode);
        self.armed = armed;
        if changed {
            self.events.push_back(SessionEvent::ModeChanged {
                custom_mode: mode,
                mode: self.mode_name(mode),
                armed,
            });
        }
        if armed && !was_armed && !first && self.ground_z.is_none() {
            // Armed by someone else: the ground is where it is now (a launch
            // records it when it sends the arm command, before any climb).
            // Not when first heard from armed: it may be flying (a restarted
            // commander), and its height is then above its EKF origin.
            self.ground_z = self.local_pos.map(|(p, ..)| p.z);
        }
        if !armed && was_armed {
            self.ground_z = None;
            self.flying = false;
            self.in_swarm = false;
            self.controlled_mode = None;
        }
        // Mode confirmation and preemption.
        if let Some((want, _)) = self.requested_mode {
            if mode == want {
                self.requested_mode = None;
                self.controlled_mode = Some(want);
                // HEARTBEAT confirms the change even if its ack was lost.
                if let Some(i) = self
                    .pending
                    .iter()
                    .position(|p| p.cmd == MavCmd::MAV_CMD_DO_SET_MODE && p.refused.is_none())
                {
                    let p = self.pending.remove(i);
                    self.finish_command(p, CommandOutcome::Accepted);
                }
            }
        }
        if self.requested_mode.is_none() {
            if let Some(ctl) = self.controlled_mode {
                let op = self.op.as_ref().map(|o| o.op);
                let hold_mode = self.mode_custom(Operation::Hold);
                let ours_in_control = self.in_swarm
                    || matches!(
                        op,
                        Some(Operation::Launch | Operation::Hold | Operation::Land | Operation::Rtl)
                    )
                    || (self.flying && ctl == hold_mode);
                // RTL may end in the autopilot's own LAND mode.
                let rtl_landing = op == Some(Operation::Rtl) && mode == self.mode_custom(Operation::Land);
                if rtl_landing {
                    self.controlled_mode = Some(mode);
                } else if mode != ctl && armed && ours_in_control && !self.preempted {
                    self.preempt(now_s, mode);
                } else if mode != ctl {
                    // An autopilot-driven change at the end of LAND / RTL, or while disarmed.
                    self.controlled_mode = None;
                }
            }
        }
    }

    fn preempt(&mut self, now_s: f64, mode: u32) {
        self.preempted = true;
        self.in_swarm = false;
        self.controlled_mode = None;
        let name = self.mode_name(mode);
        tracing::warn!(sysid = self.cfg.sysid, mode = %name, "vehicle preempted: mode changed by someone else");
        if let Some(op) = self.op.take() {
            self.events.push_back(SessionEvent::OperationFinished {
                op: op.op,
                result: Err(OperationError::Preempted { mode: name.clone() }),
            });
        }
        self.events.push_back(SessionEvent::Preempted { mode: name });
        let _ = now_s;
    }

    fn check_reboot(&mut self, boot_ms: u32) {
        if let Some(last) = self.last_boot_ms {
            if boot_ms + 5_000 < last {
                tracing::warn!(sysid = self.cfg.sysid, "vehicle rebooted (time_boot_ms went back)");
                self.events.push_back(SessionEvent::Rebooted);
                self.intervals_sent = false;
                if self.origin_source != Some(OriginSource::ConfiguredOffset) {
                    self.origin = None;
                    self.origin_source = None;
                    self.map = None;
                    self.first_pair_s = None;
                }
                self.pending_configure = true;
            }
        }
        self.last_boot_ms = Some(boot_ms);
    }

    fn configure(&mut self, now_s: f64) {
        let interval_us = (1e6 / self.cfg.telemetry_rate_hz.max(0.1)) as f32;
        // ArduPilot streams nothing until asked, its estimator's health included.
        let estimator = (self.autopilot == Some(Autopilot::ArduPilot))
            .then_some((estimator::ARDUPILOT_STREAM_ID, (1e6 / estimator::STREAM_RATE_HZ) as f32));
        let streams = [(MSG_LOCAL_POSITION_NED, interval_us), (MSG_GLOBAL_POSITION_INT, interval_us)];
        for (msg, us) in streams.into_iter().chain(estimator) {
            self.send_command(
                now_s,
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [msg as f32, us, 0.0, 0.0, 0.0, 0.0, 0.0],
                CmdPurpose::Interval,
            );
        }
        self.intervals_sent = true;
        if self.origin_source != Some(OriginSource::GpsGlobalOrigin) {
            self.ask_origin(now_s);
        }
    }

    fn ask_origin(&mut self, now_s: f64) {
        self.origin_asked_s = Some(now_s);
        self.send_command(
            now_s,
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [MSG_GPS_GLOBAL_ORIGIN as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            CmdPurpose::OriginRequest,
        );
    }

    fn set_origin(&mut self, g: Geodetic, source: OriginSource) {
        if self.origin == Some(g) && self.origin_source == Some(source) {
            return;
        }
        let mission = *self.mission.get_or_insert_with(|| NedFrame::new(g));
        let map = FrameMap::new(&mission, g);
        self.origin = Some(g);
        self.origin_source = Some(source);
        self.map = Some(map);
        let off = map.offset();
        tracing::info!(
            sysid = self.cfg.sysid,
            ?source,
            lat = g.lat_deg,
            lon = g.lon_deg,
            "EKF origin learned"
        );
        self.events.push_back(SessionEvent::OriginLearned {
            origin: Some(g),
            source,
            offset_m: [off.x, off.y, off.z],
        });
    }

    fn try_fallback_origin(&mut self, now_s: f64) {
        if matches!(self.origin_source, Some(OriginSource::GpsGlobalOrigin | OriginSource::GlobalVsLocal)) {
            return;
        }
        let (Some((lp, _, _, lms)), Some((g, _, gms, _))) = (self.local_pos, self.global_pos) else { return };
        if lms.abs_diff(gms) > 150 {
            return;
        }
        let since = *self.first_pair_s.get_or_insert(now_s);
        if now_s - since < self.cfg.origin_fallback_after_s {
            return;
        }
        // The origin is the point at local -p from the vehicle's position.
        let origin = NedFrame::new(g).to_geodetic(-lp);
        self.set_origin(origin, OriginSource::GlobalVsLocal);
    }
}

impl Session {
    // ----- commands -----

    /// Sends a COMMAND_LONG to the vehicle's autopilot; its result arrives as
    /// [`SessionEvent::CommandFinished`] with the returned id. Retried every
    /// `command_retry_s` with `confirmation` incremented.
    pub fn command_long(&mut self, now_s: f64, cmd: MavCmd, params: [f32; 7]) -> CommandId {
        self.send_command(now_s, cmd, params, CmdPurpose::User)
    }

    fn send_command(&mut self, now_s: f64, cmd: MavCmd, params: [f32; 7], purpose: CmdPurpose) -> CommandId {
        let id = CommandId(self.next_cmd);
        self.next_cmd += 1;
        // MAVLink acks name only the command: acks match the oldest pending
        // command of that id; a new operation command replaces an older one.
        if let Some(i) = self
            .pending
            .iter()
            .position(|p| p.cmd == cmd && matches!((&p.purpose, &purpose), (CmdPurpose::Op, CmdPurpose::Op)))
        {
            let old = self.pending.remove(i);
            self.finish_command(old, CommandOutcome::Cancelled);
        }
        if let Some(i) = self
            .deferred
            .iter()
            .position(|p| p.cmd == cmd && matches!((&p.purpose, &purpose), (CmdPurpose::Op, CmdPurpose::Op)))
        {
            if let Some(old) = self.deferred.remove(i) {
                self.finish_command(old, CommandOutcome::Cancelled);
            }
        }
        let p = Pending {
            id,
            cmd,
            params,
            attempts: 0,
            sent_s: now_s,
            purpose,
            refused: None,
            reasons: Vec::new(),
        };
        if self.pending.iter().any(|q| q.cmd == cmd) {
            self.deferred.push_back(p);
        } else {
            self.start_command(p, now_s);
        }
        id
    }

    fn start_command(&mut self, mut p: Pending, now_s: f64) {
        p.sent_s = now_s;
        self.transmit_command(&p, now_s);
        p.attempts = 1;
        self.pending.push(p);
    }

    /// Sends the next deferred command of id `cmd`, now that none is in flight.
    fn release_deferred(&mut self, cmd: MavCmd) {
        if self.pending.iter().any(|q| q.cmd == cmd) {
            return;
        }
        if let Some(i) = self.deferred.iter().position(|q| q.cmd == cmd) {
            if let Some(p) = self.deferred.remove(i) {
                self.start_command(p, self.last_now_s);
            }
        }
    }

    fn transmit_command(&mut self, p: &Pending, now_s: f64) {
        let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p.params[0],
            param2: p.params[1],
            param3: p.params[2],
            param4: p.params[3],
            param5: p.params[4],
            param6: p.params[5],
            param7: p.params[6],
            command: p.cmd,
            target_system: self.cfg.sysid,
            target_component: self.autopilot_compid,
            confirmation: p.attempts.min(255) as u8,
        });
        self.queue(now_s, &msg);
    }

    fn on_ack(&mut self, now_s: f64, command: u32, result: u8) {
        let Some(i) = self.pending.iter().position(|p| p.cmd as u32 == command && p.refused.is_none()) else {
            return;
        };
        if result == MavResult::MAV_RESULT_IN_PROGRESS as u8 {
            self.pending[i].sent_s = now_s; // still working: restart the retry clock
            return;
        }
        if result == MavResult::MAV_RESULT_ACCEPTED as u8 {
            let p = self.pending.remove(i);
            self.finish_command(p, CommandOutcome::Accepted);
        } else {
            // Hold the refusal briefly: the STATUSTEXT saying why follows the ack.
            self.pending[i].reasons.clear();
            self.pending[i].refused = Some((result, now_s));
        }
    }

    fn finish_command(&mut self, p: Pending, outcome: CommandOutcome) {
        let cmd = p.cmd;
        let reason = if p.reasons.is_empty() { None } else { Some(p.reasons.join("; ")) };
        if let Some(r) = &reason {
            if let Some(op) = &mut self.op {
                op.last_reason = Some(r.clone());
            }
        }
        match p.purpose {
            CmdPurpose::Interval if matches!(outcome, CommandOutcome::TimedOut) => {
                // Every attempt was lost on a bad link: configure again rather than
                // leave the vehicle without position telemetry.
                self.pending_configure = true;
            }
            CmdPurpose::Interval => self.intervals_done = self.intervals_done.saturating_add(1),
            CmdPurpose::Op => {
                let at_s = p.refused.map(|(_, t)| t).unwrap_or(self.last_now_s);
                self.on_op_command(p.cmd, outcome, reason.clone(), at_s, p.attempts)
            }
            CmdPurpose::OriginRequest | CmdPurpose::User => {}
        }
        if !matches!(outcome, CommandOutcome::Accepted) {
            tracing::debug!(sysid = self.cfg.sysid, cmd = ?p.cmd, ?outcome, ?reason, "command not accepted");
        }
        self.events.push_back(SessionEvent::CommandFinished {
            id: p.id,
            command: p.cmd as u32,
            outcome,
            attempts: p.attempts,
            reason,
        });
        self.release_deferred(cmd);
    }

    fn poll_commands(&mut self, now_s: f64) {
        let mut i = 0;
        while i < self.pending.len() {
            let p = &self.pending[i];
            if let Some((result, at)) = p.refused {
                if now_s - at >= self.cfg.refusal_reason_grace_s {
                    let p = self.pending.remove(i);
                    self.finish_command(p, CommandOutcome::Refused(result));
                    continue;
                }
            } else if now_s - p.sent_s >= self.cfg.command_retry_s {
                if p.attempts >= self.cfg.command_attempts || self.lost {
                    let p = self.pending.remove(i);
                    let outcome =
                        if self.lost { CommandOutcome::Cancelled } else { CommandOutcome::TimedOut };
                    self.finish_command(p, outcome);
                    continue;
                }
                let p = self.pending[i].clone();
                self.transmit_command(&p, now_s);
                self.counters.command_retries += 1;
                self.pending[i].attempts += 1;
                self.pending[i].sent_s = now_s;
            }
            i += 1;
        }
    }

    // ----- operations -----

    /// The stack whose mode numbers we use: ArduPilot's until a heartbeat
    /// names the vehicle's.
    fn stack(&self) -> Autopilot {
        self.autopilot.unwrap_or(Autopilot::ArduPilot)
    }

    fn mode_custom(&self, which: Operation) -> u32 {
        let ap = self.stack();
        match which {
            Operation::Launch => ap.guided_mode(),
            Operation::Hold if ap == Autopilot::ArduPilot => self.cfg.ardupilot_hold_mode,
            Operation::Hold => ap.hold_mode(),
            Operation::Land => ap.land_mode(),
            Operation::Rtl => ap.rtl_mode(),
            Operation::Disarm => self.custom_mode.unwrap_or(0),
        }
    }

    fn request_mode(&mut self, now_s: f64, custom_mode: u32) {
        let (p2, p3) = self.stack().set_mode_params(custom_mode);
        let params = [1.0, p2, p3, 0.0, 0.0, 0.0, 0.0];
        self.requested_mode = Some((custom_mode, now_s));
        self.send_command(now_s, MavCmd::MAV_CMD_DO_SET_MODE, params, CmdPurpose::Op);
    }

    fn start_op(&mut self, now_s: f64, op: Operation, alt_m: f64) -> Result<(), OperationError> {
        if self.autopilot.is_none() || self.lost {
            return Err(OperationError::NoHeartbeat);
        }
        if let Some(old) = self.op.take() {
            self.events.push_back(SessionEvent::OperationFinished {
                op: old.op,
                result: Err(OperationError::Superseded(op)),
            });
        }
        // The operator acted: a preempted or recovered vehicle is ours again.
        self.preempted = false;
        self.recovered = false;
        self.op = Some(OpState {
            op,
            started_s: now_s,
            launch: None,
            alt_m,
            want_mode: None,
            last_reason: None,
            take_over: false,
        });
        Ok(())
    }

    /// Takes off to `alt_m` above home. ArduPilot: GUIDED, arm (retried while
    /// refused during start-up), NAV_TAKEOFF, wait for the climb. PX4: stream
    /// setpoints, OFFBOARD, arm, climb by setpoint. Ends with
    /// [`SessionEvent::OperationFinished`] and the Airborne lifecycle.
    pub fn launch(&mut self, now_s: f64, alt_m: f64) -> Result<(), OperationError> {
        if !(alt_m.is_finite() && alt_m > 0.0) {
            return Err(OperationError::BadAltitude(alt_m));
        }
        self.start_op(now_s, Operation::Launch, alt_m)?;
        let stage = if self.autopilot == Some(Autopilot::Px4) {
            LaunchStage::PreStream { since_s: now_s }
        } else {
            self.request_mode(now_s, copter::GUIDED);
            LaunchStage::SetGuided
        };
        if let Some(op) = &mut self.op {
            op.launch = Some(stage);
            if !matches!(stage, LaunchStage::PreStream { .. }) {
                op.want_mode = Some(copter::GUIDED);
            }
        }
        if matches!(stage, LaunchStage::PreStream { .. }) {
            // Hold the current position (on the ground) while the stream builds up.
            self.launch_target_local = self.local_pos.map(|(p, ..)| p);
            self.caller_streams = false;
            self.stream_launch_setpoint(now_s);
        }
        Ok(())
    }

    /// Takes a vehicle that is already flying (armed and off the ground,
    /// e.g. on its own failsafe after a commander restart) under control,
    /// where it is: ArduPilot GUIDED (which holds where it is on entry);
    /// PX4 setpoints at its current position streamed first, then OFFBOARD
    /// (as a launch does). Never arms and never takes off: a disarmed or
    /// grounded vehicle is refused. Ends with
    /// [`SessionEvent::OperationFinished`] of [`Operation::Launch`] once the
    /// heartbeat shows the mode.
    pub fn take_control(&mut self, now_s: f64) -> Result<(), OperationError> {
        if self.autopilot.is_none() || self.lost {
            return Err(OperationError::NoHeartbeat);
        }
        let height = self.height_m();
        if !self.armed || !self.flying {
            let h = height.map_or("an unknown height".to_string(), |h| format!("{h:.1} m"));
            let why = if self.armed { "on the ground" } else { "disarmed" };
            return Err(OperationError::NotFlying(format!("{why}, at {h}")));
        }
        self.launch(now_s, height.unwrap_or(0.0).max(0.1))?;
        if let Some(op) = &mut self.op {
            op.take_over = true;
        }
        Ok(())
    }

    fn mode_op(&mut self, now_s: f64, op: Operation) -> Result<(), OperationError> {
        self.start_op(now_s, op, 0.0)?;
        let m = self.mode_custom(op);
        self.in_swarm = false;
        self.caller_streams = false;
        // No own stream in hold / land / RTL (PX4 would not use it anyway).
        self.launch_target_local = None;
        self.request_mode(now_s, m);
        if let Some(o) = &mut self.op {
            o.want_mode = Some(m);
        }
        Ok(())
    }

    /// Holds position: ArduPilot LOITER (or BRAKE, by config), PX4 AUTO.LOITER.
    pub fn hold(&mut self, now_s: f64) -> Result<(), OperationError> {
        self.mode_op(now_s, Operation::Hold)
    }

    /// Lands here: ArduPilot LAND, PX4 AUTO.LAND.
    pub fn land(&mut self, now_s: f64) -> Result<(), OperationError> {
        self.mode_op(now_s, Operation::Land)
    }

    /// Returns to launch: ArduPilot RTL, PX4 AUTO.RTL.
    pub fn rtl(&mut self, now_s: f64) -> Result<(), OperationError> {
        self.mode_op(now_s, Operation::Rtl)
    }

    /// Disarms; `force` kills the motors even in flight (param2 = 21196).
    pub fn disarm(&mut self, now_s: f64, force: bool) -> Result<(), OperationError> {
        self.start_op(now_s, Operation::Disarm, 0.0)?;
        let p2 = if force { 21196.0 } else { 0.0 };
        self.send_command(
            now_s,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [0.0, p2, 0.0, 0.0, 0.0, 0.0, 0.0],
            CmdPurpose::Op,
        );
        Ok(())
    }

    /// Lets a recovered or preempted vehicle take part again (operator's call).
    pub fn rejoin(&mut self) {
        self.recovered = false;
        self.preempted = false;
    }

    fn finish_op(&mut self, result: Result<(), OperationError>) {
        if let Some(op) = self.op.take() {
            if let Err(e) = &result {
                tracing::warn!(sysid = self.cfg.sysid, op = ?op.op, error = %e, "operation failed");
            }
            self.events.push_back(SessionEvent::OperationFinished { op: op.op, result });
        }
    }

    fn on_op_command(
        &mut self,
        cmd: MavCmd,
        outcome: CommandOutcome,
        reason: Option<String>,
        at_s: f64,
        attempts: u32,
    ) {
        let Some(op) = self.op.clone() else { return };
        let refused = !matches!(outcome, CommandOutcome::Accepted);
        match (op.launch, cmd) {
            (Some(LaunchStage::Arm { .. }), MavCmd::MAV_CMD_COMPONENT_ARM_DISARM) => {
                if refused {
                    // ArduPilot refuses arming until its EKF is ready: retry.
                    if let Some(o) = &mut self.op {
                        // Retry a period after the refusal, not after its reason arrived.
                        o.launch = Some(LaunchStage::Arm { retry_s: Some(at_s + self.cfg.arm_retry_s) });
                        if reason.is_some() {
                            o.last_reason = reason;
                        }
                    }
                } else if self.autopilot != Some(Autopilot::Px4) {
                    // Take off at once: ArduPilot disarms if no takeoff follows soon.
                    self.send_takeoff(op.alt_m);
                }
            }
            // A lost ack is not a refusal: the climb decides (Climb stage timeout).
            // Nor is a refusal of a retry while armed: the first attempt may
            // have been accepted (its ack lost) and the copter, already
            // spooling up, refuses the second as "already flying".
            // A Cancelled one was replaced by our own newer NAV_TAKEOFF.
            (_, MavCmd::MAV_CMD_NAV_TAKEOFF)
                if refused
                    && !matches!(outcome, CommandOutcome::TimedOut | CommandOutcome::Cancelled)
                    && !self.flying
                    && !(attempts > 1 && self.armed) =>
            {
                let why = reason.or(op.last_reason).unwrap_or_else(|| format!("{outcome:?}"));
                self.finish_op(Err(OperationError::TakeoffRefused(why)));
            }
            (_, MavCmd::MAV_CMD_DO_SET_MODE) if refused => {
                let why = reason.or(op.last_reason).unwrap_or_else(|| format!("{outcome:?}"));
                self.requested_mode = None;
                if op.launch == Some(LaunchStage::SetOffboard) && outcome != CommandOutcome::TimedOut {
                    // PX4 refuses OFFBOARD until the stream is fresh: stream longer, retry.
                    if let Some(o) = &mut self.op {
                        o.launch = Some(LaunchStage::PreStream { since_s: f64::NAN });
                        o.last_reason = Some(why);
                    }
                } else {
                    self.finish_op(Err(OperationError::ModeRefused(why)));
                }
            }
            (_, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM) if op.op == Operation::Disarm && refused => {
                let why = reason.or(op.last_reason).unwrap_or_else(|| format!("{outcome:?}"));
                self.finish_op(Err(OperationError::DisarmRefused(why)));
            }
            _ => {}
        }
    }

    fn send_takeoff(&mut self, alt_m: f64) {
        let now_s = self.now_hint();
        if let Some(o) = &mut self.op {
            o.launch = Some(LaunchStage::Climb { since_s: now_s });
        }
        self.send_command(
            now_s,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt_m as f32],
            CmdPurpose::Op,
        );
    }

    fn now_hint(&self) -> f64 {
        self.last_now_s
    }

    /// Height above the ground where it armed, metres.
    fn height_m(&self) -> Option<f64> {
        match (self.local_pos, self.ground_z) {
            (Some((p, ..)), Some(g)) => Some(g - p.z),
            (Some((p, ..)), None) => Some(-p.z),
            _ => self.global_pos.map(|(.., rel)| rel as f64 * 1e-3),
        }
    }

    fn progress(&mut self, now_s: f64) {
        self.last_now_s = now_s;
        if self.pending_configure && self.autopilot.is_some() && !self.lost {
            self.pending_configure = false;
            self.configure(now_s);
        }
        // Origin: re-ask until GPS_GLOBAL_ORIGIN is known.
        if self.autopilot.is_some()
            && !self.lost
            && self.origin_source != Some(OriginSource::GpsGlobalOrigin)
            && self.origin_asked_s.is_some_and(|t| now_s - t >= self.cfg.origin_retry_s)
            && !self.pending.iter().any(|p| matches!(p.purpose, CmdPurpose::OriginRequest))
        {
            self.ask_origin(now_s);
        }
        let height = self.height_m();
        if self.armed && height.is_some_and(|h| h > 1.0) {
            self.flying = true;
            self.has_flown = true;
        }
        if let Some(op) = self.op.clone() {
            self.progress_op(now_s, op, height);
        }
        self.update_lifecycle();
    }

    fn progress_op(&mut self, now_s: f64, op: OpState, height: Option<f64>) {
        let confirmed = |want: Option<u32>| want.is_some() && self.custom_mode == want;
        match op.launch {
            Some(LaunchStage::SetGuided | LaunchStage::SetOffboard) if op.take_over => {
                if confirmed(op.want_mode) {
                    self.finish_op(Ok(()));
                } else if now_s - op.started_s
                    > self.cfg.px4_prestream_s
                        + self.cfg.mode_confirm_timeout_s
                        + self.cfg.command_retry_s * self.cfg.command_attempts as f64
                {
                    let why = op.last_reason.unwrap_or_else(|| "mode not confirmed by HEARTBEAT".into());
                    let mode = self.mode_name(self.stack().guided_mode());
                    self.finish_op(Err(OperationError::NotEntered { mode, why }));
                }
            }
            Some(LaunchStage::SetGuided) => {
                if confirmed(op.want_mode) {
                    self.set_launch_stage(LaunchStage::Arm { retry_s: None });
                    self.send_arm(now_s);
                } else if now_s - op.started_s
                    > self.cfg.mode_confirm_timeout_s
                        + self.cfg.command_retry_s * self.cfg.command_attempts as f64
                {
                    let why = op.last_reason.unwrap_or_else(|| "mode not confirmed by HEARTBEAT".into());
                    self.finish_op(Err(OperationError::NotEntered { mode: "GUIDED".into(), why }));
                }
            }
            Some(LaunchStage::PreStream { since_s }) => {
                let since_s = if since_s.is_nan() {
                    self.set_launch_stage(LaunchStage::PreStream { since_s: now_s });
                    now_s
                } else {
                    since_s
                };
                if self.launch_target_local.is_none() {
                    self.launch_target_local = self.local_pos.map(|(p, ..)| p);
                }
                if now_s - since_s >= self.cfg.px4_prestream_s && self.launch_target_local.is_some() {
                    self.set_launch_stage(LaunchStage::SetOffboard);
                    self.request_mode(now_s, px4::OFFBOARD);
                    if let Some(o) = &mut self.op {
                        o.want_mode = Some(px4::OFFBOARD);
                    }
                }
                if now_s - op.started_s > self.cfg.arm_give_up_s {
                    let why = op.last_reason.unwrap_or_else(|| "no position estimate".into());
                    self.finish_op(Err(OperationError::NotEntered { mode: "OFFBOARD".into(), why }));
                }
            }
            Some(LaunchStage::SetOffboard) => {
                if confirmed(op.want_mode) {
                    self.set_launch_stage(LaunchStage::Arm { retry_s: None });
                    self.send_arm(now_s);
                }
            }
            Some(LaunchStage::Arm { retry_s }) => {
                if self.armed && self.flying {
                    // Already in the air (a rejoin): the mode change was all it took.
                    self.finish_op(Ok(()));
                } else if self.armed {
                    if self.autopilot == Some(Autopilot::Px4) {
                        let ground = self.launch_target_local.or(self.local_pos.map(|(p, ..)| p));
                        if let Some(g) = ground {
                            self.ground_z.get_or_insert(g.z);
                            self.launch_target_local = Some(Vec3::new(g.x, g.y, g.z - op.alt_m));
                        }
                        self.set_launch_stage(LaunchStage::Climb { since_s: now_s });
                    } else if !self.pending.iter().any(|p| p.cmd == MavCmd::MAV_CMD_NAV_TAKEOFF) {
                        self.send_takeoff(op.alt_m);
                    }
                } else if now_s - op.started_s > self.cfg.arm_give_up_s {
                    let why = op.last_reason.unwrap_or_else(|| "no reason given".into());
                    self.finish_op(Err(OperationError::ArmingRefused(why)));
                } else if let Some(t) = retry_s {
                    let t = if t.is_nan() {
                        let at = now_s + self.cfg.arm_retry_s;
                        self.set_launch_stage(LaunchStage::Arm { retry_s: Some(at) });
                        at
                    } else {
                        t
                    };
                    if now_s >= t {
                        self.set_launch_stage(LaunchStage::Arm { retry_s: None });
                        self.send_arm(now_s);
                    }
                }
            }
            Some(LaunchStage::Climb { since_s }) => self.progress_climb(now_s, op, since_s, height),
            None => self.progress_mode_op(now_s, op),
        }
    }

    /// The climb of a launch: done near the altitude, armed again if the
    /// vehicle disarmed before climbing (while the launch has time), failed
    /// otherwise or when it does not climb in time.
    fn progress_climb(&mut self, now_s: f64, op: OpState, since_s: f64, height: Option<f64>) {
        if height.is_some_and(|h| reached_takeoff_altitude(h, op.alt_m)) && self.armed {
            self.flying = true;
            self.has_flown = true;
            self.finish_op(Ok(()));
        } else if !self.armed && now_s - since_s > 2.0 && now_s - op.started_s < self.cfg.arm_give_up_s {
            // ArduCopter disarms itself when no takeoff follows the arming
            // soon enough (a NAV_TAKEOFF lost on a bad link): arm and take
            // off again while the launch has time left.
            tracing::info!(sysid = self.cfg.sysid, "disarmed before climbing: arming again");
            self.set_launch_stage(LaunchStage::Arm { retry_s: None });
            self.send_arm(now_s);
        } else if !self.armed && now_s - since_s > 2.0 {
            let why = op.last_reason.unwrap_or_else(|| "disarmed before climbing".into());
            self.finish_op(Err(OperationError::TakeoffFailed(why)));
        } else if now_s - since_s > self.cfg.takeoff_timeout_s {
            self.finish_op(Err(OperationError::NoClimb {
                alt_m: op.alt_m,
                timeout_s: self.cfg.takeoff_timeout_s,
            }));
        }
    }

    /// A hold, land, RTL or disarm: done once the heartbeat shows it.
    fn progress_mode_op(&mut self, now_s: f64, op: OpState) {
        match op.op {
            Operation::Hold | Operation::Land | Operation::Rtl => {
                if op.want_mode.is_some() && self.custom_mode == op.want_mode && self.requested_mode.is_none()
                {
                    // Hold is done once in the mode; land and RTL once disarmed.
                    if op.op == Operation::Hold || !self.armed {
                        self.finish_op(Ok(()));
                    }
                } else if self.requested_mode.is_some_and(|(_, t)| {
                    now_s - t
                        > self.cfg.mode_confirm_timeout_s
                            + self.cfg.command_retry_s * self.cfg.command_attempts as f64
                }) {
                    self.requested_mode = None;
                    let why = op.last_reason.unwrap_or_else(|| "mode not confirmed by HEARTBEAT".into());
                    self.finish_op(Err(OperationError::NotEntered { mode: format!("{:?}", op.op), why }));
                }
            }
            Operation::Disarm => {
                if !self.armed {
                    self.finish_op(Ok(()));
                } else if now_s - op.started_s
                    > self.cfg.mode_confirm_timeout_s
                        + self.cfg.command_retry_s * self.cfg.command_attempts as f64
                {
                    self.finish_op(Err(OperationError::StillArmed));
                }
            }
            Operation::Launch => {}
        }
    }

    fn set_launch_stage(&mut self, stage: LaunchStage) {
        if let Some(o) = &mut self.op {
            o.launch = Some(stage);
        }
    }

    fn send_arm(&mut self, now_s: f64) {
        if !self.armed {
            self.ground_z = self.local_pos.map(|(p, ..)| p.z);
        }
        self.send_command(
            now_s,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            CmdPurpose::Op,
        );
    }

    fn px4_launch_streaming(&self) -> bool {
        self.autopilot == Some(Autopilot::Px4)
            && !self.caller_streams
            && self.launch_target_local.is_some()
            && self.armed_or_launching()
    }

    fn armed_or_launching(&self) -> bool {
        self.op.as_ref().is_some_and(|o| o.op == Operation::Launch)
            || (self.armed && self.flying && !self.preempted)
    }

    fn stream_launch_setpoint(&mut self, now_s: f64) {
        if let Some(t) = self.launch_target_local {
            let msg =
                build_setpoint_local(self.cfg.sysid, self.autopilot_compid, now_s, LocalTarget::Position(t));
            if let Ok(msg) = msg {
                self.queue(now_s, &msg);
                self.last_stream_s = now_s;
            }
        }
    }

    /// Runs the timers: link monitor, command retries and timeouts, the
    /// operations, PX4's launch stream. Call at 2 Hz or faster (the control
    /// loop's rate is best).
    pub fn poll(&mut self, now_s: f64) {
        if let Some(hb) = self.last_frame_s {
            if !self.lost && now_s - hb > self.cfg.link_timeout_s {
                self.lost = true;
                self.in_swarm = false;
                tracing::warn!(sysid = self.cfg.sysid, silence_s = now_s - hb, "vehicle link lost");
                self.events.push_back(SessionEvent::Lost);
                if let Some(op) = self.op.take() {
                    self.events.push_back(SessionEvent::OperationFinished {
                        op: op.op,
                        result: Err(OperationError::LinkLost),
                    });
                }
            }
        }
        self.poll_commands(now_s);
        if self.px4_launch_streaming()
            && now_s - self.last_stream_s >= 1.0 / self.cfg.px4_stream_rate_hz.max(2.0) - 1e-9
        {
            self.stream_launch_setpoint(now_s);
        }
        self.progress(now_s);
    }

    // ----- setpoints and heartbeat -----

    /// Streams a mission-frame target to the vehicle as
    /// SET_POSITION_TARGET_LOCAL_NED in its local frame. Marks the vehicle in
    /// swarm when it is airborne in GUIDED / OFFBOARD.
    pub fn send_setpoint(&mut self, now_s: f64, target: Target) -> Result<(), SetpointError> {
        if self.preempted {
            self.counters.dropped += 1;
            return Err(SetpointError::Preempted);
        }
        let Some(map) = self.map else {
            self.counters.dropped += 1;
            return Err(SetpointError::NoOrigin);
        };
        let local = match target {
            Target::Position(p) => LocalTarget::Position(map.to_local(p)),
            Target::Velocity(v) => LocalTarget::Velocity(map.vec_to_local(v)),
            Target::PositionVelocity(p, v) => {
                LocalTarget::PositionVelocity(map.to_local(p), map.vec_to_local(v))
            }
        };
        let msg = match build_setpoint_local(self.cfg.sysid, self.autopilot_compid, now_s, local) {
            Ok(m) => m,
            Err(e) => {
                self.counters.dropped += 1;
                return Err(e);
            }
        };
        self.queue(now_s, &msg);
        self.last_stream_s = now_s;
        let launching = self.op.as_ref().is_some_and(|o| o.op == Operation::Launch);
        if !launching {
            self.caller_streams = true;
            let control_mode = self.stack().guided_mode();
            if self.armed && self.flying && self.custom_mode == Some(control_mode) && !self.recovered {
                self.in_swarm = true;
                self.controlled_mode = Some(control_mode);
            }
        }
        self.update_lifecycle();
        Ok(())
    }

    /// Queues a GCS HEARTBEAT (type GCS, autopilot INVALID) to this vehicle.
    /// The control loop calls it at 1 Hz, so a stalled loop stops it.
    pub fn send_gcs_heartbeat(&mut self, now_s: f64) {
        let msg = gcs_heartbeat();
        self.queue(now_s, &msg);
    }

    fn queue(&mut self, now_s: f64, msg: &MavMessage) {
        let unix_us = self.cfg.unix_us_at_start + (now_s.max(0.0) * 1e6) as u64;
        let bytes = self.encoder.encode(msg, unix_us);
        self.counters.frames_out += 1;
        self.tx.push_back(bytes);
    }

    // ----- output -----

    /// The next frame to send to the vehicle.
    pub fn poll_transmit(&mut self) -> Option<Vec<u8>> {
        self.tx.pop_front()
    }

    /// Every frame waiting to be sent.
    pub fn drain_transmit(&mut self) -> Vec<Vec<u8>> {
        self.tx.drain(..).collect()
    }

    /// The next event.
    pub fn poll_event(&mut self) -> Option<SessionEvent> {
        self.events.pop_front()
    }

    /// Every pending event.
    pub fn drain_events(&mut self) -> Vec<SessionEvent> {
        self.events.drain(..).collect()
    }

    // ----- state -----

    fn update_lifecycle(&mut self) {
        let op = self.op.as_ref().map(|o| o.op);
        let configured = self.intervals_sent && self.map.is_some();
        let fresh_pos = self.local_pos.is_some_and(|(.., t, _)| self.last_now_s - t < 2.0);
        let new = if self.autopilot.is_none() {
            Lifecycle::Waiting
        } else if self.lost {
            Lifecycle::Lost
        } else if self.recovered {
            Lifecycle::Recovered
        } else if self.preempted {
            if !self.armed && self.has_flown {
                Lifecycle::Landed
            } else {
                Lifecycle::Preempted
            }
        } else if self.armed {
            match op {
                Some(Operation::Land | Operation::Rtl) => Lifecycle::Landing,
                Some(Operation::Hold) => Lifecycle::Holding,
                _ if self.custom_mode.is_some()
                    && (self.custom_mode == Some(self.mode_custom(Operation::Hold)))
                    && self.flying
                    && self.controlled_mode == self.custom_mode
                    && !self.in_swarm =>
                {
                    Lifecycle::Holding
                }
                _ if self.controlled_mode.is_some()
                    && (self.controlled_mode == Some(self.mode_custom(Operation::Land))
                        || self.controlled_mode == Some(self.mode_custom(Operation::Rtl))) =>
                {
                    Lifecycle::Landing
                }
                _ if self.in_swarm => Lifecycle::InSwarm,
                _ if self.flying && op != Some(Operation::Launch) => Lifecycle::Airborne,
                _ => Lifecycle::Armed,
            }
        } else if self.has_flown {
            Lifecycle::Landed
        } else if configured && fresh_pos {
            Lifecycle::Ready
        } else if configured {
            Lifecycle::Configured
        } else {
            Lifecycle::Discovered
        };
        if new != self.lifecycle {
            tracing::info!(sysid = self.cfg.sysid, from = ?self.lifecycle, to = ?new, "lifecycle");
            self.events.push_back(SessionEvent::Lifecycle { from: self.lifecycle, to: new });
            self.lifecycle = new;
        }
    }

    fn mode_name(&self, custom_mode: u32) -> String {
        self.stack().mode_name(custom_mode)
    }

    /// A snapshot for the controller and the API.
    pub fn state(&self, now_s: f64) -> VehicleState {
        let pos = match (self.local_pos, self.map) {
            (Some((p, v, t, _)), Some(m)) => Some((m.to_mission(p), Some(m.vec_to_mission(v)), t)),
            _ => match (self.global_pos, self.mission) {
                (Some((g, t, ..)), Some(mission)) => Some((mission.to_ned(g), None, t)),
                _ => None,
            },
        };
        VehicleState {
            sysid: self.cfg.sysid,
            lifecycle: self.lifecycle,
            autopilot: self.autopilot,
            custom_mode: self.custom_mode,
            mode: self.custom_mode.map(|m| self.mode_name(m)).unwrap_or_default(),
            armed: self.armed,
            position_m: pos.map(|(p, ..)| [p.x, p.y, p.z]),
            velocity_mps: pos.and_then(|(_, v, _)| v.map(|v| [v.x, v.y, v.z])),
            telemetry_age_s: pos.map(|(.., t)| now_s - t),
            heartbeat_age_s: self.last_heartbeat_s.map(|t| now_s - t),
            height_m: self.height_m(),
            origin: self.origin,
            origin_source: self.origin_source,
            last_statustext: self.last_statustext.clone(),
            operation: self.op.as_ref().map(|o| o.op),
            estimate: self.estimate,
            counters: self.counters,
        }
    }

    /// Position in the mission frame, NED metres, when known.
    pub fn position_m(&self) -> Option<Vec3> {
        let (p, ..) = self.local_pos?;
        Some(self.map?.to_mission(p))
    }

    /// Velocity in mission axes, m/s, when known.
    pub fn velocity_mps(&self) -> Option<Vec3> {
        let (_, v, ..) = self.local_pos?;
        Some(self.map?.vec_to_mission(v))
    }

    /// Counters so far.
    pub fn counters(&self) -> SessionCounters {
        self.counters
    }
}

/// Why an operation (launch, hold, land, RTL, disarm) could not start or
/// did not finish. The texts are the operator's (`launch_failed` and the
/// like carry them); a reason the vehicle gave (its STATUSTEXT, or the
/// command's outcome) is kept verbatim.
#[derive(Debug, Clone, PartialEq, thiserror::Error, serde::Serialize)]
pub enum OperationError {
    /// Not heard from (no heartbeat yet, or the link is lost).
    #[error("no heartbeat from the vehicle")]
    NoHeartbeat,
    /// A takeoff altitude that is not a positive number, metres.
    #[error("takeoff altitude must be positive, got {0}")]
    BadAltitude(f64),
    /// A newer operation replaced it.
    #[error("superseded by {0:?}")]
    Superseded(Operation),
    /// Someone else changed the mode (named as the autopilot names it).
    #[error("preempted: mode changed to {mode}")]
    Preempted {
        /// The mode it was put in.
        mode: String,
    },
    /// The link was lost while it ran.
    #[error("link lost")]
    LinkLost,
    /// NAV_TAKEOFF refused.
    #[error("takeoff refused: {0}")]
    TakeoffRefused(String),
    /// DO_SET_MODE refused.
    #[error("mode change refused: {0}")]
    ModeRefused(String),
    /// Disarm refused.
    #[error("disarm refused: {0}")]
    DisarmRefused(String),
    /// The mode asked for was not confirmed by heartbeat in time.
    #[error("{mode} not entered: {why}")]
    NotEntered {
        /// The mode (`GUIDED`, `OFFBOARD`) or the operation (`Hold`, `Land`, `Rtl`).
        mode: String,
        /// The vehicle's reason, or what was missing.
        why: String,
    },
    /// Arming refused until the launch gave up.
    #[error("arming refused: {0}")]
    ArmingRefused(String),
    /// Disarmed before climbing, with no time left to arm again.
    #[error("takeoff failed: {0}")]
    TakeoffFailed(String),
    /// Did not reach the takeoff altitude in time.
    #[error("did not climb to {alt_m:.1} m within {timeout_s:.0} s")]
    NoClimb {
        /// The altitude asked for, metres.
        alt_m: f64,
        /// The takeoff timeout, seconds.
        timeout_s: f64,
    },
    /// Still armed when the disarm timed out.
    #[error("still armed")]
    StillArmed,
    /// Taking control of a vehicle that is not flying (never armed or
    /// launched by that path).
    #[error("not flying ({0}): taking control never arms or takes off")]
    NotFlying(String),
}

/// Why a setpoint was not sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SetpointError {
    /// A used field is NaN or infinite.
    #[error("setpoint has a non-finite value in a used field")]
    NonFinite,
    /// The vehicle's EKF origin is not known yet, so the mission frame cannot
    /// be mapped to its local frame.
    #[error("EKF origin not known yet")]
    NoOrigin,
    /// The vehicle left the swarm (someone else changed its mode).
    #[error("vehicle preempted: mode changed by someone else")]
    Preempted,
}

/// A target in the vehicle's own local NED frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LocalTarget {
    /// Position, metres.
    Position(Vec3),
    /// Velocity, m/s.
    Velocity(Vec3),
    /// Position with velocity feed-forward.
    PositionVelocity(Vec3, Vec3),
}

/// Builds SET_POSITION_TARGET_LOCAL_NED for (sysid, compid): MAV_FRAME_LOCAL_NED,
/// type_mask 3576 / 3527 / 3520, time_boot_ms = ms since swarmcore started,
/// and never a NaN or infinity in a used field (ignored fields are 0).
pub fn build_setpoint_local(
    sysid: u8,
    compid: u8,
    now_s: f64,
    target: LocalTarget,
) -> Result<MavMessage, SetpointError> {
    let (p, v, mask) = match target {
        LocalTarget::Position(p) => (p, Vec3::zeros(), TYPE_MASK_POSITION),
        LocalTarget::Velocity(v) => (Vec3::zeros(), v, TYPE_MASK_VELOCITY),
        LocalTarget::PositionVelocity(p, v) => (p, v, TYPE_MASK_POSITION_VELOCITY),
    };
    let f = |x: f64| x as f32;
    let all = [f(p.x), f(p.y), f(p.z), f(v.x), f(v.y), f(v.z)];
    if !all.iter().all(|x| x.is_finite()) {
        return Err(SetpointError::NonFinite);
    }
    Ok(MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: (now_s.max(0.0) * 1000.0) as u32,
        x: all[0],
        y: all[1],
        z: all[2],
        vx: all[3],
        vy: all[4],
        vz: all[5],
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_retain(mask),
        target_system: sysid,
        target_component: compid,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    }))
}

/// Our HEARTBEAT: MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, active.
pub fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Whether a climbing vehicle is near enough to the altitude asked for to
/// call its takeoff done: within 10 % or 1 m, whichever is more. Autopilots
/// settle short of it: PX4 ends its takeoff within NAV_MC_ALT_RAD (0.8 m by
/// default) and a real PX4 SIH was seen holding 9.4 m of 10 m, which a
/// 0.5 m tolerance never accepted (the mission then aborted on its quorum).
pub fn reached_takeoff_altitude(height_m: f64, alt_m: f64) -> bool {
    height_m >= alt_m - (0.1 * alt_m).max(1.0)
}

#[cfg(test)]
mod tests {
    use super::reached_takeoff_altitude;

    #[test]
    fn takeoff_altitude_allows_what_autopilots_settle_at() {
        // The real PX4 SIH that stalled a mission: 9.4 m of 10 m.
        assert!(reached_takeoff_altitude(9.4, 10.0));
        assert!(reached_takeoff_altitude(9.0, 10.0));
        assert!(!reached_takeoff_altitude(8.9, 10.0));
        // 10 % above 10 m: 27 m of 30 m is done, 26.9 m is not.
        assert!(reached_takeoff_altitude(27.0, 30.0));
        assert!(!reached_takeoff_altitude(26.9, 30.0));
        // Near the ground nothing counts as a takeoff.
        assert!(!reached_takeoff_altitude(0.3, 10.0));
    }
}
