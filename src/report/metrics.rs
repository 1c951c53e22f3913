//! Run metrics, accumulated tick by tick so a live loop and `render` share
//! one definition.

use super::{Event, EventRecord, GroupRecord, RecorderOptions, RunMeta, TickRecord};
use crate::frame::Vec2;
use crate::swarm::{GroupId, UavId};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Most plot samples kept in memory; beyond it the sampling interval doubles.
const MAX_SAMPLES: usize = 20_000;

/// The closest two live UAVs came.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MinSeparation {
    /// Horizontal distance, metres.
    pub distance_m: f64,
    /// The pair.
    pub uavs: [UavId; 2],
    /// When, seconds.
    pub t_s: f64,
}

/// The closest one of this site's live UAVs came to another site's vehicle
/// (`[cluster]`), by this site's plan of it: the remote vehicle's position
/// is its owner's last report, dead-reckoned to the tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CrossSiteSeparation {
    /// Horizontal distance, metres.
    pub distance_m: f64,
    /// This site's UAV.
    pub uav: UavId,
    /// The other site's vehicle, `site/sysid`.
    pub remote: String,
    /// When, seconds.
    pub t_s: f64,
}

/// The closest a live UAV came to an obstacle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MinClearance {
    /// Distance, metres (negative: inside an obstacle).
    pub distance_m: f64,
    /// Which UAV.
    pub uav: UavId,
    /// When, seconds.
    pub t_s: f64,
}

/// Mean and standard deviation of a distance over the formed part of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpacingStats {
    /// Mean, metres.
    pub mean_m: f64,
    /// Standard deviation, metres.
    pub std_m: f64,
    /// Largest value seen, metres.
    pub max_m: f64,
    /// Number of samples (pairs x ticks, or UAVs x ticks).
    pub samples: u64,
}

/// Per-UAV figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UavSummary {
    /// Which UAV.
    pub id: UavId,
    /// False if it failed or was released.
    pub live: bool,
    /// Its group at the end.
    pub group: Option<GroupId>,
    /// Live, and its group has arrived: every live member within the
    /// arrival radius of the target at once (beyond the formation's
    /// arrival spread for a large group), not undone since by anything but
    /// a new target or a new member. The one arrival rule of the
    /// `arrival` event, the status and the verdict.
    pub arrived: bool,
    /// Horizontal distance flown while live, metres.
    pub path_length_m: f64,
    /// Shortest obstacle-free path from its start to where it ended
    /// (8-connected grid wavefront), metres.
    pub shortest_path_m: Option<f64>,
    /// `path_length_m / shortest_path_m`.
    pub path_ratio: Option<f64>,
    /// Distance to its group's target at the end, metres.
    pub final_distance_to_target_m: Option<f64>,
    /// Its closest approach to an obstacle, metres.
    pub min_clearance_m: f64,
    /// Its battery's lowest and last remaining charge, percent (live
    /// flights whose autopilot reports one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub battery_pct: Option<BatteryRange>,
}

/// A vehicle's battery over the run, percent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BatteryRange {
    /// The lowest charge reported.
    pub min: u8,
    /// The last one.
    pub last: u8,
}

/// Per-group figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupSummary {
    /// Which group.
    pub id: GroupId,
    /// Its last target.
    pub target: Vec2,
    /// Its members at the end (live ones).
    pub members: Vec<UavId>,
    /// When every live member was first within the arrival radius of the
    /// last target, seconds.
    pub arrival_time_s: Option<f64>,
    /// Distance the core travelled, metres.
    pub core_path_length_m: f64,
    /// Largest step back of the core's distance to its target from the best
    /// distance so far, metres (0: the core never turned back).
    pub core_max_backtrack_m: f64,
}

/// Everything `summary.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Scenario or mission name.
    pub name: String,
    /// Every live UAV's group has arrived (see [`UavSummary::arrived`]), no
    /// two UAVs closer than the collision distance, none inside an obstacle.
    pub success: bool,
    /// Two UAVs came closer than `collision_m`, or a UAV entered an obstacle.
    pub collision: bool,
    /// First time every live UAV was within the arrival radius, seconds.
    pub time_to_arrive_s: Option<f64>,
    /// Last recorded time, seconds.
    pub duration_s: f64,
    /// Arrival radius used, metres.
    pub arrival_radius_m: f64,
    /// Collision distance used, metres.
    pub collision_m: f64,
    /// Statistics below ignore the first this many seconds.
    pub settle_s: f64,
    /// Closest pair over the whole run.
    pub min_separation: Option<MinSeparation>,
    /// Closest pair after `settle_s`.
    pub min_separation_settled: Option<MinSeparation>,
    /// Closest pair of one of ours and another site's vehicle over the
    /// whole run; absent without sites.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_separation_cross_site: Option<CrossSiteSeparation>,
    /// Pairwise distance within groups (formation members), after
    /// `settle_s`, while the group is en route.
    pub spacing: Option<SpacingStats>,
    /// Mean pairwise distance within groups at the last tick, metres.
    pub final_spacing_mean_m: Option<f64>,
    /// Distance of each formation member to its core, after `settle_s`.
    pub core_distance: Option<SpacingStats>,
    /// Closest approach of any live UAV to an obstacle.
    pub min_obstacle_clearance: Option<MinClearance>,
    /// Mean of the UAVs' path ratios.
    pub path_ratio_mean: Option<f64>,
    /// Stall events.
    pub stalls: u64,
    /// Backtracking fills placed.
    pub fills_placed: u64,
    /// Fail, join, dispatch, release, set-target and preemption events.
    pub reconfigurations: u64,
    /// Per-UAV figures, by id.
    pub uavs: Vec<UavSummary>,
    /// Per-group figures, by id.
    pub groups: Vec<GroupSummary>,
}

#[derive(Debug, Clone, Default)]
struct Running {
    sum: f64,
    sumsq: f64,
    max: f64,
    n: u64,
}

impl Running {
    fn push(&mut self, x: f64) {
        self.sum += x;
        self.sumsq += x * x;
        if self.n == 0 || x > self.max {
            self.max = x;
        }
        self.n += 1;
    }
    fn stats(&self) -> Option<SpacingStats> {
        if self.n == 0 {
            return None;
        }
        let n = self.n as f64;
        let mean = self.sum / n;
        let var = (self.sumsq / n - mean * mean).max(0.0);
        Some(SpacingStats { mean_m: mean, std_m: var.sqrt(), max_m: self.max, samples: self.n })
    }
}

#[derive(Debug, Clone)]
struct UavAcc {
    first: Vec2,
    last: Vec2,
    path_m: f64,
    live: bool,
    group: Option<GroupId>,
    target: Option<Vec2>,
    min_clear: f64,
    battery: Option<BatteryRange>,
}

#[derive(Debug, Clone)]
struct GroupAcc {
    target: Vec2,
    /// The formation's spread at the last tick (see `GroupRecord`).
    arrival_spread_m: f64,
    members: Vec<UavId>,
    arrived_at: Option<f64>,
    last_core: Option<Vec2>,
    core_path_m: f64,
    best_dist: f64,
    max_backtrack_m: f64,
}

/// Tick-by-tick metrics state.
pub(super) struct Accumulator {
    opts: RecorderOptions,
    t_last: f64,
    min_sep: Option<MinSeparation>,
    min_sep_settled: Option<MinSeparation>,
    min_sep_cross_site: Option<CrossSiteSeparation>,
    min_clear: Option<MinClearance>,
    spacing: Running,
    core_dist: Running,
    final_spacing: Option<f64>,
    time_to_arrive: Option<f64>,
    all_arrived_now: bool,
    uavs: BTreeMap<UavId, UavAcc>,
    groups: BTreeMap<GroupId, GroupAcc>,
    events: Vec<EventRecord>,
    samples: Vec<TickRecord>,
    sample_every_s: f64,
    last_sample_t: f64,
    last: TickRecord,
    index: Vec<(UavId, usize)>,
    scratch_live: Vec<usize>,
    scratch_formed: Vec<usize>,
    scratch_by_x: Vec<usize>,
}

impl Accumulator {
    pub(super) fn new(opts: &RecorderOptions) -> Self {
        Self {
            opts: opts.clone(),
            t_last: 0.0,
            min_sep: None,
            min_sep_settled: None,
            min_sep_cross_site: None,
            min_clear: None,
            spacing: Running::default(),
            core_dist: Running::default(),
            final_spacing: None,
            time_to_arrive: None,
            all_arrived_now: false,
            uavs: BTreeMap::new(),
            groups: BTreeMap::new(),
            events: Vec::new(),
            samples: Vec::new(),
            sample_every_s: opts.plot_every_s.max(0.0),
            last_sample_t: f64::NEG_INFINITY,
            last: TickRecord::default(),
            index: Vec::new(),
            scratch_live: Vec::new(),
            scratch_formed: Vec::new(),
            scratch_by_x: Vec::new(),
        }
    }

    pub(super) fn event(&mut self, e: &EventRecord) {
        self.events.push(e.clone());
    }

    pub(super) fn events(&self) -> &[EventRecord] {
        &self.events
    }

    /// Plot samples, the last tick always included.
    pub(super) fn samples(&self) -> Vec<&TickRecord> {
        let mut v: Vec<&TickRecord> = self.samples.iter().collect();
        if v.last().map(|s| s.t_s) != Some(self.last.t_s) && !self.last.uavs.is_empty() {
            v.push(&self.last);
        }
        v
    }

    /// (uav, start, end) of every live UAV: the shortest path is measured
    /// to where it ended (inside the arrival radius), not to the target
    /// itself, so a UAV that flew straight scores 1.
    pub(super) fn start_goal_pairs(&self) -> Vec<(UavId, Vec2, Vec2)> {
        self.uavs.iter().filter(|(_, u)| u.live).map(|(id, u)| (*id, u.first, u.last)).collect()
    }

    /// Updates every metric with one tick; returns the groups that arrived
    /// at their target this tick.
    pub(super) fn tick(&mut self, tick: &TickRecord) -> Vec<GroupId> {
        let t = tick.t_s;
        self.t_last = t;
        let settled = t >= self.opts.settle_s;
        self.index.clear();
        self.index.extend(tick.uavs.iter().enumerate().map(|(k, u)| (u.id, k)));
        self.index.sort_unstable();
        self.track_groups(tick);
        self.track_uavs(tick);
        self.closest_pairs(tick, settled);
        self.closest_cross_site(tick);
        let arrivals = self.formations(tick, settled);
        self.sample(tick);
        arrivals
    }

    /// Each group's target and members this tick (a new target restarts
    /// its arrival and progress).
    fn track_groups(&mut self, tick: &TickRecord) {
        for g in &tick.groups {
            let ga = self.groups.entry(g.id).or_insert_with(|| GroupAcc {
                target: g.target,
                arrival_spread_m: g.arrival_spread_m,
                members: Vec::new(),
                arrived_at: None,
                last_core: None,
                core_path_m: 0.0,
                best_dist: f64::INFINITY,
                max_backtrack_m: 0.0,
            });
            if ga.target != g.target {
                ga.target = g.target;
                ga.arrived_at = None;
                ga.best_dist = f64::INFINITY;
            }
            // A new member has not arrived yet: the group arrives again
            // once it has (the controller's rule).
            if g.members.iter().any(|m| !ga.members.contains(m)) && !ga.members.is_empty() {
                ga.arrived_at = None;
            }
            ga.arrival_spread_m = g.arrival_spread_m;
            ga.members.clear();
            ga.members.extend(g.members.iter().copied());
        }
    }

    /// Each UAV's path flown and closest approach to an obstacle.
    fn track_uavs(&mut self, tick: &TickRecord) {
        let t = tick.t_s;
        for u in &tick.uavs {
            let p = u.pos.xy();
            let target = u.group.and_then(|g| tick.groups.iter().find(|x| x.id == g)).map(|g| g.target);
            let e = self.uavs.entry(u.id).or_insert_with(|| UavAcc {
                first: p,
                last: p,
                path_m: 0.0,
                live: u.live,
                group: u.group,
                target,
                min_clear: f64::INFINITY,
                battery: None,
            });
            if let Some(pct) = u.battery_pct {
                let min = e.battery.map_or(pct, |b| b.min.min(pct));
                e.battery = Some(BatteryRange { min, last: pct });
            }
            if u.live {
                let step = (p - e.last).norm();
                if step.is_finite() {
                    e.path_m += step;
                }
                e.group = u.group;
                if target.is_some() {
                    e.target = target;
                }
                if u.clearance_m < e.min_clear {
                    e.min_clear = u.clearance_m;
                }
                if self.min_clear.as_ref().is_none_or(|m| u.clearance_m < m.distance_m) {
                    self.min_clear = Some(MinClearance { distance_m: u.clearance_m, uav: u.id, t_s: t });
                }
            }
            e.last = p;
            e.live = u.live;
        }
    }

    /// The closest live pair, any group: a sweep over x, so only the pairs
    /// that can beat the minima so far are measured (O(N log N) per tick
    /// once a minimum is known, not every pair).
    fn closest_pairs(&mut self, tick: &TickRecord, settled: bool) {
        let t = tick.t_s;
        let mut by_x = std::mem::take(&mut self.scratch_by_x);
        by_x.clear();
        by_x.extend(tick.uavs.iter().enumerate().filter(|(_, u)| u.live).map(|(k, _)| k));
        by_x.sort_by(|&a, &b| tick.uavs[a].pos.x.total_cmp(&tick.uavs[b].pos.x).then(a.cmp(&b)));
        let best = |m: &Option<MinSeparation>| m.as_ref().map_or(f64::INFINITY, |m| m.distance_m);
        // Replaces `m` by a closer pair, or by an equally close smaller pair
        // found in this same tick (the result does not hang on the sweep order).
        let better = |m: &Option<MinSeparation>, d: f64, pair: [UavId; 2]| {
            m.as_ref().is_none_or(|m| d < m.distance_m || (d == m.distance_m && m.t_s == t && pair < m.uavs))
        };
        for (i, &ia) in by_x.iter().enumerate() {
            let a = &tick.uavs[ia];
            for &ib in &by_x[i + 1..] {
                let b = &tick.uavs[ib];
                let reach = if settled { best(&self.min_sep_settled) } else { best(&self.min_sep) };
                if b.pos.x - a.pos.x > reach {
                    break;
                }
                let d = (a.pos.xy() - b.pos.xy()).norm();
                let pair = if a.id < b.id { [a.id, b.id] } else { [b.id, a.id] };
                if better(&self.min_sep, d, pair) {
                    self.min_sep = Some(MinSeparation { distance_m: d, uavs: pair, t_s: t });
                }
                if settled && better(&self.min_sep_settled, d, pair) {
                    self.min_sep_settled = Some(MinSeparation { distance_m: d, uavs: pair, t_s: t });
                }
            }
        }
        self.scratch_by_x = by_x;
    }

    /// Keeps the run's closest pair of one of our live UAVs and another
    /// site's vehicle ([`TickRecord::closest_cross_site`]: every such pair;
    /// a site hears tens of remote vehicles, not thousands).
    fn closest_cross_site(&mut self, tick: &TickRecord) {
        let Some((d, u, r)) = tick.closest_cross_site() else { return };
        if self.min_sep_cross_site.as_ref().is_none_or(|m| d < m.distance_m) {
            let remote = r.name();
            self.min_sep_cross_site =
                Some(CrossSiteSeparation { distance_m: d, uav: u.id, remote, t_s: tick.t_s });
        }
    }

    /// Per group: spacing, core distance, arrival, core progress; then
    /// whether every live UAV has arrived. Returns the groups that arrived
    /// this tick.
    fn formations(&mut self, tick: &TickRecord, settled: bool) -> Vec<GroupId> {
        let t = tick.t_s;
        let mut arrivals = Vec::new();
        let mut final_sum = 0.0;
        let mut final_n = 0u64;
        let mut all_arrived = true;
        let mut any_live = false;
        let r = self.opts.arrival_radius_m;
        for g in &tick.groups {
            // Indices into tick.uavs, in reused buffers: no allocation per tick.
            let mut live = std::mem::take(&mut self.scratch_live);
            let mut formed = std::mem::take(&mut self.scratch_formed);
            self.members_present(tick, g, &mut live, &mut formed);
            let arrived =
                !live.is_empty() && live.iter().all(|&ix| g.has_arrived_at(tick.uavs[ix].pos.xy(), r));
            let any_live_here = !live.is_empty();
            self.scratch_live = live;
            let Some(ga) = self.groups.get_mut(&g.id) else {
                self.scratch_formed = formed;
                continue;
            };
            let en_route = ga.arrived_at.is_none();
            for (i, &ia) in formed.iter().enumerate() {
                let a = &tick.uavs[ia];
                for &ib in &formed[i + 1..] {
                    let b = &tick.uavs[ib];
                    let d = (a.pos.xy() - b.pos.xy()).norm();
                    final_sum += d;
                    final_n += 1;
                    if settled && en_route {
                        self.spacing.push(d);
                    }
                }
                if settled && en_route {
                    self.core_dist.push((a.pos.xy() - g.core).norm());
                }
            }
            core_progress(ga, g, !formed.is_empty());
            if arrived && ga.arrived_at.is_none() {
                ga.arrived_at = Some(t);
                arrivals.push(g.id);
            }
            self.scratch_formed = formed;
            if any_live_here {
                any_live = true;
                all_arrived &= arrived;
            }
        }
        // A live UAV outside every group has not arrived.
        if tick.uavs.iter().any(|u| u.live && u.group.is_none()) {
            all_arrived = false;
        }
        self.all_arrived_now = any_live && all_arrived;
        if self.all_arrived_now && self.time_to_arrive.is_none() {
            self.time_to_arrive = Some(t);
        }
        self.final_spacing = (final_n > 0).then(|| final_sum / final_n as f64);
        arrivals
    }

    /// Group `g`'s live members (`live`) and, of those, the ones in
    /// formation (`formed`), as indices into `tick.uavs`.
    fn members_present(
        &self,
        tick: &TickRecord,
        g: &GroupRecord,
        live: &mut Vec<usize>,
        formed: &mut Vec<usize>,
    ) {
        live.clear();
        formed.clear();
        for id in &g.members {
            if let Ok(k) = self.index.binary_search_by_key(id, |(i, _)| *i) {
                let ix = self.index[k].1;
                if tick.uavs[ix].live {
                    live.push(ix);
                    if !is_joining(g, *id) {
                        formed.push(ix);
                    }
                }
            }
        }
    }

    /// Keeps a plot sample when due (halving the samples kept when full).
    fn sample(&mut self, tick: &TickRecord) {
        let t = tick.t_s;
        if t - self.last_sample_t >= self.sample_every_s - 1e-9 {
            self.last_sample_t = t;
            self.samples.push(tick.clone());
            if self.samples.len() >= MAX_SAMPLES {
                let kept: Vec<TickRecord> = self.samples.drain(..).step_by(2).collect();
                self.samples = kept;
                self.sample_every_s = (self.sample_every_s * 2.0).max(1e-3);
            }
        }
        self.last.clone_from(tick);
    }

    pub(super) fn summary(&self, meta: &RunMeta) -> Summary {
        let r = self.opts.arrival_radius_m;
        let shortest: BTreeMap<UavId, Option<f64>> = meta.shortest_path_m.iter().copied().collect();
        let group_target: BTreeMap<GroupId, (Vec2, bool)> =
            self.groups.iter().map(|(id, g)| (*id, (g.target, g.arrived_at.is_some()))).collect();
        let uavs: Vec<UavSummary> = self
            .uavs
            .iter()
            .map(|(id, u)| {
                let target = u.group.and_then(|g| group_target.get(&g).copied());
                let fd = target.map(|(t, _)| (u.last - t).norm());
                let sp = shortest.get(id).copied().flatten();
                UavSummary {
                    id: *id,
                    live: u.live,
                    group: u.group,
                    arrived: u.live && target.is_some_and(|(_, arrived)| arrived),
                    path_length_m: u.path_m,
                    shortest_path_m: sp,
                    path_ratio: sp.filter(|s| *s > 1e-6).map(|s| u.path_m / s),
                    final_distance_to_target_m: fd,
                    min_clearance_m: u.min_clear.clamp(-1e6, 1e6),
                    battery_pct: u.battery,
                }
            })
            .collect();
        let sep_collision = self.min_sep.as_ref().is_some_and(|m| m.distance_m < self.opts.collision_m)
            || self.min_sep_cross_site.as_ref().is_some_and(|m| m.distance_m < self.opts.collision_m);
        let obstacle_collision = self.min_clear.as_ref().is_some_and(|m| m.distance_m < 0.0);
        let collision = sep_collision || obstacle_collision;
        let all_live_arrived =
            uavs.iter().any(|u| u.live) && uavs.iter().filter(|u| u.live).all(|u| u.arrived);
        let ratios: Vec<f64> = uavs.iter().filter_map(|u| u.path_ratio).collect();
        let count = |f: fn(&Event) -> bool| self.events.iter().filter(|e| f(&e.event)).count() as u64;
        let live_members = |g: &GroupAcc| -> Vec<UavId> {
            g.members.iter().copied().filter(|m| self.uavs.get(m).is_some_and(|u| u.live)).collect()
        };
        Summary {
            name: meta.name.clone(),
            success: all_live_arrived && !collision,
            collision,
            time_to_arrive_s: self.time_to_arrive,
            duration_s: self.t_last,
            arrival_radius_m: r,
            collision_m: self.opts.collision_m,
            settle_s: self.opts.settle_s,
            min_separation: self.min_sep.clone(),
            min_separation_settled: self.min_sep_settled.clone(),
            min_separation_cross_site: self.min_sep_cross_site.clone(),
            spacing: self.spacing.stats(),
            final_spacing_mean_m: self.final_spacing,
            core_distance: self.core_dist.stats(),
            min_obstacle_clearance: self.min_clear.clone(),
            path_ratio_mean: (!ratios.is_empty()).then(|| ratios.iter().sum::<f64>() / ratios.len() as f64),
            stalls: count(|e| matches!(e, Event::Stall { .. })),
            fills_placed: count(|e| matches!(e, Event::FillPlaced { .. })),
            reconfigurations: count(Event::is_reconfiguration),
            uavs,
            groups: self
                .groups
                .iter()
                .map(|(id, g)| GroupSummary {
                    id: *id,
                    target: g.target,
                    members: live_members(g),
                    arrival_time_s: g.arrived_at,
                    core_path_length_m: g.core_path_m,
                    core_max_backtrack_m: g.max_backtrack_m,
                })
                .collect(),
        }
    }
}

fn is_joining(g: &GroupRecord, id: UavId) -> bool {
    g.joining.contains(&id)
}

/// The core's path flown and its largest step back from the best distance
/// to the target so far (only while some member is in formation).
fn core_progress(ga: &mut GroupAcc, g: &GroupRecord, any_formed: bool) {
    if let Some(c) = ga.last_core {
        let s = (g.core - c).norm();
        if s.is_finite() {
            ga.core_path_m += s;
        }
    }
    ga.last_core = Some(g.core);
    if any_formed {
        let dist = (g.core - g.target).norm();
        if dist < ga.best_dist {
            ga.best_dist = dist;
        } else if dist - ga.best_dist > ga.max_backtrack_m {
            ga.max_backtrack_m = dist - ga.best_dist;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Vec3;
    use crate::report::UavRecord;
    use crate::swarm::UavState;
    use rand::{Rng, SeedableRng};

    /// The sweep finds the same closest pair (distance, pair, time) as
    /// measuring every pair, over random flocks with ties, dead UAVs and
    /// the settle time crossed.
    #[test]
    fn closest_pair_sweep_matches_every_pair() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for run in 0..40 {
            let opts = RecorderOptions { settle_s: 5.0, ..RecorderOptions::default() };
            let mut acc = Accumulator::new(&opts);
            let (mut brute, mut brute_settled): (Option<MinSeparation>, Option<MinSeparation>) = (None, None);
            let n = rng.random_range(2..60usize);
            let spread = if run % 2 == 0 { 30.0 } else { 400.0 };
            for k in 0..12 {
                let t = k as f64;
                let uavs: Vec<UavRecord> = (0..n)
                    .map(|i| {
                        // Whole metres: many exactly equal distances.
                        let p = Vec3::new(
                            rng.random_range(0..spread as i64) as f64,
                            rng.random_range(0..spread as i64) as f64,
                            -10.0,
                        );
                        let mut u = UavRecord::new(
                            &UavState { id: i as u32 + 1, pos: p, vel: Vec3::zeros() },
                            None,
                            None,
                        );
                        u.live = rng.random_range(0..10) != 0;
                        u
                    })
                    .collect();
                for i in 0..n {
                    for j in i + 1..n {
                        let (a, b) = (&uavs[i], &uavs[j]);
                        if !(a.live && b.live) {
                            continue;
                        }
                        let d = (a.pos.xy() - b.pos.xy()).norm();
                        let m = MinSeparation { distance_m: d, uavs: [a.id, b.id], t_s: t };
                        if brute.as_ref().is_none_or(|x| d < x.distance_m) {
                            brute = Some(m.clone());
                        }
                        if t >= opts.settle_s && brute_settled.as_ref().is_none_or(|x| d < x.distance_m) {
                            brute_settled = Some(m);
                        }
                    }
                }
                acc.tick(&TickRecord { t_s: t, uavs, groups: vec![], remote: vec![] });
                let key = |m: &Option<MinSeparation>| m.as_ref().map(|m| (m.distance_m, m.uavs, m.t_s));
                assert_eq!(key(&acc.min_sep), key(&brute), "run {run} tick {k}");
                assert_eq!(key(&acc.min_sep_settled), key(&brute_settled), "run {run} tick {k} (settled)");
            }
        }
    }

    /// The cross-site figure: ours against the other sites' vehicles only
    /// (a pair of ours or of theirs, closer, does not count), a dead UAV of
    /// ours left out, named `site/sysid`; and under the collision distance
    /// it fails the run.
    #[test]
    fn the_closest_cross_site_pair_is_one_of_ours_and_one_of_theirs() {
        let opts = RecorderOptions { collision_m: 1.0, ..RecorderOptions::default() };
        let mut acc = Accumulator::new(&opts);
        let ours = |id: UavId, x: f64, live: bool| {
            let s = UavState { id, pos: Vec3::new(x, 0.0, -10.0), vel: Vec3::zeros() };
            let mut u = UavRecord::new(&s, None, None);
            u.live = live;
            u
        };
        let theirs = |sysid: u8, x: f64, y: f64| crate::report::RemoteRecord {
            site: "B".into(),
            sysid,
            pos: Vec3::new(x, y, -10.0),
            vel: Vec3::zeros(),
            group: None,
            in_formation: false,
            state: "in_swarm".into(),
            standing: false,
        };
        let tick = |acc: &mut Accumulator, t_s: f64, uavs: Vec<UavRecord>, remote| {
            acc.tick(&TickRecord { t_s, uavs, groups: vec![], remote });
        };
        // Ours 1 m apart, theirs 1 m apart; 5 m across (3 north, 4 east).
        let (near, far) = (theirs(7, 4.0, 4.0), theirs(8, 5.0, 4.0));
        tick(&mut acc, 0.0, vec![ours(1, 0.0, true), ours(2, 1.0, true)], vec![near, far]);
        // A dead one of ours on top of theirs; a live one further off.
        tick(&mut acc, 1.0, vec![ours(1, 6.0, false), ours(2, 0.0, true)], vec![theirs(7, 6.0, 0.0)]);
        let m = acc.min_sep_cross_site.clone().unwrap();
        assert_eq!((m.uav, m.remote.as_str(), m.t_s), (2, "B/7", 0.0), "{m:?}");
        assert!((m.distance_m - 5.0).abs() < 1e-9, "{m:?}");
        let meta = RunMeta {
            name: "t".into(),
            options: opts.clone(),
            bounds: [0.0; 4],
            raster_alt_m: 10.0,
            raster: None,
            shortest_path_m: vec![],
        };
        assert!(!acc.summary(&meta).collision);
        tick(&mut acc, 2.0, vec![ours(2, 5.0, true)], vec![theirs(7, 5.5, 0.0)]);
        assert!(acc.summary(&meta).collision, "0.5 m from another site's vehicle")
    }
}
