//! Scenario files: everything one offline run needs, in one TOML file.
//!
//! ```toml
//! name = "three-same-start"
//! description = "Three UAVs from one base to (95, 97)"
//! bounds = [0.0, 0.0, 100.0, 100.0]   # [min_n, min_e, max_n, max_e], plots and wavefront
//!
//! [sim]
//! step_s = 0.05            # physics step
//! control_hz = 10.0        # controller rate
//! duration_s = 600.0
//! seed = 1                 # start jitter and k-means seed
//! start_jitter_m = 0.0     # seeded uniform jitter of every start position
//! stop_on_arrival = true
//! arrival_hold_s = 3.0     # stop this long after every group has arrived
//! state_every_s = 0.5      # state.jsonl decimation (omit: every control tick)
//!
//! [report]                 # report::RecorderOptions (arrival radius, collision distance, ...)
//! [quad]                   # quad::QuadParams
//! [world]                  # world::MapConfig (inline obstacles, GeoJSON, ROS grid)
//! [controller]             # swarm::ControllerParams
//!
//! [[uav]]
//! id = 1
//! start = [0.0, 0.0]       # [north, east], metres
//!
//! [[group]]                # or a [kmeans] table
//! target = [95.0, 97.0]
//! cruise_alt_m = 10.0
//! uavs = [1, 2, 3]
//!
//! [[event]]
//! t_s = 200.0
//! kind = "fail"            # fail | join | dispatch | release | set_target
//! uav = 2
//! ```
//!
//! Unknown keys are errors; every error names the file, the key and the line.
//! Mission files spell their tables the same way; `[[vehicles]]`,
//! `[[groups]]` and a group's `alt_m` are accepted as aliases (see
//! docs/CONFIG.md).

use crate::quad::QuadParams;
use crate::report::RecorderOptions;
use crate::swarm::{ControllerParams, GroupId, UavId};
use crate::world::MapConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A scenario that cannot be used, naming the file, the key and the line
/// (the crate's one user-file error; a map it names reports the same way).
pub type ScenarioError = crate::files::FileError;

/// Timing, stop conditions and randomness of a run (`[sim]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimParams {
    /// Physics step, seconds.
    pub step_s: f64,
    /// Controller rate, Hz (rounded to a whole number of physics steps).
    pub control_hz: f64,
    /// Longest simulated time, seconds.
    pub duration_s: f64,
    /// Seed of the start jitter and of k-means.
    pub seed: u64,
    /// Uniform jitter added to every start position, metres (seeded).
    pub start_jitter_m: f64,
    /// End the run once every group has arrived (and no event is pending).
    pub stop_on_arrival: bool,
    /// ... this long after that, seconds.
    pub arrival_hold_s: f64,
    /// `state.jsonl` decimation, seconds; `None` = every control tick.
    pub state_every_s: Option<f64>,
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            step_s: 0.05,
            control_hz: 10.0,
            duration_s: 600.0,
            seed: 1,
            start_jitter_m: 0.0,
            stop_on_arrival: true,
            arrival_hold_s: 3.0,
            state_every_s: None,
        }
    }
}

/// How a run is judged (`[report]`); every key is optional.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReportTable {
    /// Arrival radius, metres (default: the controller's `arrival_radius_m`).
    #[serde(default)]
    pub arrival_radius_m: Option<f64>,
    /// Collision distance between UAVs, metres (default 1).
    #[serde(default)]
    pub collision_m: Option<f64>,
    /// Statistics ignore the first this many seconds (default 20).
    #[serde(default)]
    pub settle_s: Option<f64>,
    /// Plot sampling interval, seconds (default 0.5).
    #[serde(default)]
    pub plot_every_s: Option<f64>,
    /// Raster cell for plots and the wavefront, metres.
    #[serde(default)]
    pub grid_cell_m: Option<f64>,
}

/// One UAV (`[[uav]]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UavConfig {
    /// Its id (the sysid in flight).
    pub id: UavId,
    /// Start position `[north, east]`, metres.
    pub start: [f64; 2],
    /// Start altitude, metres up (default: its group's cruise altitude, so
    /// runs start airborne as the paper's do).
    #[serde(default)]
    pub alt_m: Option<f64>,
}

/// One group at the start (`[[group]]`). Groups are numbered in file order
/// from 1 (events name them so); dispatched groups take the next numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioGroup {
    /// Target `[north, east]`, metres.
    pub target: [f64; 2],
    /// Cruise altitude, metres up (default: the controller's default);
    /// `cruise_alt_m` in the file (`alt_m` is accepted too).
    #[serde(default, rename = "cruise_alt_m", alias = "alt_m")]
    pub alt_m: Option<f64>,
    /// Members.
    pub uavs: Vec<UavId>,
}

/// Grouping by k-means instead of `[[group]]` (`[kmeans]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KmeansConfig {
    /// Targets, one per group (k = their number); group i (k-means order,
    /// deterministic with the seed) gets the target nearest its centre,
    /// greedily.
    pub targets: Vec<[f64; 2]>,
    /// Cruise altitude, metres up; `cruise_alt_m` in the file (`alt_m` is
    /// accepted too).
    #[serde(default, rename = "cruise_alt_m", alias = "alt_m")]
    pub alt_m: Option<f64>,
    /// UAVs to cluster (default: every UAV).
    #[serde(default)]
    pub uavs: Option<Vec<UavId>>,
}

/// A scheduled operation (`[[event]]`), applied at the first control tick at
/// or after `t_s`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum EventConfig {
    /// A UAV fails: it stops where it is and leaves its group.
    Fail {
        /// When, seconds.
        t_s: f64,
        /// The UAV.
        uav: UavId,
    },
    /// A UAV joins a group (nearest when `group` is omitted).
    Join {
        /// When, seconds.
        t_s: f64,
        /// The UAV.
        uav: UavId,
        /// The group.
        #[serde(default)]
        group: Option<GroupId>,
    },
    /// UAVs leave their groups and fly to `target` as a new group.
    Dispatch {
        /// When, seconds.
        t_s: f64,
        /// The UAVs.
        uavs: Vec<UavId>,
        /// Their target `[north, east]`.
        target: [f64; 2],
    },
    /// A UAV leaves the swarm (it holds its position).
    Release {
        /// When, seconds.
        t_s: f64,
        /// The UAV.
        uav: UavId,
    },
    /// A group gets a new target.
    SetTarget {
        /// When, seconds.
        t_s: f64,
        /// The group.
        group: GroupId,
        /// The target `[north, east]`.
        target: [f64; 2],
    },
}

impl EventConfig {
    /// When the event fires, seconds.
    pub fn t_s(&self) -> f64 {
        match self {
            EventConfig::Fail { t_s, .. }
            | EventConfig::Join { t_s, .. }
            | EventConfig::Dispatch { t_s, .. }
            | EventConfig::Release { t_s, .. }
            | EventConfig::SetTarget { t_s, .. } => *t_s,
        }
    }
}

/// A whole scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name (run folder and plot titles).
    pub name: String,
    /// One line on what it shows.
    #[serde(default)]
    pub description: String,
    /// Map extent `[min_n, min_e, max_n, max_e]` for plots and the wavefront
    /// (default: the obstacles, starts and targets, with a margin).
    #[serde(default)]
    pub bounds: Option<[f64; 4]>,
    /// Timing and stop conditions.
    #[serde(default)]
    pub sim: SimParams,
    /// How the run is judged and recorded.
    #[serde(default)]
    pub report: ReportTable,
    /// Vehicle model.
    #[serde(default)]
    pub quad: QuadParams,
    /// Obstacles.
    #[serde(default)]
    pub world: MapConfig,
    /// Controller gains and toggles.
    #[serde(default)]
    pub controller: ControllerParams,
    /// UAVs (`[[uav]]`; `[[vehicles]]` is accepted too).
    #[serde(default, rename = "uav", alias = "vehicles")]
    pub uavs: Vec<UavConfig>,
    /// Groups at the start (`[[group]]`; `[[groups]]` is accepted too).
    #[serde(default, rename = "group", alias = "groups")]
    pub groups: Vec<ScenarioGroup>,
    /// Or k-means grouping.
    #[serde(default)]
    pub kmeans: Option<KmeansConfig>,
    /// Scheduled events.
    #[serde(default, rename = "event")]
    pub events: Vec<EventConfig>,
    /// The file it came from (set by [`Scenario::load`]); relative map paths
    /// resolve against its folder.
    #[serde(skip)]
    pub path: PathBuf,
    #[serde(skip)]
    text: String,
}

impl Scenario {
    /// Reads and validates a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = ScenarioError::read(path)?;
        Self::from_str_at(path, &text)
    }

    /// Parses and validates scenario text; `path` names it in errors and
    /// anchors relative map paths.
    pub fn from_str_at(path: &Path, text: &str) -> Result<Self, ScenarioError> {
        let mut s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::from_toml(path, text, &e))?;
        s.path = path.to_path_buf();
        s.text = text.to_string();
        s.validate()?;
        Ok(s)
    }

    /// The folder relative map paths resolve against.
    pub fn base_dir(&self) -> &Path {
        self.path.parent().unwrap_or(Path::new(""))
    }

    /// Best-effort line of the `nth` (0-based) occurrence of `[[header]]`,
    /// or of `key =` at top level when `header` is empty.
    fn line_of(&self, header: &str, nth: usize, key: &str) -> usize {
        let mut seen = 0usize;
        let mut in_it = header.is_empty();
        for (i, l) in self.text.lines().enumerate() {
            let t = l.trim();
            let named = |h: &str| t == format!("[[{h}]]") || t == format!("[{h}]");
            if !header.is_empty() && (named(header) || alias(header).is_some_and(named)) {
                in_it = seen == nth;
                seen += 1;
                if in_it && key.is_empty() {
                    return i + 1;
                }
                continue;
            }
            if t.starts_with('[') && !header.is_empty() && in_it {
                // Left the table without finding the key: point at its header.
                if !key.is_empty() {
                    return self.line_of(header, nth, "");
                }
            }
            if in_it && !key.is_empty() {
                let set = |k: &str| t.strip_prefix(k).is_some_and(|rest| rest.trim_start().starts_with('='));
                if set(key) || alias(key).is_some_and(set) {
                    return i + 1;
                }
            }
        }
        if !key.is_empty() && !header.is_empty() {
            return self.line_of(header, nth, "");
        }
        0
    }

    fn invalid(&self, header: &str, nth: usize, key: &str, label: String, reason: String) -> ScenarioError {
        ScenarioError::invalid_at(&self.path, self.line_of(header, nth, key), label, reason)
    }

    /// Every check, in the order its first error is reported.
    fn validate(&self) -> Result<(), ScenarioError> {
        self.check_sim()?;
        let ids = self.check_uavs()?;
        self.check_groups(&ids)?;
        self.check_kmeans(&ids)?;
        if self.groups.is_empty() && self.kmeans.is_none() {
            return Err(self.invalid(
                "",
                0,
                "",
                "group".into(),
                "the scenario has no [[group]] and no [kmeans]".into(),
            ));
        }
        for (i, e) in self.events.iter().enumerate() {
            self.check_event(i, e, &ids)?;
        }
        self.check_bounds()
    }

    /// `[sim]`: positive step, rate and duration, a rate no faster than
    /// the step, a non-negative jitter.
    fn check_sim(&self) -> Result<(), ScenarioError> {
        let sp = &self.sim;
        let pos = |v: f64| v.is_finite() && v > 0.0;
        for (key, v) in [("step_s", sp.step_s), ("control_hz", sp.control_hz), ("duration_s", sp.duration_s)]
        {
            if !pos(v) {
                return Err(self.invalid(
                    "sim",
                    0,
                    key,
                    format!("sim.{key}"),
                    format!("must be > 0, got {v}"),
                ));
            }
        }
        if sp.control_hz * sp.step_s > 1.0 + 1e-9 {
            return Err(self.invalid(
                "sim",
                0,
                "control_hz",
                "sim.control_hz".into(),
                format!("{} Hz is faster than the physics step {} s", sp.control_hz, sp.step_s),
            ));
        }
        if !(sp.start_jitter_m.is_finite() && sp.start_jitter_m >= 0.0) {
            return Err(self.invalid(
                "sim",
                0,
                "start_jitter_m",
                "sim.start_jitter_m".into(),
                "must be >= 0".into(),
            ));
        }
        Ok(())
    }

    /// `[[uav]]`: at least one, unique ids, finite starts. Returns the ids.
    fn check_uavs(&self) -> Result<Vec<UavId>, ScenarioError> {
        if self.uavs.is_empty() {
            return Err(self.invalid("", 0, "", "uav".into(), "the scenario has no [[uav]]".into()));
        }
        let mut ids: Vec<UavId> = Vec::new();
        for (i, u) in self.uavs.iter().enumerate() {
            if ids.contains(&u.id) {
                return Err(self.invalid(
                    "uav",
                    i,
                    "id",
                    format!("uav[{i}].id"),
                    format!("UAV {} appears twice", u.id),
                ));
            }
            ids.push(u.id);
            if !finite2(u.start) {
                return Err(self.invalid(
                    "uav",
                    i,
                    "start",
                    format!("uav[{i}].start"),
                    "must be finite".into(),
                ));
            }
        }
        Ok(ids)
    }

    /// `[[group]]` (not with `[kmeans]`): finite targets, known members in
    /// one group each, positive altitudes.
    fn check_groups(&self, ids: &[UavId]) -> Result<(), ScenarioError> {
        if !self.groups.is_empty() && self.kmeans.is_some() {
            return Err(self.invalid(
                "kmeans",
                0,
                "",
                "kmeans".into(),
                "give [[group]] or [kmeans], not both".into(),
            ));
        }
        let mut grouped: Vec<UavId> = Vec::new();
        for (i, g) in self.groups.iter().enumerate() {
            let bad = |key: &str, reason: String| {
                self.invalid("group", i, key, format!("group[{i}].{key}"), reason)
            };
            if !finite2(g.target) {
                return Err(bad("target", "must be finite".into()));
            }
            if g.uavs.is_empty() {
                return Err(bad("uavs", "a group needs a UAV".into()));
            }
            for u in &g.uavs {
                if !ids.contains(u) {
                    return Err(bad("uavs", format!("unknown UAV {u}")));
                }
                if grouped.contains(u) {
                    return Err(bad("uavs", format!("UAV {u} is in two groups")));
                }
                grouped.push(*u);
            }
            if let Some(a) = g.alt_m {
                if !(a.is_finite() && a > 0.0) {
                    return Err(bad("cruise_alt_m", "must be > 0".into()));
                }
            }
        }
        Ok(())
    }

    /// `[kmeans]`: finite targets, no more groups than UAVs, known UAVs.
    fn check_kmeans(&self, ids: &[UavId]) -> Result<(), ScenarioError> {
        let Some(k) = &self.kmeans else { return Ok(()) };
        let bad = |key: &str, reason: String| self.invalid("kmeans", 0, key, format!("kmeans.{key}"), reason);
        if k.targets.is_empty() || !k.targets.iter().all(|t| finite2(*t)) {
            return Err(bad("targets", "needs one finite target per group".into()));
        }
        let n = k.uavs.as_ref().map_or(self.uavs.len(), |v| v.len());
        if k.targets.len() > n {
            return Err(bad("targets", format!("{} groups for {n} UAVs", k.targets.len())));
        }
        if let Some(u) = k.uavs.iter().flatten().find(|u| !ids.contains(u)) {
            return Err(bad("uavs", format!("unknown UAV {u}")));
        }
        Ok(())
    }

    /// The `i`th `[[event]]`: a time >= 0, known UAVs, finite targets.
    fn check_event(&self, i: usize, e: &EventConfig, ids: &[UavId]) -> Result<(), ScenarioError> {
        let bad = |key: &str, label: String, reason: String| self.invalid("event", i, key, label, reason);
        let t = e.t_s();
        if !(t.is_finite() && t >= 0.0) {
            return Err(bad("t_s", format!("event[{i}].t_s"), "must be >= 0".into()));
        }
        let check = |u: &UavId| -> Result<(), ScenarioError> {
            if ids.contains(u) {
                Ok(())
            } else {
                Err(bad("uav", format!("event[{i}]"), format!("unknown UAV {u}")))
            }
        };
        let target_ok = |target: &[f64; 2]| -> Result<(), ScenarioError> {
            if finite2(*target) {
                Ok(())
            } else {
                Err(bad("target", format!("event[{i}].target"), "must be finite".into()))
            }
        };
        match e {
            EventConfig::Fail { uav, .. }
            | EventConfig::Join { uav, .. }
            | EventConfig::Release { uav, .. } => check(uav),
            EventConfig::Dispatch { uavs, target, .. } => {
                if uavs.is_empty() {
                    return Err(bad("uavs", format!("event[{i}].uavs"), "empty".into()));
                }
                uavs.iter().try_for_each(check)?;
                target_ok(target)
            }
            EventConfig::SetTarget { target, .. } => target_ok(target),
        }
    }

    /// `bounds`, when given: finite, max above min.
    fn check_bounds(&self) -> Result<(), ScenarioError> {
        if let Some(b) = self.bounds {
            if !(b.iter().all(|v| v.is_finite()) && b[2] > b[0] && b[3] > b[1]) {
                return Err(self.invalid(
                    "",
                    0,
                    "bounds",
                    "bounds".into(),
                    "must be [min_n, min_e, max_n, max_e]".into(),
                ));
            }
        }
        Ok(())
    }

    /// The recorder options in force: the `[report]` table over the
    /// defaults, the arrival radius defaulting to the controller's.
    pub fn recorder_options(&self) -> RecorderOptions {
        let d = RecorderOptions::default();
        let r = &self.report;
        RecorderOptions {
            arrival_radius_m: r.arrival_radius_m.unwrap_or(self.controller.arrival_radius_m),
            collision_m: r.collision_m.unwrap_or(d.collision_m),
            settle_s: r.settle_s.unwrap_or(d.settle_s),
            state_every_s: Some(self.sim.state_every_s.unwrap_or(0.0)),
            plot_every_s: r.plot_every_s.unwrap_or(d.plot_every_s),
            flush_every_s: d.flush_every_s,
            grid_cell_m: r.grid_cell_m.or(d.grid_cell_m),
            plots: true,
        }
    }
}

/// The other spelling a table or key may have in a file (serde's alias).
fn alias(name: &str) -> Option<&'static str> {
    match name {
        "uav" => Some("vehicles"),
        "group" => Some("groups"),
        "cruise_alt_m" => Some("alt_m"),
        _ => None,
    }
}

/// Both coordinates finite.
fn finite2(p: [f64; 2]) -> bool {
    p[0].is_finite() && p[1].is_finite()
}

/// Problems worth a word before flying `s` in `world`: the controller's own
/// parameter warnings (eq. 34/36 step limits...) at the control step, and
/// the scenario's (vehicles slower than commanded, starts or targets inside
/// obstacles).
pub fn warnings(s: &Scenario, world: &crate::world::World) -> Vec<String> {
    let mut w = s.controller.warnings(1.0 / s.sim.control_hz);
    if s.quad.max_speed_mps < s.controller.v_max_mps {
        w.push(format!(
            "quad.max_speed_mps = {} is below controller.v_max_mps = {}: the vehicles cannot fly the commanded speed",
            s.quad.max_speed_mps, s.controller.v_max_mps
        ));
    }
    let alt_of = |uav: UavId| {
        s.groups
            .iter()
            .find(|g| g.uavs.contains(&uav))
            .and_then(|g| g.alt_m)
            .unwrap_or(s.controller.default_cruise_alt_m)
    };
    for u in &s.uavs {
        let c =
            world.clearance(crate::frame::Vec2::new(u.start[0], u.start[1]), u.alt_m.unwrap_or(alt_of(u.id)));
        if c <= 0.0 {
            w.push(format!("uav {} starts inside an obstacle at {:?}", u.id, u.start));
        }
    }
    for (i, g) in s.groups.iter().enumerate() {
        let alt = g.alt_m.unwrap_or(s.controller.default_cruise_alt_m);
        let c = world.clearance(crate::frame::Vec2::new(g.target[0], g.target[1]), alt);
        if c <= 0.0 {
            w.push(format!("group[{i}] target {:?} is inside an obstacle", g.target));
        } else if c < s.controller.arrival_radius_m {
            w.push(format!(
                "group[{i}] target {:?} is {c:.1} m from an obstacle, inside the arrival radius",
                g.target
            ));
        }
    }
    w
}
