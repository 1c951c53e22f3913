//! Groups, virtual cores, targets, reconfiguration and local-minimum
//! handling; [`Swarm::tick`] turns one snapshot of every UAV into setpoints.
//!
//! OWNER: controller helper. The signatures below are the contract `sim`,
//! `commander` and `api` build against; extend freely, change only with care.
//!
//! One tick, for N UAVs in k groups, costs O(N) (a counting sort builds the
//! neighbour grid; only a swarm too spread out for a dense grid sorts, O(N
//! log N)): each group's virtual core is one centroid, every UAV looks only
//! at the UAVs of the grid cells around it (cell = the widest reach of the
//! repulsion and the pair brake, query clipped to the farthest neighbour
//! that can matter this tick; each pair evaluated once for both of its
//! UAVs) and at the obstacles the world's spatial index returns in range. The paper's all-pairs form is kept behind
//! [`TickMethod`] as the reference.

pub mod kmeans;
pub mod params;
pub mod wavefront;

pub use params::ControllerParams;

use crate::apf;
use crate::frame::{Vec2, Vec3};
use crate::world::{Aabb, ObstacleHit, ObstacleId, World};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, VecDeque};
use wavefront::BoolRaster;

/// A UAV's identity in the swarm. In the commander it is the vehicle's
/// MAVLink sysid (one network) or a fleet-wide number (several networks).
pub type UavId = u32;
/// A group's identity; stable for the group's life, never reused.
pub type GroupId = u32;

/// One UAV as the controller sees it: mission frame, NED metres and m/s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UavState {
    /// Which UAV.
    pub id: UavId,
    /// Position, mission frame NED (z down: altitude is `-pos.z`).
    pub pos: Vec3,
    /// Velocity, mission frame NED.
    pub vel: Vec3,
}

/// The four force terms of the paper acting on one UAV this tick (horizontal).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Forces {
    /// Goal attraction, (mu_p + mu_t) scaled (eq. 28), with the stall nudge.
    pub attraction: Vec2,
    /// Obstacle repulsion (eq. 23-26).
    pub obstacle: Vec2,
    /// Inter-UAV repulsion (eq. 17-20).
    pub uav: Vec2,
    /// Virtual-core attraction (eq. 12-13).
    pub core: Vec2,
}

impl Forces {
    /// The resultant of the four terms.
    pub fn total(&self) -> Vec2 {
        self.attraction + self.obstacle + self.uav + self.core
    }
}

/// What the controller asks one UAV to do: a position a short lead ahead and
/// a velocity feed-forward, mission frame (type_mask position + velocity).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Setpoint {
    /// Which UAV.
    pub id: UavId,
    /// Target position, mission frame NED.
    pub pos: Vec3,
    /// Velocity feed-forward, mission frame NED.
    pub vel: Vec3,
    /// The force terms that produced it, for logs and plots.
    pub forces: Forces,
}

/// Errors of the reconfiguration operations, worded for an operator.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SwarmError {
    /// No UAV with that id is known to the swarm.
    #[error("unknown UAV {0}")]
    UnknownUav(UavId),
    /// The UAV has failed (lost link) and cannot be commanded.
    #[error("UAV {0} has failed")]
    UavFailed(UavId),
    /// No group with that id.
    #[error("unknown group {0}")]
    UnknownGroup(GroupId),
    /// A target or parameter is not usable.
    #[error("{0}")]
    Invalid(String),
}

/// A group to create: who is in it, where it goes and how high it flies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupSpec {
    /// Its UAVs (unknown ids are registered).
    pub members: Vec<UavId>,
    /// Target, mission frame `[north, east]` metres.
    pub target: Vec2,
    /// Cruise altitude, metres up.
    pub cruise_alt_m: f64,
}

/// What a group is doing, for logs, plots and the HTTP status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GroupPhase {
    /// Some member is still converging on the core (take-off, join).
    Forming,
    /// In formation, making progress.
    Cruising,
    /// Little net progress toward the target over the stall window (mu_t grows).
    Stalled,
    /// Backing off along the members' trails after placing a fill.
    Backtracking,
    /// Every live member is within the arrival radius of the target.
    Arrived,
}

/// A UAV's standing in the swarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UavStatus {
    /// Seen (or registered) but in no group: gets no setpoints.
    Idle,
    /// In a group, under control.
    Active,
    /// Failed (lost link, crash): never commanded again.
    Failed,
    /// Released by the operator or preempted: gets no setpoints until it joins.
    Released,
}

/// How [`Swarm::tick`] computes the inter-UAV terms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TickMethod {
    /// Neighbour grid for repulsion, virtual core for attraction: O(N).
    #[default]
    VirtualCore,
    /// Every pair for repulsion, virtual core for attraction: O(N^2), the
    /// reference the grid is tested against.
    AllPairs,
    /// The paper's way: every pair for repulsion and the pairwise springs of
    /// eq. 10-11 for attraction, O(N^2). For tests and the benchmark.
    Paper,
}

/// A backtracking fill placed by the swarm (a virtual obstacle).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Fill {
    /// Its obstacle in the world.
    pub obstacle: ObstacleId,
    /// Centre, mission frame.
    pub center: Vec2,
    /// Radius R1, metres.
    pub radius_m: f64,
    /// The group whose stall placed it.
    pub group: GroupId,
    /// When, seconds.
    pub t_s: f64,
}

/// One group as logs and the HTTP status show it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GroupSnapshot {
    /// Group id.
    pub id: GroupId,
    /// Live members, ascending.
    pub members: Vec<UavId>,
    /// Members not yet in formation (joining): pulled to the core, not pulling it.
    pub joining: Vec<UavId>,
    /// Virtual core (centroid of the members in formation), mission frame.
    pub core: Vec2,
    /// Target, mission frame.
    pub target: Vec2,
    /// Cruise altitude, metres up.
    pub cruise_alt_m: f64,
    /// Disturbance weight mu_t (eq. 28-29).
    pub mu_t: f64,
    /// What it is doing.
    pub phase: GroupPhase,
    /// Fills this group's stalls placed.
    pub fills_placed: u32,
}

/// One UAV's membership.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct UavSnapshot {
    /// UAV id.
    pub id: UavId,
    /// Its group, if any.
    pub group: Option<GroupId>,
    /// Standing.
    pub status: UavStatus,
    /// Whether it counts toward its group's core.
    pub in_formation: bool,
}

/// The swarm's state for logs and the commander's HTTP status.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SwarmSnapshot {
    /// Time of the last tick, seconds (None before the first).
    pub t_s: Option<f64>,
    /// Every group, ascending id.
    pub groups: Vec<GroupSnapshot>,
    /// Every known UAV, ascending id.
    pub uavs: Vec<UavSnapshot>,
    /// Every fill placed, in order.
    pub fills: Vec<Fill>,
    /// Fills considered and refused (would cover the goal, seal the only
    /// corridor, or exceed the caps).
    pub fills_refused: u32,
}

#[derive(Debug, Clone)]
struct Group {
    id: GroupId,
    members: Vec<UavId>,
    target: Vec2,
    cruise_alt_m: f64,
    core: Vec2,
    n_formation: usize,
    mu_t: f64,
    phase: GroupPhase,
    /// (t, best distance to target so far, core) over the stall window.
    progress: VecDeque<(f64, f64, Vec2)>,
    best_rho: f64,
    stalled_since: Option<f64>,
    /// best_rho when the current stall began.
    stall_rho: f64,
    /// Side switches of the current stall.
    sweep_k: u32,
    /// Obstacle coverage around the lead member at the last probe.
    coverage: f64,
    cap_since: Option<f64>,
    nudge_sign: f64,
    /// Where the last stall began and which way it nudged.
    last_stall: Option<(Vec2, f64)>,
    fills_placed: u32,
    from_kmeans: bool,
    backtrack_since: Option<f64>,
    backtrack_fill: Option<ObstacleId>,
    /// Centres of the fills the current backtrack backs away from.
    backtrack_centers: Vec<Vec2>,
    fill_retry_after_s: f64,
    last_probe_s: f64,
    obstacle_sum: Vec2,
    arrived: bool,
}

impl Group {
    fn new(id: GroupId, members: Vec<UavId>, target: Vec2, cruise_alt_m: f64) -> Self {
        Self {
            id,
            members,
            target,
            cruise_alt_m,
            core: target,
            n_formation: 0,
            mu_t: 0.0,
            phase: GroupPhase::Forming,
            progress: VecDeque::new(),
            best_rho: f64::INFINITY,
            stalled_since: None,
            stall_rho: f64::INFINITY,
            sweep_k: 0,
            coverage: 0.0,
            cap_since: None,
            nudge_sign: 1.0,
            last_stall: None,
            fills_placed: 0,
            from_kmeans: false,
            backtrack_since: None,
            backtrack_fill: None,
            backtrack_centers: Vec::new(),
            fill_retry_after_s: f64::NEG_INFINITY,
            last_probe_s: f64::NEG_INFINITY,
            obstacle_sum: Vec2::zeros(),
            arrived: false,
        }
    }

    fn reset_stall(&mut self) {
        self.progress.clear();
        self.best_rho = f64::INFINITY;
        self.stalled_since = None;
        self.cap_since = None;
        self.mu_t = 0.0;
        self.coverage = 0.0;
    }
}

#[derive(Debug, Clone, Copy)]
struct Backtrack {
    /// The member's own backtrack point (paper step 4).
    target_index: usize,
    /// Where the member is along its trail (its nearest trail point).
    next_index: usize,
    /// The trail point it is pulled toward.
    aim_index: usize,
    /// Whether it has reached its own backtrack point.
    done: bool,
}

#[derive(Debug, Clone)]
struct Uav {
    status: UavStatus,
    group: Option<GroupId>,
    in_formation: bool,
    last_pos: Option<Vec2>,
    cmd_vel: Option<Vec2>,
    trail: VecDeque<Vec2>,
    backtrack: Option<Backtrack>,
}

impl Uav {
    fn new() -> Self {
        Self {
            status: UavStatus::Idle,
            group: None,
            in_formation: false,
            last_pos: None,
            cmd_vel: None,
            trail: VecDeque::new(),
            backtrack: None,
        }
    }
}

/// `v.floor() as i64` (saturating, NaN to 0) without a call into libm
/// (the baseline x86-64 target has no rounding instruction).
#[inline]
fn floor_i64(v: f64) -> i64 {
    let t = v as i64;
    if (t as f64) > v {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// Uniform neighbour grid (cell side >= the query reach): every neighbour
/// within reach of a UAV is in the 3 x 3 cells around it, and a query
/// visits only those of them that the reach's box around the point
/// touches. Built each tick by a counting sort into flat arrays reused
/// across ticks (no per-tick allocation once warm): the UAVs' positions lie
/// in cell order in one contiguous array, so a query scans memory linearly.
/// Dense (`nx * ny` cells, O(1) per query) when the swarm's extent allows,
/// else sparse (keys sorted by cell, two binary searches per row) so that
/// one far outlier cannot blow up the memory.
///
/// Visiting order, which fixes the order forces are summed in: cell rows
/// by ascending x, then ascending y, then ascending UAV index within a cell.
#[derive(Debug, Clone, Default)]
struct NeighbourGrid {
    cell_m: f64,
    dense: bool,
    x0: i64,
    y0: i64,
    nx: usize,
    ny: usize,
    /// Dense: first slot of each cell (len nx * ny + 1).
    start: Vec<u32>,
    /// Dense: scratch cursor of the counting sort (len nx * ny).
    cursor: Vec<u32>,
    /// Per slot (cell order): the UAV's index in the tick's states.
    order: Vec<u32>,
    /// Per slot: the UAV's position.
    pts: Vec<Vec2>,
    /// Per UAV (state index): its cell, or None without a usable position.
    cells: Vec<Option<(i64, i64)>>,
    /// Sparse: per slot, its cell (sorted), and the sort's scratch.
    keys: Vec<(i64, i64)>,
    sort: Vec<(i64, i64, u32)>,
    /// Per slot: the UAV's velocity (made finite), for the pair brake.
    vel: Vec<Vec2>,
    /// Per slot: squared distance from which on this UAV's brake cannot
    /// bind on a neighbour, whatever the direction (see `set_cuts`).
    brake_sq: Vec<f64>,
    /// Per slot: squared distance from which on the UAV neither repels nor
    /// brakes a neighbour (at most the query reach squared).
    cut_sq: Vec<f64>,
    /// The largest of `cut_sq`: no UAV matters to a neighbour farther than
    /// its square root this tick, so queries are clipped to it.
    max_cut_sq: f64,
    /// Per UAV (state index): its slot, or `u32::MAX` without a position.
    slot_of: Vec<u32>,
    /// Per slot: the UAV's position in cell units (`pos / cell_m`, the
    /// quotient its cell came from), so a query divides nothing; `quot`
    /// the same per state (zero without a position).
    pts_cell: Vec<Vec2>,
    quot: Vec<Vec2>,
    /// Per slot: the inter-UAV repulsion on it, summed by `pair_pass` in
    /// visiting order.
    acc: Vec<Vec2>,
    /// Per slot: its pair brakes `(e, bound)` in ascending neighbour state
    /// index, at `brakes[brake_start[k]..brake_start[k + 1]]`.
    brakes: Vec<(Vec2, f64)>,
    brake_start: Vec<u32>,
    /// `pair_pass` scratch: `(owner slot, neighbour, e, bound)` as found,
    /// and the same ordered by neighbour.
    found: Vec<(u32, u32, Vec2, f64)>,
    by_j: Vec<(u32, u32, Vec2, f64)>,
    count_j: Vec<u32>,
}

/// The tick's constants of the pair terms (repulsion and pair brake) that
/// [`NeighbourGrid::pair_pass`] needs.
#[derive(Debug, Clone, Copy)]
struct PairLaw {
    min_separation_m: f64,
    pair_reach_m: f64,
    rho0_m: f64,
    eta: f64,
    v_cmd_max: f64,
    a_mps2: f64,
    react_s: f64,
}

impl NeighbourGrid {
    /// A position in cell units, `p / cell_m`: its cell is the floor.
    fn quotient(&self, p: Vec2) -> Vec2 {
        Vec2::new(p.x / self.cell_m, p.y / self.cell_m)
    }

    fn build(&mut self, pos: &[Option<Vec2>], cell_m: f64) {
        self.cell_m = if cell_m.is_finite() && cell_m > 0.0 { cell_m } else { 1.0 };
        self.cells.clear();
        let (mut lo, mut hi) = ((i64::MAX, i64::MAX), (i64::MIN, i64::MIN));
        let mut n = 0usize;
        self.quot.clear();
        for p in pos {
            let u = p.map(|p| self.quotient(p)).unwrap_or_else(Vec2::zeros);
            self.quot.push(u);
            let c = p.map(|_| (floor_i64(u.x), floor_i64(u.y)));
            if let Some((a, b)) = c {
                lo = (lo.0.min(a), lo.1.min(b));
                hi = (hi.0.max(a), hi.1.max(b));
                n += 1;
            }
            self.cells.push(c);
        }
        self.slot_of.clear();
        self.slot_of.resize(pos.len(), u32::MAX);
        let span = |a: i64, b: i64| (b as i128 - a as i128 + 1).max(0) as u128;
        let area = if n > 0 { span(lo.0, hi.0) * span(lo.1, hi.1) } else { 0 };
        self.dense = n > 0 && area <= (4 * n + 1024) as u128;
        self.order.clear();
        self.pts.clear();
        if self.dense {
            self.x0 = lo.0;
            self.y0 = lo.1;
            self.nx = span(lo.0, hi.0) as usize;
            self.ny = span(lo.1, hi.1) as usize;
            let nc = self.nx * self.ny;
            self.start.clear();
            self.start.resize(nc + 1, 0);
            for (a, b) in self.cells.iter().flatten() {
                let c = (a - self.x0) as usize * self.ny + (b - self.y0) as usize;
                self.start[c + 1] += 1;
            }
            for c in 0..nc {
                self.start[c + 1] += self.start[c];
            }
            self.order.resize(n, 0);
            self.pts.resize(n, Vec2::zeros());
            self.cursor.clear();
            self.cursor.extend_from_slice(&self.start[..nc]);
            for (i, (cell, p)) in self.cells.iter().zip(pos).enumerate() {
                if let (Some((a, b)), Some(p)) = (cell, p) {
                    let c = (a - self.x0) as usize * self.ny + (b - self.y0) as usize;
                    let k = self.cursor[c] as usize;
                    self.order[k] = i as u32;
                    self.pts[k] = *p;
                    self.slot_of[i] = k as u32;
                    self.cursor[c] += 1;
                }
            }
        } else {
            self.sort.clear();
            for (i, c) in self.cells.iter().enumerate() {
                if let Some((a, b)) = c {
                    self.sort.push((*a, *b, i as u32));
                }
            }
            self.sort.sort_unstable();
            self.keys.clear();
            for (k, &(a, b, i)) in self.sort.iter().enumerate() {
                self.keys.push((a, b));
                self.order.push(i);
                self.pts.push(pos[i as usize].unwrap_or_else(Vec2::zeros));
                self.slot_of[i as usize] = k as u32;
            }
        }
        self.pts_cell.clear();
        self.pts_cell.extend(self.order.iter().map(|&i| self.quot[i as usize]));
    }

    /// Fills each slot's velocity and cuts. The pair brake of UAV `i` on
    /// neighbour `j` at distance `d` binds only if `v_j . e +
    /// stopping_speed(d - min_sep) < v_cmd_max`, and `v_j . e >= -|v_j|`:
    /// with `c = v_cmd_max + |v_j|` (widened by a rounding margin) it cannot
    /// bind once the gap reaches `c react + c^2 / (2 a)`, where
    /// `stopping_speed` reaches `c`. Repulsion acts only below rho_0. So a
    /// neighbour beyond both is skipped on its squared distance, with the
    /// same result as evaluating it.
    fn set_cuts(
        &mut self,
        states: &[UavState],
        p: &ControllerParams,
        reach_sq: f64,
        v_cmd_max: f64,
        a_mps2: f64,
        react_s: f64,
    ) {
        // The same floors as `stopping_speed`.
        let a = if a_mps2.is_finite() { a_mps2.max(1e-6) } else { 1e-6 };
        let r = if react_s.is_finite() { react_s.max(1e-3) } else { 1e-3 };
        let rho0_sq = p.rho0_uav_m * p.rho0_uav_m * (1.0 + 1e-12);
        self.vel.clear();
        self.brake_sq.clear();
        self.cut_sq.clear();
        let mut max_cut_sq = 0.0f64;
        for &j in &self.order {
            let vj = apf::finite_or_zero(states[j as usize].vel.xy());
            let c = (v_cmd_max + vj.norm()) * (1.0 + 1e-9) + 1e-9 * (1.0 + a * r);
            let gap = (c * r + c * c / (2.0 * a)) * (1.0 + 1e-9) + 1e-9;
            let rb = p.min_separation_m + gap;
            let brake_sq =
                if rb.is_finite() && rb > 0.0 { rb * rb * (1.0 + 1e-9) + 1e-9 } else { f64::INFINITY };
            let m = rho0_sq.max(brake_sq);
            // (NaN reach: nothing passes, as in the unfiltered test.)
            let cut = if m < reach_sq { m } else { reach_sq };
            self.vel.push(vj);
            self.brake_sq.push(brake_sq);
            self.cut_sq.push(cut);
            // (NaN cuts leave it: they let nothing pass.)
            max_cut_sq = max_cut_sq.max(cut);
        }
        self.max_cut_sq = max_cut_sq;
    }

    /// How far a query must look this tick, metres (see `max_cut_sq`).
    fn query_reach_m(&self) -> f64 {
        self.max_cut_sq.sqrt()
    }

    /// Cell range `[lo, hi]` along one axis that a reach of `w` cells
    /// around coordinate `u` (in cells) touches, within the 3 x 3 block
    /// around cell `c` (widened by a rounding margin: an extra cell only
    /// costs a scan).
    fn axis_range(u: f64, w: f64, c: i64) -> (i64, i64) {
        let (lo3, hi3) = (c.saturating_sub(1), c.saturating_add(1));
        if !(w.is_finite() && w >= 0.0) {
            return (lo3, hi3);
        }
        let margin = 1e-9 * (1.0 + u.abs() + w);
        (lo3.max(floor_i64(u - w - margin)), hi3.min(floor_i64(u + w + margin)))
    }

    /// The runs of slots `a..b` (at most three, ascending) holding the UAVs
    /// of the cells around slot `k` that a reach of `w` cells touches.
    fn runs(&self, k: usize, w: f64) -> ([(usize, usize); 3], usize) {
        let mut out = [(0, 0); 3];
        let mut n = 0;
        let Some((cx, cy)) = self.cells[self.order[k] as usize] else { return (out, 0) };
        let u = self.pts_cell[k];
        let (xlo, xhi) = Self::axis_range(u.x, w, cx);
        let (ylo, yhi) = Self::axis_range(u.y, w, cy);
        if xlo > xhi || ylo > yhi {
            return (out, 0);
        }
        if self.dense {
            let (xe, ye) = (self.x0 + self.nx as i64 - 1, self.y0 + self.ny as i64 - 1);
            let (ylo, yhi) = (ylo.max(self.y0), yhi.min(ye));
            if ylo > yhi {
                return (out, 0);
            }
            for x in xlo.max(self.x0)..=xhi.min(xe) {
                let row = (x - self.x0) as usize * self.ny;
                let a = self.start[row + (ylo - self.y0) as usize] as usize;
                let b = self.start[row + (yhi - self.y0) as usize + 1] as usize;
                if a < b {
                    out[n] = (a, b);
                    n += 1;
                }
            }
            return (out, n);
        }
        let mut x = xlo;
        loop {
            let a = self.keys.partition_point(|k| *k < (x, ylo));
            let b = self.keys.partition_point(|k| *k <= (x, yhi));
            if a < b {
                out[n] = (a, b);
                n += 1;
            }
            if x >= xhi {
                break;
            }
            x += 1;
        }
        (out, n)
    }

    /// Every pair's inter-UAV terms, each pair evaluated once for both of
    /// its UAVs (the distance, direction, stopping speed and repulsion are
    /// the same up to sign): fills `acc` and the pair brakes. UAV `i` takes
    /// neighbour `j` when their squared distance is below `j`'s cut (see
    /// `set_cuts`), as a scan of `i`'s cells would. Slots are visited in
    /// ascending order and each takes its pairs with the slots after it,
    /// so every slot's repulsion is summed in ascending neighbour slot
    /// order, the order a scan of its own cells visits them in: the same
    /// sums, to the bit.
    fn pair_pass(&mut self, states: &[UavState], law: &PairLaw) {
        let n = self.pts.len();
        let w = self.query_reach_m() / self.cell_m;
        let mut acc = std::mem::take(&mut self.acc);
        acc.clear();
        acc.resize(n, Vec2::zeros());
        let mut count = std::mem::take(&mut self.brake_start);
        count.clear();
        count.resize(n + 1, 0);
        let mut found = std::mem::take(&mut self.found);
        found.clear();
        let (pts, order, vel) = (&self.pts[..n], &self.order[..n], &self.vel[..n]);
        let (cut_sq, brake_sq) = (&self.cut_sq[..n], &self.brake_sq[..n]);
        for a in 0..n {
            let (runs, nr) = self.runs(a, w);
            let (qa, cut_a, brake_a) = (pts[a], cut_sq[a], brake_sq[a]);
            for &(lo, hi) in &runs[..nr] {
                for b in lo.max(a + 1)..hi.min(n) {
                    let qb = pts[b];
                    let d2 = (qb - qa).norm_squared();
                    // Does a take b, does b take a?
                    let (ta, tb) = (d2 < cut_sq[b], d2 < cut_a);
                    if !(ta || tb) {
                        continue;
                    }
                    let d = d2.sqrt();
                    let near = d > 1e-9 && d - law.min_separation_m < law.pair_reach_m;
                    let (ba, bb) = (ta && near && d2 < brake_sq[b], tb && near && d2 < brake_a);
                    if ba || bb {
                        let e = (qb - qa) / d;
                        let ss = stopping_speed(d - law.min_separation_m, law.a_mps2, law.react_s);
                        if ba {
                            let bound = vel[b].dot(&e) + ss;
                            if bound < law.v_cmd_max {
                                found.push((a as u32, order[b], e, bound));
                                count[a + 1] += 1;
                            }
                        }
                        if bb {
                            let e = -e;
                            let bound = vel[a].dot(&e) + ss;
                            if bound < law.v_cmd_max {
                                found.push((b as u32, order[a], e, bound));
                                count[b + 1] += 1;
                            }
                        }
                    }
                    if !(d < law.rho0_m) {
                        continue;
                    }
                    if d >= apf::MIN_DISTANCE_M {
                        // The force on b is exactly the negative (the ids
                        // only matter to coincident pairs).
                        let f = apf::uav_repulsion_at(qa, qb, d, d2, 0, 0, law.eta, law.rho0_m);
                        if ta {
                            acc[a] += f;
                        }
                        if tb {
                            acc[b] -= f;
                        }
                    } else {
                        let (ia, ib) = (states[order[a] as usize].id, states[order[b] as usize].id);
                        if ta {
                            acc[a] += apf::uav_repulsion_at(qa, qb, d, d2, ia, ib, law.eta, law.rho0_m);
                        }
                        if tb {
                            acc[b] += apf::uav_repulsion_at(qb, qa, d, d2, ib, ia, law.eta, law.rho0_m);
                        }
                    }
                }
            }
        }
        for k in 0..n {
            count[k + 1] += count[k];
        }
        // Two stable counting sorts, by neighbour then by owner: each
        // slot's brakes in ascending neighbour state index.
        let ns = states.len();
        let mut count_j = std::mem::take(&mut self.count_j);
        count_j.clear();
        count_j.resize(ns + 1, 0);
        for f in &found {
            count_j[f.1 as usize + 1] += 1;
        }
        for j in 0..ns {
            count_j[j + 1] += count_j[j];
        }
        let mut by_j = std::mem::take(&mut self.by_j);
        by_j.clear();
        by_j.resize(found.len(), (0, 0, Vec2::zeros(), 0.0));
        for f in &found {
            let c = &mut count_j[f.1 as usize];
            by_j[*c as usize] = *f;
            *c += 1;
        }
        self.brakes.clear();
        self.brakes.resize(found.len(), (Vec2::zeros(), 0.0));
        self.cursor.clear();
        self.cursor.extend_from_slice(&count[..n]);
        for &(k, _, e, bound) in &by_j {
            let c = &mut self.cursor[k as usize];
            self.brakes[*c as usize] = (e, bound);
            *c += 1;
        }
        self.count_j = count_j;
        self.by_j = by_j;
        self.acc = acc;
        self.brake_start = count;
        self.found = found;
    }
}

/// A fast, deterministic hasher for UAV ids (the per-tick lookups of a
/// large swarm; SipHash's DoS resistance buys nothing for our own ids).
#[derive(Debug, Default, Clone, Copy)]
struct IdHasher(u64);

impl std::hash::Hasher for IdHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 = (self.0.rotate_left(5) ^ u64::from(*b)).wrapping_mul(0x517c_c1b7_2722_0a95);
        }
    }
    fn write_u32(&mut self, n: u32) {
        self.0 = (self.0.rotate_left(5) ^ u64::from(n)).wrapping_mul(0x517c_c1b7_2722_0a95);
    }
}

type IdMap<V> = HashMap<UavId, V, std::hash::BuildHasherDefault<IdHasher>>;

/// Every known UAV, in a flat table addressed by a slot that never changes
/// (UAVs are never forgotten), with a hash index from the id. The tick
/// looks each state's id up once and then works on slots; the other paths
/// use the map-like `get` / `get_mut` / `entry`.
#[derive(Debug, Clone, Default)]
struct UavTable {
    index: IdMap<u32>,
    ids: Vec<UavId>,
    uavs: Vec<Uav>,
}

/// The `entry(id).or_insert_with(f)` idiom of a map, for [`UavTable`].
struct UavEntry<'a> {
    table: &'a mut UavTable,
    id: UavId,
}

impl<'a> UavEntry<'a> {
    fn or_insert_with(self, f: impl FnOnce() -> Uav) -> &'a mut Uav {
        let k = self.table.slot_or_insert_with(self.id, f);
        &mut self.table.uavs[k]
    }
}

impl UavTable {
    fn slot(&self, id: UavId) -> Option<usize> {
        self.index.get(&id).map(|&k| k as usize)
    }

    fn slot_or_insert_with(&mut self, id: UavId, f: impl FnOnce() -> Uav) -> usize {
        let next = self.uavs.len() as u32;
        let k = *self.index.entry(id).or_insert(next);
        if k == next {
            self.ids.push(id);
            self.uavs.push(f());
        }
        k as usize
    }

    fn get(&self, id: &UavId) -> Option<&Uav> {
        self.slot(*id).map(|k| &self.uavs[k])
    }

    fn get_mut(&mut self, id: &UavId) -> Option<&mut Uav> {
        self.slot(*id).map(|k| &mut self.uavs[k])
    }

    fn entry(&mut self, id: UavId) -> UavEntry<'_> {
        UavEntry { table: self, id }
    }

    fn contains_key(&self, id: &UavId) -> bool {
        self.index.contains_key(id)
    }

    fn keys(&self) -> impl Iterator<Item = &UavId> + '_ {
        self.ids.iter()
    }
}

/// The swarm: every group, its core and its target, and the world it flies in.
#[derive(Debug, Clone)]
pub struct Swarm {
    world: World,
    params: ControllerParams,
    groups: BTreeMap<GroupId, Group>,
    uavs: UavTable,
    next_group: GroupId,
    fills: Vec<Fill>,
    fills_refused: u32,
    last_t: Option<f64>,
    last_recluster_s: f64,
    method: TickMethod,
    grid: NeighbourGrid,
    hits: Vec<ObstacleHit>,
    brakes: Vec<(Vec2, f64)>,
    pair_brakes: Vec<(usize, Vec2, f64)>,
    pending: Vec<Pending>,
    scratch: TickScratch,
}

/// Per-state buffers of [`Swarm::tick`], kept between ticks.
#[derive(Debug, Clone, Default)]
struct TickScratch {
    pos: Vec<Option<Vec2>>,
    uix: Vec<u32>,
    slot: Vec<Option<usize>>,
    members: Vec<usize>,
}

/// One UAV between the two passes of the tick's last step: what its
/// velocity is computed from.
#[derive(Debug, Clone, Copy)]
struct Pending {
    /// Its setpoint's index in the output.
    out: usize,
    /// Its slot in the UAV table.
    uav: u32,
    /// Its index in the tick's states.
    state: usize,
    q: Vec2,
    goal: Vec2,
    /// The resultant of its forces.
    force: Vec2,
    /// Its obstacle brakes, a range of the tick's list.
    hard: (usize, usize),
    /// Its pair brakes.
    soft: PairBrakes,
}

/// Where a UAV's pair brakes are between the tick's two passes: a range
/// of the neighbour grid's list, or of the tick's own (all-pairs way).
#[derive(Debug, Clone, Copy)]
enum PairBrakes {
    Grid(usize, usize),
    Tick(usize, usize),
}

/// Fraction of `RAYS` directions around `p` that hit a blocking obstacle
/// within `range_m` (sphere tracing on the world's clearance): the paper's
/// "number of obstacles around" test for a dense concave trap.
pub fn obstacle_coverage(world: &World, p: Vec2, alt_m: f64, range_m: f64) -> f64 {
    const RAYS: usize = 16;
    let mut hit = 0;
    for k in 0..RAYS {
        let a = k as f64 * std::f64::consts::TAU / RAYS as f64;
        let dir = Vec2::new(a.cos(), a.sin());
        let mut s = 0.0;
        for _ in 0..64 {
            let c = world.clearance(p + dir * s, alt_m);
            if !(c > 0.25) {
                hit += 1;
                break;
            }
            s += c;
            if s > range_m {
                break;
            }
        }
    }
    hit as f64 / RAYS as f64
}

impl Swarm {
    /// A swarm with no groups flying in `world` (which it owns: fills are
    /// added to it).
    pub fn new(params: ControllerParams, world: World) -> Self {
        Self {
            world,
            params,
            groups: BTreeMap::new(),
            uavs: UavTable::default(),
            next_group: 1,
            fills: Vec::new(),
            fills_refused: 0,
            last_t: None,
            last_recluster_s: f64::NEG_INFINITY,
            method: TickMethod::default(),
            grid: NeighbourGrid::default(),
            hits: Vec::new(),
            brakes: Vec::new(),
            pair_brakes: Vec::new(),
            pending: Vec::new(),
            scratch: TickScratch::default(),
        }
    }

    /// The world (static and virtual obstacles) the swarm flies in.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The controller's parameters.
    pub fn params(&self) -> &ControllerParams {
        &self.params
    }

    /// Replaces the parameters (takes effect next tick).
    pub fn set_params(&mut self, params: ControllerParams) {
        self.params = params;
    }

    /// Chooses how inter-UAV terms are computed (tests and benchmarks).
    pub fn set_method(&mut self, method: TickMethod) {
        self.method = method;
    }

    /// Makes a UAV known (idle: in no group, no setpoints). UAVs seen in a
    /// tick are registered automatically.
    pub fn register(&mut self, uav: UavId) {
        self.uavs.entry(uav).or_insert_with(Uav::new);
    }

    /// Creates a group; its members leave any group they were in (a failed
    /// UAV is refused).
    pub fn add_group(&mut self, spec: GroupSpec) -> Result<GroupId, SwarmError> {
        check_target(spec.target)?;
        if !(spec.cruise_alt_m.is_finite() && spec.cruise_alt_m > 0.0) {
            return Err(SwarmError::Invalid(format!(
                "cruise altitude {} m must be positive",
                spec.cruise_alt_m
            )));
        }
        if spec.members.is_empty() {
            return Err(SwarmError::Invalid("a group needs at least one UAV".into()));
        }
        for m in &spec.members {
            if let Some(u) = self.uavs.get(m) {
                if u.status == UavStatus::Failed {
                    return Err(SwarmError::UavFailed(*m));
                }
            }
        }
        let id = self.next_group;
        self.next_group += 1;
        let mut members = spec.members.clone();
        members.sort_unstable();
        members.dedup();
        for m in &members {
            self.detach(*m);
            let u = self.uavs.entry(*m).or_insert_with(Uav::new);
            u.status = UavStatus::Active;
            u.group = Some(id);
            u.in_formation = true;
            u.backtrack = None;
        }
        self.groups.insert(id, Group::new(id, members, spec.target, spec.cruise_alt_m));
        Ok(id)
    }

    /// Forms `specs.len()` groups by k-means over the positions in `states`
    /// (UAVs not failed), seeded by `kmeans_seed`; each cluster takes the
    /// target (and cruise altitude) nearest its centre. Returns the groups in
    /// the order of `specs`. These groups are re-clustered every
    /// `recluster_period_s` when that is positive.
    pub fn add_groups_kmeans(
        &mut self,
        states: &[UavState],
        specs: &[(Vec2, f64)],
    ) -> Result<Vec<GroupId>, SwarmError> {
        let pts: Vec<(UavId, Vec2)> = states
            .iter()
            .filter(|s| self.uavs.get(&s.id).map_or(true, |u| u.status != UavStatus::Failed))
            .filter(|s| s.pos.x.is_finite() && s.pos.y.is_finite())
            .map(|s| (s.id, s.pos.xy()))
            .collect();
        if specs.is_empty() || pts.len() < specs.len() {
            return Err(SwarmError::Invalid(format!(
                "k-means needs at least as many UAVs ({}) as groups ({})",
                pts.len(),
                specs.len()
            )));
        }
        for (t, alt) in specs {
            check_target(*t)?;
            if !(alt.is_finite() && *alt > 0.0) {
                return Err(SwarmError::Invalid(format!("cruise altitude {alt} m must be positive")));
            }
        }
        let p: Vec<Vec2> = pts.iter().map(|x| x.1).collect();
        let c = kmeans::kmeans(&p, specs.len(), self.params.kmeans_seed, None, 100);
        let targets: Vec<Vec2> = specs.iter().map(|s| s.0).collect();
        let to_spec = kmeans::match_labels(&targets, &c.centroids);
        let mut ids = vec![0; specs.len()];
        for (cluster, &spec_i) in to_spec.iter().enumerate() {
            let members: Vec<UavId> =
                pts.iter().zip(&c.labels).filter(|(_, &l)| l == cluster).map(|(x, _)| x.0).collect();
            let (target, alt) = specs[spec_i.min(specs.len() - 1)];
            let id = self.add_group(GroupSpec { members, target, cruise_alt_m: alt })?;
            if let Some(g) = self.groups.get_mut(&id) {
                g.from_kmeans = true;
            }
            ids[spec_i.min(specs.len() - 1)] = id;
        }
        Ok(ids)
    }

    /// Every group id, ascending.
    pub fn group_ids(&self) -> Vec<GroupId> {
        self.groups.keys().copied().collect()
    }

    /// The group a UAV is in, if any.
    pub fn group_of(&self, uav: UavId) -> Option<GroupId> {
        self.uavs.get(&uav).and_then(|u| u.group)
    }

    /// Whether every live member of `group` was within `arrival_radius_m` of
    /// its target at the last tick.
    pub fn has_arrived(&self, group: GroupId) -> Result<bool, SwarmError> {
        self.groups.get(&group).map(|g| g.arrived).ok_or(SwarmError::UnknownGroup(group))
    }

    /// Whether every group has arrived (false with no groups).
    pub fn all_arrived(&self) -> bool {
        !self.groups.is_empty() && self.groups.values().all(|g| g.arrived)
    }

    /// The fills placed so far.
    pub fn fills(&self) -> &[Fill] {
        &self.fills
    }

    /// The swarm's state for logs and the HTTP status.
    pub fn snapshot(&self) -> SwarmSnapshot {
        let groups = self
            .groups
            .values()
            .map(|g| GroupSnapshot {
                id: g.id,
                members: g.members.clone(),
                joining: g
                    .members
                    .iter()
                    .copied()
                    .filter(|m| self.uavs.get(m).is_some_and(|u| !u.in_formation))
                    .collect(),
                core: g.core,
                target: g.target,
                cruise_alt_m: g.cruise_alt_m,
                mu_t: g.mu_t,
                phase: g.phase,
                fills_placed: g.fills_placed,
            })
            .collect();
        let mut ids: Vec<UavId> = self.uavs.keys().copied().collect();
        ids.sort_unstable();
        let uavs = ids
            .iter()
            .filter_map(|id| {
                self.uavs.get(id).map(|u| UavSnapshot {
                    id: *id,
                    group: u.group,
                    status: u.status,
                    in_formation: u.in_formation,
                })
            })
            .collect();
        SwarmSnapshot {
            t_s: self.last_t,
            groups,
            uavs,
            fills: self.fills.clone(),
            fills_refused: self.fills_refused,
        }
    }

    /// Removes `uav` from its group (removing the group when it empties).
    fn detach(&mut self, uav: UavId) {
        let Some(u) = self.uavs.get_mut(&uav) else { return };
        let Some(gid) = u.group.take() else { return };
        u.in_formation = false;
        u.backtrack = None;
        if let Some(g) = self.groups.get_mut(&gid) {
            g.members.retain(|m| *m != uav);
            if g.members.is_empty() {
                self.groups.remove(&gid);
            }
        }
    }

    /// A UAV has failed (lost link, crash): it leaves its group, which
    /// regroups around the rest on the next tick.
    pub fn fail(&mut self, uav: UavId) -> Result<(), SwarmError> {
        if !self.uavs.contains_key(&uav) {
            return Err(SwarmError::UnknownUav(uav));
        }
        self.detach(uav);
        if let Some(u) = self.uavs.get_mut(&uav) {
            u.status = UavStatus::Failed;
        }
        Ok(())
    }

    /// A UAV joins `group` (or the nearest group when `None`).
    ///
    /// It is pulled to the group's core at once but counts toward the core
    /// only once within `formation_radius_m` of it, so the group does not
    /// turn back for it.
    pub fn join(&mut self, uav: UavId, group: Option<GroupId>) -> Result<GroupId, SwarmError> {
        let u = self.uavs.get(&uav).ok_or(SwarmError::UnknownUav(uav))?;
        if u.status == UavStatus::Failed {
            return Err(SwarmError::UavFailed(uav));
        }
        let gid = match group {
            Some(g) => {
                if !self.groups.contains_key(&g) {
                    return Err(SwarmError::UnknownGroup(g));
                }
                g
            }
            None => {
                let pos = u.last_pos;
                self.groups
                    .values()
                    .filter(|g| !g.members.contains(&uav))
                    .min_by(|a, b| {
                        let da = pos.map_or(0.0, |p| (a.core - p).norm());
                        let db = pos.map_or(0.0, |p| (b.core - p).norm());
                        da.total_cmp(&db).then(a.id.cmp(&b.id))
                    })
                    .map(|g| g.id)
                    .or(u.group)
                    .ok_or_else(|| SwarmError::Invalid("there is no group to join".into()))?
            }
        };
        if self.uavs.get(&uav).and_then(|u| u.group) == Some(gid) {
            return Ok(gid);
        }
        self.detach(uav);
        if let Some(g) = self.groups.get_mut(&gid) {
            g.members.push(uav);
            g.members.sort_unstable();
        }
        if let Some(u) = self.uavs.get_mut(&uav) {
            u.status = UavStatus::Active;
            u.group = Some(gid);
            u.in_formation = false;
            u.backtrack = None;
        }
        Ok(gid)
    }

    /// Sends `uavs` to `target`: they leave their groups and form a new group
    /// with its own core.
    pub fn dispatch(&mut self, uavs: &[UavId], target: Vec2) -> Result<GroupId, SwarmError> {
        check_target(target)?;
        if uavs.is_empty() {
            return Err(SwarmError::Invalid("dispatch needs at least one UAV".into()));
        }
        let mut alt = None;
        for id in uavs {
            let u = self.uavs.get(id).ok_or(SwarmError::UnknownUav(*id))?;
            if u.status == UavStatus::Failed {
                return Err(SwarmError::UavFailed(*id));
            }
            if alt.is_none() {
                alt = u.group.and_then(|g| self.groups.get(&g)).map(|g| g.cruise_alt_m);
            }
        }
        let cruise_alt_m = alt.unwrap_or(self.params.default_cruise_alt_m);
        self.add_group(GroupSpec { members: uavs.to_vec(), target, cruise_alt_m })
    }

    /// A UAV leaves the swarm under control (operator release, preemption).
    pub fn release(&mut self, uav: UavId) -> Result<(), SwarmError> {
        let u = self.uavs.get(&uav).ok_or(SwarmError::UnknownUav(uav))?;
        if u.status == UavStatus::Failed {
            return Err(SwarmError::UavFailed(uav));
        }
        self.detach(uav);
        if let Some(u) = self.uavs.get_mut(&uav) {
            u.status = UavStatus::Released;
        }
        Ok(())
    }

    /// Gives `group` a new target.
    pub fn set_target(&mut self, group: GroupId, target: Vec2) -> Result<(), SwarmError> {
        check_target(target)?;
        let g = self.groups.get_mut(&group).ok_or(SwarmError::UnknownGroup(group))?;
        g.target = target;
        g.reset_stall();
        g.arrived = false;
        Ok(())
    }

    /// Changes a group's cruise altitude, metres up.
    pub fn set_cruise_alt(&mut self, group: GroupId, cruise_alt_m: f64) -> Result<(), SwarmError> {
        if !(cruise_alt_m.is_finite() && cruise_alt_m > 0.0) {
            return Err(SwarmError::Invalid(format!("cruise altitude {cruise_alt_m} m must be positive")));
        }
        let g = self.groups.get_mut(&group).ok_or(SwarmError::UnknownGroup(group))?;
        g.cruise_alt_m = cruise_alt_m;
        Ok(())
    }

    /// One control tick: `states` is a snapshot of every live UAV at time
    /// `t_s` seconds; returns one setpoint per UAV under control, in the
    /// order of `states`. Every UAV in `states` (grouped or not) repels the
    /// others: safety knows no groups.
    pub fn tick(&mut self, states: &[UavState], t_s: f64) -> Vec<Setpoint> {
        let t = if t_s.is_finite() { t_s } else { self.last_t.unwrap_or(0.0) };
        let dt = match self.last_t {
            Some(l) if t > l => (t - l).min(1.0),
            Some(_) => 1e-3,
            None => 0.1,
        };
        self.last_t = Some(t);

        // 1. Positions; register newcomers. (Per-state buffers are reused
        // across ticks: no allocation once warm.)
        let mut scratch = std::mem::take(&mut self.scratch);
        let mut pos = std::mem::take(&mut scratch.pos);
        pos.clear();
        pos.extend(states.iter().map(|s| {
            let p = s.pos.xy();
            // |p| < 1e12, the square root only taken where rounding could
            // decide it.
            let n2 = p.norm_squared();
            let near = n2 < 1e24 * (1.0 - 1e-12) || (n2 < 1e24 * (1.0 + 1e-12) && n2.sqrt() < 1e12);
            (p.x.is_finite() && p.y.is_finite() && near).then_some(p)
        }));
        // Per state: its UAV's slot in the table (one id lookup per tick).
        // Snapshots mostly list the UAVs in the same order tick after tick:
        // last tick's slot at the same index, when it is this id's, spares
        // the hash lookup (slots never change).
        let mut uix = std::mem::take(&mut scratch.uix);
        uix.resize(states.len(), u32::MAX);
        for (i, (s, p)) in states.iter().zip(&pos).enumerate() {
            let k = match self.uavs.ids.get(uix[i] as usize) {
                Some(&id) if id == s.id => uix[i] as usize,
                _ => self.uavs.slot_or_insert_with(s.id, Uav::new),
            };
            if let Some(p) = p {
                self.uavs.uavs[k].last_pos = Some(*p);
            }
            uix[i] = k as u32;
        }
        if self.params.recluster_period_s > 0.0 && t - self.last_recluster_s >= self.params.recluster_period_s
        {
            self.last_recluster_s = t;
            self.recluster(states, &pos);
        }

        // 2. Cores and formation membership.
        let gids: Vec<GroupId> = self.groups.keys().copied().collect();
        let ng = gids.len();
        let mut f_sum = vec![Vec2::zeros(); ng];
        let mut f_n = vec![0usize; ng];
        let mut all_sum = vec![Vec2::zeros(); ng];
        let mut all_n = vec![0usize; ng];
        // Per state: (group index) when under control.
        let mut slot = std::mem::take(&mut scratch.slot);
        slot.clear();
        slot.resize(states.len(), None);
        // Consecutive states mostly share a group: remember the last one.
        let mut last_group: Option<(GroupId, usize)> = None;
        for (i, p) in pos.iter().enumerate() {
            let u = &self.uavs.uavs[uix[i] as usize];
            if u.status != UavStatus::Active {
                continue;
            }
            let Some(g) = u.group else { continue };
            let k = match last_group {
                Some((lg, lk)) if lg == g => lk,
                _ => match gids.binary_search(&g) {
                    Ok(k) => k,
                    Err(_) => continue,
                },
            };
            last_group = Some((g, k));
            slot[i] = Some(k);
            if let Some(p) = p {
                all_sum[k] += p;
                all_n[k] += 1;
                if u.in_formation {
                    f_sum[k] += p;
                    f_n[k] += 1;
                }
            }
        }
        // Each group's present members (state indices, ascending): one flat
        // array, group k at `members[member_start[k]..member_start[k + 1]]`.
        let mut member_start = vec![0usize; ng + 1];
        for k in 0..ng {
            member_start[k + 1] = member_start[k] + all_n[k];
        }
        let mut members = std::mem::take(&mut scratch.members);
        members.clear();
        members.resize(member_start[ng], 0);
        {
            let mut cursor = member_start.clone();
            for (i, k) in slot.iter().enumerate() {
                if let (Some(k), Some(_)) = (k, pos[i]) {
                    members[cursor[*k]] = i;
                    cursor[*k] += 1;
                }
            }
        }
        let members_at = |k: usize| &members[member_start[k]..member_start[k + 1]];
        for k in 0..ng {
            if f_n[k] == 0 && all_n[k] > 0 {
                // Nobody in formation is present: the present members form it.
                for &i in members_at(k) {
                    self.uavs.uavs[uix[i] as usize].in_formation = true;
                }
                f_sum[k] = all_sum[k];
                f_n[k] = all_n[k];
            }
        }
        for (k, gid) in gids.iter().enumerate() {
            let Some(g) = self.groups.get_mut(gid) else { continue };
            if f_n[k] > 0 {
                g.core = f_sum[k] / f_n[k] as f64;
            }
            g.n_formation = f_n[k];
            // Joiners close enough start counting next tick.
            for &i in members_at(k) {
                let u = &mut self.uavs.uavs[uix[i] as usize];
                if let Some(p) = pos[i] {
                    if !u.in_formation && (p - g.core).norm() <= self.params.formation_radius_m {
                        u.in_formation = true;
                    }
                }
            }
        }

        // 3. Group logic: arrival, stall, disturbance, fills, backtracking.
        for (k, gid) in gids.iter().enumerate() {
            self.update_group(*gid, members_at(k), states, &pos, t, dt);
        }

        // 4. Per-UAV forces and setpoints.
        // Braking (see `brake`), a velocity-obstacle style limit: toward an
        // obstacle, the UAV's speed along the direction to it must let it
        // stop (at a_max) before min_clearance; toward another UAV j (of any
        // group, controlled or not), its speed along the direction to j may
        // exceed j's own measured velocity along it only by what lets it
        // stop before min_separation if j does not give way (j may be pinned
        // against a wall, or idle). Each UAV of a pair takes the whole
        // responsibility: sharing it half and half let a UAV run into a
        // neighbour that could not move away (urban maps, 1.6-1.9 m).
        // Reaction time: the vehicle's response lag, one tick, and the
        // setpoint's lead (the position setpoint ahead adds k_p lead v).
        let react_s = self.params.response_lag_s.max(0.0) + dt + self.params.lead_s.max(0.0);
        let a_brake = self.params.a_max_mps2.max(1e-6);
        // Beyond these gaps no brake can bind (its bound exceeds any speed
        // the vehicles fly: up to 1.1 v_max each, the setpoint's lead).
        let v_fly = 1.1 * self.params.v_max_mps.max(0.0);
        // The commanded speed never exceeds v_max (output_velocity caps it).
        let v_cmd_max = self.params.v_max_mps.max(0.0);
        let obstacle_reach_m = v_fly * react_s + v_fly * v_fly / (2.0 * a_brake);
        let pair_reach_m = 2.0 * v_fly * react_s + (2.0 * v_fly).powi(2) / (2.0 * a_brake);
        // Every UAV within rho_0 (repulsion) or within braking reach must be
        // in the 3 x 3 cells around a UAV.
        let uav_reach_m = self.params.rho0_uav_m.max(if self.params.uav_repulsion {
            self.params.min_separation_m + pair_reach_m
        } else {
            0.0
        });
        let reach_sq = uav_reach_m * uav_reach_m;
        if self.method == TickMethod::VirtualCore && self.params.uav_repulsion {
            self.grid.build(&pos, uav_reach_m);
            self.grid.set_cuts(states, &self.params, reach_sq, v_cmd_max, a_brake, react_s);
            let law = PairLaw {
                min_separation_m: self.params.min_separation_m,
                pair_reach_m,
                rho0_m: self.params.rho0_uav_m,
                eta: self.params.eta_uav,
                v_cmd_max,
                a_mps2: a_brake,
                react_s,
            };
            self.grid.pair_pass(states, &law);
        }
        let mut formation_pos: Vec<Vec<Vec2>> = vec![Vec::new(); ng];
        if self.method == TickMethod::Paper {
            for k in 0..ng {
                for &i in members_at(k) {
                    if self.uavs.uavs[uix[i] as usize].in_formation {
                        if let Some(p) = pos[i] {
                            formation_pos[k].push(p);
                        }
                    }
                }
            }
        }
        let mut obstacle_sums = vec![Vec2::zeros(); ng];
        let group_refs: Vec<Option<&Group>> = gids.iter().map(|g| self.groups.get(g)).collect();
        // The paper's way evaluates eq. 19 (a norm) for every pair; ours
        // rejects far pairs on the squared distance first (same result).
        let cheap_reject = self.method != TickMethod::Paper;
        let mut out = Vec::with_capacity(states.len());
        let mut hits = std::mem::take(&mut self.hits);
        // Every UAV's brakes, one after the other (see `Pending`).
        let mut brakes: Vec<(Vec2, f64)> = std::mem::take(&mut self.brakes);
        brakes.clear();
        let mut pair_brakes: Vec<(usize, Vec2, f64)> = std::mem::take(&mut self.pair_brakes);
        let mut pending: Vec<Pending> = std::mem::take(&mut self.pending);
        pending.clear();
        // Forces and brakes of every UAV first, then each one's velocity:
        // the two passes do the same arithmetic as one, but the second's
        // long chains of dependent operations (norms, divisions, brake
        // passes) of consecutive UAVs can overlap.
        for (i, s) in states.iter().enumerate() {
            let Some(k) = slot[i] else { continue };
            let Some(g) = group_refs[k] else { continue };
            let alt = g.cruise_alt_m;
            let Some(q) = pos[i] else {
                // No usable position: hold where it was last seen.
                let last = self.uavs.uavs[uix[i] as usize].last_pos.unwrap_or_else(Vec2::zeros);
                out.push(Setpoint {
                    id: s.id,
                    pos: Vec3::new(last.x, last.y, -alt),
                    vel: Vec3::zeros(),
                    forces: Forces::default(),
                });
                continue;
            };
            let u = &self.uavs.uavs[uix[i] as usize];
            let (goal, backtracking) = match u.backtrack.map(|b| (b, &u.trail)) {
                Some((b, trail)) => (trail.get(b.aim_index).copied().unwrap_or(q), true),
                None => (g.target, false),
            };
            let p = &self.params;
            let mut f = Forces::default();
            let mu = if backtracking { 1.0 } else { p.mu_p + if p.disturbance { g.mu_t } else { 0.0 } };
            f.attraction = apf::goal_attraction(q, goal, p.xi_goal, mu, p.goal_saturation_m);
            if !backtracking && p.disturbance && g.stalled_since.is_some() && p.nudge_fraction > 0.0 {
                let a = f.attraction;
                f.attraction += Vec2::new(-a.y, a.x) * (g.nudge_sign * p.nudge_fraction);
            }
            hits.clear();
            let b0 = brakes.len();
            pair_brakes.clear();
            self.world.obstacles_near(q, alt, p.rho0_obstacle_m, &mut hits);
            for h in &hits {
                if backtracking && h.is_virtual {
                    // Fills are not physical: backing along a trail recorded
                    // before them must not be blocked by them.
                    continue;
                }
                let gap = h.distance_m - p.min_clearance_m;
                if gap < obstacle_reach_m {
                    let bound = stopping_speed(gap, a_brake, react_s);
                    if bound < v_cmd_max {
                        brakes.push((-h.away, bound));
                    }
                }
                f.obstacle += apf::obstacle_repulsion(
                    q,
                    h,
                    g.target,
                    p.eta_obstacle,
                    p.rho0_obstacle_m,
                    p.sigma,
                    p.goal_factor_m,
                );
            }
            f.obstacle = apf::cap_norm(f.obstacle, apf::MAX_FORCE);
            let n_hard = brakes.len() - b0;
            // The grid's pair brakes stay in the grid (see `Pending`).
            let mut soft = None;
            obstacle_sums[k] += f.obstacle;
            if p.uav_repulsion && self.method == TickMethod::VirtualCore {
                // The neighbour grid's pair pass (the same terms as the
                // closure below, see `NeighbourGrid::pair_pass`).
                let grid = &self.grid;
                let k = grid.slot_of[i] as usize;
                f.uav = apf::cap_norm(grid.acc[k], apf::MAX_FORCE);
                soft = Some(PairBrakes::Grid(grid.brake_start[k] as usize, grid.brake_start[k + 1] as usize));
            } else if p.uav_repulsion {
                let mut acc = Vec2::zeros();
                let mut add = |j: usize| {
                    if j != i {
                        if let Some(qj) = pos[j] {
                            let d2 = (qj - q).norm_squared();
                            if cheap_reject && !(d2 < reach_sq) {
                                return; // cheap reject before any sqrt
                            }
                            let d = d2.sqrt();
                            if d > 1e-9 && d - p.min_separation_m < pair_reach_m {
                                // Velocity-obstacle style limit on the closing
                                // speed, from both UAVs' actual velocities.
                                let e = (qj - q) / d;
                                let vj = apf::finite_or_zero(states[j].vel.xy());
                                let gap = d - p.min_separation_m;
                                let bound = vj.dot(&e) + stopping_speed(gap, a_brake, react_s);
                                if bound < v_cmd_max {
                                    // (a bound above the speed cap cannot bind)
                                    pair_brakes.push((j, e, bound));
                                }
                            }
                            if !(d < p.rho0_uav_m) {
                                return;
                            }
                            acc += apf::uav_repulsion_at(
                                q,
                                qj,
                                d,
                                d2,
                                s.id,
                                states[j].id,
                                p.eta_uav,
                                p.rho0_uav_m,
                            );
                        }
                    }
                };
                (0..states.len()).for_each(&mut add);
                f.uav = apf::cap_norm(acc, apf::MAX_FORCE);
            }
            if p.core_attraction && !backtracking && g.n_formation > 0 {
                f.core = match self.method {
                    TickMethod::Paper => apf::pairwise_attraction(q, &formation_pos[k], p.xi_core),
                    _ => apf::core_attraction(q, g.core, g.n_formation, p.xi_core),
                };
            }
            // In index order, so the neighbour grid and the all-pairs
            // reference give the same result.
            if pair_brakes.len() > 1 {
                pair_brakes.sort_unstable_by_key(|b| b.0);
            }
            brakes.extend(pair_brakes.iter().map(|b| (b.1, b.2)));
            pending.push(Pending {
                out: out.len(),
                uav: uix[i],
                state: i,
                q,
                goal,
                force: f.total(),
                hard: (b0, b0 + n_hard),
                soft: soft.unwrap_or(PairBrakes::Tick(b0 + n_hard, brakes.len())),
            });
            out.push(Setpoint { id: s.id, pos: Vec3::new(q.x, q.y, -alt), vel: Vec3::zeros(), forces: f });
        }
        let p = &self.params;
        for w in &pending {
            let uav = &mut self.uavs.uavs[w.uav as usize];
            let v_prev = uav.cmd_vel.unwrap_or_else(|| apf::finite_or_zero(states[w.state].vel.xy()));
            let v = output_velocity(p, w.force, v_prev, w.q, w.goal, dt);
            let soft = match w.soft {
                PairBrakes::Grid(a, b) => &self.grid.brakes[a..b],
                PairBrakes::Tick(a, b) => &brakes[a..b],
            };
            let v = brake(v, &brakes[w.hard.0..w.hard.1], soft);
            uav.cmd_vel = Some(v);
            let sp = w.q + v * p.lead_s.max(0.0);
            let o = &mut out[w.out];
            o.pos.x = sp.x;
            o.pos.y = sp.y;
            o.vel = Vec3::new(v.x, v.y, 0.0);
        }
        self.hits = hits;
        self.brakes = brakes;
        self.pair_brakes = pair_brakes;
        self.pending = pending;
        for (k, gid) in gids.iter().enumerate() {
            if let Some(g) = self.groups.get_mut(gid) {
                g.obstacle_sum = obstacle_sums[k];
            }
        }
        scratch.pos = pos;
        scratch.uix = uix;
        scratch.slot = slot;
        scratch.members = members;
        self.scratch = scratch;
        out
    }

    fn recluster(&mut self, states: &[UavState], pos: &[Option<Vec2>]) {
        let kg: Vec<GroupId> = self.groups.values().filter(|g| g.from_kmeans).map(|g| g.id).collect();
        if kg.len() < 2 {
            return;
        }
        let mut ids = Vec::new();
        let mut pts = Vec::new();
        for (s, p) in states.iter().zip(pos) {
            let (Some(u), Some(p)) = (self.uavs.get(&s.id), p) else { continue };
            if u.status == UavStatus::Active
                && u.group.is_some_and(|g| kg.contains(&g))
                && u.backtrack.is_none()
            {
                ids.push(s.id);
                pts.push(*p);
            }
        }
        if pts.len() < kg.len() {
            return;
        }
        let cores: Vec<Vec2> = kg.iter().filter_map(|g| self.groups.get(g).map(|g| g.core)).collect();
        let c = kmeans::kmeans(&pts, kg.len(), self.params.kmeans_seed, Some(&cores), 50);
        let m = kmeans::match_labels(&cores, &c.centroids);
        for (id, &l) in ids.iter().zip(&c.labels) {
            let Some(&new_g) = m.get(l).and_then(|&old| kg.get(old)) else { continue };
            if self.group_of(*id) != Some(new_g) {
                self.detach(*id);
                if let Some(g) = self.groups.get_mut(&new_g) {
                    g.members.push(*id);
                    g.members.sort_unstable();
                }
                if let Some(u) = self.uavs.get_mut(id) {
                    u.group = Some(new_g);
                    u.status = UavStatus::Active;
                    u.in_formation = true;
                }
            }
        }
    }

    fn update_group(
        &mut self,
        gid: GroupId,
        members: &[usize],
        states: &[UavState],
        pos: &[Option<Vec2>],
        t: f64,
        dt: f64,
    ) {
        let p = self.params.clone();
        let Some(g) = self.groups.get_mut(&gid) else { return };
        let present: Vec<(UavId, Vec2)> =
            members.iter().filter_map(|&i| pos[i].map(|q| (states[i].id, q))).collect();
        if present.is_empty() {
            return;
        }
        g.arrived = present.iter().all(|(_, q)| (q - g.target).norm() <= p.arrival_radius_m);

        // Trails (not while backing along them).
        if g.backtrack_since.is_none() {
            for (id, q) in &present {
                if let Some(u) = self.uavs.get_mut(id) {
                    if u.trail.back().map_or(true, |b| (b - q).norm() >= p.trail_spacing_m) {
                        u.trail.push_back(*q);
                        while u.trail.len() > p.trail_max_points.max(2) {
                            u.trail.pop_front();
                        }
                    }
                }
            }
        }

        // Backtracking progress.
        if let Some(since) = g.backtrack_since {
            let centers = g.backtrack_centers.clone();
            let mut all_done = true;
            for (id, q) in &present {
                let Some(u) = self.uavs.get_mut(id) else { continue };
                let Some(b) = u.backtrack.as_mut() else { continue };
                // Progress: the trail point nearest the member, searched
                // back from where it was (at most 1024 points per tick). A
                // member pushed off its trail by its neighbours still
                // progresses; a 1.5 m "reached the waypoint" test never
                // fired for a member pushed past it.
                let lo = b.aim_index.min(b.next_index).max(b.next_index.saturating_sub(1024));
                let mut best = (b.next_index, f64::INFINITY);
                for i in (lo..=b.next_index).rev() {
                    if let Some(w) = u.trail.get(i) {
                        let d = (w - q).norm();
                        if d < best.1 {
                            best = (i, d);
                        }
                    }
                }
                b.next_index = best.0;
                // Done at its own backtrack point, and only once actually
                // out of the fills' way (R2 from each, less a trail step):
                // a trail crossing itself near the fills (a stall dithers
                // in front of a trap) must not end the backtrack there,
                // which made the next stall, and fill, land on the near
                // side of this one, chaining fills back toward the start.
                let tol_m = 1.5 * p.trail_spacing_m.max(1.0);
                let out = centers.iter().all(|c| (q - c).norm() >= p.backtrack_radius_m - tol_m);
                b.done |= (b.next_index <= b.target_index && out) || b.next_index == 0 || u.trail.is_empty();
                // Aim: the oldest point up to its own backtrack point in
                // straight, free view (cutting the trail's loops: a stall
                // bounces back and forth; at most 16 probes per tick), and
                // at least `goal_saturation_m` back along the trail, so the
                // member backs off with the attraction's full pull: not a
                // spring to a point a metre away, which the repulsion of a
                // neighbour a formation spacing off outweighs, and which
                // slows the last metres before the backtrack point to a
                // crawl. The aim may lie beyond the member's own point: it
                // keeps giving way along its trail until every member has
                // reached its own (the group backs off together; a member
                // holding at its point blocked the members backing behind
                // it until the backtrack timed out).
                let mut aim = b.next_index;
                if !b.done && b.next_index > b.target_index {
                    let span = b.next_index - b.target_index;
                    let stride = span.div_ceil(16).max(1);
                    let mut k = b.target_index;
                    while k < b.next_index {
                        if let Some(w) = u.trail.get(k) {
                            let margin = 0.5 * p.min_clearance_m;
                            if segment_free(&self.world, *q, *w, g.cruise_alt_m, margin) {
                                aim = k;
                                break;
                            }
                        }
                        k += stride;
                    }
                }
                while aim > 0 && u.trail.get(aim).is_some_and(|w| (w - q).norm() < p.goal_saturation_m) {
                    aim -= 1;
                }
                b.aim_index = aim;
                all_done &= b.done;
            }
            if all_done || t - since > p.backtrack_timeout_s {
                for (id, _) in &present {
                    if let Some(u) = self.uavs.get_mut(id) {
                        if let Some(b) = u.backtrack.take() {
                            u.trail.truncate(b.next_index.min(b.target_index) + 1);
                        }
                    }
                }
                g.backtrack_since = None;
                g.backtrack_fill = None;
                g.reset_stall();
                tracing::debug!(group = gid, t_s = t, "backtracking done, resuming");
            } else {
                g.phase = GroupPhase::Backtracking;
                return;
            }
        }

        // Stall detection over the window (eq. 29, with the sign fixed).
        let rho = (g.core - g.target).norm();
        if g.arrived || rho < p.arrival_radius_m {
            g.reset_stall();
        } else {
            // Net progress is the improvement of the best distance reached:
            // bouncing off a wall and coming back is not progress.
            g.best_rho = g.best_rho.min(rho);
            g.progress.push_back((t, g.best_rho, g.core));
            while g.progress.len() >= 2 && g.progress[1].0 <= t - p.stall_window_s {
                g.progress.pop_front();
            }
            let (t0, r0, _) = g.progress[0];
            let span = t - t0;
            if span >= 0.95 * p.stall_window_s && span > 0.0 {
                // v_0 never above 30% of the speed cap: a slow fleet is not stalled.
                let v0 = p.stall_speed_mps.min(0.3 * p.v_max_mps);
                // In dense surroundings a stall holds until real progress
                // (see `stall_exit_m`).
                let holds = g.stalled_since.is_some()
                    && g.coverage >= p.dense_coverage
                    && g.stall_rho - g.best_rho < p.stall_exit_m;
                if r0 - g.best_rho < v0 * span || holds {
                    if g.stalled_since.is_none() {
                        g.stalled_since = Some(t);
                        g.stall_rho = g.best_rho;
                        g.sweep_k = 0;
                        let a = g.target - g.core;
                        let perp = Vec2::new(-a.y, a.x);
                        let s = perp.dot(&g.obstacle_sum);
                        let sign = if s.abs() > 1e-9 { s.signum() } else { 1.0 };
                        // Stalling again where the last stall was (after a
                        // fill, or a nudge that led nowhere): try the other
                        // side, so repeated stalls explore both ways round.
                        g.nudge_sign = match g.last_stall {
                            Some((at, last)) if (at - g.core).norm() <= 2.0 * p.backtrack_radius_m => -last,
                            _ => sign,
                        };
                        g.last_stall = Some((g.core, g.nudge_sign));
                        tracing::debug!(
                            group = gid,
                            t_s = t,
                            x = g.core.x,
                            y = g.core.y,
                            nudge_sign = g.nudge_sign,
                            "stalled"
                        );
                    }
                    if p.disturbance {
                        g.mu_t = (g.mu_t + p.mu_t_rate_per_s * dt).min(p.mu_t_max);
                        if g.mu_t >= p.mu_t_max {
                            g.cap_since.get_or_insert(t);
                        }
                    }
                } else {
                    g.stalled_since = None;
                    g.cap_since = None;
                    g.mu_t = 0.0;
                    g.coverage = 0.0;
                }
            }
        }

        // Fill decision.
        let mut want_fill = false;
        let mut dense = true;
        if p.fill && !g.arrived && t >= g.fill_retry_after_s {
            if let Some(since) = g.stalled_since {
                let held = if p.disturbance {
                    g.cap_since.is_some_and(|c| t - c >= p.fill_hold_s)
                } else {
                    t - since >= p.mu_t_max / p.mu_t_rate_per_s.max(1e-9) + p.fill_hold_s
                };
                // Probe the lead member's surroundings once a second: a
                // dense trap fills at once; the coverage also decides how
                // the stall ends and where a fill after the cap may go.
                let mut trapped = false;
                if t - g.last_probe_s >= 1.0 {
                    g.last_probe_s = t;
                    let lead = present
                        .iter()
                        .min_by(|a, b| (a.1 - g.target).norm().total_cmp(&(b.1 - g.target).norm()))
                        .map(|x| x.1)
                        .unwrap_or(g.core);
                    g.coverage = obstacle_coverage(&self.world, lead, g.cruise_alt_m, p.trap_probe_m);
                    trapped = g.coverage >= p.trap_coverage;
                }
                // A group detouring around an obstacle is not trapped: it
                // must have stayed within R1 of one spot over the window.
                let n = g.progress.len().max(1) as f64;
                let mean = g.progress.iter().fold(Vec2::zeros(), |a, x| a + x.2) / n;
                let confined = g.progress.iter().all(|x| (x.2 - mean).norm() <= p.fill_radius_m);
                // A spot the sweeping nudge has not left in its first
                // legs (5 + 10 + 20 + 40 s at the defaults) is a minimum
                // the disturbance cannot solve (wedged between a wall end
                // and a fill): it may be filled like a dense one.
                dense = g.coverage >= p.dense_coverage || g.sweep_k >= SWEEP_LEGS_BEFORE_FILL;
                want_fill = (held || trapped) && confined;
            }
        }
        if want_fill {
            self.try_fill(gid, &present, t, dense);
        }
        let Some(g) = self.groups.get_mut(&gid) else { return };
        // Still stalled at the cap (no fill, or a sparse spot): sweep the
        // nudge from side to side, each leg twice as long as the last, so
        // a wall of any width is eventually rounded one way or the other.
        if g.backtrack_since.is_none() && g.stalled_since.is_some() {
            if let Some(c) = g.cap_since {
                if t - c >= p.fill_hold_s * 2f64.powi(g.sweep_k.min(30) as i32) {
                    g.nudge_sign = -g.nudge_sign;
                    g.sweep_k += 1;
                    g.cap_since = Some(t);
                    tracing::debug!(t_s = t, sign = g.nudge_sign, k = g.sweep_k, "sweep flip");
                }
            }
        }
        g.phase = if g.backtrack_since.is_some() {
            GroupPhase::Backtracking
        } else if g.arrived {
            GroupPhase::Arrived
        } else if g.stalled_since.is_some() {
            GroupPhase::Stalled
        } else if present.iter().any(|(id, q)| {
            self.uavs.get(id).is_some_and(|u| !u.in_formation) || (q - g.core).norm() > p.formation_radius_m
        }) {
            GroupPhase::Forming
        } else {
            GroupPhase::Cruising
        };
    }

    /// Places fills for a stalled group and starts its backtracking. Paper,
    /// steps 2-3, for each member: "the UAVs in the group fill virtual
    /// obstacles at the local minimum ... respectively". Each member in
    /// formation (within `formation_radius_m` of the core: it stalls with
    /// the group) and in an obstacle's field (nearest obstacle within
    /// `rho0_obstacle_m`) with that obstacle in its way (ahead of it,
    /// toward the target: its repulsion opposes the attraction) is at its
    /// own local minimum: deepest member (nearest the target) first, a
    /// fill is centred on the obstacle point nearest it in the APF updated
    /// with this episode's earlier fills (step 3: "then the APF is
    /// updated"), unless one of them already covers the member (within
    /// R1: "other UAVs will not fall into the local minimum point
    /// again"). One stall
    /// episode and one backtrack then fill what a lone UAV needs one
    /// episode per fill for. A member in free space fills nothing; with no
    /// member in a field, the fill goes on the obstacle point nearest the
    /// core (or on the core). Each fill is refused if it would cover the
    /// goal, seal the only corridor (checked with this episode's earlier
    /// fills in place), or exceed the caps. In sparse surroundings (not
    /// `dense`, see `dense_coverage`) no fill goes within R2 of an earlier
    /// one: in front of a filled trap a fill only moves the minimum back.
    fn try_fill(&mut self, gid: GroupId, present: &[(UavId, Vec2)], t: f64, dense: bool) {
        let p = self.params.clone();
        let Some(g) = self.groups.get(&gid) else { return };
        let (target, alt, core) = (g.target, g.cruise_alt_m, g.core);
        // Where a sparse spot may not be filled (see `dense_coverage`).
        let barred = |fills: &[Fill], q: Vec2| {
            !dense && fills.iter().any(|f| (f.center - q).norm() <= p.backtrack_radius_m)
        };
        let r1 = p.fill_radius_m;
        // Centre each fill on the obstacle point nearest the member, so the
        // members are on its outer side and are pushed back toward where
        // they came from, not into the obstacle.
        // Only members in formation (within `formation_radius_m` of the
        // core) stall with the group; one still flying to the core (from
        // another base, joining) is not at a minimum of its own.
        let mut by_depth: Vec<Vec2> =
            present.iter().map(|x| x.1).filter(|q| (q - core).norm() <= p.formation_radius_m).collect();
        by_depth.sort_by(|a, b| (a - target).norm().total_cmp(&(b - target).norm()));
        let mut placed: Vec<Vec2> = Vec::new();
        let n_members = by_depth.len();
        let mut considered = 0usize;
        for k in 0..=n_members {
            let center = if k < n_members {
                let q = by_depth[k];
                if placed.iter().any(|c| (q - c).norm() < r1) {
                    continue; // its minimum is filled already
                }
                // In the APF updated with this episode's earlier fills.
                match self.world.nearest(q, alt) {
                    Some((hit, d))
                        if d < p.rho0_obstacle_m
                            && (hit.closest - q).dot(&(target - q)) > 0.0
                            && !barred(&self.fills, q) =>
                    {
                        hit.closest
                    }
                    _ => continue, // in free space, or the obstacle is not in its way
                }
            } else if considered == 0 {
                // No member in formation in an obstacle's field: the obstacle
                // point nearest the core, or the core.
                match self.world.nearest(core, alt) {
                    _ if barred(&self.fills, core) => break,
                    Some((hit, d)) if d < p.rho0_obstacle_m => hit.closest,
                    _ => core,
                }
            } else {
                break;
            };
            considered += 1;
            let area: f64 = self.fills.iter().map(|f| std::f64::consts::PI * f.radius_m * f.radius_m).sum();
            let why = if self.fills.len() as u32 >= p.max_fills
                || area + std::f64::consts::PI * r1 * r1 > p.max_fill_area_m2
            {
                Some("fill caps reached")
            } else if (center - target).norm() <= r1 + p.arrival_radius_m {
                Some("the fill would cover the goal")
            } else {
                let mut with: Vec<Vec2> = placed.clone();
                with.push(center);
                let start = present.iter().find_map(|(id, _)| {
                    let u = self.uavs.get(id)?;
                    let i = self.backtrack_point(&u.trail, &with, alt)?;
                    u.trail.get(i).copied()
                });
                match start {
                    None => Some("no trail to back along"),
                    Some(start) if !self.corridor_survives(start, target, center, r1, alt) => {
                        Some("the fill would seal the only corridor to the goal")
                    }
                    Some(_) => None,
                }
            };
            if let Some(why) = why {
                self.fills_refused += 1;
                tracing::debug!(
                    group = gid,
                    t_s = t,
                    x = center.x,
                    y = center.y,
                    reason = why,
                    "fill refused"
                );
                continue;
            }
            let obstacle = self.world.add_virtual_circle(center, r1);
            self.fills.push(Fill { obstacle, center, radius_m: r1, group: gid, t_s: t });
            placed.push(center);
            if let Some(g) = self.groups.get_mut(&gid) {
                g.fills_placed += 1;
                g.backtrack_fill.get_or_insert(obstacle);
            }
            tracing::debug!(
                group = gid,
                t_s = t,
                x = center.x,
                y = center.y,
                radius_m = r1,
                "fill placed, backtracking"
            );
        }
        if placed.is_empty() {
            if let Some(g) = self.groups.get_mut(&gid) {
                g.fill_retry_after_s = t + 10.0;
            }
            return;
        }
        // Paper, step 4: each member back along its own path to the first
        // point (newest first) at least R2 from every fill of this episode
        // and, when possible, `backtrack_clearance_m` from every obstacle.
        let plans: Vec<(UavId, usize)> = present
            .iter()
            .filter_map(|(id, _)| {
                let u = self.uavs.get(id)?;
                Some((*id, self.backtrack_point(&u.trail, &placed, alt)?))
            })
            .collect();
        for (id, idx) in plans {
            if let Some(u) = self.uavs.get_mut(&id) {
                let newest = u.trail.len().saturating_sub(1);
                u.backtrack = Some(Backtrack {
                    target_index: idx,
                    next_index: newest.max(idx),
                    aim_index: newest.max(idx),
                    done: false,
                });
            }
        }
        if let Some(g) = self.groups.get_mut(&gid) {
            g.backtrack_since = Some(t);
            g.backtrack_centers = placed;
            g.phase = GroupPhase::Backtracking;
        }
    }

    /// A member's backtrack point: the newest point of its trail at least
    /// R2 from every centre in `fills` and, when there is one,
    /// `backtrack_clearance_m` from every obstacle; else the newest at
    /// least R2 away; else the trail's oldest. None for an empty trail.
    fn backtrack_point(&self, trail: &VecDeque<Vec2>, fills: &[Vec2], alt: f64) -> Option<usize> {
        if trail.is_empty() {
            return None;
        }
        let p = &self.params;
        let far = |q: &Vec2| fills.iter().all(|c| (q - c).norm() >= p.backtrack_radius_m);
        let idx = (0..trail.len())
            .rev()
            .find(|&i| far(&trail[i]) && self.world.clearance(trail[i], alt) >= p.backtrack_clearance_m)
            .or_else(|| (0..trail.len()).rev().find(|&i| far(&trail[i])))
            .unwrap_or(0);
        Some(idx)
    }

    /// Whether `goal` stays reachable from `start` with a circle (`center`,
    /// `r`) added: a grid wavefront over the world's clearance around both.
    fn corridor_survives(&self, start: Vec2, goal: Vec2, center: Vec2, r: f64, alt: f64) -> bool {
        let p = &self.params;
        let margin = 2.0 * p.rho0_obstacle_m + r;
        let lo = Vec2::new(start.x.min(goal.x).min(center.x), start.y.min(goal.y).min(center.y))
            - Vec2::new(margin, margin);
        let hi = Vec2::new(start.x.max(goal.x).max(center.x), start.y.max(goal.y).max(center.y))
            + Vec2::new(margin, margin);
        let ext = hi - lo;
        let mut res = p.fill_check_resolution_m.max(0.1);
        const MAX_CELLS: f64 = 250_000.0;
        if ext.x * ext.y / (res * res) > MAX_CELLS {
            res = (ext.x * ext.y / MAX_CELLS).sqrt();
        }
        let hw = p.corridor_half_width_m;
        let occ = self.world.rasterize(Aabb::new(lo, hi), res, alt, hw);
        let base = BoolRaster::from_occupancy(&occ);
        let (w, h) = (base.width, base.height);
        let mut with = base.clone();
        for iy in 0..h {
            for ix in 0..w {
                if (with.center(ix, iy) - center).norm() < r + hw {
                    with.blocked[iy * w + ix] = true;
                }
            }
        }
        if wavefront::reachable(&with, start, goal) {
            return true;
        }
        // Unreachable already without the fill: the fill cannot seal anything.
        !wavefront::reachable(&base, start, goal)
    }
}

/// Whether the straight segment `a`-`b` stays `margin_m` clear of every
/// blocking static obstacle (fills ignored), sampled every metre.
fn segment_free(world: &World, a: Vec2, b: Vec2, alt_m: f64, margin_m: f64) -> bool {
    let len = (b - a).norm();
    if !len.is_finite() {
        return false;
    }
    let n = (len.ceil() as usize).clamp(1, 200);
    let mut hits = Vec::new();
    for k in 0..=n {
        let p = a + (b - a) * (k as f64 / n as f64);
        hits.clear();
        world.obstacles_near(p, alt_m, margin_m, &mut hits);
        if hits.iter().any(|h| !h.is_virtual) {
            return false;
        }
    }
    true
}

fn check_target(t: Vec2) -> Result<(), SwarmError> {
    if t.x.is_finite() && t.y.is_finite() && t.norm() < 1e9 {
        Ok(())
    } else {
        Err(SwarmError::Invalid(format!("target [{}, {}] is not a usable point", t.x, t.y)))
    }
}

/// Legs of the sweeping nudge (see `Swarm::update_group`) after which a
/// sparse spot may be filled too.
const SWEEP_LEGS_BEFORE_FILL: u32 = 4;

/// The highest closing speed from which a vehicle (or a pair) can still
/// stop within `gap_m`, m/s: it keeps closing for `react_s` seconds (the
/// vehicle's response lag plus one control tick) and then decelerates at
/// `a_mps2`: `c react + c^2 / (2 a) = gap`. Negative inside the safety
/// distance (`gap_m / react_s`: open the gap back up within one reaction
/// time), so a pair already too close is driven apart, not just held.
pub fn stopping_speed(gap_m: f64, a_mps2: f64, react_s: f64) -> f64 {
    let a = if a_mps2.is_finite() { a_mps2.max(1e-6) } else { 1e-6 };
    let r = if react_s.is_finite() { react_s.max(1e-3) } else { 1e-3 };
    if !gap_m.is_finite() {
        return if gap_m > 0.0 { f64::INFINITY } else { 0.0 };
    }
    if gap_m <= 0.0 {
        return gap_m / r;
    }
    a * ((r * r + 2.0 * gap_m / a).sqrt() - r)
}

/// Limits the commanded velocity `v` by half-planes `(e, bound)`: the
/// component of `v` along the unit vector `e` (toward an obstacle or another
/// UAV) at most `bound` m/s. Moving away or sideways is never limited. The
/// half-planes are applied in turn, three passes, so a UAV squeezed between
/// two constraints ends up (nearly) satisfying both; then the hard ones
/// (the obstacles: a wall does not give way, another UAV does) once
/// more, so that when they cannot all hold, the obstacles win. The hard
/// ones come in `hard`, the others in `soft` (the tick keeps a UAV's pair
/// brakes where the neighbour grid found them).
pub fn brake(v: Vec2, hard: &[(Vec2, f64)], soft: &[(Vec2, f64)]) -> Vec2 {
    fn apply(v: &mut Vec2, cs: &[(Vec2, f64)]) -> bool {
        let mut moved = false;
        for (e, bound) in cs {
            if !(e.x.is_finite() && e.y.is_finite() && bound.is_finite()) {
                continue;
            }
            let along = v.dot(e);
            if along > *bound {
                *v -= e * (along - bound);
                moved = true;
            }
        }
        moved
    }
    let mut v = apf::finite_or_zero(v);
    for _ in 0..3 {
        let moved = apply(&mut v, hard);
        if !(apply(&mut v, soft) || moved) {
            return v;
        }
    }
    apply(&mut v, hard);
    v
}

/// The output law: speed `v_max * min(|F| / F_sat, 1)` along `F`, the change
/// from `v_prev` limited to `a_max * dt`, and the component toward `goal`
/// limited to what can still stop at the goal (`sqrt(2 a d)`) and to what
/// reaches it within one lead (`d / lead`): never overshooting the goal.
pub fn output_velocity(
    p: &ControllerParams,
    force: Vec2,
    v_prev: Vec2,
    q: Vec2,
    goal: Vec2,
    dt_s: f64,
) -> Vec2 {
    let force = apf::finite_or_zero(force);
    let v_prev = apf::finite_or_zero(v_prev);
    let fsat = if p.force_saturation > 0.0 { p.force_saturation } else { 1.0 };
    let vmax = if p.v_max_mps.is_finite() { p.v_max_mps.max(0.0) } else { 0.0 };
    let n = force.norm();
    let mut v = if n > 0.0 { force * (vmax * (n / fsat).min(1.0) / n) } else { Vec2::zeros() };
    let amax = if p.a_max_mps2.is_finite() { p.a_max_mps2.max(0.0) } else { 0.0 };
    let dt = if dt_s.is_finite() { dt_s.clamp(0.0, 1.0) } else { 0.0 };
    let dv = apf::cap_norm(v - v_prev, amax * dt);
    v = v_prev + dv;
    let to_goal = apf::finite_or_zero(goal - q);
    let d = to_goal.norm();
    if d > 1e-9 {
        let u = to_goal / d;
        let along = v.dot(&u);
        let lead = p.lead_s.max(dt).max(1e-3);
        let stop2 = 2.0 * amax * d;
        // The cap binds only if along > sqrt(stop2) or along > d / lead;
        // far from the goal neither can (checked without the square root,
        // a few ulps conservative), and the exact test below decides.
        let far = !(along > 0.0)
            || (along * along < stop2 * (1.0 - 4.0 * f64::EPSILON)
                && along * lead < d * (1.0 - 4.0 * f64::EPSILON));
        if !far {
            let cap = stop2.sqrt().min(d / lead);
            if along > cap {
                v -= u * (along - cap);
            }
        }
    }
    apf::cap_norm(v, vmax)
}
