//! One control tick, [`Swarm::tick`]: positions, cores, group logic, forces
//! and velocities (docs/MODEL.md, every section in that order: the
//! attraction to the core, eq. 7-16; the repulsions, eq. 17-27; the output,
//! eq. 30-36). Apart because it is the controller's hot path: it owns the
//! per-tick buffers and only orchestrates what the other files compute.

use super::grid::PairLaw;
use super::motion::{brake, output_velocity, stopping_speed};
use super::table::Uav;
use super::{Forces, Group, GroupId, Setpoint, Swarm, TickMethod, UavState, UavStatus};
use crate::apf;
use crate::frame::{Vec2, Vec3};

/// Per-state buffers of [`Swarm::tick`], kept between ticks.
#[derive(Debug, Clone, Default)]
pub(super) struct TickScratch {
    pub(super) pos: Vec<Option<Vec2>>,
    pub(super) uix: Vec<u32>,
    pub(super) slot: Vec<Option<usize>>,
    pub(super) members: Vec<usize>,
}

/// One UAV between the two passes of the tick's last step: what its
/// velocity is computed from.
#[derive(Debug, Clone, Copy)]
pub(super) struct Pending {
    /// Its setpoint's index in the output.
    pub(super) out: usize,
    /// Its slot in the UAV table.
    pub(super) uav: u32,
    /// Its index in the tick's states.
    pub(super) state: usize,
    pub(super) q: Vec2,
    pub(super) goal: Vec2,
    /// The resultant of its forces.
    pub(super) force: Vec2,
    /// Its obstacle brakes, a range of the tick's list.
    pub(super) hard: (usize, usize),
    /// Its pair brakes.
    pub(super) soft: PairBrakes,
}

/// Where a UAV's pair brakes are between the tick's two passes: a range
/// of the neighbour grid's list, or of the tick's own (all-pairs way).
#[derive(Debug, Clone, Copy)]
pub(super) enum PairBrakes {
    Grid(usize, usize),
    Tick(usize, usize),
}

impl Swarm {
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
}
