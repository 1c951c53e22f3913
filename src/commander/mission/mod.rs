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
//!
//! The files: `vehicle` (a vehicle's role and state), `events` (the
//! sessions' reports applied), `checks` (health in the air), `preflight`
//! (before arming, and the launch), `phases` (connect to shutdown),
//! `commands` (the operator's), `fly` (the tick in the air), `sites` (other
//! sites' vehicles), `status` (the API's status and the state log).

use super::cluster::{HoldPoint, SiteMessage, SiteVehicle};
use super::config::{EndAction, MissionConfig, MissionHash, StartMode};
use super::safety::{SafetyEnvelope, SeparationMonitor};
use super::vehicles::Vehicles;
use crate::api::status::{
    BatteryStatus, Command, CommandError, CommandReply, CommandRequest, EventFacts, GpsStatus, GroupStatus,
    LinkHealth, MissionEvent, MissionEventKind as K, MissionStatus, Selection, SigningState, SigningStep,
    Status, VehicleStatus,
};
use crate::autopilot::Autopilot;
use crate::frame::{Geodetic, NedFrame, Vec2, Vec3};
use crate::link::session::{FenceSpec, FenceState, Lifecycle, Operation, SessionEvent, Target, VehicleState};
use crate::report::{self, Event, GroupRecord, RemoteRecord, TickRecord, UavRecord};
use crate::swarm::{GroupId, GroupSpec, Setpoint, Swarm, SwarmError, UavId, UavState, UavStatus};
use std::collections::BTreeMap;

mod checks;
mod commands;
mod events;
mod fly;
mod groups;
mod phases;
mod preflight;
mod sites;
mod status;
mod vehicle;

use self::groups::*;
use self::preflight::*;
use self::sites::*;
pub use self::status::records;
use self::status::*;
use self::vehicle::*;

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

/// What one tick produced, for the service to publish and record.
#[derive(Debug, Default)]
pub struct TickOutput {
    /// Events that happened in this tick.
    pub events: Vec<MissionEvent>,
    /// The controller's own events (stalls, fills, re-clustering) for the
    /// recorder; the mission's are derived from `events`.
    pub swarm_events: Vec<Event>,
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
    /// Every group of the mission known here (the controller's id is the
    /// mission's), with its target as the sites agree on it.
    groups: BTreeMap<GroupId, GroupTarget>,
    corrections: u64,
    end_started_s: Option<f64>,
    last_t_s: f64,
    ticks: u64,
    /// Overruns reported by the service, shown in the status.
    pub overruns: u64,
    rate_hz: f64,
    /// "still waiting for" the missing vehicles said (once, while connecting).
    missing_reported: bool,
    /// "waiting for ... to take the mission's fence" said (once, at start).
    fence_wait_reported: bool,
    /// This site's name and mission hash (`[cluster]`).
    site: Option<String>,
    hash: MissionHash,
    /// The other sites, by name.
    sites: BTreeMap<String, RemoteSite>,
    /// Their state messages received since the last tick.
    inbox: Vec<(SiteMessage, f64)>,
}

fn ev(t_s: f64, kind: K, uav: Option<u8>, detail: impl Into<String>) -> MissionEvent {
    MissionEvent::new(t_s, kind, uav, detail)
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
                    Vehicle::new(
                        v.sysid,
                        v.group,
                        v.late,
                        v.autopilot,
                        dead_reckon_s(v.autopilot, cfg.safety.stale_telemetry_s),
                        cfg.controller.a_max_mps2,
                    ),
                )
            })
            .collect();
        let groups = Self::file_groups(&cfg);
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
            groups,
            corrections: 0,
            end_started_s: None,
            last_t_s: now_s,
            ticks: 0,
            overruns: 0,
            rate_hz,
            missing_reported: false,
            fence_wait_reported: false,
            site,
            hash,
            sites: BTreeMap::new(),
            inbox: Vec::new(),
        }
    }

    /// How an id the controller uses is named in events and logs: the
    /// sysid (with its generation after a rejoin) for ours, `site/sysid`
    /// for another site's.
    fn uav_name(&self, id: UavId) -> String {
        let Some(r) = RemoteId::from_uav_id(id) else { return uav_text(id) };
        match self.sites.iter().find(|(_, s)| s.ix == r.site_ix && s.vehicles.contains_key(&r.sysid)) {
            Some((name, _)) => format!("{name}/{}", r.sysid),
            None => uav_text(id),
        }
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
        self.check_batteries(now_s, &mut out);
        self.check_climbs(vehicles, now_s, &mut out);
        self.check_freshness(now_s, &mut out);
        self.update_sites(now_s, &mut out);
        for req in commands {
            let r = self.apply_command(&req.command, now_s, &mut out);
            match &r {
                Ok(reply) => out.events.push(
                    ev(now_s, K::Command, None, format!("{:?}", req.command))
                        .with(EventFacts { applied: Some(reply.clone()), ..Default::default() }),
                ),
                Err(e) => {
                    out.events.push(ev(now_s, K::CommandRefused, None, format!("{:?}: {e}", req.command)))
                }
            }
            let _ = req.reply.send(r.map(|reply| serde_json::to_value(reply).unwrap_or_default()));
        }
        self.take_over(vehicles, now_s, &mut out);
        self.advance_phase(vehicles, now_s, &mut out);
        self.fly(vehicles, now_s, &mut out);
        out
    }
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
    fn a_vehicle_with_a_hold_point_is_drawn_onto_it_overshoots_and_comes_back() {
        // Reported at the origin flying 2 m/s east; its target runs north-east
        // to a hold point (6, 1) it reaches at 3 s going 2 m/s east.
        let report = (Vec3::new(0.0, 0.0, -10.0), Vec3::new(2.0, 0.0, 0.0));
        let hold = (Vec3::new(6.0, 1.0, -10.0), Vec3::new(2.0, 0.0, 0.0));
        let at = |age: f64| dead_reckon_to_hold(report, age, 3.0, hold, 2.5, 0.5);
        assert_eq!(at(0.0).0, report.0);
        assert!((at(1.5).0 - Vec3::new(3.0, 0.5, -10.0)).norm() < 1e-12, "{:?}", at(1.5));
        assert!((at(3.0).0 - hold.0).norm() < 1e-12, "at the horizon: the hold point");
        // Past it by 2 x 0.5 + 4 / 5 = 1.8 m, stopped 0.5 + 0.8 s later.
        let (far, v) = at(4.3);
        assert!((far - Vec3::new(7.8, 1.0, -10.0)).norm() < 1e-9 && v.norm() < 1e-9, "{far:?} {v:?}");
        // Back at it 2 x sqrt(1.8 / 2.5) = 1.70 s after that, and standing.
        let mut last = 1.8;
        for i in 1..=40 {
            let (pos, vel) = at(4.3 + 0.05 * i as f64);
            let x = pos.x - 6.0;
            assert!(x <= last + 1e-12 && x >= -1e-12 && vel.x <= 0.0, "{i}: {pos:?} {vel:?}");
            last = x;
        }
        assert_eq!(at(6.1), (hold.0, Vec3::zeros()));
        assert_eq!(at(60.0), (hold.0, Vec3::zeros()));
        // A hold point it reaches standing still, or no brake: it stands there.
        let standing = (hold.0, Vec3::zeros());
        assert_eq!(dead_reckon_to_hold(report, 5.0, 3.0, standing, 2.5, 0.5), standing);
        assert_eq!(dead_reckon_to_hold(report, 5.0, 3.0, hold, 0.0, 0.5), standing);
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
