//! The sans-I/O per-vehicle session: frames and a time in, events and frames
//! out. No sockets, no clock reads: every entry point takes `now_s`, seconds
//! since swarmcore started on a monotonic clock (it is also the
//! `time_boot_ms` of our setpoints), so tests drive it with a simulated clock.
//!
//! The lifecycle is derived from facts (heartbeat, mode, armed flag,
//! altitude, origin, our operation in progress) rather than from a chain of
//! transitions, so a missed frame never wedges it; side states (lost,
//! recovered, preempted) are sticky until the operator acts.
//!
//! As quinn-proto splits its connection, the session is made of sub-states,
//! one a file: [`commands`] (the COMMAND_LONG queue), [`origin`] (the EKF
//! origin and the mission frame map), [`launch`] (the operations and PX4's
//! launch stream), [`vehicle`] (what the vehicle says of itself),
//! [`lifecycle`] (derived from those), [`setpoint`] (the messages we
//! build), [`signing`] (setting our key on the vehicle), [`params`] (its
//! GCS-loss failsafe parameter) and [`fence`] (the mission's fence put on
//! the vehicle). This file holds the [`Session`] itself: its input, its
//! timers and the orchestration between sub-states. Timers are data (`Option<f64>`
//! times, never a NaN "not yet"), and [`Session::poll_timeout`] says when
//! [`Session::poll`] is next needed.

mod commands;
mod config;
mod fence;
mod launch;
mod lifecycle;
mod origin;
mod params;
mod setpoint;
mod signing;
mod timer;
mod vehicle;

use std::collections::VecDeque;

use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavCmd, MavModeFlag, MavType, BATTERY_STATUS_DATA, COMMAND_LONG_DATA,
    GLOBAL_POSITION_INT_DATA, GPS_GLOBAL_ORIGIN_DATA, GPS_RAW_INT_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA, PARAM_REQUEST_READ_DATA, SETUP_SIGNING_DATA, STATUSTEXT_DATA, SYS_STATUS_DATA,
};
use mavlink::MessageData;

use super::codec::{signing_timestamp, DecodeCounters, Decoder, Encoder, Frame, MavMessage, SignatureStatus};
use super::estimator::{self, EstimateReport};
use crate::autopilot::Autopilot;
use crate::frame::{FrameMap, Geodetic, NedFrame, Vec3};

pub use commands::{CommandId, CommandOutcome};
pub use config::SessionConfig;
pub use fence::{FenceSpec, FenceState};
pub use launch::{reached_takeoff_altitude, Operation, OperationError};
pub use lifecycle::Lifecycle;
pub use origin::OriginSource;
pub use params::ParamValue;
pub use setpoint::{
    build_setpoint_local, gcs_heartbeat, LocalTarget, SetpointError, Target, TYPE_MASK_POSITION,
    TYPE_MASK_POSITION_VELOCITY, TYPE_MASK_VELOCITY,
};
pub use signing::SigningSetup;
pub use vehicle::{Battery, Gps};

use commands::{Acked, CmdPurpose, CommandQueue, Due, Pending};
use launch::{LaunchStream, OpState};
use timer::earliest;
use vehicle::{GlobalFix, LocalFix, VehicleFacts};

/// Message ids we ask for (rust-mavlink's).
const MSG_LOCAL_POSITION_NED: u32 = LOCAL_POSITION_NED_DATA::ID;
const MSG_GLOBAL_POSITION_INT: u32 = GLOBAL_POSITION_INT_DATA::ID;
const MSG_SYS_STATUS: u32 = SYS_STATUS_DATA::ID;
/// SYS_STATUS (the battery) is asked for at this rate, Hz: a battery
/// drains over minutes.
const SYS_STATUS_RATE_HZ: f64 = 1.0;
const MSG_BATTERY_STATUS: u32 = BATTERY_STATUS_DATA::ID;
/// BATTERY_STATUS (the cells, the charge used) at this rate, Hz: the
/// mission acts on SYS_STATUS; this is for the operator's eye.
const BATTERY_STATUS_RATE_HZ: f64 = 0.5;
const MSG_GPS_GLOBAL_ORIGIN: u32 = GPS_GLOBAL_ORIGIN_DATA::ID;
const MSG_GPS_RAW_INT: u32 = GPS_RAW_INT_DATA::ID;
/// GPS_RAW_INT (fix type, satellites) is asked for at this rate, Hz: the
/// pre-flight check reads it, the status shows it.
const GPS_RAW_RATE_HZ: f64 = 1.0;

/// Most GLOBAL_POSITION_INT a second to ask for. The controller flies on
/// LOCAL_POSITION_NED in the EKF origin's frame, which Ready requires; the
/// global fix only derives the fallback origin (a pair within 150 ms still
/// forms at once against a 10 Hz local fix) and places a vehicle before
/// that frame is known. At the control rate it would double the position
/// traffic of every vehicle, on a telemetry radio too, for nothing flown on.
const GLOBAL_POSITION_RATE_HZ: f64 = 2.0;

/// SET_MESSAGE_INTERVAL's param2 for a rate: microseconds between messages.
fn interval_us(rate_hz: f64) -> f32 {
    (1e6 / rate_hz) as f32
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
    /// SETUP_SIGNING (our key) sent to the vehicle (`[signing] setup_on_vehicle`).
    SigningSetupSent {
        /// Attempts so far (1 = the first).
        attempt: u32,
    },
    /// The vehicle's frames come signed with our key: the setup took.
    SigningConfirmed {
        /// SETUP_SIGNING attempts it took.
        attempts: u32,
    },
    /// Putting the mission's fence on the vehicle ended: it carries it, or
    /// why not.
    Fence {
        /// Ok, or the reason.
        result: Result<(), String>,
    },
    /// Every SETUP_SIGNING went unanswered: the vehicle does not sign with
    /// our key, and its unsigned frames are refused from now on when
    /// signing is required.
    SigningSetupFailed {
        /// Attempts sent.
        attempts: u32,
    },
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
    /// Frames from this vehicle's address refused by the signing policy
    /// (bad signature, replay, or unsigned while signing is required);
    /// also counted in `dropped`.
    pub signing_rejected: u64,
    /// Frames from this vehicle that verified with our key.
    pub signed_valid: u64,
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
    /// How long ago it came, seconds.
    pub last_statustext_age_s: Option<f64>,
    /// Operation in progress.
    pub operation: Option<Operation>,
    /// The estimator's last health report, if the vehicle sends one.
    pub estimate: Option<EstimateReport>,
    /// Counters.
    pub counters: SessionCounters,
    /// The last battery report (SYS_STATUS), when any.
    pub battery: Option<Battery>,
    /// The last GPS report (GPS_RAW_INT), when any.
    pub gps: Option<Gps>,
    /// Its GCS-loss failsafe parameter, once read.
    pub gcs_failsafe: Option<ParamValue>,
    /// Putting the mission's fence on it (`None`: not asked).
    pub fence: Option<FenceState>,
}

/// One vehicle's link state machine.
#[derive(Debug)]
pub struct Session {
    cfg: SessionConfig,
    encoder: Encoder,
    decoder: Decoder,
    tx: VecDeque<Vec<u8>>,
    events: VecDeque<SessionEvent>,
    counters: SessionCounters,
    /// COMMAND_LONG in flight and waiting.
    commands: CommandQueue,
    /// What the vehicle says of itself.
    vehicle: VehicleFacts,
    /// The EKF origin and the mission frame.
    origin: OriginState,
    /// The operation in progress.
    op: Option<OpState>,
    /// PX4's launch stream.
    stream: LaunchStream,

    // The control state: who flies the vehicle, as we see it.
    lost: bool,
    recovered: bool,
    preempted: bool,
    /// Mode we set and expect to stay in.
    controlled_mode: Option<u32>,
    /// Mode requested and not yet confirmed, with the request time.
    requested_mode: Option<(u32, f64)>,
    in_swarm: bool,

    // Configuration of the vehicle's telemetry.
    intervals_done: u8,
    intervals_sent: bool,
    pending_configure: bool,

    lifecycle: Lifecycle,
    /// The time of the last step (poll or frame).
    last_now_s: f64,
    /// Setting our key on the vehicle, when asked to.
    signing_setup: SigningSetup,
    /// Reading its GCS-loss failsafe parameter.
    failsafe_param: params::ParamRead,
    /// Putting the mission's fence on it.
    fence: fence::FenceUpload,
}

use origin::OriginState;

impl Session {
    /// A session for `cfg.sysid`, created at `now_s` (before or at its first heartbeat).
    pub fn new(cfg: SessionConfig, _now_s: f64) -> Self {
        let mut encoder = Encoder::new(cfg.gcs_sysid, cfg.gcs_compid);
        encoder.set_signing(cfg.signing.clone());
        let signing_setup = match &cfg.signing {
            Some(_) if cfg.setup_signing_on_vehicle => SigningSetup::Waiting,
            _ => SigningSetup::Off,
        };
        let mut decoder = match &cfg.signing {
            Some(s) => Decoder::with_signing(s.clone()),
            None => Decoder::new(),
        };
        if signing_setup.pending() {
            // The vehicle cannot sign before it has our key: its unsigned
            // frames are taken until its first frame signed with it.
            decoder.set_require_signed(false);
        }
        Self {
            encoder,
            decoder,
            tx: VecDeque::new(),
            events: VecDeque::new(),
            counters: SessionCounters::default(),
            commands: CommandQueue::new(),
            vehicle: VehicleFacts::new(cfg.target_compid),
            origin: OriginState::new(&cfg),
            op: None,
            stream: LaunchStream::default(),
            lost: false,
            recovered: false,
            preempted: false,
            controlled_mode: None,
            requested_mode: None,
            in_swarm: false,
            intervals_done: 0,
            intervals_sent: false,
            pending_configure: false,
            lifecycle: Lifecycle::Waiting,
            last_now_s: 0.0,
            signing_setup,
            failsafe_param: params::ParamRead::default(),
            fence: fence::FenceUpload::default(),
            cfg,
        }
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
        self.vehicle.autopilot
    }

    /// The map from this vehicle's local NED frame to the mission frame, once
    /// its origin is known.
    pub fn frame_map(&self) -> Option<FrameMap> {
        self.origin.map
    }

    /// The learned EKF origin.
    pub fn origin(&self) -> Option<Geodetic> {
        self.origin.origin
    }

    /// Sets the mission frame (the fleet's common origin); recomputes the map.
    pub fn set_mission_frame(&mut self, mission: NedFrame) {
        self.origin.set_mission_frame(mission);
    }

    /// The mission frame, when set.
    pub fn mission_frame(&self) -> Option<NedFrame> {
        self.origin.mission
    }

    /// The fence the vehicle is to carry itself: uploaded, read back and
    /// enabled while it is on the ground (again after a reboot); where
    /// that stands is [`VehicleState::fence`].
    pub fn set_fence(&mut self, now_s: f64, spec: FenceSpec) {
        self.fence.set(spec);
        self.progress(now_s);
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
        self.count_signing_refusals(&before, &after);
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
        self.count_signing_refusals(&before, &after);
        frames
    }

    /// Counts the frames the signing policy refused between two readings of
    /// the decoder's counters (dropped, and named as the policy's).
    fn count_signing_refusals(&mut self, before: &DecodeCounters, after: &DecodeCounters) {
        let rejected = (after.bad_signature - before.bad_signature)
            + (after.unsigned_rejected - before.unsigned_rejected);
        self.counters.dropped += rejected;
        self.counters.signing_rejected += rejected;
    }

    /// Handles one already checked frame. Frames of other sysids are counted
    /// as unknown sender and ignored.
    pub fn handle_frame(&mut self, now_s: f64, frame: &Frame) {
        if frame.sysid != self.cfg.sysid {
            self.counters.unknown_sender += 1;
            return;
        }
        if frame.signature == SignatureStatus::Valid {
            self.counters.signed_valid += 1;
            self.signing_confirmed();
        }
        self.handle_message(now_s, frame.compid, &frame.message);
    }

    /// Handles one message from (this vehicle's sysid, `compid`).
    pub fn handle_message(&mut self, now_s: f64, compid: u8, msg: &MavMessage) {
        self.counters.frames_in += 1;
        let from_autopilot = compid == self.vehicle.compid;
        if self.vehicle.autopilot.is_some() && from_autopilot {
            self.vehicle.last_frame_s = Some(now_s);
        }
        match msg {
            MavMessage::HEARTBEAT(hb) => self.on_heartbeat(now_s, compid, hb),
            MavMessage::COMMAND_ACK(ack) if !self.ack_is_ours(ack.target_system, ack.target_component) => {
                // The vehicle answering another GCS (one beside us on a
                // forward endpoint): its acks must not settle our commands.
            }
            MavMessage::COMMAND_ACK(ack) => {
                self.on_ack(now_s, ack.command as u32, ack.result as u8);
            }
            MavMessage::STATUSTEXT(st) => self.on_statustext(st),
            MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                let g = Geodetic::from_mavlink(o.latitude, o.longitude, o.altitude);
                if g.is_valid() && (o.latitude != 0 || o.longitude != 0) {
                    self.set_origin(g, OriginSource::GpsGlobalOrigin);
                }
            }
            MavMessage::LOCAL_POSITION_NED(p) if from_autopilot => {
                let pos = Vec3::new(p.x as f64, p.y as f64, p.z as f64);
                let vel = Vec3::new(p.vx as f64, p.vy as f64, p.vz as f64);
                if pos.iter().chain(vel.iter()).all(|v| v.is_finite()) {
                    self.check_reboot(p.time_boot_ms);
                    self.vehicle.local = Some(LocalFix { pos, vel, at_s: now_s, boot_ms: p.time_boot_ms });
                    self.try_fallback_origin(now_s);
                }
            }
            MavMessage::GLOBAL_POSITION_INT(p) if from_autopilot => {
                let g = Geodetic::from_mavlink(p.lat, p.lon, p.alt);
                if g.is_valid() && (p.lat != 0 || p.lon != 0) {
                    self.check_reboot(p.time_boot_ms);
                    self.vehicle.global = Some(GlobalFix {
                        pos: g,
                        at_s: now_s,
                        boot_ms: p.time_boot_ms,
                        relative_alt_mm: p.relative_alt,
                    });
                    self.try_fallback_origin(now_s);
                }
            }
            MavMessage::LOCAL_POSITION_NED(_) | MavMessage::GLOBAL_POSITION_INT(_) => {
                self.counters.unknown_sender += 1;
            }
            _ => self.on_health_report(now_s, from_autopilot, msg),
        }
        self.progress(now_s);
    }

    fn on_statustext(&mut self, st: &STATUSTEXT_DATA) {
        let text = String::from_utf8_lossy(st.text.as_ref()).trim_end_matches('\0').trim().to_string();
        let severity = st.severity as u8;
        if severity <= 4 {
            // The reason for a refusal follows its ack.
            self.commands.note_reason(&text);
            if let Some(op) = &mut self.op {
                op.last_reason = Some(text.clone());
            }
        }
        self.vehicle.last_statustext = Some((text.clone(), self.last_now_s));
        self.events.push_back(SessionEvent::StatusText { severity, text });
    }

    /// The vehicle's word on its own health: the estimator, the GPS, the
    /// battery, its failsafe parameter (the last three from the autopilot
    /// only), and the answers to our fence.
    // ArduPilot 4.x still requests mission items with MISSION_REQUEST.
    #[allow(deprecated)]
    fn on_health_report(&mut self, now_s: f64, from_autopilot: bool, msg: &MavMessage) {
        match msg {
            MavMessage::EKF_STATUS_REPORT(r) => {
                self.vehicle.estimate_report(EstimateReport::from_ekf_status(r, now_s))
            }
            MavMessage::ESTIMATOR_STATUS(r) => {
                self.vehicle.estimate_report(EstimateReport::from_estimator_status(r, now_s))
            }
            MavMessage::GPS_RAW_INT(g) if from_autopilot => {
                self.vehicle.gps = Some(Gps {
                    fix_type: g.fix_type as u8,
                    satellites: (g.satellites_visible != u8::MAX).then_some(g.satellites_visible),
                    at_s: now_s,
                })
            }
            MavMessage::PARAM_VALUE(p) if from_autopilot => {
                let value = fence::decode_param(self.vehicle.autopilot, p.param_value, p.param_type);
                self.failsafe_param.received(p.param_id.to_str().unwrap_or_default(), value);
                self.on_fence_message(now_s, msg);
            }
            MavMessage::MISSION_REQUEST_INT(_)
            | MavMessage::MISSION_REQUEST(_)
            | MavMessage::MISSION_ACK(_)
            | MavMessage::MISSION_COUNT(_)
            | MavMessage::MISSION_ITEM_INT(_)
                if from_autopilot =>
            {
                self.on_fence_message(now_s, msg)
            }
            MavMessage::SYS_STATUS(s) if from_autopilot => {
                let consumed = self.vehicle.battery.and_then(|b| b.consumed_mah);
                self.vehicle.battery = Battery::from_sys_status(
                    s.voltage_battery,
                    s.current_battery,
                    s.battery_remaining,
                    now_s,
                )
                .map(|b| Battery { consumed_mah: consumed, ..b });
            }
            MavMessage::BATTERY_STATUS(b) if from_autopilot => {
                self.vehicle.battery = Battery::with_battery_status(self.vehicle.battery, b, now_s)
            }
            _ => {}
        }
    }

    /// Our fence's answers: the mission protocol and PARAM_VALUE.
    fn on_fence_message(&mut self, now_s: f64, msg: &MavMessage) {
        let before = self.fence.state();
        let mut out = Vec::new();
        self.fence.on_message(msg, (self.cfg.sysid, self.vehicle.compid), now_s, &mut out);
        self.fence_sent(now_s, before, out);
    }

    /// Queues the fence's messages and says when it has ended.
    fn fence_sent(&mut self, now_s: f64, before: Option<FenceState>, out: Vec<MavMessage>) {
        for m in out {
            self.queue(now_s, &m);
        }
        let result = match self.fence.state() {
            s if s == before => return,
            Some(FenceState::Carried) => Ok(()),
            Some(FenceState::Refused { reason }) => Err(reason),
            _ => return,
        };
        self.events.push_back(SessionEvent::Fence { result });
    }

    /// Begins the fence on a vehicle heard on the ground, and asks an
    /// unanswered step again.
    fn progress_fence(&mut self, now_s: f64) {
        let before = self.fence.state();
        let mut out = Vec::new();
        let to = (self.cfg.sysid, self.vehicle.compid);
        if let Some(ap) = self.vehicle.autopilot.filter(|_| !self.lost && !self.vehicle.armed) {
            self.fence.begin(ap, to, now_s, &mut out);
        }
        if !self.lost {
            self.fence.poll(to, now_s, &mut out);
        }
        self.fence_sent(now_s, before, out);
    }

    fn on_heartbeat(&mut self, now_s: f64, compid: u8, hb: &HEARTBEAT_DATA) {
        if hb.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID || hb.mavtype == MavType::MAV_TYPE_GCS {
            return; // a camera, gimbal or another GCS on the vehicle's sysid
        }
        let first = self.vehicle.autopilot.is_none();
        self.vehicle.compid = compid;
        self.vehicle.last_heartbeat_s = Some(now_s);
        self.vehicle.last_frame_s = Some(now_s);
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
            self.vehicle.autopilot = Some(ap);
            self.events.push_back(SessionEvent::Discovered { autopilot: ap });
            // The key first: it must be on the vehicle before anything
            // needs the vehicle's trust (and ArduPilot refuses it armed).
            if self.signing_setup == SigningSetup::Waiting {
                self.send_setup_signing(now_s, 1);
            }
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
        let (changed, was_armed) = self.vehicle.heartbeat(mode, armed, first);
        if changed {
            self.events.push_back(SessionEvent::ModeChanged {
                custom_mode: mode,
                mode: self.mode_name(mode),
                armed,
            });
        }
        if !armed && was_armed {
            self.in_swarm = false;
            self.controlled_mode = None;
        }
        self.confirm_or_preempt(now_s, mode, armed);
    }

    /// Mode confirmation (HEARTBEAT shows the mode we asked for) and
    /// preemption (another mode while we are in control).
    fn confirm_or_preempt(&mut self, now_s: f64, mode: u32, armed: bool) {
        if let Some((want, _)) = self.requested_mode {
            if mode == want {
                self.requested_mode = None;
                self.controlled_mode = Some(want);
                // HEARTBEAT confirms the change even if its ack was lost.
                if let Some(p) = self.commands.take_mode_confirmed() {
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
                    || (self.vehicle.flying && ctl == hold_mode);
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
        if self.vehicle.rebooted(boot_ms) {
            tracing::warn!(sysid = self.cfg.sysid, "vehicle rebooted (time_boot_ms went back)");
            self.events.push_back(SessionEvent::Rebooted);
            self.intervals_sent = false;
            self.origin.forget_learned();
            self.pending_configure = true;
            self.fence.restart();
        }
    }

    fn configure(&mut self, now_s: f64) {
        let control_hz = self.cfg.telemetry_rate_hz.max(0.1);
        // ArduPilot streams nothing until asked, its estimator's health included.
        let estimator = (self.vehicle.autopilot == Some(Autopilot::ArduPilot))
            .then_some((estimator::ARDUPILOT_STREAM_ID, interval_us(estimator::STREAM_RATE_HZ)));
        let streams = [
            (MSG_LOCAL_POSITION_NED, interval_us(control_hz)),
            (MSG_GLOBAL_POSITION_INT, interval_us(control_hz.min(GLOBAL_POSITION_RATE_HZ))),
            (MSG_SYS_STATUS, interval_us(SYS_STATUS_RATE_HZ)),
            (MSG_GPS_RAW_INT, interval_us(GPS_RAW_RATE_HZ)),
            (MSG_BATTERY_STATUS, interval_us(BATTERY_STATUS_RATE_HZ)),
        ];
        for (msg, us) in streams.into_iter().chain(estimator) {
            self.send_command(
                now_s,
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [msg as f32, us, 0.0, 0.0, 0.0, 0.0, 0.0],
                CmdPurpose::Interval,
            );
        }
        self.intervals_sent = true;
        if let Some(a) = self.vehicle.autopilot {
            self.failsafe_param.start(a.gcs_failsafe_param());
            self.ask_failsafe_param(now_s);
        }
        if self.origin.wants_gps_origin() {
            self.ask_origin(now_s);
        }
    }

    fn ask_failsafe_param(&mut self, now_s: f64) {
        let Some(name) = self.failsafe_param.due(now_s) else { return };
        self.failsafe_param.asked(now_s);
        let msg = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: self.cfg.sysid,
            target_component: self.vehicle.compid,
            param_id: name.into(),
        });
        self.queue(now_s, &msg);
    }

    fn ask_origin(&mut self, now_s: f64) {
        self.origin.asked(now_s);
        self.send_command(
            now_s,
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [MSG_GPS_GLOBAL_ORIGIN as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            CmdPurpose::OriginRequest,
        );
    }

    fn set_origin(&mut self, g: Geodetic, source: OriginSource) {
        let Some(offset_m) = self.origin.learn(g, source) else { return };
        tracing::info!(
            sysid = self.cfg.sysid,
            ?source,
            lat = g.lat_deg,
            lon = g.lon_deg,
            "EKF origin learned"
        );
        self.events.push_back(SessionEvent::OriginLearned { origin: Some(g), source, offset_m });
    }

    fn try_fallback_origin(&mut self, now_s: f64) {
        let local = self.vehicle.local.map(|f| (f.pos, f.boot_ms));
        let global = self.vehicle.global.map(|f| (f.pos, f.boot_ms));
        if let Some(origin) = self.origin.fallback(now_s, local, global, &self.cfg) {
            self.set_origin(origin, OriginSource::GlobalVsLocal);
        }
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
        let p = self.commands.create(now_s, cmd, params, purpose);
        let id = p.id;
        // MAVLink acks name only the command: acks match the oldest pending
        // command of that id; a new operation command replaces an older one.
        if purpose == CmdPurpose::Op {
            if let Some(old) = self.commands.take_op_in_flight(cmd) {
                self.finish_command(old, CommandOutcome::Cancelled);
            }
            if let Some(old) = self.commands.take_op_deferred(cmd) {
                self.finish_command(old, CommandOutcome::Cancelled);
            }
        }
        if self.commands.in_flight(cmd) {
            self.commands.defer(p);
        } else {
            self.start_command(p, now_s);
        }
        id
    }

    fn start_command(&mut self, mut p: Pending, now_s: f64) {
        p.sent_s = now_s;
        self.transmit_command(&p, now_s);
        self.commands.started(p, now_s);
    }

    /// Sends the next deferred command of id `cmd`, now that none is in flight.
    fn release_deferred(&mut self, cmd: MavCmd) {
        if let Some(p) = self.commands.take_releasable(cmd) {
            self.start_command(p, self.last_now_s);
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
            target_component: self.vehicle.compid,
            confirmation: p.attempts.min(255) as u8,
        });
        self.queue(now_s, &msg);
    }

    /// Is a COMMAND_ACK addressed to us? MAVLink 2 acks name who asked
    /// (0, or a MAVLink 1 ack without the fields: anyone).
    fn ack_is_ours(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == 0 || target_system == self.cfg.gcs_sysid)
            && (target_component == 0 || target_component == self.cfg.gcs_compid)
    }

    fn on_ack(&mut self, now_s: f64, command: u32, result: u8) {
        if let Acked::Accepted(p) = self.commands.ack(now_s, command, result) {
            self.finish_command(p, CommandOutcome::Accepted);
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
        while let Some(due) = self.commands.due(i, now_s, &self.cfg, self.lost) {
            match due {
                Due::Finish(outcome) => {
                    let p = self.commands.remove(i);
                    self.finish_command(p, outcome);
                }
                Due::Retry => {
                    let p = self.commands.pending[i].clone();
                    self.transmit_command(&p, now_s);
                    self.counters.command_retries += 1;
                    self.commands.retried(i, now_s);
                    i += 1;
                }
                Due::Wait => i += 1,
            }
        }
    }

    // ----- timers -----

    fn progress(&mut self, now_s: f64) {
        self.last_now_s = now_s;
        if self.pending_configure && self.vehicle.autopilot.is_some() && !self.lost {
            self.pending_configure = false;
            self.configure(now_s);
        }
        self.ask_failsafe_param(now_s);
        self.progress_fence(now_s);
        // Origin: re-ask until GPS_GLOBAL_ORIGIN is known.
        if self.origin_asking() && self.origin.ask_due(now_s, &self.cfg) {
            self.ask_origin(now_s);
        }
        let height = self.vehicle.height_m();
        self.vehicle.update_flying();
        if let Some(op) = self.op.clone() {
            self.progress_op(now_s, op, height);
        }
        self.update_lifecycle();
    }

    /// Whether GPS_GLOBAL_ORIGIN may be asked again (its own timer aside).
    fn origin_asking(&self) -> bool {
        self.vehicle.autopilot.is_some()
            && !self.lost
            && !self.commands.in_flight_for(CmdPurpose::OriginRequest)
    }

    /// Runs the timers: link monitor, command retries and timeouts, the
    /// operations, PX4's launch stream. Call it by [`Self::poll_timeout`],
    /// or at 2 Hz or faster (the control loop's rate is best).
    pub fn poll(&mut self, now_s: f64) {
        if !self.lost && self.vehicle.silent(now_s, &self.cfg) {
            self.lost = true;
            self.in_swarm = false;
            let silence_s = self.vehicle.last_frame_s.map_or(0.0, |t| now_s - t);
            tracing::warn!(sysid = self.cfg.sysid, silence_s, "vehicle link lost");
            self.events.push_back(SessionEvent::Lost);
            if let Some(op) = self.op.take() {
                self.events.push_back(SessionEvent::OperationFinished {
                    op: op.op,
                    result: Err(OperationError::LinkLost),
                });
            }
        }
        self.poll_signing_setup(now_s);
        self.poll_commands(now_s);
        if self.px4_launch_streaming() && self.stream.due(now_s, self.cfg.px4_stream_rate_hz) {
            self.stream_launch_setpoint(now_s);
        }
        self.progress(now_s);
    }

    /// The earliest time at which [`Self::poll`] has something to do by the
    /// clock alone: the link monitor's timeout, a command's retry or the end
    /// of its attempts, a refusal's grace, GPS_GLOBAL_ORIGIN asked again, an
    /// operation's stage timeout or retry, PX4's launch stream, fresh
    /// telemetry going stale. `None`: nothing is timed (frames and calls
    /// still move the session). A time at or before the last step's means
    /// poll now. Polling earlier is harmless (nothing happens); polling
    /// later delays what is due, as a slow tick would.
    pub fn poll_timeout(&self) -> Option<f64> {
        let link = if self.lost { None } else { self.vehicle.silent_at(&self.cfg) };
        let configure = (self.pending_configure && self.vehicle.autopilot.is_some() && !self.lost)
            .then_some(self.last_now_s);
        let origin = if self.origin_asking() { self.origin.ask_timeout(&self.cfg) } else { None };
        let stream = if self.px4_launch_streaming() {
            self.stream.due_at(self.last_now_s, self.cfg.px4_stream_rate_hz)
        } else {
            None
        };
        // Only Ready looks at the telemetry's age.
        let stale = if self.lifecycle == Lifecycle::Ready { self.vehicle.stale_at() } else { None };
        let settle = if self.lifecycle == Lifecycle::Configured { self.estimate_settles_at() } else { None };
        earliest([
            link,
            self.commands.poll_timeout(&self.cfg),
            configure,
            origin,
            self.op_timeout(),
            stream,
            stale,
            settle,
            self.failsafe_param.due_at(),
            self.fence.due_at().filter(|_| !self.lost),
            self.signing_setup.due_at(),
        ])
    }

    /// When a PX4's newly good estimate has settled, if it has not yet.
    fn estimate_settles_at(&self) -> Option<f64> {
        if self.vehicle.autopilot != Some(Autopilot::Px4) {
            return None;
        }
        self.vehicle.estimate_settles_at(self.last_now_s, self.cfg.px4_estimate_settle_s)
    }

    // ----- signing setup -----

    /// Where setting our key on the vehicle stands.
    pub fn signing_setup(&self) -> SigningSetup {
        self.signing_setup
    }

    /// SETUP_SIGNING with our key and a timestamp of now (10 us units since
    /// 2015-01-01): the vehicle's replay window starts there.
    fn send_setup_signing(&mut self, now_s: f64, attempt: u32) {
        let Some(signing) = &self.cfg.signing else { return };
        let unix_us = self.cfg.unix_us_at_start + (now_s.max(0.0) * 1e6) as u64;
        let msg = MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
            initial_timestamp: signing_timestamp(unix_us),
            target_system: self.cfg.sysid,
            target_component: self.vehicle.compid,
            secret_key: signing.key.0,
        });
        self.queue(now_s, &msg);
        self.signing_setup = SigningSetup::Sent { attempts: attempt, last_s: now_s };
        tracing::info!(sysid = self.cfg.sysid, attempt, "signing: SETUP_SIGNING sent (our key, in clear)");
        self.events.push_back(SessionEvent::SigningSetupSent { attempt });
    }

    fn poll_signing_setup(&mut self, now_s: f64) {
        if !self.signing_setup.due(now_s) || self.lost {
            return;
        }
        let SigningSetup::Sent { attempts, .. } = self.signing_setup else { return };
        if attempts < signing::SETUP_ATTEMPTS {
            self.send_setup_signing(now_s, attempts + 1);
            return;
        }
        self.signing_setup = SigningSetup::Failed;
        let require = self.apply_signing_policy();
        tracing::warn!(
            sysid = self.cfg.sysid,
            attempts,
            require_signed = require,
            "signing: the vehicle never signed with our key after SETUP_SIGNING"
        );
        self.events.push_back(SessionEvent::SigningSetupFailed { attempts });
    }

    /// A frame from the vehicle verified with our key: a pending setup took,
    /// and from now on the configured policy holds (unsigned refused when
    /// required).
    fn signing_confirmed(&mut self) {
        let attempts = match self.signing_setup {
            SigningSetup::Sent { attempts, .. } => attempts,
            SigningSetup::Waiting => 0,
            SigningSetup::Failed => signing::SETUP_ATTEMPTS,
            SigningSetup::Off | SigningSetup::Confirmed => return,
        };
        self.signing_setup = SigningSetup::Confirmed;
        let require = self.apply_signing_policy();
        tracing::info!(
            sysid = self.cfg.sysid,
            attempts,
            require_signed = require,
            "signing: the vehicle signs with our key"
        );
        self.events.push_back(SessionEvent::SigningConfirmed { attempts });
    }

    /// The configured policy from now on (the setup is over either way);
    /// returns `require_signed`.
    fn apply_signing_policy(&mut self) -> bool {
        let require = self.cfg.signing.as_ref().is_some_and(|s| s.require_signed);
        self.decoder.set_require_signed(require);
        require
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
        let Some(map) = self.origin.map else {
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
        let msg = match build_setpoint_local(self.cfg.sysid, self.vehicle.compid, now_s, local) {
            Ok(m) => m,
            Err(e) => {
                self.counters.dropped += 1;
                return Err(e);
            }
        };
        self.queue(now_s, &msg);
        self.stream.last_s = Some(now_s);
        let launching = self.op.as_ref().is_some_and(|o| o.op == Operation::Launch);
        if !launching {
            self.stream.caller_streams = true;
            let control_mode = self.vehicle.stack().guided_mode();
            let v = &self.vehicle;
            if v.armed && v.flying && v.custom_mode == Some(control_mode) && !self.recovered {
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
        let v = &self.vehicle;
        let new = Lifecycle::derive(&lifecycle::Facts {
            discovered: v.autopilot.is_some(),
            lost: self.lost,
            recovered: self.recovered,
            preempted: self.preempted,
            armed: v.armed,
            flying: v.flying,
            has_flown: v.has_flown,
            in_swarm: self.in_swarm,
            configured: self.intervals_sent && self.origin.map.is_some(),
            fresh_position: v.fresh_position(self.last_now_s),
            // The last report, however old: only a new one can clear it.
            estimate_bad: v.estimate.is_some_and(|e| !e.horizontal_ok())
                || self.estimate_settles_at().is_some(),
            op: self.op.as_ref().map(|o| o.op),
            custom_mode: v.custom_mode,
            controlled_mode: self.controlled_mode,
            hold_mode: self.mode_custom(Operation::Hold),
            land_mode: self.mode_custom(Operation::Land),
            rtl_mode: self.mode_custom(Operation::Rtl),
        });
        if new != self.lifecycle {
            tracing::info!(sysid = self.cfg.sysid, from = ?self.lifecycle, to = ?new, "lifecycle");
            self.events.push_back(SessionEvent::Lifecycle { from: self.lifecycle, to: new });
            self.lifecycle = new;
        }
    }

    fn mode_name(&self, custom_mode: u32) -> String {
        self.vehicle.stack().mode_name(custom_mode)
    }

    /// A snapshot for the controller and the API.
    pub fn state(&self, now_s: f64) -> VehicleState {
        let pos = match (self.vehicle.local, self.origin.map) {
            (Some(f), Some(m)) => Some((m.to_mission(f.pos), Some(m.vec_to_mission(f.vel)), f.at_s)),
            _ => match (self.vehicle.global, self.origin.mission) {
                (Some(f), Some(mission)) => Some((mission.to_ned(f.pos), None, f.at_s)),
                _ => None,
            },
        };
        let v = &self.vehicle;
        VehicleState {
            sysid: self.cfg.sysid,
            lifecycle: self.lifecycle,
            autopilot: v.autopilot,
            custom_mode: v.custom_mode,
            mode: v.custom_mode.map(|m| self.mode_name(m)).unwrap_or_default(),
            armed: v.armed,
            position_m: pos.map(|(p, ..)| [p.x, p.y, p.z]),
            velocity_mps: pos.and_then(|(_, v, _)| v.map(|v| [v.x, v.y, v.z])),
            telemetry_age_s: pos.map(|(.., t)| now_s - t),
            heartbeat_age_s: v.last_heartbeat_s.map(|t| now_s - t),
            height_m: v.height_m(),
            origin: self.origin.origin,
            origin_source: self.origin.source,
            last_statustext: v.last_statustext.as_ref().map(|(t, _)| t.clone()),
            last_statustext_age_s: v.last_statustext.as_ref().map(|(_, at)| now_s - at),
            operation: self.op.as_ref().map(|o| o.op),
            estimate: self.vehicle.estimate,
            battery: self.vehicle.battery,
            gps: self.vehicle.gps,
            gcs_failsafe: self.failsafe_param.value(),
            fence: self.fence.state(),
            counters: self.counters,
        }
    }

    /// Position in the mission frame, NED metres, when known.
    pub fn position_m(&self) -> Option<Vec3> {
        let f = self.vehicle.local?;
        Some(self.origin.map?.to_mission(f.pos))
    }

    /// Velocity in mission axes, m/s, when known.
    pub fn velocity_mps(&self) -> Option<Vec3> {
        let f = self.vehicle.local?;
        Some(self.origin.map?.vec_to_mission(f.vel))
    }

    /// Counters so far.
    pub fn counters(&self) -> SessionCounters {
        self.counters
    }
}

#[cfg(test)]
pub(super) mod tests {
    use mavlink::dialects::ardupilotmega::{
        EstimatorStatusFlags, GpsFixType, MavResult, MavSeverity, MavState, COMMAND_ACK_DATA,
        ESTIMATOR_STATUS_DATA, GPS_GLOBAL_ORIGIN_DATA, GPS_RAW_INT_DATA, LOCAL_POSITION_NED_DATA,
        PARAM_VALUE_DATA, STATUSTEXT_DATA,
    };

    use super::*;
    use crate::autopilot::{copter, px4};

    /// A heartbeat of an ArduPilot (or PX4) autopilot in `mode`.
    pub(in crate::link::session) fn heartbeat(px4: bool, mode: u32, armed: bool) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: if px4 {
                MavAutopilot::MAV_AUTOPILOT_PX4
            } else {
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
            },
            base_mode: if armed { MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED } else { MavModeFlag::empty() },
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    pub(in crate::link::session) fn ack(cmd: MavCmd, result: MavResult) -> MavMessage {
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command: cmd, result, ..Default::default() })
    }

    pub(in crate::link::session) fn text(s: &str) -> MavMessage {
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_CRITICAL,
            text: s.into(),
            ..Default::default()
        })
    }

    pub(in crate::link::session) fn local(t_s: f64, z: f32) -> MavMessage {
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: (t_s * 1000.0) as u32 + 1000,
            z,
            ..Default::default()
        })
    }

    pub(in crate::link::session) fn gps_origin() -> MavMessage {
        MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
            latitude: 473_977_000,
            longitude: 85_456_000,
            altitude: 488_000,
            ..Default::default()
        })
    }

    /// A session that heard a disarmed vehicle at t = 0 (its origin and a
    /// position too), every configuration command answered.
    pub(in crate::link::session) fn discovered(px4: bool) -> Session {
        let mut s = Session::new(SessionConfig::new(1), 0.0);
        let mode = if px4 { px4::custom(3, 0) } else { copter::STABILIZE };
        s.handle_message(0.0, 1, &heartbeat(px4, mode, false));
        s.handle_message(0.0, 1, &gps_origin());
        s.handle_message(0.0, 1, &local(0.0, 0.0));
        // The two position streams, SYS_STATUS, GPS_RAW_INT, BATTERY_STATUS,
        // and ArduPilot's estimator report.
        for _ in 0..if px4 { 5 } else { 6 } {
            s.handle_message(
                0.0,
                1,
                &ack(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, MavResult::MAV_RESULT_ACCEPTED),
            );
        }
        s.handle_message(0.0, 1, &ack(MavCmd::MAV_CMD_REQUEST_MESSAGE, MavResult::MAV_RESULT_ACCEPTED));
        // Its GCS failsafe parameter, read (RTL / Return).
        let failsafe = if px4 { Autopilot::Px4 } else { Autopilot::ArduPilot }.gcs_failsafe_param();
        let value = MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: 1.0,
            param_id: failsafe.into(),
            ..Default::default()
        });
        s.handle_message(0.0, 1, &value);
        assert!(s.state(0.0).gcs_failsafe.is_some(), "the failsafe parameter read");
        s
    }

    /// Everything a poll can change, but the clock of the last step.
    fn fingerprint(s: &Session) -> String {
        format!(
            "{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{}{}{}|{:?}|{:?}",
            s.tx,
            s.events,
            s.counters,
            s.commands,
            s.op,
            s.stream,
            s.origin,
            s.lifecycle,
            s.lost,
            s.recovered,
            s.pending_configure,
            s.requested_mode,
            s.controlled_mode,
        )
    }

    fn next_down(t: f64) -> f64 {
        let b = t.to_bits();
        f64::from_bits(if t > 0.0 { b - 1 } else { b + 1 })
    }

    /// Drives the session by its own deadlines alone, `steps` times: each
    /// deadline is the real one (polling a bit before changes nothing,
    /// polling at it changes something). Returns the times polled.
    pub(in crate::link::session) fn walk(s: &mut Session, steps: usize) -> Vec<f64> {
        let mut times = Vec::new();
        for _ in 0..steps {
            let Some(t) = s.poll_timeout() else { break };
            let t = t.max(s.last_now_s);
            if t > s.last_now_s {
                let before = fingerprint(s);
                s.poll(next_down(t));
                assert_eq!(fingerprint(s), before, "poll just before the deadline {t} did something");
            }
            let before = fingerprint(s);
            s.poll(t);
            assert_ne!(fingerprint(s), before, "poll at the deadline {t} did nothing");
            times.push(t);
        }
        times
    }

    /// PX4's ESTIMATOR_STATUS with these flags: 228 is what a loaded PX4
    /// SIH sent for its whole boot (no horizontal position, constant-position
    /// mode), 895 what it sends once it fuses GPS.
    fn estimator_status(flags: u16) -> MavMessage {
        MavMessage::ESTIMATOR_STATUS(ESTIMATOR_STATUS_DATA {
            flags: EstimatorStatusFlags::from_bits_truncate(flags),
            pos_horiz_ratio: if flags & 16 == 0 { f32::NAN } else { 0.1 },
            ..Default::default()
        })
    }

    #[test]
    fn gps_raw_int_gives_the_fix_and_the_satellites_when_reported() {
        let mut s = discovered(false);
        assert_eq!(s.state(0.0).gps, None);
        let gps = |fix: GpsFixType, sats: u8| {
            MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                fix_type: fix,
                satellites_visible: sats,
                ..Default::default()
            })
        };
        s.handle_message(1.0, 1, &gps(GpsFixType::GPS_FIX_TYPE_3D_FIX, 10));
        assert_eq!(s.state(1.0).gps, Some(Gps { fix_type: 3, satellites: Some(10), at_s: 1.0 }));
        // 255: not reported.
        s.handle_message(2.0, 1, &gps(GpsFixType::GPS_FIX_TYPE_NO_FIX, u8::MAX));
        let g = s.state(2.0).gps.expect("a report");
        assert_eq!((g.fix_type, g.satellites, g.fix_name()), (1, None, "no fix"));
    }

    #[test]
    fn an_ardupilot_is_ready_once_its_estimator_vouches() {
        let mut s = discovered(false);
        s.handle_message(0.1, 1, &estimator_status(228));
        assert_eq!(s.lifecycle(), Lifecycle::Configured);
        s.handle_message(0.6, 1, &estimator_status(895));
        assert_eq!(s.lifecycle(), Lifecycle::Ready, "ArduPilot holds arming until its own EKF settles");
    }

    #[test]
    fn a_position_its_estimator_disowns_is_not_ready_until_a_good_report() {
        let mut s = discovered(true);
        assert_eq!(s.lifecycle(), Lifecycle::Ready, "no report yet: the position alone");
        s.drain_events();
        s.handle_message(0.1, 1, &estimator_status(228));
        assert_eq!(s.lifecycle(), Lifecycle::Configured);
        // Positions keep coming, and an old bad report still counts.
        s.handle_message(1.0, 1, &local(1.0, 0.0));
        s.handle_message(5.0, 1, &local(5.0, 0.0));
        assert_eq!(s.lifecycle(), Lifecycle::Configured);
        s.handle_message(5.1, 1, &estimator_status(895));
        // A PX4 that has just fused GPS is not yet armed: its EKF settles first.
        assert_eq!(s.lifecycle(), Lifecycle::Configured);
        s.handle_message(15.0, 1, &local(1.0, 0.0));
        assert_eq!(s.lifecycle(), Lifecycle::Configured);
        let settled = 5.1 + SessionConfig::new(1).px4_estimate_settle_s;
        assert!(s.poll_timeout().is_some_and(|t| t <= settled), "woken when it settles");
        s.handle_message(settled, 1, &local(1.0, 0.0));
        assert_eq!(s.lifecycle(), Lifecycle::Ready);
        let changes: Vec<_> =
            s.drain_events().into_iter().filter(|e| matches!(e, SessionEvent::Lifecycle { .. })).collect();
        use Lifecycle::{Configured, Ready};
        let want = [
            SessionEvent::Lifecycle { from: Ready, to: Configured },
            SessionEvent::Lifecycle { from: Configured, to: Ready },
        ];
        assert_eq!(changes, want);
    }

    #[test]
    fn a_new_session_has_no_deadline() {
        let s = Session::new(SessionConfig::new(1), 0.0);
        assert_eq!(s.poll_timeout(), None);
    }

    #[test]
    fn unanswered_configuration_retries_then_the_link_is_lost_and_everything_ends() {
        let mut s = Session::new(SessionConfig::new(1), 0.0);
        s.handle_message(0.0, 1, &heartbeat(false, copter::STABILIZE, false));
        s.drain_transmit();
        assert_eq!(s.poll_timeout(), Some(1.0), "the first retry");
        let times = walk(&mut s, 100);
        assert!(s.poll_timeout().is_none(), "a lost vehicle with nothing in flight has no timer");
        assert!(times.len() < 100, "bounded: {times:?}");
        // The link is lost just after 3 s of silence, not at 3 s.
        let lost = *times.iter().find(|&&t| t > 2.0 && t < 3.5 && t != 3.0).expect("lost");
        assert!(lost > 3.0 && lost < 3.0 + 1e-9, "{times:?}");
        assert!(s.drain_events().contains(&SessionEvent::Lost));
        assert!(s.counters().command_retries >= 2);
    }

    #[test]
    fn a_refused_arm_waits_its_grace_and_its_retry_period() {
        let mut s = discovered(false);
        s.handle_message(0.05, 1, &heartbeat(false, copter::GUIDED, false));
        s.launch(0.1, 10.0).expect("heard");
        assert!(s.poll_timeout().is_some_and(|t| t <= 0.1), "GUIDED already shown: due now");
        s.poll(0.1);
        s.handle_message(0.1, 1, &heartbeat(false, copter::GUIDED, false));
        s.handle_message(0.2, 1, &ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, MavResult::MAV_RESULT_DENIED));
        s.handle_message(0.21, 1, &text("PreArm: EKF not ready"));
        let grace = s.poll_timeout().expect("held refusal");
        assert_eq!(grace, timer::first_time(0.2, s.cfg.refusal_reason_grace_s, false).expect("finite"));
        let times = walk(&mut s, 2);
        assert_eq!(times[0], grace);
        // Then the arm goes again a retry period after the refusal.
        assert_eq!(times[1], 0.2 + s.cfg.arm_retry_s);
        let mut decoder = Decoder::new();
        let arms: Vec<f32> = s
            .drain_transmit()
            .iter()
            .flat_map(|b| decoder.decode(b))
            .filter_map(|f| match f.message {
                MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                    Some(c.param1)
                }
                _ => None,
            })
            .collect();
        assert_eq!(arms, vec![1.0, 1.0], "the arm, and the arm again after the refusal");
        let events = s.drain_events();
        assert!(events.iter().any(|e| matches!(
            e,
            SessionEvent::CommandFinished { outcome: CommandOutcome::Refused(_), reason: Some(r), .. }
                if r.contains("EKF")
        )));
        assert_eq!(s.op.as_ref().and_then(|o| o.launch), Some(launch::LaunchStage::Arm { retry_s: None }));
    }

    #[test]
    fn a_px4_launch_is_driven_by_its_stream_and_prestream_deadlines() {
        let mut s = discovered(true);
        s.launch(0.0, 10.0).expect("heard");
        s.drain_transmit();
        let times = walk(&mut s, 12);
        // The stream at 10 Hz, the pre-stream second, OFFBOARD asked for.
        assert!(times.windows(2).all(|w| w[1] > w[0]), "{times:?}");
        assert!(times.iter().any(|&t| (t - 1.0).abs() < 1e-9), "{times:?}");
        assert_eq!(s.op.as_ref().and_then(|o| o.launch), Some(launch::LaunchStage::SetOffboard));
        assert_eq!(s.requested_mode.map(|(m, _)| m), Some(px4::OFFBOARD));
    }

    /// A GCS beside us (a forward endpoint) asks the same vehicle the same
    /// command: the vehicle's ack to it must not settle ours; an ack to us,
    /// or one naming nobody (MAVLink 1), does.
    #[test]
    fn acks_addressed_to_another_gcs_do_not_settle_our_commands() {
        use super::{Session, SessionConfig, SessionEvent};
        use crate::link::codec::encode_v2;
        use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage, MavResult, COMMAND_ACK_DATA};
        let ack = |target_system: u8, target_component: u8| {
            encode_v2(
                7,
                1,
                0,
                &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: MavCmd::MAV_CMD_DO_SET_HOME,
                    result: MavResult::MAV_RESULT_ACCEPTED,
                    progress: 0,
                    result_param2: 0,
                    target_system,
                    target_component,
                }),
            )
        };
        let finished = |s: &mut Session| {
            let mut n = 0;
            while let Some(e) = s.poll_event() {
                if matches!(e, SessionEvent::CommandFinished { command: 179, .. }) {
                    n += 1;
                }
            }
            n
        };
        let mut s = Session::new(SessionConfig::new(7), 0.0);
        let (ours_sys, ours_comp) = (s.cfg.gcs_sysid, s.cfg.gcs_compid);
        s.command_long(0.0, MavCmd::MAV_CMD_DO_SET_HOME, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        // Another GCS: another sysid, or our sysid with another component.
        s.handle_datagram(0.1, &ack(254, ours_comp));
        s.handle_datagram(0.1, &ack(ours_sys, 191));
        assert_eq!(finished(&mut s), 0, "an ack to another GCS settled our command");
        s.handle_datagram(0.2, &ack(ours_sys, ours_comp));
        assert_eq!(finished(&mut s), 1, "the ack to us settles it");
        s.command_long(0.3, MavCmd::MAV_CMD_DO_SET_HOME, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        s.handle_datagram(0.4, &ack(0, 0));
        assert_eq!(finished(&mut s), 1, "an ack naming nobody (MAVLink 1) is ours");
    }
}
