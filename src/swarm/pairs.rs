//! The arithmetic of one pair of UAVs (docs/MODEL.md, "Repulsion between
//! UAVs (eq. 17-20)" and the pair brake of "Step constraints and
//! output"), done in batches. Apart from the neighbour grid because it is
//! where a moving swarm's tick spends its time: per pair a square root for
//! the distance, one for the stopping speed, one for each side's bound
//! behind a receding neighbour, and up to a dozen divisions.
//! Evaluated one pair at a time behind the branches that select them,
//! those chains wait on each other; [`PairBatch`] computes them for a run
//! of pairs at once, branch-free (both sides of every choice computed, one
//! kept), which the compiler vectorises, and then applies the results in
//! the order the pairs were found. Every value is the same expression,
//! evaluated in the same order, as one pair at a time: the same bits.

use super::motion::stopping_speed_floored;
use super::UavState;
use crate::apf;
use crate::frame::Vec2;

/// The tick's constants of the pair terms (repulsion and pair brake) that
/// [`super::grid::NeighbourGrid::pair_pass`] needs.
#[derive(Debug, Clone, Copy)]
pub(super) struct PairLaw {
    pub(super) min_separation_m: f64,
    pub(super) pair_reach_m: f64,
    pub(super) rho0_m: f64,
    pub(super) eta: f64,
    pub(super) v_cmd_max: f64,
    pub(super) a_mps2: f64,
    pub(super) react_s: f64,
}

impl PairLaw {
    /// `a_mps2` and `react_s` with the floors [`super::stopping_speed`]
    /// gives them.
    fn floors(&self) -> (f64, f64) {
        let a = if self.a_mps2.is_finite() { self.a_mps2.max(1e-6) } else { 1e-6 };
        let r = if self.react_s.is_finite() { self.react_s.max(1e-3) } else { 1e-3 };
        (a, r)
    }

    /// [`bound_floored`] with this law's floors: one pair's bound, the
    /// tests' reference.
    #[cfg(test)]
    pub(super) fn pair_bound(&self, w: f64, gap: f64, ss: f64) -> f64 {
        let (a, r) = self.floors();
        bound_floored(w, gap, ss, a, r)
    }
}

/// The pair brake's bound on a UAV's speed toward a neighbour, m/s,
/// given the neighbour's speed away from it `w` (the lesser of its measured
/// and last commanded one; negative:
/// closing), the `gap` beyond the minimum separation, `ss` the stopping
/// speed of that gap, and the floored `a` and `r` of `stopping_speed`. A
/// neighbour coming closer is allowed for in full (`w + ss`: the pair must
/// open up). A neighbour moving away may itself brake at any moment (for
/// a wall, its goal, its own neighbour), so it is credited only with the
/// distance it needs to stop, `w^2 / (2 a)`: the UAV must be able to stop
/// behind a neighbour that stops. Never more than `w + ss`, equal at
/// `w = 0`. Branch-free (both cases computed, one kept).
#[inline(always)]
fn bound_floored(w: f64, gap: f64, ss: f64, a: f64, r: f64) -> f64 {
    let receding = stopping_speed_floored(gap + w * w / (2.0 * a), a, r);
    if w > 0.0 {
        receding
    } else {
        w + ss
    }
}

/// How many pairs a batch holds before it is computed and applied (its
/// arrays stay in the first-level cache).
const BATCH: usize = 128;

/// A run of pairs of slots `a < b` that the grid's scan took (at least one
/// of the two takes the other), as arrays of their inputs and, once
/// computed, their terms. (Fixed arrays, indexed modulo their length: no
/// bounds test on the scan's path.)
#[derive(Debug, Clone)]
pub(super) struct PairBatch {
    len: usize,
    arrays: Box<BatchArrays>,
}

#[derive(Debug, Clone)]
struct BatchArrays {
    /// The slots, and bit 0: `a` takes `b`, bit 1: `b` takes `a`, bit 2:
    /// within `b`'s brake cut, bit 3: within `a`'s.
    a: [u32; BATCH],
    b: [u32; BATCH],
    take: [u8; BATCH],
    /// `q_b - q_a`, its squared norm, both velocities and both last
    /// commands (made finite).
    dx: [f64; BATCH],
    dy: [f64; BATCH],
    d2: [f64; BATCH],
    vbx: [f64; BATCH],
    vby: [f64; BATCH],
    vax: [f64; BATCH],
    vay: [f64; BATCH],
    cbx: [f64; BATCH],
    cby: [f64; BATCH],
    cax: [f64; BATCH],
    cay: [f64; BATCH],
    /// The terms: distance, unit vector from a to b, the brake bounds on
    /// a (toward b) and on b (toward a), and the repulsion on a.
    d: [f64; BATCH],
    ex: [f64; BATCH],
    ey: [f64; BATCH],
    bound_a: [f64; BATCH],
    bound_b: [f64; BATCH],
    fx: [f64; BATCH],
    fy: [f64; BATCH],
    /// The gap beyond the minimum separation.
    gap: [f64; BATCH],
}

/// What applying a batch reads from the grid: per slot, the UAV's state
/// index and position.
pub(super) struct Slots<'a> {
    pub(super) order: &'a [u32],
    pub(super) pts: &'a [Vec2],
}

/// What applying a batch writes: the repulsion on the slots from
/// `offset` on (`acc[k - offset]`), what falls on a slot below it in
/// `below` as `(slot, force)` in the order it came (the grid adds those
/// later, see `NeighbourGrid::pair_pass`), and the brakes `(owner slot,
/// neighbour state index, e, bound)` as found.
pub(super) struct PairSums<'a> {
    pub(super) acc: &'a mut [Vec2],
    pub(super) offset: usize,
    pub(super) below: &'a mut Vec<(u32, Vec2)>,
    pub(super) found: &'a mut Vec<(u32, u32, Vec2, f64)>,
}

impl PairSums<'_> {
    /// Adds `f` to slot `k`'s repulsion.
    #[inline]
    fn add(&mut self, k: usize, f: Vec2) {
        if k >= self.offset {
            self.acc[k - self.offset] += f;
        } else {
            self.below.push((k as u32, f));
        }
    }
}

impl Default for PairBatch {
    /// An empty batch with room for [`BATCH`] pairs.
    fn default() -> Self {
        let f = [0.0; BATCH];
        let arrays = BatchArrays {
            a: [0; BATCH],
            b: [0; BATCH],
            take: [0; BATCH],
            dx: f,
            dy: f,
            d2: f,
            vbx: f,
            vby: f,
            vax: f,
            vay: f,
            cbx: f,
            cby: f,
            cax: f,
            cay: f,
            d: f,
            ex: f,
            ey: f,
            bound_a: f,
            bound_b: f,
            fx: f,
            fy: f,
            gap: f,
        };
        Self { len: 0, arrays: Box::new(arrays) }
    }
}

impl PairBatch {
    /// Adds a pair when `take` is not 0 (written either way: a scan that
    /// takes about half its candidates would mispredict a branch on it);
    /// `va`, `vb`: each UAV's velocity and last command. True when the
    /// batch is full (then [`Self::flush`] it).
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn push(
        &mut self,
        a: usize,
        b: usize,
        take: u8,
        d: Vec2,
        d2: f64,
        [va, ca]: [Vec2; 2],
        [vb, cb]: [Vec2; 2],
    ) -> bool {
        // (`len` is below BATCH between calls: the modulo only tells the
        // compiler so.)
        let k = self.len % BATCH;
        let x = &mut *self.arrays;
        x.a[k] = a as u32;
        x.b[k] = b as u32;
        x.take[k] = take;
        x.dx[k] = d.x;
        x.dy[k] = d.y;
        x.d2[k] = d2;
        x.vax[k] = va.x;
        x.vay[k] = va.y;
        x.vbx[k] = vb.x;
        x.vby[k] = vb.y;
        x.cax[k] = ca.x;
        x.cay[k] = ca.y;
        x.cbx[k] = cb.x;
        x.cby[k] = cb.y;
        self.len = k + (take != 0) as usize;
        self.len == BATCH
    }

    /// Computes every pair's terms, then applies them in the order the
    /// pairs came, and empties the batch.
    pub(super) fn flush(&mut self, law: &PairLaw, states: &[UavState], slots: &Slots, sums: &mut PairSums) {
        self.compute(law);
        self.apply(law, states, slots, sums);
        self.len = 0;
    }

    /// The terms of every pair (see [`compute_terms`]).
    fn compute(&mut self, law: &PairLaw) {
        compute_terms(&mut self.arrays, self.len.min(BATCH), law);
    }

    /// The pairs' brakes and repulsion, in the order the pairs came (which
    /// fixes every sum): a brake is kept when its UAV takes the neighbour,
    /// the pair is within the brake's reach (and the neighbour's brake
    /// cut) and the bound is below the speed cap; repulsion acts below
    /// rho_0.
    fn apply(&self, law: &PairLaw, states: &[UavState], slots: &Slots, sums: &mut PairSums) {
        let x = &*self.arrays;
        for k in 0..self.len.min(BATCH) {
            let (a, b) = (x.a[k] as usize, x.b[k] as usize);
            let t = x.take[k];
            let (d, d2) = (x.d[k], x.d2[k]);
            let near = d > 1e-9 && x.gap[k] < law.pair_reach_m;
            let e = Vec2::new(x.ex[k], x.ey[k]);
            if near && t & 5 == 5 && x.bound_a[k] < law.v_cmd_max {
                sums.found.push((a as u32, slots.order[b], e, x.bound_a[k]));
            }
            if near && t & 10 == 10 && x.bound_b[k] < law.v_cmd_max {
                sums.found.push((b as u32, slots.order[a], -e, x.bound_b[k]));
            }
            if !(d < law.rho0_m) {
                continue;
            }
            let (ta, tb) = (t & 1 != 0, t & 2 != 0);
            if d >= apf::MIN_DISTANCE_M {
                // The force on b is exactly the negative (and adding it is
                // exactly subtracting f).
                let f = Vec2::new(x.fx[k], x.fy[k]);
                if ta {
                    sums.add(a, f);
                }
                if tb {
                    sums.add(b, -f);
                }
            } else {
                // Coincident pairs: the ids choose the directions.
                let (qa, qb) = (slots.pts[a], slots.pts[b]);
                let (ia, ib) = (states[slots.order[a] as usize].id, states[slots.order[b] as usize].id);
                if ta {
                    sums.add(a, apf::uav_repulsion_at(qa, qb, d, d2, ia, ib, law.eta, law.rho0_m));
                }
                if tb {
                    sums.add(b, apf::uav_repulsion_at(qb, qa, d, d2, ib, ia, law.eta, law.rho0_m));
                }
            }
        }
    }
}

/// The terms of the first `n` pairs of a batch, each side of every choice
/// computed: no branch, so the loop vectorises. (The values of a side not
/// taken may be NaN or infinite; they are never read.) Also compiled for
/// AVX, chosen at run time where the processor has it: four lanes of
/// divisions and square roots instead of two. Both are the same IEEE
/// operations in the same order (Rust never fuses a multiply and an add),
/// so they give the same bits.
#[multiversion::multiversion(targets("x86_64+avx"))]
fn compute_terms(x: &mut BatchArrays, n: usize, law: &PairLaw) {
    let (a, r) = law.floors();
    let inv_rho0 = 1.0 / law.rho0_m;
    for k in 0..n {
        let d = x.d2[k].sqrt();
        let (ex, ey) = (x.dx[k] / d, x.dy[k] / d);
        let gap = d - law.min_separation_m;
        let ss = stopping_speed_floored(gap, a, r);
        // Neighbour b's speed away from a, and a's away from b (along -e):
        // the lesser of what it flies and what it was last told, so a
        // neighbour turning toward us is allowed for before it shows
        // (under a lossy radio two UAVs each took a neighbour that had
        // already turned their way for one still going away: 2.83 m).
        let wb = (x.vbx[k] * ex + x.vby[k] * ey).min(x.cbx[k] * ex + x.cby[k] * ey);
        let wa = (x.vax[k] * -ex + x.vay[k] * -ey).min(x.cax[k] * -ex + x.cay[k] * -ey);
        let mag = (law.eta * (1.0 / d - inv_rho0) / x.d2[k]).min(apf::MAX_FORCE);
        let s = mag / d;
        x.d[k] = d;
        x.ex[k] = ex;
        x.ey[k] = ey;
        x.gap[k] = gap;
        x.bound_a[k] = bound_floored(wb, gap, ss, a, r);
        x.bound_b[k] = bound_floored(wa, gap, ss, a, r);
        x.fx[k] = -x.dx[k] * s;
        x.fy[k] = -x.dy[k] * s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A batch of `n` pairs from a fixed generator: distances from 0 to 40 m
    /// (some inside the minimum separation, one coincident), speeds up to
    /// 6 m/s either way.
    fn batch(n: usize) -> PairBatch {
        let mut s = 11u64;
        let mut next = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut b = PairBatch::default();
        for k in 0..n {
            let d =
                if k == 5 { Vec2::zeros() } else { Vec2::new(80.0 * next() - 40.0, 80.0 * next() - 40.0) };
            let v = |x: f64| 12.0 * x - 6.0;
            let (va, vb) = (Vec2::new(v(next()), v(next())), Vec2::new(v(next()), v(next())));
            b.push(k, k + 1, 15, d, d.norm_squared(), [va, va], [vb, vb]);
        }
        b
    }

    /// Every computed term of the first `n` pairs, as bits.
    fn term_bits(x: &BatchArrays, n: usize) -> Vec<u64> {
        let mut out = Vec::new();
        for k in 0..n {
            for v in [x.d[k], x.ex[k], x.ey[k], x.gap[k], x.bound_a[k], x.bound_b[k], x.fx[k], x.fy[k]] {
                out.push(v.to_bits());
            }
        }
        out
    }

    #[test]
    fn the_vectorised_pair_terms_have_the_bits_of_one_pair_at_a_time() {
        let p = crate::swarm::ControllerParams::default();
        let law = PairLaw {
            min_separation_m: p.min_separation_m,
            pair_reach_m: 20.0,
            rho0_m: p.rho0_uav_m,
            eta: p.eta_uav,
            v_cmd_max: p.v_max_mps,
            a_mps2: p.a_max_mps2,
            react_s: 0.7,
        };
        // All BATCH pairs at once (the vector lanes, AVX where the
        // processor has it), against each pair alone (the scalar tail).
        let mut all = batch(BATCH);
        compute_terms(&mut all.arrays, BATCH, &law);
        let mut one_by_one = Vec::new();
        let src = batch(BATCH);
        for k in 0..BATCH {
            let mut single = PairBatch::default();
            let x = &src.arrays;
            let (d, va, vb) =
                (Vec2::new(x.dx[k], x.dy[k]), Vec2::new(x.vax[k], x.vay[k]), Vec2::new(x.vbx[k], x.vby[k]));
            single.push(0, 1, 15, d, x.d2[k], [va, va], [vb, vb]);
            compute_terms(&mut single.arrays, 1, &law);
            one_by_one.extend(term_bits(&single.arrays, 1));
        }
        assert!(term_bits(&all.arrays, BATCH) == one_by_one, "a lane gave other bits than the scalar path");
    }
}
