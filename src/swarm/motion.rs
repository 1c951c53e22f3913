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
            let along = v.dot(e);
            // A NaN in `e` or `bound` fails the comparison by itself; the
            // finiteness test (for the infinities) is only needed where a
            // constraint would act, most do not.
            if along > *bound && e.x.is_finite() && e.y.is_finite() && bound.is_finite() {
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
            let out = brake(v, hard, soft);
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
