//! The paper's experiment matrix (section IV): every row of issue 2's table,
//! run from `configs/paper/`, summarised in one Markdown table beside what
//! the paper reports.

use super::runner::{run, SimError, SimRunOptions};
use super::scenario::Scenario;
use crate::report::Summary;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Force-term switches of one run (the paper's "limited variable" method).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Variant {
    /// Inter-UAV repulsion.
    pub uav_repulsion: bool,
    /// Virtual-core attraction.
    pub core: bool,
    /// Backtracking-filling.
    pub fill: bool,
    /// Disturbance mu_t.
    pub disturbance: bool,
}

impl Variant {
    /// Everything on (the paper's method).
    pub const FULL: Variant = Variant { uav_repulsion: true, core: true, fill: true, disturbance: true };

    /// This variant with different repulsion / core switches.
    pub const fn forces(uav_repulsion: bool, core: bool) -> Variant {
        Variant { uav_repulsion, core, fill: true, disturbance: true }
    }

    /// This variant without backtracking-filling.
    pub const fn no_fill() -> Variant {
        Variant { uav_repulsion: true, core: true, fill: false, disturbance: true }
    }

    /// Turns the scenario's controller terms off where this variant says so
    /// (a term already off in the scenario stays off).
    pub fn apply(&self, s: &mut Scenario) {
        let c = &mut s.controller;
        c.uav_repulsion &= self.uav_repulsion;
        c.core_attraction &= self.core;
        c.fill &= self.fill;
        c.disturbance &= self.disturbance;
    }

    /// Short label: `full`, `no repulsion`, `no core`, `no repulsion, no core`, `no fill`...
    pub fn label(&self) -> String {
        let mut off = Vec::new();
        if !self.uav_repulsion {
            off.push("no repulsion");
        }
        if !self.core {
            off.push("no core");
        }
        if !self.fill {
            off.push("no fill");
        }
        if !self.disturbance {
            off.push("no disturbance");
        }
        if off.is_empty() {
            "full".into()
        } else {
            off.join(", ")
        }
    }

    /// Folder-name form of the label.
    pub fn slug(&self) -> String {
        self.label().replace(", ", "+").replace(' ', "-")
    }
}

/// One row of the matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Scenario file stem in `configs/paper/`.
    pub scenario: &'static str,
    /// Force switches.
    pub variant: Variant,
    /// What the paper reports for it.
    pub paper: &'static str,
}

/// Every experiment of the paper's section IV, in its order.
pub fn paper_matrix() -> Vec<Row> {
    let r = |scenario, variant, paper| Row { scenario, variant, paper };
    vec![
        r("two-irregular", Variant::FULL, "arrive; spacing about 5 m (fig. 4)"),
        r("three-same-start", Variant::forces(false, false), "min distance 0-0.3 m: collision (fig. 8a)"),
        r("three-same-start", Variant::forces(true, false), "spacing 10-45 m, no cluster (fig. 8b)"),
        r("three-same-start", Variant::forces(false, true), "min distance 0-0.3 m: collision (fig. 8c)"),
        r("three-same-start", Variant::FULL, "spacing about 6 m, all arrive (fig. 8d)"),
        r(
            "three-different-starts",
            Variant::forces(false, false),
            "paths coincide, about 0 m: collision (fig. 10a)",
        ),
        r("three-different-starts", Variant::forces(true, false), "final spread 20-30 m (fig. 10b)"),
        r(
            "three-different-starts",
            Variant::forces(false, true),
            "paths coincide, about 0 m: collision (fig. 10c)",
        ),
        r("three-different-starts", Variant::FULL, "spacing about 6 m, all arrive (fig. 10d)"),
        r("three-core-distance", Variant::FULL, "distance to core about 3 m (fig. 12)"),
        r("four-fail", Variant::FULL, "UAV 2 fails at 200 s; the other three regroup and arrive (fig. 15a)"),
        r("three-join", Variant::FULL, "4th joins at 100 s; no turning back; four arrive (fig. 15b, 16)"),
        r("four-dispatch-one", Variant::FULL, "one to (0,90) at 200 s; every group arrives (fig. 15c)"),
        r("four-dispatch-two", Variant::FULL, "two to (90,0) at 200 s; every group arrives (fig. 15d)"),
        r("concave-single", Variant::no_fill(), "single UAV stuck in the trap (fig. 17a)"),
        r("concave-single", Variant::FULL, "single UAV escapes and arrives (fig. 17b)"),
        r("concave-group", Variant::no_fill(), "group stuck in the trap (fig. 17c)"),
        r("concave-group", Variant::FULL, "group escapes, faster than single (fig. 17d)"),
        r("urban-same-base-900", Variant::FULL, "all arrive at (900,900) (fig. 19a)"),
        r("urban-three-bases-900", Variant::FULL, "all arrive at (900,900) (fig. 19b)"),
        r("urban-same-base-400", Variant::FULL, "all arrive at (400,900) (fig. 19c)"),
        r("urban-three-bases-400", Variant::FULL, "all arrive at (400,900) (fig. 19d)"),
    ]
}

/// Where the paper scenarios live: `configs/paper` under the current
/// directory, else the crate's own copy.
pub fn default_configs_dir() -> PathBuf {
    let here = PathBuf::from("configs/paper");
    if here.is_dir() {
        here
    } else {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper"))
    }
}

/// Loads one row's scenario with its variant applied.
pub fn load_row(configs: &Path, row: &Row) -> Result<Scenario, SimError> {
    let mut s = Scenario::load(&configs.join(format!("{}.toml", row.scenario)))?;
    row.variant.apply(&mut s);
    Ok(s)
}

/// Runs one row into `out/<scenario>-<variant>/`.
pub fn run_row(configs: &Path, out: &Path, row: &Row, opts: &SimRunOptions) -> Result<Summary, SimError> {
    let s = load_row(configs, row)?;
    run(&s, &out.join(format!("{}-{}", row.scenario, row.variant.slug())), opts)
}

fn f1(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{x:.1}"))
}

/// One Markdown table: our measured figures beside the paper's.
pub fn markdown_table(results: &[(Row, Summary)]) -> String {
    let mut s = String::new();
    s.push_str(
        "| scenario | variant | min sep. (m) | spacing mean ± std (m) | final spacing (m) | dist. to core mean / max (m) \
         | arrived | time (s) | fills | success | paper |\n",
    );
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|\n");
    for (row, m) in results {
        let sep = match &m.min_separation {
            Some(x) if x.distance_m < m.collision_m => format!("{:.2} (collision)", x.distance_m),
            Some(x) => format!("{:.2}", x.distance_m),
            None => "-".into(),
        };
        let spacing = m.spacing.as_ref().map_or("-".into(), |x| format!("{:.1} ± {:.1}", x.mean_m, x.std_m));
        let core =
            m.core_distance.as_ref().map_or("-".into(), |x| format!("{:.2} / {:.2}", x.mean_m, x.max_m));
        let live = m.uavs.iter().filter(|u| u.live).count();
        let arrived = m.uavs.iter().filter(|u| u.arrived).count();
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {}/{} | {} | {} | {} | {} |",
            row.scenario,
            row.variant.label(),
            sep,
            spacing,
            f1(m.final_spacing_mean_m),
            core,
            arrived,
            live,
            f1(m.time_to_arrive_s),
            m.fills_placed,
            if m.success { "yes" } else { "no" },
            row.paper
        );
    }
    s.push_str(
        "\nmin sep.: closest pair over the whole run; spacing: pairwise distance within groups after the first \
         20 s, until the group arrives; arrived: live UAVs whose group arrived (every live member within \
         the arrival radius at once); time: when every live UAV was first within it.\n",
    );
    s
}
