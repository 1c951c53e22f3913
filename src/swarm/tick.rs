//! One control tick, [`Swarm::tick`], as five named stages: locate (the
//! positions), cores (docs/MODEL.md, "Attraction between UAVs and the
//! virtual core (eq. 7-16)"), groups (the local minima, in `group`),
//! forces (eq. 17-28: goal, obstacles, the other UAVs, the core) and
//! velocities ("Step constraints and output (eq. 30-36)"). Apart because it
//! is the controller's hot path: it owns the per-tick buffers and only
//! orchestrates what the other files compute, in an order that fixes every
//! floating-point sum.

use super::group::Cluster;
use super::motion::{brake, output_velocity, stopping_speed};
use super::pairs::PairLaw;
use super::table::{Uav, UavTable};
use super::threads;
use super::{
    ControllerParams, Forces, Group, GroupId, Setpoint, Swarm, TickMethod, UavId, UavState, UavStatus,
    PAPER_GROUP_MAX,
};
use crate::apf;
use crate::frame::{Vec2, Vec3};
use crate::world::{ObstacleHit, World};

/// Buffers of [`Swarm::tick`], kept between ticks (no allocation once
/// warm).
#[derive(Debug, Clone, Default)]
pub(super) struct TickScratch {
    /// Per state: its usable horizontal position.
    pos: Vec<Option<Vec2>>,
    /// Per state: its UAV's slot in the table (also a cache for the next
    /// tick, see `locate`).
    uix: Vec<u32>,
    /// Per state: its group's index among the tick's groups, when under
    /// control.
    slot: Vec<Option<usize>>,
    /// Every group's present members, one after the other (see
    /// [`TickGroups`]).
    members: Vec<usize>,
    /// Stage 4's output, per thread (the first holds all of it once the
    /// tick's forces are done, see [`ForcesPart::append`]).
    parts: [ForcesPart; 2],
    /// Their velocities, in the same order.
    vels: Vec<Vec2>,
    /// Per thread of stage 5: one UAV's pair brakes, put in order.
    ordering: [Ordering; 2],
    /// Per state: its UAV's last commanded velocity (its measured one for
    /// a UAV we do not command), which the pair brakes also allow for.
    cmd: Vec<Vec2>,
    /// Every cluster's obstacle sum this tick, group after group, and
    /// where each group's begin.
    cluster_sums: Vec<Vec2>,
    cluster_starts: Vec<usize>,
}

/// One thread's scratch for putting a UAV's pair brakes in order: keyed by
/// neighbour, then the half-planes.
type Ordering = (Vec<(u32, Vec2, f64)>, Vec<(Vec2, f64)>);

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

/// What stage 4 computes for a run of consecutive states: their
/// setpoints without velocities, what stage 5 needs of each, and the
/// brakes its entries point into; with one UAV's scratch.
#[derive(Debug, Clone, Default)]
struct ForcesPart {
    out: Vec<Setpoint>,
    pending: Vec<Pending>,
    /// Every UAV's brakes, one after the other (see `Pending`).
    brakes: Vec<(Vec2, f64)>,
    /// One UAV's obstacles in range.
    hits: Vec<ObstacleHit>,
    /// One UAV's pair brakes (the all-pairs way), with the neighbour's index.
    pair_brakes: Vec<(usize, Vec2, f64)>,
}

impl ForcesPart {
    fn clear(&mut self) {
        self.out.clear();
        self.pending.clear();
        self.brakes.clear();
    }

    /// Appends `next`, the part of the states after this one's (and
    /// empties it): the same lists as one run over both.
    fn append(&mut self, next: &mut ForcesPart) {
        let (o, b) = (self.out.len(), self.brakes.len());
        self.pending.extend(next.pending.drain(..).map(|mut w| {
            w.out += o;
            w.hard = (w.hard.0 + b, w.hard.1 + b);
            if let PairBrakes::Tick(lo, hi) = &mut w.soft {
                (*lo, *hi) = (*lo + b, *hi + b);
            }
            w
        }));
        self.out.append(&mut next.out);
        self.brakes.append(&mut next.brakes);
    }
}

/// What stage 4 reads, shared by its threads.
struct ForcesInput<'a> {
    swarm: &'a Swarm,
    states: &'a [UavState],
    pos: &'a [Option<Vec2>],
    uix: &'a [u32],
    slot: &'a [Option<usize>],
    groups: &'a [Option<&'a Group>],
    formation_pos: &'a [Vec<Vec2>],
    law: &'a BrakeLaw,
    /// Per state: its last commanded velocity (see `planned_velocities`).
    cmd: &'a [Vec2],
}

/// Where a UAV's pair brakes are between the tick's two passes: with its
/// slot in the neighbour grid, or a range of the tick's own list
/// (all-pairs way).
#[derive(Debug, Clone, Copy)]
enum PairBrakes {
    Grid(usize),
    Tick(usize, usize),
}

/// The tick's groups, ascending id, and where each one's present members
/// are in [`TickScratch::members`].
struct TickGroups {
    gids: Vec<GroupId>,
    /// Group k's present members (state indices, ascending) are
    /// `members[member_start[k]..member_start[k + 1]]`.
    member_start: Vec<usize>,
}

impl TickGroups {
    fn members<'a>(&self, members: &'a [usize], k: usize) -> &'a [usize] {
        &members[self.member_start[k]..self.member_start[k + 1]]
    }
}

/// The tick's braking constants (see `brake`), a velocity-obstacle style
/// limit: toward an obstacle, the UAV's speed along the direction to it
/// must let it stop (at a_max) before min_clearance; toward another UAV j
/// (of any group, controlled or not), its speed along the direction to j
/// may exceed j's own measured velocity along it only by what lets it stop
/// before min_separation if j does not give way (j may be pinned against a
/// wall, or idle). Each UAV of a pair takes the whole responsibility:
/// sharing it half and half let a UAV run into a neighbour that could not
/// move away (urban maps, 1.6-1.9 m).
#[derive(Debug, Clone, Copy)]
struct BrakeLaw {
    /// Reaction time: the vehicle's response lag, one tick, and the
    /// setpoint's lead (the position setpoint ahead adds k_p lead v).
    react_s: f64,
    a_brake: f64,
    /// The commanded speed never exceeds v_max (output_velocity caps it).
    v_cmd_max: f64,
    /// Beyond these gaps no brake can bind (its bound exceeds any speed the
    /// vehicles fly: up to 1.1 v_max each, the setpoint's lead).
    obstacle_reach_m: f64,
    pair_reach_m: f64,
    /// Every UAV within rho_0 (repulsion) or within braking reach must be in
    /// the 3 x 3 cells around a UAV.
    uav_reach_m: f64,
    reach_sq: f64,
}

impl BrakeLaw {
    fn new(p: &ControllerParams, dt: f64) -> Self {
        let react_s = p.response_lag_s.max(0.0) + dt + p.lead_s.max(0.0);
        let a_brake = p.a_max_mps2.max(1e-6);
        let v_fly = 1.1 * p.v_max_mps.max(0.0);
        let v_cmd_max = p.v_max_mps.max(0.0);
        let obstacle_reach_m = v_fly * react_s + v_fly * v_fly / (2.0 * a_brake);
        let pair_reach_m = 2.0 * v_fly * react_s + (2.0 * v_fly).powi(2) / (2.0 * a_brake);
        let uav_reach_m =
            p.rho0_uav_m.max(if p.uav_repulsion { p.min_separation_m + pair_reach_m } else { 0.0 });
        let reach_sq = uav_reach_m * uav_reach_m;
        Self { react_s, a_brake, v_cmd_max, obstacle_reach_m, pair_reach_m, uav_reach_m, reach_sq }
    }
}

impl Swarm {
    /// One control tick: `states` is a snapshot of every live UAV at time
    /// `t_s` seconds; returns one setpoint per UAV under control, in the
    /// order of `states`. Every UAV in `states` (grouped or not) repels the
    /// others: safety knows no groups. An id listed twice gets two
    /// setpoints, both from its last tick's command. A swarm of 512 or
    /// more splits its pair pass, its forces and its velocities over two
    /// threads, with the group logic beside the pair pass, to the same
    /// bits (see `threads`).
    pub fn tick(&mut self, states: &[UavState], t_s: f64) -> Vec<Setpoint> {
        let (t, dt) = self.advance_clock(t_s);
        let mut scratch = std::mem::take(&mut self.scratch);
        // 1. Positions; register newcomers; re-cluster when due.
        self.locate(states, &mut scratch);
        if self.params.recluster_period_s > 0.0 && t - self.last_recluster_s >= self.params.recluster_period_s
        {
            self.last_recluster_s = t;
            self.recluster(states, &scratch.pos);
        }
        // 2. Cores and formation membership, and 3. the group logic
        // (arrival, stall, disturbance, fills, backtracking), beside the
        // first part of stage 4, the pair pass, which needs only the
        // states (see `NeighbourGrid::pair_pass`).
        let law = BrakeLaw::new(&self.params, dt);
        let mut grid = std::mem::take(&mut self.grid);
        let pair = self.pair_law(&law);
        self.planned_velocities(states, &mut scratch);
        if pair.is_some() {
            grid.build(&scratch.pos, law.uav_reach_m);
            grid.set_cuts(
                states,
                &scratch.cmd,
                &self.params,
                law.reach_sq,
                law.v_cmd_max,
                law.a_brake,
                law.react_s,
            );
        }
        let mut groups = None;
        let mut stages_2_3 = || {
            let g = self.cores(&mut scratch);
            for (k, gid) in g.gids.iter().enumerate() {
                self.update_group(*gid, g.members(&scratch.members, k), states, &scratch.pos, t, dt);
            }
            groups = Some(g);
        };
        match pair {
            Some(pair) => grid.pair_pass(states, &pair, stages_2_3),
            None => stages_2_3(),
        }
        self.grid = grid;
        let groups = groups.unwrap_or_else(|| unreachable!("stages 2 and 3 ran"));
        // 4. Every UAV's forces and brakes, then 5. each one's velocity: the
        // two passes do the same arithmetic as one, but the second's long
        // chains of dependent operations (norms, divisions, brake passes)
        // of consecutive UAVs can overlap.
        let mut out = self.forces(states, &mut scratch, &groups, &law);
        self.velocities(states, &mut scratch, &mut out, dt);
        self.scratch = scratch;
        out
    }

    /// The tick's time (the last one's when `t_s` is not finite) and the
    /// step since the last tick, at most a second.
    fn advance_clock(&mut self, t_s: f64) -> (f64, f64) {
        let t = if t_s.is_finite() { t_s } else { self.last_t.unwrap_or(0.0) };
        let dt = match self.last_t {
            Some(l) if t > l => (t - l).min(1.0),
            Some(_) => 1e-3,
            None => 0.1,
        };
        self.last_t = Some(t);
        (t, dt)
    }

    /// Stage 1: every state's usable position and its UAV's slot in the
    /// table (registering newcomers, recording where each was last seen).
    fn locate(&mut self, states: &[UavState], scratch: &mut TickScratch) {
        let pos = &mut scratch.pos;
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
        let uix = &mut scratch.uix;
        uix.resize(states.len(), u32::MAX);
        for (i, (s, p)) in states.iter().zip(pos.iter()).enumerate() {
            let k = match self.uavs.ids.get(uix[i] as usize) {
                Some(&id) if id == s.id => uix[i] as usize,
                _ => self.uavs.slot_or_insert_with(s.id, Uav::new),
            };
            if let Some(p) = p {
                self.uavs.uavs[k].last_pos = Some(*p);
            }
            uix[i] = k as u32;
        }
    }

    /// Each state's last commanded velocity into `scratch.cmd` (the measured
    /// one for a UAV that has none, or that another site flies).
    fn planned_velocities(&self, states: &[UavState], scratch: &mut TickScratch) {
        scratch.cmd.clear();
        scratch.cmd.extend(states.iter().zip(&scratch.uix).map(|(s, &k)| {
            let u = &self.uavs.uavs[k as usize];
            let measured = apf::finite_or_zero(s.vel.xy());
            if u.remote {
                measured
            } else {
                u.cmd_vel.map_or(measured, apf::finite_or_zero)
            }
        }));
    }

    /// Stage 2: each group's virtual core, the centroid of its present
    /// members in formation (of all present members when none of those is
    /// there), and the joiners that start counting toward it next tick.
    fn cores(&mut self, scratch: &mut TickScratch) -> TickGroups {
        let gids: Vec<GroupId> = self.groups.keys().copied().collect();
        let ng = gids.len();
        let ([mut f_sum, all_sum], [mut f_n, all_n]) = self.assign_groups(&gids, scratch);
        // Each group's present members (state indices, ascending): one flat
        // array, group k at `members[member_start[k]..member_start[k + 1]]`.
        let mut member_start = vec![0usize; ng + 1];
        for k in 0..ng {
            member_start[k + 1] = member_start[k] + all_n[k];
        }
        let TickScratch { pos, uix, slot, members, .. } = scratch;
        members.clear();
        members.resize(member_start[ng], 0);
        let mut cursor = member_start.clone();
        for (i, k) in slot.iter().enumerate() {
            if let (Some(k), Some(_)) = (k, pos[i]) {
                members[cursor[*k]] = i;
                cursor[*k] += 1;
            }
        }
        let groups = TickGroups { gids, member_start };
        for k in 0..ng {
            if f_n[k] == 0 && all_n[k] > 0 {
                // Nobody in formation is present: the present members form it.
                for &i in groups.members(members, k) {
                    self.uavs.uavs[uix[i] as usize].in_formation = true;
                }
                f_sum[k] = all_sum[k];
                f_n[k] = all_n[k];
            }
        }
        for (k, gid) in groups.gids.iter().enumerate() {
            let Some(g) = self.groups.get_mut(gid) else { continue };
            if f_n[k] > 0 {
                g.core = f_sum[k] / f_n[k] as f64;
            }
            g.n_formation = f_n[k];
            g.spread_m = self.params.formation_spread_m(all_n[k]);
            let present = groups.members(members, k);
            let fresh: Vec<(UavId, Vec2)> = present
                .iter()
                .filter(|&&i| self.uavs.uavs[uix[i] as usize].cluster.is_none())
                .filter_map(|&i| pos[i].map(|q| (self.uavs.ids[uix[i] as usize], q)))
                .collect();
            if !fresh.is_empty() {
                self.assign_clusters(*gid, &fresh);
            }
            let Some(g) = self.groups.get_mut(gid) else { continue };
            cluster_cores(g, present, pos, uix, &self.uavs, &self.params);
            if g.spread_m > 0.0 && wants_regroup(g, present, pos, uix, &self.uavs, &self.params) {
                let here: Vec<(UavId, Vec2)> = present
                    .iter()
                    .filter_map(|&i| pos[i].map(|q| (self.uavs.ids[uix[i] as usize], q)))
                    .collect();
                self.regroup_clusters(*gid, &here);
            }
            let Some(g) = self.groups.get_mut(gid) else { continue };
            let reach = g.formation_reach_m(&self.params);
            // Joiners close enough start counting next tick (another
            // site's: when their owner says so, `set_remote_formation`).
            for &i in groups.members(members, k) {
                let u = &mut self.uavs.uavs[uix[i] as usize];
                if let Some(p) = pos[i] {
                    if !u.remote && !u.in_formation && (p - g.core).norm() <= reach {
                        u.in_formation = true;
                    }
                }
            }
        }
        groups
    }

    /// Each state's group index (`scratch.slot`, for the UAVs under
    /// control), and per group the sum and count of the present members'
    /// positions: `([in formation, all], [in formation, all])`.
    fn assign_groups(
        &self,
        gids: &[GroupId],
        scratch: &mut TickScratch,
    ) -> ([Vec<Vec2>; 2], [Vec<usize>; 2]) {
        let ng = gids.len();
        let mut f_sum = vec![Vec2::zeros(); ng];
        let mut f_n = vec![0usize; ng];
        let mut all_sum = vec![Vec2::zeros(); ng];
        let mut all_n = vec![0usize; ng];
        let TickScratch { pos, uix, slot, .. } = scratch;
        slot.clear();
        slot.resize(pos.len(), None);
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
        ([f_sum, all_sum], [f_n, all_n])
    }

    /// Whether this tick's inter-UAV terms come from the neighbour grid's
    /// pair pass (the fast way, with repulsion on).
    fn grid_pairs(&self) -> bool {
        self.method == TickMethod::VirtualCore && self.params.uav_repulsion
    }

    /// The constants of the neighbour grid's pair pass (the fast way's
    /// inter-UAV terms), or None when the tick has none.
    fn pair_law(&self, law: &BrakeLaw) -> Option<PairLaw> {
        self.grid_pairs().then_some(PairLaw {
            min_separation_m: self.params.min_separation_m,
            pair_reach_m: law.pair_reach_m,
            rho0_m: self.params.rho0_uav_m,
            eta: self.params.eta_uav,
            v_cmd_max: law.v_cmd_max,
            a_mps2: law.a_brake,
            react_s: law.react_s,
        })
    }

    /// Stage 4: every controlled UAV's four force terms and its brakes, as
    /// a setpoint without its velocity yet (a UAV without a usable position
    /// holds where it was last seen), and what stage 5 needs in
    /// `scratch.parts[0]`. A large swarm's states are done in two halves on
    /// two threads (each UAV's terms from its own inputs only), then put
    /// one after the other; each group's obstacle sum is then added in
    /// state order, as in one pass.
    fn forces(
        &mut self,
        states: &[UavState],
        scratch: &mut TickScratch,
        groups: &TickGroups,
        law: &BrakeLaw,
    ) -> Vec<Setpoint> {
        let formation_pos = self.formation_positions(scratch, groups);
        let group_refs: Vec<Option<&Group>> = groups.gids.iter().map(|g| self.groups.get(g)).collect();
        let TickScratch { pos, uix, slot, parts, cluster_sums: sums, cluster_starts: starts, cmd, .. } =
            scratch;
        let input = ForcesInput {
            swarm: self,
            states,
            pos,
            uix,
            slot,
            groups: &group_refs,
            formation_pos: &formation_pos,
            law,
            cmd,
        };
        let [first, second] = parts;
        let n = states.len();
        if threads::two_threads(n, None) {
            let m = n / 2;
            threads::join(|| input.run(0..m, first), || input.run(m..n, second));
            first.append(second);
        } else {
            input.run(0..n, first);
        }
        // Each cluster's obstacle sum, in state order (group k's clusters
        // at `starts[k]..` of one flat list).
        starts.clear();
        let mut total = 0;
        for g in &group_refs {
            starts.push(total);
            total += g.map_or(0, |g| g.clusters.len());
        }
        sums.clear();
        sums.resize(total, Vec2::zeros());
        for w in &first.pending {
            let c = self.uavs.uavs[w.uav as usize].cluster;
            if let (Some(k), Some(c)) = (slot[w.state], c) {
                let (lo, hi) = (starts[k], starts.get(k + 1).copied().unwrap_or(total));
                if (c as usize) < hi - lo {
                    sums[lo + c as usize] += first.out[w.out].forces.obstacle;
                }
            }
        }
        for (k, gid) in groups.gids.iter().enumerate() {
            if let Some(g) = self.groups.get_mut(gid) {
                for (j, c) in g.clusters.iter_mut().enumerate() {
                    c.obstacle_sum = sums[starts[k] + j];
                }
            }
        }
        std::mem::take(&mut first.out)
    }

    /// Per group, the positions of its present members in formation: the
    /// paper's pairwise springs need them (empty for the other methods).
    fn formation_positions(&self, scratch: &TickScratch, groups: &TickGroups) -> Vec<Vec<Vec2>> {
        let mut formation_pos: Vec<Vec<Vec2>> = vec![Vec::new(); groups.gids.len()];
        if self.method == TickMethod::Paper {
            for (k, fp) in formation_pos.iter_mut().enumerate() {
                for &i in groups.members(&scratch.members, k) {
                    if self.uavs.uavs[scratch.uix[i] as usize].in_formation {
                        if let Some(p) = scratch.pos[i] {
                            fp.push(p);
                        }
                    }
                }
            }
        }
        formation_pos
    }

    /// Stage 5: each pending UAV's velocity (the output law, then its
    /// brakes) and its position setpoint a lead ahead. The velocities of a
    /// large swarm are computed on two threads (each UAV's from its own
    /// inputs only, see `threads`), then recorded in order.
    fn velocities(&mut self, states: &[UavState], scratch: &mut TickScratch, out: &mut [Setpoint], dt: f64) {
        let TickScratch { parts: [ForcesPart { pending, brakes, .. }, _], vels, ordering, .. } = scratch;
        vels.clear();
        vels.resize(pending.len(), Vec2::zeros());
        let (p, uavs, grid) = (&self.params, &self.uavs, &self.grid);
        let v_max = if p.v_max_mps.is_finite() { p.v_max_mps.max(0.0) } else { 0.0 };
        threads::halves(vels, ordering, |start, chunk, (keyed, ordered)| {
            for (w, v) in pending[start..].iter().zip(chunk.iter_mut()) {
                let uav = &uavs.uavs[w.uav as usize];
                let v_prev = uav.cmd_vel.unwrap_or_else(|| apf::finite_or_zero(states[w.state].vel.xy()));
                let v_out = output_velocity(p, w.force, v_prev, w.q, w.goal, dt);
                let soft = match w.soft {
                    PairBrakes::Grid(slot) => {
                        grid.ordered_brakes(slot, keyed, ordered);
                        &ordered[..]
                    }
                    PairBrakes::Tick(a, b) => &brakes[a..b],
                };
                *v = brake(v_out, &brakes[w.hard.0..w.hard.1], soft, v_max);
            }
        });
        let lead = self.params.lead_s.max(0.0);
        for (w, v) in pending.iter().zip(vels.iter()) {
            self.uavs.uavs[w.uav as usize].cmd_vel = Some(*v);
            let sp = w.q + v * lead;
            let o = &mut out[w.out];
            o.pos.x = sp.x;
            o.pos.y = sp.y;
            o.vel = Vec3::new(v.x, v.y, 0.0);
        }
    }
}

impl ForcesInput<'_> {
    /// Stage 4 for the states of `range`, into `part` (emptied first).
    fn run(&self, range: std::ops::Range<usize>, part: &mut ForcesPart) {
        let Self { swarm, states, pos, uix, slot, law, .. } = *self;
        let p = &swarm.params;
        // The paper's way evaluates eq. 19 (a norm) for every pair; ours
        // rejects far pairs on the squared distance first (same result).
        let cheap_reject = swarm.method != TickMethod::Paper;
        part.clear();
        let ForcesPart { out, pending, brakes, hits, pair_brakes } = part;
        for i in range {
            let s = &states[i];
            let Some(k) = slot[i] else { continue };
            let Some(g) = self.groups[k] else { continue };
            let u = &swarm.uavs.uavs[uix[i] as usize];
            // Another site flies it: a member of the core, not ours to steer.
            if u.remote {
                continue;
            }
            let alt = g.cruise_alt_m;
            let Some(q) = pos[i] else {
                // No usable position: hold where it was last seen.
                let last = u.last_pos.unwrap_or_else(Vec2::zeros);
                out.push(Setpoint {
                    id: s.id,
                    pos: Vec3::new(last.x, last.y, -alt),
                    vel: Vec3::zeros(),
                    forces: Forces::default(),
                });
                continue;
            };
            let (goal, backtracking) = match u.backtrack.map(|b| (b, &u.trail)) {
                Some((b, trail)) => (trail.get(b.aim_index).copied().unwrap_or(q), true),
                None => (g.aim(q), false),
            };
            let cluster = u.cluster.and_then(|c| g.clusters.get(c as usize));
            let mut f =
                Forces { attraction: goal_term(p, cluster, q, goal, backtracking), ..Forces::default() };
            hits.clear();
            let b0 = brakes.len();
            pair_brakes.clear();
            f.obstacle = obstacle_term(&swarm.world, p, law, g, q, backtracking, hits, brakes);
            let n_hard = brakes.len() - b0;
            // The grid's pair brakes stay in the grid (see `Pending`).
            let mut soft = None;
            if swarm.grid_pairs() {
                // The neighbour grid's pair pass (the same terms as
                // `all_pairs_term`, see `NeighbourGrid::pair_pass`).
                let (acc, slot) = swarm.grid.pair_terms(i);
                f.uav = apf::cap_norm(acc, apf::MAX_FORCE);
                soft = Some(PairBrakes::Grid(slot));
            } else if p.uav_repulsion {
                f.uav = all_pairs_term(p, law, states, self.cmd, pos, i, q, cheap_reject, pair_brakes);
            }
            if p.core_attraction && !backtracking && g.n_formation > 0 {
                f.core = match (swarm.method, cluster) {
                    (TickMethod::Paper, _) => apf::pairwise_attraction(q, &self.formation_pos[k], p.xi_core),
                    (_, Some(c)) if c.n_formation > 0 => core_term(p, q, c),
                    _ => Vec2::zeros(),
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
    }
}

/// Each of group `g`'s clusters' core, formation count and spread, from
/// its `present` members (state indices): a cluster's core is the centroid
/// of its members in formation (of all present when none is), as the
/// group's is. A group of one cluster is that cluster (the same values, to
/// the bit).
fn cluster_cores(
    g: &mut Group,
    present: &[usize],
    pos: &[Option<Vec2>],
    uix: &[u32],
    uavs: &UavTable,
    p: &ControllerParams,
) {
    if let [c] = g.clusters.as_mut_slice() {
        c.core = g.core;
        c.n_formation = g.n_formation;
        c.spread_m = g.spread_m;
        return;
    }
    let nc = g.clusters.len();
    let (mut f_sum, mut f_n) = (vec![Vec2::zeros(); nc], vec![0usize; nc]);
    let (mut all_sum, mut all_n) = (vec![Vec2::zeros(); nc], vec![0usize; nc]);
    for &i in present {
        let u = &uavs.uavs[uix[i] as usize];
        let (Some(q), Some(c)) = (pos[i], u.cluster.map(|c| c as usize).filter(|c| *c < nc)) else {
            continue;
        };
        all_sum[c] += q;
        all_n[c] += 1;
        if u.in_formation {
            f_sum[c] += q;
            f_n[c] += 1;
        }
    }
    for (k, c) in g.clusters.iter_mut().enumerate() {
        let (sum, n) = if f_n[k] > 0 { (f_sum[k], f_n[k]) } else { (all_sum[k], all_n[k]) };
        if n > 0 {
            c.core = sum / n as f64;
        }
        c.n_formation = n;
        c.spread_m = p.formation_spread_m(all_n[k]);
    }
}

/// Whether group `g`'s clusters need [`Swarm::regroup_clusters`] this
/// tick: a lone member that might rejoin, or a member two formation
/// reaches from its cluster's core (a pass of squared distances, no
/// allocation: most ticks of most groups have neither).
fn wants_regroup(
    g: &Group,
    present: &[usize],
    pos: &[Option<Vec2>],
    uix: &[u32],
    uavs: &UavTable,
    p: &ControllerParams,
) -> bool {
    if g.clusters.len() > 1 && g.clusters.iter().any(|c| c.members.len() == 1 && c.backtrack.is_none()) {
        return true;
    }
    present.iter().any(|&i| {
        let Some(q) = pos[i] else { return false };
        let u = &uavs.uavs[uix[i] as usize];
        let Some(c) = u.cluster.and_then(|k| g.clusters.get(k as usize)) else { return false };
        let far = 2.0 * (p.formation_radius_m + c.spread_m);
        c.members.len() > 1 && c.backtrack.is_none() && (q - c.core).norm_squared() > far * far
    })
}

/// The goal attraction (eq. 28: (mu_p + mu_t) scaled, or plain toward the
/// trail while backtracking), with the stall's tangential nudge: the
/// disturbance is the UAV's cluster's.
fn goal_term(p: &ControllerParams, c: Option<&Cluster>, q: Vec2, goal: Vec2, backtracking: bool) -> Vec2 {
    let stall = c.map(|c| &c.stall);
    let mu_t = stall.map_or(0.0, |s| s.mu_t);
    let mu = if backtracking { 1.0 } else { p.mu_p + if p.disturbance { mu_t } else { 0.0 } };
    let mut attraction = apf::goal_attraction(q, goal, p.xi_goal, mu, p.goal_saturation_m);
    if let Some(s) =
        stall.filter(|s| !backtracking && p.disturbance && s.since.is_some() && p.nudge_fraction > 0.0)
    {
        let a = attraction;
        attraction += Vec2::new(-a.y, a.x) * (s.nudge_sign * p.nudge_fraction);
    }
    attraction
}

/// The pull of a UAV at `q` to its cluster's core (eq. 12-13): the
/// paper's spring `n xi` for a cluster without spread, and beyond the
/// spread of a larger one, counting at most [`PAPER_GROUP_MAX`] members.
fn core_term(p: &ControllerParams, q: Vec2, c: &Cluster) -> Vec2 {
    if !(c.spread_m > 0.0) {
        return apf::core_attraction(q, c.core, c.n_formation, p.xi_core);
    }
    let n = c.n_formation.min(PAPER_GROUP_MAX);
    let f = apf::core_attraction_beyond(q, c.core, n, p.xi_core, c.spread_m);
    apf::cap_norm(f, p.xi_goal * p.goal_saturation_m)
}

/// The obstacle repulsion on a UAV at `q` (capped), and its obstacle
/// brakes appended to `brakes`. Fills are skipped while backtracking.
#[allow(clippy::too_many_arguments)]
fn obstacle_term(
    world: &World,
    p: &ControllerParams,
    law: &BrakeLaw,
    g: &Group,
    q: Vec2,
    backtracking: bool,
    hits: &mut Vec<ObstacleHit>,
    brakes: &mut Vec<(Vec2, f64)>,
) -> Vec2 {
    let mut obstacle = Vec2::zeros();
    world.obstacles_near(q, g.cruise_alt_m, p.rho0_obstacle_m, hits);
    for h in hits.iter() {
        if backtracking && h.is_virtual {
            // Fills are not physical: backing along a trail recorded
            // before them must not be blocked by them.
            continue;
        }
        let gap = h.distance_m - p.min_clearance_m;
        // A fill is not physical: a UAV it was placed over (another
        // cluster's, flying on) is pushed out by its field, not held by a
        // brake that cannot be met (several fills around it would each ask
        // it to leave toward the others, and it stood still).
        if gap < law.obstacle_reach_m && !(h.is_virtual && gap < 0.0) {
            let mut face = |d: f64, away: Vec2| {
                let bound = stopping_speed(d - p.min_clearance_m, law.a_brake, law.react_s);
                if bound < law.v_cmd_max {
                    brakes.push((-away, bound));
                }
            };
            // In a concave obstacle's notch, each wall in reach (the
            // nearest point alone let a UAV sliding along one wall run
            // into the next: 0.05 m into the concave trap's inner corner).
            if !world.concave_faces(h.id, q, law.obstacle_reach_m + p.min_clearance_m, &mut face) {
                face(h.distance_m, h.away);
            }
        }
        obstacle += apf::obstacle_repulsion(
            q,
            h,
            g.target,
            p.eta_obstacle,
            p.rho0_obstacle_m,
            p.sigma,
            p.goal_factor_m,
        );
    }
    apf::cap_norm(obstacle, apf::MAX_FORCE)
}

/// The all-pairs way's inter-UAV repulsion on state `i` at `q` (capped),
/// and its pair brakes in `pair_brakes` (unsorted): the reference the
/// neighbour grid is tested against, and the paper's way.
#[allow(clippy::too_many_arguments)]
fn all_pairs_term(
    p: &ControllerParams,
    law: &BrakeLaw,
    states: &[UavState],
    cmd: &[Vec2],
    pos: &[Option<Vec2>],
    i: usize,
    q: Vec2,
    cheap_reject: bool,
    pair_brakes: &mut Vec<(usize, Vec2, f64)>,
) -> Vec2 {
    let mut acc = Vec2::zeros();
    for j in 0..states.len() {
        if j == i {
            continue;
        }
        let Some(qj) = pos[j] else { continue };
        let d2 = (qj - q).norm_squared();
        if cheap_reject && !(d2 < law.reach_sq) {
            continue; // cheap reject before any sqrt
        }
        let d = d2.sqrt();
        if d > 1e-9 && d - p.min_separation_m < law.pair_reach_m {
            // Velocity-obstacle style limit on the closing speed, from both
            // UAVs' actual velocities.
            let e = (qj - q) / d;
            let vj = apf::finite_or_zero(states[j].vel.xy());
            let cj = cmd.get(j).copied().unwrap_or(vj);
            let gap = d - p.min_separation_m;
            // The neighbour's speed away: the lesser of what it flies and
            // what it was told (the grid's law, `pairs::bound_floored`).
            let w = vj.dot(&e).min(cj.dot(&e));
            let bound = if w > 0.0 {
                stopping_speed(gap + w * w / (2.0 * law.a_brake), law.a_brake, law.react_s)
            } else {
                w + stopping_speed(gap, law.a_brake, law.react_s)
            };
            if bound < law.v_cmd_max {
                // (a bound above the speed cap cannot bind)
                pair_brakes.push((j, e, bound));
            }
        }
        if !(d < p.rho0_uav_m) {
            continue;
        }
        acc += apf::uav_repulsion_at(q, qj, d, d2, states[i].id, states[j].id, p.eta_uav, p.rho0_uav_m);
    }
    apf::cap_norm(acc, apf::MAX_FORCE)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::swarm::GroupSpec;

    fn st(id: u32, x: f64, y: f64) -> UavState {
        UavState { id, pos: Vec3::new(x, y, -15.0), vel: Vec3::zeros() }
    }

    fn swarm() -> Swarm {
        let mut s = Swarm::new(ControllerParams::default(), World::new(vec![]));
        let spec = GroupSpec { members: vec![1, 2], target: Vec2::new(100.0, 0.0), cruise_alt_m: 15.0 };
        s.add_group(spec).unwrap_or_else(|e| panic!("{e}"));
        s
    }

    #[test]
    fn the_clock_steps_by_the_time_since_the_last_tick_at_most_a_second() {
        let mut s = swarm();
        assert_eq!(s.advance_clock(5.0), (5.0, 0.1));
        assert_eq!(s.advance_clock(5.25), (5.25, 0.25));
        assert_eq!(s.advance_clock(9.0), (9.0, 1.0));
        assert_eq!(s.advance_clock(8.0), (8.0, 1e-3));
        assert_eq!(s.advance_clock(f64::NAN), (8.0, 1e-3));
    }

    #[test]
    fn a_uav_without_a_position_holds_where_it_was_last_seen() {
        let mut s = swarm();
        let out = s.tick(&[st(1, 0.0, 0.0), st(2, 0.0, 30.0), st(3, 50.0, 50.0)], 0.0);
        // UAV 3 is registered but in no group: no setpoint.
        assert_eq!(out.iter().map(|o| o.id).collect::<Vec<_>>(), vec![1, 2]);
        assert!(out[0].vel.x > 0.0, "toward the target: {:?}", out[0].vel);
        let out = s.tick(&[st(1, f64::NAN, 0.0), st(2, 0.0, 30.0)], 0.1);
        assert_eq!(out[0].pos, Vec3::new(0.0, 0.0, -15.0));
        assert_eq!((out[0].vel, out[0].forces), (Vec3::zeros(), Forces::default()));
        assert!(out[1].vel.x > 0.0);
    }

    #[test]
    fn the_neighbour_reach_covers_repulsion_and_the_pair_brake() {
        let p = ControllerParams::default();
        let law = BrakeLaw::new(&p, 0.1);
        assert!((law.react_s - (p.response_lag_s + 0.1 + p.lead_s)).abs() < 1e-12);
        assert!(law.uav_reach_m >= p.rho0_uav_m && law.uav_reach_m >= p.min_separation_m + law.pair_reach_m);
        // The stopping distance from 2 x 1.1 v_max is the pair's reach.
        let c = 2.0 * 1.1 * p.v_max_mps;
        assert!((stopping_speed(law.pair_reach_m, law.a_brake, law.react_s) - c).abs() < 1e-9);
        let off = BrakeLaw::new(&ControllerParams { uav_repulsion: false, ..p.clone() }, 0.1);
        assert_eq!(off.uav_reach_m, p.rho0_uav_m);
    }
}
