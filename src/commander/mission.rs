//! The mission: lifecycle (connect, start, take off, fly, end), one control
//! tick at a time, over the [`Vehicles`] boundary. No sockets and no clock:
//! the service calls [`Mission::tick`] at the control rate with the mission
//! time, so the whole lifecycle runs the same under a scaled clock.
//!
//! Per tick: the link timers run, vehicle events are applied (lost is a
//! failure at once, preempted leaves the swarm, recovered waits for the
//! rejoin policy), operator commands are applied, one snapshot of every
//! vehicle is taken in the mission frame, [`Swarm::tick`] runs over the
//! vehicles in the swarm, every setpoint passes the safety envelope, and
//! vehicles out of the swarm but under control get a hold setpoint.
//!
//! Before a vehicle is armed it passes a pre-flight check: its position in
//! the mission frame inside the geofence and its EKF origin within
//! `[safety] max_origin_distance_m` of the mission origin. A home given in
//! the wrong unit puts a vehicle thousands of kilometres away, where the
//! mission frame means nothing; such a vehicle is refused (named, with where
//! it is and the likely cause) and the mission follows its quorum. "Took
//! off" is the vehicle's own height near the altitude asked for, not the
//! link's word alone.
//!
//! UAV ids: the controller never lets a failed UAV back in, but a vehicle
//! whose link recovers may rejoin; so a rejoining vehicle gets a fresh
//! controller id, a [`ControllerId`] of its sysid and a generation bumped at
//! each rejoin. Status, `events.jsonl`, `state.jsonl` and logs name sysids
//! (a rejoin is logged with its generation).

use super::cluster::{SiteMessage, SiteVehicle};
use super::config::{EndAction, MissionConfig, MissionHash, StartMode};
use super::safety::{SafetyEnvelope, SeparationMonitor};
use super::vehicles::Vehicles;
use crate::api::status::{
    BatteryStatus, Command, CommandError, CommandRequest, GroupStatus, LinkHealth, MissionEvent,
    MissionEventKind as K, MissionStatus, Selection, Status, VehicleStatus,
};
use crate::autopilot::Autopilot;
use crate::frame::{Geodetic, NedFrame, Vec2, Vec3};
use crate::link::session::{Lifecycle, Operation, SessionEvent, Target, VehicleState};
use crate::report::{self, Event, GroupRecord, RemoteRecord, TickRecord, UavRecord};
use crate::swarm::{GroupId, GroupSpec, Setpoint, Swarm, SwarmError, UavId, UavState, UavStatus};
use std::collections::BTreeMap;

/// The controller's id of one vehicle: its sysid and its generation, which
/// is bumped each time the vehicle rejoins after a failure, because the
/// swarm never lets a failed UAV id back in. Generation 0 is the sysid
/// itself, so a vehicle that never failed has the same id in the controller
/// as in every log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ControllerId {
    /// The vehicle's MAVLink system id.
    pub sysid: u8,
    /// How many times it rejoined after a failure.
    pub generation: u32,
}

impl ControllerId {
    /// Swarm ids per generation; every sysid is below it, so an id decodes.
    const PER_GENERATION: UavId = 1000;

    /// The id of `sysid` in its `generation`.
    pub fn new(sysid: u8, generation: u32) -> Self {
        Self { sysid, generation }
    }

    /// The swarm's UAV id: `sysid + 1000 x generation`.
    pub fn uav_id(self) -> UavId {
        UavId::from(self.sysid) + Self::PER_GENERATION * self.generation
    }

    /// The vehicle behind a swarm UAV id, or `None` for one no
    /// [`ControllerId`] makes.
    pub fn from_uav_id(id: UavId) -> Option<Self> {
        let sysid = u8::try_from(id % Self::PER_GENERATION).ok()?;
        Some(Self { sysid, generation: id / Self::PER_GENERATION })
    }

    /// The id it rejoins under after a failure.
    pub fn next_generation(self) -> Self {
        Self { sysid: self.sysid, generation: self.generation + 1 }
    }
}

impl std::fmt::Display for ControllerId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.generation == 0 {
            write!(f, "{}", self.sysid)
        } else {
            write!(f, "{} (generation {})", self.sysid, self.generation)
        }
    }
}

/// The sysid behind a swarm UAV id, as logs and the status name it (an id
/// no [`ControllerId`] makes is passed through as it is).
fn sysid_of(id: UavId) -> UavId {
    ControllerId::from_uav_id(id).map_or(id, |c| UavId::from(c.sysid))
}

/// A swarm UAV id as the operator knows it: the sysid, with its generation
/// after a rejoin.
fn uav_text(id: UavId) -> String {
    ControllerId::from_uav_id(id).map_or_else(|| id.to_string(), |c| c.to_string())
}

/// The mission's phase.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Phase {
    /// Waiting for the expected vehicles to be ready (since `since_s`).
    Connecting {
        /// When the wait began.
        since_s: f64,
    },
    /// Connected; waiting for `start` (`--start manual`).
    WaitingStart,
    /// Arming and taking off (since `since_s`).
    TakingOff {
        /// When the launches began.
        since_s: f64,
    },
    /// The swarm flies.
    Flying,
    /// Every group arrived; the end action runs.
    Ending,
    /// The end action is done.
    Done,
    /// Shutting down: hold modes requested (since `since_s`).
    Shutdown {
        /// When shutdown began.
        since_s: f64,
    },
    /// The mission could not go on (not enough vehicles).
    Aborted,
}

impl Phase {
    fn name(&self) -> &'static str {
        match self {
            Phase::Connecting { .. } => "connecting",
            Phase::WaitingStart => "waiting_start",
            Phase::TakingOff { .. } => "taking_off",
            Phase::Flying => "flying",
            Phase::Ending => "ending",
            Phase::Done => "done",
            Phase::Shutdown { .. } => "shutdown",
            Phase::Aborted => "aborted",
        }
    }
}

/// What the commander is doing with one vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Role {
    /// Not flying for us (yet): on the ground, or not connected.
    Idle,
    /// Launch requested; waiting for the vehicle's own height to reach
    /// `alt_m` (`reported`: the link already said the launch is done).
    Launching { alt_m: f64, reported: bool },
    /// Launch scheduled for later (staggered takeoff).
    LaunchAt { t_s: f64, alt_m: f64 },
    /// Airborne, holding, waiting to be given to the swarm.
    Ready,
    /// Flying in the swarm.
    Swarm,
    /// Holding at a point (operator hold, stale telemetry, end hold).
    Hold { pos: Vec3 },
    /// Lost link: failed for the swarm.
    Lost,
    /// Link back; waits for the rejoin policy or an operator's join.
    Recovered,
    /// Someone else took it; never switched back.
    Preempted,
    /// Operator released it: it holds under our setpoints, out of the swarm.
    Released { pos: Vec3 },
    /// Climbing to its staggered RTL altitude, then RTL.
    RtlClimb { pos: Vec3 },
    /// Landing or RTL requested (at or after `t_s`); mode confirmed later.
    Descending { rtl: bool, t_s: f64, sent: bool },
    /// Hold mode requested on shutdown.
    HoldMode { confirmed: Option<bool> },
    /// Down and disarmed.
    Landed,
    /// Failed its pre-flight check: never armed in this mission.
    Refused,
    /// Found armed before we ever launched it (e.g. flying on its own
    /// failsafe after a commander crash, or by a pilot): not ours. Never
    /// armed, launched, switched or held by us; an obstacle while armed.
    Uncontrolled,
    /// Its own estimator reported its horizontal position bad (a GPS loss):
    /// out of the swarm and never steered again (its autopilot's failsafe
    /// has it); an obstacle standing at its last good position while armed.
    EstimateLost,
    /// The operator's kill: out of the swarm, force-disarmed (`sent`: the
    /// command is out), never commanded again; an obstacle until it
    /// reports itself on the ground.
    Killed { sent: bool },
    /// An uncontrolled vehicle the operator told us to take (`join`): we
    /// switch it to GUIDED / OFFBOARD where it is (`asked`: the link was
    /// asked to), never arming or launching it; then it joins `join_group`.
    TakingOver { asked: bool },
}

/// A killed vehicle below this height above home is on the ground (no
/// longer an obstacle in the air), metres.
const KILLED_DOWN_M: f64 = 1.0;

/// A bad position estimate must last this long before the vehicle is taken
/// out (one bad report is not a fault), seconds.
const ESTIMATE_CONFIRM_S: f64 = 1.0;
/// An estimator report older than this says nothing about now, seconds.
const ESTIMATE_REPORT_MAX_AGE_S: f64 = 3.0;

/// A position the vehicle's estimator vouched for, and when it was
/// measured (mission seconds).
#[derive(Debug, Clone, Copy)]
struct GoodFix {
    pos: [f64; 3],
    at_s: f64,
}

#[derive(Debug, Clone)]
struct Vehicle {
    /// Its sysid and controller generation (bumped when it rejoins after a failure).
    id: ControllerId,
    sysid: u8,
    group: u32,
    late: bool,
    role: Role,
    /// Group to (re)join once airborne / fresh.
    join_group: Option<Option<GroupId>>,
    /// Stale telemetry: held, out of the core.
    stale: bool,
    /// Held by the operator (resume flies on).
    operator_hold: bool,
    /// Last state snapshot.
    state: Option<VehicleState>,
    /// Last setpoint sent (mission frame), for the state log.
    last_sp: Option<Setpoint>,
    expected_autopilot: Option<String>,
    /// How far the position estimate runs the last velocity, seconds
    /// (`[safety] stale_telemetry_s`: beyond it the vehicle is held).
    dead_reckon_s: f64,
    /// How hard the estimate brakes after that, m/s^2 (`[controller]
    /// a_max_mps2`).
    brake_mps2: f64,
    /// Why the pre-flight check refused it (with `Role::Refused`).
    refused: Option<String>,
    /// `[signing] setup_on_vehicle`: `Some(false)` once SETUP_SIGNING went
    /// out, `Some(true)` once its frames came signed with our key. A
    /// vehicle with `Some(false)` is not armed.
    signing_confirmed: Option<bool>,
    /// A launch reported done below its altitude was announced once.
    climb_wait_reported: bool,
    /// When its last launch was requested, mission seconds.
    launch_s: f64,
    /// We asked it to launch at least once in this run.
    launched: bool,
    /// Its last position while its estimator reported it good.
    good_fix: Option<GoodFix>,
    /// Since when its estimator has reported its position bad.
    estimate_bad_since: Option<f64>,
}

impl Vehicle {
    /// Its id in the swarm now.
    fn uav(&self) -> UavId {
        self.id.uav_id()
    }
    /// Telemetry age and the reported velocity, as the estimate uses them.
    fn age_and_reported_vel(&self) -> (f64, Vec3) {
        let s = self.state.as_ref();
        let age = s.and_then(|s| s.telemetry_age_s).unwrap_or(0.0).max(0.0);
        let v = s.and_then(|s| s.velocity_mps).map(|p| Vec3::new(p[0], p[1], p[2])).unwrap_or_default();
        (age, v)
    }
    /// Where the vehicle is now, as best we know: the last report run
    /// forward by its velocity for the telemetry's age, up to
    /// `dead_reckon_s`. A frozen report with a live velocity would tell the
    /// others' brake it is moving away from a point it has long left (a
    /// lost datagram or a cut link); planning with the estimate keeps the
    /// separation on what the vehicle most likely does: fly on.
    fn pos(&self) -> Option<Vec3> {
        let p = self.state.as_ref().and_then(|s| s.position_m).map(|p| Vec3::new(p[0], p[1], p[2]))?;
        let (age, v) = self.age_and_reported_vel();
        Some(dead_reckon(p, v, age, self.dead_reckon_s, self.brake_mps2).0)
    }
    /// The velocity of the estimate: the reported one, zero once the
    /// telemetry is older than `dead_reckon_s` (the estimate stops there).
    fn vel(&self) -> Vec3 {
        let (age, v) = self.age_and_reported_vel();
        dead_reckon(Vec3::zeros(), v, age, self.dead_reckon_s, self.brake_mps2).1
    }
    /// Whether it is in the air beside the others, so the controller and
    /// the separation check must see it (ours or not).
    fn occupies_air(&self) -> bool {
        matches!(self.role, Role::Swarm | Role::Hold { .. } | Role::Ready | Role::Released { .. })
            || matches!(self.role, Role::RtlClimb { .. } | Role::Descending { .. } | Role::Recovered)
            || matches!(self.role, Role::TakingOver { .. })
            // A lost vehicle still occupies the air at its last known
            // position: the others keep avoiding it (safety knows no groups).
            || self.role == Role::Lost
            // So does one a pilot took over, until it is seen disarmed on
            // the ground: it gets no setpoints from us, but it is in the air
            // beside its old group (and its estimate stops where its
            // telemetry does, as a lost one's).
            || (self.role == Role::Preempted && self.lifecycle() != Lifecycle::Landed)
            // And one found in the air that is not ours, or whose position
            // estimate failed, while armed.
            || (matches!(self.role, Role::Uncontrolled | Role::EstimateLost)
                && self.state.as_ref().is_some_and(|s| s.armed))
            // A killed one falls: in the air until its height says down.
            || (matches!(self.role, Role::Killed { .. })
                && !self.state.as_ref().and_then(|s| s.height_m).is_some_and(|h| h < KILLED_DOWN_M))
    }
    fn lifecycle(&self) -> Lifecycle {
        self.state.as_ref().map(|s| s.lifecycle).unwrap_or(Lifecycle::Waiting)
    }
    /// Plans the vehicle standing at its last good fix (its estimate
    /// failed and its failsafe stops it): the snapshot's position is
    /// replaced by that fix, with no velocity.
    fn plan_at_good_fix(&mut self, now_s: f64) {
        if let (Some(s), Some(g)) = (self.state.as_mut(), self.good_fix) {
            s.position_m = Some(g.pos);
            s.velocity_mps = Some([0.0; 3]);
            s.telemetry_age_s = Some(now_s - g.at_s);
        }
    }
    /// Under our control and in the air: gets setpoints from us.
    fn controlled_airborne(&self) -> bool {
        matches!(
            self.role,
            Role::Ready | Role::Swarm | Role::Hold { .. } | Role::Released { .. } | Role::RtlClimb { .. }
        ) || matches!(self.role, Role::Descending { sent: false, .. })
    }
}

/// The operator's kill of `v`, due: the force-disarm to its session (tried
/// again next tick when it cannot be sent).
fn send_kill(v: &mut Vehicle, vehicles: &mut dyn Vehicles, now_s: f64, out: &mut TickOutput) {
    match vehicles.kill(v.sysid, now_s) {
        Ok(()) => {
            v.role = Role::Killed { sent: true };
            out.events.push(ev(now_s, K::Killed, Some(v.sysid), "force-disarm sent"));
        }
        Err(e) => out.events.push(ev(now_s, K::Killed, Some(v.sysid), format!("kill not sent: {e}"))),
    }
}

/// The planning estimate of a vehicle last reported at `p` moving at `v`,
/// `age_s` ago: run forward by its velocity up to `horizon_s`, then braking
/// at `brake_mps2` to a stop (position, velocity). One rule for our own
/// vehicles (telemetry age) and for another site's (the age of its state
/// message). Why the brake: a vehicle at the end of ArduCopter's
/// GUID_TIMEOUT (or PX4's COM_OF_LOSS_T) cannot stand at once; planned
/// standing there, an orphaned built-in copter flying 2.4 m/s came 1.3-1.9 m
/// beyond it, and a neighbour passed it at 2.90 m (3 m the limit).
fn dead_reckon(p: Vec3, v: Vec3, age_s: f64, horizon_s: f64, brake_mps2: f64) -> (Vec3, Vec3) {
    if age_s < horizon_s {
        return (p + v * age_s, v);
    }
    let at_horizon = p + v * horizon_s;
    let speed = v.norm();
    if speed <= 0.0 || brake_mps2 <= 0.0 {
        return (at_horizon, Vec3::zeros());
    }
    let dir = v / speed;
    let t = (age_s - horizon_s).min(speed / brake_mps2);
    let moved = speed * t - 0.5 * brake_mps2 * t * t;
    (at_horizon + dir * moved, dir * (speed - brake_mps2 * t).max(0.0))
}

/// Controller ids of other sites' vehicles start here (ours are below
/// 1000 x generation + 256, far under it).
const REMOTE_UAV_BASE: UavId = 1_000_000;

/// Another site of the mission (`[cluster]`), as its state messages say.
#[derive(Debug, Clone)]
struct RemoteSite {
    /// Its number here, in the order sites were first heard (part of its
    /// vehicles' controller ids).
    ix: u32,
    /// Its run (a restarted site's sequence starts again).
    boot_us: u64,
    last_seq: Option<u64>,
    /// When its last message arrived, mission seconds.
    heard_s: f64,
    /// Silent longer than `[safety] stale_telemetry_s`: its vehicles are
    /// obstacles standing where the estimate stopped, out of every core.
    silent: bool,
    /// The sections that differ from ours, while it is refused.
    refused: Option<String>,
    /// Bumped each time it is heard again after a silence: the swarm never
    /// lets a failed UAV id back in.
    generation: u32,
    vehicles: BTreeMap<u8, RemoteVehicle>,
}

/// Another site's vehicle: its owner's last word on it.
#[derive(Debug, Clone)]
struct RemoteVehicle {
    msg: SiteVehicle,
    /// When that word arrived, mission seconds.
    received_s: f64,
}

impl RemoteVehicle {
    /// How much longer than its message's age it may be dead-reckoned: the
    /// owner's horizon less the age the owner already reported.
    fn horizon_s(&self) -> f64 {
        (self.msg.dead_reckon_s - self.msg.telemetry_age_s).max(0.0)
    }
}

impl RemoteSite {
    fn uav(&self, sysid: u8) -> UavId {
        REMOTE_UAV_BASE + self.ix * 100_000 + self.generation.min(99) * 1000 + UavId::from(sysid)
    }
}

/// What one tick produced, for the service to publish and record.
#[derive(Debug, Default)]
pub struct TickOutput {
    /// Events that happened in this tick.
    pub events: Vec<MissionEvent>,
    /// Recorder events (reconfigurations, link loss, ...).
    pub record_events: Vec<Event>,
    /// The state log line (once flying).
    pub record: Option<TickRecord>,
}

/// The mission logic: config, swarm, safety envelope and the per-vehicle roles.
pub struct Mission {
    cfg: MissionConfig,
    envelope: SafetyEnvelope,
    swarm: Swarm,
    separation: SeparationMonitor,
    vehicles: BTreeMap<u8, Vehicle>,
    phase: Phase,
    start_mode: StartMode,
    start_requested: bool,
    frame: Option<NedFrame>,
    /// Mission group id (config) -> controller group id.
    group_map: BTreeMap<u32, GroupId>,
    /// Cruise altitude per config group.
    cruise: BTreeMap<u32, f64>,
    corrections: u64,
    end_started_s: Option<f64>,
    last_t_s: f64,
    ticks: u64,
    /// Overruns reported by the service, shown in the status.
    pub overruns: u64,
    rate_hz: f64,
    missing_reported: bool,
    /// This site's name and mission hash (`[cluster]`).
    site: Option<String>,
    hash: MissionHash,
    /// The other sites, by name.
    sites: BTreeMap<String, RemoteSite>,
    /// Their state messages received since the last tick.
    inbox: Vec<SiteMessage>,
}

/// Taking an uncontrolled vehicle failed (`why`): it stays uncontrolled.
fn take_over_failed(v: &mut Vehicle, why: &str, now_s: f64, out: &mut TickOutput) {
    out.events.push(ev(now_s, K::LaunchFailed, Some(v.sysid), format!("taking control failed: {why}")));
    v.role = Role::Uncontrolled;
    v.join_group = None;
}

/// Starts one vehicle's arm and takeoff to `alt_m` (`joining`: a late or
/// rejoining vehicle): `Launching` and a `launch` event, or a
/// `launch_failed` event and false (the caller decides what the vehicle
/// does instead).
fn launch(
    v: &mut Vehicle,
    vehicles: &mut dyn Vehicles,
    now_s: f64,
    alt_m: f64,
    joining: bool,
    out: &mut TickOutput,
) -> bool {
    match vehicles.launch(v.sysid, now_s, alt_m) {
        Ok(()) => {
            v.climb_wait_reported = false;
            v.launch_s = now_s;
            v.launched = true;
            v.role = Role::Launching { alt_m, reported: false };
            let why = if joining { " to join" } else { "" };
            out.events.push(ev(
                now_s,
                K::Launch,
                Some(v.sysid),
                format!("arming, takeoff to {alt_m} m{why}"),
            ));
            true
        }
        Err(e) => {
            out.events.push(ev(now_s, K::LaunchFailed, Some(v.sysid), e.to_string()));
            false
        }
    }
}

/// A step of setting our signing key on `sysid`: the mission event and its
/// `signing_setup` record in `events.jsonl` (`state`: sent, confirmed,
/// failed; `attempts` so far).
fn signing_event(
    out: &mut TickOutput,
    now_s: f64,
    sysid: u8,
    kind: K,
    detail: String,
    state: &str,
    attempts: u32,
) {
    out.events.push(ev(now_s, kind, Some(sysid), detail));
    out.record_events.push(Event::Other {
        name: "signing_setup".into(),
        data: serde_json::json!({"uav": sysid, "state": state, "attempts": attempts}),
    });
}

/// The pre-flight check of one vehicle on the ground, before it is armed:
/// its position in the mission frame inside the geofence, and its EKF
/// origin within `[safety] max_origin_distance_m` of the mission origin.
/// `Err` is the operator's message: which sysid, where it is (lat, lon, km
/// from the origin) and the likely cause.
fn preflight(
    v: &Vehicle,
    frame: &NedFrame,
    origin_configured: bool,
    envelope: &SafetyEnvelope,
) -> Result<(), String> {
    if v.signing_confirmed == Some(false) {
        // It would fly unsigned, and ArduPilot takes no key once armed.
        return Err(format!(
            "sysid {}: not armed: SETUP_SIGNING went out but its frames never came signed with our key",
            v.sysid
        ));
    }
    let max_m = envelope.config().max_origin_distance_m;
    let o = frame.origin();
    let first = if origin_configured { "" } else { ", the first vehicle's EKF origin" };
    let (Some(pos), Some(ekf)) = (v.pos(), v.state.as_ref().and_then(|s| s.origin)) else {
        return Err(format!("sysid {}: not armed: its position or EKF origin is not known", v.sysid));
    };
    let here = frame.to_geodetic(pos);
    let origin_off_m = o.surface_distance_m(&ekf);
    let origin_ok = origin_off_m <= max_m;
    let in_fence = envelope.inside_fence(pos.xy());
    if origin_ok && in_fence {
        return Ok(());
    }
    let autopilot = v.state.as_ref().and_then(|s| s.autopilot);
    let cause = if origin_ok {
        // The origin is on the field, so the frame is right and the vehicle
        // really stands outside the fence.
        format!(
            "it stands outside the geofence (its EKF origin is {} from the mission origin, so the \
             origin looks right): move it inside, or widen [safety] geofence",
            distance_text(origin_off_m)
        )
    } else {
        format!(
            "its home or EKF origin is wrong (EKF origin {} from the mission origin, more than \
             [safety] max_origin_distance_m = {max_m} m){}",
            distance_text(origin_off_m),
            unit_hint(here, ekf, o, autopilot)
        )
    };
    Err(format!(
        "sysid {}: not armed: at {}, {} from the mission origin ({:.7}, {:.7}{first}): {cause}",
        v.sysid,
        lat_lon_text(here),
        distance_text(o.surface_distance_m(&here)),
        o.lat_deg,
        o.lon_deg,
    ))
}

/// `0.0000047 N 0.0000008 E`.
fn lat_lon_text(g: Geodetic) -> String {
    let ns = if g.lat_deg < 0.0 { 'S' } else { 'N' };
    let ew = if g.lon_deg < 0.0 { 'W' } else { 'E' };
    format!("{:.7} {ns} {:.7} {ew}", g.lat_deg.abs(), g.lon_deg.abs())
}

/// `5335.1 km` or `250 m`.
fn distance_text(m: f64) -> String {
    if m >= 1000.0 {
        format!("{:.1} km", m / 1000.0)
    } else {
        format!("{m:.0} m")
    }
}

/// What a far-away position suggests, when it suggests something: degrees
/// written where degrees x 1e7 are expected (the mission origin's latitude
/// and longitude divided by 1e7: PX4 v1.15 SITL copies `PX4_HOME_LAT/LON`
/// into the integer parameters `SIH_LOC_LAT0/LON0`), or a home never set
/// (0 N 0 E). PX4 is named only for a PX4 vehicle.
fn unit_hint(here: Geodetic, ekf: Geodetic, origin: Geodetic, autopilot: Option<Autopilot>) -> String {
    let px4 = autopilot == Some(Autopilot::Px4);
    // Within a kilometre of the origin's degrees read as degrees x 1e7 (a
    // real PX4 SIH's EKF origin wanders metres from that point; the integer
    // parameter also truncates).
    let divided = Geodetic::new(origin.lat_deg * 1e-7, origin.lon_deg * 1e-7, origin.alt_m);
    let scaled = |g: Geodetic| g.surface_distance_m(&divided) < 1000.0;
    let near_null = |g: Geodetic| g.lat_deg.abs() < 0.01 && g.lon_deg.abs() < 0.01;
    if scaled(here) || scaled(ekf) {
        if px4 {
            " (PX4 SIH_LOC_LAT0/LON0 are deg x 1e7: degrees given there put it near 0 N 0 E)".into()
        } else {
            " (its latitude and longitude are the mission origin's divided by 1e7: degrees given where \
             degrees x 1e7 are expected)"
                .into()
        }
    } else if near_null(here) || near_null(ekf) {
        if px4 {
            " (near 0 N 0 E: a home never set, or PX4 SIH_LOC_LAT0/LON0 given in degrees; they are deg x 1e7)"
                .into()
        } else {
            " (near 0 N 0 E: a home never set, or given in the wrong unit)".into()
        }
    } else {
        String::new()
    }
}

/// Marks a vehicle refused by the pre-flight check: never armed in this
/// mission, named in the events, the run log and the status.
fn refuse(v: &mut Vehicle, why: String, now_s: f64, out: &mut TickOutput) {
    v.role = Role::Refused;
    v.join_group = None;
    out.record_events.push(Event::Other {
        name: "preflight_refused".into(),
        data: serde_json::json!({"uav": v.sysid, "reason": why}),
    });
    out.events.push(ev(now_s, K::PreflightRefused, Some(v.sysid), why.clone()));
    v.refused = Some(why);
}

/// Horizontal speed under which a vehicle holding at the end of a mission
/// counts as settled.
const SETTLED_MPS: f64 = 0.3;

/// The longest the end of a mission waits for its holding vehicles to
/// settle (a real PX4 overshoots a stop by about 1.2 m and is back within
/// a few seconds; a vehicle that never settles must not keep the mission open).
const END_SETTLE_MAX_S: f64 = 10.0;

/// ArduCopter's GUID_TIMEOUT default: how long it flies on a position +
/// velocity target (running it forward by its velocity) when no new one
/// comes, before it brakes.
const ARDUPILOT_GUID_TIMEOUT_S: f64 = 3.0;

/// How long a vehicle's estimate is run forward from its last report. An
/// ArduCopter behind a cut link keeps flying its last target for
/// GUID_TIMEOUT, so its neighbours must plan it moving that long (planned
/// standing after `stale_telemetry_s`, a neighbour's brake closed on it:
/// 2.87 m against 3 m in a link-cut demo); PX4 holds `COM_OF_LOSS_T` (1 s)
/// after its setpoints stop. An unnamed autopilot is planned as the longer.
fn dead_reckon_s(autopilot: Option<&str>, stale_telemetry_s: f64) -> f64 {
    match autopilot {
        Some("px4") => stale_telemetry_s,
        _ => stale_telemetry_s.max(ARDUPILOT_GUID_TIMEOUT_S),
    }
}

fn ev(t_s: f64, kind: K, uav: Option<u8>, detail: impl Into<String>) -> MissionEvent {
    MissionEvent { t_s, kind, uav: uav.map(u32::from), detail: detail.into() }
}

fn lifecycle_name(l: Lifecycle) -> &'static str {
    match l {
        Lifecycle::Waiting => "waiting",
        Lifecycle::Discovered => "discovered",
        Lifecycle::Configured => "configured",
        Lifecycle::Ready => "ready",
        Lifecycle::Armed => "armed",
        Lifecycle::Airborne => "airborne",
        Lifecycle::InSwarm => "in_swarm",
        Lifecycle::Holding => "holding",
        Lifecycle::Landing => "landing",
        Lifecycle::Landed => "landed",
        Lifecycle::Lost => "lost",
        Lifecycle::Recovered => "recovered",
        Lifecycle::Preempted => "preempted",
    }
}

fn swarm_err(e: SwarmError) -> CommandError {
    match e {
        SwarmError::UnknownUav(u) => CommandError::unknown(format!("unknown UAV {}", uav_text(u))),
        SwarmError::UavFailed(u) => CommandError::conflict(format!("UAV {} is lost (failed)", uav_text(u))),
        SwarmError::UnknownGroup(g) => CommandError::unknown(format!("unknown group {g}")),
        SwarmError::Invalid(m) => CommandError::bad(m),
    }
}

impl Mission {
    /// A mission for `cfg`, flying in `swarm` (built from the config's world
    /// and controller parameters).
    pub fn new(cfg: MissionConfig, swarm: Swarm, start_mode: StartMode, now_s: f64) -> Self {
        let envelope = SafetyEnvelope::new(cfg.safety.clone());
        let separation = SeparationMonitor::new(cfg.safety.min_separation_m);
        let vehicles = cfg
            .vehicles
            .iter()
            .map(|v| {
                (
                    v.sysid,
                    Vehicle {
                        id: ControllerId::new(v.sysid, 0),
                        sysid: v.sysid,
                        group: v.group,
                        late: v.late,
                        role: Role::Idle,
                        join_group: None,
                        stale: false,
                        operator_hold: false,
                        state: None,
                        last_sp: None,
                        expected_autopilot: v.autopilot.clone(),
                        dead_reckon_s: dead_reckon_s(v.autopilot.as_deref(), cfg.safety.stale_telemetry_s),
                        brake_mps2: cfg.controller.a_max_mps2,
                        refused: None,
                        signing_confirmed: None,
                        climb_wait_reported: false,
                        launch_s: 0.0,
                        launched: false,
                        good_fix: None,
                        estimate_bad_since: None,
                    },
                )
            })
            .collect();
        let cruise = cfg.groups.iter().map(|g| (g.id, g.cruise_alt_m)).collect();
        let rate_hz = cfg.mission.rate_hz;
        let frame = cfg.mission.origin.map(|o| NedFrame::new(o.geodetic()));
        let site = cfg.site().map(str::to_string);
        let hash = if site.is_some() { cfg.mission_hash() } else { Vec::new() };
        Self {
            cfg,
            envelope,
            swarm,
            separation,
            vehicles,
            phase: Phase::Connecting { since_s: now_s },
            start_mode,
            start_requested: false,
            frame,
            group_map: BTreeMap::new(),
            cruise,
            corrections: 0,
            end_started_s: None,
            last_t_s: now_s,
            ticks: 0,
            overruns: 0,
            rate_hz,
            missing_reported: false,
            site,
            hash,
            sites: BTreeMap::new(),
            inbox: Vec::new(),
        }
    }

    /// Other sites' state messages, applied at the next tick.
    pub fn receive_sites(&mut self, messages: impl IntoIterator<Item = SiteMessage>) {
        self.inbox.extend(messages);
    }

    /// This site's state message body: every vehicle we own with a
    /// position, as we plan it now.
    pub fn site_vehicles(&self) -> Vec<SiteVehicle> {
        let config_group: BTreeMap<GroupId, u32> = self.group_map.iter().map(|(c, g)| (*g, *c)).collect();
        self.vehicles
            .values()
            .filter_map(|v| {
                let p = v.pos()?;
                let vel = v.vel();
                let group = self.swarm.group_of(v.uav()).and_then(|g| config_group.get(&g).copied());
                Some(SiteVehicle {
                    sysid: v.sysid,
                    group,
                    state: self.state_name(v),
                    in_core: v.role == Role::Swarm && group.is_some(),
                    in_formation: v.role == Role::Swarm && self.swarm.in_formation(v.uav()),
                    airborne: v.occupies_air(),
                    pos: [p.x, p.y, p.z],
                    vel: [vel.x, vel.y, vel.z],
                    telemetry_age_s: v.state.as_ref().and_then(|s| s.telemetry_age_s).unwrap_or(0.0),
                    dead_reckon_s: v.dead_reckon_s,
                })
            })
            .collect()
    }

    /// Whether `site` is another site of this mission that is heard now:
    /// `Err` says why a command for it cannot be forwarded.
    pub fn site_reachable(&self, site: &str) -> Result<(), CommandError> {
        match self.sites.get(site) {
            None => Err(CommandError::unknown(format!(
                "no site {site} in this mission (sites heard: {})",
                if self.sites.is_empty() {
                    "none".to_string()
                } else {
                    self.sites.keys().cloned().collect::<Vec<_>>().join(", ")
                }
            ))),
            Some(s) if s.refused.is_some() => Err(CommandError::conflict(format!(
                "site {site} flies a different mission ({}): refused",
                s.refused.as_deref().unwrap_or_default()
            ))),
            Some(s) if s.silent => Err(CommandError {
                status: 503,
                message: format!(
                    "site {site} is silent (no state for {:.1} s): its commander is gone",
                    self.last_t_s - s.heard_s
                ),
            }),
            Some(_) => Ok(()),
        }
    }

    /// How an id the controller uses is named in events and logs: the
    /// sysid (with its generation after a rejoin) for ours, `site/sysid`
    /// for another site's.
    fn uav_name(&self, id: UavId) -> String {
        if id >= REMOTE_UAV_BASE {
            for (name, s) in &self.sites {
                if let Some(v) = s.vehicles.values().find(|v| s.uav(v.msg.sysid) == id) {
                    return format!("{name}/{}", v.msg.sysid);
                }
            }
        }
        uav_text(id)
    }

    /// Applies the other sites' messages: refuses a site whose mission
    /// differs, drops reordered messages, declares a site silent after
    /// `[safety] stale_telemetry_s` (its vehicles fail out of every core and
    /// stay obstacles), and keeps each remote vehicle's group membership as
    /// its owner says (in formation: a member of its group's core here too).
    fn update_sites(&mut self, now_s: f64, out: &mut TickOutput) {
        for m in std::mem::take(&mut self.inbox) {
            self.receive_site(m, now_s, out);
        }
        let stale = self.cfg.safety.stale_telemetry_s;
        for (name, site) in self.sites.iter_mut() {
            if site.refused.is_some() {
                continue;
            }
            if !site.silent && now_s - site.heard_s > stale {
                site.silent = true;
                let names: Vec<String> = site.vehicles.keys().map(|s| format!("{name}/{s}")).collect();
                for sysid in site.vehicles.keys() {
                    let _ = self.swarm.fail(site.uav(*sysid));
                }
                out.events.push(ev(
                    now_s,
                    K::SiteSilent,
                    None,
                    format!(
                        "site {name} silent for {:.1} s: {} are obstacles where they were last seen, out of every core",
                        now_s - site.heard_s,
                        if names.is_empty() { "no vehicles".into() } else { names.join(", ") }
                    ),
                ));
            }
            if site.silent {
                continue;
            }
            for (sysid, rv) in &site.vehicles {
                let uav = site.uav(*sysid);
                let want =
                    rv.msg.group.filter(|_| rv.msg.in_core).and_then(|g| self.group_map.get(&g)).copied();
                let have = self.swarm.group_of(uav);
                if want != have {
                    self.swarm.set_remote(uav, true);
                    match want {
                        Some(g) => {
                            if let Err(e) = self.swarm.join(uav, Some(g)) {
                                tracing::debug!(site = %name, sysid, error = %e, "remote vehicle not joined");
                            }
                        }
                        None => {
                            let _ = self.swarm.release(uav);
                        }
                    }
                }
                // In the core as its owner counts it: one core on every site.
                self.swarm.set_remote_formation(uav, rv.msg.in_formation);
            }
        }
    }

    /// One message from another site (see [`Mission::update_sites`]).
    fn receive_site(&mut self, m: SiteMessage, now_s: f64, out: &mut TickOutput) {
        if self.site.as_deref() == Some(m.site.as_str()) {
            return;
        }
        let differ: Vec<&str> = self
            .hash
            .iter()
            .filter(|(k, h)| m.hash.iter().find(|(k2, _)| k2 == k).map(|(_, h2)| h2) != Some(h))
            .map(|(k, _)| k.as_str())
            .collect();
        let n = self.sites.len() as u32;
        let site = self.sites.entry(m.site.clone()).or_insert_with(|| RemoteSite {
            ix: n,
            boot_us: 0,
            last_seq: None,
            heard_s: now_s,
            silent: false,
            refused: None,
            generation: 0,
            vehicles: BTreeMap::new(),
        });
        if !differ.is_empty() {
            let text = differ.join(", ");
            if site.refused.as_deref() != Some(text.as_str()) {
                out.events.push(ev(
                    now_s,
                    K::SiteRefused,
                    None,
                    format!("site {} flies a different mission: its {text} differ from ours: refused (its states are ignored)", m.site),
                ));
                site.refused = Some(text.clone());
                let strict = self.cfg.cluster.as_ref().is_some_and(|c| c.strict);
                if strict && matches!(self.phase, Phase::Connecting { .. } | Phase::WaitingStart) {
                    out.events.push(ev(
                        now_s,
                        K::Aborted,
                        None,
                        format!(
                            "[cluster] strict: site {} flies a different mission ({text} differ)",
                            m.site
                        ),
                    ));
                    self.phase = Phase::Aborted;
                }
            }
            return;
        }
        let first = site.boot_us == 0 || site.refused.is_some();
        site.refused = None;
        if m.boot_us != site.boot_us {
            site.boot_us = m.boot_us;
            site.last_seq = None;
        } else if site.last_seq.is_some_and(|s| m.seq <= s) {
            return;
        }
        site.last_seq = Some(m.seq);
        if site.silent {
            site.silent = false;
            site.generation += 1;
            out.events.push(ev(now_s, K::SiteJoined, None, format!("site {} heard again", m.site)));
        } else if first {
            let names: Vec<String> = m.vehicles.iter().map(|v| format!("{}/{}", m.site, v.sysid)).collect();
            out.events.push(ev(
                now_s,
                K::SiteJoined,
                None,
                format!(
                    "site {} joined with {}",
                    m.site,
                    if names.is_empty() { "no vehicles yet".into() } else { names.join(", ") }
                ),
            ));
        }
        site.heard_s = now_s;
        for v in m.vehicles {
            site.vehicles.insert(v.sysid, RemoteVehicle { msg: v, received_s: now_s });
        }
    }

    /// Other sites' vehicles in the air, as the controller plans them now:
    /// their owner's estimate run forward for the message's age, up to the
    /// owner's dead-reckoning horizon counted from its last report, then
    /// standing (the rule our own vehicles obey).
    fn remote_states(&self, now_s: f64) -> Vec<UavState> {
        let mut out = Vec::new();
        for s in self.sites.values().filter(|s| s.refused.is_none()) {
            for (sysid, rv) in &s.vehicles {
                if !rv.msg.airborne {
                    continue;
                }
                let p = Vec3::new(rv.msg.pos[0], rv.msg.pos[1], rv.msg.pos[2]);
                let v = Vec3::new(rv.msg.vel[0], rv.msg.vel[1], rv.msg.vel[2]);
                let horizon = rv.horizon_s();
                let age_s = (now_s - rv.received_s).max(0.0);
                let (pos, vel) = dead_reckon(p, v, age_s, horizon, self.cfg.controller.a_max_mps2);
                out.push(UavState { id: s.uav(*sysid), pos, vel });
            }
        }
        out
    }

    /// The phase now.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The controller (for its world and snapshot).
    pub fn swarm(&self) -> &Swarm {
        &self.swarm
    }

    /// The separation monitor (every breach so far).
    pub fn separation(&self) -> &SeparationMonitor {
        &self.separation
    }

    /// The mission frame, once known.
    pub fn frame(&self) -> Option<NedFrame> {
        self.frame
    }

    /// True when the service may stop: the end action is done and the
    /// config asks to exit, the mission aborted, or shutdown is complete.
    pub fn finished(&self) -> bool {
        match self.phase {
            Phase::Done => self.cfg.mission.exit_when_done,
            Phase::Aborted => true,
            Phase::Shutdown { .. } => self.shutdown_complete(),
            _ => false,
        }
    }

    fn shutdown_complete(&self) -> bool {
        self.vehicles.values().all(|v| !matches!(v.role, Role::HoldMode { confirmed: None }))
    }

    /// Per-vehicle result of the shutdown hold: (sysid, confirmed, detail).
    pub fn shutdown_report(&self) -> Vec<(u8, bool, String)> {
        self.vehicles
            .values()
            .filter_map(|v| match v.role {
                Role::HoldMode { confirmed } => Some((
                    v.sysid,
                    confirmed == Some(true),
                    match confirmed {
                        Some(true) => "hold mode confirmed".to_string(),
                        Some(false) => "hold mode NOT confirmed".to_string(),
                        None => "hold mode requested, no confirmation yet".to_string(),
                    },
                )),
                _ => None,
            })
            .collect()
    }

    /// Starts the shutdown: every vehicle we control in the air is put in its
    /// hold mode (ArduPilot LOITER, PX4 AUTO.LOITER).
    pub fn begin_shutdown(&mut self, vehicles: &mut dyn Vehicles, now_s: f64) -> Vec<MissionEvent> {
        let mut out =
            vec![ev(now_s, K::Phase, None, "shutdown: putting every controlled vehicle in its hold mode")];
        if matches!(self.phase, Phase::Shutdown { .. }) {
            return out;
        }
        self.phase = Phase::Shutdown { since_s: now_s };
        for v in self.vehicles.values_mut() {
            // Vehicles already landing (LAND / RTL, the autopilot's own
            // descent) are left to it; everything else we fly is held, and so
            // is one we launched whose link came back (held out of the swarm
            // by the rejoin policy, it is still ours: leaving it armed on its
            // last setpoint left a real PX4 lost during its takeoff sinking in
            // POSCTL after the commander exited).
            let airborne = v.controlled_airborne()
                || matches!(v.role, Role::Launching { .. })
                || (v.role == Role::Recovered && v.launched);
            let flying_state = v.state.as_ref().is_some_and(|s| s.armed);
            if airborne && flying_state {
                match vehicles.hold_mode(v.sysid, now_s) {
                    Ok(()) => v.role = Role::HoldMode { confirmed: None },
                    Err(e) => {
                        out.push(ev(now_s, K::HoldFailed, Some(v.sysid), e.to_string()));
                        v.role = Role::HoldMode { confirmed: Some(false) };
                    }
                }
            }
        }
        out
    }

    /// Gives up waiting for shutdown confirmations (time limit reached).
    pub fn shutdown_timeout(&mut self) {
        for v in self.vehicles.values_mut() {
            if v.role == (Role::HoldMode { confirmed: None }) {
                v.role = Role::HoldMode { confirmed: Some(false) };
            }
        }
    }

    /// One control tick at mission time `now_s`.
    pub fn tick(
        &mut self,
        vehicles: &mut dyn Vehicles,
        commands: Vec<CommandRequest>,
        now_s: f64,
    ) -> TickOutput {
        let mut out = TickOutput::default();
        self.ticks += 1;
        self.last_t_s = now_s;
        vehicles.poll(now_s);
        for (sysid, e) in vehicles.drain_events() {
            self.on_session_event(sysid, e, now_s, &mut out);
        }
        for v in self.vehicles.values_mut() {
            v.state = vehicles.state(v.sysid, now_s);
        }
        self.check_uncontrolled(now_s, &mut out);
        self.check_estimates(now_s, &mut out);
        self.check_climbs(vehicles, now_s, &mut out);
        self.check_freshness(now_s, &mut out);
        self.update_sites(now_s, &mut out);
        for req in commands {
            let r = self.apply_command(&req.command, now_s, &mut out);
            match &r {
                Ok(_) => out.events.push(ev(now_s, K::Command, None, format!("{:?}", req.command))),
                Err(e) => {
                    out.events.push(ev(now_s, K::CommandRefused, None, format!("{:?}: {e}", req.command)))
                }
            }
            let _ = req.reply.send(r);
        }
        self.take_over(vehicles, now_s, &mut out);
        self.advance_phase(vehicles, now_s, &mut out);
        self.fly(vehicles, now_s, &mut out);
        out
    }

    /// Asks the link to take each vehicle the operator told us to take
    /// (see [`Role::TakingOver`]); a refusal leaves it uncontrolled.
    fn take_over(&mut self, vehicles: &mut dyn Vehicles, now_s: f64, out: &mut TickOutput) {
        for v in self.vehicles.values_mut() {
            if v.role != (Role::TakingOver { asked: false }) {
                continue;
            }
            match vehicles.take_control(v.sysid, now_s) {
                Ok(()) => v.role = Role::TakingOver { asked: true },
                Err(e) => take_over_failed(v, &e.to_string(), now_s, out),
            }
        }
    }

    fn on_session_event(&mut self, sysid: u8, e: SessionEvent, now_s: f64, out: &mut TickOutput) {
        let Some(v) = self.vehicles.get_mut(&sysid) else { return };
        match e {
            SessionEvent::Discovered { autopilot } => {
                let name = autopilot_name(Some(autopilot));
                if let Some(want) = &v.expected_autopilot {
                    if want != name {
                        tracing::warn!(sysid, expected = %want, got = name, "autopilot differs from the config");
                    }
                }
                out.events.push(ev(now_s, K::Discovered, Some(sysid), name));
            }
            SessionEvent::Lost => {
                let was = v.role;
                out.events.push(ev(
                    now_s,
                    K::Lost,
                    Some(sysid),
                    "link lost (no valid frame within the link timeout)",
                ));
                out.record_events.push(Event::LinkLost { uav: sysid.into() });
                // A lost link is a failure for the swarm, whatever the vehicle
                // was doing (the controller refuses ids it never knew).
                if self.swarm.fail(v.uav()).is_ok() {
                    out.record_events.push(Event::Fail { uav: sysid.into() });
                }
                // One whose estimate failed stays planned at its last good fix.
                if !matches!(
                    was,
                    Role::Idle | Role::Landed | Role::Preempted | Role::EstimateLost | Role::Killed { .. }
                ) {
                    v.role = Role::Lost;
                }
                // A failure ends any pending (re)join, e.g. from stale telemetry
                // just before: only the rejoin policy or an operator brings it back.
                v.join_group = None;
                v.stale = false;
                if matches!(was, Role::HoldMode { confirmed: None }) {
                    v.role = Role::HoldMode { confirmed: Some(false) };
                }
            }
            SessionEvent::Recovered => {
                out.events.push(ev(now_s, K::Recovered, Some(sysid), "heartbeat back"));
                out.record_events.push(Event::LinkRecovered { uav: sysid.into() });
                if v.role == Role::Lost {
                    v.role = Role::Recovered;
                    if self.cfg.safety.rejoin == super::safety::RejoinPolicy::Auto
                        && matches!(self.phase, Phase::Flying | Phase::Ending | Phase::Done)
                    {
                        v.join_group = Some(None);
                    }
                }
            }
            SessionEvent::Preempted { mode } => {
                out.events.push(ev(
                    now_s,
                    K::Preempted,
                    Some(sysid),
                    format!("mode changed to {mode} by someone else"),
                ));
                out.record_events.push(Event::Preempted { uav: sysid.into(), mode });
                let _ = self.swarm.release(v.uav());
                // Its autopilot's failsafe on the estimate we already took it
                // out for (LAND, ALT_HOLD): it stays planned at its good fix.
                if !matches!(v.role, Role::EstimateLost | Role::Killed { .. }) {
                    v.role = Role::Preempted;
                }
                v.join_group = None;
            }
            SessionEvent::OperationFinished { op, result } => match (op, &result, v.role) {
                (Operation::Launch, Ok(()), Role::TakingOver { .. }) => {
                    let h = v.state.as_ref().and_then(|s| s.height_m).unwrap_or(f64::NAN);
                    out.events.push(ev(
                        now_s,
                        K::Airborne,
                        Some(sysid),
                        format!(
                            "taken under control where it is, at {h:.1} m (never armed or launched by us)"
                        ),
                    ));
                    out.record_events.push(Event::Other {
                        name: "taken_over".into(),
                        data: serde_json::json!({"uav": sysid, "height_m": h}),
                    });
                    v.role = Role::Ready;
                }
                (Operation::Launch, Err(e), Role::TakingOver { .. }) => {
                    take_over_failed(v, &e.to_string(), now_s, out)
                }
                (Operation::Launch, Ok(()), Role::Launching { alt_m, .. }) => {
                    // The vehicle's own height decides, here or in a later tick
                    // (`check_climbs`): a launch the link calls done while the
                    // vehicle sits near the ground is not a takeoff.
                    v.role = Role::Launching { alt_m, reported: true };
                }
                (Operation::Launch, Err(e), Role::Launching { .. }) => {
                    out.events.push(ev(now_s, K::LaunchFailed, Some(sysid), e.to_string()));
                    v.role = Role::Idle;
                    v.join_group = None;
                }
                (Operation::Hold, r, Role::HoldMode { .. }) => {
                    let ok = r.is_ok();
                    out.events.push(ev(
                        now_s,
                        if ok { K::HoldConfirmed } else { K::HoldFailed },
                        Some(sysid),
                        r.as_ref()
                            .err()
                            .map_or_else(|| "hold mode confirmed by heartbeat".into(), ToString::to_string),
                    ));
                    out.record_events.push(Event::Other {
                        name: "hold_mode".into(),
                        data: serde_json::json!({"uav": sysid, "confirmed": ok}),
                    });
                    v.role = Role::HoldMode { confirmed: Some(ok) };
                }
                (Operation::Land | Operation::Rtl, Err(e), _) => {
                    out.events.push(ev(now_s, K::DescendFailed, Some(sysid), e.to_string()));
                }
                (Operation::Disarm, r, Role::Killed { .. }) => {
                    let detail = match r {
                        Ok(()) => "disarmed: motors stopped".to_string(),
                        Err(e) => format!("force-disarm not confirmed ({e}): sending it again"),
                    };
                    if r.is_err() {
                        v.role = Role::Killed { sent: false };
                    }
                    out.events.push(ev(now_s, K::Killed, Some(sysid), detail));
                }
                _ => {}
            },
            SessionEvent::StatusText { severity, text } if severity <= 4 => {
                out.events.push(ev(now_s, K::Statustext, Some(sysid), text));
            }
            SessionEvent::SigningSetupSent { attempt } => {
                v.signing_confirmed = Some(false);
                let detail =
                    format!("SETUP_SIGNING sent to sysid {sysid} (attempt {attempt}; the key in clear)");
                signing_event(out, now_s, sysid, K::Signing, detail, "sent", attempt);
            }
            SessionEvent::SigningConfirmed { attempts } => {
                v.signing_confirmed = Some(true);
                let detail =
                    format!("sysid {sysid} signs its frames with our key ({attempts} SETUP_SIGNING sent)");
                signing_event(out, now_s, sysid, K::Signing, detail, "confirmed", attempts);
            }
            SessionEvent::SigningSetupFailed { attempts } => {
                let detail =
                    format!("sysid {sysid} never signed with our key after {attempts} SETUP_SIGNING");
                signing_event(out, now_s, sysid, K::SigningFailed, detail, "failed", attempts);
            }
            SessionEvent::Lifecycle { to: Lifecycle::Landed, .. } => {
                if matches!(v.role, Role::Descending { .. }) {
                    v.role = Role::Landed;
                    out.events.push(ev(now_s, K::Landed, Some(sysid), "landed and disarmed"));
                }
            }
            _ => {}
        }
    }

    /// A vehicle found armed that we never launched (a restarted commander
    /// finding the fleet in the air on its failsafes, or a pilot's) is not
    /// ours: it is reported once, with its mode and height, and never armed,
    /// launched, switched or held by us in this run (the operator lands it
    /// or flies it by hand). Its neighbours avoid it while it is armed.
    fn check_uncontrolled(&mut self, now_s: f64, out: &mut TickOutput) {
        for v in self.vehicles.values_mut() {
            let Some(s) = v.state.as_ref() else { continue };
            if v.role != Role::Idle || v.launched || !s.armed || v.lifecycle() == Lifecycle::Lost {
                continue;
            }
            let height = s.height_m.map_or("an unknown height".to_string(), |h| format!("{h:.1} m"));
            let why = format!(
                "airborne, not under our control: armed in {} at {height} before we launched it; \
                 never armed, launched or switched by us",
                if s.mode.is_empty() { "an unknown mode" } else { s.mode.as_str() }
            );
            out.events.push(ev(now_s, K::Uncontrolled, Some(v.sysid), why));
            out.record_events.push(Event::Other {
                name: "uncontrolled".into(),
                data: serde_json::json!({"uav": v.sysid, "mode": s.mode, "height_m": s.height_m}),
            });
            v.role = Role::Uncontrolled;
            v.join_group = None;
        }
    }

    /// A vehicle in the air beside the swarm whose own estimator reports its
    /// horizontal position bad for [`ESTIMATE_CONFIRM_S`] (a GPS loss: its
    /// positions still come, dead reckoned, and drift) leaves the swarm with
    /// an `estimate_lost` event and is never steered again: its autopilot's
    /// failsafe has it. Its neighbours avoid it standing at its last good
    /// position while it is armed: not run forward by its velocity then, as
    /// for a silent link, because its failsafe stops it (LAND, ALT_HOLD);
    /// dead reckoning 3 s at 2.5 m/s planned a built-in vehicle 7 m from
    /// where it stopped, and a neighbour came 1.5 m from it. A preempted vehicle (its autopilot may switch mode on the
    /// same fault first) is marked too, so it is planned the same way.
    fn check_estimates(&mut self, now_s: f64, out: &mut TickOutput) {
        for v in self.vehicles.values_mut() {
            if v.role == Role::EstimateLost {
                v.plan_at_good_fix(now_s);
                continue;
            }
            let Some(s) = v.state.as_ref() else { continue };
            let report = s.estimate.filter(|e| now_s - e.at_s <= ESTIMATE_REPORT_MAX_AGE_S);
            let Some(why) = report.and_then(|e| e.why_bad()) else {
                v.estimate_bad_since = None;
                if let (Some(pos), Some(age)) = (s.position_m, s.telemetry_age_s) {
                    v.good_fix = Some(GoodFix { pos, at_s: now_s - age });
                }
                continue;
            };
            let since = *v.estimate_bad_since.get_or_insert(now_s);
            let watched = matches!(
                v.role,
                Role::Swarm
                    | Role::Ready
                    | Role::Hold { .. }
                    | Role::Released { .. }
                    | Role::RtlClimb { .. }
                    | Role::Preempted
            );
            if !watched || now_s - since < ESTIMATE_CONFIRM_S {
                continue;
            }
            let _ = self.swarm.release(v.uav());
            let mode = s.mode.clone();
            out.events.push(ev(
                now_s,
                K::EstimateLost,
                Some(v.sysid),
                format!(
                    "position estimate bad for {:.1} s: {why}; out of the swarm, no longer steered (in {mode}), avoided at its last good position",
                    now_s - since
                ),
            ));
            out.record_events.push(Event::Other {
                name: "estimate_lost".into(),
                data: serde_json::json!({"uav": v.sysid, "why": why, "mode": mode, "bad_for_s": now_s - since}),
            });
            v.role = Role::EstimateLost;
            v.join_group = None;
            v.operator_hold = false;
            v.plan_at_good_fix(now_s);
        }
    }

    /// "Took off" for each launch the link called done once the vehicle's
    /// own height (its telemetry, above where it armed) is near the
    /// altitude asked for. One that has not got there `takeoff_timeout_s`
    /// after its launch is landed: armed near the ground under nobody's
    /// setpoints is the worst place for it.
    fn check_climbs(&mut self, vehicles: &mut dyn Vehicles, now_s: f64, out: &mut TickOutput) {
        let timeout_s = self.cfg.mission.takeoff_timeout_s;
        for v in self.vehicles.values_mut() {
            let Role::Launching { alt_m, reported: true } = v.role else { continue };
            let h = v.state.as_ref().and_then(|s| s.height_m);
            if h.is_some_and(|h| crate::link::session::reached_takeoff_altitude(h, alt_m)) {
                let h = h.unwrap_or(alt_m);
                out.events.push(ev(
                    now_s,
                    K::Airborne,
                    Some(v.sysid),
                    format!("took off: {h:.1} m of {alt_m} m"),
                ));
                v.role = Role::Ready;
            } else if now_s - v.launch_s > timeout_s {
                let h = h.map_or("an unknown height".to_string(), |h| format!("{h:.1} m"));
                out.events.push(ev(
                    now_s,
                    K::LaunchFailed,
                    Some(v.sysid),
                    format!("still at {h} of {alt_m} m {timeout_s:.0} s after its launch: landing it"),
                ));
                match vehicles.land(v.sysid, now_s) {
                    Ok(()) => v.role = Role::Descending { rtl: false, t_s: now_s, sent: true },
                    Err(e) => {
                        out.events.push(ev(now_s, K::DescendFailed, Some(v.sysid), e.to_string()));
                        v.role = Role::Descending { rtl: false, t_s: now_s, sent: false };
                    }
                }
            } else if let (Some(h), false) = (h, v.climb_wait_reported) {
                v.climb_wait_reported = true;
                tracing::info!(
                    sysid = v.sysid,
                    height_m = h,
                    alt_m,
                    "launch reported done below its altitude"
                );
                out.events.push(ev(
                    now_s,
                    K::Climbing,
                    Some(v.sysid),
                    format!("launch reported done at {h:.1} m of {alt_m} m: waiting for its height"),
                ));
            }
        }
    }

    /// Stale telemetry: hold and out of the core until fresh again.
    fn check_freshness(&mut self, now_s: f64, out: &mut TickOutput) {
        let limit = self.cfg.safety.stale_telemetry_s;
        for v in self.vehicles.values_mut() {
            let age = v.state.as_ref().and_then(|s| s.telemetry_age_s).unwrap_or(f64::INFINITY);
            let lost = v.lifecycle() == Lifecycle::Lost;
            if !v.stale && v.role == Role::Swarm && age > limit && !lost {
                v.stale = true;
                let group = self.swarm.group_of(v.uav());
                let _ = self.swarm.release(v.uav());
                v.join_group = Some(group);
                let pos = v.pos().unwrap_or_default();
                v.role = Role::Hold { pos };
                out.record_events.push(Event::Other {
                    name: "stale".into(),
                    data: serde_json::json!({"uav": v.sysid, "telemetry_age_s": age}),
                });
                out.events.push(ev(
                    now_s,
                    K::Stale,
                    Some(v.sysid),
                    format!("telemetry {age:.1} s old: holding, out of the core"),
                ));
            } else if v.stale && age <= limit {
                v.stale = false;
                out.events.push(ev(now_s, K::Fresh, Some(v.sysid), "telemetry fresh again"));
                out.record_events
                    .push(Event::Other { name: "fresh".into(), data: serde_json::json!({"uav": v.sysid}) });
                if matches!(v.role, Role::Hold { .. }) && !v.operator_hold {
                    v.role = Role::Ready;
                }
            }
        }
    }

    /// Moves the mission on from its phase, then admits late and rejoining
    /// vehicles once it flies.
    fn advance_phase(&mut self, vehicles: &mut dyn Vehicles, now_s: f64, out: &mut TickOutput) {
        match self.phase {
            Phase::Connecting { since_s } => self.advance_connecting(since_s, vehicles, now_s, out),
            Phase::WaitingStart => self.advance_waiting_start(now_s, out),
            Phase::TakingOff { since_s } => self.advance_taking_off(since_s, now_s, out),
            Phase::Flying => self.advance_flying(now_s, out),
            Phase::Ending => self.advance_ending(now_s, out),
            Phase::Done | Phase::Aborted | Phase::Shutdown { .. } => {}
        }
        if matches!(self.phase, Phase::Flying | Phase::Ending | Phase::Done) {
            self.launch_joining(vehicles, now_s, out);
            self.hand_joins_to_swarm(now_s, out);
        }
    }

    /// Connecting: on with every expected vehicle ready (or a quorum at the
    /// timeout) once the mission frame is known; aborted below the quorum;
    /// the missing ones named halfway.
    fn advance_connecting(
        &mut self,
        since_s: f64,
        vehicles: &mut dyn Vehicles,
        now_s: f64,
        out: &mut TickOutput,
    ) {
        // Ready: on the ground, or taken over in the air by the operator's
        // join; one found in the air that is not ours is not expected.
        let ready: Vec<u8> = self
            .vehicles
            .values()
            .filter(|v| !v.late && (matches!(v.lifecycle(), Lifecycle::Ready) || v.role == Role::Ready))
            .map(|v| v.sysid)
            .collect();
        let expected = self.expected();
        let timed_out = now_s - since_s >= self.cfg.mission.connect_timeout_s;
        let quorum = self.cfg.quorum();
        if (expected > 0 && ready.len() == expected) || (timed_out && ready.len() >= quorum) {
            if ready.len() < expected {
                let missing = self.missing(&ready);
                out.events.push(ev(
                    now_s,
                    K::Quorum,
                    None,
                    format!("starting with {} of {expected}; missing: {missing}", ready.len()),
                ));
            }
            self.ensure_frame(vehicles, &ready, now_s, out);
            if self.frame.is_none() {
                return;
            }
            // WaitingStart moves on at once in auto mode.
            self.phase = Phase::WaitingStart;
            out.events.push(ev(now_s, K::Phase, None, "connected"));
        } else if timed_out {
            let missing = self.missing(&ready);
            out.events.push(ev(
                now_s,
                K::Aborted,
                None,
                format!(
                    "only {} of {expected} vehicles ready after {:.0} s (quorum {quorum}); missing: {missing}",
                    ready.len(),
                    self.cfg.mission.connect_timeout_s
                ),
            ));
            self.phase = Phase::Aborted;
        } else if !self.missing_reported && now_s - since_s > self.cfg.mission.connect_timeout_s / 2.0 {
            self.missing_reported = true;
            out.events.push(ev(
                now_s,
                K::Waiting,
                None,
                format!("still waiting for {}", self.missing(&ready)),
            ));
        }
    }

    /// The vehicles the mission waits for: on time, and ours (not found
    /// in the air uncontrolled).
    fn expected(&self) -> usize {
        self.vehicles.values().filter(|v| !v.late && v.role != Role::Uncontrolled).count()
    }

    /// Waiting for start: on `start` (or at once in auto mode) the
    /// pre-flight check, the launch schedule, and taking off.
    fn advance_waiting_start(&mut self, now_s: f64, out: &mut TickOutput) {
        if self.start_mode == StartMode::Auto || self.start_requested {
            if !self.preflight_all(now_s, out) {
                self.phase = Phase::Aborted;
                return;
            }
            self.schedule_launches(now_s);
            self.phase = Phase::TakingOff { since_s: now_s };
            out.events.push(ev(now_s, K::Phase, None, "taking off"));
        }
    }

    /// Taking off: once no launch is pending (or at the timeout) the groups
    /// form and the swarm flies, or the mission aborts below the quorum.
    fn advance_taking_off(&mut self, since_s: f64, now_s: f64, out: &mut TickOutput) {
        let pending =
            self.vehicles.values().any(|v| matches!(v.role, Role::Launching { .. } | Role::LaunchAt { .. }));
        let timed_out = now_s - since_s > self.cfg.mission.takeoff_timeout_s;
        if !pending || timed_out {
            let ready: Vec<u8> =
                self.vehicles.values().filter(|v| v.role == Role::Ready).map(|v| v.sysid).collect();
            if ready.len() < self.cfg.quorum().min(self.expected()) {
                out.events.push(ev(
                    now_s,
                    K::Aborted,
                    None,
                    format!("only {} vehicles airborne, below the quorum {}", ready.len(), self.cfg.quorum()),
                ));
                for v in self.vehicles.values_mut() {
                    if v.role == Role::Ready {
                        v.role = Role::Hold { pos: v.pos().unwrap_or_default() };
                    }
                }
                self.phase = Phase::Aborted;
                return;
            }
            self.form_groups(now_s, out);
            self.phase = Phase::Flying;
            out.events.push(ev(now_s, K::Phase, None, "flying"));
        }
    }

    /// Flying: every group arrived starts the end action.
    fn advance_flying(&mut self, now_s: f64, out: &mut TickOutput) {
        let any_active = self.vehicles.values().any(|v| v.role == Role::Swarm);
        if any_active && self.swarm.all_arrived() {
            out.events.push(ev(now_s, K::Arrived, None, "every group has arrived"));
            self.begin_end_action(now_s);
            self.phase = Phase::Ending;
        }
    }

    /// Ending: done once no vehicle is still climbing for RTL or descending.
    fn advance_ending(&mut self, now_s: f64, out: &mut TickOutput) {
        // Told to hold as its group arrived, a vehicle is still braking:
        // done (and, with `exit_when_done`, handed to its hold mode, which
        // stops wherever it is) once each has settled on its hold point, or
        // after END_SETTLE_MAX_S.
        let settling = self.end_started_s.is_some_and(|t| now_s - t < END_SETTLE_MAX_S)
            && self.vehicles.values().any(|v| {
                matches!(v.role, Role::Hold { .. })
                    && !v.operator_hold
                    && !v.stale
                    && v.vel().xy().norm() > SETTLED_MPS
            });
        let busy = settling
            || self.vehicles.values().any(|v| {
                matches!(v.role, Role::RtlClimb { .. })
                    || matches!(v.role, Role::Descending { .. }) && v.lifecycle() != Lifecycle::Landed
            });
        if !busy {
            self.phase = Phase::Done;
            out.events.push(ev(now_s, K::Phase, None, "mission done"));
        }
    }

    /// Late or rejoining vehicles: launched when ready (after the pre-flight
    /// check), a recovered one with a join pending under its next generation.
    fn launch_joining(&mut self, vehicles: &mut dyn Vehicles, now_s: f64, out: &mut TickOutput) {
        let flying = self.phase == Phase::Flying;
        for v in self.vehicles.values_mut() {
            if v.late && v.role == Role::Idle && v.lifecycle() == Lifecycle::Ready && flying {
                v.join_group = Some(self.group_map.get(&v.group).copied());
            }
            if v.join_group.is_some() && v.role == Role::Idle && v.lifecycle() == Lifecycle::Ready {
                // A late vehicle is checked like the others before it is armed.
                let origin_configured = self.cfg.mission.origin.is_some();
                if let Some(frame) = &self.frame {
                    if let Err(why) = preflight(v, frame, origin_configured, &self.envelope) {
                        refuse(v, why, now_s, out);
                        continue;
                    }
                }
                let alt_m = self.cruise.get(&v.group).copied().unwrap_or(10.0);
                if !launch(v, vehicles, now_s, alt_m, true, out) {
                    v.join_group = None;
                }
            }
            if v.role == Role::Recovered {
                if let Some(g) = v.join_group {
                    vehicles.rejoin(v.sysid);
                    v.id = v.id.next_generation();
                    let generation = v.id.generation;
                    out.events.push(ev(
                        now_s,
                        K::Rejoin,
                        Some(v.sysid),
                        format!("rejoining the swarm under controller generation {generation}"),
                    ));
                    out.record_events.push(Event::Other {
                        name: "rejoin".into(),
                        data: serde_json::json!({"uav": v.sysid, "generation": generation}),
                    });
                    v.role = Role::Ready;
                    v.join_group = Some(g);
                }
            }
        }
    }

    /// Hands airborne vehicles with a pending join to the swarm.
    fn hand_joins_to_swarm(&mut self, now_s: f64, out: &mut TickOutput) {
        let ids: Vec<u8> = self
            .vehicles
            .values()
            .filter(|v| v.role == Role::Ready && v.join_group.is_some() && !v.stale)
            .map(|v| v.sysid)
            .collect();
        for id in ids {
            let Some(v) = self.vehicles.get_mut(&id) else { continue };
            let uav = v.uav();
            // No group named: the nearest core (a fresh controller id has
            // no position in the controller yet to pick one itself).
            let g = v.join_group.take().flatten().or_else(|| {
                let p = v.pos()?.xy();
                self.swarm
                    .snapshot()
                    .groups
                    .iter()
                    .min_by(|a, b| (a.core - p).norm().total_cmp(&(b.core - p).norm()))
                    .map(|g| g.id)
            });
            self.swarm.register(uav);
            match self.swarm.join(uav, g) {
                Ok(gid) => {
                    v.role = Role::Swarm;
                    v.operator_hold = false;
                    out.events.push(ev(now_s, K::Join, Some(id), format!("joined group {gid}")));
                    out.record_events.push(Event::Join { uav: id.into(), group: gid });
                    if self.phase != Phase::Flying {
                        self.phase = Phase::Flying;
                    }
                }
                Err(e) => out.events.push(ev(now_s, K::JoinFailed, Some(id), e.to_string())),
            }
        }
    }

    fn missing(&self, ready: &[u8]) -> String {
        let m: Vec<String> = self
            .vehicles
            .values()
            .filter(|v| !v.late && !ready.contains(&v.sysid))
            .map(|v| {
                let state = lifecycle_name(v.lifecycle()).replace("waiting", "no heartbeat");
                // Configured with a position its estimator disowns: say so,
                // or "configured" reads as a link fault.
                match v.state.as_ref().and_then(|s| s.estimate?.why_bad()) {
                    Some(why) if v.lifecycle() == Lifecycle::Configured => {
                        format!("sysid {} ({state}; its estimator reports {why})", v.sysid)
                    }
                    _ => format!("sysid {} ({state})", v.sysid),
                }
            })
            .collect();
        if m.is_empty() {
            "none".into()
        } else {
            m.join(", ")
        }
    }

    fn ensure_frame(&mut self, vehicles: &mut dyn Vehicles, ready: &[u8], now_s: f64, out: &mut TickOutput) {
        if self.frame.is_none() {
            let origin =
                ready.iter().filter_map(|id| self.vehicles.get(id)).find_map(|v| v.state.as_ref()?.origin);
            if let Some(o) = origin {
                self.frame = Some(NedFrame::new(o));
                out.events.push(ev(
                    now_s,
                    K::Origin,
                    None,
                    format!(
                        "mission origin from the first vehicle's EKF origin: {:.7}, {:.7}",
                        o.lat_deg, o.lon_deg
                    ),
                ));
            }
        }
        if let Some(f) = self.frame {
            vehicles.set_mission_frame(f);
        }
    }

    /// The pre-flight check of every vehicle about to be launched; refused
    /// ones are marked and named. False (after an `aborted` event) when
    /// fewer pass than the quorum needs: then none is armed.
    fn preflight_all(&mut self, now_s: f64, out: &mut TickOutput) -> bool {
        let Some(frame) = self.frame else { return true };
        let origin_configured = self.cfg.mission.origin.is_some();
        // One taken over in the air needs no pre-flight check: it flies.
        let taken = self.vehicles.values().filter(|v| !v.late && v.role == Role::Ready).count();
        let (mut passed, mut refused) = (taken, Vec::new());
        for v in self.vehicles.values_mut() {
            if v.late || v.lifecycle() != Lifecycle::Ready || v.role != Role::Idle {
                continue;
            }
            match preflight(v, &frame, origin_configured, &self.envelope) {
                Ok(()) => passed += 1,
                Err(why) => {
                    refused.push(format!("sysid {}", v.sysid));
                    refuse(v, why, now_s, out);
                }
            }
        }
        let need = self.cfg.quorum().min(self.expected());
        if passed >= need {
            return true;
        }
        out.events.push(ev(
            now_s,
            K::Aborted,
            None,
            format!(
                "only {passed} vehicles passed the pre-flight check, below the quorum {need}; \
                 refused: {}; none armed",
                refused.join(", ")
            ),
        ));
        false
    }

    /// Staggered takeoff: vehicles whose launch points are within
    /// `shared_base_m` of an earlier one wait `takeoff_stagger_s` per
    /// vehicle ahead of them on that base.
    fn schedule_launches(&mut self, now_s: f64) {
        let mut placed: Vec<Vec2> = Vec::new();
        let share = self.cfg.mission.shared_base_m;
        let stagger = self.cfg.mission.takeoff_stagger_s;
        for v in self.vehicles.values_mut() {
            if v.late
                || v.lifecycle() != Lifecycle::Ready
                || matches!(v.role, Role::Refused | Role::Uncontrolled)
            {
                continue;
            }
            let p = v.pos().map(|p| p.xy()).unwrap_or_default();
            let ahead = placed.iter().filter(|q| (*q - p).norm() < share).count();
            placed.push(p);
            let alt_m = self.cruise.get(&v.group).copied().unwrap_or(10.0);
            v.role = Role::LaunchAt { t_s: now_s + ahead as f64 * stagger, alt_m };
        }
    }

    fn form_groups(&mut self, now_s: f64, out: &mut TickOutput) {
        for g in &self.cfg.groups {
            let members: Vec<UavId> = self
                .vehicles
                .values()
                .filter(|v| v.group == g.id && v.role == Role::Ready)
                .map(|v| v.uav())
                .collect();
            if members.is_empty() {
                continue;
            }
            match self.swarm.add_group(GroupSpec {
                members: members.clone(),
                target: g.target,
                cruise_alt_m: g.cruise_alt_m,
            }) {
                Ok(gid) => {
                    self.group_map.insert(g.id, gid);
                    out.events.push(ev(
                        now_s,
                        K::Group,
                        None,
                        format!("group {} formed with {members:?}", g.id),
                    ));
                }
                Err(e) => out.events.push(ev(now_s, K::GroupFailed, None, format!("group {}: {e}", g.id))),
            }
        }
        for v in self.vehicles.values_mut() {
            if v.role == Role::Ready && self.swarm.group_of(v.uav()).is_some() {
                v.role = Role::Swarm;
            }
        }
    }

    fn begin_end_action(&mut self, now_s: f64) {
        self.end_started_s = Some(now_s);
        let stagger = self.cfg.mission.takeoff_stagger_s.max(0.5);
        let mut k = 0.0;
        for v in self.vehicles.values_mut() {
            if v.role != Role::Swarm {
                continue;
            }
            let pos = v.pos().unwrap_or_default();
            match self.cfg.mission.on_arrival {
                EndAction::Hold => v.role = Role::Hold { pos },
                EndAction::Land => {
                    v.role = Role::Descending { rtl: false, t_s: now_s + k * stagger, sent: false };
                    k += 1.0;
                }
                EndAction::Rtl => {
                    let climb = Vec3::new(pos.x, pos.y, pos.z - k * self.cfg.mission.rtl_stagger_m);
                    v.role = Role::RtlClimb { pos: climb };
                    k += 1.0;
                }
            }
        }
    }

    /// The vehicles a selection names (all controlled ones when empty), or
    /// the error naming the unknown or lost one.
    fn select(&self, sel: &Selection) -> Result<Vec<u8>, CommandError> {
        if sel.uavs.is_empty() {
            return Ok(self
                .vehicles
                .values()
                .filter(|v| v.controlled_airborne() || matches!(v.role, Role::Hold { .. }))
                .map(|v| v.sysid)
                .collect());
        }
        let mut out = Vec::new();
        for &u in &sel.uavs {
            let id = u8::try_from(u).map_err(|_| CommandError::unknown(format!("unknown UAV {u}")))?;
            let v =
                self.vehicles.get(&id).ok_or_else(|| CommandError::unknown(format!("unknown UAV {u}")))?;
            match v.role {
                Role::Lost => return Err(CommandError::conflict(format!("UAV {u} is lost (no link)"))),
                Role::Preempted => {
                    return Err(CommandError::conflict(format!(
                        "UAV {u} was preempted (mode changed by someone else)"
                    )))
                }
                _ => {}
            }
            out.push(id);
        }
        Ok(out)
    }

    fn check_target(&self, t: [f64; 2]) -> Result<Vec2, CommandError> {
        let p = Vec2::new(t[0], t[1]);
        if !p.iter().all(|x| x.is_finite()) {
            return Err(CommandError::bad("target must be two finite numbers [north, east]"));
        }
        if !self.envelope.contains(p) {
            return Err(CommandError::bad(format!(
                "target [{}, {}] is outside the geofence (less its {} m margin)",
                t[0], t[1], self.cfg.safety.geofence_margin_m
            )));
        }
        if self.swarm.world().clearance(p, 10.0) < 0.0 {
            return Err(CommandError::bad(format!("target [{}, {}] is inside an obstacle", t[0], t[1])));
        }
        Ok(p)
    }

    fn require_flying(&self) -> Result<(), CommandError> {
        match self.phase {
            Phase::Flying | Phase::Ending | Phase::Done => Ok(()),
            p => Err(CommandError::conflict(format!("the mission is {}, not flying", p.name()))),
        }
    }

    fn apply_command(
        &mut self,
        cmd: &Command,
        now_s: f64,
        out: &mut TickOutput,
    ) -> Result<serde_json::Value, CommandError> {
        use serde_json::json;
        match cmd {
            Command::Start => match self.phase {
                Phase::Connecting { .. } | Phase::WaitingStart => {
                    self.start_requested = true;
                    Ok(json!({"ok": true, "phase": self.phase.name()}))
                }
                p => Err(CommandError::conflict(format!("the mission has already started ({})", p.name()))),
            },
            Command::Dispatch { uavs, target } => self.dispatch(uavs, *target, out),
            Command::SetTarget { group, target } => self.set_target(*group, *target, out),
            Command::Join { uavs, group } => self.join(uavs, *group),
            Command::Release(sel) => {
                let ids = self.select(sel)?;
                // Only a vehicle flying for us can hold under our setpoints:
                // one not ours (uncontrolled, preempted), with its estimate
                // gone, refused, on the ground or landing would be streamed a
                // hold at a position it never held. All or nothing.
                for id in &ids {
                    let Some(v) = self.vehicles.get(id) else { continue };
                    let flying_for_us = matches!(
                        v.role,
                        Role::Swarm | Role::Hold { .. } | Role::Ready | Role::Released { .. }
                    );
                    if !flying_for_us || v.pos().is_none() {
                        return Err(CommandError::conflict(format!(
                            "UAV {id} is {}: release applies to a vehicle flying under our control",
                            self.state_name(v)
                        )));
                    }
                }
                for id in &ids {
                    let v = self
                        .vehicles
                        .get_mut(id)
                        .ok_or_else(|| CommandError::unknown(format!("unknown UAV {id}")))?;
                    let _ = self.swarm.release(v.uav());
                    out.record_events.push(Event::Release { uav: (*id).into() });
                    v.role = Role::Released { pos: v.pos().unwrap_or_default() };
                }
                Ok(json!({"released": ids}))
            }
            Command::Hold(sel) => {
                let ids = self.select(sel)?;
                for id in &ids {
                    let Some(v) = self.vehicles.get_mut(id) else { continue };
                    if let Some(p) = v.pos() {
                        if v.controlled_airborne() {
                            v.operator_hold = true;
                            v.role = Role::Hold { pos: p };
                        }
                    }
                }
                out.record_events.push(Event::Other { name: "hold".into(), data: json!({"uavs": ids}) });
                Ok(json!({"holding": ids}))
            }
            Command::Resume(sel) => self.resume(sel, out),
            Command::Land(sel) => self.descend(sel, false, now_s, out),
            Command::Rtl(sel) => self.descend(sel, true, now_s, out),
            Command::Kill { uavs, confirm } => self.kill(uavs, confirm, now_s, out),
        }
    }

    /// `kill`: each named vehicle, armed and in reach, out of the swarm (its
    /// group reconfigures) and force-disarmed on this tick's flight. All or
    /// nothing: one that cannot be killed refuses the whole command.
    fn kill(
        &mut self,
        uavs: &[u32],
        confirm: &str,
        now_s: f64,
        out: &mut TickOutput,
    ) -> Result<serde_json::Value, CommandError> {
        Command::check_kill(uavs, confirm)?;
        let mut ids = Vec::new();
        for &u in uavs {
            let id = u8::try_from(u).map_err(|_| CommandError::unknown(format!("unknown UAV {u}")))?;
            let v =
                self.vehicles.get(&id).ok_or_else(|| CommandError::unknown(format!("unknown UAV {u}")))?;
            let armed = v.state.as_ref().is_some_and(|s| s.armed);
            match v.role {
                Role::Lost => {
                    return Err(CommandError::conflict(format!(
                        "UAV {u} is lost (no link): a kill cannot reach it"
                    )))
                }
                Role::Killed { .. } => {
                    return Err(CommandError::conflict(format!("UAV {u} is killed already")))
                }
                _ if !armed => {
                    return Err(CommandError::conflict(format!("UAV {u} is not armed: nothing to kill")))
                }
                _ => ids.push(id),
            }
        }
        for id in &ids {
            let Some(v) = self.vehicles.get_mut(id) else { continue };
            // The controller refuses ids it never knew (one never launched).
            if self.swarm.fail(v.uav()).is_ok() {
                out.record_events.push(Event::Fail { uav: (*id).into() });
            }
            v.role = Role::Killed { sent: false };
            v.join_group = None;
            v.operator_hold = false;
            out.events.push(ev(now_s, K::Killed, Some(*id), "kill: force-disarm requested by the operator"));
        }
        out.record_events.push(Event::Other { name: "kill".into(), data: serde_json::json!({"uavs": ids}) });
        Ok(serde_json::json!({ "killed": ids }))
    }

    /// `dispatch`: the named vehicles, flying under control, leave their groups
    /// for `target` as a new group.
    fn dispatch(
        &mut self,
        uavs: &[u32],
        target: [f64; 2],
        out: &mut TickOutput,
    ) -> Result<serde_json::Value, CommandError> {
        use serde_json::json;
        let t = self.check_target(target)?;
        let ids = self.select(&Selection { uavs: uavs.to_vec(), site: None })?;
        self.require_flying()?;
        let mut uav_ids = Vec::new();
        for id in &ids {
            let v = &self.vehicles[id];
            if !matches!(v.role, Role::Swarm | Role::Hold { .. } | Role::Released { .. } | Role::Ready) {
                return Err(CommandError::conflict(format!("UAV {id} is not flying under control")));
            }
            uav_ids.push(v.uav());
        }
        let gid = self.swarm.dispatch(&uav_ids, t).map_err(swarm_err)?;
        for id in &ids {
            if let Some(v) = self.vehicles.get_mut(id) {
                v.role = Role::Swarm;
                v.operator_hold = false;
            }
        }
        if self.phase != Phase::Flying {
            self.phase = Phase::Flying;
        }
        let uavs = ids.iter().map(|&id| UavId::from(id)).collect();
        out.record_events.push(Event::Dispatch { uavs, group: gid, target: t });
        Ok(json!({"group": gid, "uavs": ids, "target": target}))
    }

    /// `target`: a group's new target; its members held by the safety logic
    /// (not by the operator) fly on.
    fn set_target(
        &mut self,
        group: GroupId,
        target: [f64; 2],
        out: &mut TickOutput,
    ) -> Result<serde_json::Value, CommandError> {
        use serde_json::json;
        let t = self.check_target(target)?;
        if !self.swarm.group_ids().contains(&group) {
            return Err(CommandError::unknown(format!("unknown group {group}")));
        }
        self.swarm.set_target(group, t).map_err(swarm_err)?;
        out.record_events.push(Event::SetTarget { group, target: t });
        for v in self.vehicles.values_mut() {
            if self.swarm.group_of(v.uav()) == Some(group)
                && matches!(v.role, Role::Hold { .. })
                && !v.operator_hold
            {
                v.role = Role::Swarm;
            }
        }
        self.phase = Phase::Flying;
        Ok(json!({"group": group, "target": target}))
    }

    /// `join`: the named vehicles (re)join `group` (nearest when `None`):
    /// airborne ones at once, ready or recovered ones after their launch.
    fn join(&mut self, uavs: &[u32], group: Option<GroupId>) -> Result<serde_json::Value, CommandError> {
        use serde_json::json;
        let ids = self.select(&Selection { uavs: uavs.to_vec(), site: None })?;
        // Taking an uncontrolled vehicle in the air is not bound to the
        // mission flying: a restarted commander finds every vehicle so.
        let all_uncontrolled =
            ids.iter().all(|id| self.vehicles.get(id).is_some_and(|v| v.role == Role::Uncontrolled));
        if !all_uncontrolled || matches!(self.phase, Phase::Aborted | Phase::Shutdown { .. }) {
            self.require_flying()?;
        }
        if let Some(g) = group {
            if !self.swarm.group_ids().contains(&g) {
                return Err(CommandError::unknown(format!("unknown group {g}")));
            }
        }
        for id in &ids {
            let v = self
                .vehicles
                .get_mut(id)
                .ok_or_else(|| CommandError::unknown(format!("unknown UAV {id}")))?;
            match v.role {
                Role::Swarm => {}
                Role::Idle if v.lifecycle() == Lifecycle::Ready => v.join_group = Some(group),
                Role::Idle => {
                    return Err(CommandError::conflict(format!(
                        "UAV {id} is not ready to take off ({})",
                        lifecycle_name(v.lifecycle())
                    )))
                }
                Role::Recovered => v.join_group = Some(group),
                Role::Refused => {
                    return Err(CommandError::conflict(format!(
                        "UAV {id} failed its pre-flight check: {}",
                        v.refused.as_deref().unwrap_or("refused")
                    )))
                }
                Role::Uncontrolled => {
                    let s = v.state.as_ref();
                    let h = s.and_then(|s| s.height_m);
                    if !s.is_some_and(|s| s.armed) || !h.is_some_and(|h| h > 1.0) {
                        let h = h.map_or("an unknown height".to_string(), |h| format!("{h:.1} m"));
                        let why = if s.is_some_and(|s| s.armed) { "on the ground" } else { "disarmed" };
                        return Err(CommandError::conflict(format!(
                            "UAV {id} is not flying ({why}, at {h}): taking control never arms or \
                             takes off"
                        )));
                    }
                    v.role = Role::TakingOver { asked: false };
                    v.join_group = Some(group);
                }
                Role::EstimateLost => {
                    return Err(CommandError::conflict(format!(
                        "UAV {id} lost its position estimate: its autopilot's failsafe has it"
                    )))
                }
                Role::Ready | Role::Hold { .. } | Role::Released { .. } => {
                    v.role = Role::Ready;
                    v.operator_hold = false;
                    v.join_group = Some(group);
                }
                _ => return Err(CommandError::conflict(format!("UAV {id} cannot join now"))),
            }
        }
        Ok(json!({"uavs": ids, "group": group}))
    }

    /// `resume`: vehicles the operator held fly on (in the swarm if they are in a group).
    fn resume(&mut self, sel: &Selection, out: &mut TickOutput) -> Result<serde_json::Value, CommandError> {
        use serde_json::json;
        let ids = self.select(sel)?;
        for id in &ids {
            let Some(v) = self.vehicles.get_mut(id) else { continue };
            if matches!(v.role, Role::Hold { .. }) && !v.stale {
                v.operator_hold = false;
                v.role = if self.swarm.group_of(v.uav()).is_some() { Role::Swarm } else { Role::Ready };
            }
        }
        if self.phase == Phase::Done || self.phase == Phase::Ending {
            self.phase = Phase::Flying;
        }
        out.record_events.push(Event::Other { name: "resume".into(), data: json!({"uavs": ids}) });
        Ok(json!({"resumed": ids}))
    }

    /// `land` / `rtl` (`rtl`): staggered, the selected vehicles leave the swarm;
    /// RTL climbs to a staggered altitude first.
    fn descend(
        &mut self,
        sel: &Selection,
        rtl: bool,
        now_s: f64,
        out: &mut TickOutput,
    ) -> Result<serde_json::Value, CommandError> {
        use serde_json::json;
        let ids = self.select(sel)?;
        let stagger = self.cfg.mission.takeoff_stagger_s.max(0.5);
        for (k, id) in ids.iter().enumerate() {
            let Some(v) = self.vehicles.get_mut(id) else { continue };
            if !v.controlled_airborne() {
                continue;
            }
            let _ = self.swarm.release(v.uav());
            let pos = v.pos().unwrap_or_default();
            v.role = if rtl {
                Role::RtlClimb {
                    pos: Vec3::new(pos.x, pos.y, pos.z - k as f64 * self.cfg.mission.rtl_stagger_m),
                }
            } else {
                Role::Descending { rtl: false, t_s: now_s + k as f64 * stagger, sent: false }
            };
        }
        out.record_events
            .push(Event::Other { name: if rtl { "rtl" } else { "land" }.into(), data: json!({"uavs": ids}) });
        Ok(json!({ if rtl { "rtl" } else { "landing" }: ids }))
    }

    /// The per-tick flight: launches due, the controller, the envelope, the
    /// hold setpoints, the descents.
    fn fly(&mut self, vehicles: &mut dyn Vehicles, now_s: f64, out: &mut TickOutput) {
        if matches!(self.phase, Phase::Shutdown { .. }) {
            return;
        }
        // Launches due.
        for v in self.vehicles.values_mut() {
            if let Role::LaunchAt { t_s, alt_m } = v.role {
                if now_s >= t_s && !launch(v, vehicles, now_s, alt_m, false, out) {
                    v.role = Role::Idle;
                }
            }
        }
        // One snapshot of every live vehicle in the mission frame.
        let mut states: Vec<UavState> = Vec::new();
        let mut by_uav: BTreeMap<UavId, u8> = BTreeMap::new();
        for v in self.vehicles.values() {
            if !v.occupies_air() {
                continue;
            }
            if let Some(p) = v.pos() {
                states.push(UavState { id: v.uav(), pos: p, vel: v.vel() });
                by_uav.insert(v.uav(), v.sysid);
            }
        }
        // Other sites' vehicles: neighbours like ours, members of a shared
        // group's core, never given a setpoint here.
        states.extend(self.remote_states(now_s));
        let flying = matches!(self.phase, Phase::Flying | Phase::Ending | Phase::Done);
        let setpoints =
            if flying && !states.is_empty() { self.swarm.tick(&states, now_s) } else { Vec::new() };
        // What the controller did (stalls, fills, ...), recorded as the
        // offline simulator records it.
        out.record_events.extend(report::swarm_events(&mut self.swarm));
        if flying {
            self.report_breaches(&states, now_s, out);
        }
        let sp_by: BTreeMap<UavId, Setpoint> = setpoints.into_iter().map(|s| (s.id, s)).collect();
        let stagger = self.cfg.mission.takeoff_stagger_s.max(0.5);
        for v in self.vehicles.values_mut() {
            let cur = v.pos();
            let uav_id = v.uav();
            let hold_at =
                |p: Vec3| Setpoint { id: uav_id, pos: p, vel: Vec3::zeros(), forces: Default::default() };
            let cruise_alt = self.cruise.get(&v.group).copied().unwrap_or(10.0);
            let want: Option<Setpoint> = match v.role {
                Role::Swarm => sp_by.get(&v.uav()).copied().or_else(|| cur.map(hold_at)),
                Role::Hold { pos } | Role::Released { pos } => Some(hold_at(pos)),
                Role::Ready => cur.map(|p| hold_at(Vec3::new(p.x, p.y, -cruise_alt.max(-p.z)))),
                Role::RtlClimb { pos } => {
                    let reached = cur.is_some_and(|c| (c.z - pos.z).abs() < 1.0);
                    if reached {
                        v.role = Role::Descending { rtl: true, t_s: now_s, sent: false };
                    }
                    Some(hold_at(pos))
                }
                Role::Descending { sent: false, .. } => cur.map(hold_at),
                _ => None,
            };
            if v.role == (Role::Killed { sent: false }) {
                send_kill(v, vehicles, now_s, out);
                continue;
            }
            if let Role::Descending { rtl, t_s, sent: false } = v.role {
                if now_s >= t_s {
                    let r = if rtl { vehicles.rtl(v.sysid, now_s) } else { vehicles.land(v.sysid, now_s) };
                    match r {
                        Ok(()) => {
                            v.role = Role::Descending { rtl, t_s, sent: true };
                            out.events.push(ev(
                                now_s,
                                if rtl { K::Rtl } else { K::Land },
                                Some(v.sysid),
                                "requested",
                            ));
                        }
                        Err(e) => {
                            out.events.push(ev(now_s, K::DescendFailed, Some(v.sysid), e.to_string()));
                            v.role = Role::Descending { rtl, t_s: now_s + stagger, sent: false };
                        }
                    }
                    continue;
                }
            }
            let Some(sp) = want else { continue };
            let (safe, fixes) = self.envelope.apply(&sp, cur.unwrap_or(sp.pos));
            if !fixes.is_empty() {
                self.corrections += 1;
                tracing::debug!(sysid = v.sysid, ?fixes, "safety envelope corrected a setpoint");
            }
            let target = if safe.vel.norm() > 0.0 {
                Target::PositionVelocity(safe.pos, safe.vel)
            } else {
                Target::Position(safe.pos)
            };
            if let Err(e) = vehicles.setpoint(v.sysid, now_s, target) {
                tracing::debug!(sysid = v.sysid, error = %e, "setpoint not sent");
            }
            v.last_sp = Some(safe);
        }
        if flying {
            out.record = Some(self.tick_record(now_s, &by_uav));
        }
    }

    /// Pairs closer than the minimum separation, as events and records.
    fn report_breaches(&mut self, states: &[UavState], now_s: f64, out: &mut TickOutput) {
        for b in self.separation.check(states, now_s) {
            // Two of another site's vehicles: that site's to report.
            if b.pair.0 >= REMOTE_UAV_BASE && b.pair.1 >= REMOTE_UAV_BASE {
                continue;
            }
            // Named `site/sysid` with sites (strings), by sysid without
            // (numbers, as before).
            let (a, c, ja, jc) = if self.site.is_some() {
                let (a, c) = (self.uav_name(b.pair.0), self.uav_name(b.pair.1));
                tracing::warn!(uav_a = %a, uav_b = %c, distance_m = b.min_distance_m, "separation breach");
                let (ja, jc) = (serde_json::json!(a), serde_json::json!(c));
                (a, c, ja, jc)
            } else {
                let (a, c) = (sysid_of(b.pair.0), sysid_of(b.pair.1));
                tracing::warn!(uav_a = a, uav_b = c, distance_m = b.min_distance_m, "separation breach");
                (a.to_string(), c.to_string(), serde_json::json!(a), serde_json::json!(c))
            };
            out.events.push(ev(
                now_s,
                K::Breach,
                None,
                format!(
                    "separation breach: UAVs {a} and {c} at {:.2} m (minimum {} m)",
                    b.min_distance_m, self.cfg.safety.min_separation_m
                ),
            ));
            out.record_events.push(Event::Other {
                name: "separation_breach".into(),
                data: serde_json::json!({"uavs": [ja, jc], "distance_m": b.min_distance_m}),
            });
        }
    }

    fn tick_record(&self, now_s: f64, live: &BTreeMap<UavId, u8>) -> TickRecord {
        let snap = self.swarm.snapshot();
        let mut uavs = Vec::new();
        for v in self.vehicles.values() {
            let Some(p) = v.pos() else { continue };
            if !live.contains_key(&v.uav()) && !matches!(v.role, Role::Lost) {
                continue;
            }
            let st = UavState { id: v.sysid as UavId, pos: p, vel: v.vel() };
            let group = self.swarm.group_of(v.uav());
            let mut rec = UavRecord::new(&st, group, v.last_sp.as_ref());
            // A preempted vehicle is recorded (it is an obstacle) but is no
            // longer ours to bring to a target.
            rec.live = !matches!(
                v.role,
                Role::Lost | Role::Preempted | Role::Uncontrolled | Role::EstimateLost | Role::Killed { .. }
            );
            uavs.push(rec);
        }
        let groups = snap
            .groups
            .iter()
            .map(|g| GroupRecord {
                id: g.id,
                core: g.core,
                target: g.target,
                alt_m: g.cruise_alt_m,
                // Our members by sysid (as without sites); another site's
                // by `site/sysid`, apart (empty, so absent, without sites).
                members: g.members.iter().filter(|&&m| m < REMOTE_UAV_BASE).map(|&m| sysid_of(m)).collect(),
                joining: g.joining.iter().filter(|&&m| m < REMOTE_UAV_BASE).map(|&m| sysid_of(m)).collect(),
                remote_members: self.remote_names(&g.members),
                arrival_spread_m: g.arrival_spread_m,
            })
            .collect();
        TickRecord { t_s: now_s, uavs, groups, remote: self.remote_records(now_s) }
    }

    /// `site/sysid` of the other sites' vehicles among `members`.
    fn remote_names(&self, members: &[UavId]) -> Vec<String> {
        members.iter().filter(|&&m| m >= REMOTE_UAV_BASE).map(|&m| self.uav_name(m)).collect()
    }

    /// Other sites' vehicles in the air as the controller planned them this
    /// tick (the states [`Mission::remote_states`] gives it), for the record.
    fn remote_records(&self, now_s: f64) -> Vec<RemoteRecord> {
        if self.sites.is_empty() {
            return Vec::new();
        }
        let mut out = Vec::new();
        for (name, s, sysid, rv, here) in self.remote_planned(now_s) {
            let Some(u) = here else { continue };
            let uav = s.uav(sysid);
            let horizon = rv.horizon_s();
            out.push(RemoteRecord {
                site: name.to_string(),
                sysid,
                pos: u.pos,
                vel: u.vel,
                group: self.swarm.group_of(uav),
                in_formation: self.swarm.in_formation(uav),
                state: if s.silent { "silent".to_string() } else { rv.msg.state.clone() },
                standing: s.silent || now_s - rv.received_s >= horizon,
            });
        }
        out
    }

    /// Every other site's vehicle (site name, site, sysid, its owner's last
    /// word) and how the controller plans it now ([`Mission::remote_states`]:
    /// `None` when it is not in the air or its site is refused).
    #[allow(clippy::type_complexity)]
    fn remote_planned(&self, now_s: f64) -> Vec<(&str, &RemoteSite, u8, &RemoteVehicle, Option<UavState>)> {
        let planned: BTreeMap<UavId, UavState> =
            self.remote_states(now_s).into_iter().map(|u| (u.id, u)).collect();
        let mut out = Vec::new();
        for (name, s) in &self.sites {
            for (sysid, rv) in &s.vehicles {
                out.push((name.as_str(), s, *sysid, rv, planned.get(&s.uav(*sysid)).copied()));
            }
        }
        out
    }

    /// The status snapshot for the API and the terminal.
    pub fn status(&self) -> Status {
        let snap = self.swarm.snapshot();
        let targets: BTreeMap<GroupId, Vec2> = snap.groups.iter().map(|g| (g.id, g.target)).collect();
        let vehicles = self
            .vehicles
            .values()
            .map(|v| {
                let s = v.state.as_ref();
                let group = self.swarm.group_of(v.uav());
                let pos = v.pos();
                let state = self.state_name(v);
                VehicleStatus {
                    site: self.site.clone(),
                    sysid: v.sysid,
                    generation: v.id.generation,
                    autopilot: autopilot_name(s.and_then(|s| s.autopilot)).to_string(),
                    state,
                    mode: s.map(|s| s.mode.clone()).filter(|m| !m.is_empty()),
                    armed: s.filter(|s| s.heartbeat_age_s.is_some()).map(|s| s.armed),
                    pos: pos.map(|p| [p.x, p.y, p.z]),
                    vel: s.and_then(|s| s.velocity_mps),
                    group,
                    preflight: v.refused.clone(),
                    battery: s.and_then(|s| s.battery).map(|b| BatteryStatus {
                        voltage_v: b.voltage_v,
                        current_a: b.current_a,
                        remaining_pct: b.remaining_pct,
                        age_s: (self.last_t_s - b.at_s).max(0.0),
                    }),
                    distance_to_target_m: match (group.and_then(|g| targets.get(&g)), pos) {
                        (Some(t), Some(p)) => Some((p.xy() - t).norm()),
                        _ => None,
                    },
                    link: LinkHealth {
                        heartbeat_age_s: s.and_then(|s| s.heartbeat_age_s),
                        telemetry_age_s: s.and_then(|s| s.telemetry_age_s),
                        lost: v.lifecycle() == Lifecycle::Lost,
                        stale: v.stale,
                        frames_in: s.map(|s| s.counters.frames_in).unwrap_or(0),
                        frames_out: s.map(|s| s.counters.frames_out).unwrap_or(0),
                    },
                }
            })
            .chain(self.remote_status(&targets))
            .collect();
        let groups = snap
            .groups
            .iter()
            .map(|g| GroupStatus {
                id: g.id,
                // Ours: another site's members are listed with their site.
                members: g.members.iter().filter(|&&m| m < REMOTE_UAV_BASE).map(|&m| sysid_of(m)).collect(),
                remote_members: self.remote_names(&g.members),
                in_core: self.site.is_some().then(|| g.members.len() - g.joining.len()),
                core: Some([g.core.x, g.core.y]),
                target: [g.target.x, g.target.y],
                cruise_alt_m: g.cruise_alt_m,
                mu_t: g.mu_t,
                arrival_spread_m: g.arrival_spread_m,
                phase: serde_json::to_value(g.phase)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_string))
                    .unwrap_or_default(),
            })
            .collect();
        let virtual_obstacles = snap.fills.iter().map(|f| [f.center.x, f.center.y, f.radius_m]).collect();
        Status {
            mission: MissionStatus {
                name: self.cfg.mission.name.clone(),
                phase: self.phase.name().into(),
                t_s: self.last_t_s,
                ticks: self.ticks,
                overruns: self.overruns,
                rate_hz: self.rate_hz,
                separation_breaches: self.separation.breaches.len(),
                min_separation_m: self
                    .separation
                    .min_seen_m
                    .is_finite()
                    .then_some(self.separation.min_seen_m),
                envelope_corrections: self.corrections,
            },
            vehicles,
            groups,
            virtual_obstacles,
            // The sockets are the service's: it fills these in.
            link: Default::default(),
            forwards: Vec::new(),
        }
    }

    /// A vehicle's state name in the status (and in this site's messages).
    fn state_name(&self, v: &Vehicle) -> String {
        match v.role {
            Role::Released { .. } => "released".to_string(),
            Role::Refused => "refused".to_string(),
            Role::Uncontrolled => "uncontrolled".to_string(),
            Role::EstimateLost => "estimate_lost".to_string(),
            Role::Killed { .. } => "killed".to_string(),
            Role::Hold { .. } if v.lifecycle() == Lifecycle::InSwarm => "holding".to_string(),
            _ => lifecycle_name(v.lifecycle()).to_string(),
        }
    }

    /// Other sites' vehicles in the status, each with its site; a silent
    /// site's as `silent`, a refused one's as `refused_site`.
    fn remote_status(&self, targets: &BTreeMap<GroupId, Vec2>) -> Vec<VehicleStatus> {
        let now_s = self.last_t_s;
        let mut out = Vec::new();
        for (name, s, sysid, rv, here) in self.remote_planned(now_s) {
            let uav = s.uav(sysid);
            let group = self.swarm.group_of(uav);
            let pos = here.map(|u| u.pos);
            let age = rv.msg.telemetry_age_s + (now_s - rv.received_s).max(0.0);
            let state = if s.refused.is_some() {
                "refused_site".to_string()
            } else if s.silent {
                "silent".to_string()
            } else {
                rv.msg.state.clone()
            };
            out.push(VehicleStatus {
                site: Some(name.to_string()),
                sysid,
                generation: s.generation,
                autopilot: "unknown".into(),
                state,
                preflight: None,
                mode: None,
                armed: None,
                pos: pos.map(|p| [p.x, p.y, p.z]),
                vel: here.map(|u| [u.vel.x, u.vel.y, u.vel.z]),
                // The controller's group here (as for ours): a group
                // none of our vehicles flies is not one here.
                group,
                battery: None,
                distance_to_target_m: match (group.and_then(|g| targets.get(&g)), pos) {
                    (Some(t), Some(p)) => Some((p.xy() - t).norm()),
                    _ => None,
                },
                link: LinkHealth {
                    heartbeat_age_s: None,
                    telemetry_age_s: Some(age),
                    lost: false,
                    stale: s.silent,
                    frames_in: 0,
                    frames_out: 0,
                },
            });
        }
        out
    }

    /// UAV statuses by sysid as the controller sees them (for tests and the summary).
    pub fn uav_status(&self, sysid: u8) -> Option<UavStatus> {
        let v = self.vehicles.get(&sysid)?;
        self.swarm.snapshot().uavs.iter().find(|u| u.id == v.uav()).map(|u| u.status)
    }
}

fn autopilot_name(a: Option<Autopilot>) -> &'static str {
    a.map_or("unknown", Autopilot::name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dead_reckoning_flies_on_to_the_horizon_then_brakes_to_a_stop() {
        let (p, v) = (Vec3::new(1.0, 2.0, -10.0), Vec3::new(3.0, 4.0, 0.0));
        let (pos, vel) = dead_reckon(p, v, 1.0, 3.0, 2.5);
        assert_eq!((pos, vel), (p + v, v), "within the horizon: its velocity");
        // 5 m/s at 2.5 m/s^2: stops 2 s and 5 m after the horizon.
        let at_horizon = p + v * 3.0;
        let (pos, vel) = dead_reckon(p, v, 4.0, 3.0, 2.5);
        assert!((pos - (at_horizon + v / 5.0 * 3.75)).norm() < 1e-12, "{pos:?}");
        assert!((vel - v / 2.0).norm() < 1e-12, "{vel:?}");
        for age in [5.0, 60.0] {
            let (pos, vel) = dead_reckon(p, v, age, 3.0, 2.5);
            assert!(
                (pos - (at_horizon + v)).norm() < 1e-12 && vel == Vec3::zeros(),
                "{age}: {pos:?} {vel:?}"
            );
        }
        // Standing still, or no brake given: it stands at the horizon.
        assert_eq!(dead_reckon(p, Vec3::zeros(), 9.0, 3.0, 2.5), (p, Vec3::zeros()));
        assert_eq!(dead_reckon(p, v, 9.0, 3.0, 0.0), (at_horizon, Vec3::zeros()));
    }

    #[test]
    fn a_controller_id_is_the_sysid_until_a_rejoin_and_decodes_back() {
        let first = ControllerId::new(7, 0);
        assert_eq!(first.uav_id(), 7);
        let again = first.next_generation().next_generation();
        assert_eq!(again, ControllerId::new(7, 2));
        assert_eq!(again.uav_id(), 2007);
        assert_eq!(ControllerId::from_uav_id(2007), Some(again));
        assert_eq!(ControllerId::from_uav_id(255), Some(ControllerId::new(255, 0)));
        assert_eq!(ControllerId::from_uav_id(1999), None);
        assert_eq!((sysid_of(2007), sysid_of(1999)), (7, 1999));
        assert_eq!((first.to_string(), again.to_string()), ("7".to_string(), "7 (generation 2)".to_string()));
    }
}
