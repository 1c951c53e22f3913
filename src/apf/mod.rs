//! The paper's force laws (Section III), as pure functions of positions.
//!
//! Every function here is total: it returns a finite vector for every finite
//! or non-finite input (coincident UAVs, a UAV inside an obstacle, zero and
//! huge distances). Distances are floored at [`MIN_DISTANCE_M`] and every
//! magnitude is capped at [`MAX_FORCE`], so a singular configuration yields a
//! large but finite push in a deterministic direction instead of a NaN that
//! would poison the whole swarm's tick.
//!
//! Force units are the paper's (gain x metres); only ratios matter, because
//! [`crate::swarm`] maps the resultant to a speed through a saturation.
//! `docs/MODEL.md` lists the equations and where our form differs from the
//! paper's letter.

use crate::frame::Vec2;
use crate::world::ObstacleHit;

/// Floor of every distance that is divided by, metres: below it two UAVs (or
/// a UAV and an obstacle) are treated as this close, so forces stay finite.
pub const MIN_DISTANCE_M: f64 = 0.05;

/// Cap on the magnitude of any single force term (force units). Far above
/// any force that matters for control (the speed saturates long before),
/// it only keeps sums of singular terms finite.
pub const MAX_FORCE: f64 = 1.0e7;

/// A vector with every component finite: non-finite components become 0.
#[inline]
pub fn finite_or_zero(v: Vec2) -> Vec2 {
    Vec2::new(if v.x.is_finite() { v.x } else { 0.0 }, if v.y.is_finite() { v.y } else { 0.0 })
}

/// `v` with its magnitude capped at `max` (and made finite).
#[inline]
pub fn cap_norm(v: Vec2, max: f64) -> Vec2 {
    let v = finite_or_zero(v);
    // Fast path, the same result: below max^2 (shrunk by a few ulps, so
    // that the rounding of max * max cannot matter) the norm is at most
    // max, and no square root is needed to know it.
    if max > 0.0 && v.norm_squared() < max * max * (1.0 - 4.0 * f64::EPSILON) {
        return v;
    }
    let n = v.norm();
    if n > max && n > 0.0 {
        v * (max / n)
    } else {
        v
    }
}

/// A deterministic unit direction for a pair of coincident UAVs, pointing
/// from `j` to `i`. Antisymmetric by construction (`separating_direction(i,
/// j) == -separating_direction(j, i)`), so coincident pairs split apart
/// instead of producing NaN, and the same ids always split the same way.
pub fn separating_direction(i: u32, j: u32) -> Vec2 {
    let (lo, hi, sign) = if i < j { (i, j, 1.0) } else { (j, i, -1.0) };
    // Golden-angle spread over the pair's ids: distinct pairs get distinct
    // directions, so three coincident UAVs do not all split along one line.
    let angle = (lo as f64) * 2.399_963_229_728_653 + (hi as f64) * 0.618_033_988_749_895;
    Vec2::new(angle.cos(), angle.sin()) * sign
}

/// Goal attraction (eq. 21-22, scaled by eq. 28), with magnitude saturation.
///
/// Eq. 22 gives `F = xi * (q_goal - q)`, a spring whose magnitude grows with
/// distance; eq. 28 multiplies it by `(mu_p + mu_t)` = `scale`. Beyond
/// `saturation_m` metres the magnitude is held at `xi * saturation_m`, so a
/// far target does not swamp every repulsion (docs/MODEL.md). Returns the force
/// on a UAV at `q`.
pub fn goal_attraction(q: Vec2, goal: Vec2, xi: f64, scale: f64, saturation_m: f64) -> Vec2 {
    let d = finite_or_zero(goal - q);
    let n = d.norm();
    if n <= 0.0 || !(xi.is_finite() && scale.is_finite()) {
        return Vec2::zeros();
    }
    let sat = if saturation_m.is_finite() && saturation_m > 0.0 { saturation_m } else { n };
    let mag = xi * scale * n.min(sat);
    cap_norm(d * (mag / n), MAX_FORCE)
}

/// The normalised goal factor of eq. 23 and its gradient with respect to the
/// UAV's position: `g = (rho_g^2 / (rho_g^2 + rho_n^2))^(sigma/2)`.
///
/// The paper's factor is `rho_goal^sigma`, unscaled (10^4 to 10^6 at the
/// paper's distances). Ours behaves like `(rho_g / rho_n)^sigma` near the
/// goal, where it fades the repulsion so a goal beside an obstacle is
/// reachable, and tends to 1 far from it, so the repulsion gain means the
/// same everywhere. Returns `(g, grad g)`.
pub fn goal_factor(q: Vec2, goal: Vec2, sigma: f64, rho_n_m: f64) -> (f64, Vec2) {
    if !(sigma > 0.0) || !(rho_n_m > 0.0) || !sigma.is_finite() || !rho_n_m.is_finite() {
        return (1.0, Vec2::zeros());
    }
    let d = finite_or_zero(q - goal);
    let rg = d.norm().max(MIN_DISTANCE_M);
    let rg2 = rg * rg;
    let rn2 = rho_n_m * rho_n_m;
    let s = rg2 / (rg2 + rn2);
    let g = s.powf(sigma / 2.0);
    // dg/drho_g = sigma * g * rho_n^2 / (rho_g (rho_g^2 + rho_n^2)); grad rho_g = d / rho_g.
    let dg = sigma * g * rn2 / (rg * (rg2 + rn2));
    let grad = if d.norm() > 0.0 { d * (dg / rg) } else { Vec2::zeros() };
    (if g.is_finite() { g } else { 1.0 }, finite_or_zero(grad))
}

/// Obstacle repulsion of one obstacle (eq. 23-25), the exact negative
/// gradient of eq. 23 with both of its terms.
///
/// `U = 1/2 eta (1/rho - 1/rho0)^2 g(rho_goal)` with `g` from
/// [`goal_factor`]; `-grad U = eta (1/rho - 1/rho0) / rho^2 g away - 1/2 eta
/// (1/rho - 1/rho0)^2 grad g`. The first term pushes along `hit.away` (out
/// of the obstacle, also when the UAV is inside it: the distance is floored
/// at [`MIN_DISTANCE_M`]); the second, which eq. 25 drops, pulls toward the
/// goal and is what makes the goal the global minimum. `rho` is the exact
/// distance to the obstacle's closest point, not a sum over sampled points.
/// Zero beyond `rho0_m`.
pub fn obstacle_repulsion(
    q: Vec2,
    hit: &ObstacleHit,
    goal: Vec2,
    eta: f64,
    rho0_m: f64,
    sigma: f64,
    rho_n_m: f64,
) -> Vec2 {
    let rho0 = if rho0_m.is_finite() { rho0_m } else { return Vec2::zeros() };
    let rho =
        if hit.distance_m.is_finite() { hit.distance_m.max(MIN_DISTANCE_M) } else { return Vec2::zeros() };
    if rho >= rho0 || !eta.is_finite() {
        return Vec2::zeros();
    }
    let away = unit_or(finite_or_zero(hit.away), finite_or_zero(q - hit.closest), Vec2::new(1.0, 0.0));
    let k = 1.0 / rho - 1.0 / rho0;
    let (g, grad_g) = goal_factor(q, goal, sigma, rho_n_m);
    let f = away * (eta * k / (rho * rho) * g) - grad_g * (0.5 * eta * k * k);
    cap_norm(f, MAX_FORCE)
}

/// Sum of [`obstacle_repulsion`] over every obstacle in `hits` (eq. 26).
pub fn obstacle_repulsion_sum(
    q: Vec2,
    hits: &[ObstacleHit],
    goal: Vec2,
    eta: f64,
    rho0_m: f64,
    sigma: f64,
    rho_n_m: f64,
) -> Vec2 {
    let mut f = Vec2::zeros();
    for h in hits {
        f += obstacle_repulsion(q, h, goal, eta, rho0_m, sigma, rho_n_m);
    }
    cap_norm(f, MAX_FORCE)
}

/// Inter-UAV repulsion on UAV `i` at `qi` from UAV `j` at `qj` (eq. 17-19).
///
/// Magnitude `eta (1/rho - 1/rho0) / rho^2` (the negative gradient of eq.
/// 17), along the unit vector from `j` to `i`; zero beyond `rho0_m`.
/// Antisymmetric: the force on `j` from `i` is exactly the negative. For
/// coincident UAVs the direction is [`separating_direction`] of the ids.
pub fn uav_repulsion(qi: Vec2, qj: Vec2, id_i: u32, id_j: u32, eta: f64, rho0_m: f64) -> Vec2 {
    let d = finite_or_zero(qi - qj);
    let n = d.norm();
    if !(n < rho0_m) || !eta.is_finite() {
        return Vec2::zeros();
    }
    let dir = if n > 1e-9 { d / n } else { separating_direction(id_i, id_j) };
    let rho = n.max(MIN_DISTANCE_M);
    let mag = (eta * (1.0 / rho - 1.0 / rho0_m) / (rho * rho)).min(MAX_FORCE);
    dir * mag
}

/// [`uav_repulsion`] for a pair whose distance `d` and its square `d2` the
/// caller already has (the neighbour scans measure them to reject pairs):
/// the force without measuring again. Close or coincident pairs take
/// [`uav_repulsion`] itself.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn uav_repulsion_at(
    qi: Vec2,
    qj: Vec2,
    d: f64,
    d2: f64,
    id_i: u32,
    id_j: u32,
    eta: f64,
    rho0_m: f64,
) -> Vec2 {
    if d >= MIN_DISTANCE_M {
        if !(d < rho0_m) {
            return Vec2::zeros();
        }
        let mag = (eta * (1.0 / d - 1.0 / rho0_m) / d2).min(MAX_FORCE);
        (qi - qj) * (mag / d)
    } else {
        uav_repulsion(qi, qj, id_i, id_j, eta, rho0_m)
    }
}

/// Virtual-core attraction on a UAV at `q` (eq. 12-13 with xi_0 = n xi).
///
/// `n xi (core - q)`, with `core` the centroid of the `n` members in
/// formation: exactly the sum over those members of the pairwise springs
/// `xi (q_j - q)` of eq. 8-11 (see [`pairwise_attraction`]), in O(1) per
/// UAV instead of O(n).
pub fn core_attraction(q: Vec2, core: Vec2, n: usize, xi: f64) -> Vec2 {
    cap_norm((core - q) * (n as f64 * xi), MAX_FORCE)
}

/// The core attraction on a member of a formation that spreads over
/// `spread_m` metres about its core: none within it, and beyond it the
/// paper's spring `n xi` on the distance past it (`n`: the members the
/// spring counts). With no spread it is [`core_attraction`], to the bit.
pub fn core_attraction_beyond(q: Vec2, core: Vec2, n: usize, xi: f64, spread_m: f64) -> Vec2 {
    if !(spread_m > 0.0) {
        return core_attraction(q, core, n, xi);
    }
    let d = finite_or_zero(core - q);
    let r = d.norm();
    if !(r > spread_m) {
        return Vec2::zeros();
    }
    cap_norm(d * (n as f64 * xi * (r - spread_m) / r), MAX_FORCE)
}

/// The paper's way: the inter-UAV attraction on a UAV at `q` as the sum of
/// the pairwise springs `xi (q_j - q)` over every member `q_j` (eq. 8-11),
/// O(n) per UAV and O(n^2) per group. Kept as the reference the virtual core
/// is tested and benchmarked against.
pub fn pairwise_attraction(q: Vec2, members: &[Vec2], xi: f64) -> Vec2 {
    let mut f = Vec2::zeros();
    for m in members {
        f += (m - q) * xi;
    }
    cap_norm(f, MAX_FORCE)
}

/// The centroid of `points` (eq. 16), `None` when empty.
pub fn centroid(points: &[Vec2]) -> Option<Vec2> {
    if points.is_empty() {
        return None;
    }
    let s: Vec2 = points.iter().fold(Vec2::zeros(), |a, p| a + p);
    Some(s / points.len() as f64)
}

/// `v` normalised, else `fallback` normalised, else `last`.
fn unit_or(v: Vec2, fallback: Vec2, last: Vec2) -> Vec2 {
    let n = v.norm();
    if n > 1e-12 {
        return v / n;
    }
    let n = fallback.norm();
    if n > 1e-12 {
        return fallback / n;
    }
    last
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hit(distance_m: f64, closest: Vec2, away: Vec2) -> ObstacleHit {
        ObstacleHit { id: 0, distance_m, closest, away, is_virtual: false }
    }

    #[test]
    fn goal_attraction_saturates_beyond_distance() {
        let near = goal_attraction(Vec2::zeros(), Vec2::new(3.0, 4.0), 1.0, 1.0, 10.0);
        assert!((near - Vec2::new(3.0, 4.0)).norm() < 1e-12);
        let far = goal_attraction(Vec2::zeros(), Vec2::new(300.0, 400.0), 1.0, 2.0, 10.0);
        assert!((far.norm() - 20.0).abs() < 1e-9);
        assert!(far.x > 0.0 && far.y > 0.0);
    }

    #[test]
    fn obstacle_repulsion_is_negative_gradient_of_eq23() {
        // A point obstacle at the origin; compare with a numeric gradient.
        let (eta, rho0, sigma, rn) = (500.0, 8.0, 2.0, 10.0);
        let goal = Vec2::new(12.0, -3.0);
        let u = |q: Vec2| {
            let r = q.norm();
            let (g, _) = goal_factor(q, goal, sigma, rn);
            0.5 * eta * (1.0 / r - 1.0 / rho0).powi(2) * g
        };
        let q = Vec2::new(3.0, 2.0);
        let h = hit(q.norm(), Vec2::zeros(), q / q.norm());
        let f = obstacle_repulsion(q, &h, goal, eta, rho0, sigma, rn);
        let e = 1e-6;
        let num = -Vec2::new(
            (u(q + Vec2::new(e, 0.0)) - u(q - Vec2::new(e, 0.0))) / (2.0 * e),
            (u(q + Vec2::new(0.0, e)) - u(q - Vec2::new(0.0, e))) / (2.0 * e),
        );
        assert!((f - num).norm() < 1e-5 * num.norm().max(1.0), "{f:?} vs {num:?}");
    }

    #[test]
    fn goal_factor_is_one_far_and_small_near() {
        let (g_far, _) = goal_factor(Vec2::new(1000.0, 0.0), Vec2::zeros(), 2.0, 10.0);
        assert!((g_far - 1.0).abs() < 1e-3);
        let (g_near, _) = goal_factor(Vec2::new(1.0, 0.0), Vec2::zeros(), 2.0, 10.0);
        assert!(g_near < 0.011);
    }

    #[test]
    fn inside_obstacle_pushes_out_finitely() {
        let h = hit(0.0, Vec2::new(1.0, 0.0), Vec2::new(-1.0, 0.0));
        let f = obstacle_repulsion(Vec2::new(0.5, 0.0), &h, Vec2::new(50.0, 0.0), 500.0, 8.0, 2.0, 10.0);
        assert!(f.x < 0.0 && f.x.is_finite());
        // Degenerate hit: no direction at all still gives a finite force.
        let h = hit(f64::NAN, Vec2::zeros(), Vec2::new(f64::NAN, 0.0));
        let f = obstacle_repulsion(Vec2::zeros(), &h, Vec2::zeros(), 500.0, 8.0, 2.0, 10.0);
        assert!(f.x.is_finite() && f.y.is_finite());
    }

    #[test]
    fn coincident_uavs_split_deterministically_and_antisymmetrically() {
        let a = uav_repulsion(Vec2::zeros(), Vec2::zeros(), 1, 2, 1518.0, 10.0);
        let b = uav_repulsion(Vec2::zeros(), Vec2::zeros(), 2, 1, 1518.0, 10.0);
        assert!(a.norm() > 0.0 && a.x.is_finite());
        assert!((a + b).norm() < 1e-9);
    }

    #[test]
    fn uav_repulsion_matches_eq19() {
        let f = uav_repulsion(Vec2::new(5.0, 0.0), Vec2::zeros(), 1, 2, 1518.0, 10.0);
        let want = 1518.0 * (1.0 / 5.0 - 0.1) / 25.0;
        assert!((f.x - want).abs() < 1e-12 && f.y == 0.0);
        assert_eq!(uav_repulsion(Vec2::new(10.5, 0.0), Vec2::zeros(), 1, 2, 1518.0, 10.0), Vec2::zeros());
    }
}
