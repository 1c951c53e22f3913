//! A swarm, not a trio: one group of 10, 30, 100 and 200 UAVs from a field
//! of bases 5 m apart across each of the paper's maps (the irregular
//! obstacles, the concave trap, the 1 km urban map), offline. Every UAV
//! arrives, no pair comes within the collision distance and no UAV touches
//! an obstacle, and a group of 100 takes at most twice as long as a group
//! of 3 over the same field. The scenarios are `swarmcore experiments
//! scale`'s (seed 1; docs/RELIABILITY.md has five seeds).

use std::path::PathBuf;
use swarmcore::report::Summary;
use swarmcore::sim::scale::{ScaleMap, ScaleRun, SCALE_MAPS};
use swarmcore::sim::{run, SimRunOptions};

fn maps() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/maps"))
}

fn fly(map: ScaleMap, n: usize, min_separation_m: Option<f64>) -> Summary {
    let r = ScaleRun { map, n, seed: 1, min_separation_m };
    let s = r.scenario(&maps()).unwrap_or_else(|e| panic!("{}: {e}", r.slug()));
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let opts = SimRunOptions { write_state: false, plots: false, progress: false };
    run(&s, dir.path(), &opts).unwrap_or_else(|e| panic!("{}: {e}", r.slug()))
}

/// Every UAV arrived and stayed, nothing collided.
fn assert_arrived(map: &str, n: usize, m: &Summary) {
    let arrived = m.uavs.iter().filter(|u| u.arrived).count();
    assert!(
        m.success && arrived == n,
        "{map}, {n} UAVs: success {}, {arrived}/{n} arrived, arrival {:?} s, closest pair {:?}, \
         closest obstacle {:?}, stalls {}, fills {}",
        m.success,
        m.time_to_arrive_s,
        m.min_separation,
        m.min_obstacle_clearance,
        m.stalls,
        m.fills_placed
    );
}

fn map(name: &str) -> ScaleMap {
    SCALE_MAPS.iter().copied().find(|m| m.name == name).unwrap_or_else(|| panic!("no map {name}"))
}

fn every_size_arrives(name: &str) {
    let m = map(name);
    let three = fly(m, 3, None);
    assert_arrived(name, 3, &three);
    for n in [10, 30, 100, 200] {
        let s = fly(m, n, None);
        assert_arrived(name, n, &s);
        if n == 100 {
            let (t3, t100) =
                (three.time_to_arrive_s.unwrap_or(f64::NAN), s.time_to_arrive_s.unwrap_or(f64::NAN));
            assert!(t100 <= 2.0 * t3, "{name}: 100 UAVs arrive in {t100:.0} s, 3 in {t3:.0} s");
        }
    }
}

#[test]
fn groups_of_10_to_200_cross_the_irregular_field() {
    every_size_arrives("irregular");
}

#[test]
fn groups_of_10_to_200_pass_the_concave_trap() {
    every_size_arrives("concave");
}

#[test]
fn groups_of_10_to_200_cross_the_urban_map() {
    every_size_arrives("urban");
}

/// With the live minimum (3 m, what `[safety] min_separation_m = 3`
/// flies at, less its 1 m margin): every UAV arrives, and no pair comes
/// within 2.5 m (the worst of docs/RELIABILITY.md's five seeds is 2.81 m).
#[test]
fn groups_of_30_and_100_keep_the_live_separation() {
    for name in ["irregular", "concave", "urban"] {
        for n in [30, 100] {
            let s = fly(map(name), n, Some(3.0));
            assert_arrived(name, n, &s);
            let closest = s.min_separation.as_ref().map_or(f64::INFINITY, |x| x.distance_m);
            assert!(closest >= 2.5, "{name}, {n} UAVs at a 3 m minimum: closest pair {closest:.2} m");
        }
    }
}
