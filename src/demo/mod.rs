//! The built-in demo, as a library call so the CLI and the tests run the
//! same thing: built-in autopilots in-process (each with its own home, so
//! its own EKF origin), the commander against them over loopback UDP, a
//! mission file (default `configs/demo.toml`, or a paper scenario), a link
//! cut halfway, and the commander's own shutdown (every vehicle to its hold
//! mode) at the end.
//!
//! It sits above `commander`, `sim` and `emulator` because it wires all three
//! together; none of them knows it.

pub mod cli;

use crate::api::status::Status;
use crate::autopilot::Autopilot;
use crate::clock::ScaledClock;
use crate::commander::config::{Endpoint, GroupConfig, MissionConfig, VehicleConfig};
use crate::commander::service::{self, CommanderError, Handle, RunOptions, RunReport};
use crate::emulator::fault::FaultConfig;
use crate::emulator::fleet::{EmulatedFleet, EmulatedFleetConfig, EmulatedTransport, EmulatedVehicleConfig};
use crate::emulator::vehicle::VehicleSpec;
use crate::frame::{Geodetic, NedFrame, Vec2, Vec3};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// The demo's mission file, found from the working directory or the crate.
pub fn default_config_path() -> PathBuf {
    let local = PathBuf::from("configs/demo.toml");
    if local.exists() {
        local
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/demo.toml")
    }
}

/// Errors of setting the demo up.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The mission file, or the map or scenario it names, is bad.
    #[error(transparent)]
    File(#[from] crate::files::FileError),
    /// The built-in fleet could not start.
    #[error(transparent)]
    Sitl(#[from] crate::emulator::fleet::SitlError),
    /// The commander could not start.
    #[error(transparent)]
    Commander(#[from] CommanderError),
    /// Something else about the set-up.
    #[error("{0}")]
    Setup(String),
}

/// A link fault the demo injects.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DemoFault {
    /// Fly clean.
    None,
    /// Cut this sysid's link when the swarm is halfway (by distance to target).
    CutHalfway(u8),
}

/// How the demo runs.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// The mission file.
    pub config: PathBuf,
    /// A paper scenario (configs/paper/*.toml) whose map, starts and targets to fly.
    pub scenario: Option<PathBuf>,
    /// Number of vehicles (ignored with a scenario: it names its UAVs).
    pub vehicles: usize,
    /// Which autopilot the built-in vehicles imitate.
    pub autopilot: Autopilot,
    /// The fault to inject.
    pub fault: DemoFault,
    /// Clock speed-up for fleet and commander together.
    pub speedup: f64,
    /// Run folder.
    pub out_dir: PathBuf,
    /// API address (port 0: any free port; `None`: no API).
    pub api: Option<SocketAddr>,
    /// Live status line on stderr.
    pub status_line: bool,
    /// Give up after this much mission time, seconds (with a scenario, at
    /// least its `[sim] duration_s`).
    pub max_mission_s: f64,
    /// Hold this long after the mission is done before shutting down, seconds.
    pub hold_after_s: f64,
    /// Render SVG plots.
    pub plots: bool,
    /// Extra vehicles configured `late`: their built-in autopilots start
    /// with the link cut, so the commander hears them only when a test
    /// restores it (`set_link_cut(false)`).
    pub late: Vec<u8>,
    /// Vehicles given their own home instead of a spot on the demo's
    /// field (tests: a home in the wrong place, which the pre-flight check
    /// must refuse).
    pub homes: Vec<(u8, Geodetic)>,
    /// A last change to the mission before it starts (tests: quorum,
    /// timeouts, end action).
    pub tweak: Option<fn(&mut MissionConfig)>,
    /// Told the API's bound address once it listens (the CLI prints the
    /// live view's URL; the library prints nothing).
    pub on_api: Option<fn(SocketAddr)>,
    /// Cancelled by the first SIGINT / SIGTERM: the demo stops the way the
    /// commander always stops, every vehicle to its hold mode.
    pub stop: CancellationToken,
}

impl DemoOptions {
    /// The README's demo: 3 ArduPilot-like vehicles, a link cut halfway, real time.
    pub fn new(out_dir: PathBuf) -> Self {
        Self {
            config: default_config_path(),
            scenario: None,
            vehicles: 3,
            autopilot: Autopilot::ArduPilot,
            fault: DemoFault::CutHalfway(3),
            speedup: 1.0,
            out_dir,
            api: Some(SocketAddr::from(([127, 0, 0, 1], 0))),
            status_line: true,
            max_mission_s: 240.0,
            hold_after_s: 1.0,
            plots: true,
            late: Vec::new(),
            homes: Vec::new(),
            tweak: None,
            on_api: None,
            stop: CancellationToken::new(),
        }
    }
}

/// A running demo: the fleet (for fault injection and checks) and the commander.
pub struct Running {
    /// The built-in vehicles.
    pub fleet: EmulatedFleet,
    /// The commander.
    pub commander: Handle,
    /// Cancels the commander (shutdown path: hold modes).
    pub cancel: CancellationToken,
    /// Cancels the fleet (after the commander is done).
    pub fleet_cancel: CancellationToken,
    /// The mission as flown.
    pub config: MissionConfig,
    /// The shared clock.
    pub clock: ScaledClock,
}

/// Spreads a scenario's start points about their centroid so no two are
/// closer than `min_m` (the controller's braking distance). The paper's
/// scenarios start their UAVs exactly 3 m apart, the offline simulator's
/// layout under its 2 m safety distance; flown live with `[safety]
/// min_separation_m = 3`, vehicles standing there are a breach (2.996 m
/// after the geodetic round trip) before the first setpoint.
fn spread_starts(starts: &mut [(u8, Vec2)], min_m: f64) {
    let mut closest = f64::INFINITY;
    for (i, a) in starts.iter().enumerate() {
        for b in &starts[i + 1..] {
            closest = closest.min((a.1 - b.1).norm());
        }
    }
    if !(closest > 1e-6 && closest < min_m && min_m.is_finite()) {
        return;
    }
    let n = starts.len() as f64;
    let centroid = starts.iter().fold(Vec2::zeros(), |c, (_, p)| c + p) / n;
    let scale = min_m / closest;
    for (_, p) in starts.iter_mut() {
        *p = centroid + (*p - centroid) * scale;
    }
}

/// The mission of a paper scenario: its controller (with the demo's speed,
/// arrival radius and live floors), world, groups and UAVs, a geofence
/// around its bounds; returns the starts, spread to the braking distance.
fn scenario_mission(cfg: &mut MissionConfig, sc: &Path) -> Result<Vec<(u8, Vec2)>, DemoError> {
    let mut starts: Vec<(u8, Vec2)> = Vec::new();
    let s = crate::sim::scenario::Scenario::load(sc)?;
    let v_max = cfg.controller.v_max_mps;
    let arrival = cfg.controller.arrival_radius_m;
    cfg.controller = s.controller.clone();
    cfg.controller.v_max_mps = v_max;
    cfg.controller.arrival_radius_m = arrival;
    cfg.apply_safety_to_controller();
    cfg.world = s.world.clone();
    cfg.path = s.path.clone();
    cfg.mission.name = format!("demo: {}", s.name);
    cfg.groups = s
        .groups
        .iter()
        .enumerate()
        .map(|(i, g)| GroupConfig {
            id: i as u32,
            target: Vec2::new(g.target[0], g.target[1]),
            cruise_alt_m: g.alt_m.unwrap_or(cfg.controller.default_cruise_alt_m),
        })
        .collect();
    for u in &s.uavs {
        let id =
            u8::try_from(u.id).map_err(|_| DemoError::Setup(format!("UAV id {} is not a sysid", u.id)))?;
        starts.push((id, Vec2::new(u.start[0], u.start[1])));
    }
    spread_starts(&mut starts, cfg.controller.min_separation_m);
    cfg.vehicles = s
        .uavs
        .iter()
        .map(|u| {
            let group = s.groups.iter().position(|g| g.uavs.contains(&u.id)).unwrap_or(0) as u32;
            VehicleConfig {
                sysid: u.id as u8,
                endpoint: Endpoint::UdpOut(SocketAddr::from(([127, 0, 0, 1], 1))),
                group,
                late: false,
                autopilot: None,
            }
        })
        .collect();
    // A scenario's geofence: its bounds, widened.
    if let Some(b) = s.bounds {
        let m = 15.0;
        cfg.safety.geofence =
            vec![[b[0] - m, b[1] - m], [b[0] - m, b[3] + m], [b[2] + m, b[3] + m], [b[2] + m, b[1] - m]];
    }
    Ok(starts)
}

/// The demo mission's `n` vehicles on a small field of bases; returns the starts.
fn default_fleet(cfg: &mut MissionConfig, n: usize) -> Vec<(u8, Vec2)> {
    let mut starts: Vec<(u8, Vec2)> = Vec::new();
    let group = cfg.groups.first().map(|g| g.id).unwrap_or(0);
    let template = cfg.vehicles.first().cloned();
    cfg.vehicles = (0..n)
        .map(|i| VehicleConfig {
            sysid: (i + 1) as u8,
            endpoint: Endpoint::UdpOut(SocketAddr::from(([127, 0, 0, 1], 1))),
            group: template.as_ref().map(|t| t.group).unwrap_or(group),
            late: false,
            autopilot: None,
        })
        .collect();
    // A field of bases 5 m apart, rows of three (the README's demo) or, for
    // a bigger fleet, a square, growing south of the origin.
    let cols = ((n as f64).sqrt().ceil() as usize).max(3);
    for i in 0..n {
        starts.push(((i + 1) as u8, Vec2::new((i / cols) as f64 * -5.0, (i % cols) as f64 * 5.0)));
    }
    // The group's formation settles about its target over its arrival
    // spread (a group of 100: about 40 m round it): that disc must fit
    // inside the fence too, or the members pressed against the fence are
    // held there by the safety envelope and not by the controller.
    let mut room: Vec<(u8, Vec2)> = starts.clone();
    let spread = cfg.controller.formation_spread_m(n) + cfg.controller.arrival_radius_m;
    for g in &cfg.groups {
        for k in 0..16 {
            let a = std::f64::consts::TAU * k as f64 / 16.0;
            room.push((0, g.target + Vec2::new(a.cos(), a.sin()) * spread));
        }
    }
    widen_fence_to_bases(cfg, &room);
    starts
}

/// A big built-in fleet's field of bases (and its formation about the
/// target) reaches beyond the demo's geofence, and the pre-flight check
/// would refuse every vehicle standing outside it: the fence (its bounding
/// box) is widened to take the points with room to spare, and the log says
/// so.
fn widen_fence_to_bases(cfg: &mut MissionConfig, starts: &[(u8, Vec2)]) {
    let fence = &cfg.safety.geofence;
    if fence.len() < 3 || starts.is_empty() {
        return;
    }
    let room = cfg.safety.geofence_margin_m.max(0.0) + 5.0;
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in fence {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let inside = |q: &Vec2| (0..2).all(|k| q[k] - room >= lo[k] && q[k] + room <= hi[k]);
    if starts.iter().all(|(_, q)| inside(q)) {
        return;
    }
    for (_, q) in starts {
        for k in 0..2 {
            lo[k] = lo[k].min(q[k] - room);
            hi[k] = hi[k].max(q[k] + room);
        }
    }
    tracing::warn!(
        "demo: the field of bases and the formation at the target ({} points) reach beyond the geofence: widened to north {:.0}..{:.0} m, east {:.0}..{:.0} m",
        starts.len(),
        lo[0],
        hi[0],
        lo[1],
        hi[1]
    );
    cfg.safety.geofence = vec![[lo[0], lo[1]], [lo[0], hi[1]], [hi[0], hi[1]], [hi[0], lo[1]]];
}

/// The most built-in vehicles a demo flies (sysids 1-200; late joiners and
/// the commander's own 255 stay free).
pub const MAX_DEMO_VEHICLES: usize = 200;

/// The late joiners (`late`: sysids) as vehicles of the first group, their
/// starts west of the field, 5 m apart.
fn add_late_joiners(
    cfg: &mut MissionConfig,
    late: &[u8],
    starts: &mut Vec<(u8, Vec2)>,
) -> Result<(), DemoError> {
    for (k, id) in late.iter().enumerate() {
        if cfg.vehicles.iter().any(|v| v.sysid == *id) {
            return Err(DemoError::Setup(format!("late vehicle {id} is already in the mission")));
        }
        let group = cfg.groups.first().map(|g| g.id).unwrap_or(0);
        cfg.vehicles.push(VehicleConfig {
            sysid: *id,
            endpoint: Endpoint::UdpOut(SocketAddr::from(([127, 0, 0, 1], 1))),
            group,
            late: true,
            autopilot: None,
        });
        starts.push((*id, Vec2::new(-10.0, k as f64 * 5.0)));
    }
    Ok(())
}

/// Builds the mission (file or scenario), starts the fleet and the commander.
/// `late` lists sysids configured as late joiners (their vehicles start too).
pub async fn launch(opts: &DemoOptions, tracker: &TaskTracker) -> Result<Running, DemoError> {
    let mut cfg = MissionConfig::load(&opts.config)?;
    let mut starts = match &opts.scenario {
        Some(sc) => scenario_mission(&mut cfg, sc)?,
        None if (1..=MAX_DEMO_VEHICLES).contains(&opts.vehicles) => default_fleet(&mut cfg, opts.vehicles),
        None => {
            return Err(DemoError::Setup(format!(
                "--vehicles {}: the demo flies 1 to {MAX_DEMO_VEHICLES} built-in vehicles",
                opts.vehicles
            )))
        }
    };
    add_late_joiners(&mut cfg, &opts.late, &mut starts)?;
    if let DemoFault::CutHalfway(id) = opts.fault {
        if !cfg.vehicles.iter().any(|v| v.sysid == id) {
            return Err(DemoError::Setup(format!("no vehicle {id} to cut")));
        }
    }
    cfg.mission.exit_when_done = false;
    if let Some(t) = opts.tweak {
        t(&mut cfg);
    }
    let origin = cfg
        .mission
        .origin
        .map(|o| o.geodetic())
        .ok_or_else(|| DemoError::Setup("the demo's mission file needs [mission] origin".into()))?;
    let frame = NedFrame::new(origin);
    let clock = ScaledClock::with_speedup(opts.speedup);
    let fleet_cancel = CancellationToken::new();
    let fleet_cfg = EmulatedFleetConfig {
        vehicles: starts
            .iter()
            .map(|(id, p)| EmulatedVehicleConfig {
                spec: VehicleSpec::new(
                    *id,
                    opts.autopilot,
                    opts.homes
                        .iter()
                        .find(|(h, _)| h == id)
                        .map_or_else(|| frame.to_geodetic(Vec3::new(p.x, p.y, 0.0)), |(_, g)| *g),
                ),
                transport: EmulatedTransport::Listen { bind: SocketAddr::from(([127, 0, 0, 1], 0)) },
                faults: FaultConfig::default(),
                seed: u64::from(*id),
            })
            .collect(),
        clock,
    };
    let fleet = EmulatedFleet::spawn(fleet_cfg, fleet_cancel.clone()).await?;
    for h in fleet.handles() {
        if opts.late.contains(&h.sysid) {
            h.set_link_cut(true);
        }
        if let Some(v) = cfg.vehicles.iter_mut().find(|v| v.sysid == h.sysid) {
            v.endpoint = Endpoint::UdpOut(h.local_addr);
        }
    }
    let cancel = CancellationToken::new();
    let mut ro = RunOptions::new(opts.out_dir.clone());
    ro.clock = clock;
    ro.status_line = opts.status_line;
    ro.plots = opts.plots;
    cfg.api.enabled = opts.api.is_some();
    ro.api_bind = opts.api;
    let commander = service::start(cfg.clone(), ro, cancel.clone(), tracker).await?;
    Ok(Running { fleet, commander, cancel, fleet_cancel, config: cfg, clock })
}

/// The mean distance to target of the vehicles in a group.
pub fn mean_distance(st: &Status) -> Option<f64> {
    let d: Vec<f64> = st.vehicles.iter().filter_map(|v| v.distance_to_target_m).collect();
    (!d.is_empty()).then(|| d.iter().sum::<f64>() / d.len() as f64)
}

/// What the demo did.
pub struct DemoReport {
    /// The commander's report (summary, events, shutdown).
    pub run: RunReport,
    /// Mission time of the injected link cut, if one happened.
    pub cut_at_s: Option<f64>,
    /// The final custom_mode of every built-in vehicle: (sysid, mode, armed).
    pub final_modes: Vec<(u8, u32, bool)>,
    /// True when the mission reached `done` before the time limit.
    pub completed: bool,
}

/// Runs the whole demo to the end.
pub async fn run(opts: DemoOptions) -> Result<DemoReport, DemoError> {
    let tracker = TaskTracker::new();
    let r = launch(&opts, &tracker).await?;
    if let (Some(tell), Some(addr)) = (opts.on_api, r.commander.api_addr) {
        tell(addr);
    }
    // A paper scenario says how long its flight may take (the concave trap's
    // escape varies by a minute or more between runs); never less than asked.
    let max_mission_s = match &opts.scenario {
        Some(sc) => crate::sim::scenario::Scenario::load(sc)
            .map_or(opts.max_mission_s, |s| opts.max_mission_s.max(s.sim.duration_s)),
        None => opts.max_mission_s,
    };
    let mut status = r.commander.status.clone();
    let mut initial: Option<f64> = None;
    let mut cut_at_s = None;
    let mut done_at: Option<f64> = None;
    let mut completed = false;
    let wall_limit = r.clock.to_wall(Duration::from_secs_f64(max_mission_s)) + Duration::from_secs(5);
    let deadline = tokio::time::Instant::now() + wall_limit;
    loop {
        let changed = tokio::select! {
            c = tokio::time::timeout_at(deadline, status.changed()) => c,
            _ = opts.stop.cancelled() => {
                tracing::warn!("demo interrupted: holding every vehicle");
                break;
            }
        };
        if !matches!(changed, Ok(Ok(()))) {
            break;
        }
        let st = status.borrow_and_update().clone();
        let t = st.mission.t_s;
        if st.mission.phase == "flying" {
            if let Some(d) = mean_distance(&st) {
                let d0 = *initial.get_or_insert(d);
                if let DemoFault::CutHalfway(id) = opts.fault {
                    if cut_at_s.is_none() && d < d0 / 2.0 {
                        if let Some(h) = r.fleet.handles().iter().find(|h| h.sysid == id) {
                            h.set_link_cut(true);
                            cut_at_s = Some(t);
                            tracing::warn!(
                                sysid = id,
                                t_s = t,
                                "demo: cutting the link of one vehicle halfway"
                            );
                        }
                    }
                }
            }
        }
        if st.mission.phase == "done" && done_at.is_none() {
            done_at = Some(t);
            completed = true;
        }
        if st.mission.phase == "aborted" {
            break;
        }
        if let Some(d) = done_at {
            if t - d >= opts.hold_after_s {
                break;
            }
        }
        if t > max_mission_s {
            break;
        }
    }
    finish(r, cut_at_s, completed, &tracker).await
}

/// Stops a running demo the way an operator's SIGINT does (every controlled
/// vehicle to its hold mode), then the fleet; collects the report.
pub async fn finish(
    r: Running,
    cut_at_s: Option<f64>,
    completed: bool,
    tracker: &TaskTracker,
) -> Result<DemoReport, DemoError> {
    r.cancel.cancel();
    let run = match tokio::time::timeout(Duration::from_secs(60), r.commander.task).await {
        Ok(Ok(rep)) => rep,
        Ok(Err(e)) => return Err(DemoError::Setup(format!("the commander task failed: {e}"))),
        Err(_) => return Err(DemoError::Setup("the commander did not stop within 60 s".into())),
    };
    // Let the vehicles publish their last state, then read their modes.
    r.clock.sleep(Duration::from_millis(300)).await;
    let final_modes = r
        .fleet
        .handles()
        .iter()
        .map(|h| {
            let s = h.state();
            (h.sysid, s.custom_mode, s.armed)
        })
        .collect();
    r.fleet_cancel.cancel();
    tracker.close();
    let _ = tokio::time::timeout(Duration::from_secs(5), tracker.wait()).await;
    let _ = tokio::time::timeout(Duration::from_secs(5), r.fleet.join()).await;
    Ok(DemoReport { run, cut_at_s, final_modes, completed })
}
