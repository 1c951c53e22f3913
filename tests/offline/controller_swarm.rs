//! The swarm controller as a user sees it: the neighbour grid gives the same
//! setpoints as all pairs, setpoints are always finite, reconfiguration
//! behaves, and a closed loop over kinematic quadrotors arrives.

use proptest::prelude::*;
use swarmcore::frame::{Vec2, Vec3};
use swarmcore::quad::{Quad, QuadParams, QuadTarget};
use swarmcore::swarm::{
    ControllerParams, GroupPhase, GroupSpec, Setpoint, Swarm, SwarmError, TickMethod, UavState,
};
use swarmcore::world::{Obstacle, Polygon, World};

fn st(id: u32, x: f64, y: f64) -> UavState {
    UavState { id, pos: Vec3::new(x, y, -10.0), vel: Vec3::zeros() }
}

/// A deterministic scatter of `n` UAVs over a square of side `side_m`.
fn scatter(n: usize, side_m: f64, seed: u64) -> Vec<UavState> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut next = || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..n).map(|i| st(i as u32 + 1, next() * side_m, next() * side_m)).collect()
}

fn swarm_with_params(params: ControllerParams, world: World, states: &[UavState], k: usize) -> Swarm {
    let mut s = Swarm::new(params, world);
    let per = states.len().div_ceil(k);
    for (g, chunk) in states.chunks(per).enumerate() {
        s.add_group(GroupSpec {
            members: chunk.iter().map(|u| u.id).collect(),
            target: Vec2::new(90.0 - 30.0 * g as f64, 95.0),
            cruise_alt_m: 10.0,
        })
        .unwrap();
    }
    s
}

fn assert_close(a: &[Setpoint], b: &[Setpoint], tol: f64) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.id, y.id);
        assert!((x.pos - y.pos).norm() <= tol, "{:?} vs {:?}", x, y);
        assert!((x.vel - y.vel).norm() <= tol, "{:?} vs {:?}", x, y);
        let fu = (x.forces.uav - y.forces.uav).norm();
        assert!(
            fu <= tol * (1.0 + y.forces.uav.norm()),
            "uav force {:?} vs {:?}",
            x.forces.uav,
            y.forces.uav
        );
    }
}

#[test]
fn neighbour_grid_equals_all_pairs_reference() {
    let world = World::new(vec![Obstacle::circle(Vec2::new(50.0, 50.0), 8.0, None)]);
    let states = scatter(300, 120.0, 3);
    // Groups of 100: with their formations spread (the default), and by
    // the paper's law alone, where the virtual core is the sum of the
    // pairwise springs.
    let paper_law = ControllerParams { formation_spacing_m: 0.0, ..ControllerParams::default() };
    for params in [ControllerParams::default(), paper_law] {
        let spread = params.formation_spacing_m > 0.0;
        let mut grid = swarm_with_params(params, world.clone(), &states, 3);
        let mut all = grid.clone();
        all.set_method(TickMethod::AllPairs);
        let mut paper = grid.clone();
        paper.set_method(TickMethod::Paper);
        for k in 0..3 {
            let t = k as f64 * 0.1;
            let a = grid.tick(&states, t);
            let b = all.tick(&states, t);
            let c = paper.tick(&states, t);
            assert_eq!(a.len(), 300);
            assert_close(&a, &b, 1e-9);
            if !spread {
                // Virtual core vs the paper's pairwise springs: equal up to rounding.
                for (x, y) in a.iter().zip(&c) {
                    assert!((x.forces.core - y.forces.core).norm() <= 1e-7 * (1.0 + y.forces.core.norm()));
                }
            }
        }
    }
}

fn wild() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -50.0f64..50.0,
        1 => Just(0.0),
        1 => Just(f64::NAN),
        1 => prop::sample::select(vec![1e300, -1e300, f64::INFINITY, 30.0]),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn setpoints_are_always_finite(
        pts in prop::collection::vec((wild(), wild(), wild(), wild()), 1..12),
        t in 0.0f64..100.0,
    ) {
        // A wall the UAVs may be inside of, and coincident UAVs (0, 0).
        let wall = Polygon::new(vec![
            Vec2::new(10.0, -5.0), Vec2::new(20.0, -5.0), Vec2::new(20.0, 5.0), Vec2::new(10.0, 5.0),
        ]).unwrap();
        let world = World::new(vec![Obstacle::polygon(wall, None)]);
        let mut states: Vec<UavState> = pts.iter().enumerate()
            .map(|(i, (x, y, vx, vy))| UavState { id: i as u32, pos: Vec3::new(*x, *y, -10.0), vel: Vec3::new(*vx, *vy, 0.0) })
            .collect();
        states.push(st(100, 15.0, 0.0));
        states.push(st(101, 15.0, 0.0));
        let mut s = Swarm::new(ControllerParams::default(), world);
        s.add_group(GroupSpec { members: states.iter().map(|u| u.id).collect(), target: Vec2::new(40.0, 0.0), cruise_alt_m: 10.0 }).unwrap();
        for k in 0..3 {
            let sp = s.tick(&states, t + k as f64 * 0.1);
            prop_assert_eq!(sp.len(), states.len());
            for x in &sp {
                prop_assert!(x.pos.iter().all(|v| v.is_finite()) && x.vel.iter().all(|v| v.is_finite()), "{:?}", x);
                let f = x.forces;
                for v in [f.attraction, f.obstacle, f.uav, f.core] {
                    prop_assert!(v.x.is_finite() && v.y.is_finite());
                }
            }
        }
        let snap = serde_json::to_string(&s.snapshot());
        prop_assert!(snap.is_ok());
    }
}

#[test]
fn fail_removes_a_uav_from_its_core() {
    let states = vec![st(1, 0.0, 0.0), st(2, 6.0, 0.0), st(3, 0.0, 6.0), st(4, 6.0, 6.0)];
    let mut s = Swarm::new(ControllerParams::default(), World::default());
    let g = s
        .add_group(GroupSpec { members: vec![1, 2, 3, 4], target: Vec2::new(90.0, 90.0), cruise_alt_m: 10.0 })
        .unwrap();
    s.tick(&states, 0.0);
    let core = s.snapshot().groups[0].core;
    assert!((core - Vec2::new(3.0, 3.0)).norm() < 1e-9);
    s.fail(4).unwrap();
    let sp = s.tick(&states, 0.1);
    assert!(sp.iter().all(|x| x.id != 4), "a failed UAV gets no setpoint");
    let snap = s.snapshot();
    assert_eq!(snap.groups[0].members, vec![1, 2, 3]);
    assert!((snap.groups[0].core - Vec2::new(2.0, 2.0)).norm() < 1e-9);
    assert_eq!(s.group_of(4), None);
    assert_eq!(s.join(4, Some(g)), Err(SwarmError::UavFailed(4)));
}

#[test]
fn dispatch_forms_a_new_group_with_its_own_core_and_target() {
    let states = vec![st(1, 0.0, 0.0), st(2, 6.0, 0.0), st(3, 0.0, 6.0), st(4, 6.0, 6.0)];
    let mut s = Swarm::new(ControllerParams::default(), World::default());
    let g = s
        .add_group(GroupSpec { members: vec![1, 2, 3, 4], target: Vec2::new(90.0, 90.0), cruise_alt_m: 12.0 })
        .unwrap();
    s.tick(&states, 0.0);
    let d = s.dispatch(&[3, 4], Vec2::new(90.0, 0.0)).unwrap();
    assert_ne!(d, g);
    s.tick(&states, 0.1);
    let snap = s.snapshot();
    let gd = snap.groups.iter().find(|x| x.id == d).unwrap();
    let go = snap.groups.iter().find(|x| x.id == g).unwrap();
    assert_eq!(gd.members, vec![3, 4]);
    assert_eq!(go.members, vec![1, 2]);
    assert!((gd.core - Vec2::new(3.0, 6.0)).norm() < 1e-9);
    assert!((go.core - Vec2::new(3.0, 0.0)).norm() < 1e-9);
    assert_eq!(gd.target, Vec2::new(90.0, 0.0));
    assert_eq!(gd.cruise_alt_m, 12.0);
    assert_eq!(s.dispatch(&[99], Vec2::new(1.0, 1.0)), Err(SwarmError::UnknownUav(99)));
    assert!(matches!(s.dispatch(&[1], Vec2::new(f64::NAN, 1.0)), Err(SwarmError::Invalid(_))));
}

#[test]
fn a_joining_uav_does_not_move_the_core_until_it_arrives() {
    let mut states = vec![st(1, 0.0, 0.0), st(2, 5.0, 0.0), st(3, 2.5, 4.0), st(4, -60.0, -60.0)];
    let mut s = Swarm::new(ControllerParams::default(), World::default());
    let g = s
        .add_group(GroupSpec { members: vec![1, 2, 3], target: Vec2::new(200.0, 200.0), cruise_alt_m: 10.0 })
        .unwrap();
    s.tick(&states, 0.0);
    let core0 = s.snapshot().groups[0].core;
    assert_eq!(s.join(4, None), Ok(g));
    let sp = s.tick(&states, 0.1);
    let snap = s.snapshot();
    assert!((snap.groups[0].core - core0).norm() < 1e-9, "the joiner must not pull the core");
    assert_eq!(snap.groups[0].joining, vec![4]);
    assert_eq!(snap.groups[0].phase, GroupPhase::Forming);
    // It is pulled toward the core, and the members are not pulled back to it.
    let j = sp.iter().find(|x| x.id == 4).unwrap();
    assert!(j.forces.core.dot(&(core0 - Vec2::new(-60.0, -60.0))) > 0.0);
    for x in sp.iter().filter(|x| x.id != 4) {
        assert!(x.forces.core.norm() < 20.0);
    }
    // Once within the formation radius it counts.
    states[3] = st(4, core0.x + 2.0, core0.y - 2.0);
    s.tick(&states, 0.2);
    s.tick(&states, 0.3);
    let snap = s.snapshot();
    assert!(snap.groups[0].joining.is_empty());
    assert!((snap.groups[0].core - core0).norm() > 0.1);
}

#[test]
fn operations_on_unknown_ids_are_errors() {
    let mut s = Swarm::new(ControllerParams::default(), World::default());
    assert_eq!(s.fail(7), Err(SwarmError::UnknownUav(7)));
    assert_eq!(s.release(7), Err(SwarmError::UnknownUav(7)));
    assert_eq!(s.join(7, None), Err(SwarmError::UnknownUav(7)));
    assert_eq!(s.set_target(3, Vec2::new(1.0, 1.0)), Err(SwarmError::UnknownGroup(3)));
    assert_eq!(s.has_arrived(3), Err(SwarmError::UnknownGroup(3)));
    s.register(7);
    assert_eq!(s.join(7, Some(3)), Err(SwarmError::UnknownGroup(3)));
    assert!(matches!(s.join(7, None), Err(SwarmError::Invalid(_))));
    assert!(s.add_group(GroupSpec { members: vec![], target: Vec2::zeros(), cruise_alt_m: 10.0 }).is_err());
}

#[test]
fn release_stops_setpoints_and_set_target_retargets() {
    let states = vec![st(1, 0.0, 0.0), st(2, 6.0, 0.0)];
    let mut s = Swarm::new(ControllerParams::default(), World::default());
    let g = s
        .add_group(GroupSpec { members: vec![1, 2], target: Vec2::new(90.0, 0.0), cruise_alt_m: 10.0 })
        .unwrap();
    s.release(2).unwrap();
    let sp = s.tick(&states, 0.0);
    assert_eq!(sp.len(), 1);
    assert_eq!(sp[0].id, 1);
    // The released UAV still repels (safety knows no groups).
    assert!(sp[0].forces.uav.x < 0.0);
    s.set_target(g, Vec2::new(-90.0, 0.0)).unwrap();
    let sp = s.tick(&states, 0.1);
    assert!(sp[0].forces.attraction.x < 0.0);
    assert_eq!(s.join(2, Some(g)), Ok(g));
    assert_eq!(s.tick(&states, 0.2).len(), 2);
}

struct Run {
    arrived_at_s: Option<f64>,
    min_separation_m: f64,
    min_clearance_m: f64,
    final_spacing_m: f64,
}

/// Closed loop over kinematic quadrotors at 10 Hz.
fn fly(mut s: Swarm, starts: &[(u32, Vec2)], max_s: f64) -> Run {
    // Clearance to the static obstacles (a UAV sits inside a fill it just placed).
    let statics = s.world().clone();
    let dt = 0.1;
    let mut quads: Vec<(u32, Quad)> = starts
        .iter()
        .map(|(id, p)| (*id, Quad::new(QuadParams::default(), Vec3::new(p.x, p.y, -10.0))))
        .collect();
    let mut run = Run {
        arrived_at_s: None,
        min_separation_m: f64::INFINITY,
        min_clearance_m: f64::INFINITY,
        final_spacing_m: 0.0,
    };
    let steps = (max_s / dt) as usize;
    for k in 0..steps {
        let t = k as f64 * dt;
        let states: Vec<UavState> =
            quads.iter().map(|(id, q)| UavState { id: *id, pos: q.pos, vel: q.vel }).collect();
        let sp = s.tick(&states, t);
        for x in &sp {
            if let Some((_, q)) = quads.iter_mut().find(|(id, _)| *id == x.id) {
                q.step(&QuadTarget::PositionVelocity(x.pos, x.vel), dt);
            }
        }
        if t > 10.0 {
            for i in 0..quads.len() {
                for j in i + 1..quads.len() {
                    run.min_separation_m =
                        run.min_separation_m.min((quads[i].1.pos - quads[j].1.pos).xy().norm());
                }
            }
        }
        for (_, q) in &quads {
            run.min_clearance_m = run.min_clearance_m.min(statics.clearance(q.pos.xy(), 10.0));
        }
        if s.all_arrived() {
            run.arrived_at_s = Some(t);
            break;
        }
    }
    let n = quads.len();
    let mut sum = 0.0;
    let mut cnt = 0;
    for i in 0..n {
        for j in i + 1..n {
            sum += (quads[i].1.pos - quads[j].1.pos).xy().norm();
            cnt += 1;
        }
    }
    run.final_spacing_m = if cnt > 0 { sum / cnt as f64 } else { 0.0 };
    run
}

#[test]
fn three_uavs_arrive_in_open_space_in_formation() {
    let mut s = Swarm::new(ControllerParams::default(), World::default());
    s.add_group(GroupSpec { members: vec![1, 2, 3], target: Vec2::new(95.0, 97.0), cruise_alt_m: 10.0 })
        .unwrap();
    let r = fly(s, &[(1, Vec2::new(0.0, 0.0)), (2, Vec2::new(0.5, 0.0)), (3, Vec2::new(0.0, 0.5))], 200.0);
    let t = r.arrived_at_s.expect("the group arrives");
    // 136 m at <= 4 m/s: at least 34 s, and not absurdly longer.
    assert!(t > 30.0 && t < 90.0, "arrived at {t} s");
    // Never closer than the safety distance (2 m); the paper's ~5 m at rest.
    assert!(r.min_separation_m > 2.5, "min separation {}", r.min_separation_m);
    assert!(r.final_spacing_m > 4.0 && r.final_spacing_m < 6.5, "spacing {}", r.final_spacing_m);
}

#[test]
fn a_group_flies_around_an_obstacle_without_touching_it() {
    let world = World::new(vec![Obstacle::circle(Vec2::new(50.0, 48.0), 10.0, None)]);
    let mut s = Swarm::new(ControllerParams::default(), world);
    s.add_group(GroupSpec { members: vec![1, 2, 3], target: Vec2::new(95.0, 97.0), cruise_alt_m: 10.0 })
        .unwrap();
    let r = fly(s, &[(1, Vec2::new(0.0, 0.0)), (2, Vec2::new(2.0, 0.0)), (3, Vec2::new(0.0, 2.0))], 300.0);
    assert!(r.arrived_at_s.is_some(), "the group arrives");
    assert!(r.min_clearance_m > 0.5, "clearance {}", r.min_clearance_m);
    assert!(r.min_separation_m > 2.0, "min separation {}", r.min_separation_m);
}

/// A U-shaped trap opening toward the start, the goal behind it.
fn trap_world() -> World {
    let u = Polygon::new(vec![
        Vec2::new(40.0, 35.0),
        Vec2::new(65.0, 35.0),
        Vec2::new(65.0, 65.0),
        Vec2::new(40.0, 65.0),
        Vec2::new(40.0, 60.0),
        Vec2::new(60.0, 60.0),
        Vec2::new(60.0, 40.0),
        Vec2::new(40.0, 40.0),
    ])
    .unwrap();
    World::new(vec![Obstacle::polygon(u, None)])
}

#[test]
fn backtracking_filling_escapes_a_concave_trap() {
    let goal = Vec2::new(90.0, 50.0);
    let off = ControllerParams { fill: false, ..ControllerParams::default() };
    let mut s = Swarm::new(off, trap_world());
    s.add_group(GroupSpec { members: vec![1], target: goal, cruise_alt_m: 10.0 }).unwrap();
    let stuck = fly(s, &[(1, Vec2::new(10.0, 50.0))], 250.0);
    assert!(stuck.arrived_at_s.is_none(), "without filling the UAV stays trapped");

    let mut s = Swarm::new(ControllerParams::default(), trap_world());
    s.add_group(GroupSpec { members: vec![1], target: goal, cruise_alt_m: 10.0 }).unwrap();
    let free = fly(s, &[(1, Vec2::new(10.0, 50.0))], 600.0);
    assert!(free.arrived_at_s.is_some(), "with filling it escapes and arrives");
    assert!(free.min_clearance_m > 0.5, "clearance {}", free.min_clearance_m);
}

#[test]
fn snapshot_serialises_groups_phases_and_memberships() {
    let states = vec![st(1, 0.0, 0.0), st(2, 6.0, 0.0), st(5, 50.0, 50.0)];
    let mut s = Swarm::new(ControllerParams::default(), World::default());
    s.add_group(GroupSpec { members: vec![1, 2], target: Vec2::new(3.0, 1.0), cruise_alt_m: 10.0 }).unwrap();
    s.tick(&states, 0.0);
    let v = serde_json::to_value(s.snapshot()).unwrap();
    assert_eq!(v["groups"][0]["phase"], "arrived");
    assert_eq!(v["groups"][0]["members"], serde_json::json!([1, 2]));
    assert_eq!(v["uavs"][2]["id"], 5);
    assert_eq!(v["uavs"][2]["status"], "idle");
    assert!(s.has_arrived(1).unwrap());
}

#[test]
fn kmeans_groups_split_two_bases_and_stay_stable() {
    let mut states: Vec<UavState> = (0..4).map(|i| st(i + 1, i as f64 * 3.0, 0.0)).collect();
    states.extend((0..4).map(|i| st(i + 11, 200.0 + i as f64 * 3.0, 0.0)));
    let p = ControllerParams { recluster_period_s: 1.0, ..ControllerParams::default() };
    let mut s = Swarm::new(p, World::default());
    let ids = s
        .add_groups_kmeans(&states, &[(Vec2::new(0.0, 300.0), 10.0), (Vec2::new(200.0, 300.0), 15.0)])
        .unwrap();
    assert_eq!(ids.len(), 2);
    let g_near = s.group_of(1).unwrap();
    assert_eq!(g_near, ids[0], "the cluster at the origin takes the target above it");
    assert!((2..=4).all(|u| s.group_of(u) == Some(g_near)));
    assert!((11..=14).all(|u| s.group_of(u) == Some(ids[1])));
    for k in 0..30 {
        s.tick(&states, k as f64 * 0.1);
    }
    assert!((1..=4).all(|u| s.group_of(u) == Some(ids[0])), "labels stay stable across re-clustering");
    assert!((11..=14).all(|u| s.group_of(u) == Some(ids[1])));
}
