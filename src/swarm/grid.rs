//! The uniform neighbour grid and its pair pass: the inter-UAV repulsion
//! (docs/MODEL.md, "Repulsion between UAVs (eq. 17-20)") and the pair brakes
//! ("Step constraints and output"), each pair evaluated once for both of
//! its UAVs. Apart because it is the tick's one O(N) data structure, with
//! its own invariants (cell order, cuts) that the all-pairs reference in
//! `tick` is tested against.

use super::pairs::{PairBatch, PairLaw, PairSums, Slots};
use super::threads;
use super::{ControllerParams, UavState};
use crate::apf;
use crate::frame::Vec2;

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

/// The share of the slots whose pairs the pair pass gives the other
/// thread when it splits: more than half, because this thread does the
/// tick's group logic beside it (`pair_pass`'s `beside`). Only the time
/// depends on it, never a bit. Set from the moving swarm of the tick bench
/// (10 000 UAVs in groups of ten), where the group logic costs about a
/// quarter of one thread's pairs: at 0.6 both threads finished together.
const BESIDE_SHARE: f64 = 0.6;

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
pub(super) struct NeighbourGrid {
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
    /// Per slot: the UAV's last commanded velocity (its measured one when
    /// it has none), for the pair brake.
    cmd: Vec<Vec2>,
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
    /// `pair_pass` scratch: `(owner slot, neighbour, e, bound)` as found,
    /// by the thread of the first slots (`found_left`) and the other.
    found: Vec<(u32, u32, Vec2, f64)>,
    /// The pair brakes each of the two threads found, grouped by owner
    /// slot (one thread: all in `brakes`).
    brakes_left: BrakeIndex,
    brakes: BrakeIndex,
    /// `pair_pass` scratch: the pairs taken, between scan and arithmetic;
    /// the same, the brakes found and the forces on the slots before the
    /// split for the thread of the first slots (see `pair_pass`).
    /// (Options, so that taking them out for a tick allocates nothing.)
    batch: Option<PairBatch>,
    batch_left: Option<PairBatch>,
    found_left: Vec<(u32, u32, Vec2, f64)>,
    below: Vec<(u32, Vec2)>,
    /// [`threads::SPLIT_MIN`] unless a test says otherwise.
    split_min: Option<usize>,
}

impl NeighbourGrid {
    /// A position in cell units, `p / cell_m`: its cell is the floor.
    fn quotient(&self, p: Vec2) -> Vec2 {
        Vec2::new(p.x / self.cell_m, p.y / self.cell_m)
    }

    pub(super) fn build(&mut self, pos: &[Option<Vec2>], cell_m: f64) {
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
    /// neighbour `j` at distance `d` binds only if its bound (at least `v_j
    /// . e + stopping_speed(d - min_sep)` when `v_j . e <= 0`, at least
    /// `stopping_speed(d - min_sep)` otherwise) is below `v_cmd_max`, and
    /// `v_j . e >= -|v_j|`:
    /// with `c = v_cmd_max + |v_j|` (widened by a rounding margin) it cannot
    /// bind once the gap reaches `c react + c^2 / (2 a)`, where
    /// `stopping_speed` reaches `c`. Repulsion acts only below rho_0. So a
    /// neighbour beyond both is skipped on its squared distance, with the
    /// same result as evaluating it.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn set_cuts(
        &mut self,
        states: &[UavState],
        cmds: &[Vec2],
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
        self.cmd.clear();
        self.brake_sq.clear();
        self.cut_sq.clear();
        let mut max_cut_sq = 0.0f64;
        for &j in &self.order {
            let vj = apf::finite_or_zero(states[j as usize].vel.xy());
            let cj = apf::finite_or_zero(cmds.get(j as usize).copied().unwrap_or(vj));
            let c = (v_cmd_max + vj.norm().max(cj.norm())) * (1.0 + 1e-9) + 1e-9 * (1.0 + a * r);
            let gap = (c * r + c * c / (2.0 * a)) * (1.0 + 1e-9) + 1e-9;
            let rb = p.min_separation_m + gap;
            let brake_sq =
                if rb.is_finite() && rb > 0.0 { rb * rb * (1.0 + 1e-9) + 1e-9 } else { f64::INFINITY };
            let m = rho0_sq.max(brake_sq);
            // (NaN reach: nothing passes, as in the unfiltered test.)
            let cut = if m < reach_sq { m } else { reach_sq };
            self.vel.push(vj);
            self.cmd.push(cj);
            self.brake_sq.push(brake_sq);
            self.cut_sq.push(cut);
            // (NaN cuts leave it: they let nothing pass.)
            max_cut_sq = max_cut_sq.max(cut);
        }
        self.max_cut_sq = max_cut_sq;
    }

    /// What the pair pass found for the UAV of state index `i` (which has
    /// a position): the repulsion on it, and its slot, whose pair brakes
    /// [`Self::ordered_brakes`] gives.
    #[inline]
    pub(super) fn pair_terms(&self, i: usize) -> (Vec2, usize) {
        let k = self.slot_of[i] as usize;
        (self.acc[k], k)
    }

    /// The pair brakes `(e, bound)` of slot `k` in ascending neighbour
    /// state index (the all-pairs order; each neighbour is there once, so
    /// the order the threads found them in does not matter), into `out`
    /// (`keyed` is scratch).
    #[inline]
    pub(super) fn ordered_brakes(
        &self,
        k: usize,
        keyed: &mut Vec<(u32, Vec2, f64)>,
        out: &mut Vec<(Vec2, f64)>,
    ) {
        keyed.clear();
        keyed.extend_from_slice(self.brakes_left.of(k));
        keyed.extend_from_slice(self.brakes.of(k));
        keyed.sort_unstable_by_key(|b| b.0);
        out.clear();
        out.extend(keyed.iter().map(|&(_, e, bound)| (e, bound)));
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
    ///
    /// A swarm of [`threads::SPLIT_MIN`] or more splits the pass over two threads
    /// at the start `m` of a row of cells, without changing any sum: one
    /// thread takes the pairs within `[0, m)`; the other the pairs across
    /// `m` (only the row before it can reach past it), then those within
    /// `[m, n)`. A slot from `m` on thus sums the slots before `m` first,
    /// in order, as in one pass; what the pairs across `m` add to a slot
    /// before it is kept in order and added once the first thread is done,
    /// after its own partners before `m`, again as in one pass.
    ///
    /// `beside` is the caller's own work that needs none of this (the
    /// tick's group logic): it runs on this thread, before this thread's
    /// share of the pairs, so that the other thread's share is that much
    /// larger (see [`BESIDE_SHARE`]).
    pub(super) fn pair_pass(&mut self, states: &[UavState], law: &PairLaw, beside: impl FnOnce()) {
        let n = self.pts.len();
        let w = self.query_reach_m() / self.cell_m;
        let mut acc = std::mem::take(&mut self.acc);
        acc.clear();
        acc.resize(n, Vec2::zeros());
        let mut found = std::mem::take(&mut self.found);
        let mut found_left = std::mem::take(&mut self.found_left);
        let mut below = std::mem::take(&mut self.below);
        let mut batch = self.batch.take().unwrap_or_default();
        let mut batch_left = self.batch_left.take().unwrap_or_default();
        let mut brakes = std::mem::take(&mut self.brakes);
        let mut brakes_left = std::mem::take(&mut self.brakes_left);
        found.clear();
        found_left.clear();
        below.clear();
        match self.split(n) {
            Some((m, cross)) => {
                let (acc_left, acc_right) = acc.split_at_mut(m);
                let this = &*self;
                threads::join(
                    || {
                        let mut sums = PairSums {
                            acc: acc_left,
                            offset: 0,
                            below: &mut Vec::new(),
                            found: &mut found_left,
                        };
                        this.scan(0..m, 0..m, w, law, states, &mut batch_left, &mut sums);
                        brakes_left.fill(0..m, &found_left);
                    },
                    || {
                        beside();
                        let mut sums =
                            PairSums { acc: acc_right, offset: m, below: &mut below, found: &mut found };
                        this.scan(cross..m, m..n, w, law, states, &mut batch, &mut sums);
                        this.scan(m..n, m..n, w, law, states, &mut batch, &mut sums);
                        // Owners from `cross` on: the pairs across `m` brake
                        // slots of the row before it too.
                        brakes.fill(cross..n, &found);
                    },
                );
                for &(k, f) in &below {
                    acc[k as usize] += f;
                }
            }
            None => {
                beside();
                let mut sums = PairSums { acc: &mut acc, offset: 0, below: &mut below, found: &mut found };
                self.scan(0..n, 0..n, w, law, states, &mut batch, &mut sums);
                brakes.fill(0..n, &found);
                brakes_left.fill(0..0, &[]);
            }
        }
        self.batch = Some(batch);
        self.batch_left = Some(batch_left);
        self.brakes = brakes;
        self.brakes_left = brakes_left;
        self.below = below;
        self.acc = acc;
        self.found = found;
        self.found_left = found_left;
    }

    /// Where the pair pass of `n` slots splits (see `pair_pass`): the first
    /// slot `m` of the row of cells that holds slot `n * BESIDE_SHARE`, and
    /// the first of the row before it; None for one thread.
    fn split(&self, n: usize) -> Option<(usize, usize)> {
        if !threads::two_threads(n, self.split_min) {
            return None;
        }
        let at = ((n as f64 * BESIDE_SHARE) as usize).min(n - 1);
        let (x, _) = self.cells[self.order[at] as usize]?;
        let m = self.row_start(x);
        (m > 0).then(|| (m, self.row_start(x.saturating_sub(1))))
    }

    /// The first slot of the cells of column `x` or beyond.
    fn row_start(&self, x: i64) -> usize {
        if self.dense {
            let row = (x.clamp(self.x0, self.x0 + self.nx as i64) - self.x0) as usize;
            self.start[row * self.ny] as usize
        } else {
            self.keys.partition_point(|k| k.0 < x)
        }
    }

    /// The pairs `(a, b)`, `a` in `outer`, `b > a` in `inner`, of the cells
    /// around `a` (in ascending `a`, then `b`), through `batch` into
    /// `sums`.
    #[allow(clippy::too_many_arguments)]
    fn scan(
        &self,
        outer: std::ops::Range<usize>,
        inner: std::ops::Range<usize>,
        w: f64,
        law: &PairLaw,
        states: &[UavState],
        batch: &mut PairBatch,
        sums: &mut PairSums,
    ) {
        let n = self.pts.len();
        let (pts, order, vel, cmd) = (&self.pts[..n], &self.order[..n], &self.vel[..n], &self.cmd[..n]);
        let (cut_sq, brake_sq) = (&self.cut_sq[..n], &self.brake_sq[..n]);
        let slots = Slots { order, pts };
        for a in outer {
            let (runs, nr) = self.runs(a, w);
            let (qa, cut_a, brake_a, va, ca) = (pts[a], cut_sq[a], brake_sq[a], vel[a], cmd[a]);
            for &(lo, hi) in &runs[..nr] {
                for b in lo.max(a + 1).max(inner.start)..hi.min(inner.end).min(n) {
                    let dq = pts[b] - qa;
                    let d2 = dq.norm_squared();
                    // Does a take b, does b take a; within whose brake cut?
                    let take = (d2 < cut_sq[b]) as u8
                        | ((d2 < cut_a) as u8) << 1
                        | ((d2 < brake_sq[b]) as u8) << 2
                        | ((d2 < brake_a) as u8) << 3;
                    if batch.push(a, b, take & (take << 2 | 3), dq, d2, [va, ca], [vel[b], cmd[b]]) {
                        batch.flush(law, states, &slots, sums);
                    }
                }
            }
        }
        batch.flush(law, states, &slots, sums);
    }
}

/// The pair brakes one thread of the pair pass found, grouped by owner
/// slot: those of slot `k` of `slots` are
/// `by_owner[start[k - slots.start]..start[k - slots.start + 1]]`, as
/// `(neighbour state index, e, bound)`.
#[derive(Debug, Clone, Default)]
struct BrakeIndex {
    slots: std::ops::Range<usize>,
    start: Vec<u32>,
    cursor: Vec<u32>,
    /// As long as the most brakes of a tick yet (never refilled).
    by_owner: Vec<(u32, Vec2, f64)>,
}

impl BrakeIndex {
    /// Groups `found` (owners in `slots`, in any order) by owner: a
    /// counting sort (owners come nearly in slot order: the writes stay
    /// close together). Each owner's few brakes are put in the all-pairs
    /// order where they are used (`ordered_brakes`, on the tick's
    /// threads).
    fn fill(&mut self, slots: std::ops::Range<usize>, found: &[(u32, u32, Vec2, f64)]) {
        let (base, len) = (slots.start, slots.len());
        self.slots = slots;
        let count = &mut self.start;
        count.clear();
        count.resize(len + 1, 0);
        for f in found {
            count[f.0 as usize - base + 1] += 1;
        }
        for k in 0..len {
            count[k + 1] += count[k];
        }
        if self.by_owner.len() < found.len() {
            self.by_owner.resize(found.len(), (0, Vec2::zeros(), 0.0));
        }
        self.cursor.clear();
        self.cursor.extend_from_slice(&count[..len]);
        for &(k, j, e, bound) in found {
            let c = &mut self.cursor[k as usize - base];
            self.by_owner[*c as usize] = (j, e, bound);
            *c += 1;
        }
    }

    /// Slot `k`'s brakes (none when `k` is not one of this index's slots).
    #[inline]
    fn of(&self, k: usize) -> &[(u32, Vec2, f64)] {
        if !self.slots.contains(&k) {
            return &[];
        }
        let k = k - self.slots.start;
        &self.by_owner[self.start[k] as usize..self.start[k + 1] as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Vec3;
    use crate::swarm::motion::stopping_speed;

    fn lcg(s: &mut u64) -> f64 {
        *s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (*s >> 11) as f64 / (1u64 << 53) as f64
    }

    /// `n` UAVs over a 40 m square at up to 4 m/s, and with `outlier` one
    /// more 100 km away (which makes the grid sparse).
    fn scene(n: u32, seed: u64, outlier: bool) -> Vec<UavState> {
        let mut s = seed;
        let mut out: Vec<UavState> = (1..=n)
            .map(|id| UavState {
                id,
                pos: Vec3::new(40.0 * lcg(&mut s), 40.0 * lcg(&mut s), -15.0),
                vel: Vec3::new(8.0 * lcg(&mut s) - 4.0, 8.0 * lcg(&mut s) - 4.0, 0.0),
            })
            .collect();
        if outlier {
            out.push(UavState { id: n + 1, pos: Vec3::new(1e5, -1e5, -15.0), vel: Vec3::zeros() });
        }
        out
    }

    /// The pair terms of UAV `i` summed over every other UAV in index
    /// order: its repulsion and its pair brakes.
    fn all_pairs(states: &[UavState], i: usize, law: &PairLaw) -> (Vec2, Vec<(Vec2, f64)>) {
        let (mut acc, mut brakes) = (Vec2::zeros(), Vec::new());
        let qi = states[i].pos.xy();
        for (j, sj) in states.iter().enumerate().filter(|(j, _)| *j != i) {
            let qj = sj.pos.xy();
            let d2 = (qj - qi).norm_squared();
            let d = d2.sqrt();
            if d > 1e-9 && d - law.min_separation_m < law.pair_reach_m {
                let e = (qj - qi) / d;
                let gap = d - law.min_separation_m;
                let bound =
                    law.pair_bound(sj.vel.xy().dot(&e), gap, stopping_speed(gap, law.a_mps2, law.react_s));
                if bound < law.v_cmd_max {
                    brakes.push((e, bound));
                }
            }
            if d < law.rho0_m {
                acc += apf::uav_repulsion_at(qi, qj, d, d2, states[i].id, states[j].id, law.eta, law.rho0_m);
            }
        }
        (acc, brakes)
    }

    /// The pair law of `p` with a reaction time of `react` s, and the
    /// grid's reach for it.
    fn law_and_reach(p: &ControllerParams, react: f64) -> (PairLaw, f64) {
        let (v_fly, a) = (1.1 * p.v_max_mps, p.a_max_mps2);
        let law = PairLaw {
            min_separation_m: p.min_separation_m,
            pair_reach_m: 2.0 * v_fly * react + (2.0 * v_fly).powi(2) / (2.0 * a),
            rho0_m: p.rho0_uav_m,
            eta: p.eta_uav,
            v_cmd_max: p.v_max_mps,
            a_mps2: a,
            react_s: react,
        };
        (law, p.rho0_uav_m.max(p.min_separation_m + law.pair_reach_m))
    }

    #[test]
    fn pair_pass_equals_the_all_pairs_reference_dense_and_sparse() {
        let p = ControllerParams::default();
        let (law, reach) = law_and_reach(&p, 0.7);
        for (seed, outlier) in [(1, false), (2, true), (3, false)] {
            let states = scene(60, seed, outlier);
            let pos: Vec<Option<Vec2>> = states.iter().map(|s| Some(s.pos.xy())).collect();
            let mut g = NeighbourGrid::default();
            g.build(&pos, reach);
            assert_eq!(g.dense, !outlier);
            g.set_cuts(&states, &[], &p, reach * reach, law.v_cmd_max, law.a_mps2, law.react_s);
            g.pair_pass(&states, &law, || ());
            let mut n_brakes = 0;
            for i in 0..states.len() {
                let (acc, k) = g.pair_terms(i);
                let (want, brakes) = all_pairs(&states, i, &law);
                assert!((acc - want).norm() <= 1e-9 * (1.0 + want.norm()), "UAV {i}: {acc:?} vs {want:?}");
                let mut got = Vec::new();
                g.ordered_brakes(k, &mut Vec::new(), &mut got);
                assert_eq!(got.len(), brakes.len(), "UAV {i}'s pair brakes");
                for ((e, b), (we, wb)) in got.iter().zip(&brakes) {
                    assert!((e - we).norm() < 1e-12 && (b - wb).abs() < 1e-9, "UAV {i}");
                }
                n_brakes += got.len();
            }
            assert!(n_brakes > 0, "the scene must exercise the brakes");
        }
    }

    /// Every slot's repulsion and pair brakes, as bits.
    fn pair_bits(g: &NeighbourGrid, n: usize) -> Vec<u64> {
        let mut out = Vec::new();
        for i in 0..n {
            let (acc, k) = g.pair_terms(i);
            let mut brakes = Vec::new();
            g.ordered_brakes(k, &mut Vec::new(), &mut brakes);
            out.extend([acc.x.to_bits(), acc.y.to_bits(), brakes.len() as u64]);
            for (e, b) in brakes {
                out.extend([e.x.to_bits(), e.y.to_bits(), b.to_bits()]);
            }
        }
        out
    }

    #[test]
    fn the_pair_pass_split_over_two_threads_gives_the_same_bits() {
        let p = ControllerParams::default();
        let (law, reach) = law_and_reach(&p, 0.5);
        // 1500 UAVs over 300 m (several rows of cells, thousands of pairs
        // across the split), with one far outlier for the sparse grid, and
        // two coincident UAVs.
        for outlier in [false, true] {
            let mut s = 5u64;
            let mut states: Vec<UavState> = (1..=1500)
                .map(|id| UavState {
                    id,
                    pos: Vec3::new(300.0 * lcg(&mut s), 300.0 * lcg(&mut s), -15.0),
                    vel: Vec3::new(8.0 * lcg(&mut s) - 4.0, 8.0 * lcg(&mut s) - 4.0, 0.0),
                })
                .collect();
            states[7].pos = states[6].pos;
            if outlier {
                states.push(UavState { id: 9999, pos: Vec3::new(1e5, -1e5, -15.0), vel: Vec3::zeros() });
            }
            let pos: Vec<Option<Vec2>> = states.iter().map(|s| Some(s.pos.xy())).collect();
            let run = |split_min: Option<usize>| {
                let mut g = NeighbourGrid { split_min, ..NeighbourGrid::default() };
                g.build(&pos, reach);
                assert_eq!(g.dense, !outlier);
                g.set_cuts(&states, &[], &p, reach * reach, law.v_cmd_max, law.a_mps2, law.react_s);
                g.pair_pass(&states, &law, || ());
                let split = g.split(states.len());
                (pair_bits(&g, states.len()), split)
            };
            let (one, none) = run(Some(usize::MAX));
            let (two, split) = run(Some(0));
            assert_eq!(none, None, "below the threshold: one thread");
            if std::thread::available_parallelism().map_or(1, |p| p.get()) >= 2 {
                let (m, cross) = split.unwrap_or_else(|| panic!("no split"));
                assert!(cross < m && m < states.len(), "{cross} {m}");
            }
            assert!(one.len() > 10_000, "the scene must have brakes: {}", one.len());
            assert!(one == two, "the split changed a bit (outlier {outlier})");
        }
    }

    #[test]
    fn floor_i64_is_floor_saturating_and_nan_to_zero() {
        for v in [-2.5, -2.0, -0.0, 0.3, 1.0, 7.99, -1e-300] {
            assert_eq!(floor_i64(v), v.floor() as i64, "{v}");
        }
        assert_eq!(floor_i64(f64::NAN), 0);
        assert_eq!(floor_i64(1e300), i64::MAX);
        assert_eq!(floor_i64(-1e300), i64::MIN);
    }
}
