//! The offline driver: kinematic quadrotors at a fixed physics step, the
//! controller at its own rate, scheduled events, a recorder.
//!
//! Time is simulated (`t = step_index * step_s`), never read from a clock,
//! so a run is bit-for-bit repeatable for a given scenario and seed.

use super::adapter;
use super::scenario::{EventConfig, Scenario, ScenarioError};
use crate::frame::{Vec2, Vec3};
use crate::quad::{Quad, QuadTarget};
use crate::report::{self, Event, ReportError, RunRecorder, Summary, TickRecord};
use crate::swarm::{Setpoint, Swarm, SwarmError, UavId, UavState};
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
    /// A scenario built in code could not be laid out.
    #[error("{0}")]
    Setup(String),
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
    let plan = adapter::initial_groups(scenario);
    let vehicles = start_vehicles(scenario, &plan);
    let rec = start_recorder(scenario, out, opts, &world, &plan)?;
    let states0: Vec<UavState> =
        vehicles.iter().map(|v| UavState { id: v.id, pos: v.quad.pos, vel: v.quad.vel }).collect();
    let swarm = adapter::build(scenario, world.clone(), &plan, &states0)
        .map_err(swarm_err(scenario, "set-up ([[group]] / [kmeans])".into()))?;
    let mut flight = Flight::new(scenario, opts, world, vehicles, swarm, rec);
    let sp = &scenario.sim;
    let ctrl_every = ((1.0 / (sp.control_hz * sp.step_s)).round() as u64).max(1);
    let steps = (sp.duration_s / sp.step_s).ceil() as u64;
    for k in 0..=steps {
        let t = k as f64 * sp.step_s;
        if k % ctrl_every == 0 && flight.control(t)? == Next::Stop {
            break;
        }
        flight.physics(sp.step_s);
    }
    if flight.tty {
        eprintln!();
    }
    let Flight { rec, world, .. } = flight;
    Ok(rec.finish(&world)?)
}

/// Maps a controller refusal of `what` to a [`SimError`] naming the scenario.
fn swarm_err(scenario: &Scenario, what: String) -> impl FnOnce(SwarmError) -> SimError {
    let path = scenario.path.clone();
    move |source| SimError::Swarm { scenario: path, what, source }
}

/// Every UAV at its start (seeded jitter), at its group's altitude.
fn start_vehicles(scenario: &Scenario, plan: &[adapter::PlannedGroup]) -> Vec<Vehicle> {
    let sp = &scenario.sim;
    let mut rng = ChaCha8Rng::seed_from_u64(sp.seed);
    let default_alt = scenario.controller.default_cruise_alt_m;
    scenario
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
        .collect()
}

/// The run folder's recorder, with the scenario's options and what `opts`
/// leaves out.
fn start_recorder(
    scenario: &Scenario,
    out: &Path,
    opts: &SimRunOptions,
    world: &World,
    plan: &[adapter::PlannedGroup],
) -> Result<RunRecorder, SimError> {
    let bounds = scenario_bounds(scenario, world);
    let raster_alt = plan.first().map_or(scenario.controller.default_cruise_alt_m, |g| g.alt_m);
    let mut ropts = scenario.recorder_options();
    if !opts.write_state {
        ropts.state_every_s = None;
    }
    ropts.plots = opts.plots;
    Ok(RunRecorder::create(out, &scenario.name, ropts, world, bounds, raster_alt)?)
}

/// Whether the run goes on after a control step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Next {
    Go,
    Stop,
}

/// One run in flight: the vehicles, the controller, the schedule, the
/// recorder, and the buffers reused from tick to tick.
struct Flight<'a> {
    scenario: &'a Scenario,
    world: World,
    vehicles: Vec<Vehicle>,
    /// Id -> index into `vehicles`, sorted by id.
    by_id: Vec<(UavId, usize)>,
    swarm: Swarm,
    rec: RunRecorder,
    /// The scheduled operations in time order, with their index in the file.
    events: Vec<(usize, &'a EventConfig)>,
    next_event: usize,
    arrival_r: f64,
    tty: bool,
    states: Vec<UavState>,
    all_states: Vec<UavState>,
    tick: TickRecord,
    arrived_since: Option<f64>,
    last_progress: f64,
}

impl<'a> Flight<'a> {
    fn new(
        scenario: &'a Scenario,
        opts: &SimRunOptions,
        world: World,
        vehicles: Vec<Vehicle>,
        swarm: Swarm,
        rec: RunRecorder,
    ) -> Self {
        let mut by_id: Vec<(UavId, usize)> = vehicles.iter().enumerate().map(|(k, v)| (v.id, k)).collect();
        by_id.sort_unstable();
        let mut events: Vec<(usize, &EventConfig)> = scenario.events.iter().enumerate().collect();
        events.sort_by(|a, b| a.1.t_s().total_cmp(&b.1.t_s()));
        let n = vehicles.len();
        Self {
            scenario,
            world,
            vehicles,
            by_id,
            swarm,
            arrival_r: rec.options().arrival_radius_m,
            rec,
            events,
            next_event: 0,
            tty: opts.progress && std::io::stderr().is_terminal(),
            states: Vec::with_capacity(n),
            all_states: Vec::with_capacity(n),
            tick: TickRecord::default(),
            arrived_since: None,
            last_progress: f64::NEG_INFINITY,
        }
    }

    fn index_of(&self, id: UavId) -> Option<usize> {
        self.by_id.binary_search_by_key(&id, |(i, _)| *i).ok().map(|k| self.by_id[k].1)
    }

    /// One control step at `t`: the operations due, the controller's tick,
    /// the records, then whether the run is over.
    fn control(&mut self, t: f64) -> Result<Next, SimError> {
        self.apply_due_events(t)?;
        let setpoints = self.controller_tick(t);
        // What the controller did (stalls, fills, ...), as it reports it.
        for ev in report::swarm_events(&mut self.swarm) {
            self.rec.record_event(t, ev)?;
        }
        self.record_tick(t, &setpoints)?;
        let next = self.arrival(t);
        self.progress(t);
        Ok(next)
    }

    /// Stage 1: the scheduled operations due at `t`, applied and recorded;
    /// a failed or released vehicle leaves the controller's view.
    fn apply_due_events(&mut self, t: f64) -> Result<(), SimError> {
        while self.next_event < self.events.len() && self.events[self.next_event].1.t_s() <= t + 1e-9 {
            let (i, e) = self.events[self.next_event];
            self.next_event += 1;
            let what = format!("event[{i}] ({} at {} s)", adapter::kind(e), e.t_s());
            for ev in adapter::apply(&mut self.swarm, e).map_err(swarm_err(self.scenario, what))? {
                if let Event::Fail { uav } | Event::Release { uav } = ev {
                    if let Some(ix) = self.index_of(uav) {
                        let v = &mut self.vehicles[ix];
                        v.status =
                            if matches!(ev, Event::Fail { .. }) { Status::Failed } else { Status::Released };
                        v.setpoint = None;
                        v.target = QuadTarget::Position(v.quad.pos);
                    }
                }
                self.rec.record_event(t, ev)?;
            }
        }
        Ok(())
    }

    /// Stage 2: the controller's tick over the active vehicles; each one
    /// with a finite setpoint flies to it.
    fn controller_tick(&mut self, t: f64) -> Vec<Setpoint> {
        self.states.clear();
        self.states.extend(self.vehicles.iter().filter(|v| v.status == Status::Active).map(|v| UavState {
            id: v.id,
            pos: v.quad.pos,
            vel: v.quad.vel,
        }));
        let setpoints = self.swarm.tick(&self.states, t);
        for v in self.vehicles.iter_mut() {
            v.setpoint = None;
        }
        for s in &setpoints {
            if let Some(ix) = self.index_of(s.id) {
                let v = &mut self.vehicles[ix];
                if v.status == Status::Active && s.pos.iter().chain(s.vel.iter()).all(|x| x.is_finite()) {
                    v.target = QuadTarget::PositionVelocity(s.pos, s.vel);
                    v.setpoint = Some(*s);
                }
            }
        }
        setpoints
    }

    /// Stage 3: every vehicle recorded, failed ones at their last position,
    /// the way the commander records its fleet; clearance is to the real
    /// obstacles (a UAV beside or inside a virtual fill has hit nothing).
    fn record_tick(&mut self, t: f64, setpoints: &[Setpoint]) -> Result<(), SimError> {
        self.all_states.clear();
        self.all_states.extend(self.vehicles.iter().map(|v| UavState {
            id: v.id,
            pos: v.quad.pos,
            vel: v.quad.vel,
        }));
        self.tick.fill_from_swarm(t, &self.all_states, setpoints, &self.swarm.snapshot());
        self.rec.record_tick(&mut self.tick, &self.world)?;
        Ok(())
    }

    /// Stage 4: stop once every live UAV is within the arrival radius of
    /// its group's target, nothing is pending, and that has held for
    /// `arrival_hold_s`.
    fn arrival(&mut self, t: f64) -> Next {
        let sp = &self.scenario.sim;
        let (uavs, groups) = (&self.tick.uavs, &self.tick.groups);
        let all_in = uavs.iter().filter(|u| u.live).all(|u| {
            u.group
                .and_then(|g| groups.iter().find(|x| x.id == g))
                .is_some_and(|g| g.has_arrived_at(u.pos.xy(), self.arrival_r))
        }) && uavs.iter().any(|u| u.live);
        if all_in && self.next_event >= self.events.len() {
            let since = *self.arrived_since.get_or_insert(t);
            if sp.stop_on_arrival && t - since >= sp.arrival_hold_s {
                return Next::Stop;
            }
        } else {
            self.arrived_since = None;
        }
        Next::Go
    }

    /// The progress line on a terminal, every 5 s of simulated time.
    fn progress(&mut self, t: f64) {
        if !(self.tty && t - self.last_progress >= 5.0) {
            return;
        }
        self.last_progress = t;
        let live = self.tick.uavs.iter().filter(|u| u.live).count();
        let mut e = std::io::stderr().lock();
        let _ = write!(
            e,
            "\r{}: t = {:6.1} / {:.0} s, {} UAVs live, {} groups   ",
            self.scenario.name,
            t,
            self.scenario.sim.duration_s,
            live,
            self.tick.groups.len()
        );
        let _ = e.flush();
    }

    /// One physics step; a failed vehicle stays where it failed.
    fn physics(&mut self, step_s: f64) {
        for v in self.vehicles.iter_mut() {
            match v.status {
                Status::Failed => {}
                _ => v.quad.step(&v.target, step_s),
            }
        }
    }
}
