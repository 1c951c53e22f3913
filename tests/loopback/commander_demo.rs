//! The demo mission end to end over loopback UDP against the built-in
//! autopilots (3 vehicles, different homes), on a sped-up shared clock:
//! a clean flight, a link cut halfway, a PX4-like fleet, and one group of
//! 30 from a field of bases.

use swarmcore::api::status::MissionEventKind;
use swarmcore::autopilot::Autopilot;
use swarmcore::demo::{self, DemoFault, DemoOptions, DemoReport};
use swarmcore::report::TickRecord;

const SPEEDUP: f64 = 5.0;
/// ArduCopter LOITER.
const AP_LOITER: u32 = 5;
/// PX4 AUTO.LOITER: main mode 4, sub mode 3.
const PX4_AUTO_LOITER: u32 = (4 << 16) | (3 << 24);

fn options(dir: &std::path::Path) -> DemoOptions {
    let mut o = DemoOptions::new(dir.to_path_buf());
    o.speedup = SPEEDUP;
    o.status_line = false;
    o.api = None;
    o.max_mission_s = 200.0;
    o
}

async fn fly(o: DemoOptions) -> DemoReport {
    let wall_limit = std::time::Duration::from_secs(120);
    tokio::time::timeout(wall_limit, demo::run(o)).await.expect("demo within 120 s wall").expect("demo runs")
}

fn assert_all_hold(rep: &DemoReport, hold_mode: u32, expect: &[u8]) {
    for id in expect {
        let (_, mode, armed) = rep.final_modes.iter().find(|(s, ..)| s == id).copied().expect("vehicle");
        assert_eq!(mode, hold_mode, "UAV {id} should be in its hold mode after shutdown, is in {mode}");
        assert!(armed, "UAV {id} should still be flying (armed) in hold mode");
    }
    for (id, ok, detail) in &rep.run.shutdown {
        assert!(*ok, "UAV {id}: {detail}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn demo_mission_arrives_without_separation_breach_and_ends_in_loiter() {
    let dir = tempfile::tempdir().unwrap();
    let mut o = options(dir.path());
    o.fault = DemoFault::None;
    let rep = fly(o).await;
    assert!(rep.completed, "mission did not complete: {:?}", rep.run.status.mission);
    let s = rep.run.summary.as_ref().expect("summary");
    assert_eq!(s.uavs.len(), 3);
    for u in &s.uavs {
        assert!(u.arrived, "UAV {} did not arrive: {:?}", u.id, u.final_distance_to_target_m);
    }
    assert_eq!(rep.run.status.mission.separation_breaches, 0, "breaches: {:?}", rep.run.events);
    let min = s.min_separation.as_ref().expect("pairs").distance_m;
    assert!(min >= 3.0, "closest pair {min} m is under the 3 m minimum separation");
    assert!(!s.collision);
    assert_all_hold(&rep, AP_LOITER, &[1, 2, 3]);
    for f in ["mission.tlog", "state.jsonl", "events.jsonl", "summary.json", "trajectories.svg"] {
        let m = std::fs::metadata(dir.path().join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(m.len() > 0, "{f} is empty");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn link_cut_halfway_fails_the_vehicle_and_the_rest_regroup_in_one_tick_and_arrive() {
    let dir = tempfile::tempdir().unwrap();
    let mut o = options(dir.path());
    o.fault = DemoFault::CutHalfway(3);
    o.plots = false;
    let rep = fly(o).await;
    assert!(rep.cut_at_s.is_some(), "the link was never cut");
    assert!(rep.completed, "mission did not complete: {:?}", rep.run.status.mission);
    let lost = rep
        .run
        .events
        .iter()
        .find(|e| e.kind == MissionEventKind::Lost && e.uav == Some(3))
        .expect("UAV 3 reported lost");
    let cut = rep.cut_at_s.unwrap_or_default();
    assert!(lost.t_s - cut <= 3.0 / 1.0 + 1.0, "lost {:.1} s after the cut", lost.t_s - cut);
    // The first tick that noticed (stale telemetry or lost link) already
    // flies the group around the two others.
    let noticed = rep
        .run
        .events
        .iter()
        .find(|e| (e.kind == MissionEventKind::Stale || e.kind == MissionEventKind::Lost) && e.uav == Some(3))
        .map(|e| e.t_s)
        .unwrap_or(lost.t_s);
    let text = std::fs::read_to_string(dir.path().join("state.jsonl")).unwrap();
    let recs: Vec<TickRecord> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let at = recs.iter().find(|r| r.t_s >= noticed - 1e-9).expect("a tick at detection");
    assert!((at.t_s - noticed).abs() < 1e-6, "no record at the detecting tick");
    let g = at.groups.iter().find(|g| g.members.contains(&1)).expect("group of UAV 1");
    assert_eq!(g.members, vec![1, 2], "the detecting tick still counts UAV 3 in the group");
    let c =
        at.uavs.iter().filter(|u| u.id == 1 || u.id == 2).map(|u| u.pos.xy()).sum::<nalgebra::Vector2<f64>>()
            / 2.0;
    assert!((g.core - c).norm() < 1.0, "core {:?} is not the centroid of UAVs 1 and 2 {:?}", g.core, c);
    let s = rep.run.summary.as_ref().expect("summary");
    for id in [1, 2] {
        let u = s.uavs.iter().find(|u| u.id == id).expect("uav");
        assert!(u.arrived, "UAV {id} did not arrive");
    }
    assert_eq!(rep.run.status.mission.separation_breaches, 0, "breaches: {:?}", rep.run.events);
    assert_all_hold(&rep, AP_LOITER, &[1, 2]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_like_fleet_flies_the_same_mission_and_ends_in_auto_loiter() {
    let dir = tempfile::tempdir().unwrap();
    let mut o = options(dir.path());
    o.autopilot = Autopilot::Px4;
    o.fault = DemoFault::None;
    o.plots = false;
    let rep = fly(o).await;
    assert!(rep.completed, "mission did not complete: {:?}", rep.run.status.mission);
    let s = rep.run.summary.as_ref().expect("summary");
    for u in &s.uavs {
        assert!(u.arrived, "UAV {} did not arrive", u.id);
    }
    assert!(rep.run.status.vehicles.iter().all(|v| v.autopilot == "px4"));
    assert_eq!(rep.run.status.mission.separation_breaches, 0);
    assert_all_hold(&rep, PX4_AUTO_LOITER, &[1, 2, 3]);
}

/// A swarm, live: 30 built-in vehicles from a field of bases 5 m apart fly
/// the demo's field as one group (three clusters), every one arrives, and
/// no pair comes within the 3 m minimum separation.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_group_of_30_arrives_without_separation_breach() {
    let dir = tempfile::tempdir().unwrap();
    let mut o = options(dir.path());
    o.fault = DemoFault::None;
    o.vehicles = 30;
    o.max_mission_s = 400.0;
    let wall_limit = std::time::Duration::from_secs(240);
    let rep = tokio::time::timeout(wall_limit, demo::run(o))
        .await
        .expect("demo within 240 s wall")
        .expect("demo runs");
    assert!(rep.completed, "mission did not complete: {:?}", rep.run.status.mission);
    let s = rep.run.summary.as_ref().expect("summary");
    assert_eq!(s.uavs.len(), 30);
    let arrived = s.uavs.iter().filter(|u| u.arrived).count();
    assert_eq!(arrived, 30, "{arrived} of 30 arrived: {:?}", s.uavs);
    assert_eq!(rep.run.status.mission.separation_breaches, 0, "breaches: {:?}", rep.run.events);
    let min = s.min_separation.as_ref().expect("pairs").distance_m;
    assert!(min >= 3.0, "closest pair {min} m is under the 3 m minimum separation");
    assert!(!s.collision);
}
