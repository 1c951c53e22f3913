//! The offline driver: kinematic quadrotors at a fixed physics step, the
//! controller at its own rate, scheduled events, a recorder.
//!
//! Time is simulated (`t = step_index * step_s`), never read from a clock,
//! so a run is bit-for-bit repeatable for a given scenario and seed.

use super::adapter;
use super::scenario::{EventConfig, Scenario, ScenarioError};
use crate::frame::{Vec2, Vec3};
use crate::report::{Event, ReportError, RunRecorder, Summary, TickRecord};
use crate::sim::quad::{Quad, QuadTarget};
use crate::swarm::{GroupId, GroupPhase, Setpoint, SwarmError, UavId, UavState};
use crate::world::World;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::io::{IsTerminal, Write};
use std::path::Path;

/// Why a run could not be carried out.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The scenario file is unusable.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The recorder could not write the run folder.
    #[error(transparent)]
    Report(#[from] ReportError),
    /// The controller refused a scheduled operation or the set-up.
    #[error("{}: {what}: {source}", scenario.display())]
    Swarm {
        /// The scenario file.
        scenario: std::path::PathBuf,
        /// Which operation, e.g. `event[2] (fail at 200 s)`.
        what: String,
        /// The controller's reason.
        source: SwarmError,
    },
}

/// What a run writes and shows, beside its scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct SimRunOptions {
    /// Write `state.jsonl` (decimated by `sim.state_every_s`).
    pub write_state: bool,
    /// Write the SVG plots.
    pub plots: bool,
    /// Show a carriage-return progress line on stderr (only when it is a
    /// terminal).
    pub progress: bool,
}

impl Default for SimRunOptions {
    fn default() -> Self {
        Self { write_state: true, plots: true, progress: true }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Status {
    /// Flying under the controller (or waiting for a group: holds).
    Active,
    /// Failed: frozen where it failed, out of the controller's view.
    Failed,
    /// Released: holds its position, out of the controller's view.
    Released,
}

struct Vehicle {
    id: UavId,
    quad: Quad,
    target: QuadTarget,
    status: Status,
    setpoint: Option<Setpoint>,
}

/// The map extent for plots and the wavefront: the scenario's `bounds`, or
/// the obstacles, starts and every target with a 10% margin.
pub fn scenario_bounds(s: &Scenario, world: &World) -> [f64; 4] {
    if let Some(b) = s.bounds {
        return b;
    }
    let mut pts: Vec<Vec2> = s.uavs.iter().map(|u| Vec2::new(u.start[0], u.start[1])).collect();
    pts.extend(s.groups.iter().map(|g| Vec2::new(g.target[0], g.target[1])));
    if let Some(k) = &s.kmeans {
        pts.extend(k.targets.iter().map(|t| Vec2::new(t[0], t[1])));
    }
    for e in &s.events {
        if let EventConfig::Dispatch { target, .. } | EventConfig::SetTarget { target, .. } = e {
            pts.push(Vec2::new(target[0], target[1]));
        }
    }
    let (mut lo, mut hi) = (Vec2::repeat(f64::INFINITY), Vec2::repeat(f64::NEG_INFINITY));
    for p in &pts {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    if let Some(b) = world.bounds() {
        lo = lo.inf(&b.min);
        hi = hi.sup(&b.max);
    }
    let m = 0.1 * (hi - lo).max().max(10.0);
    [lo.x - m, lo.y - m, hi.x + m, hi.y + m]
}

/// Runs `scenario` and writes its run folder `out`; returns the summary.
pub fn run(scenario: &Scenario, out: &Path, opts: &SimRunOptions) -> Result<Summary, SimError> {
    let world = World::from_config_at(&scenario.world, &scenario.path, scenario.base_dir(), None)?;
    let sp = &scenario.sim;
    let swarm_err = |what: String| {
        let path = scenario.path.clone();
        move |source| SimError::Swarm { scenario: path, what, source }
    };

    // Start positions, seeded jitter.
    let mut rng = ChaCha8Rng::seed_from_u64(sp.seed);
    let plan = adapter::initial_groups(scenario);
    let default_alt = scenario.controller.default_cruise_alt_m;
    let mut vehicles: Vec<Vehicle> = scenario
        .uavs
        .iter()
        .map(|u| {
            let mut p = Vec2::new(u.start[0], u.start[1]);
            if sp.start_jitter_m > 0.0 {
                p.x += rng.random_range(-sp.start_jitter_m..=sp.start_jitter_m);
                p.y += rng.random_range(-sp.start_jitter_m..=sp.start_jitter_m);
            }
            let alt = u
                .alt_m
                .or_else(|| plan.iter().find(|g| g.uavs.contains(&u.id)).map(|g| g.alt_m))
                .unwrap_or(default_alt);
            let pos = Vec3::new(p.x, p.y, -alt);
            Vehicle {
                id: u.id,
                quad: Quad::new(scenario.quad, pos),
                target: QuadTarget::Position(pos),
                status: Status::Active,
                setpoint: None,
            }
        })
        .collect();
    // Lookup from id to vehicle index.
    let mut by_id: Vec<(UavId, usize)> = vehicles.iter().enumerate().map(|(k, v)| (v.id, k)).collect();
    by_id.sort_unstable();
    let index_of = |id: UavId| by_id.binary_search_by_key(&id, |(i, _)| *i).ok().map(|k| by_id[k].1);

    let bounds = scenario_bounds(scenario, &world);
    let raster_alt = plan.first().map_or(default_alt, |g| g.alt_m);
    let mut ropts = scenario.recorder_options();
    if !opts.write_state {
        ropts.state_every_s = None;
    }
    ropts.plots = opts.plots;
    let arrival_r = ropts.arrival_radius_m;
    let mut rec = RunRecorder::create(out, &scenario.name, ropts, &world, bounds, raster_alt)?;

    let states0: Vec<UavState> =
        vehicles.iter().map(|v| UavState { id: v.id, pos: v.quad.pos, vel: v.quad.vel }).collect();
    let mut swarm = adapter::build(scenario, world.clone(), &plan, &states0)
        .map_err(swarm_err("set-up ([[group]] / [kmeans])".into()))?;

    let mut events: Vec<(usize, &EventConfig)> = scenario.events.iter().enumerate().collect();
    events.sort_by(|a, b| a.1.t_s().total_cmp(&b.1.t_s()));
    let mut next_event = 0usize;

    let ctrl_every = ((1.0 / (sp.control_hz * sp.step_s)).round() as u64).max(1);
    let steps = (sp.duration_s / sp.step_s).ceil() as u64;
    let tty = opts.progress && std::io::stderr().is_terminal();
    let mut states: Vec<UavState> = Vec::with_capacity(vehicles.len());
    let mut all_states: Vec<UavState> = Vec::with_capacity(vehicles.len());
    let mut tick = TickRecord::default();
    let mut fills_seen = 0usize;
    let mut stalled_prev: Vec<GroupId> = Vec::new();
    let mut stalled_now: Vec<GroupId> = Vec::new();
    let mut arrived_since: Option<f64> = None;
    let mut last_progress = f64::NEG_INFINITY;

    for k in 0..=steps {
        let t = k as f64 * sp.step_s;
        if k % ctrl_every == 0 {
            // Scheduled operations.
            while next_event < events.len() && events[next_event].1.t_s() <= t + 1e-9 {
                let (i, e) = events[next_event];
                next_event += 1;
                let what = format!("event[{i}] ({} at {} s)", adapter::kind(e), e.t_s());
                for ev in adapter::apply(&mut swarm, e).map_err(swarm_err(what))? {
                    if let Event::Fail { uav } | Event::Release { uav } = ev {
                        if let Some(ix) = index_of(uav) {
                            let v = &mut vehicles[ix];
                            v.status = if matches!(ev, Event::Fail { .. }) {
                                Status::Failed
                            } else {
                                Status::Released
                            };
                            v.setpoint = None;
                            v.target = QuadTarget::Position(v.quad.pos);
                        }
                    }
                    rec.record_event(t, ev)?;
                }
            }

            // Controller tick.
            states.clear();
            states.extend(vehicles.iter().filter(|v| v.status == Status::Active).map(|v| UavState {
                id: v.id,
                pos: v.quad.pos,
                vel: v.quad.vel,
            }));
            let setpoints = swarm.tick(&states, t);
            for v in vehicles.iter_mut() {
                v.setpoint = None;
            }
            for s in &setpoints {
                if let Some(ix) = index_of(s.id) {
                    let v = &mut vehicles[ix];
                    if v.status == Status::Active && s.pos.iter().chain(s.vel.iter()).all(|x| x.is_finite()) {
                        v.target = QuadTarget::PositionVelocity(s.pos, s.vel);
                        v.setpoint = Some(*s);
                    }
                }
            }

            // Fills and stalls the controller reports.
            let snap = swarm.snapshot();
            for f in snap.fills.iter().skip(fills_seen) {
                rec.record_event(
                    t,
                    Event::FillPlaced { center: f.center, radius_m: f.radius_m, group: Some(f.group) },
                )?;
            }
            fills_seen = snap.fills.len();
            stalled_now.clear();
            stalled_now.extend(snap.groups.iter().filter(|g| g.phase == GroupPhase::Stalled).map(|g| g.id));
            for g in &stalled_now {
                if !stalled_prev.contains(g) {
                    rec.record_event(t, Event::Stall { group: *g, uav: None })?;
                }
            }
            std::mem::swap(&mut stalled_prev, &mut stalled_now);

            // Record every vehicle, failed ones at their last position, the
            // way the commander records its fleet.
            all_states.clear();
            all_states.extend(vehicles.iter().map(|v| UavState {
                id: v.id,
                pos: v.quad.pos,
                vel: v.quad.vel,
            }));
            tick.fill_from_swarm(t, &all_states, &setpoints, &snap);
            // Clearance to the real obstacles: a UAV beside (or inside) a virtual
            // fill has not hit anything.
            rec.record_tick(&mut tick, &world)?;
            let groups = &tick.groups;

            // Stop once everyone has arrived and nothing is pending.
            let all_in = tick.uavs.iter().filter(|u| u.live).all(|u| {
                u.group
                    .and_then(|g| groups.iter().find(|x| x.id == g))
                    .is_some_and(|g| (u.pos.xy() - g.target).norm() <= arrival_r)
            }) && tick.uavs.iter().any(|u| u.live);
            if all_in && next_event >= events.len() {
                let since = *arrived_since.get_or_insert(t);
                if sp.stop_on_arrival && t - since >= sp.arrival_hold_s {
                    break;
                }
            } else {
                arrived_since = None;
            }
            if tty && t - last_progress >= 5.0 {
                last_progress = t;
                let live = tick.uavs.iter().filter(|u| u.live).count();
                let mut e = std::io::stderr().lock();
                let _ = write!(
                    e,
                    "\r{}: t = {:6.1} / {:.0} s, {} UAVs live, {} groups   ",
                    scenario.name,
                    t,
                    sp.duration_s,
                    live,
                    groups.len()
                );
                let _ = e.flush();
            }
        }

        // Physics.
        for v in vehicles.iter_mut() {
            match v.status {
                Status::Failed => {}
                _ => v.quad.step(&v.target, sp.step_s),
            }
        }
    }
    if tty {
        eprintln!();
    }
    Ok(rec.finish(&world)?)
}
