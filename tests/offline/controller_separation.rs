//! Safety distance in closed loop at flight speed: the controller drives
//! kinematic quadrotors (`quad`, with its 0.3 s response lag and its
//! acceleration cap) and no pair of UAVs may ever come closer than
//! `min_separation_m`, from the first tick on, whatever the obstacles
//! squeeze them into.

use swarmcore::frame::{Vec2, Vec3};
use swarmcore::quad::{Quad, QuadParams, QuadTarget};
use swarmcore::swarm::{ControllerParams, GroupSpec, Swarm, UavState};
use swarmcore::world::{Obstacle, World};

/// Closest pair and whether every group arrived, flying `max_s` seconds at a
/// 0.05 s physics step and a 10 Hz controller (the offline sim's rates).
/// `idle` UAVs hover where they are: in no group, never commanded.
fn fly(mut s: Swarm, starts: &[(u32, Vec2)], idle: &[(u32, Vec2)], max_s: f64) -> (f64, bool) {
    let step_s = 0.05;
    let mut quads: Vec<(u32, Quad, QuadTarget)> = starts
        .iter()
        .chain(idle)
        .map(|(id, p)| {
            let pos = Vec3::new(p.x, p.y, -10.0);
            (*id, Quad::new(QuadParams::default(), pos), QuadTarget::Position(pos))
        })
        .collect();
    let mut min_sep = f64::INFINITY;
    let steps = (max_s / step_s) as usize;
    for k in 0..steps {
        if k % 2 == 0 {
            let states: Vec<UavState> =
                quads.iter().map(|(id, q, _)| UavState { id: *id, pos: q.pos, vel: q.vel }).collect();
            for sp in s.tick(&states, k as f64 * step_s) {
                if let Some(x) = quads.iter_mut().find(|x| x.0 == sp.id) {
                    x.2 = QuadTarget::PositionVelocity(sp.pos, sp.vel);
                }
            }
            if s.all_arrived() {
                return (min_sep, true);
            }
        }
        for (_, q, t) in quads.iter_mut() {
            q.step(t, step_s);
        }
        for i in 0..quads.len() {
            for j in i + 1..quads.len() {
                min_sep = min_sep.min((quads[i].1.pos - quads[j].1.pos).xy().norm());
            }
        }
    }
    (min_sep, s.all_arrived())
}

fn fast() -> ControllerParams {
    ControllerParams { v_max_mps: 4.5, ..ControllerParams::default() }
}

/// The demo's map (the paper's irregular obstacles) at 4.5 m/s: the members
/// squeeze past the obstacles on the diagonal. Before the braking law used
/// the response lag and the neighbour's velocity, they passed within 0.1 m.
#[test]
fn three_uavs_at_4_5_mps_past_the_irregular_obstacles_keep_min_separation() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/maps/irregular.toml");
    let world = World::from_toml_file(&path, None).expect("the irregular map loads");
    let p = fast();
    let min = p.min_separation_m;
    let mut s = Swarm::new(p, world);
    s.add_group(GroupSpec { members: vec![1, 2, 3], target: Vec2::new(95.0, 97.0), cruise_alt_m: 10.0 })
        .expect("group");
    let (sep, arrived) =
        fly(s, &[(1, Vec2::new(0.0, 0.0)), (2, Vec2::new(3.0, 0.0)), (3, Vec2::new(0.0, 3.0))], &[], 200.0);
    assert!(arrived, "the group arrives");
    assert!(sep >= min, "closest pair {sep:.3} m < min_separation_m {min} m");
}

/// A 12 m gap between two buildings, straight on the way, at 4.5 m/s: the
/// formation (about 5 m across) must funnel through it without any pair
/// closing below the safety distance.
#[test]
fn three_uavs_at_4_5_mps_through_a_gap_keep_min_separation() {
    let world = World::new(vec![
        Obstacle::rect(Vec2::new(30.0, -40.0), Vec2::new(40.0, -6.0), None),
        Obstacle::rect(Vec2::new(30.0, 6.0), Vec2::new(40.0, 40.0), None),
    ]);
    let p = fast();
    let min = p.min_separation_m;
    let mut s = Swarm::new(p, world);
    s.add_group(GroupSpec { members: vec![1, 2, 3], target: Vec2::new(80.0, 0.0), cruise_alt_m: 10.0 })
        .expect("group");
    let (sep, arrived) =
        fly(s, &[(1, Vec2::new(0.0, -3.0)), (2, Vec2::new(0.0, 3.0)), (3, Vec2::new(-3.0, 0.0))], &[], 200.0);
    assert!(arrived, "the group arrives");
    assert!(sep >= min, "closest pair {sep:.3} m < min_separation_m {min} m");
}

/// A UAV of no group hovers on the group's straight path: safety knows no
/// groups, and it cannot give way, so the group alone must keep clear of it.
#[test]
fn a_group_at_4_5_mps_keeps_min_separation_from_an_idle_uav_in_its_path() {
    let p = fast();
    let min = p.min_separation_m;
    let mut s = Swarm::new(p, World::default());
    s.add_group(GroupSpec { members: vec![1, 2, 3], target: Vec2::new(100.0, 0.0), cruise_alt_m: 10.0 })
        .expect("group");
    let (sep, arrived) = fly(
        s,
        &[(1, Vec2::new(0.0, -2.5)), (2, Vec2::new(0.0, 2.5)), (3, Vec2::new(-3.0, 0.0))],
        &[(9, Vec2::new(50.0, 0.0))],
        200.0,
    );
    assert!(arrived, "the group arrives");
    assert!(sep >= min, "closest pair {sep:.3} m < min_separation_m {min} m");
}
