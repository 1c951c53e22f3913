//! The geometry of the local-minimum handling (docs/MODEL.md, "Local
//! minima: backtracking-filling (Section III-E)"): how much of a spot's
//! surroundings obstacles cover, whether a straight segment is free,
//! where a member's backtrack ends, and whether a fill would seal the only
//! corridor to the goal. Apart because these are pure questions about the
//! world that the group's logic asks, testable without a swarm.

use super::wavefront::{self, BoolRaster};
use super::ControllerParams;
use crate::frame::Vec2;
use crate::world::{Aabb, World};
use std::collections::VecDeque;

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

/// A member's backtrack point: the newest point of its trail at least
/// R2 from every centre in `fills` and, when there is one,
/// `backtrack_clearance_m` from every obstacle; else the newest at
/// least R2 away; else the trail's oldest. None for an empty trail.
pub(super) fn backtrack_point(
    world: &World,
    p: &ControllerParams,
    trail: &VecDeque<Vec2>,
    fills: &[Vec2],
    alt: f64,
) -> Option<usize> {
    if trail.is_empty() {
        return None;
    }
    let far = |q: &Vec2| fills.iter().all(|c| (q - c).norm() >= p.backtrack_radius_m);
    let idx = (0..trail.len())
        .rev()
        .find(|&i| far(&trail[i]) && world.clearance(trail[i], alt) >= p.backtrack_clearance_m)
        .or_else(|| (0..trail.len()).rev().find(|&i| far(&trail[i])))
        .unwrap_or(0);
    Some(idx)
}

/// Whether `goal` stays reachable from `start` with a circle (`center`,
/// `r`) added: a grid wavefront over the world's clearance around both.
pub(super) fn corridor_survives(
    world: &World,
    p: &ControllerParams,
    start: Vec2,
    goal: Vec2,
    center: Vec2,
    r: f64,
    alt: f64,
) -> bool {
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
    let occ = world.rasterize(Aabb::new(lo, hi), res, alt, hw);
    let base = BoolRaster::from_occupancy(&occ);
    let (w, h) = (base.width, base.height);
    let mut with = base.clone();
    // The disc's cells only: the cells whose centre is within r + hw.
    let span = |c: f64, o: f64, len: usize| {
        let lo = ((c - r - hw - o) / base.resolution_m).floor().max(0.0) as usize;
        let hi = (((c + r + hw - o) / base.resolution_m).ceil().max(0.0) as usize).min(len);
        lo..hi
    };
    for iy in span(center.y, base.origin.y, h) {
        for ix in span(center.x, base.origin.x, w) {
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

/// Whether the straight segment `a`-`b` stays `margin_m` clear of every
/// blocking static obstacle (fills ignored), sampled every metre.
pub(super) fn segment_free(world: &World, a: Vec2, b: Vec2, alt_m: f64, margin_m: f64) -> bool {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::Obstacle;

    const ALT: f64 = 15.0;

    fn wall(a: (f64, f64), b: (f64, f64)) -> Obstacle {
        Obstacle::rect(Vec2::new(a.0, a.1), Vec2::new(b.0, b.1), Some(100.0))
    }

    #[test]
    fn the_backtrack_point_is_the_newest_past_r2() {
        let world = World::new(vec![]);
        let p = ControllerParams::default();
        let trail: VecDeque<Vec2> = (0..=50).map(|i| Vec2::new(i as f64, 0.0)).collect();
        let fill = Vec2::new(50.0, 0.0);
        let i = backtrack_point(&world, &p, &trail, &[fill], ALT).unwrap_or(usize::MAX);
        assert!((trail[i] - fill).norm() >= p.backtrack_radius_m);
        assert!((trail[i + 1] - fill).norm() < p.backtrack_radius_m);
        // Nowhere far enough: the oldest point; no trail: none.
        let short: VecDeque<Vec2> = trail.iter().copied().skip(45).collect();
        assert_eq!(backtrack_point(&world, &p, &short, &[fill], ALT), Some(0));
        assert_eq!(backtrack_point(&world, &p, &VecDeque::new(), &[fill], ALT), None);
        // A wall beside the first candidate: the next one clear of it.
        let walled = World::new(vec![wall((i as f64 - 1.0, 1.0), (i as f64 + 1.0, 3.0))]);
        let j = backtrack_point(&walled, &p, &trail, &[fill], ALT).unwrap_or(usize::MAX);
        assert!(j < i && walled.clearance(trail[j], ALT) >= p.backtrack_clearance_m);
    }

    #[test]
    fn coverage_counts_the_blocked_directions() {
        let open = World::new(vec![]);
        assert_eq!(obstacle_coverage(&open, Vec2::zeros(), ALT, 20.0), 0.0);
        let north = wall((5.0, -6.0), (6.0, 6.0));
        let one = World::new(vec![north.clone()]);
        let c = obstacle_coverage(&one, Vec2::zeros(), ALT, 20.0);
        assert!(c > 0.0 && c < 0.5, "one wall: {c}");
        let boxed = World::new(vec![
            north,
            wall((-6.0, -6.0), (-5.0, 6.0)),
            wall((-6.0, 5.0), (6.0, 6.0)),
            wall((-6.0, -6.0), (6.0, -5.0)),
        ]);
        assert_eq!(obstacle_coverage(&boxed, Vec2::zeros(), ALT, 20.0), 1.0);
    }

    #[test]
    fn segments_see_static_obstacles_only() {
        let mut world = World::new(vec![wall((10.0, -5.0), (11.0, 5.0))]);
        assert!(!segment_free(&world, Vec2::zeros(), Vec2::new(20.0, 0.0), ALT, 0.5));
        world.add_virtual_circle(Vec2::new(10.0, 20.0), 3.0);
        assert!(segment_free(&world, Vec2::new(0.0, 20.0), Vec2::new(20.0, 20.0), ALT, 0.5));
        assert!(!segment_free(&world, Vec2::zeros(), Vec2::new(f64::INFINITY, 0.0), ALT, 0.5));
    }

    #[test]
    fn a_fill_in_the_only_gap_seals_the_corridor() {
        let p = ControllerParams::default();
        let world = World::new(vec![wall((10.0, -60.0), (12.0, -5.0)), wall((10.0, 5.0), (12.0, 60.0))]);
        let (start, goal) = (Vec2::new(0.0, 0.0), Vec2::new(30.0, 0.0));
        assert!(!corridor_survives(&world, &p, start, goal, Vec2::new(11.0, 0.0), 6.0, ALT));
        assert!(corridor_survives(&world, &p, start, goal, Vec2::new(0.0, -30.0), 6.0, ALT));
        // Closed already: the fill seals nothing.
        let closed = World::new(vec![wall((10.0, -60.0), (12.0, 60.0))]);
        assert!(corridor_survives(&closed, &p, start, goal, Vec2::new(11.0, 0.0), 6.0, ALT));
    }
}
