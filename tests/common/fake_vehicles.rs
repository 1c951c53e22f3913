//! A fake [`Vehicles`] for driving a [`Mission`] sans-I/O (no socket, no
//! clock): vehicles standing at their own EKF origins, a launch that climbs
//! at 2 m/s, and a record of everything the mission asked of them.

use std::collections::BTreeMap;
use std::path::Path;
use swarmcore::api::status::MissionEvent;
use swarmcore::autopilot::Autopilot;
use swarmcore::commander::config::{MissionConfig, StartMode};
use swarmcore::commander::mission::Mission;
use swarmcore::commander::vehicles::{VehicleError, Vehicles};
use swarmcore::frame::{Geodetic, NedFrame, Vec3};
use swarmcore::link::session::{
    FenceSpec, FenceState, Lifecycle, Operation, OperationError, SessionCounters, SessionEvent, Target,
    VehicleState,
};
use swarmcore::swarm::Swarm;
use swarmcore::world::World;

pub const ZURICH: [f64; 3] = [47.397742, 8.545594, 488.0];

/// One fake vehicle: where it stands (its own EKF origin and the local
/// position about it), and a launch that climbs at 2 m/s to its altitude,
/// or, when `stuck_at_m` is set, reports the launch done but stays there.
pub struct Fake {
    pub autopilot: Autopilot,
    pub origin: Geodetic,
    pub local: Vec3,
    pub lifecycle: Lifecycle,
    pub armed: bool,
    pub launch: Option<(f64, f64)>,
    pub stuck_at_m: Option<f64>,
    pub reported_done: bool,
    /// Its battery's remaining charge, percent (`None`: not reported).
    pub battery_pct: Option<u8>,
    /// Its last STATUSTEXT, and how long ago it came.
    pub statustext: Option<String>,
    pub statustext_age_s: f64,
    /// Its GPS_RAW_INT.
    pub gps: Option<swarmcore::link::session::Gps>,
    /// Its GCS-loss failsafe parameter's value, once read.
    pub gcs_failsafe: Option<f32>,
    /// Where putting the mission's fence on it stands.
    pub fence: Option<FenceState>,
    /// It refuses the fence, with this reason.
    pub refuses_fence: Option<&'static str>,
    /// How old its position report is, seconds.
    pub telemetry_age_s: f64,
}

pub struct Fleet {
    pub v: BTreeMap<u8, Fake>,
    pub mission: NedFrame,
    pub events: Vec<(u8, SessionEvent)>,
    pub launched: Vec<u8>,
    pub held: Vec<u8>,
    /// Vehicles taken under control in the air (never armed by us).
    pub taken: Vec<u8>,
    /// Every setpoint's vehicle, in order.
    pub setpoints: Vec<u8>,
    /// Vehicles sent LAND, and RTL, in order.
    pub landed: Vec<u8>,
    pub rtl: Vec<u8>,
    /// Kills the link refuses before it takes one; then the kills taken.
    pub kill_refusals: u32,
    pub killed: Vec<u8>,
    /// The fence the mission put on its vehicles.
    pub fence: Option<FenceSpec>,
}

impl Fleet {
    pub fn new(mission_origin: Geodetic) -> Self {
        Self {
            v: BTreeMap::new(),
            mission: NedFrame::new(mission_origin),
            events: Vec::new(),
            launched: Vec::new(),
            held: Vec::new(),
            taken: Vec::new(),
            setpoints: Vec::new(),
            landed: Vec::new(),
            rtl: Vec::new(),
            kill_refusals: 0,
            killed: Vec::new(),
            fence: None,
        }
    }

    /// A vehicle standing at its own EKF origin, which is `origin`.
    pub fn add(&mut self, sysid: u8, autopilot: Autopilot, origin: Geodetic) {
        let f = Fake {
            autopilot,
            origin,
            local: Vec3::zeros(),
            lifecycle: Lifecycle::Ready,
            armed: false,
            launch: None,
            stuck_at_m: None,
            reported_done: false,
            battery_pct: Some(90),
            statustext: None,
            statustext_age_s: 0.0,
            gps: Some(swarmcore::link::session::Gps { fix_type: 3, satellites: Some(10), at_s: 0.0 }),
            gcs_failsafe: Some(1.0),
            fence: None,
            refuses_fence: None,
            telemetry_age_s: 0.0,
        };
        self.v.insert(sysid, f);
    }

    /// Vehicle `sysid` armed and `height_m` up before the mission starts (on
    /// its own failsafe, or a pilot's): not ours.
    pub fn already_flying(&mut self, sysid: u8, height_m: f64) {
        if let Some(v) = self.v.get_mut(&sysid) {
            v.armed = true;
            v.lifecycle = Lifecycle::Armed;
            v.local = Vec3::new(0.0, 0.0, -height_m);
        }
    }

    /// A vehicle whose EKF origin is `north, east` metres from the mission origin.
    pub fn add_at(&mut self, sysid: u8, north: f64, east: f64) {
        let o = self.mission.to_geodetic(Vec3::new(north, east, 0.0));
        self.add(sysid, Autopilot::ArduPilot, o);
    }
}

impl Vehicles for Fleet {
    fn sysids(&self) -> Vec<u8> {
        self.v.keys().copied().collect()
    }
    fn poll(&mut self, now_s: f64) {
        for (id, f) in self.v.iter_mut() {
            // A fence asked for is taken (or refused) by the next poll.
            if matches!(f.fence, Some(FenceState::Uploading { .. })) {
                f.fence = Some(match f.refuses_fence {
                    Some(r) => FenceState::Refused { reason: r.into() },
                    None => FenceState::Carried,
                });
            }
            let Some((t0, alt)) = f.launch else { continue };
            let climbed = ((now_s - t0) * 2.0).min(alt);
            let h = f.stuck_at_m.map_or(climbed, |s| s.min(climbed));
            f.local.z = -h;
            let done = match f.stuck_at_m {
                // The autopilot side says "done" at once: what the mission
                // must not believe without the height to show for it.
                Some(_) => now_s - t0 > 1.0,
                None => h >= alt - 0.5,
            };
            if done && !f.reported_done {
                f.reported_done = true;
                f.lifecycle = Lifecycle::Airborne;
                self.events
                    .push((*id, SessionEvent::OperationFinished { op: Operation::Launch, result: Ok(()) }));
            }
        }
    }
    fn state(&self, sysid: u8, _now_s: f64) -> Option<VehicleState> {
        let f = self.v.get(&sysid)?;
        let p = self.mission.to_ned(NedFrame::new(f.origin).to_geodetic(f.local));
        Some(VehicleState {
            sysid,
            lifecycle: f.lifecycle,
            autopilot: Some(f.autopilot),
            custom_mode: None,
            mode: String::new(),
            armed: f.armed,
            position_m: Some([p.x, p.y, p.z]),
            velocity_mps: Some([0.0; 3]),
            telemetry_age_s: Some(f.telemetry_age_s),
            heartbeat_age_s: Some(0.0),
            origin: Some(f.origin),
            origin_source: None,
            height_m: f.armed.then_some(-f.local.z),
            last_statustext: f.statustext.clone(),
            last_statustext_age_s: f.statustext.as_ref().map(|_| f.statustext_age_s),
            operation: f.launch.filter(|_| !f.reported_done).map(|_| Operation::Launch),
            estimate: None,
            gps: f.gps,
            gcs_failsafe: f.gcs_failsafe.map(|value| swarmcore::link::session::ParamValue {
                name: f.autopilot.gcs_failsafe_param(),
                value,
            }),
            counters: SessionCounters::default(),
            fence: f.fence.clone(),
            battery: f.battery_pct.map(|p| swarmcore::link::session::Battery {
                voltage_v: 11.0 + 1.6 * f64::from(p) / 100.0,
                current_a: Some(10.0),
                consumed_mah: None,
                remaining_pct: Some(p),
                at_s: 0.0,
            }),
        })
    }
    fn drain_events(&mut self) -> Vec<(u8, SessionEvent)> {
        std::mem::take(&mut self.events)
    }
    fn set_mission_frame(&mut self, frame: NedFrame) {
        self.mission = frame;
    }
    fn carry_fence(&mut self, _now_s: f64, fence: &FenceSpec) {
        self.fence = Some(fence.clone());
        for f in self.v.values_mut() {
            f.fence = Some(FenceState::Uploading { step: "uploading the polygon" });
        }
    }
    fn launch(&mut self, sysid: u8, now_s: f64, alt_m: f64) -> Result<(), VehicleError> {
        let f = self.v.get_mut(&sysid).ok_or(VehicleError::Unknown(sysid))?;
        f.armed = true;
        f.lifecycle = Lifecycle::Armed;
        f.launch = Some((now_s, alt_m));
        self.launched.push(sysid);
        Ok(())
    }
    fn take_control(&mut self, sysid: u8, _: f64) -> Result<(), VehicleError> {
        let f = self.v.get_mut(&sysid).ok_or(VehicleError::Unknown(sysid))?;
        if !f.armed || -f.local.z <= 1.0 {
            return Err(OperationError::NotFlying(format!("at {:.1} m", -f.local.z)).into());
        }
        f.lifecycle = Lifecycle::InSwarm;
        self.taken.push(sysid);
        self.events.push((sysid, SessionEvent::OperationFinished { op: Operation::Launch, result: Ok(()) }));
        Ok(())
    }
    fn hold_mode(&mut self, sysid: u8, _: f64) -> Result<(), VehicleError> {
        self.held.push(sysid);
        Ok(())
    }
    fn land(&mut self, sysid: u8, _: f64) -> Result<(), VehicleError> {
        self.landed.push(sysid);
        Ok(())
    }
    fn rtl(&mut self, sysid: u8, _: f64) -> Result<(), VehicleError> {
        self.rtl.push(sysid);
        Ok(())
    }
    fn kill(&mut self, sysid: u8, _: f64) -> Result<(), VehicleError> {
        if self.kill_refusals > 0 {
            self.kill_refusals -= 1;
            return Err(OperationError::NoHeartbeat.into());
        }
        self.killed.push(sysid);
        Ok(())
    }
    fn rejoin(&mut self, _: u8) {}
    fn setpoint(&mut self, sysid: u8, _: f64, _: Target) -> Result<(), VehicleError> {
        self.setpoints.push(sysid);
        Ok(())
    }
    fn gcs_heartbeat(&mut self, _: f64) {}
}

/// A mission over sysids 1..=n, cruise 10 m, a 140 m square fence.
pub fn config(n: u8, quorum: Option<usize>, origin: bool) -> MissionConfig {
    let mut t =
        String::from("[mission]\nname = \"preflight\"\ntakeoff_stagger_s = 0.5\ntakeoff_timeout_s = 30.0\n");
    if origin {
        t += &format!("origin = [{}, {}, {}]\n", ZURICH[0], ZURICH[1], ZURICH[2]);
    }
    if let Some(q) = quorum {
        t += &format!("quorum = {q}\n");
    }
    t += "[safety]\ngeofence = [[-20.0, -20.0], [-20.0, 120.0], [120.0, 120.0], [120.0, -20.0]]\n";
    t += "[[groups]]\nid = 0\ntarget = [60.0, 60.0]\ncruise_alt_m = 10.0\n";
    for i in 1..=n {
        t += &format!("[[vehicles]]\nsysid = {i}\nendpoint = \"udpin:127.0.0.1:{}\"\n", 14600 + u16::from(i));
    }
    MissionConfig::parse(&t, Path::new("preflight.toml")).expect("mission parses")
}

/// Ticks the mission at 10 Hz until `until` holds or `max_s` passes; every event.
pub fn run(
    m: &mut Mission,
    f: &mut Fleet,
    max_s: f64,
    until: impl Fn(&Mission) -> bool,
) -> Vec<MissionEvent> {
    let mut events = Vec::new();
    for k in 0..(max_s * 10.0) as usize {
        let out = m.tick(f, Vec::new(), k as f64 * 0.1);
        events.extend(out.events);
        if until(m) {
            break;
        }
    }
    events
}

pub fn mission(cfg: MissionConfig) -> Mission {
    let swarm = Swarm::new(cfg.controller.clone(), World::default());
    Mission::new(cfg, swarm, StartMode::Auto, 0.0)
}

pub fn zurich() -> Geodetic {
    Geodetic::new(ZURICH[0], ZURICH[1], ZURICH[2])
}

/// Vehicles 1 and 2 on the ground, 6 m apart; 3 already armed, 12 m up
/// (a restarted commander finds it flying on its failsafe, or a pilot's).
pub fn two_on_the_ground_one_flying() -> Fleet {
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    f.add_at(2, 0.0, 6.0);
    f.add_at(3, 0.0, 12.0);
    f.already_flying(3, 12.0);
    f
}

/// One operator command, applied on the tick at `t_s`; its reply.
pub fn command(
    m: &mut Mission,
    f: &mut Fleet,
    c: swarmcore::api::status::Command,
    t_s: f64,
) -> Result<serde_json::Value, swarmcore::api::status::CommandError> {
    let (tx, mut rx) = tokio::sync::oneshot::channel();
    m.tick(f, vec![swarmcore::api::status::CommandRequest { command: c, reply: tx }], t_s);
    rx.try_recv().expect("a reply on the tick it was applied")
}
