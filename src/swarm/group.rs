//! A group and its local-minimum logic (docs/MODEL.md, "Local minima:
//! disturbance mu_t (eq. 29)" and "Local minima: backtracking-filling
//! (Section III-E)"): arrival, trails, stall detection, mu_t and the
//! sweeping nudge, the fill decision and placement, the backtrack. Apart
//! because it is the one part of the controller with memory across ticks;
//! its state is split by concern ([`Stall`], [`GroupBacktrack`],
//! [`FillBook`]) and its logic borrows the parameters and the world beside
//! the group ([`GroupEnv`]) instead of cloning them.

use super::events::EventQueue;
use super::minimum::{backtrack_point, corridor_survives, obstacle_coverage, segment_free};
use super::table::{Backtrack, UavTable};
use super::{ControllerParams, Fill, GroupId, GroupPhase, Swarm, SwarmEvent, UavId, UavState};
use crate::frame::Vec2;
use crate::world::World;
use std::collections::VecDeque;

/// Legs of the sweeping nudge (see `Group::sweep`) after which a sparse
/// spot may be filled too.
const SWEEP_LEGS_BEFORE_FILL: u32 = 4;

/// One group: its mission, its formation as of the last tick, and the
/// clusters it flies as.
#[derive(Debug, Clone)]
pub(super) struct Group {
    pub(super) id: GroupId,
    /// Its members, ascending.
    pub(super) members: Vec<UavId>,
    pub(super) target: Vec2,
    pub(super) cruise_alt_m: f64,
    /// Formed by k-means, so re-clustered with the other such groups.
    pub(super) from_kmeans: bool,
    /// The virtual core: the centroid of the members in formation.
    pub(super) core: Vec2,
    /// How many members the core is the centroid of.
    pub(super) n_formation: usize,
    /// The formation's spread this tick, metres
    /// ([`ControllerParams::formation_spread_m`] of the members present).
    pub(super) spread_m: f64,
    /// How far beyond the target the formation settles, metres: its
    /// spread, grown where obstacles take part of that disc (the members
    /// that have no room in it stand outside it). Its members have arrived
    /// within `arrival_radius_m` beyond it.
    pub(super) arrival_spread_m: f64,
    /// The target and spread `arrival_spread_m` was found for.
    arrival_for: Option<(Vec2, f64)>,
    pub(super) arrived: bool,
    pub(super) phase: GroupPhase,
    /// The clusters the group flies as (one, up to `cluster_size_max`
    /// members), each with its own core and its own local-minimum logic;
    /// a member's is `Uav::cluster`. Formed from the members' positions the
    /// first tick they are present (see `Swarm::assign_clusters`).
    pub(super) clusters: Vec<Cluster>,
}

/// Part of a group flying about a core of its own (eq. 14-16: a group too
/// large for one core flies as k-means clusters), with its own stall,
/// disturbance, fills and backtrack: a cluster caught in a trap fills and
/// backs out of it while the rest of the group flies on round it.
#[derive(Debug, Clone)]
pub(super) struct Cluster {
    /// Its members, ascending.
    pub(super) members: Vec<UavId>,
    /// Its core: the centroid of its members in formation.
    pub(super) core: Vec2,
    /// How many members its core is the centroid of.
    pub(super) n_formation: usize,
    /// Its own spread about its core, metres.
    pub(super) spread_m: f64,
    /// The members' obstacle forces summed over the last tick (which side
    /// a stall nudges to).
    pub(super) obstacle_sum: Vec2,
    /// Every present member within the group's arrival radius.
    arrived: bool,
    phase: GroupPhase,
    /// Stall detection, the disturbance and the nudge.
    pub(super) stall: Stall,
    /// The backtrack under way (paper step 4), if any.
    pub(super) backtrack: Option<GroupBacktrack>,
    /// What this cluster's stalls filled, and when it may try again.
    pub(super) fill: FillBook,
}

/// What a cluster's logic needs of its group.
#[derive(Debug, Clone, Copy)]
struct GroupRef {
    id: GroupId,
    target: Vec2,
    cruise_alt_m: f64,
    /// Within this of the target a member has arrived, metres.
    arrival_radius_m: f64,
    /// Where the cluster's core is bound: the nearest point of the
    /// formation's disc about the target (the target itself for a group of
    /// one cluster). Its progress, and so its stalls, are judged toward
    /// it: a cluster that is to stand 30 m off the target is not stalled
    /// there.
    place: Vec2,
    /// How far the cluster is from its place, metres (its progress).
    lag_m: f64,
    /// The group has arrived: no cluster of it stalls or fills any more.
    arrived: bool,
    /// The group spreads (more than the paper's four members).
    spread: bool,
    /// Whether every present member is within the arrival radius now,
    /// when the group already knows (a group of one cluster).
    all_in: Option<bool>,
}

/// Stall detection over the window, the disturbance mu_t (eq. 29) and the
/// tangential nudge; also the last probe of the surroundings.
#[derive(Debug, Clone)]
pub(super) struct Stall {
    /// Disturbance weight mu_t.
    pub(super) mu_t: f64,
    /// (t, best distance to target so far, core) over the stall window.
    progress: VecDeque<(f64, f64, Vec2)>,
    best_rho: f64,
    /// When the current stall began.
    pub(super) since: Option<f64>,
    /// `best_rho` when the current stall began.
    start_rho: f64,
    /// Side switches of the current stall.
    sweep_k: u32,
    /// Obstacle coverage around the lead member at the last probe.
    coverage: f64,
    /// Since when mu_t has been at its cap (or the current sweep leg began).
    cap_since: Option<f64>,
    /// Which side the nudge pushes to, +1 or -1.
    pub(super) nudge_sign: f64,
    /// Where the last stall began and which way it nudged.
    last: Option<(Vec2, f64)>,
    last_probe_s: f64,
}

/// A group's backtrack under way.
#[derive(Debug, Clone)]
pub(super) struct GroupBacktrack {
    /// When it began, seconds.
    since: f64,
    /// Centres of the fills it backs away from.
    centers: Vec<Vec2>,
}

/// A group's fill bookkeeping.
#[derive(Debug, Clone)]
pub(super) struct FillBook {
    /// Fills this group's stalls placed.
    pub(super) placed: u32,
    /// No fill is tried before this time, seconds (after one found nothing).
    retry_after_s: f64,
}

/// What a group's logic works on besides the group: the swarm's other
/// fields, borrowed apart from its groups.
pub(super) struct GroupEnv<'a> {
    pub(super) p: &'a ControllerParams,
    pub(super) world: &'a mut World,
    pub(super) uavs: &'a mut UavTable,
    pub(super) fills: &'a mut Vec<Fill>,
    pub(super) fills_refused: &'a mut u32,
    /// Where what happened is queued for the driver.
    pub(super) events: &'a mut EventQueue,
}

impl Stall {
    fn new() -> Self {
        Self {
            mu_t: 0.0,
            progress: VecDeque::new(),
            best_rho: f64::INFINITY,
            since: None,
            start_rho: f64::INFINITY,
            sweep_k: 0,
            coverage: 0.0,
            cap_since: None,
            nudge_sign: 1.0,
            last: None,
            last_probe_s: f64::NEG_INFINITY,
        }
    }

    /// Forgets the window and ends any stall (progress, a new target, a
    /// backtrack done).
    fn reset(&mut self) {
        self.progress.clear();
        self.best_rho = f64::INFINITY;
        self.end();
    }

    /// Ends any stall (mu_t back to zero), keeping the window.
    fn end(&mut self) {
        self.since = None;
        self.cap_since = None;
        self.mu_t = 0.0;
        self.coverage = 0.0;
    }

    /// A stall begins at `core`: which way to nudge.
    fn begin(
        &mut self,
        p: &ControllerParams,
        gid: GroupId,
        t: f64,
        core: Vec2,
        target: Vec2,
        obstacle_sum: Vec2,
    ) {
        self.since = Some(t);
        self.start_rho = self.best_rho;
        self.sweep_k = 0;
        let a = target - core;
        let perp = Vec2::new(-a.y, a.x);
        let s = perp.dot(&obstacle_sum);
        let sign = if s.abs() > 1e-9 { s.signum() } else { 1.0 };
        // Stalling again where the last stall was (after a fill, or a nudge
        // that led nowhere): try the other side, so repeated stalls explore
        // both ways round.
        self.nudge_sign = match self.last {
            Some((at, last)) if (at - core).norm() <= 2.0 * p.backtrack_radius_m => -last,
            _ => sign,
        };
        self.last = Some((core, self.nudge_sign));
        tracing::debug!(
            group = gid,
            t_s = t,
            x = core.x,
            y = core.y,
            nudge_sign = self.nudge_sign,
            "stalled"
        );
    }
}

impl Group {
    /// A new group, forming, with no stall history and no clusters yet.
    pub(super) fn new(id: GroupId, members: Vec<UavId>, target: Vec2, cruise_alt_m: f64) -> Self {
        Self {
            id,
            members,
            target,
            cruise_alt_m,
            from_kmeans: false,
            core: target,
            n_formation: 0,
            spread_m: 0.0,
            arrival_spread_m: 0.0,
            arrival_for: None,
            arrived: false,
            phase: GroupPhase::Forming,
            clusters: Vec::new(),
        }
    }

    /// How far from the core a member is in formation, metres:
    /// `formation_radius_m` beyond the formation's spread.
    pub(super) fn formation_reach_m(&self, p: &ControllerParams) -> f64 {
        p.formation_radius_m + self.spread_m
    }

    /// Where a member (or a cluster's core) at `q` aims: the nearest point
    /// of the disc of the formation's spread about the target, the target
    /// itself for a group without spread (the paper's eq. 21-22). A large
    /// group then fills that disc instead of crowding onto one point, and
    /// a member inside it is where it should be.
    pub(super) fn aim(&self, q: Vec2) -> Vec2 {
        if self.spread_m > 0.0 {
            self.target + crate::apf::cap_norm(q - self.core, self.spread_m)
        } else {
            self.target
        }
    }

    /// Where a cluster with its core at `core` and these `members` is
    /// bound, and how far it still is from there, metres: for the paper's
    /// group sizes the target and its core's distance to it (eq. 29); for a
    /// larger group, the farthest of its members from its own aim (see
    /// [`Group::aim`]) and the place the members' mean offset points to.
    /// Judged by its last member, a cluster part of which is caught in a
    /// trap inside the formation's footprint is still short of its place.
    fn spread_lag(&self, core: Vec2, members: &[(UavId, Vec2)]) -> (Vec2, f64) {
        if !(self.spread_m > 0.0) || members.is_empty() {
            return (self.target, (core - self.target).norm());
        }
        let (mut off, mut lag2) = (Vec2::zeros(), 0.0f64);
        for (_, q) in members {
            let d = self.aim(*q) - q;
            off += d;
            lag2 = lag2.max(d.norm_squared());
        }
        (core + off / members.len() as f64, lag2.sqrt())
    }

    /// Finds `arrival_spread_m` again when the target or the spread
    /// changed: the radius about the target whose free area holds the
    /// formation's disc (its spread plus half a spacing all round).
    fn settle_arrival_spread(&mut self, p: &ControllerParams, world: &World) {
        if self.arrival_for == Some((self.target, self.spread_m)) {
            return;
        }
        self.arrival_for = Some((self.target, self.spread_m));
        self.arrival_spread_m = if self.spread_m > 0.0 {
            let edge = 0.5 * p.formation_spacing_m;
            let area = std::f64::consts::PI * (self.spread_m + edge).powi(2);
            (world.free_disc_radius(self.target, self.cruise_alt_m, area, edge) - edge).max(self.spread_m)
        } else {
            0.0
        };
    }

    /// Forgets every cluster's stall window (see [`Stall::reset`]).
    pub(super) fn reset_stall(&mut self) {
        for c in &mut self.clusters {
            c.stall.reset();
        }
    }

    /// The largest disturbance of its clusters.
    pub(super) fn mu_t(&self) -> f64 {
        self.clusters.iter().map(|c| c.stall.mu_t).fold(0.0, f64::max)
    }

    /// The fills its clusters' stalls placed.
    pub(super) fn fills_placed(&self) -> u32 {
        self.clusters.iter().map(|c| c.fill.placed).sum()
    }

    /// One tick of the group's logic, for its `present` members (id and
    /// position): its arrival, then each cluster's (trails, backtrack,
    /// stall, fill, sweep), then its phase, the most pressing of its
    /// clusters'.
    fn update(&mut self, env: &mut GroupEnv<'_>, present: &[(UavId, Vec2)], t: f64, dt: f64) {
        let p = env.p;
        let was_arrived = self.arrived;
        self.settle_arrival_spread(p, env.world);
        let r = p.arrival_radius_m + self.arrival_spread_m;
        // Once every member was there at once the group has arrived, until
        // it is given a new target or a new member (a member jostled out of
        // a crowded formation afterwards does not undo it).
        let all_in = present.iter().all(|(_, q)| (q - self.target).norm() <= r);
        self.arrived |= all_in;
        if self.arrived && !was_arrived {
            env.events.push(SwarmEvent::Arrived { group: self.id });
        }
        let mut g = GroupRef {
            id: self.id,
            target: self.target,
            cruise_alt_m: self.cruise_alt_m,
            arrival_radius_m: r,
            place: self.target,
            lag_m: 0.0,
            arrived: self.arrived,
            spread: self.spread_m > 0.0,
            all_in: None,
        };
        if self.clusters.len() == 1 {
            (g.place, g.lag_m) = self.spread_lag(self.clusters[0].core, present);
            g.all_in = Some(all_in);
            self.clusters[0].update(env, &g, present, t, dt);
        } else {
            let mut by_cluster: Vec<Vec<(UavId, Vec2)>> = vec![Vec::new(); self.clusters.len()];
            for x in present {
                if let Some(k) = env.uavs.get(&x.0).and_then(|u| u.cluster) {
                    if let Some(b) = by_cluster.get_mut(k as usize) {
                        b.push(*x);
                    }
                }
            }
            let mut clusters = std::mem::take(&mut self.clusters);
            for (c, members) in clusters.iter_mut().zip(&by_cluster) {
                if !members.is_empty() {
                    (g.place, g.lag_m) = self.spread_lag(c.core, members);
                    c.update(env, &g, members, t, dt);
                }
            }
            self.clusters = clusters;
        }
        self.phase = self
            .clusters
            .iter()
            .map(|c| c.phase)
            .max_by_key(|ph| phase_rank(*ph))
            .unwrap_or(GroupPhase::Forming);
    }
}

/// How much a cluster's phase says about its group: a group is
/// backtracking when one of its clusters is, then stalled, forming,
/// cruising, and arrived only when all are.
fn phase_rank(p: GroupPhase) -> u8 {
    match p {
        GroupPhase::Backtracking => 4,
        GroupPhase::Stalled => 3,
        GroupPhase::Forming => 2,
        GroupPhase::Cruising => 1,
        GroupPhase::Arrived => 0,
    }
}

impl Cluster {
    /// A new cluster of `members`, with no stall history.
    pub(super) fn new(members: Vec<UavId>, core: Vec2) -> Self {
        Self {
            members,
            core,
            n_formation: 0,
            spread_m: 0.0,
            obstacle_sum: Vec2::zeros(),
            arrived: false,
            phase: GroupPhase::Forming,
            stall: Stall::new(),
            backtrack: None,
            fill: FillBook { placed: 0, retry_after_s: f64::NEG_INFINITY },
        }
    }

    /// How far from its core a member is in formation, metres.
    fn formation_reach_m(&self, p: &ControllerParams) -> f64 {
        p.formation_radius_m + self.spread_m
    }

    /// One tick of the cluster's logic, for its `present` members:
    /// arrival, trails, backtrack, stall, fill, sweep, phase.
    fn update(&mut self, env: &mut GroupEnv<'_>, g: &GroupRef, present: &[(UavId, Vec2)], t: f64, dt: f64) {
        let p = env.p;
        let r2 = g.arrival_radius_m * g.arrival_radius_m;
        self.arrived =
            g.all_in.unwrap_or_else(|| present.iter().all(|(_, q)| (q - g.target).norm_squared() <= r2));
        // Trails (not while backing along them).
        if self.backtrack.is_none() {
            record_trails(env.uavs, p, present);
        }
        if self.advance_backtrack(env, g, present, t) {
            self.phase = GroupPhase::Backtracking;
            return;
        }
        if self.detect_stall(p, g, t, dt) {
            env.events.push(SwarmEvent::Stalled { group: g.id, core: self.core });
        }
        if let Some(dense) = self.wants_fill(p, g, env.world, present, t) {
            self.try_fill(env, g, present, t, dense);
        }
        self.sweep(p, t);
        self.phase = self.current_phase(p, env.uavs, present);
    }

    /// The backtrack's progress, member by member; true while the group is
    /// still backing off (false with no backtrack, or once it has ended and
    /// the group resumes).
    fn advance_backtrack(
        &mut self,
        env: &mut GroupEnv<'_>,
        g: &GroupRef,
        present: &[(UavId, Vec2)],
        t: f64,
    ) -> bool {
        let Some(bt) = self.backtrack.as_ref() else { return false };
        let p = env.p;
        let mut all_done = true;
        for (id, q) in present {
            let Some(u) = env.uavs.get_mut(id) else { continue };
            let Some(b) = u.backtrack.as_mut() else { continue };
            advance_member(b, &u.trail, q, &bt.centers, p, env.world, g.cruise_alt_m);
            all_done &= b.done;
        }
        if !(all_done || t - bt.since > p.backtrack_timeout_s) {
            return true;
        }
        for (id, _) in present {
            if let Some(u) = env.uavs.get_mut(id) {
                if let Some(b) = u.backtrack.take() {
                    u.trail.truncate(b.next_index.min(b.target_index) + 1);
                }
            }
        }
        self.backtrack = None;
        self.stall.reset();
        env.events.push(SwarmEvent::BacktrackEnded { group: g.id, timed_out: !all_done });
        tracing::debug!(group = g.id, t_s = t, "backtracking done, resuming");
        false
    }

    /// Stall detection over the window (eq. 29, with the sign fixed), and
    /// mu_t's ramp while stalled; true when a stall began this tick.
    fn detect_stall(&mut self, p: &ControllerParams, g: &GroupRef, t: f64, dt: f64) -> bool {
        let rho = g.lag_m;
        let s = &mut self.stall;
        if self.arrived || g.arrived || rho < p.arrival_radius_m {
            s.reset();
            return false;
        }
        // Net progress is the improvement of the best distance reached:
        // bouncing off a wall and coming back is not progress.
        s.best_rho = s.best_rho.min(rho);
        s.progress.push_back((t, s.best_rho, self.core));
        while s.progress.len() >= 2 && s.progress[1].0 <= t - p.stall_window_s {
            s.progress.pop_front();
        }
        let (t0, r0, _) = s.progress[0];
        let span = t - t0;
        if !(span >= 0.95 * p.stall_window_s && span > 0.0) {
            return false;
        }
        // v_0 never above 30% of the speed cap: a slow fleet is not stalled.
        let v0 = p.stall_speed_mps.min(0.3 * p.v_max_mps);
        // In dense surroundings a stall holds until real progress (see
        // `stall_exit_m`).
        let holds =
            s.since.is_some() && s.coverage >= p.dense_coverage && s.start_rho - s.best_rho < p.stall_exit_m;
        let mut began = false;
        if r0 - s.best_rho < v0 * span || holds {
            if s.since.is_none() {
                s.begin(p, g.id, t, self.core, g.place, self.obstacle_sum);
                began = true;
            }
            if p.disturbance {
                s.mu_t = (s.mu_t + p.mu_t_rate_per_s * dt).min(p.mu_t_max);
                if s.mu_t >= p.mu_t_max {
                    s.cap_since.get_or_insert(t);
                }
            }
        } else {
            s.end();
        }
        began
    }

    /// The fill decision: `Some(dense)` when a stalled group should try a
    /// fill now (`dense`: see `dense_coverage`). Probes the surroundings of
    /// the lead member once a second while stalled.
    fn wants_fill(
        &mut self,
        p: &ControllerParams,
        g: &GroupRef,
        world: &World,
        present: &[(UavId, Vec2)],
        t: f64,
    ) -> Option<bool> {
        if !(p.fill && !self.arrived && !g.arrived && t >= self.fill.retry_after_s) {
            return None;
        }
        let since = self.stall.since?;
        let s = &mut self.stall;
        let held = if p.disturbance {
            s.cap_since.is_some_and(|c| t - c >= p.fill_hold_s)
        } else {
            t - since >= p.mu_t_max / p.mu_t_rate_per_s.max(1e-9) + p.fill_hold_s
        };
        // Probe the lead member's surroundings once a second: a dense trap
        // fills at once; the coverage also decides how the stall ends and
        // where a fill after the cap may go.
        let mut trapped = false;
        if t - s.last_probe_s >= 1.0 {
            s.last_probe_s = t;
            let target = g.target;
            let lead = present
                .iter()
                .min_by(|a, b| (a.1 - target).norm().total_cmp(&(b.1 - target).norm()))
                .map(|x| x.1)
                .unwrap_or(self.core);
            s.coverage = obstacle_coverage(world, lead, g.cruise_alt_m, p.trap_probe_m);
            trapped = s.coverage >= p.trap_coverage;
        }
        // A group detouring around an obstacle is not trapped: it must have
        // stayed within R1 of one spot over the window.
        let n = s.progress.len().max(1) as f64;
        let mean = s.progress.iter().fold(Vec2::zeros(), |a, x| a + x.2) / n;
        let confined = s.progress.iter().all(|x| (x.2 - mean).norm() <= p.fill_radius_m);
        // A spot the sweeping nudge has not left in its first legs (5 + 10
        // + 20 + 40 s at the defaults) is a minimum the disturbance cannot
        // solve (wedged between a wall end and a fill): it may be filled
        // like a dense one.
        let dense = s.coverage >= p.dense_coverage || s.sweep_k >= SWEEP_LEGS_BEFORE_FILL;
        ((held || trapped) && confined).then_some(dense)
    }

    /// Still stalled at the cap (no fill, or a sparse spot): sweeps the
    /// nudge from side to side, each leg twice as long as the last, so a
    /// wall of any width is eventually rounded one way or the other.
    fn sweep(&mut self, p: &ControllerParams, t: f64) {
        let s = &mut self.stall;
        if self.backtrack.is_none() && s.since.is_some() {
            if let Some(c) = s.cap_since {
                if t - c >= p.fill_hold_s * 2f64.powi(s.sweep_k.min(30) as i32) {
                    s.nudge_sign = -s.nudge_sign;
                    s.sweep_k += 1;
                    s.cap_since = Some(t);
                    tracing::debug!(t_s = t, sign = s.nudge_sign, k = s.sweep_k, "sweep flip");
                }
            }
        }
    }

    /// What the group is doing, after this tick's logic.
    fn current_phase(&self, p: &ControllerParams, uavs: &UavTable, present: &[(UavId, Vec2)]) -> GroupPhase {
        if self.backtrack.is_some() {
            GroupPhase::Backtracking
        } else if self.arrived {
            GroupPhase::Arrived
        } else if self.stall.since.is_some() {
            GroupPhase::Stalled
        } else if present.iter().any(|(id, q)| {
            uavs.get(id).is_some_and(|u| !u.in_formation)
                || (q - self.core).norm() > self.formation_reach_m(p)
        }) {
            GroupPhase::Forming
        } else {
            GroupPhase::Cruising
        }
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
    fn try_fill(
        &mut self,
        env: &mut GroupEnv<'_>,
        g: &GroupRef,
        present: &[(UavId, Vec2)],
        t: f64,
        dense: bool,
    ) {
        let p = env.p;
        let gid = g.id;
        let (target, alt, core) = (g.target, g.cruise_alt_m, self.core);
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
        let reach = self.formation_reach_m(p);
        let mut by_depth: Vec<Vec2> =
            present.iter().map(|x| x.1).filter(|q| (q - core).norm() <= reach).collect();
        by_depth.sort_by(|a, b| (a - target).norm().total_cmp(&(b - target).norm()));
        let mut placed: Vec<Vec2> = Vec::new();
        let n_members = by_depth.len();
        let mut considered = 0usize;
        // One pass more than the members: the fallback fill.
        #[allow(clippy::needless_range_loop)]
        for k in 0..=n_members {
            let center = if k < n_members {
                let q = by_depth[k];
                if placed.iter().any(|c| (q - c).norm() < r1) {
                    continue; // its minimum is filled already
                }
                // In the APF updated with this episode's earlier fills.
                match env.world.nearest(q, alt) {
                    Some((hit, d))
                        if d < p.rho0_obstacle_m
                            && (hit.closest - q).dot(&(target - q)) > 0.0
                            && !barred(env.fills, q) =>
                    {
                        hit.closest
                    }
                    _ => continue, // in free space, or the obstacle is not in its way
                }
            } else if considered == 0 {
                // No member in formation in an obstacle's field: the obstacle
                // point nearest the core, or the core; but a cluster of a
                // large group stalled in free space is held up by other UAVs
                // (groups crossing), which move on: a fill there only walls
                // the crossing in (400 fills, 100 of 1000 arrived).
                match env.world.nearest(core, alt) {
                    _ if barred(env.fills, core) => break,
                    Some((hit, d)) if d < p.rho0_obstacle_m => hit.closest,
                    _ if g.spread => break,
                    _ => core,
                }
            } else {
                break;
            };
            considered += 1;
            self.place_fill(env, gid, present, &mut placed, center, (target, alt), t);
        }
        if placed.is_empty() {
            self.fill.retry_after_s = t + 10.0;
            return;
        }
        self.start_backtrack(env, g, present, placed, t);
    }

    /// One fill of `try_fill` at `center`, unless `fill_refusal` refuses
    /// it (counted and told); `goal` is the group's target and cruise
    /// altitude.
    #[allow(clippy::too_many_arguments)]
    fn place_fill(
        &mut self,
        env: &mut GroupEnv<'_>,
        gid: GroupId,
        present: &[(UavId, Vec2)],
        placed: &mut Vec<Vec2>,
        center: Vec2,
        (target, alt): (Vec2, f64),
        t: f64,
    ) {
        if let Some(why) = fill_refusal(env, present, placed, center, target, alt) {
            *env.fills_refused += 1;
            env.events.push(SwarmEvent::FillRefused { group: gid, center, reason: why });
            tracing::debug!(group = gid, t_s = t, x = center.x, y = center.y, reason = why, "fill refused");
            return;
        }
        let r1 = env.p.fill_radius_m;
        let obstacle = env.world.add_virtual_circle(center, r1);
        let fill = Fill { obstacle, center, radius_m: r1, group: gid, t_s: t };
        env.fills.push(fill);
        env.events.push(SwarmEvent::FillPlaced { group: gid, fill });
        placed.push(center);
        self.fill.placed += 1;
        tracing::debug!(
            group = gid,
            t_s = t,
            x = center.x,
            y = center.y,
            radius_m = r1,
            "fill placed, backtracking"
        );
    }

    /// Paper, step 4: each member back along its own path to the first
    /// point (newest first) at least R2 from every fill of this episode
    /// (`placed`) and, when possible, `backtrack_clearance_m` from every
    /// obstacle.
    fn start_backtrack(
        &mut self,
        env: &mut GroupEnv<'_>,
        g: &GroupRef,
        present: &[(UavId, Vec2)],
        placed: Vec<Vec2>,
        t: f64,
    ) {
        let alt = g.cruise_alt_m;
        let plans: Vec<(UavId, usize)> = present
            .iter()
            .filter_map(|(id, _)| {
                let u = env.uavs.get(id)?;
                Some((*id, backtrack_point(env.world, env.p, &u.trail, &placed, alt)?))
            })
            .collect();
        for (id, idx) in plans {
            if let Some(u) = env.uavs.get_mut(&id) {
                let newest = u.trail.len().saturating_sub(1);
                u.backtrack = Some(Backtrack {
                    target_index: idx,
                    next_index: newest.max(idx),
                    aim_index: newest.max(idx),
                    done: false,
                });
            }
        }
        env.events.push(SwarmEvent::BacktrackStarted { group: g.id, fills: placed.len() });
        self.backtrack = Some(GroupBacktrack { since: t, centers: placed });
        self.phase = GroupPhase::Backtracking;
    }
}

/// Why a fill at `center` is refused (after this episode's fills
/// `placed`), or None: the caps, the goal covered, no trail to back along,
/// the only corridor to the goal sealed.
fn fill_refusal(
    env: &GroupEnv<'_>,
    present: &[(UavId, Vec2)],
    placed: &[Vec2],
    center: Vec2,
    target: Vec2,
    alt: f64,
) -> Option<&'static str> {
    let p = env.p;
    let r1 = p.fill_radius_m;
    let area: f64 = env.fills.iter().map(|f| std::f64::consts::PI * f.radius_m * f.radius_m).sum();
    if env.fills.len() as u32 >= p.max_fills || area + std::f64::consts::PI * r1 * r1 > p.max_fill_area_m2 {
        return Some("fill caps reached");
    }
    if (center - target).norm() <= r1 + p.arrival_radius_m {
        return Some("the fill would cover the goal");
    }
    let mut with: Vec<Vec2> = placed.to_vec();
    with.push(center);
    let start = present.iter().find_map(|(id, _)| {
        let u = env.uavs.get(id)?;
        let i = backtrack_point(env.world, p, &u.trail, &with, alt)?;
        u.trail.get(i).copied()
    });
    match start {
        None => Some("no trail to back along"),
        Some(start) if !corridor_survives(env.world, p, start, target, center, r1, alt) => {
            Some("the fill would seal the only corridor to the goal")
        }
        Some(_) => None,
    }
}

/// Appends each present member's position to its trail, once it is
/// `trail_spacing_m` from the last point (at most `trail_max_points`).
fn record_trails(uavs: &mut UavTable, p: &ControllerParams, present: &[(UavId, Vec2)]) {
    for (id, q) in present {
        if let Some(u) = uavs.get_mut(id) {
            if u.trail.back().is_none_or(|b| (b - q).norm() >= p.trail_spacing_m) {
                u.trail.push_back(*q);
                while u.trail.len() > p.trail_max_points.max(2) {
                    u.trail.pop_front();
                }
            }
        }
    }
}

/// One member's backtrack progress at `q`: its nearest trail point, whether
/// it is done, and the trail point it aims at. `centers`: the fills backed
/// away from.
fn advance_member(
    b: &mut Backtrack,
    trail: &VecDeque<Vec2>,
    q: &Vec2,
    centers: &[Vec2],
    p: &ControllerParams,
    world: &World,
    alt: f64,
) {
    // Progress: the trail point nearest the member, searched back from
    // where it was (at most 1024 points per tick). A member pushed off its
    // trail by its neighbours still progresses; a 1.5 m "reached the
    // waypoint" test never fired for a member pushed past it.
    let lo = b.aim_index.min(b.next_index).max(b.next_index.saturating_sub(1024));
    let mut best = (b.next_index, f64::INFINITY);
    for i in (lo..=b.next_index).rev() {
        if let Some(w) = trail.get(i) {
            let d = (w - q).norm();
            if d < best.1 {
                best = (i, d);
            }
        }
    }
    b.next_index = best.0;
    // Done at its own backtrack point, and only once actually out of the
    // fills' way (R2 from each, less a trail step): a trail crossing itself
    // near the fills (a stall dithers in front of a trap) must not end the
    // backtrack there, which made the next stall, and fill, land on the
    // near side of this one, chaining fills back toward the start.
    let tol_m = 1.5 * p.trail_spacing_m.max(1.0);
    let out = centers.iter().all(|c| (q - c).norm() >= p.backtrack_radius_m - tol_m);
    b.done |= (b.next_index <= b.target_index && out) || b.next_index == 0 || trail.is_empty();
    // Aim: the oldest point up to its own backtrack point in straight, free
    // view (cutting the trail's loops: a stall bounces back and forth; at
    // most 16 probes per tick), and at least `goal_saturation_m` back along
    // the trail, so the member backs off with the attraction's full pull:
    // not a spring to a point a metre away, which the repulsion of a
    // neighbour a formation spacing off outweighs, and which slows the last
    // metres before the backtrack point to a crawl. The aim may lie beyond
    // the member's own point: it keeps giving way along its trail until
    // every member has reached its own (the group backs off together; a
    // member holding at its point blocked the members backing behind it
    // until the backtrack timed out).
    let mut aim = b.next_index;
    if !b.done && b.next_index > b.target_index {
        let span = b.next_index - b.target_index;
        let stride = span.div_ceil(16).max(1);
        let mut k = b.target_index;
        while k < b.next_index {
            if let Some(w) = trail.get(k) {
                let margin = 0.5 * p.min_clearance_m;
                if segment_free(world, *q, *w, alt, margin) {
                    aim = k;
                    break;
                }
            }
            k += stride;
        }
    }
    while aim > 0 && trail.get(aim).is_some_and(|w| (w - q).norm() < p.goal_saturation_m) {
        aim -= 1;
    }
    b.aim_index = aim;
}

impl Swarm {
    /// One tick of group `gid`'s logic, for its present `members` (state
    /// indices into `states` and `pos`).
    pub(super) fn update_group(
        &mut self,
        gid: GroupId,
        members: &[usize],
        states: &[UavState],
        pos: &[Option<Vec2>],
        t: f64,
        dt: f64,
    ) {
        let Some(g) = self.groups.get_mut(&gid) else { return };
        let present: Vec<(UavId, Vec2)> =
            members.iter().filter_map(|&i| pos[i].map(|q| (states[i].id, q))).collect();
        if present.is_empty() {
            return;
        }
        let mut env = GroupEnv {
            p: &self.params,
            world: &mut self.world,
            uavs: &mut self.uavs,
            fills: &mut self.fills,
            fills_refused: &mut self.fills_refused,
            events: &mut self.events,
        };
        g.update(&mut env, &present, t, dt);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cluster with its core at `core`, bound for `target` (a paper-sized
    /// group: its progress is its core's distance to the target).
    fn cluster_at(core: Vec2, target: Vec2) -> (Cluster, GroupRef) {
        let c = Cluster::new(vec![1], core);
        let g = GroupRef {
            id: 1,
            target,
            cruise_alt_m: 15.0,
            arrival_radius_m: 5.0,
            place: target,
            lag_m: (core - target).norm(),
            arrived: false,
            spread: false,
            all_in: None,
        };
        (c, g)
    }

    #[test]
    fn a_core_that_stays_put_stalls_ramps_mu_t_to_the_cap_and_sweeps() {
        let p = ControllerParams::default();
        let (mut g, r) = cluster_at(Vec2::zeros(), Vec2::new(100.0, 0.0));
        let dt = 0.1;
        let mut t = 0.0;
        let mut stalled_at = None;
        // Bounded: the window, the ramp to the cap and a sweep leg.
        let steps = ((p.stall_window_s + p.mu_t_max / p.mu_t_rate_per_s + 2.0 * p.fill_hold_s) / dt) as usize;
        let mut began = 0;
        for _ in 0..steps {
            began += usize::from(g.detect_stall(&p, &r, t, dt));
            g.sweep(&p, t);
            if stalled_at.is_none() && g.stall.since.is_some() {
                stalled_at = Some(t);
                assert!(t >= 0.95 * p.stall_window_s, "not before the window: {t}");
            }
            assert!(g.stall.mu_t <= p.mu_t_max);
            t += dt;
        }
        assert!(stalled_at.is_some());
        assert_eq!(began, 1, "one stall, reported once as it began");
        assert_eq!(g.stall.mu_t, p.mu_t_max);
        assert!(g.stall.sweep_k >= 1, "held at the cap for a leg: the nudge flipped");
        // Real progress ends the stall and resets mu_t.
        g.core = Vec2::new(60.0, 0.0);
        let r = GroupRef { lag_m: 40.0, ..r };
        g.detect_stall(&p, &r, t, dt);
        assert_eq!((g.stall.since, g.stall.mu_t), (None, 0.0));
    }

    #[test]
    fn a_core_that_progresses_never_stalls() {
        let p = ControllerParams::default();
        let (mut g, r) = cluster_at(Vec2::zeros(), Vec2::new(500.0, 0.0));
        let dt = 0.1;
        for k in 0..(4.0 * p.stall_window_s / dt) as usize {
            g.core = Vec2::new(2.0 * p.stall_speed_mps * k as f64 * dt, 0.0);
            let r = GroupRef { lag_m: (g.core - r.target).norm(), ..r };
            g.detect_stall(&p, &r, k as f64 * dt, dt);
            assert_eq!(g.stall.since, None, "step {k}");
        }
    }

    #[test]
    fn a_member_backs_along_its_trail_and_is_done_past_r2() {
        let p = ControllerParams::default();
        let world = World::new(vec![]);
        let trail: VecDeque<Vec2> = (0..=40).map(|i| Vec2::new(i as f64, 0.0)).collect();
        let fill = Vec2::new(40.0, 0.0);
        let mut b = Backtrack { target_index: 20, next_index: 40, aim_index: 40, done: false };
        let q = Vec2::new(35.2, 0.3);
        advance_member(&mut b, &trail, &q, &[fill], &p, &world, 15.0);
        // Progress is searched between the aim and where it was; the aim is
        // its own backtrack point, in free view and far enough back.
        assert_eq!((b.next_index, b.aim_index, b.done), (40, 20, false));
        advance_member(&mut b, &trail, &q, &[fill], &p, &world, 15.0);
        assert_eq!((b.next_index, b.done), (35, false));
        advance_member(&mut b, &trail, &Vec2::new(19.9, 0.0), &[fill], &p, &world, 15.0);
        assert_eq!((b.next_index, b.done), (20, true));
        // Done, it still aims at least `goal_saturation_m` back.
        assert!((trail[b.aim_index] - Vec2::new(19.9, 0.0)).norm() >= p.goal_saturation_m);
    }
}
