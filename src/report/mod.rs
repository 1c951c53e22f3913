//! Run logs -> metrics and SVG plots.
//!
//! One [`RunRecorder`] per run, shared by both drivers of the controller: the
//! offline simulator feeds it simulated time, the commander feeds it its
//! mission clock. The recorder never reads a clock itself; every record
//! carries the time the driver gives it. A run folder holds:
//!
//! - `meta.json`: the run's name, arrival radius, map raster (for plots), and
//!   after [`RunRecorder::finish`] the shortest obstacle-free path lengths;
//! - `state.jsonl`: one [`TickRecord`] per line (optional, decimated);
//! - `events.jsonl`: one [`EventRecord`] per line (fail, join, dispatch, ...);
//! - `summary.json`: the [`Summary`] metrics;
//! - `trajectories.svg`, `pairwise.svg`, `core_distance.svg`,
//!   `target_distance.svg`: the paper's figures 7/9/11/19, 8/10, 12/16, 14.
//!
//! [`render`] re-reads a folder's jsonl files and regenerates summary and
//! plots (`swarmcore report DIR`).

pub mod cli;
mod metrics;
mod plot;
mod raster;

pub use metrics::{
    CrossSiteSeparation, GroupSummary, MinClearance, MinSeparation, SpacingStats, Summary, UavSummary,
};
pub use plot::FILL_LABEL;
pub use raster::{wavefront_length_m, Raster};

use crate::frame::{Vec2, Vec3};
use crate::swarm::{
    Forces, GroupId, GroupSnapshot, Setpoint, Swarm, SwarmEvent, SwarmSnapshot, UavId, UavState, UavStatus,
};
use crate::world::World;
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

/// Errors of the recorder and of `report::render`, naming the file at fault.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file of the run folder could not be created, written or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
    /// A line of a jsonl file or a json file is not what the recorder writes.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number (0 for a whole-file json).
        line: usize,
        /// The parser's message.
        message: String,
    },
    /// A plot could not be drawn.
    #[error("{path}: plot: {message}")]
    Plot {
        /// The SVG file.
        path: PathBuf,
        /// The plotting backend's message.
        message: String,
    },
    /// The folder lacks what `render` needs (e.g. state.jsonl was not recorded).
    #[error("{0}")]
    Missing(String),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io { path: path.to_path_buf(), source }
}

/// One UAV in one tick, as written to `state.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UavRecord {
    /// Which UAV.
    pub id: UavId,
    /// Position, mission frame NED metres.
    pub pos: Vec3,
    /// Velocity, mission frame NED m/s.
    pub vel: Vec3,
    /// The group it flies with; `None` when failed, released or not yet assigned.
    pub group: Option<GroupId>,
    /// False once it has failed or been released: it no longer counts for
    /// success, separation or spacing.
    pub live: bool,
    /// The four force terms of this tick.
    pub forces: Forces,
    /// The setpoint sent this tick (position), if any.
    pub setpoint_pos: Option<Vec3>,
    /// The setpoint's velocity feed-forward, if any.
    pub setpoint_vel: Option<Vec3>,
    /// Distance to the nearest blocking obstacle, metres (negative inside one;
    /// capped at 1e6 when there is none). Filled in by the recorder.
    #[serde(default)]
    pub clearance_m: f64,
    /// Its battery's remaining charge, percent, when its autopilot reports
    /// one (live flights only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub battery_pct: Option<u8>,
}

impl UavRecord {
    /// A record from the controller's view of a UAV and its setpoint.
    pub fn new(state: &UavState, group: Option<GroupId>, setpoint: Option<&Setpoint>) -> Self {
        Self {
            id: state.id,
            pos: state.pos,
            vel: state.vel,
            group,
            live: true,
            forces: setpoint.map(|s| s.forces).unwrap_or_default(),
            setpoint_pos: setpoint.map(|s| s.pos),
            setpoint_vel: setpoint.map(|s| s.vel),
            clearance_m: 0.0,
            battery_pct: None,
        }
    }
}

/// One group in one tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupRecord {
    /// Which group.
    pub id: GroupId,
    /// The virtual core (centroid of the members in formation), mission frame.
    pub core: Vec2,
    /// The group's target, mission frame.
    pub target: Vec2,
    /// Cruise altitude, metres up.
    pub alt_m: f64,
    /// Members (in formation and joining).
    pub members: Vec<UavId>,
    /// Members still flying to the group (not yet pulling the core); they
    /// are left out of spacing and distance-to-core statistics.
    #[serde(default)]
    pub joining: Vec<UavId>,
    /// Other sites' members (`site/sysid`, `[cluster]`), in formation and
    /// joining; `members` holds this site's own. Absent without sites.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub remote_members: Vec<String>,
    /// How far beyond its target its formation settles, metres; its
    /// members have arrived within the run's arrival radius beyond it.
    /// Absent (0) for the paper's group sizes.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub arrival_spread_m: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

impl GroupRecord {
    /// Whether a member at `q` has arrived, for a run whose arrival radius
    /// is `arrival_radius_m`: within it beyond the formation's arrival
    /// spread (the controller's own rule).
    pub fn has_arrived_at(&self, q: Vec2, arrival_radius_m: f64) -> bool {
        (q - self.target).norm() <= arrival_radius_m + self.arrival_spread_m
    }
}

/// Another site's vehicle in one tick of this site's record (`[cluster]`):
/// what this site's controller planned it as (its owner's estimate run
/// forward by the message's age).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RemoteRecord {
    /// Its site's name.
    pub site: String,
    /// Its sysid on its own site.
    pub sysid: u8,
    /// Position as planned here, mission frame NED metres.
    pub pos: Vec3,
    /// Velocity as planned here, mission frame NED m/s (zero when standing).
    pub vel: Vec3,
    /// Its group here (this site's controller group id), while in one.
    pub group: Option<GroupId>,
    /// It counts toward its group's core (as its owner says).
    pub in_formation: bool,
    /// Its owner's word on it (`in_swarm`, `holding`, ...), or `silent`
    /// once its site is.
    pub state: String,
    /// Planned standing where the estimate stopped (its site is silent or
    /// the dead-reckoning horizon ran out): an obstacle, in no core.
    pub standing: bool,
}

impl RemoteRecord {
    /// How plots and logs name it: `site/sysid`.
    pub fn name(&self) -> String {
        format!("{}/{}", self.site, self.sysid)
    }
}

/// One line of `state.jsonl`: the whole swarm at one instant.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TickRecord {
    /// Mission time, seconds.
    pub t_s: f64,
    /// Every UAV known to the run (failed ones with `live = false`).
    pub uavs: Vec<UavRecord>,
    /// Every group with at least one member.
    pub groups: Vec<GroupRecord>,
    /// Other sites' vehicles in the air as this site's controller saw them
    /// (`[cluster]`); absent without sites, so a single site's record is
    /// what it always was.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub remote: Vec<RemoteRecord>,
}

impl From<&GroupSnapshot> for GroupRecord {
    fn from(g: &GroupSnapshot) -> Self {
        Self {
            id: g.id,
            core: g.core,
            target: g.target,
            alt_m: g.cruise_alt_m,
            members: g.members.clone(),
            joining: g.joining.clone(),
            remote_members: Vec::new(),
            arrival_spread_m: g.arrival_spread_m,
        }
    }
}

impl TickRecord {
    /// The closest pair of one of our live UAVs and another site's vehicle
    /// (the first of equals, theirs outer): its distance and the two.
    pub fn closest_cross_site(&self) -> Option<(f64, &UavRecord, &RemoteRecord)> {
        let mut best: Option<(f64, &UavRecord, &RemoteRecord)> = None;
        for r in &self.remote {
            for u in self.uavs.iter().filter(|u| u.live) {
                let d = (u.pos.xy() - r.pos.xy()).norm();
                if best.is_none_or(|(b, _, _)| d < b) {
                    best = Some((d, u, r));
                }
            }
        }
        best
    }

    /// Refills this record (reusing its buffers) from one control tick:
    /// `states` holds every vehicle the driver knows (failed ones too, at
    /// their last position), `setpoints` what the controller returned, and
    /// `snapshot` the swarm after the tick. A UAV the swarm lists as failed
    /// or released is recorded with `live = false` and no group.
    pub fn fill_from_swarm(
        &mut self,
        t_s: f64,
        states: &[UavState],
        setpoints: &[Setpoint],
        snapshot: &SwarmSnapshot,
    ) {
        self.t_s = t_s;
        self.groups.clear();
        self.groups.extend(snapshot.groups.iter().map(GroupRecord::from));
        self.uavs.clear();
        for s in states {
            let sp = setpoints.iter().find(|p| p.id == s.id);
            let info = snapshot.uavs.binary_search_by_key(&s.id, |u| u.id).ok().map(|k| &snapshot.uavs[k]);
            let live = info.is_none_or(|u| !matches!(u.status, UavStatus::Failed | UavStatus::Released));
            let group = if live { info.and_then(|u| u.group) } else { None };
            let mut r = UavRecord::new(s, group, if live { sp } else { None });
            r.live = live;
            self.uavs.push(r);
        }
    }
}

/// Something that happened during a run. Serialized with a `kind` tag, e.g.
/// `{"t_s":200.0,"kind":"fail","uav":2}`. New kinds are added at the end;
/// drivers with their own events (the commander's mode changes, API calls)
/// use [`Event::Other`] until they earn a variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Event {
    /// A UAV failed (crash, lost link) and left its group.
    Fail {
        /// The UAV.
        uav: UavId,
    },
    /// A UAV joined a group.
    Join {
        /// The UAV.
        uav: UavId,
        /// The group it joined.
        group: GroupId,
    },
    /// UAVs were dispatched to a new target as a new group.
    Dispatch {
        /// The UAVs.
        uavs: Vec<UavId>,
        /// The new group.
        group: GroupId,
        /// Its target.
        target: Vec2,
    },
    /// A UAV left the swarm under control.
    Release {
        /// The UAV.
        uav: UavId,
    },
    /// A group got a new target.
    SetTarget {
        /// The group.
        group: GroupId,
        /// The new target.
        target: Vec2,
    },
    /// Backtracking-filling placed a virtual obstacle.
    FillPlaced {
        /// Centre, mission frame.
        center: Vec2,
        /// Radius, metres.
        radius_m: f64,
        /// The group that was stuck, if known.
        group: Option<GroupId>,
    },
    /// A group (or one UAV) was detected stalled (local minimum).
    Stall {
        /// The group.
        group: GroupId,
        /// The UAV, when the stall is one UAV's.
        uav: Option<UavId>,
    },
    /// Every live member of a group is within the arrival radius of its
    /// target (emitted by the recorder itself, once per group and target).
    Arrival {
        /// The group.
        group: GroupId,
    },
    /// The link to a UAV timed out (the commander treats it as a failure).
    LinkLost {
        /// The UAV.
        uav: UavId,
    },
    /// A lost UAV's heartbeat came back.
    LinkRecovered {
        /// The UAV.
        uav: UavId,
    },
    /// Someone else (a pilot on RC) changed the UAV's mode; it left the swarm.
    Preempted {
        /// The UAV.
        uav: UavId,
        /// The mode it was put in, as the autopilot names it.
        mode: String,
    },
    /// Any other driver event, e.g. `{"kind":"other","name":"hold","data":{}}`.
    Other {
        /// Short machine-readable name.
        name: String,
        /// Free-form details.
        #[serde(default)]
        data: serde_json::Value,
    },
    /// Backtracking-filling considered a fill and refused it.
    FillRefused {
        /// The stalled group.
        group: GroupId,
        /// Where it would have gone, mission frame.
        center: Vec2,
        /// Why, in words.
        reason: String,
    },
    /// A group began backing off along its trails after placing fills.
    BacktrackStarted {
        /// The group.
        group: GroupId,
        /// Fills placed in this episode.
        fills: usize,
    },
    /// A group's backtrack ended; it resumes toward its target.
    BacktrackEnded {
        /// The group.
        group: GroupId,
        /// Ended on the backtrack timeout.
        timed_out: bool,
    },
    /// The periodic re-clustering moved a UAV to another group.
    Reclustered {
        /// The UAV.
        uav: UavId,
        /// The group it left.
        from: Option<GroupId>,
        /// The group it is in now.
        to: GroupId,
    },
}

impl Event {
    /// The record of what the swarm reported, or None for what the recorder
    /// judges itself: a group's arrival is [`Event::Arrival`], emitted by the
    /// recorder with the run's own arrival radius (once per group and
    /// target), so the controller's own arrival (at its `arrival_radius_m`)
    /// is not recorded a second time.
    pub fn from_swarm(e: &SwarmEvent) -> Option<Event> {
        Some(match e {
            SwarmEvent::Stalled { group, .. } => Event::Stall { group: *group, uav: None },
            SwarmEvent::FillPlaced { group, fill } => {
                Event::FillPlaced { center: fill.center, radius_m: fill.radius_m, group: Some(*group) }
            }
            SwarmEvent::FillRefused { group, center, reason } => {
                Event::FillRefused { group: *group, center: *center, reason: (*reason).to_string() }
            }
            SwarmEvent::BacktrackStarted { group, fills } => {
                Event::BacktrackStarted { group: *group, fills: *fills }
            }
            SwarmEvent::BacktrackEnded { group, timed_out } => {
                Event::BacktrackEnded { group: *group, timed_out: *timed_out }
            }
            SwarmEvent::Reclustered { uav, from, to } => {
                Event::Reclustered { uav: *uav, from: *from, to: *to }
            }
            SwarmEvent::Arrived { .. } => return None,
        })
    }

    /// True for the operations that change the swarm's groups.
    pub fn is_reconfiguration(&self) -> bool {
        matches!(
            self,
            Event::Fail { .. }
                | Event::Join { .. }
                | Event::Dispatch { .. }
                | Event::Release { .. }
                | Event::SetTarget { .. }
                | Event::Preempted { .. }
        )
    }
}

/// Drains the swarm's events (see [`Swarm::poll_event`]) as records: the
/// one path by which both drivers (`sim` and the commander) learn what the
/// controller did (stalls, fills, backtracks, re-clustering) for
/// `events.jsonl`, the summary's counts and the fills drawn in
/// `trajectories.svg`. Call after every tick and record each at the tick's
/// time.
pub fn swarm_events(swarm: &mut Swarm) -> impl Iterator<Item = Event> + '_ {
    std::iter::from_fn(move || swarm.poll_event()).filter_map(|e| Event::from_swarm(&e))
}

/// One line of `events.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventRecord {
    /// Mission time, seconds.
    pub t_s: f64,
    /// What happened.
    #[serde(flatten)]
    pub event: Event,
}

/// How a run is judged and what is written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderOptions {
    /// A UAV within this distance of its group's target has arrived, metres.
    pub arrival_radius_m: f64,
    /// Two UAVs closer than this have collided, metres.
    pub collision_m: f64,
    /// Spacing and distance-to-core statistics ignore the first seconds
    /// (take-off from a common base, forming up).
    pub settle_s: f64,
    /// Write a `state.jsonl` line at most every this many seconds; 0 writes
    /// every tick; `None` writes no state.jsonl (summary and plots still work).
    pub state_every_s: Option<f64>,
    /// Keep a plot sample at most every this many seconds.
    pub plot_every_s: f64,
    /// Flush the jsonl writers at least every this many seconds of run time.
    pub flush_every_s: f64,
    /// Map raster cell for plots and the shortest-path wavefront, metres
    /// (`None`: about 1/300 of the map's extent, at least 0.5 m).
    pub grid_cell_m: Option<f64>,
    /// Write the SVG plots at finish.
    pub plots: bool,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self {
            arrival_radius_m: 10.0,
            collision_m: 1.0,
            settle_s: 20.0,
            state_every_s: Some(0.0),
            plot_every_s: 0.5,
            flush_every_s: 2.0,
            grid_cell_m: None,
            plots: true,
        }
    }
}

/// What a run folder says about itself (`meta.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunMeta {
    /// Scenario or mission name (plot titles).
    pub name: String,
    /// How the run is judged.
    pub options: RecorderOptions,
    /// Map extent `[min_n, min_e, max_n, max_e]`, metres.
    pub bounds: [f64; 4],
    /// Altitude the raster was taken at, metres up.
    pub raster_alt_m: f64,
    /// Blocked cells of the map at start (static obstacles), for plots.
    pub raster: Option<Raster>,
    /// Shortest obstacle-free path per UAV, from its first recorded position
    /// to where it ended, metres (filled in at finish).
    #[serde(default)]
    pub shortest_path_m: Vec<(UavId, Option<f64>)>,
}

/// Writes one run folder while a driver runs, then its summary and plots.
///
/// Usable from a live loop: writes are buffered, flushed every
/// `flush_every_s` of run time and on [`RunRecorder::finish`]; the per-tick
/// cost is the metrics update (O(N^2) pairwise separation) plus, when due,
/// one json line.
pub struct RunRecorder {
    dir: PathBuf,
    meta: RunMeta,
    state: Option<BufWriter<File>>,
    events: BufWriter<File>,
    acc: metrics::Accumulator,
    last_state_t: f64,
    last_flush_t: f64,
    line: String,
}

impl RunRecorder {
    /// Creates `dir` (and parents) and starts a run. `bounds` is the map's
    /// extent `[min_n, min_e, max_n, max_e]` (it sizes plots and the
    /// wavefront grid); `raster_alt_m` the cruise altitude obstacles are
    /// rasterised at.
    pub fn create(
        dir: &Path,
        name: &str,
        options: RecorderOptions,
        world: &World,
        bounds: [f64; 4],
        raster_alt_m: f64,
    ) -> Result<Self, ReportError> {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        let cell = options.grid_cell_m.unwrap_or_else(|| raster::default_cell(bounds));
        let raster = Raster::from_world(world, bounds, cell, raster_alt_m);
        let meta = RunMeta {
            name: name.to_string(),
            options,
            bounds,
            raster_alt_m,
            raster: Some(raster),
            shortest_path_m: Vec::new(),
        };
        write_json(&dir.join("meta.json"), &meta)?;
        let state = match meta.options.state_every_s {
            Some(_) => {
                let p = dir.join("state.jsonl");
                Some(BufWriter::new(File::create(&p).map_err(io_err(&p))?))
            }
            None => {
                // A stale state.jsonl from an earlier run would mislead `render`.
                let _ = std::fs::remove_file(dir.join("state.jsonl"));
                None
            }
        };
        let p = dir.join("events.jsonl");
        let events = BufWriter::new(File::create(&p).map_err(io_err(&p))?);
        let acc = metrics::Accumulator::new(&meta.options);
        Ok(Self {
            dir: dir.to_path_buf(),
            meta,
            state,
            events,
            acc,
            last_state_t: f64::NEG_INFINITY,
            last_flush_t: f64::NEG_INFINITY,
            line: String::new(),
        })
    }

    /// The run folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// How the run is judged and what is written.
    pub fn options(&self) -> &RecorderOptions {
        &self.meta.options
    }

    /// Records one tick. Fills in each UAV's `clearance_m` from `world` (at
    /// its own altitude), updates the metrics, writes a `state.jsonl` line
    /// when due, and records an [`Event::Arrival`] when a group first arrives.
    pub fn record_tick(&mut self, tick: &mut TickRecord, world: &World) -> Result<(), ReportError> {
        for u in tick.uavs.iter_mut() {
            u.clearance_m = clamp_clearance(world.clearance(u.pos.xy(), -u.pos.z));
        }
        let arrivals = self.acc.tick(tick);
        for g in arrivals {
            self.record_event(tick.t_s, Event::Arrival { group: g })?;
        }
        if let (Some(w), Some(every)) = (self.state.as_mut(), self.meta.options.state_every_s) {
            if tick.t_s - self.last_state_t >= every - 1e-9 {
                self.last_state_t = tick.t_s;
                self.line.clear();
                let s = serde_json::to_string(tick).map_err(|e| ReportError::Parse {
                    path: self.dir.join("state.jsonl"),
                    line: 0,
                    message: e.to_string(),
                })?;
                let p = self.dir.join("state.jsonl");
                w.write_all(s.as_bytes()).map_err(io_err(&p))?;
                w.write_all(b"\n").map_err(io_err(&p))?;
            }
        }
        if tick.t_s - self.last_flush_t >= self.meta.options.flush_every_s {
            self.last_flush_t = tick.t_s;
            self.flush()?;
        }
        Ok(())
    }

    /// Records one event at mission time `t_s`.
    pub fn record_event(&mut self, t_s: f64, event: Event) -> Result<(), ReportError> {
        let rec = EventRecord { t_s, event };
        self.acc.event(&rec);
        let p = self.dir.join("events.jsonl");
        let s = serde_json::to_string(&rec).map_err(|e| ReportError::Parse {
            path: p.clone(),
            line: 0,
            message: e.to_string(),
        })?;
        self.events.write_all(s.as_bytes()).map_err(io_err(&p))?;
        self.events.write_all(b"\n").map_err(io_err(&p))?;
        Ok(())
    }

    /// Pushes buffered lines to disk (also done periodically and at finish).
    pub fn flush(&mut self) -> Result<(), ReportError> {
        if let Some(w) = self.state.as_mut() {
            w.flush().map_err(io_err(&self.dir.join("state.jsonl")))?;
        }
        self.events.flush().map_err(io_err(&self.dir.join("events.jsonl")))
    }

    /// The metrics so far, without ending the run (for a live status line).
    pub fn summary_so_far(&self) -> Summary {
        self.acc.summary(&self.meta)
    }

    /// Ends the run: computes the shortest obstacle-free paths on `world`'s
    /// grid (static obstacles, at the raster altitude), writes
    /// `summary.json`, `meta.json` and the plots, and returns the summary.
    pub fn finish(mut self, world: &World) -> Result<Summary, ReportError> {
        self.flush()?;
        let paths = self.acc.start_goal_pairs();
        let cell = self.meta.options.grid_cell_m.unwrap_or_else(|| raster::default_cell(self.meta.bounds));
        let grid = Raster::from_world(world, self.meta.bounds, cell, self.meta.raster_alt_m);
        self.meta.shortest_path_m =
            paths.into_iter().map(|(id, s, g)| (id, wavefront_length_m(&grid, s, g))).collect();
        write_json(&self.dir.join("meta.json"), &self.meta)?;
        let summary = self.acc.summary(&self.meta);
        write_json(&self.dir.join("summary.json"), &summary)?;
        if self.meta.options.plots {
            plot::draw_all(&self.dir, &self.meta, self.acc.samples(), self.acc.events())?;
        }
        Ok(summary)
    }
}

fn clamp_clearance(c: f64) -> f64 {
    if c.is_nan() {
        0.0
    } else {
        c.clamp(-1e6, 1e6)
    }
}

fn write_json<T: Serialize>(path: &Path, v: &T) -> Result<(), ReportError> {
    let s = serde_json::to_string_pretty(v).map_err(|e| ReportError::Parse {
        path: path.to_path_buf(),
        line: 0,
        message: e.to_string(),
    })?;
    std::fs::write(path, s + "\n").map_err(io_err(path))
}

fn read_jsonl<T: for<'de> Deserialize<'de>>(path: &Path, mut f: impl FnMut(T)) -> Result<(), ReportError> {
    let file = File::open(path).map_err(io_err(path))?;
    for (i, line) in BufReader::new(file).lines().enumerate() {
        let line = line.map_err(io_err(path))?;
        if line.trim().is_empty() {
            continue;
        }
        let v = serde_json::from_str(&line).map_err(|e| ReportError::Parse {
            path: path.to_path_buf(),
            line: i + 1,
            message: e.to_string(),
        })?;
        f(v);
    }
    Ok(())
}

/// Re-reads a run folder (`meta.json`, `state.jsonl`, `events.jsonl`) and
/// regenerates `summary.json` and the plots. Metrics come from the recorded
/// (possibly decimated) state lines, so they can differ slightly from the
/// live summary of a decimated run.
pub fn render(dir: &Path) -> Result<Summary, ReportError> {
    let mp = dir.join("meta.json");
    let text = std::fs::read_to_string(&mp).map_err(io_err(&mp))?;
    let meta: RunMeta = serde_json::from_str(&text).map_err(|e| ReportError::Parse {
        path: mp.clone(),
        line: e.line(),
        message: e.to_string(),
    })?;
    let sp = dir.join("state.jsonl");
    if !sp.exists() {
        return Err(ReportError::Missing(format!(
            "{}: no state.jsonl (the run was recorded without state lines)",
            dir.display()
        )));
    }
    let mut events = Vec::new();
    let ep = dir.join("events.jsonl");
    if ep.exists() {
        read_jsonl(&ep, |e: EventRecord| events.push(e))?;
    }
    let mut acc = metrics::Accumulator::new(&meta.options);
    let mut ei = 0;
    read_jsonl(&sp, |t: TickRecord| {
        // Replay events in time order, before the tick they precede.
        while ei < events.len() && events[ei].t_s <= t.t_s {
            if !matches!(events[ei].event, Event::Arrival { .. }) {
                acc.event(&events[ei]);
            }
            ei += 1;
        }
        for g in acc.tick(&t) {
            acc.event(&EventRecord { t_s: t.t_s, event: Event::Arrival { group: g } });
        }
    })?;
    for e in &events[ei..] {
        if !matches!(e.event, Event::Arrival { .. }) {
            acc.event(e);
        }
    }
    let summary = acc.summary(&meta);
    write_json(&dir.join("summary.json"), &summary)?;
    if meta.options.plots {
        plot::draw_all(dir, &meta, acc.samples(), acc.events())?;
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(t: f64) -> TickRecord {
        let core = Vec2::new(t, t);
        let uavs = (0..3u32)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 3.0;
                let p = core + Vec2::new(3.0 * a.cos(), 3.0 * a.sin());
                let s =
                    UavState { id: k + 1, pos: Vec3::new(p.x, p.y, -10.0), vel: Vec3::new(1.0, 1.0, 0.0) };
                UavRecord::new(&s, Some(1), None)
            })
            .collect();
        let groups = vec![GroupRecord {
            id: 1,
            core,
            target: Vec2::new(95.0, 97.0),
            alt_m: 10.0,
            members: vec![1, 2, 3],
            joining: vec![],
            remote_members: vec![],
            arrival_spread_m: 0.0,
        }];
        TickRecord { t_s: t, uavs, groups, remote: vec![] }
    }

    #[test]
    fn a_run_folder_round_trips_through_render() {
        let dir = tempfile::tempdir().unwrap();
        let world = World::default();
        let mut rec = RunRecorder::create(
            dir.path(),
            "t",
            RecorderOptions::default(),
            &world,
            [0.0, 0.0, 100.0, 100.0],
            10.0,
        )
        .unwrap();
        rec.record_event(50.0, Event::Fail { uav: 9 }).unwrap();
        for k in 0..=960 {
            let mut t = tick(k as f64 * 0.1);
            rec.record_tick(&mut t, &world).unwrap();
        }
        let live = rec.finish(&world).unwrap();
        assert!(live.success, "{live:?}");
        let sp = live.spacing.clone().unwrap();
        assert!((sp.mean_m - 3.0 * 3f64.sqrt()).abs() < 1e-6, "{sp:?}");
        assert!((live.core_distance.clone().unwrap().mean_m - 3.0).abs() < 1e-6);
        assert_eq!(live.reconfigurations, 1);
        let ratio = live.uavs[0].path_ratio.unwrap();
        assert!(ratio > 0.6 && ratio < 1.2, "{ratio}");
        // serde_json's float parsing may differ in the last bit: compare figures.
        let again = render(dir.path()).unwrap();
        assert_eq!(again.success, live.success);
        assert_eq!(again.time_to_arrive_s, live.time_to_arrive_s);
        assert_eq!(again.reconfigurations, live.reconfigurations);
        assert!((again.spacing.unwrap().mean_m - sp.mean_m).abs() < 1e-9);
        assert_eq!(again.uavs.len(), 3);
        for f in ["trajectories.svg", "pairwise.svg", "core_distance.svg", "target_distance.svg"] {
            assert!(std::fs::metadata(dir.path().join(f)).unwrap().len() > 1000, "{f}");
        }
        let ev = std::fs::read_to_string(dir.path().join("events.jsonl")).unwrap();
        assert!(ev.contains(r#""kind":"fail","uav":9"#), "{ev}");
        assert!(ev.contains(r#""kind":"arrival""#), "{ev}");
    }

    #[test]
    fn events_serialize_with_a_kind_tag() {
        let e = EventRecord {
            t_s: 1.5,
            event: Event::Other { name: "hold".into(), data: serde_json::json!({}) },
        };
        let s = serde_json::to_string(&e).unwrap();
        assert_eq!(s, r#"{"t_s":1.5,"kind":"other","name":"hold","data":{}}"#);
        let back: EventRecord = serde_json::from_str(&s).unwrap();
        assert_eq!(back, e);
    }

    #[test]
    fn a_tick_record_from_the_swarm_marks_failed_uavs_not_live() {
        use crate::swarm::{ControllerParams, GroupSpec, Swarm};
        let mut swarm = Swarm::new(ControllerParams::default(), World::default());
        let g = swarm
            .add_group(GroupSpec { members: vec![1, 2, 3], target: Vec2::new(50.0, 0.0), cruise_alt_m: 10.0 })
            .unwrap();
        let states: Vec<UavState> = (1..=3u32)
            .map(|id| UavState { id, pos: Vec3::new(0.0, 3.0 * id as f64, -10.0), vel: Vec3::zeros() })
            .collect();
        let sp = swarm.tick(&states, 0.0);
        swarm.fail(2).unwrap();
        let mut t = TickRecord::default();
        t.fill_from_swarm(0.1, &states, &sp, &swarm.snapshot());
        assert_eq!(t.uavs.len(), 3);
        let u2 = t.uavs.iter().find(|u| u.id == 2).unwrap();
        assert!(!u2.live && u2.group.is_none() && u2.setpoint_pos.is_none());
        let u1 = t.uavs.iter().find(|u| u.id == 1).unwrap();
        assert!(u1.live && u1.group == Some(g) && u1.setpoint_pos.is_some());
        assert_eq!(t.groups.len(), 1);
        assert_eq!(t.groups[0].members, vec![1, 3]);
    }
}
