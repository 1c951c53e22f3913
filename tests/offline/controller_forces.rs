//! The force laws: virtual core == pairwise springs, antisymmetric
//! repulsion, finiteness everywhere, and the paper's static-equilibrium
//! spacing (3.00 m from the core for three UAVs, 2.60 for two, 3.29 for four).

use proptest::prelude::*;
use swarmcore::apf;
use swarmcore::frame::Vec2;
use swarmcore::swarm::ControllerParams;
use swarmcore::world::ObstacleHit;

fn finite(v: Vec2) -> bool {
    v.x.is_finite() && v.y.is_finite()
}

fn coord() -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => -200.0f64..200.0,
        1 => Just(0.0),
        1 => prop::num::f64::ANY,
        1 => prop::sample::select(vec![1e300, -1e300, 1e-300, f64::MAX, f64::MIN_POSITIVE]),
    ]
}

fn point() -> impl Strategy<Value = Vec2> {
    (coord(), coord()).prop_map(|(x, y)| Vec2::new(x, y))
}

proptest! {
    #[test]
    fn core_term_equals_sum_of_pairwise_springs(
        pts in prop::collection::vec((-500.0f64..500.0, -500.0f64..500.0), 1..12),
        xi in 0.01f64..10.0,
    ) {
        let pts: Vec<Vec2> = pts.into_iter().map(|(x, y)| Vec2::new(x, y)).collect();
        let core = apf::centroid(&pts).unwrap();
        for q in &pts {
            let a = apf::core_attraction(*q, core, pts.len(), xi);
            let b = apf::pairwise_attraction(*q, &pts, xi);
            prop_assert!((a - b).norm() <= 1e-9 * (1.0 + b.norm()), "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn uav_repulsion_is_antisymmetric(a in point(), b in point(), i in 0u32..50, j in 0u32..50) {
        prop_assume!(i != j);
        let fa = apf::uav_repulsion(a, b, i, j, 1518.0, 10.0);
        let fb = apf::uav_repulsion(b, a, j, i, 1518.0, 10.0);
        prop_assert!(finite(fa) && finite(fb));
        prop_assert!((fa + fb).norm() <= 1e-9 * (1.0 + fa.norm()), "{fa:?} {fb:?}");
    }

    #[test]
    fn every_force_is_finite(
        q in point(), goal in point(), other in point(), closest in point(), away in point(),
        d in coord(), core in point(), n in 0usize..100,
    ) {
        let p = ControllerParams::default();
        prop_assert!(finite(apf::goal_attraction(q, goal, p.xi_goal, 4.0, p.goal_saturation_m)));
        let hit = ObstacleHit { id: 0, distance_m: d, closest, away, is_virtual: false };
        prop_assert!(finite(apf::obstacle_repulsion(q, &hit, goal, p.eta_obstacle, p.rho0_obstacle_m, p.sigma, p.goal_factor_m)));
        prop_assert!(finite(apf::uav_repulsion(q, other, 1, 2, p.eta_uav, p.rho0_uav_m)));
        prop_assert!(finite(apf::uav_repulsion(q, q, 1, 2, p.eta_uav, p.rho0_uav_m)));
        prop_assert!(finite(apf::core_attraction(q, core, n, p.xi_core)));
        prop_assert!(finite(apf::pairwise_attraction(q, &[other, core, q], p.xi_core)));
        let (g, grad) = apf::goal_factor(q, goal, p.sigma, p.goal_factor_m);
        prop_assert!(g.is_finite() && finite(grad));
    }

    #[test]
    fn inside_an_obstacle_pushes_out(depth in 0.0f64..5.0, ax in -1.0f64..1.0, ay in -1.0f64..1.0) {
        let away = Vec2::new(ax, ay);
        prop_assume!(away.norm() > 0.1);
        let away = away / away.norm();
        let q = Vec2::new(3.0, 4.0);
        let hit = ObstacleHit { id: 0, distance_m: 0.0, closest: q + away * depth, away, is_virtual: false };
        let f = apf::obstacle_repulsion(q, &hit, Vec2::new(500.0, 500.0), 2000.0, 10.0, 2.0, 10.0);
        prop_assert!(finite(f));
        prop_assert!(f.dot(&away) > 0.0);
    }
}

/// Iterates core attraction + inter-UAV repulsion to rest and returns the
/// mean distance to the core and the minimum pairwise distance.
fn equilibrium(n: usize) -> (f64, f64) {
    let p = ControllerParams::default();
    let mut q: Vec<Vec2> = (0..n)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / n as f64 + 0.3;
            Vec2::new(a.cos(), a.sin()) * (1.0 + 0.3 * i as f64)
        })
        .collect();
    for _ in 0..20_000 {
        let core = apf::centroid(&q).unwrap();
        let f: Vec<Vec2> = (0..n)
            .map(|i| {
                let mut f = apf::core_attraction(q[i], core, n, p.xi_core);
                for j in 0..n {
                    if j != i {
                        f += apf::uav_repulsion(q[i], q[j], i as u32, j as u32, p.eta_uav, p.rho0_uav_m);
                    }
                }
                f
            })
            .collect();
        for i in 0..n {
            q[i] += apf::cap_norm(f[i], 50.0) * 0.01;
        }
    }
    let core = apf::centroid(&q).unwrap();
    let mean = q.iter().map(|x| (x - core).norm()).sum::<f64>() / n as f64;
    let mut min = f64::INFINITY;
    for i in 0..n {
        for j in i + 1..n {
            min = min.min((q[i] - q[j]).norm());
        }
    }
    (mean, min)
}

#[test]
fn three_uavs_rest_3_00_m_from_core_5_2_m_apart() {
    let (r, d) = equilibrium(3);
    assert!((r - 3.00).abs() <= 0.03, "distance to core {r}");
    assert!((d - 5.2).abs() <= 0.06, "spacing {d}");
}

#[test]
fn two_uavs_rest_2_60_m_from_core() {
    let (r, _) = equilibrium(2);
    assert!((r - 2.60).abs() <= 0.026, "distance to core {r}");
}

#[test]
fn four_uavs_rest_3_29_m_from_core() {
    let (r, _) = equilibrium(4);
    assert!((r - 3.29).abs() <= 0.033, "distance to core {r}");
}

#[test]
fn default_params_have_no_warnings_at_10_hz_and_a_big_step_is_flagged() {
    let p = ControllerParams::default();
    assert!(p.warnings(0.1).is_empty(), "{:?}", p.warnings(0.1));
    let w = p.warnings(5.0);
    assert!(w.iter().any(|s| s.contains("eq. 34")), "{w:?}");
    assert!(!p.warnings(f64::NAN).is_empty());
}

#[test]
fn params_reject_unknown_keys_and_fill_defaults() {
    let p: ControllerParams = toml::from_str("eta_uav = 1000.0\nfill = false").unwrap();
    assert_eq!(p.eta_uav, 1000.0);
    assert!(!p.fill);
    assert_eq!(p.rho0_uav_m, 10.0);
    assert!(toml::from_str::<ControllerParams>("eta_uvv = 1.0").is_err());
}
