//! A group and its local-minimum logic (docs/MODEL.md, "Local minima:
//! disturbance mu_t (eq. 29)" and "Local minima: backtracking-filling
//! (Section III-E)"): arrival, trails, stall detection, mu_t and the
//! sweeping nudge, the fill decision and placement, the backtrack. Apart
//! because it is the one part of the controller with memory across ticks.

use super::minimum::{obstacle_coverage, segment_free};
use super::{Fill, GroupId, GroupPhase, Swarm, UavId, UavState};
use crate::frame::Vec2;
use crate::world::ObstacleId;
use std::collections::VecDeque;

#[derive(Debug, Clone)]
pub(super) struct Group {
    pub(super) id: GroupId,
    pub(super) members: Vec<UavId>,
    pub(super) target: Vec2,
    pub(super) cruise_alt_m: f64,
    pub(super) core: Vec2,
    pub(super) n_formation: usize,
    pub(super) mu_t: f64,
    pub(super) phase: GroupPhase,
    /// (t, best distance to target so far, core) over the stall window.
    pub(super) progress: VecDeque<(f64, f64, Vec2)>,
    pub(super) best_rho: f64,
    pub(super) stalled_since: Option<f64>,
    /// best_rho when the current stall began.
    pub(super) stall_rho: f64,
    /// Side switches of the current stall.
    pub(super) sweep_k: u32,
    /// Obstacle coverage around the lead member at the last probe.
    pub(super) coverage: f64,
    pub(super) cap_since: Option<f64>,
    pub(super) nudge_sign: f64,
    /// Where the last stall began and which way it nudged.
    pub(super) last_stall: Option<(Vec2, f64)>,
    pub(super) fills_placed: u32,
    pub(super) from_kmeans: bool,
    pub(super) backtrack_since: Option<f64>,
    pub(super) backtrack_fill: Option<ObstacleId>,
    /// Centres of the fills the current backtrack backs away from.
    pub(super) backtrack_centers: Vec<Vec2>,
    pub(super) fill_retry_after_s: f64,
    pub(super) last_probe_s: f64,
    pub(super) obstacle_sum: Vec2,
    pub(super) arrived: bool,
}

impl Group {
    pub(super) fn new(id: GroupId, members: Vec<UavId>, target: Vec2, cruise_alt_m: f64) -> Self {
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

    pub(super) fn reset_stall(&mut self) {
        self.progress.clear();
        self.best_rho = f64::INFINITY;
        self.stalled_since = None;
        self.cap_since = None;
        self.mu_t = 0.0;
        self.coverage = 0.0;
    }
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Backtrack {
    /// The member's own backtrack point (paper step 4).
    pub(super) target_index: usize,
    /// Where the member is along its trail (its nearest trail point).
    pub(super) next_index: usize,
    /// The trail point it is pulled toward.
    pub(super) aim_index: usize,
    /// Whether it has reached its own backtrack point.
    pub(super) done: bool,
}

/// Legs of the sweeping nudge (see `Swarm::update_group`) after which a
/// sparse spot may be filled too.
pub(super) const SWEEP_LEGS_BEFORE_FILL: u32 = 4;

impl Swarm {
    pub(super) fn update_group(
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
    pub(super) fn try_fill(&mut self, gid: GroupId, present: &[(UavId, Vec2)], t: f64, dense: bool) {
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
}
