//! The scale matrix (`swarmcore experiments scale`): one group of N UAVs
//! from a field of bases 5 m apart across each of the paper's three maps
//! (the irregular obstacles, the concave trap, the 1 km urban map), at
//! N = 3 ... 200, over several seeds of start jitter: does every UAV
//! arrive, how long does it take, and how close do they come. The same
//! scenarios are the offline scale tests' (`tests/offline/controller_scale.rs`).

use super::runner::{run, SimError, SimRunOptions};
use super::scenario::{Scenario, ScenarioError};
use crate::report::Summary;
use std::fmt::Write as _;
use std::path::Path;

/// One map of the matrix: where the group starts and where it goes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScaleMap {
    /// Short name (`irregular`, `concave`, `urban`).
    pub name: &'static str,
    /// The map file in `configs/maps/`.
    pub file: &'static str,
    /// The first base `[north, east]`, metres; the field grows south and east.
    pub base: [f64; 2],
    /// The group's target.
    pub target: [f64; 2],
    /// The longest run, seconds.
    pub duration_s: f64,
}

/// The paper's three fields, with its own starts and targets.
pub const SCALE_MAPS: [ScaleMap; 3] = [
    ScaleMap {
        name: "irregular",
        file: "irregular.toml",
        base: [0.0, 0.0],
        target: [95.0, 97.0],
        duration_s: 400.0,
    },
    ScaleMap {
        name: "concave",
        file: "concave.toml",
        base: [0.0, 0.0],
        target: [95.0, 97.0],
        duration_s: 900.0,
    },
    ScaleMap {
        name: "urban",
        file: "urban.toml",
        base: [30.0, 40.0],
        target: [900.0, 900.0],
        duration_s: 1500.0,
    },
];

/// The group sizes of the matrix.
pub const SCALE_SIZES: [usize; 5] = [3, 10, 30, 100, 200];

/// Spacing of the field of bases, metres (as the demo's).
pub const BASE_SPACING_M: f64 = 5.0;

/// One run of the matrix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScaleRun {
    /// The map.
    pub map: ScaleMap,
    /// How many UAVs, one group.
    pub n: usize,
    /// The seed of the start jitter (1 m) and of k-means.
    pub seed: u64,
    /// `[controller] min_separation_m` when set (the live minimum is 3 m
    /// plus a 1 m margin; offline the default is 2 m).
    pub min_separation_m: Option<f64>,
}

impl ScaleRun {
    /// Its folder name: `irregular-100-s3` (`-sep3` with a separation).
    pub fn slug(&self) -> String {
        let sep = self.min_separation_m.map_or(String::new(), |m| format!("-sep{m}"));
        format!("{}-{}-s{}{sep}", self.map.name, self.n, self.seed)
    }

    /// The scenario: `n` UAVs on a square field of bases (at least three
    /// columns, rows growing south), one group to the map's target at
    /// 15 m, the demo's speed (2.5 m/s, 3 m/s^2) and arrival radius (6 m).
    /// `maps` is the folder of the map files.
    pub fn scenario(&self, maps: &Path) -> Result<Scenario, ScenarioError> {
        let m = &self.map;
        let cols = ((self.n as f64).sqrt().ceil() as usize).max(3);
        let rows = self.n.div_ceil(cols);
        let south = m.base[0] - BASE_SPACING_M * rows as f64 - 20.0;
        let (lo_n, lo_e) = (south.min(m.target[0] - 60.0), (m.base[1] - 20.0).min(m.target[1] - 60.0));
        let hi_n = (m.base[0] + 20.0).max(m.target[0] + 60.0).max(110.0);
        let hi_e = (m.base[1] + BASE_SPACING_M * cols as f64 + 20.0).max(m.target[1] + 60.0).max(110.0);
        let mut t = String::new();
        let _ = writeln!(t, "name = \"scale-{}\"", self.slug());
        let _ = writeln!(t, "description = \"{} UAVs, one group, across the {} map\"", self.n, m.name);
        let _ = writeln!(t, "bounds = [{lo_n:.1}, {lo_e:.1}, {hi_n:.1}, {hi_e:.1}]");
        let _ = writeln!(
            t,
            "[sim]\nduration_s = {:.1}\nseed = {}\nstart_jitter_m = 1.0",
            m.duration_s, self.seed
        );
        t.push_str("state_every_s = 0.5\n");
        t.push_str("[controller]\nv_max_mps = 2.5\na_max_mps2 = 3.0\narrival_radius_m = 6.0\n");
        if let Some(s) = self.min_separation_m {
            let _ = writeln!(t, "min_separation_m = {s:.3}");
        }
        // Resolved beside the scenario, which is placed in `maps`.
        let _ = writeln!(t, "[world]\ninclude = {:?}", m.file);
        for i in 0..self.n {
            let (r, c) = ((i / cols) as f64, (i % cols) as f64);
            let _ = writeln!(
                t,
                "[[uav]]\nid = {}\nstart = [{:.1}, {:.1}]",
                i + 1,
                m.base[0] - BASE_SPACING_M * r,
                m.base[1] + BASE_SPACING_M * c
            );
        }
        let ids: Vec<String> = (1..=self.n).map(|i| i.to_string()).collect();
        let _ = writeln!(
            t,
            "[[group]]\ntarget = [{:.1}, {:.1}]\ncruise_alt_m = 15.0\nuavs = [{}]",
            m.target[0],
            m.target[1],
            ids.join(", ")
        );
        Scenario::from_str_at(&maps.join(format!("scale-{}.toml", self.slug())), &t)
    }
}

/// Every run of the matrix: each map, each size, seeds 1..=`seeds`.
pub fn scale_matrix(seeds: u64, min_separation_m: Option<f64>) -> Vec<ScaleRun> {
    let mut v = Vec::new();
    for map in SCALE_MAPS {
        for n in SCALE_SIZES {
            for seed in 1..=seeds {
                v.push(ScaleRun { map, n, seed, min_separation_m });
            }
        }
    }
    v
}

/// Runs one into `out/<slug>/`.
pub fn run_scale(maps: &Path, out: &Path, r: &ScaleRun, opts: &SimRunOptions) -> Result<Summary, SimError> {
    let s = r.scenario(maps)?;
    run(&s, &out.join(r.slug()), opts)
}

/// One Markdown table, a row per map and size over its seeds: how many
/// arrived with no collision, the time to arrive (median, min-max), the
/// closest pair and obstacle approach of any seed, stalls and fills.
pub fn markdown_table(results: &[(ScaleRun, Summary)]) -> String {
    let mut s = String::from(
        "| map | N | arrived | time to arrive, s: median (min-max) | closest pair, m | closest to an obstacle, m \
         | stalls | fills |\n|---|---|---|---|---|---|---|---|\n",
    );
    let mut keys: Vec<(&str, usize)> = Vec::new();
    for (r, _) in results {
        if !keys.contains(&(r.map.name, r.n)) {
            keys.push((r.map.name, r.n));
        }
    }
    for (map, n) in keys {
        let rs: Vec<&Summary> =
            results.iter().filter(|(r, _)| r.map.name == map && r.n == n).map(|x| &x.1).collect();
        let ok = rs.iter().filter(|m| m.success).count();
        let mut ts: Vec<f64> = rs.iter().filter_map(|m| m.time_to_arrive_s).collect();
        ts.sort_by(f64::total_cmp);
        let time = match (ts.first(), ts.last()) {
            (Some(a), Some(b)) => format!("{:.0} ({a:.0}-{b:.0})", ts[ts.len() / 2]),
            _ => "-".into(),
        };
        let sep = rs
            .iter()
            .filter_map(|m| m.min_separation.as_ref().map(|x| x.distance_m))
            .fold(f64::INFINITY, f64::min);
        let clear = rs
            .iter()
            .filter_map(|m| m.min_obstacle_clearance.as_ref().map(|x| x.distance_m))
            .fold(f64::INFINITY, f64::min);
        let range = |f: fn(&Summary) -> u64| {
            let v: Vec<u64> = rs.iter().map(|m| f(m)).collect();
            format!("{}-{}", v.iter().min().unwrap_or(&0), v.iter().max().unwrap_or(&0))
        };
        let _ = writeln!(
            s,
            "| {map} | {n} | {ok}/{} | {time} | {sep:.2} | {clear:.2} | {} | {} |",
            rs.len(),
            range(|m| m.stalls),
            range(|m| m.fills_placed)
        );
    }
    s
}

/// The open spot nearest the point opposite `field` about `centre` (the
/// most clearance within 40 m and 8 degrees of it), where a formation can
/// settle: a target beside a building leaves the members behind it with
/// no way into the formation's disc.
fn open_spot_opposite(
    world: &crate::world::World,
    centre: crate::frame::Vec2,
    field: crate::frame::Vec2,
) -> crate::frame::Vec2 {
    let opposite = centre * 2.0 - field;
    let (ro, ao) = ((opposite - centre).norm(), (opposite - centre).y.atan2((opposite - centre).x));
    let mut target = opposite;
    let mut best = world.clearance(opposite, 15.0);
    for dr in -4..=4 {
        for da in -4..=4 {
            let (r, a) = (ro + 10.0 * dr as f64, ao + (2.0 * da as f64).to_radians());
            let c = centre + crate::frame::Vec2::new(a.cos(), a.sin()) * r;
            let clear = world.clearance(c, 15.0);
            if clear > best && c.x > 20.0 && c.y > 20.0 && c.x < 980.0 && c.y < 980.0 {
                (target, best) = (c, clear);
            }
        }
    }
    target
}

/// The far mark: `groups` groups of `per_group` UAVs across the 1 km urban
/// map, each from a field of bases 5 m apart on a ring about the map's
/// centre (in the open, clear of every building by 3 m) to the open spot
/// nearest the point opposite it, so that every group crosses the others
/// in the middle.
/// `maps` is the folder of the map files.
pub fn far_mark(maps: &Path, groups: usize, per_group: usize) -> Result<Scenario, SimError> {
    let probe = Scenario::from_str_at(
        &maps.join("far-mark-probe.toml"),
        "name = \"probe\"\n[world]\ninclude = \"urban.toml\"\n[[uav]]\nid = 1\nstart = [0.0, 0.0]\n\
         [[group]]\ntarget = [1.0, 1.0]\nuavs = [1]\n",
    )?;
    let world = crate::world::World::from_config_at(&probe.world, &probe.path, probe.base_dir(), None)?;
    let cols = (per_group as f64).sqrt().ceil() as usize;
    let half = 0.5 * BASE_SPACING_M * (cols - 1) as f64;
    let centre = crate::frame::Vec2::new(500.0, 500.0);
    let mut t = String::from(
        "name = \"far-mark\"\ndescription = \"far mark\"\nbounds = [-20.0, -20.0, 1020.0, 1020.0]\n",
    );
    t.push_str("[sim]\nduration_s = 3000.0\nseed = 1\nstate_every_s = 1.0\n");
    // The fill budget of ten groups, not of one (40 fills, 10 000 m^2, were
    // spent by 160 s where the ten groups cross).
    t.push_str("[controller]\nv_max_mps = 2.5\na_max_mps2 = 3.0\narrival_radius_m = 6.0\n");
    let _ = writeln!(t, "max_fills = {}\nmax_fill_area_m2 = {:.1}", 40 * groups, 10_000.0 * groups as f64);
    t.push_str("[world]\ninclude = \"urban.toml\"\n");
    let mut id = 1usize;
    let mut group_lines = String::new();
    for g in 0..groups {
        let a = std::f64::consts::TAU * g as f64 / groups as f64;
        let dir = crate::frame::Vec2::new(a.cos(), a.sin());
        // The first ring radius (from 440 m inward, then outward) whose
        // whole field is clear.
        let field = (0..40)
            .map(|k| 440.0 + if k % 2 == 0 { -5.0 } else { 5.0 } * (k / 2) as f64)
            .map(|r| centre + dir * r)
            .find(|c| {
                (0..per_group).all(|i| {
                    let p = c + crate::frame::Vec2::new(
                        BASE_SPACING_M * (i / cols) as f64 - half,
                        BASE_SPACING_M * (i % cols) as f64 - half,
                    );
                    world.clearance(p, 15.0) > 3.0 && p.x > 0.0 && p.y > 0.0 && p.x < 1000.0 && p.y < 1000.0
                })
            })
            .ok_or_else(|| {
                SimError::Setup(format!("far mark: no clear field of bases for group {}", g + 1))
            })?;
        let target = open_spot_opposite(&world, centre, field);
        let first = id;
        for i in 0..per_group {
            let p = field
                + crate::frame::Vec2::new(
                    BASE_SPACING_M * (i / cols) as f64 - half,
                    BASE_SPACING_M * (i % cols) as f64 - half,
                );
            let _ = writeln!(t, "[[uav]]\nid = {id}\nstart = [{:.1}, {:.1}]", p.x, p.y);
            id += 1;
        }
        let ids: Vec<String> = (first..id).map(|i| i.to_string()).collect();
        let _ = writeln!(
            group_lines,
            "[[group]]\ntarget = [{:.1}, {:.1}]\ncruise_alt_m = 15.0\nuavs = [{}]",
            target.x,
            target.y,
            ids.join(", ")
        );
    }
    t.push_str(&group_lines);
    Ok(Scenario::from_str_at(&maps.join("far-mark.toml"), &t)?)
}
