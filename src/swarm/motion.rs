//! The motion law (docs/MODEL.md, "Step constraints and output (eq.
//! 30-36)"): the stopping speed, the velocity-obstacle style brake and the
//! output velocity a resultant force maps to. Apart because these are the
//! pure functions between a force and a flyable command, used by the tick
//! and tested on their own.

use super::ControllerParams;
use crate::apf;
use crate::frame::Vec2;

/// The highest closing speed from which a vehicle (or a pair) can still
/// stop within `gap_m`, m/s: it keeps closing for `react_s` seconds (the
/// vehicle's response lag plus one control tick) and then decelerates at
/// `a_mps2`: `c react + c^2 / (2 a) = gap`. Negative inside the safety
/// distance (`gap_m / react_s`: open the gap back up within one reaction
/// time), so a pair already too close is driven apart, not just held.
pub fn stopping_speed(gap_m: f64, a_mps2: f64, react_s: f64) -> f64 {
    let a = if a_mps2.is_finite() { a_mps2.max(1e-6) } else { 1e-6 };
    let r = if react_s.is_finite() { react_s.max(1e-3) } else { 1e-3 };
    stopping_speed_floored(gap_m, a, r)
}

/// [`stopping_speed`] once `a` and `r` have their floors, branch-free:
/// every case computed and one kept, so that a loop over a batch of gaps
/// vectorises (the pair terms, `pairs`). (The square root of a negative
/// gap's case is NaN and never kept.)
#[inline(always)]
pub(super) fn stopping_speed_floored(gap_m: f64, a: f64, r: f64) -> f64 {
    let root = a * ((r * r + 2.0 * gap_m / a).sqrt() - r);
    let inside = gap_m / r;
    let beyond = if gap_m > 0.0 { f64::INFINITY } else { 0.0 };
    let finite = if gap_m <= 0.0 { inside } else { root };
    if gap_m.is_finite() {
        finite
    } else {
        beyond
    }
}

/// Limits the commanded velocity `v` by half-planes `(e, bound)`: the
/// component of the result along the unit vector `e` (toward an obstacle
/// or another UAV) at most `bound` m/s, and its speed at most `v_max`. The
/// result is the velocity closest to `v` that meets every limit at once,
/// solved as ORCA does (RVO2's `linearProgram2`: a small incremental
/// linear program per UAV). When they cannot all hold, the hard ones (the
/// obstacles: a wall does not give way, another UAV does) still hold and
/// the worst violation of the others is made as small as it can be
/// (RVO2's `linearProgram3`); when even the hard ones cannot, the worst of
/// theirs. Moving away or sideways is never limited, and where the
/// limits allow standing still the result is never faster than `v`.
///
/// Why not each limit in turn: clamping against one half-plane after
/// another, three passes, does not converge with many neighbours, and a
/// UAV in a crowd ended up outside several of its limits at once (offline,
/// 100 UAVs came to 0.44 m and into an obstacle).
pub fn brake(v: Vec2, hard: &[(Vec2, f64)], soft: &[(Vec2, f64)], v_max: f64) -> Vec2 {
    let v = apf::finite_or_zero(v);
    let r = if v_max.is_finite() { v_max.max(0.0) } else { 0.0 };
    let planes = Planes { hard, soft };
    let n = planes.len();
    // Most UAVs meet every limit: one pass of comparisons, nothing moved;
    // the others are solved from the first limit they break (the ones
    // before it hold for `v` as it is), over one contiguous copy of the
    // limits (kept per thread between calls).
    let Some(first) = (0..n).find(|&k| planes.violated(k, v)) else { return v };
    type Limits = Vec<(Vec2, f64)>;
    thread_local! {
        static BUF: std::cell::RefCell<(Limits, Limits)> = const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
    }
    BUF.with_borrow_mut(|(all, proj)| {
        all.clear();
        all.extend((0..n).map(|k| planes.get(k)));
        solve(all, hard.len(), first, r, v, proj)
    })
}

/// [`brake`]'s linear programs over `all` (the hard limits first), from
/// the first limit `v` breaks.
fn solve(
    all: &[(Vec2, f64)],
    n_hard: usize,
    first: usize,
    r: f64,
    v: Vec2,
    proj: &mut Vec<(Vec2, f64)>,
) -> Vec2 {
    let mut out = v;
    let failed = lp2_from(all, first, r, v, false, &mut out);
    if failed < all.len() {
        if failed < n_hard {
            // The walls alone cannot all hold (a UAV squeezed between two,
            // or inside one): the least bad velocity among them.
            let walls = &all[..n_hard];
            out = v;
            let f = lp2_from(walls, 0, r, v, false, &mut out);
            if f < walls.len() {
                lp3(walls, 0, f, r, &mut out, proj);
            }
        } else {
            lp3(all, n_hard, failed, r, &mut out, proj);
        }
    }
    apf::finite_or_zero(out)
}

/// Below this, two limits are taken as parallel.
const LP_EPS: f64 = 1e-9;

/// The hard limits, then the soft ones, as one list; a limit with a
/// non-finite part limits nothing.
struct Planes<'a> {
    hard: &'a [(Vec2, f64)],
    soft: &'a [(Vec2, f64)],
}

impl Planes<'_> {
    fn len(&self) -> usize {
        self.hard.len() + self.soft.len()
    }

    #[inline]
    fn get(&self, k: usize) -> (Vec2, f64) {
        let (e, b) = if k < self.hard.len() { self.hard[k] } else { self.soft[k - self.hard.len()] };
        if e.x.is_finite() && e.y.is_finite() && b.is_finite() {
            (e, b)
        } else {
            (Vec2::zeros(), 0.0)
        }
    }

    #[inline]
    fn violated(&self, k: usize, v: Vec2) -> bool {
        let (e, b) = self.get(k);
        v.dot(&e) > b
    }
}

/// The velocity on limit `k`'s boundary that meets limits `0..k` and the
/// speed `r`, closest to `opt` (or, with `dir_opt`, farthest along the
/// unit `opt`); None when there is none (RVO2's `linearProgram1`).
fn lp1(planes: &[(Vec2, f64)], k: usize, r: f64, opt: Vec2, dir_opt: bool) -> Option<Vec2> {
    let (e, b) = planes[k];
    // The boundary: e b + t d, d perpendicular to e (e is a unit vector).
    let d = Vec2::new(-e.y, e.x);
    let disc = r * r - b * b;
    if !(disc >= 0.0) {
        return None;
    }
    let s = disc.sqrt();
    let (mut lo, mut hi) = (-s, s);
    for &(ej, bj) in &planes[..k] {
        let den = d.dot(&ej);
        let num = bj - b * e.dot(&ej);
        if den.abs() <= LP_EPS {
            if num < 0.0 {
                return None;
            }
            continue;
        }
        let t = num / den;
        if den > 0.0 {
            hi = hi.min(t);
        } else {
            lo = lo.max(t);
        }
        if lo > hi {
            return None;
        }
    }
    let t = if dir_opt {
        if opt.dot(&d) > 0.0 {
            hi
        } else {
            lo
        }
    } else {
        d.dot(&opt).clamp(lo, hi)
    };
    Some(e * b + d * t)
}

/// Meets every limit from `first` on in order, each time the answer so far
/// does not (RVO2's `linearProgram2`, for an `opt` known to meet the limits
/// before `first`); returns the first limit it could not meet
/// (`planes.len()` when it met them all), `out` then holding the answer for
/// the limits before it.
fn lp2_from(planes: &[(Vec2, f64)], first: usize, r: f64, opt: Vec2, dir_opt: bool, out: &mut Vec2) -> usize {
    let clip = dir_opt || opt.norm_squared() > r * r;
    *out = if dir_opt {
        opt * r
    } else if clip {
        opt * (r / opt.norm())
    } else {
        opt
    };
    // A clipped start may break a limit `opt` met.
    let first = if clip { 0 } else { first };
    for k in first..planes.len() {
        let (e, b) = planes[k];
        if out.dot(&e) > b {
            match lp1(planes, k, r, opt, dir_opt) {
                Some(v) => *out = v,
                None => return k,
            }
        }
    }
    planes.len()
}

/// From limit `begin` on, the velocity that keeps the first `n_hard`
/// limits and makes the worst violation of the others as small as it can
/// (RVO2's `linearProgram3`): for each limit violated more than the worst
/// so far, the velocity farthest inside it among those that violate no
/// other limit more than it. `proj` is scratch.
fn lp3(
    planes: &[(Vec2, f64)],
    n_hard: usize,
    begin: usize,
    r: f64,
    out: &mut Vec2,
    proj: &mut Vec<(Vec2, f64)>,
) {
    let mut worst = 0.0;
    for i in begin..planes.len() {
        let (ei, bi) = planes[i];
        if !(out.dot(&ei) - bi > worst) {
            continue;
        }
        proj.clear();
        proj.extend_from_slice(&planes[..n_hard]);
        for &(ej, bj) in &planes[n_hard..i] {
            // Where limit j is violated no more than limit i.
            let n = ej - ei;
            let len = n.norm();
            if len <= LP_EPS {
                continue; // the same direction: i's answer settles j's
            }
            proj.push((n / len, (bj - bi) / len));
        }
        let keep = *out;
        if lp2_from(proj, 0, r, -ei, true, out) < proj.len() {
            *out = keep;
        }
        worst = out.dot(&ei) - bi;
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator (the tests need no crate for it).
    fn lcg(s: &mut u64) -> f64 {
        *s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (*s >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn stopping_speed_solves_its_equation_and_is_negative_inside() {
        let (a, r) = (3.0, 0.4);
        for gap in [0.1, 1.0, 7.5, 40.0] {
            let c = stopping_speed(gap, a, r);
            assert!((c * r + c * c / (2.0 * a) - gap).abs() < 1e-9, "gap {gap}: c {c}");
        }
        assert!(stopping_speed(-0.5, a, r) < 0.0);
        assert_eq!(stopping_speed(0.0, a, r), 0.0);
    }

    #[test]
    fn brake_never_speeds_up_and_holds_a_lone_limit() {
        let mut s = 42u64;
        for _ in 0..500 {
            let v = Vec2::new(8.0 * lcg(&mut s) - 4.0, 8.0 * lcg(&mut s) - 4.0);
            let mut cs = Vec::new();
            for _ in 0..(lcg(&mut s) * 5.0) as usize {
                let a = lcg(&mut s) * std::f64::consts::TAU;
                cs.push((Vec2::new(a.cos(), a.sin()), 3.0 * lcg(&mut s)));
            }
            let (hard, soft) = cs.split_at(cs.len() / 2);
            let out = brake(v, hard, soft, 10.0);
            // Each half-plane holds the origin (bound >= 0): projecting onto
            // it never lengthens the velocity.
            assert!(out.norm() <= v.norm() + 1e-12, "{v:?} -> {out:?}");
            if let [(e, bound)] = cs.as_slice() {
                assert!(out.dot(e) <= bound + 1e-12);
                if v.dot(e) <= *bound {
                    assert_eq!(out, v, "moving away or slowly is never limited");
                }
            }
        }
    }

    #[test]
    fn output_velocity_is_capped_rate_limited_and_stops_at_the_goal() {
        let p = ControllerParams::default();
        let dt = 0.1;
        let v =
            output_velocity(&p, Vec2::new(1e6, 0.0), Vec2::zeros(), Vec2::zeros(), Vec2::new(500.0, 0.0), dt);
        assert!((v.norm() - p.a_max_mps2 * dt).abs() < 1e-9, "one tick of acceleration: {v:?}");
        let fast = Vec2::new(p.v_max_mps, 0.0);
        let v = output_velocity(&p, Vec2::new(1e6, 0.0), fast, Vec2::zeros(), Vec2::new(500.0, 0.0), dt);
        assert!(v.norm() <= p.v_max_mps + 1e-12);
        // At 0.1 m from the goal: no faster than reaches it within one lead.
        let v = output_velocity(&p, Vec2::new(1e6, 0.0), fast, Vec2::zeros(), Vec2::new(0.1, 0.0), dt);
        assert!(v.x <= 0.1 / p.lead_s.max(dt).max(1e-3) + 1e-12, "{v:?}");
    }
}
