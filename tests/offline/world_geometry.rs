//! Exactness of the obstacle distance queries, against brute force.

use proptest::prelude::*;
use swarmcore::frame::Vec2;
use swarmcore::world::{Aabb, Obstacle, Polygon, World};

/// A star-shaped (so simple, usually concave) polygon: strictly increasing
/// angles, positive radii.
fn star(center: Vec2, radii: &[f64], jitter: &[f64]) -> Vec<Vec2> {
    let n = radii.len();
    (0..n)
        .map(|k| {
            let a = (k as f64 + 0.8 * jitter[k]) / n as f64 * std::f64::consts::TAU;
            center + Vec2::new(a.cos(), a.sin()) * radii[k]
        })
        .collect()
}

fn brute_boundary_distance(pts: &[Vec2], p: Vec2, per_edge: usize) -> f64 {
    let n = pts.len();
    let mut best = f64::INFINITY;
    for i in 0..n {
        let (a, b) = (pts[i], pts[(i + 1) % n]);
        for s in 0..=per_edge {
            let q = a + (b - a) * (s as f64 / per_edge as f64);
            best = best.min((p - q).norm());
        }
    }
    best
}

/// Winding number by summed angles: independent of the even-odd test.
fn winding_inside(pts: &[Vec2], p: Vec2) -> bool {
    let n = pts.len();
    let mut total = 0.0;
    for i in 0..n {
        let (a, b) = (pts[i] - p, pts[(i + 1) % n] - p);
        total += (a.x * b.y - a.y * b.x).atan2(a.dot(&b));
    }
    total.abs() > std::f64::consts::PI
}

fn star_strategy() -> impl Strategy<Value = (Vec<f64>, Vec<f64>)> {
    (3usize..12)
        .prop_flat_map(|n| (prop::collection::vec(2.0f64..30.0, n), prop::collection::vec(0.0f64..1.0, n)))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    #[test]
    fn polygon_distance_matches_dense_sampling((radii, jitter) in star_strategy(), px in -50.0f64..50.0, py in -50.0f64..50.0) {
        let pts = star(Vec2::new(3.0, -2.0), &radii, &jitter);
        let poly = Polygon::new(pts.clone()).expect("star polygons are simple");
        let ob = Obstacle::polygon(poly, None);
        let p = Vec2::new(px, py);
        let q = ob.query(p);
        let per_edge = 4000;
        let brute = brute_boundary_distance(&pts, p, per_edge);
        let max_edge = (0..pts.len()).map(|i| (pts[(i + 1) % pts.len()] - pts[i]).norm()).fold(0.0, f64::max);
        // Exact is never above the sampled minimum, and below it by at most
        // half the sample spacing.
        prop_assert!(q.signed_distance_m.abs() <= brute + 1e-9);
        prop_assert!(brute - q.signed_distance_m.abs() <= max_edge / per_edge as f64 / 2.0 + 1e-9);
        // The closest point is on the boundary, at that distance.
        let on_edge = (0..pts.len()).map(|i| {
            swarmcore::world::geometry::distance_to_segment(q.closest, pts[i], pts[(i + 1) % pts.len()])
        }).fold(f64::INFINITY, f64::min);
        prop_assert!(on_edge < 1e-9);
        prop_assert!(((p - q.closest).norm() - q.signed_distance_m.abs()).abs() < 1e-9);
        // Inside/outside agrees with the winding number.
        let inside = winding_inside(&pts, p);
        prop_assert_eq!(q.signed_distance_m < 0.0, inside && q.signed_distance_m != 0.0);
        // `away` is a unit vector pointing out: stepping along it gains distance
        // outside and leads toward the boundary inside.
        prop_assert!((q.away.norm() - 1.0).abs() < 1e-9);
        if q.signed_distance_m.abs() > 1e-6 {
            let moved = ob.signed_distance(p + q.away * 1e-4);
            prop_assert!(moved > q.signed_distance_m);
        }
    }

    #[test]
    fn world_index_matches_brute_force(
        seeds in prop::collection::vec((-400.0f64..400.0, -400.0f64..400.0, 1.0f64..40.0, 0usize..3), 1..40),
        qx in -600.0f64..600.0, qy in -600.0f64..600.0, range in 0.0f64..300.0,
    ) {
        let obstacles: Vec<Obstacle> = seeds.iter().map(|&(x, y, r, kind)| match kind {
            0 => Obstacle::circle(Vec2::new(x, y), r, None),
            1 => Obstacle::rect(Vec2::new(x, y), Vec2::new(x + r, y + 2.0 * r), None),
            _ => Obstacle::polygon(Polygon::new(vec![Vec2::new(x, y), Vec2::new(x + r, y), Vec2::new(x, y + r)]).expect("triangle"), None),
        }).collect();
        let mut world = World::with_index_cell(obstacles.clone(), 20.0);
        // A virtual circle far outside the static extent must be found too.
        let vid = world.add_virtual_circle(Vec2::new(qx + 0.5 * range, qy), 2.0);
        let p = Vec2::new(qx, qy);
        let mut hits = Vec::new();
        world.obstacles_near(p, 10.0, range, &mut hits);
        let mut got: Vec<usize> = hits.iter().map(|h| h.id).collect();
        got.sort_unstable();
        let mut want: Vec<usize> = obstacles.iter().enumerate()
            .filter(|(_, o)| o.query(p).signed_distance_m.max(0.0) <= range).map(|(i, _)| i).collect();
        want.push(vid);
        want.sort_unstable();
        prop_assert_eq!(got, want);
        // Clearance is the minimum over everything.
        let virtual_sd = 0.5 * range - 2.0;
        let brute_min = obstacles.iter().map(|o| o.signed_distance(p)).fold(virtual_sd, f64::min);
        prop_assert!((world.clearance(p, 10.0) - brute_min).abs() < 1e-9);
    }

    #[test]
    fn queries_never_nan(px in -20.0f64..20.0, py in -20.0f64..20.0, r in 0.0f64..5.0, k in 0usize..6) {
        let sq = [Vec2::new(0.0, 0.0), Vec2::new(10.0, 0.0), Vec2::new(10.0, 10.0), Vec2::new(0.0, 10.0)];
        // Query points that coincide with centres, vertices and edges.
        let p = match k {
            0 => Vec2::new(px, py),
            1 => Vec2::new(1.0, 1.0),
            2 => sq[(px.abs() as usize) % 4],
            3 => Vec2::new(5.0, 0.0),
            4 => Vec2::new(5.0, 5.0),
            _ => Vec2::new(px.round(), 0.0),
        };
        let mut world = World::new(vec![
            Obstacle::circle(Vec2::new(1.0, 1.0), r, None),
            Obstacle::polygon(Polygon::new(sq.to_vec()).expect("square"), None),
            Obstacle::rect(Vec2::new(0.0, 0.0), Vec2::new(10.0, 10.0), None),
        ]);
        world.add_virtual_circle(p, 0.0);
        world.add_virtual_circle(p, f64::NAN);
        let mut hits = Vec::new();
        world.obstacles_near(p, 10.0, 100.0, &mut hits);
        prop_assert_eq!(hits.len(), 5);
        for h in &hits {
            prop_assert!(h.distance_m.is_finite() && h.distance_m >= 0.0);
            prop_assert!(h.closest.x.is_finite() && h.closest.y.is_finite());
            prop_assert!((h.away.norm() - 1.0).abs() < 1e-9);
        }
        prop_assert!(!world.clearance(p, 10.0).is_nan());
        hits.clear();
        world.obstacles_near(p, 10.0, f64::NAN, &mut hits);
        world.obstacles_near(Vec2::new(f64::NAN, 0.0), 10.0, 10.0, &mut hits);
        prop_assert!(hits.iter().all(|h| !h.distance_m.is_nan()));
    }
}

#[test]
fn concave_polygon_notch_is_outside() {
    // A U shape opening north: the notch between the arms is free air.
    let u = Polygon::new(vec![
        Vec2::new(0.0, 0.0),
        Vec2::new(0.0, 30.0),
        Vec2::new(30.0, 30.0),
        Vec2::new(30.0, 20.0),
        Vec2::new(10.0, 20.0),
        Vec2::new(10.0, 10.0),
        Vec2::new(30.0, 10.0),
        Vec2::new(30.0, 0.0),
    ])
    .expect("U is simple");
    let ob = Obstacle::polygon(u, Some(40.0));
    // In the notch, 5 m from both arms and 15 m north of its floor.
    let q = ob.query(Vec2::new(25.0, 15.0));
    assert!((q.signed_distance_m - 5.0).abs() < 1e-12);
    // Deep in the floor of the U: inside, nearest way out is south.
    let q = ob.query(Vec2::new(2.0, 15.0));
    assert!((q.signed_distance_m + 2.0).abs() < 1e-12);
    assert!((q.away - Vec2::new(-1.0, 0.0)).norm() < 1e-12);
    // In an arm: inside, out through the notch side or the outer side.
    let q = ob.query(Vec2::new(20.0, 8.0));
    assert!((q.signed_distance_m + 2.0).abs() < 1e-12);
    assert!((q.away - Vec2::new(0.0, 1.0)).norm() < 1e-12);
    // At 50 m cruise with 5 m clearance a 40 m U is flown over.
    let w = World::new(vec![ob]);
    assert_eq!(w.clearance(Vec2::new(2.0, 15.0), 50.0), f64::INFINITY);
    assert!((w.clearance(Vec2::new(2.0, 15.0), 30.0) + 2.0).abs() < 1e-12);
}

#[test]
fn bounds_cover_every_obstacle_and_follow_virtuals() {
    let mut w = World::new(vec![Obstacle::circle(Vec2::new(0.0, 0.0), 1.0, None)]);
    assert_eq!(w.bounds(), Some(Aabb::new(Vec2::new(-1.0, -1.0), Vec2::new(1.0, 1.0))));
    let id = w.add_virtual_circle(Vec2::new(10.0, 0.0), 2.0);
    assert_eq!(w.bounds(), Some(Aabb::new(Vec2::new(-1.0, -2.0), Vec2::new(12.0, 2.0))));
    w.remove_virtual(id);
    assert_eq!(w.bounds(), Some(Aabb::new(Vec2::new(-1.0, -1.0), Vec2::new(1.0, 1.0))));
    assert_eq!(w.obstacles().count(), 1);
}

#[test]
fn rasterize_inflates_and_respects_height() {
    let w = World::new(vec![
        Obstacle::rect(Vec2::new(10.0, 10.0), Vec2::new(20.0, 20.0), Some(60.0)),
        Obstacle::circle(Vec2::new(40.0, 40.0), 3.0, Some(10.0)),
    ]);
    let area = Aabb::new(Vec2::new(0.0, 0.0), Vec2::new(50.0, 50.0));
    let r = w.rasterize(area, 1.0, 30.0, 0.0);
    assert_eq!((r.rows, r.cols), (50, 50));
    // The box's 10 x 10 cells; the 10 m circle is flown over at 30 m.
    assert_eq!(r.occupied_count(), 100);
    let inflated = w.rasterize(area, 1.0, 30.0, 2.0);
    // Cell centres within 2 m of the box: a 14 x 14 square minus rounded corners.
    assert!(inflated.occupied_count() > 100 && inflated.occupied_count() < 196);
    assert!(inflated.is_occupied(8, 15) && !inflated.is_occupied(7, 15));
    // At 10 m the circle blocks too.
    assert!(w.rasterize(area, 1.0, 10.0, 0.0).is_occupied(40, 40));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 100, ..ProptestConfig::default() })]

    #[test]
    fn segment_clear_agrees_with_dense_sampling(
        (radii, jitter) in star_strategy(),
        ax in -60.0f64..60.0, ay in -60.0f64..60.0, bx in -60.0f64..60.0, by in -60.0f64..60.0,
        margin in 0.0f64..5.0,
    ) {
        let pts = star(Vec2::new(0.0, 0.0), &radii, &jitter);
        let w = World::new(vec![
            Obstacle::polygon(Polygon::new(pts).expect("simple"), None),
            Obstacle::circle(Vec2::new(40.0, -40.0), 8.0, None),
        ]);
        let (a, b) = (Vec2::new(ax, ay), Vec2::new(bx, by));
        let n = 4000;
        let min_sampled = (0..=n)
            .map(|k| w.clearance(a + (b - a) * (k as f64 / n as f64), 10.0))
            .fold(f64::INFINITY, f64::min);
        let step = (b - a).norm() / n as f64;
        let clear = w.segment_clear(a, b, 10.0, margin);
        // Sampling can only overestimate the true minimum, by under a step.
        if min_sampled < margin {
            prop_assert!(!clear);
        }
        if min_sampled > margin + step {
            prop_assert!(clear);
        }
    }
}
