//! The sans-I/O simulated autopilot: frames and time in, frames out.
//!
//! [`EmulatedVehicle`] is one built-in vehicle, ArduPilot Copter-like or
//! PX4-like, written after what a real ArduCopter 4.7 SITL did on the wire
//! (docs/PROTOCOL.md, "What a real ArduCopter SITL did") and the PX4
//! commander's rules. It owns no socket and reads no clock: every call takes
//! `now_s`, the simulated time in seconds, so tests drive it with a
//! simulated clock and the tokio glue drives it with [`crate::clock::ScaledClock`].
//!
//! This file is the vehicle both firmwares share: physics, telemetry
//! scheduling, command and setpoint plumbing, landing, RTL and the GCS
//! failsafe; `fence.rs` holds its geofence (upload, read-back, parameters,
//! breach test), which switches the mode here as the GCS failsafe does.
//! Where the two differ (modes they accept, arming checks, takeoff, what a
//! setpoint on the ground does, GUID_TIMEOUT / the OFFBOARD loss rule,
//! stream defaults) the vehicle asks its `Firmware`:
//! `ardupilot.rs` and `px4.rs`, one file each. Mode numbers and names are
//! [`crate::autopilot`]'s.
//!
//! It flies [`crate::quad::Quad`] at a fixed physics step in a physics
//! frame about its home; what it reports and accepts is in its own EKF frame
//! (about its EKF origin, which is its home unless SET_GPS_GLOBAL_ORIGIN set
//! another one before the EKF set its own).

mod ardupilot;
mod fence;
mod px4;

use crate::autopilot::Autopilot;
use crate::frame::{FrameMap, Geodetic, NedFrame, Vec3};
use crate::link::codec::{Decoder, Encoder, Frame, SigningConfig, SigningKey};
use crate::quad::{Quad, QuadParams, QuadTarget};
use fence::{BreachAction, Fence};
use mavlink::dialects::ardupilotmega::*;
use mavlink::MessageData;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Timing and behaviour of one simulated autopilot. Defaults are those of
/// the real firmware where one exists (parameter names in the docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutopilotParams {
    /// Seconds after boot before arming is allowed (the EKF using GPS). Real
    /// ArduCopter SITL takes about 40 s; the default is short for tests.
    pub startup_s: f64,
    /// Seconds after boot when the EKF origin and home are set and announced
    /// (real SITL: about 20 s). Must not exceed `startup_s`.
    pub origin_set_s: f64,
    /// ArduPilot DISARM_DELAY / PX4 COM_DISARM_PRFLT: disarms when armed on
    /// the ground this long without taking off.
    pub disarm_delay_s: f64,
    /// Seconds between accepting NAV_TAKEOFF and leaving the ground (motor
    /// spool-up; about 3.5 s observed). A setpoint in that window cancels
    /// the ArduPilot takeoff.
    pub takeoff_spool_s: f64,
    /// ArduPilot GUID_TIMEOUT: a velocity target older than this is dropped.
    pub guid_timeout_s: f64,
    /// PX4 COM_OF_LOSS_T: OFFBOARD without a setpoint this long falls to hold.
    pub offboard_loss_s: f64,
    /// Final landing speed, m/s (ArduPilot LAND_SPEED 0.5, PX4 0.7).
    pub land_speed_mps: f64,
    /// Descent speed above 10 m, m/s (ArduPilot WPNAV_SPEED_DN 1.5).
    pub land_speed_high_mps: f64,
    /// Seconds on the ground after landing before disarming.
    pub land_disarm_s: f64,
    /// RTL altitude above home, m (ArduPilot RTL_ALT 15 m).
    pub rtl_alt_m: f64,
    /// PX4 takeoff altitude when NAV_TAKEOFF gives none, m (MIS_TAKEOFF_ALT).
    pub px4_takeoff_alt_m: f64,
    /// Fixed physics step, s.
    pub physics_dt_s: f64,
    /// GCS failsafe (ArduPilot FS_GCS_ENABLE, PX4 NAV_DLL_ACT): when set, an
    /// armed airborne vehicle that has heard no GCS heartbeat for this long
    /// returns to launch. Off by default, as in both firmwares' defaults.
    pub gcs_failsafe_s: Option<f64>,
    /// The GCS sysid whose heartbeats count (MAV_GCS_SYSID, default 255).
    pub gcs_sysid: u8,
    /// PX4: LOCAL_POSITION_NED is sent from boot, before the EKF fuses GPS
    /// (`startup_s`), and that estimate drifts east from the truth at this
    /// acceleration, m/s^2, while ESTIMATOR_STATUS disowns it. Real PX4
    /// v1.15 SIH: flags without a horizontal position for about 35 s, and
    /// its position 116 m off by 40 s under load. `None`: positions only
    /// once fused (ArduCopter).
    pub prefusion_drift_mps2: Option<f64>,
    /// Battery charge at boot, percent (SYS_STATUS battery_remaining).
    pub battery_start_pct: f64,
    /// How fast the battery drains while armed, percent per minute: 4 is
    /// a 25-minute quad, 0 a battery that never runs down.
    pub battery_drain_pct_per_min: f64,
    /// Vehicle performance.
    pub quad: QuadParams,
}

impl AutopilotParams {
    /// Defaults for `autopilot` (its firmware file's).
    pub fn for_autopilot(autopilot: Autopilot) -> Self {
        firmware(autopilot).default_params()
    }
}

/// ArduCopter's defaults (PX4's differ in `px4.rs`).
impl Default for AutopilotParams {
    fn default() -> Self {
        Self {
            startup_s: 5.0,
            origin_set_s: 2.5,
            disarm_delay_s: 10.0,
            takeoff_spool_s: 3.0,
            guid_timeout_s: 3.0,
            offboard_loss_s: 1.0,
            land_speed_mps: 0.5,
            land_speed_high_mps: 1.5,
            land_disarm_s: 2.0,
            rtl_alt_m: 15.0,
            px4_takeoff_alt_m: 2.5,
            physics_dt_s: 0.02,
            gcs_failsafe_s: None,
            gcs_sysid: 255,
            prefusion_drift_mps2: None,
            battery_start_pct: 100.0,
            battery_drain_pct_per_min: 4.0,
            quad: QuadParams::ARDUCOPTER,
        }
    }
}

/// Identity and behaviour of one built-in vehicle (what the model needs; the
/// socket and the faults live in [`super::fleet::EmulatedVehicleConfig`]).
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleSpec {
    /// MAVLink system id.
    pub sysid: u8,
    /// Which autopilot it imitates.
    pub autopilot: Autopilot,
    /// Home, which is also its EKF origin unless a GCS sets another.
    pub home: Geodetic,
    /// Timing and behaviour.
    pub params: AutopilotParams,
    /// MAVLink 2 signing key: when set, every incoming frame must be signed
    /// with it (others are dropped and counted, as a real autopilot with
    /// signing enabled does) and every frame the vehicle sends is signed.
    pub signing_key: Option<[u8; 32]>,
    /// UNIX time in microseconds at model time 0, for signing timestamps
    /// (the glue sets it from the wall clock).
    pub signing_base_unix_us: u64,
}

impl VehicleSpec {
    /// A vehicle with the defaults of its autopilot.
    pub fn new(sysid: u8, autopilot: Autopilot, home: Geodetic) -> Self {
        Self {
            sysid,
            autopilot,
            home,
            params: AutopilotParams::for_autopilot(autopilot),
            signing_key: None,
            signing_base_unix_us: 0,
        }
    }
}

/// Counters a test or an operator can read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VehicleCounters {
    /// Frames decoded.
    pub frames_in: u64,
    /// Datagram pieces dropped: bad CRC, junk, unparseable payloads.
    pub bad_in: u64,
    /// Frames addressed to another system.
    pub not_for_us: u64,
    /// Setpoints and commands dropped because signing was required.
    pub signing_rejected: u64,
    /// Setpoints received (addressed to us, signature fine).
    pub setpoints: u64,
    /// Setpoints not flown (wrong mode, landed, bad frame or values).
    pub setpoints_ignored: u64,
    /// Frames sent.
    pub frames_out: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct GuidedTarget {
    target: QuadTarget,
    updated_s: f64,
    braking: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum RtlPhase {
    Climb,
    Return,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Takeoff {
    alt_m: f64,
    liftoff_s: f64,
    xy: (f64, f64),
}

#[derive(Debug, Clone, Copy)]
struct Stream {
    interval_s: f64,
    next_s: f64,
}

/// The messages SET_MESSAGE_INTERVAL may set (rust-mavlink's ids).
const STREAMABLE: [u32; 9] = [
    HEARTBEAT_DATA::ID,
    SYS_STATUS_DATA::ID,
    GPS_RAW_INT_DATA::ID,
    LOCAL_POSITION_NED_DATA::ID,
    GLOBAL_POSITION_INT_DATA::ID,
    GPS_GLOBAL_ORIGIN_DATA::ID,
    EKF_STATUS_REPORT_DATA::ID,
    ESTIMATOR_STATUS_DATA::ID,
    HOME_POSITION_DATA::ID,
];

/// The rules one firmware flies by, where ArduCopter and PX4 differ: the
/// shared [`EmulatedVehicle`] asks them and does the rest. One implementation
/// per firmware file; [`firmware`] picks it.
trait Firmware: std::fmt::Debug + Sync {
    /// Its default timings and response model.
    fn default_params(&self) -> AutopilotParams;
    /// The mode it boots in.
    fn boot_mode(&self) -> u32;
    /// Its own default rate of a streamable message (`None`: not sent
    /// until asked).
    fn default_interval_s(&self, id: u32) -> Option<f64>;
    /// The result of a command it cannot run now.
    fn refusal(&self) -> MavResult;
    /// HEARTBEAT.base_mode in `custom_mode`, without the armed flag.
    fn base_mode(&self, custom_mode: u32) -> MavModeFlag;
    /// MAV_CMD_DO_SET_MODE (param1 already checked for CUSTOM_MODE_ENABLED).
    fn set_mode(&self, v: &mut EmulatedVehicle, now_s: f64, p: [f32; 7]) -> Ack;
    /// Why arming is refused now, if it is (not asked for a forced arm).
    fn arming_refusal(&self, v: &EmulatedVehicle, now_s: f64) -> Option<Ack>;
    /// The altitude above home a NAV_TAKEOFF with `param7` climbs to, or
    /// `None` when it is refused (the motors are armed).
    fn takeoff_alt_m(&self, v: &EmulatedVehicle, param7: f32) -> Option<f64>;
    /// The mode a takeoff flies in, if it has its own (it then ends in the
    /// hold mode); `None`: it takes off in the mode it is in.
    fn takeoff_mode(&self) -> Option<u32>;
    /// A setpoint arrived while armed on the ground in the guided mode:
    /// whether it is flown (`false`: ignored).
    fn setpoint_on_ground(&self, v: &mut EmulatedVehicle, target: &QuadTarget) -> bool;
    /// Its guided-mode timers (a stale target, a lost setpoint stream), run
    /// every physics step while armed.
    fn guided_timers(&self, v: &mut EmulatedVehicle, now_s: f64);
    /// What it flies for the guided target `g` at `now_s`.
    fn guided_target(&self, g: &GuidedTarget, now_s: f64, p: &AutopilotParams) -> QuadTarget {
        let _ = (now_s, p);
        g.target
    }
}

/// The rules of `autopilot`.
fn firmware(autopilot: Autopilot) -> &'static dyn Firmware {
    match autopilot {
        Autopilot::ArduPilot => &ardupilot::ArduCopter,
        Autopilot::Px4 => &px4::Px4,
    }
}

/// One simulated autopilot (see the module doc).
#[derive(Debug)]
pub struct EmulatedVehicle {
    spec: VehicleSpec,
    firmware: &'static dyn Firmware,
    boot_s: f64,
    physics_home: NedFrame,
    quad: Quad,
    phys_t: f64,
    custom_mode: u32,
    armed: bool,
    landed: bool,
    armed_on_ground_since: f64,
    touchdown_s: Option<f64>,
    takeoff: Option<Takeoff>,
    guided: Option<GuidedTarget>,
    hold_pos: Vec3,
    rtl: RtlPhase,
    ekf_origin: Option<Geodetic>,
    ekf_map: FrameMap,
    origin_announced: bool,
    ready_announced: bool,
    home: Geodetic,
    streams: HashMap<u32, Stream>,
    sp_run_start_s: f64,
    sp_last_s: f64,
    last_gcs_heartbeat_s: f64,
    decoder: Decoder,
    encoder: Encoder,
    outbox: Vec<Vec<u8>>,
    counters: VehicleCounters,
    /// When its GPS failed (a fault), if it did.
    gps_lost_s: Option<f64>,
    /// Battery charge, percent.
    battery_pct: f64,
    /// Its geofence: what a GCS uploaded, the fence parameters, the breach.
    fence: Fence,
}

/// After a GPS loss the EKF dead reckons this long before it reports its
/// horizontal position bad (EKF_STATUS_REPORT), seconds. Real ArduCopter
/// 4.7 SITL with `SIM_GPS1_ENABLE = 0` in GUIDED flight: flags without
/// EKF_POS_HORIZ_ABS about 7.4 s after, its EKF failsafe's LAND at 8.2 s.
const GPS_LOSS_EKF_BAD_S: f64 = 7.0;
/// And its EKF failsafe switches it to its land mode this long after the
/// loss, seconds.
const GPS_LOSS_FAILSAFE_S: f64 = 8.0;
/// How fast its dead-reckoned position drifts from the truth meanwhile, m/s
/// (north, in what it reports; the truth is unchanged). A guess: the real
/// SITL copter's drift was not measured.
const GPS_LOSS_DRIFT_MPS: f64 = 0.1;

/// Result of a command, as the COMMAND_ACK will carry it.
type Ack = (MavResult, Vec<(MavSeverity, String)>);

fn ack(result: MavResult) -> Ack {
    (result, Vec::new())
}

impl EmulatedVehicle {
    /// A vehicle that boots at model time `boot_s`, landed and disarmed at
    /// its home.
    pub fn new(spec: VehicleSpec, boot_s: f64) -> Self {
        let physics_home = NedFrame::new(spec.home);
        let quad = Quad::new(spec.params.quad, Vec3::zeros());
        let firmware = firmware(spec.autopilot);
        let custom_mode = firmware.boot_mode();
        let signing = spec.signing_key.map(|k| SigningConfig {
            key: SigningKey(k),
            link_id: 0,
            sign_outgoing: true,
            require_signed: true,
        });
        let decoder = match &signing {
            Some(s) => Decoder::with_signing(s.clone()),
            None => Decoder::new(),
        };
        let mut encoder = Encoder::new(spec.sysid, 1);
        encoder.set_signing(signing);
        let mut v = Self {
            home: spec.home,
            physics_home,
            quad,
            phys_t: boot_s,
            boot_s,
            firmware,
            custom_mode,
            armed: false,
            landed: true,
            armed_on_ground_since: boot_s,
            touchdown_s: None,
            takeoff: None,
            guided: None,
            hold_pos: Vec3::zeros(),
            rtl: RtlPhase::Climb,
            ekf_origin: None,
            ekf_map: FrameMap::identity(),
            origin_announced: false,
            ready_announced: false,
            streams: HashMap::new(),
            sp_run_start_s: f64::NEG_INFINITY,
            sp_last_s: f64::NEG_INFINITY,
            last_gcs_heartbeat_s: boot_s,
            decoder,
            encoder,
            outbox: Vec::new(),
            counters: VehicleCounters::default(),
            gps_lost_s: None,
            battery_pct: spec.params.battery_start_pct.clamp(0.0, 100.0),
            fence: Fence::new(spec.autopilot),
            spec,
        };
        v.reset_streams(boot_s);
        v
    }

    fn reset_streams(&mut self, now_s: f64) {
        self.streams.clear();
        for id in STREAMABLE {
            if let Some(iv) = self.default_interval_s(id) {
                self.streams.insert(id, Stream { interval_s: iv, next_s: now_s });
            }
        }
    }

    /// The autopilot's own default rate of a message.
    fn default_interval_s(&self, id: u32) -> Option<f64> {
        self.firmware.default_interval_s(id)
    }

    // ----- inspection -----

    /// The vehicle's description.
    pub fn spec(&self) -> &VehicleSpec {
        &self.spec
    }
    /// MAVLink system id.
    pub fn sysid(&self) -> u8 {
        self.spec.sysid
    }
    /// HEARTBEAT.custom_mode now.
    pub fn custom_mode(&self) -> u32 {
        self.custom_mode
    }
    /// Whether the motors are armed.
    pub fn armed(&self) -> bool {
        self.armed
    }
    /// Whether it is on the ground.
    pub fn landed(&self) -> bool {
        self.landed
    }
    /// Position in the EKF frame (what LOCAL_POSITION_NED reports).
    pub fn local_position(&self) -> Vec3 {
        self.ekf_map.to_mission(self.quad.pos)
    }
    /// Velocity in the EKF frame.
    pub fn local_velocity(&self) -> Vec3 {
        self.ekf_map.vec_to_mission(self.quad.vel)
    }
    /// True geodetic position (ground truth for tests).
    pub fn geodetic(&self) -> Geodetic {
        self.physics_home.to_geodetic(self.quad.pos)
    }
    /// The EKF origin once set.
    pub fn ekf_origin(&self) -> Option<Geodetic> {
        self.ekf_origin
    }
    /// Home (RTL target).
    pub fn home(&self) -> Geodetic {
        self.home
    }
    /// Counters.
    pub fn counters(&self) -> VehicleCounters {
        let d = &self.decoder.counters;
        VehicleCounters {
            frames_in: d.frames,
            bad_in: d.bad_crc + d.unparseable + d.unknown_message,
            signing_rejected: d.bad_signature + d.unsigned_rejected,
            ..self.counters
        }
    }
    /// Whether the EKF is ready (arming allowed, LOCAL_POSITION_NED valid).
    pub fn ekf_ready(&self, now_s: f64) -> bool {
        now_s - self.boot_s >= self.spec.params.startup_s
    }

    // ----- I/O -----

    /// Takes the frames produced so far, one datagram each.
    pub fn take_output(&mut self) -> Vec<Vec<u8>> {
        std::mem::take(&mut self.outbox)
    }

    /// The latest time at which [`advance`](Self::advance) should be called
    /// again for telemetry and timers to stay on schedule.
    pub fn next_deadline_s(&self, now_s: f64) -> f64 {
        let mut t = now_s + if self.armed || !self.ready_announced { 0.05 } else { 0.25 };
        for s in self.streams.values() {
            t = t.min(s.next_s);
        }
        t.max(now_s)
    }

    /// Feeds one received datagram (any number of frames) at `now_s`.
    pub fn handle_datagram(&mut self, now_s: f64, datagram: &[u8]) {
        self.advance(now_s);
        // The decoder checks CRC and, with a key, signatures (dropping and
        // counting unsigned, wrongly signed and replayed frames).
        for f in self.decoder.decode(datagram) {
            self.handle_frame(now_s, &f);
        }
    }

    /// Convenience for sans-I/O tests: feeds `datagrams` at `now_s`, advances
    /// and returns what the vehicle sent.
    pub fn step(&mut self, now_s: f64, datagrams: &[&[u8]]) -> Vec<Vec<u8>> {
        for d in datagrams {
            self.handle_datagram(now_s, d);
        }
        self.advance(now_s);
        self.take_output()
    }

    /// A pilot takes over on RC: the vehicle switches itself to its hold mode
    /// (ArduPilot LOITER, PX4 AUTO.LOITER) without any GCS asking.
    pub fn pilot_takeover(&mut self, now_s: f64) {
        self.advance(now_s);
        self.enter_mode(now_s, self.spec.autopilot.hold_mode());
        self.text(MavSeverity::MAV_SEVERITY_INFO, "RC override: pilot has control");
    }

    /// Its GPS fails now (a fault): its EKF dead reckons, drifting, reports
    /// its horizontal position bad after [`GPS_LOSS_EKF_BAD_S`], and its
    /// EKF failsafe lands it after [`GPS_LOSS_FAILSAFE_S`], as ArduCopter's
    /// does (FS_EKF_ACTION = LAND).
    pub fn gps_loss(&mut self, now_s: f64) {
        self.advance(now_s);
        self.gps_lost_s.get_or_insert(now_s);
        self.text(MavSeverity::MAV_SEVERITY_WARNING, "GPS 1: lost");
    }

    /// Sets its battery's charge, percent (a test's or a fault's).
    pub fn set_battery_pct(&mut self, now_s: f64, pct: f64) {
        self.advance(now_s);
        self.battery_pct = pct.clamp(0.0, 100.0);
    }

    /// Seconds since its GPS failed, if it did.
    fn gps_lost_for(&self, now_s: f64) -> Option<f64> {
        self.gps_lost_s.map(|t| (now_s - t).max(0.0))
    }

    /// How far east (m) and how fast (m/s) a PX4's estimate has drifted
    /// before it fuses GPS; nothing once fused.
    fn prefusion_drift(&self, now_s: f64) -> (f64, f64) {
        match self.spec.params.prefusion_drift_mps2 {
            Some(a) if !self.ekf_ready(now_s) => {
                let t = (now_s - self.boot_s).max(0.0);
                (0.5 * a * t * t, a * t)
            }
            _ => (0.0, 0.0),
        }
    }

    /// The estimator's flags (EKF_STATUS_FLAGS bits, which ESTIMATOR_STATUS
    /// shares) and its normalised horizontal position variance: no
    /// horizontal position before it fuses GPS or 7 s after a GPS loss;
    /// the variance grows while it dead reckons (to 0.7 when the flags go,
    /// past 1.0 after).
    fn estimator_health(&self, now_s: f64) -> (EkfStatusFlags, f32) {
        let mut flags = EkfStatusFlags::EKF_ATTITUDE
            | EkfStatusFlags::EKF_VELOCITY_HORIZ
            | EkfStatusFlags::EKF_VELOCITY_VERT
            | EkfStatusFlags::EKF_POS_VERT_ABS;
        let lost_for = self.gps_lost_for(now_s);
        let ekf_bad = lost_for.is_some_and(|t| t >= GPS_LOSS_EKF_BAD_S);
        if self.ekf_ready(now_s) && !ekf_bad {
            flags |= EkfStatusFlags::EKF_POS_HORIZ_REL
                | EkfStatusFlags::EKF_POS_HORIZ_ABS
                | EkfStatusFlags::EKF_PRED_POS_HORIZ_REL
                | EkfStatusFlags::EKF_PRED_POS_HORIZ_ABS;
        } else {
            flags |= EkfStatusFlags::EKF_CONST_POS_MODE;
        }
        (flags, 0.01 + lost_for.map_or(0.0, |t| (0.1 * t) as f32))
    }

    /// The EKF failsafe after a GPS loss: once, in flight, out of any mode
    /// but landing into the land mode.
    fn gps_failsafe(&mut self, now_s: f64) {
        let due = self.gps_lost_for(now_s).is_some_and(|t| t >= GPS_LOSS_FAILSAFE_S);
        if due && !self.landed && !self.is_landing() {
            self.enter_mode(now_s, self.spec.autopilot.land_mode());
            self.text(MavSeverity::MAV_SEVERITY_CRITICAL, "EKF Failsafe: changed to LAND Mode");
        }
    }

    #[allow(deprecated)] // SET_GPS_GLOBAL_ORIGIN: still what GCSs send.
    fn handle_frame(&mut self, now_s: f64, f: &Frame) {
        let me = self.spec.sysid;
        if self.fence_frame(now_s, f) {
            return;
        }
        match &f.message {
            MavMessage::HEARTBEAT(_) if f.sysid == self.spec.params.gcs_sysid => {
                self.last_gcs_heartbeat_s = now_s;
            }
            MavMessage::COMMAND_LONG(c) => {
                if !for_us(c.target_system, c.target_component, me) {
                    self.counters.not_for_us += 1;
                    return;
                }
                let p = [c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7];
                self.answer_command(now_s, f, c.command, p);
            }
            MavMessage::COMMAND_INT(c) => {
                if !for_us(c.target_system, c.target_component, me) {
                    self.counters.not_for_us += 1;
                    return;
                }
                let p = [c.param1, c.param2, c.param3, c.param4, c.x as f32 * 1e-7, c.y as f32 * 1e-7, c.z];
                self.answer_command(now_s, f, c.command, p);
            }
            MavMessage::PARAM_REQUEST_READ(r) => {
                if !for_us(r.target_system, r.target_component, me) {
                    self.counters.not_for_us += 1;
                    return;
                }
                self.answer_param_read(r.param_id.to_str().unwrap_or_default());
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                if !for_us(sp.target_system, sp.target_component, me) {
                    self.counters.not_for_us += 1;
                    return;
                }
                self.counters.setpoints += 1;
                self.setpoint(now_s, sp);
            }
            MavMessage::SET_GPS_GLOBAL_ORIGIN(o) => {
                if o.target_system != me && o.target_system != 0 {
                    self.counters.not_for_us += 1;
                    return;
                }
                let g = Geodetic::from_mavlink(o.latitude, o.longitude, o.altitude);
                if self.ekf_origin.is_none() && g.is_valid() {
                    self.set_ekf_origin(g);
                }
                // Whether or not it took, say what the origin is now.
                self.send_origin();
            }
            _ => {}
        }
    }

    /// The fence's messages (the mission protocol for MAV_MISSION_TYPE_FENCE
    /// and PARAM_SET), answered to their sender; `false`: not one of them.
    fn fence_frame(&mut self, now_s: f64, f: &Frame) -> bool {
        let target = match &f.message {
            MavMessage::PARAM_SET(s) => (s.target_system, s.target_component),
            m => match Fence::mission_target(m) {
                Some(t) => t,
                None => return false,
            },
        };
        if !for_us(target.0, target.1, self.spec.sysid) {
            self.counters.not_for_us += 1;
            return true;
        }
        let replies = match &f.message {
            MavMessage::PARAM_SET(s) => self.fence.param_set(s),
            m => self.fence.on_mission(now_s, (f.sysid, f.compid), m),
        };
        for m in replies {
            self.send(m);
        }
        true
    }

    /// The fence's breach test, every physics step while armed: a new
    /// breach in flight switches the mode on its own, once (as the GCS
    /// failsafe does), but never out of a landing.
    fn fence_breach(&mut self, now_s: f64) {
        let at = self.geodetic();
        let Some(action) = self.fence.check(at, at.alt_m - self.home.alt_m, !self.landed) else {
            return;
        };
        let ap = self.spec.autopilot;
        let mode = match action {
            BreachAction::Report => None,
            BreachAction::Hold => Some(ap.hold_mode()),
            BreachAction::Rtl => Some(ap.rtl_mode()),
            BreachAction::Land => Some(ap.land_mode()),
        };
        if let Some(m) = mode.filter(|&m| m != self.custom_mode && !self.is_landing()) {
            self.enter_mode(now_s, m);
        }
        let text = self.fence.breach_text();
        self.text(MavSeverity::MAV_SEVERITY_CRITICAL, text);
    }

    fn set_ekf_origin(&mut self, g: Geodetic) {
        self.ekf_origin = Some(g);
        // Physics frame (about home) -> EKF frame (about the origin).
        self.ekf_map = FrameMap::new(&NedFrame::new(g), self.spec.home);
        self.origin_announced = true;
    }

    // ----- commands -----

    fn command(&mut self, now_s: f64, cmd: u32, p: [f32; 7]) -> Ack {
        let ap = self.spec.autopilot;
        let reject = self.firmware.refusal();
        match cmd {
            // MAV_CMD_SET_MESSAGE_INTERVAL
            511 => {
                let id = p[0] as u32;
                if !STREAMABLE.contains(&id) || !p[0].is_finite() {
                    return ack(reject);
                }
                let us = p[1];
                if !us.is_finite() {
                    return ack(MavResult::MAV_RESULT_DENIED);
                }
                if us < 0.0 {
                    self.streams.remove(&id);
                } else if us == 0.0 {
                    match self.default_interval_s(id) {
                        Some(iv) => {
                            self.streams.insert(id, Stream { interval_s: iv, next_s: now_s });
                        }
                        None => {
                            self.streams.remove(&id);
                        }
                    }
                } else {
                    let iv = (us as f64 * 1e-6).max(0.01);
                    self.streams.insert(id, Stream { interval_s: iv, next_s: now_s });
                }
                ack(MavResult::MAV_RESULT_ACCEPTED)
            }
            // MAV_CMD_REQUEST_MESSAGE: answered after the ack.
            512 => {
                if STREAMABLE.contains(&(p[0] as u32)) {
                    ack(MavResult::MAV_RESULT_ACCEPTED)
                } else {
                    ack(reject)
                }
            }
            // MAV_CMD_DO_SET_MODE
            176 => self.cmd_set_mode(now_s, p),
            // MAV_CMD_COMPONENT_ARM_DISARM
            400 => self.cmd_arm(now_s, p),
            // MAV_CMD_NAV_TAKEOFF
            22 => self.cmd_takeoff(now_s, p),
            // MAV_CMD_NAV_LAND
            21 => {
                self.enter_mode(now_s, ap.land_mode());
                ack(MavResult::MAV_RESULT_ACCEPTED)
            }
            // MAV_CMD_NAV_RETURN_TO_LAUNCH
            20 => {
                self.enter_mode(now_s, ap.rtl_mode());
                ack(MavResult::MAV_RESULT_ACCEPTED)
            }
            // MAV_CMD_DO_SET_HOME
            179 => {
                let g = if p[0] >= 0.5 {
                    self.geodetic()
                } else {
                    Geodetic::new(p[4] as f64, p[5] as f64, p[6] as f64)
                };
                if !g.is_valid() {
                    return ack(reject);
                }
                self.home = g;
                self.send_home();
                ack(MavResult::MAV_RESULT_ACCEPTED)
            }
            _ => ack(MavResult::MAV_RESULT_UNSUPPORTED),
        }
    }

    /// Replies that follow a command's ack (the requested message).
    /// Runs one COMMAND_LONG / COMMAND_INT and answers it: COMMAND_ACK to
    /// the sender, then any STATUSTEXT explaining a refusal.
    fn answer_command(&mut self, now_s: f64, f: &Frame, command: MavCmd, p: [f32; 7]) {
        let (result, texts) = self.command(now_s, command as u32, p);
        self.send(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: f.sysid,
            target_component: f.compid,
        }));
        for (sev, t) in texts {
            self.text(sev, &t);
        }
        self.after_command(now_s, command as u32, p[0] as u32, result);
    }

    fn after_command(&mut self, now_s: f64, cmd: u32, p1: u32, result: MavResult) {
        if result != MavResult::MAV_RESULT_ACCEPTED {
            return;
        }
        if cmd == 512 {
            self.send_message_id(now_s, p1);
        }
    }

    fn cmd_set_mode(&mut self, now_s: f64, p: [f32; 7]) -> Ack {
        if !p[0].is_finite() || !p[1].is_finite() || (p[0] as u32) & 1 == 0 {
            return ack(MavResult::MAV_RESULT_UNSUPPORTED);
        }
        let fw = self.firmware;
        fw.set_mode(self, now_s, p)
    }

    fn cmd_arm(&mut self, now_s: f64, p: [f32; 7]) -> Ack {
        let force = (p[1] - 21196.0).abs() < 0.5;
        if p[0] >= 0.5 {
            if self.armed {
                return ack(MavResult::MAV_RESULT_ACCEPTED);
            }
            if !force {
                if let Some(refused) = self.firmware.arming_refusal(self, now_s) {
                    return refused;
                }
            }
            if !self.landed {
                return ack(MavResult::MAV_RESULT_FAILED);
            }
            self.armed = true;
            self.armed_on_ground_since = now_s;
            self.touchdown_s = None;
            // ArduPilot sets home at arming and announces origin and home.
            if self.ekf_origin.is_none() {
                self.set_ekf_origin(self.spec.home);
            }
            self.home = self.geodetic();
            self.send_origin();
            self.send_home();
            (MavResult::MAV_RESULT_ACCEPTED, vec![(MavSeverity::MAV_SEVERITY_INFO, "Arming motors".into())])
        } else {
            if !self.armed {
                return ack(MavResult::MAV_RESULT_ACCEPTED);
            }
            if !self.landed && !force {
                return ack(self.firmware.refusal());
            }
            self.disarm();
            (
                MavResult::MAV_RESULT_ACCEPTED,
                vec![(MavSeverity::MAV_SEVERITY_INFO, "Disarming motors".into())],
            )
        }
    }

    fn cmd_takeoff(&mut self, now_s: f64, p: [f32; 7]) -> Ack {
        let reject = self.firmware.refusal();
        if !self.armed {
            return ack(reject);
        }
        let Some(alt_m) = self.firmware.takeoff_alt_m(self, p[6]) else {
            return ack(reject);
        };
        let pos = self.quad.pos;
        let liftoff_s = if self.landed { now_s + self.spec.params.takeoff_spool_s } else { now_s };
        self.takeoff = Some(Takeoff { alt_m, liftoff_s, xy: (pos.x, pos.y) });
        self.guided = None;
        if let Some(m) = self.firmware.takeoff_mode() {
            self.set_mode_raw(m);
        }
        ack(MavResult::MAV_RESULT_ACCEPTED)
    }

    fn disarm(&mut self) {
        self.armed = false;
        self.takeoff = None;
        self.guided = None;
        self.touchdown_s = None;
    }

    fn set_mode_raw(&mut self, m: u32) {
        if m != self.custom_mode {
            self.custom_mode = m;
            // The real ArduCopter sends a HEARTBEAT right after a mode change.
            self.send_heartbeat();
        }
    }

    fn enter_mode(&mut self, now_s: f64, m: u32) {
        let _ = now_s;
        let pos = self.quad.pos;
        self.hold_pos = pos;
        self.rtl = RtlPhase::Climb;
        if m != self.custom_mode {
            // A mode change ends a takeoff in progress (but for a switch
            // into the firmware's own takeoff mode).
            if self.firmware.takeoff_mode() != Some(m) {
                self.takeoff = None;
            }
            self.guided = if self.landed {
                None
            } else {
                Some(GuidedTarget { target: QuadTarget::Position(pos), updated_s: now_s, braking: false })
            };
        }
        self.set_mode_raw(m);
    }

    fn is_guided(&self) -> bool {
        self.custom_mode == self.spec.autopilot.guided_mode()
    }

    fn is_landing(&self) -> bool {
        self.custom_mode == self.spec.autopilot.land_mode()
    }

    fn is_rtl(&self) -> bool {
        self.custom_mode == self.spec.autopilot.rtl_mode()
    }

    // ----- setpoints -----

    fn setpoint(&mut self, now_s: f64, sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        // PX4 counts every setpoint toward the offboard stream, in any mode.
        if now_s - self.sp_last_s > 0.5 {
            self.sp_run_start_s = now_s;
        }
        self.sp_last_s = now_s;

        let mask = sp.type_mask.bits();
        let pos_used = mask & 0b111 != 0b111;
        let vel_used = mask & 0b111000 != 0b111000;
        let offset = match sp.coordinate_frame {
            MavFrame::MAV_FRAME_LOCAL_NED => false,
            MavFrame::MAV_FRAME_LOCAL_OFFSET_NED => true,
            _ => {
                self.counters.setpoints_ignored += 1;
                return;
            }
        };
        let p = Vec3::new(sp.x as f64, sp.y as f64, sp.z as f64);
        let v = Vec3::new(sp.vx as f64, sp.vy as f64, sp.vz as f64);
        if (pos_used && !p.iter().all(|x| x.is_finite())) || (vel_used && !v.iter().all(|x| x.is_finite())) {
            self.counters.setpoints_ignored += 1;
            return;
        }
        if !pos_used && !vel_used {
            self.counters.setpoints_ignored += 1;
            return;
        }
        // EKF frame -> physics frame.
        let p_phys =
            if offset { self.quad.pos + self.ekf_map.vec_to_local(p) } else { self.ekf_map.to_local(p) };
        let v_phys = self.ekf_map.vec_to_local(v);
        let target = match (pos_used, vel_used) {
            (true, true) => QuadTarget::PositionVelocity(p_phys, v_phys),
            (true, false) => QuadTarget::Position(p_phys),
            _ => QuadTarget::Velocity(v_phys),
        };
        if !self.is_guided() || !self.armed {
            self.counters.setpoints_ignored += 1;
            return;
        }
        if self.landed {
            let fw = self.firmware;
            if !fw.setpoint_on_ground(self, &target) {
                self.counters.setpoints_ignored += 1;
                return;
            }
        }
        self.takeoff = None;
        self.guided = Some(GuidedTarget { target, updated_s: now_s, braking: false });
    }

    // ----- time -----

    /// Advances physics, timers and telemetry to `now_s`.
    pub fn advance(&mut self, now_s: f64) {
        let dt = self.spec.params.physics_dt_s.max(1e-4);
        // Bounded catch-up: a vehicle left alone for a long time jumps.
        if now_s - self.phys_t > 60.0 {
            self.phys_t = now_s - 60.0;
        }
        while self.phys_t + dt <= now_s + 1e-9 {
            self.phys_t += dt;
            let t = self.phys_t;
            self.timers(t);
            self.physics(t, dt);
        }
        self.timers(now_s);
        self.telemetry(now_s);
    }

    fn timers(&mut self, now_s: f64) {
        let p = self.spec.params.clone();
        let since_boot = now_s - self.boot_s;
        if !self.origin_announced && since_boot >= p.origin_set_s.min(p.startup_s) {
            self.set_ekf_origin(self.spec.home);
            self.send_origin();
            self.send_home();
            self.text(MavSeverity::MAV_SEVERITY_INFO, "EKF3 IMU0 origin set");
        }
        if !self.ready_announced && since_boot >= p.startup_s {
            self.ready_announced = true;
            self.text(MavSeverity::MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS");
        }
        // A fence upload's re-requests and timeout, armed or not.
        for m in self.fence.poll(now_s) {
            self.send(m);
        }
        if !self.armed {
            return;
        }
        // Takeoff: leave the ground after the spool-up.
        if let Some(tk) = self.takeoff {
            if self.landed && now_s >= tk.liftoff_s {
                self.landed = false;
            }
        }
        // The firmware's guided-mode timers (GUID_TIMEOUT, COM_OF_LOSS_T).
        let fw = self.firmware;
        fw.guided_timers(self, now_s);
        self.gps_failsafe(now_s);
        // GCS failsafe.
        if let Some(fs) = p.gcs_failsafe_s {
            if !self.landed && !self.is_rtl() && !self.is_landing() && now_s - self.last_gcs_heartbeat_s > fs
            {
                self.enter_mode(now_s, self.spec.autopilot.rtl_mode());
                self.text(MavSeverity::MAV_SEVERITY_CRITICAL, "GCS Failsafe");
            }
        }
        self.fence_breach(now_s);
        // Auto-disarm on the ground.
        if self.landed {
            let landing_disarm = self.touchdown_s.map(|t| now_s - t >= p.land_disarm_s).unwrap_or(false)
                && (self.is_landing() || self.is_rtl());
            let idle_disarm = self.takeoff.is_none()
                && now_s - self.armed_on_ground_since.max(self.touchdown_s.unwrap_or(f64::NEG_INFINITY))
                    >= p.disarm_delay_s;
            let landing_on_ground = (self.is_rtl() || self.is_landing()) && self.touchdown_s.is_none();
            if landing_on_ground {
                self.touchdown_s = Some(now_s);
            }
            if landing_disarm || idle_disarm {
                self.disarm();
                self.text(MavSeverity::MAV_SEVERITY_INFO, "Disarming motors");
            }
        }
    }

    fn physics(&mut self, now_s: f64, dt: f64) {
        if self.armed {
            let drain = self.spec.params.battery_drain_pct_per_min * dt / 60.0;
            self.battery_pct = (self.battery_pct - drain).max(0.0);
        }
        if !self.armed {
            if self.quad.pos.z < 0.0 {
                // Motors off in the air: it falls.
                self.quad.vel = Vec3::new(0.0, 0.0, self.quad.vel.z + 9.81 * dt);
                self.quad.pos += self.quad.vel * dt;
            }
            self.ground_clamp(now_s);
            return;
        }
        if self.landed {
            self.quad.vel = Vec3::zeros();
            return;
        }
        let p = &self.spec.params;
        let pos = self.quad.pos;
        let descend = |alt_m: f64| if alt_m > 10.0 { p.land_speed_high_mps } else { p.land_speed_mps };
        let target = if let Some(tk) = self.takeoff {
            let t = Vec3::new(tk.xy.0, tk.xy.1, -tk.alt_m);
            if (pos.z - t.z).abs() < 0.1 {
                // Takeoff complete: hold there (ArduPilot GUIDED, PX4 hold).
                self.takeoff = None;
                self.guided =
                    Some(GuidedTarget { target: QuadTarget::Position(t), updated_s: now_s, braking: false });
                // A takeoff in its own mode (PX4 AUTO.TAKEOFF) ends in the hold mode.
                if self.firmware.takeoff_mode().is_some_and(|m| m == self.custom_mode) {
                    self.hold_pos = t;
                    self.set_mode_raw(self.spec.autopilot.hold_mode());
                }
            }
            QuadTarget::Position(t)
        } else if self.is_landing() {
            QuadTarget::PositionVelocity(
                Vec3::new(self.hold_pos.x, self.hold_pos.y, pos.z),
                Vec3::new(0.0, 0.0, descend(-pos.z)),
            )
        } else if self.is_rtl() {
            let home = self.physics_home.to_ned(self.home);
            let rtl_z = (-p.rtl_alt_m).min(self.hold_pos.z).min(home.z - p.rtl_alt_m.min(1.0));
            match self.rtl {
                RtlPhase::Climb => {
                    if pos.z <= rtl_z + 0.2 {
                        self.rtl = RtlPhase::Return;
                    }
                    QuadTarget::Position(Vec3::new(self.hold_pos.x, self.hold_pos.y, rtl_z))
                }
                RtlPhase::Return => {
                    let d = Vec3::new(home.x - pos.x, home.y - pos.y, 0.0).norm();
                    if d < 0.5 && self.quad.vel.norm() < 0.5 {
                        QuadTarget::PositionVelocity(
                            Vec3::new(home.x, home.y, pos.z),
                            Vec3::new(0.0, 0.0, descend(-pos.z)),
                        )
                    } else {
                        QuadTarget::Position(Vec3::new(home.x, home.y, rtl_z))
                    }
                }
            }
        } else if self.is_guided() {
            match &self.guided {
                Some(g) => self.firmware.guided_target(g, now_s, p),
                None => QuadTarget::Position(self.hold_pos),
            }
        } else {
            QuadTarget::Position(self.hold_pos)
        };
        self.quad.step(&target, dt);
        self.ground_clamp(now_s);
    }

    fn ground_clamp(&mut self, now_s: f64) {
        if self.quad.pos.z >= 0.0 {
            self.quad.pos.z = 0.0;
            if self.quad.vel.z > 0.0 {
                self.quad.vel.z = 0.0;
            }
            if !self.landed && (self.takeoff.is_none() || !self.armed) {
                self.landed = true;
                self.quad.vel = Vec3::zeros();
                self.touchdown_s = Some(now_s);
                self.guided = None;
            }
        }
    }

    // ----- telemetry -----

    fn telemetry(&mut self, now_s: f64) {
        let mut due: Vec<u32> = Vec::new();
        for (id, s) in self.streams.iter_mut() {
            if now_s + 1e-9 >= s.next_s {
                due.push(*id);
                // Keep the phase; skip what was missed rather than burst.
                s.next_s += s.interval_s;
                if s.next_s < now_s {
                    s.next_s = now_s + s.interval_s;
                }
            }
        }
        // The estimator's word before the positions of the same moment, so a
        // GCS never sees a pre-fusion position without it.
        due.sort_unstable_by_key(|&id| (id != ESTIMATOR_STATUS_DATA::ID, id));
        for id in due {
            self.send_message_id(now_s, id);
        }
    }

    fn send_message_id(&mut self, now_s: f64, id: u32) {
        match id {
            HEARTBEAT_DATA::ID => self.send_heartbeat(),
            SYS_STATUS_DATA::ID => self.send_sys_status(),
            // ArduCopter: only once the EKF has a horizontal position
            // (observed); PX4: from boot, drifting until it fuses GPS.
            LOCAL_POSITION_NED_DATA::ID
                if self.ekf_ready(now_s) || self.spec.params.prefusion_drift_mps2.is_some() =>
            {
                // Without GPS the estimate drifts from the truth.
                let drift = self.gps_lost_for(now_s).unwrap_or(0.0) * GPS_LOSS_DRIFT_MPS;
                let (east, east_v) = self.prefusion_drift(now_s);
                let p = self.local_position() + Vec3::new(drift, east, 0.0);
                let v = self.local_velocity() + Vec3::new(0.0, east_v, 0.0);
                self.send(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms: self.boot_ms(now_s),
                    x: p.x as f32,
                    y: p.y as f32,
                    z: p.z as f32,
                    vx: v.x as f32,
                    vy: v.y as f32,
                    vz: v.z as f32,
                }));
            }
            GLOBAL_POSITION_INT_DATA::ID => {
                let v = self.quad.vel;
                let (lat, lon, alt) =
                    if self.ekf_origin.is_some() { self.geodetic().to_mavlink() } else { (0, 0, 0) };
                let rel = if self.ekf_origin.is_some() { ((-self.quad.pos.z) * 1000.0) as i32 } else { 0 };
                let cm = |x: f64| (x * 100.0).clamp(i16::MIN as f64, i16::MAX as f64) as i16;
                self.send(MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: self.boot_ms(now_s),
                    lat,
                    lon,
                    alt,
                    relative_alt: rel,
                    vx: cm(v.x),
                    vy: cm(v.y),
                    vz: cm(v.z),
                    hdg: 0,
                }));
            }
            GPS_GLOBAL_ORIGIN_DATA::ID => self.send_origin(),
            GPS_RAW_INT_DATA::ID => self.send_gps_raw(now_s),
            HOME_POSITION_DATA::ID => self.send_home(),
            EKF_STATUS_REPORT_DATA::ID => {
                let (flags, variance) = self.estimator_health(now_s);
                self.send(MavMessage::EKF_STATUS_REPORT(EKF_STATUS_REPORT_DATA {
                    velocity_variance: 0.01 + variance,
                    pos_horiz_variance: variance,
                    pos_vert_variance: 0.01,
                    compass_variance: 0.01,
                    terrain_alt_variance: 0.0,
                    flags,
                    airspeed_variance: 0.0,
                }));
            }
            ESTIMATOR_STATUS_DATA::ID => {
                let (flags, variance) = self.estimator_health(now_s);
                // PX4 sends NaN test ratios for what it does not fuse.
                let fused = flags.contains(EkfStatusFlags::EKF_POS_HORIZ_ABS);
                let ratio = if fused || self.gps_lost_for(now_s).is_some() { variance } else { f32::NAN };
                self.send(MavMessage::ESTIMATOR_STATUS(ESTIMATOR_STATUS_DATA {
                    time_usec: ((now_s - self.boot_s).max(0.0) * 1e6) as u64,
                    vel_ratio: ratio,
                    pos_horiz_ratio: ratio,
                    pos_vert_ratio: 0.05,
                    flags: EstimatorStatusFlags::from_bits_truncate(flags.bits()),
                    ..Default::default()
                }));
            }
            _ => {}
        }
    }

    fn boot_ms(&self, now_s: f64) -> u32 {
        ((now_s - self.boot_s).max(0.0) * 1000.0) as u32
    }

    fn send_heartbeat(&mut self) {
        let mut base = self.firmware.base_mode(self.custom_mode);
        if self.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let status =
            if self.armed && !self.landed { MavState::MAV_STATE_ACTIVE } else { MavState::MAV_STATE_STANDBY };
        self.send(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: self.spec.autopilot.to_heartbeat(),
            base_mode: base,
            system_status: status,
            mavlink_version: 3,
        }));
    }

    /// PARAM_VALUE for the parameters it models: its fence's (`fence.rs`)
    /// and its GCS-loss failsafe (ArduPilot FS_GCS_ENABLE 1 = RTL, PX4
    /// NAV_DLL_ACT 2 = Return; 0 without `gcs_failsafe_s`); any other name
    /// goes unanswered, as a real autopilot leaves an unknown one.
    fn answer_param_read(&mut self, name: &str) {
        if let Some(m) = self.fence.param_value(name) {
            self.send(m);
            return;
        }
        let failsafe = self.spec.autopilot.gcs_failsafe_param();
        if name != failsafe {
            return;
        }
        let on = match self.spec.autopilot {
            Autopilot::ArduPilot => 1.0,
            Autopilot::Px4 => 2.0,
        };
        self.send(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: if self.spec.params.gcs_failsafe_s.is_some() { on } else { 0.0 },
            param_count: 1,
            param_index: 0,
            param_id: failsafe.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_INT8,
        }));
    }

    /// GPS_RAW_INT: a 3-D fix with 10 satellites once the receiver has one
    /// (by the time the EKF origin is set), none before; no GPS at all after
    /// a GPS loss (ArduCopter with `SIM_GPS1_ENABLE = 0` reports fix type 0).
    fn send_gps_raw(&mut self, now_s: f64) {
        let since_boot = now_s - self.boot_s;
        let p = &self.spec.params;
        let (fix, sats) = if self.gps_lost_s.is_some() {
            (GpsFixType::GPS_FIX_TYPE_NO_GPS, 0)
        } else if since_boot >= p.origin_set_s.min(p.startup_s) {
            (GpsFixType::GPS_FIX_TYPE_3D_FIX, 10)
        } else {
            (GpsFixType::GPS_FIX_TYPE_NO_FIX, 3)
        };
        let (lat, lon, alt) =
            if fix == GpsFixType::GPS_FIX_TYPE_3D_FIX { self.geodetic().to_mavlink() } else { (0, 0, 0) };
        self.send(MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
            time_usec: (since_boot.max(0.0) * 1e6) as u64,
            lat,
            lon,
            alt,
            eph: 80,
            epv: 120,
            vel: u16::MAX,
            cog: u16::MAX,
            fix_type: fix,
            satellites_visible: sats,
            ..Default::default()
        }));
    }

    fn send_sys_status(&mut self) {
        let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS;
        self.send(MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            onboard_control_sensors_present: sensors,
            onboard_control_sensors_enabled: sensors,
            onboard_control_sensors_health: sensors,
            load: 150,
            // A 3S pack: 3.5-4.2 V a cell from empty to full.
            voltage_battery: (3.0 * (3.5 + 0.7 * self.battery_pct / 100.0) * 1000.0) as u16,
            current_battery: if self.armed { 1_500 } else { 0 },
            drop_rate_comm: 0,
            errors_comm: 0,
            errors_count1: 0,
            errors_count2: 0,
            errors_count3: 0,
            errors_count4: 0,
            battery_remaining: self.battery_pct.round() as i8,
            ..Default::default()
        }));
    }

    fn send_origin(&mut self) {
        if let Some(o) = self.ekf_origin {
            let (lat, lon, alt) = o.to_mavlink();
            self.send(MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
                latitude: lat,
                longitude: lon,
                altitude: alt,
                time_usec: 0,
            }));
        }
    }

    fn send_home(&mut self) {
        if self.ekf_origin.is_none() {
            return;
        }
        let (lat, lon, alt) = self.home.to_mavlink();
        let local = self.ekf_map.to_mission(self.physics_home.to_ned(self.home));
        self.send(MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: lat,
            longitude: lon,
            altitude: alt,
            x: local.x as f32,
            y: local.y as f32,
            z: local.z as f32,
            q: [1.0, 0.0, 0.0, 0.0],
            approach_x: 0.0,
            approach_y: 0.0,
            approach_z: 0.0,
            time_usec: 0,
        }));
    }

    fn text(&mut self, severity: MavSeverity, text: &str) {
        self.send(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text.into(),
            id: 0,
            chunk_seq: 0,
        }));
    }

    fn send(&mut self, msg: MavMessage) {
        let unix_us = self.spec.signing_base_unix_us + ((self.phys_t - self.boot_s).max(0.0) * 1e6) as u64;
        let bytes = self.encoder.encode(&msg, unix_us);
        self.counters.frames_out += 1;
        self.outbox.push(bytes);
    }
}

fn for_us(target_system: u8, target_component: u8, me: u8) -> bool {
    (target_system == me || target_system == 0) && (target_component == 1 || target_component == 0)
}
