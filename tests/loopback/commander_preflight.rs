//! The commander's pre-flight check and its take-off rule, sans-I/O: a
//! [`Mission`] driven over a fake [`Vehicles`] (no socket, no clock).
//!
//! Before arming, a vehicle must stand inside the geofence and have its EKF
//! origin within `[safety] max_origin_distance_m` of the mission origin; one
//! that fails is not armed and is named, and the mission follows its quorum.
//! "Took off" is declared from the vehicle's own height telemetry only.

use crate::common::fake_vehicles::*;
use std::path::Path;
use swarmcore::api::status::{Command, CommandRequest};
use swarmcore::api::status::{MissionEvent, MissionEventKind};
use swarmcore::autopilot::Autopilot;
use swarmcore::commander::config::MissionConfig;
use swarmcore::commander::mission::{Mission, Phase};
use swarmcore::frame::{Geodetic, NedFrame, Vec3};
use swarmcore::link::session::{Lifecycle, SessionEvent};

fn refused(events: &[MissionEvent]) -> Vec<(u32, String)> {
    events
        .iter()
        .filter(|e| e.kind == MissionEventKind::PreflightRefused)
        .map(|e| (e.uav.unwrap_or(0), e.detail.clone()))
        .collect()
}

#[test]
fn a_vehicle_outside_the_fence_is_not_armed_and_named_and_the_others_fly() {
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    f.add_at(2, 0.0, 6.0);
    f.add_at(3, 300.0, 0.0); // on the field (origin 300 m away) but outside the fence
    let mut m = mission(config(3, Some(2), true));
    let events = run(&mut m, &mut f, 60.0, |m| m.phase() == Phase::Flying);
    assert_eq!(m.phase(), Phase::Flying);
    assert_eq!(f.launched, vec![1, 2], "only the two inside the fence are armed");
    let r = refused(&events);
    assert_eq!(r.len(), 1, "{r:?}");
    assert_eq!(r[0].0, 3);
    let why = &r[0].1;
    assert!(why.starts_with("sysid 3: not armed: at 47.400"), "{why}");
    assert!(why.contains("300 m from the mission origin (47.3977420, 8.5455940)"), "{why}");
    assert!(why.contains("outside the geofence") && !why.contains("PX4"), "{why}");
    let st = m.status();
    let v3 = st.vehicles.iter().find(|v| v.sysid == 3).expect("vehicle 3");
    assert_eq!(v3.state, "refused");
    assert_eq!(v3.preflight.as_deref(), Some(why.as_str()));
    assert_eq!(st.groups.len(), 1);
    assert_eq!(st.groups[0].members, vec![1, 2]);
}

#[test]
fn too_many_refused_abort_the_mission_per_its_quorum_and_arm_none() {
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    f.add_at(2, 0.0, 200.0);
    f.add_at(3, -150.0, 0.0);
    let mut m = mission(config(3, Some(2), true));
    let events = run(&mut m, &mut f, 30.0, |m| m.phase() == Phase::Aborted);
    assert_eq!(m.phase(), Phase::Aborted);
    assert!(f.launched.is_empty(), "armed {:?}", f.launched);
    assert_eq!(refused(&events).iter().map(|r| r.0).collect::<Vec<_>>(), vec![2, 3]);
    let abort = events.iter().find(|e| e.kind == MissionEventKind::Aborted).expect("an aborted event");
    assert!(
        abort.detail.contains("only 1 vehicles passed") && abort.detail.contains("quorum 2"),
        "{}",
        abort.detail
    );
    assert!(
        abort.detail.contains("sysid 2, sysid 3") && abort.detail.contains("none armed"),
        "{}",
        abort.detail
    );
    // Without a quorum every vehicle is needed: one refusal aborts.
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    f.add_at(2, 0.0, 200.0);
    let mut m = mission(config(2, None, true));
    run(&mut m, &mut f, 30.0, |m| m.phase() == Phase::Aborted);
    assert_eq!(m.phase(), Phase::Aborted);
    assert!(f.launched.is_empty());
}

#[test]
fn an_ekf_origin_thousands_of_km_away_is_refused_with_the_likely_cause() {
    // PX4 v1.15 SITL given PX4_HOME_LAT/LON in degrees: SIH_LOC_LAT0/LON0
    // are integers in degrees x 1e7, so 47.397742 became 47 (47e-7 degrees).
    let wrong = Geodetic::new(47e-7, 8e-7, 488.0);
    for ap in [Autopilot::Px4, Autopilot::ArduPilot] {
        let mut f = Fleet::new(zurich());
        f.add(1, ap, zurich());
        f.add(2, ap, NedFrame::new(zurich()).to_geodetic(Vec3::new(0.0, 6.0, 0.0)));
        f.add(3, ap, wrong);
        let mut m = mission(config(3, Some(2), true));
        let events = run(&mut m, &mut f, 60.0, |m| m.phase() == Phase::Flying);
        assert_eq!(f.launched, vec![1, 2], "{ap:?}");
        let r = refused(&events);
        assert_eq!(r.len(), 1, "{r:?}");
        let why = &r[0].1;
        assert!(
            why.starts_with(
                "sysid 3: not armed: at 0.0000047 N 0.0000008 E, 5335.1 km from the mission origin (47.3977420, 8.5455940): its home or EKF origin is wrong"
            ),
            "{why}"
        );
        assert!(why.contains("max_origin_distance_m = 5000 m"), "{why}");
        match ap {
            Autopilot::Px4 => assert!(why.contains("PX4 SIH_LOC_LAT0/LON0 are deg x 1e7"), "{why}"),
            _ => assert!(!why.contains("PX4") && why.contains("divided by 1e7"), "{why}"),
        }
    }
}

#[test]
fn an_origin_just_beyond_the_limit_is_refused_even_without_a_fence_and_one_inside_it_passes() {
    let mut cfg = config(2, Some(1), true);
    cfg.safety.geofence.clear();
    cfg.safety.max_origin_distance_m = 2000.0;
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 1900.0);
    f.add_at(2, 2100.0, 0.0);
    let mut m = mission(cfg);
    let events = run(&mut m, &mut f, 60.0, |m| m.phase() == Phase::Flying);
    assert_eq!(f.launched, vec![1]);
    let r = refused(&events);
    assert_eq!(r.len(), 1);
    assert!(r[0].1.contains("2.1 km from the mission origin") && r[0].1.contains("= 2000 m"), "{}", r[0].1);
}

#[test]
fn without_a_configured_origin_each_vehicle_is_compared_with_the_first_ones() {
    let mut f = Fleet::new(zurich());
    f.add(1, Autopilot::Px4, zurich());
    f.add(2, Autopilot::Px4, Geodetic::new(47e-7, 8e-7, 488.0));
    f.add(3, Autopilot::Px4, NedFrame::new(zurich()).to_geodetic(Vec3::new(5.0, 0.0, 0.0)));
    let mut m = mission(config(3, Some(2), false));
    let events = run(&mut m, &mut f, 60.0, |m| m.phase() == Phase::Flying);
    assert_eq!(f.launched, vec![1, 3]);
    let r = refused(&events);
    assert_eq!(r.len(), 1);
    assert!(r[0].1.contains("(47.3977420, 8.5455940, the first vehicle's EKF origin)"), "{}", r[0].1);
}

#[test]
fn took_off_is_declared_from_the_vehicles_own_height_near_its_cruise_altitude() {
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    f.add_at(2, 0.0, 6.0);
    // Vehicle 2's launch "finishes" while it sits at 0.3 m, then climbs on
    // only once released (below).
    f.v.get_mut(&2).expect("2").stuck_at_m = Some(0.3);
    let mut m = mission(config(2, None, true));
    let mut events = run(&mut m, &mut f, 20.0, |_| false);
    let airborne: Vec<u32> =
        events.iter().filter(|e| e.kind == MissionEventKind::Airborne).filter_map(|e| e.uav).collect();
    assert_eq!(airborne, vec![1], "vehicle 2 at 0.3 m of 10 m must not be declared airborne");
    assert!(matches!(m.phase(), Phase::TakingOff { .. }), "{:?}", m.phase());
    // Now it climbs: declared once near 10 m, and the group forms.
    f.v.get_mut(&2).expect("2").stuck_at_m = None;
    for k in 200..600 {
        let out = m.tick(&mut f, Vec::new(), k as f64 * 0.1);
        events.extend(out.events);
        if m.phase() == Phase::Flying {
            break;
        }
    }
    assert_eq!(m.phase(), Phase::Flying);
    let took_off =
        events.iter().find(|e| e.kind == MissionEventKind::Airborne && e.uav == Some(2)).expect("2 took off");
    let h = -f.v[&2].local.z;
    assert!(h >= 9.0, "declared at {h} m");
    assert!(took_off.detail.contains("took off"), "{}", took_off.detail);
}

/// The built-in fleet over loopback UDP: vehicle 3's home is the demo
/// origin's latitude and longitude divided by 1e7 (degrees written where
/// degrees x 1e7 were expected), 3 900 km away. It is never armed, the
/// other two fly the mission to its end.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn built_in_fleet_flies_without_the_vehicle_whose_home_is_far_away() {
    use swarmcore::demo::{self, DemoFault, DemoOptions};
    let dir = tempfile::tempdir().expect("tempdir");
    let mut o = DemoOptions::new(dir.path().to_path_buf());
    o.speedup = 5.0;
    o.status_line = false;
    o.fault = DemoFault::None;
    o.plots = false;
    o.api = None;
    o.max_mission_s = 200.0;
    o.hold_after_s = 0.5;
    o.homes = vec![(3, Geodetic::new(-35.363261e-7, 149.165230e-7, 584.0))];
    o.tweak = Some(|c| c.mission.quorum = Some(2));
    let rep = demo::run(o).await.expect("demo runs");
    assert!(rep.completed, "the mission did not complete: {:?}", rep.run.events.last());
    let refused: Vec<_> =
        rep.run.events.iter().filter(|e| e.kind == MissionEventKind::PreflightRefused).collect();
    assert_eq!(refused.len(), 1, "{refused:?}");
    assert_eq!(refused[0].uav, Some(3));
    let why = &refused[0].detail;
    assert!(why.starts_with("sysid 3: not armed: at 0.0000035 S 0.0000149 E"), "{why}");
    assert!(why.contains("its home or EKF origin is wrong") && !why.contains("PX4"), "{why}");
    let v3 = rep.run.status.vehicles.iter().find(|v| v.sysid == 3).expect("vehicle 3 in the status");
    assert_eq!(v3.state, "refused");
    assert!(!rep.final_modes.iter().any(|&(id, _, armed)| id == 3 && armed), "{:?}", rep.final_modes);
    let airborne: Vec<u32> = rep
        .run
        .events
        .iter()
        .filter(|e| e.kind == MissionEventKind::Airborne)
        .filter_map(|e| e.uav)
        .collect();
    assert_eq!(airborne, vec![1, 2]);
    let log = std::fs::read_to_string(dir.path().join("events.jsonl")).expect("events.jsonl");
    assert!(
        log.lines().any(|l| l.contains("preflight_refused") && l.contains("sysid 3: not armed")),
        "{log}"
    );
}

#[test]
fn the_origin_distance_is_a_safety_key_with_a_default_and_must_be_positive() {
    let c = config(1, None, true);
    assert_eq!(c.safety.max_origin_distance_m, 5000.0);
    let text = "[mission]\nname = \"m\"\n[safety]\nmax_origin_distance_m = 0.0\n[[groups]]\nid = 0\ntarget = [1.0, 1.0]\n[[vehicles]]\nsysid = 1\nendpoint = \"udpin:127.0.0.1:14601\"\n";
    let e = MissionConfig::parse(text, Path::new("m.toml")).unwrap_err().to_string();
    assert!(
        e.contains("m.toml") && e.contains("safety.max_origin_distance_m") && e.contains("positive"),
        "{e}"
    );
    let ok = text.replace("= 0.0", "= 1500.0");
    let c = MissionConfig::parse(&ok, Path::new("m.toml")).expect("parses");
    assert_eq!(c.safety.max_origin_distance_m, 1500.0);
}

#[test]
fn a_vehicle_found_armed_in_the_air_is_reported_uncontrolled_and_never_launched() {
    // A restarted commander: vehicle 3 is already flying (its failsafe's
    // RTL, or a pilot's), armed, 12 m up; 1 and 2 stand on the ground.
    let mut f = two_on_the_ground_one_flying();
    let mut m = mission(config(3, Some(2), true));
    let events = run(&mut m, &mut f, 200.0, |m| m.phase() == Phase::Flying);
    assert_eq!(m.phase(), Phase::Flying, "the two on the ground fly (quorum 2)");
    assert_eq!(f.launched, vec![1, 2], "the one in the air was launched");
    let u: Vec<&MissionEvent> =
        events.iter().filter(|e| e.kind == swarmcore::api::status::MissionEventKind::Uncontrolled).collect();
    assert_eq!(u.len(), 1, "{u:?}");
    assert_eq!(u[0].uav, Some(3));
    assert!(
        u[0].detail.contains("not under our control") && u[0].detail.contains("12.0 m"),
        "{}",
        u[0].detail
    );
    let state = |m: &Mission| m.status().vehicles.iter().find(|v| v.sysid == 3).map(|v| v.state.clone());
    assert_eq!(state(&m).as_deref(), Some("uncontrolled"));
    // It lands on its own and disarms: still not ours, never armed by us.
    if let Some(v3) = f.v.get_mut(&3) {
        v3.armed = false;
        v3.lifecycle = Lifecycle::Ready;
        v3.local = Vec3::zeros();
    }
    let t0 = m.status().mission.t_s;
    for k in 1..=300 {
        m.tick(&mut f, Vec::new(), t0 + k as f64 * 0.1);
    }
    assert_eq!(f.launched, vec![1, 2], "the landed uncontrolled vehicle was armed");
    assert_eq!(state(&m).as_deref(), Some("uncontrolled"));
}

#[test]
fn a_vehicle_we_launched_whose_link_came_back_is_held_at_shutdown() {
    // Vehicle 3 is lost during its takeoff and heard again (rejoin =
    // operator: it stays out of the swarm); at shutdown it is still ours.
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    f.add_at(2, 0.0, 6.0);
    f.add_at(3, 0.0, 12.0);
    let mut m = mission(config(3, Some(2), true));
    run(&mut m, &mut f, 60.0, |_| false);
    assert_eq!(f.launched, vec![1, 2, 3]);
    f.events.push((3, SessionEvent::Lost));
    f.events.push((3, SessionEvent::Recovered));
    let t0 = m.status().mission.t_s;
    for k in 1..=5 {
        m.tick(&mut f, Vec::new(), t0 + k as f64 * 0.1);
    }
    m.begin_shutdown(&mut f, t0 + 1.0);
    f.held.sort_unstable();
    assert_eq!(f.held, vec![1, 2, 3], "the recovered vehicle was left armed on its last setpoint");
}

/// A restarted commander finds every vehicle in the air (armed, 12 m up,
/// flying on its own failsafe): it names them uncontrolled and touches none
/// (no arm, no launch, no switch) until the operator's `join`, which takes
/// the named one where it is, never arming or launching it, and the
/// mission flies it with the group; a disarmed one is refused, with why.
#[test]
fn join_takes_an_uncontrolled_vehicle_in_the_air_and_never_arms_it() {
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    f.add_at(2, 0.0, 6.0);
    for id in [1, 2] {
        let v = f.v.get_mut(&id).expect("vehicle");
        v.armed = true;
        v.local.z = -12.0;
        v.lifecycle = Lifecycle::Airborne;
    }
    let mut m = mission(config(2, None, true));
    let events = run(&mut m, &mut f, 5.0, |_| false);
    let named: Vec<u32> =
        events.iter().filter(|e| e.kind == MissionEventKind::Uncontrolled).filter_map(|e| e.uav).collect();
    assert_eq!(named, vec![1, 2]);
    assert!(matches!(m.phase(), Phase::Connecting { .. }), "{:?}", m.phase());
    // Vehicle 2 lands on its failsafe and disarms: nothing to take.
    f.v.get_mut(&2).expect("vehicle").armed = false;
    f.v.get_mut(&2).expect("vehicle").local.z = 0.0;
    let join = |m: &mut Mission, f: &mut Fleet, id: u32, t: f64| {
        let (tx, mut rx) = tokio::sync::oneshot::channel();
        let req =
            CommandRequest { command: Command::Join { uavs: vec![id], group: None, site: None }, reply: tx };
        let out = m.tick(f, vec![req], t);
        (rx.try_recv().expect("a reply"), out.events)
    };
    let (r, _) = join(&mut m, &mut f, 2, 5.1);
    let why = r.expect_err("a disarmed vehicle is refused").to_string();
    assert!(why.contains("not flying (disarmed"), "{why}");
    let (r, _) = join(&mut m, &mut f, 1, 5.2);
    r.expect("join accepted");
    let mut events = Vec::new();
    for k in 0..100 {
        events.extend(m.tick(&mut f, Vec::new(), 5.3 + f64::from(k) * 0.1).events);
        if m.phase() == Phase::Flying {
            break;
        }
    }
    assert_eq!(m.phase(), Phase::Flying, "{events:?}");
    assert_eq!(f.taken, vec![1]);
    assert!(f.launched.is_empty(), "armed or launched: {:?}", f.launched);
    let st = m.status();
    assert_eq!(st.groups.len(), 1);
    assert_eq!(st.groups[0].members, vec![1]);
    let v2 = st.vehicles.iter().find(|v| v.sysid == 2).expect("vehicle 2");
    assert_eq!(v2.state, "uncontrolled");
}

/// `release` takes a vehicle out of the swarm to hold under our setpoints:
/// one that is not ours (found armed in the air) is refused, naming why,
/// and is sent nothing; one flying for us is released and held.
#[test]
fn release_of_a_vehicle_not_flying_for_us_is_refused_and_it_is_sent_nothing() {
    let mut f = two_on_the_ground_one_flying();
    let mut m = mission(config(3, Some(2), true));
    run(&mut m, &mut f, 200.0, |m| m.phase() == Phase::Flying);
    assert_eq!(m.phase(), Phase::Flying);
    let command = |m: &mut Mission, f: &mut Fleet, c: Command, t: f64| {
        let (tx, mut rx) = tokio::sync::oneshot::channel();
        m.tick(f, vec![CommandRequest { command: c, reply: tx }], t);
        rx.try_recv().expect("a reply")
    };
    let t0 = m.status().mission.t_s;
    let sel = |uavs: Vec<u32>| swarmcore::api::status::Selection { uavs, site: None };
    let e = command(&mut m, &mut f, Command::Release(sel(vec![3])), t0 + 0.1).expect_err("refused");
    assert!(matches!(e, swarmcore::api::status::CommandError::Conflict(_)), "{e}");
    assert!(e.message().contains("UAV 3 is uncontrolled"), "{e}");
    // With a vehicle of ours beside it: the whole command is refused.
    let e = command(&mut m, &mut f, Command::Release(sel(vec![1, 3])), t0 + 0.2).expect_err("refused");
    assert!(e.message().contains("UAV 3"), "{e}");
    f.setpoints.clear();
    for k in 3..=30 {
        m.tick(&mut f, Vec::new(), t0 + f64::from(k) * 0.1);
    }
    assert!(!f.setpoints.contains(&3), "the uncontrolled vehicle was sent setpoints");
    let state =
        |m: &Mission, id: u8| m.status().vehicles.iter().find(|v| v.sysid == id).map(|v| v.state.clone());
    assert_eq!(state(&m, 3).as_deref(), Some("uncontrolled"));
    assert_ne!(state(&m, 1).as_deref(), Some("released"));
    let r = command(&mut m, &mut f, Command::Release(sel(vec![1])), t0 + 3.1).expect("released");
    assert_eq!(r["released"], serde_json::json!([1]));
    assert_eq!(state(&m, 1).as_deref(), Some("released"));
}

#[test]
fn a_vehicle_below_the_takeoff_battery_is_not_armed_and_named_and_the_others_fly() {
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    f.add_at(2, 0.0, 6.0);
    f.add_at(3, 6.0, 0.0);
    f.v.get_mut(&3).expect("3").battery_pct = Some(35);
    // A vehicle that estimates no charge is not judged.
    f.v.get_mut(&2).expect("2").battery_pct = None;
    let mut m = mission(config(3, Some(2), true));
    let events = run(&mut m, &mut f, 60.0, |m| m.phase() == Phase::Flying);
    assert_eq!(m.phase(), Phase::Flying);
    assert_eq!(f.launched, vec![1, 2], "the vehicle at 35 % was armed");
    let r = refused(&events);
    assert_eq!(r.len(), 1, "{r:?}");
    assert_eq!(r[0].0, 3);
    assert_eq!(
        r[0].1,
        "sysid 3: not armed: its battery reports 35 %, below [safety] min_battery_takeoff_pct = 50 %"
    );
}

/// Flies three vehicles into the swarm, then ticks on while `drain` sets
/// batteries at given mission seconds; every event after the swarm formed.
fn fly_with_batteries(drain: &[(f64, u8, u8)], until_s: f64) -> (Mission, Fleet, Vec<MissionEvent>) {
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    f.add_at(2, 0.0, 6.0);
    f.add_at(3, 6.0, 0.0);
    let mut m = mission(config(3, None, true));
    let mut k = 0usize;
    while m.phase() != Phase::Flying && k < 600 {
        m.tick(&mut f, Vec::new(), k as f64 * 0.1);
        k += 1;
    }
    assert_eq!(m.phase(), Phase::Flying, "never flying");
    let mut events = Vec::new();
    let t0 = k as f64 * 0.1;
    for j in 0..(until_s * 10.0) as usize {
        let t = t0 + j as f64 * 0.1;
        for (at, id, pct) in drain {
            if (t - t0 - at).abs() < 0.05 {
                f.v.get_mut(id).expect("vehicle").battery_pct = Some(*pct);
            }
        }
        events.extend(m.tick(&mut f, Vec::new(), t).events);
    }
    (m, f, events)
}

fn battery_events(events: &[MissionEvent]) -> Vec<(MissionEventKind, u32, String)> {
    events
        .iter()
        .filter(|e| matches!(e.kind, MissionEventKind::BatteryLow | MissionEventKind::BatteryCritical))
        .map(|e| (e.kind, e.uav.unwrap_or(0), e.detail.clone()))
        .collect()
}

#[test]
fn a_vehicle_low_on_battery_leaves_the_swarm_and_returns_home_and_critical_lands() {
    // UAV 2 runs low at 2 s, then critical on its way home at 6 s; UAV 3
    // drops straight to critical at 4 s.
    let (m, f, events) = fly_with_batteries(&[(2.0, 2, 24), (4.0, 3, 14), (6.0, 2, 12)], 10.0);
    let b = battery_events(&events);
    assert_eq!(b.len(), 3, "{b:#?}");
    assert_eq!((b[0].0, b[0].1), (MissionEventKind::BatteryLow, 2));
    assert_eq!(
        b[0].2,
        "battery 24 %, at or below [safety] battery_low_pct = 25 %: out of the swarm, returning to launch"
    );
    assert_eq!((b[1].0, b[1].1), (MissionEventKind::BatteryCritical, 3));
    assert!(
        b[1].2.ends_with("battery_critical_pct = 15 %: out of the swarm, landing where it is"),
        "{}",
        b[1].2
    );
    assert_eq!((b[2].0, b[2].1), (MissionEventKind::BatteryCritical, 2), "critical on its way home");
    assert_eq!(f.rtl, vec![2], "RTL once, for the low one");
    assert_eq!(f.landed, vec![3, 2], "LAND for each critical one");
    let st = m.status();
    assert_eq!(st.groups.len(), 1);
    assert_eq!(st.groups[0].members, vec![1], "the group reconfigured around both");
}

#[test]
fn battery_low_action_land_lands_and_a_vehicle_already_landing_is_left_alone() {
    let mut cfg = config(3, None, true);
    cfg.safety.battery_low_action = swarmcore::autopilot::FailsafeAction::Land;
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    f.add_at(2, 0.0, 6.0);
    f.add_at(3, 6.0, 0.0);
    let mut m = mission(cfg);
    let mut events = Vec::new();
    for k in 0..900usize {
        let t = k as f64 * 0.1;
        if m.phase() == Phase::Flying && f.v[&2].battery_pct == Some(90) {
            f.v.get_mut(&2).expect("2").battery_pct = Some(20);
        } else if f.landed.contains(&2) {
            // Landing: a lower charge changes nothing.
            f.v.get_mut(&2).expect("2").battery_pct = Some(5);
        }
        events.extend(m.tick(&mut f, Vec::new(), t).events);
    }
    let b = battery_events(&events);
    assert_eq!(b.len(), 1, "{b:#?}");
    assert!(b[0].2.ends_with("out of the swarm, landing"), "{}", b[0].2);
    assert_eq!(f.landed, vec![2]);
    assert!(f.rtl.is_empty());
}

#[test]
fn battery_limits_are_checked_with_the_key_named() {
    let base = "[mission]\nname = \"b\"\n[[groups]]\nid = 0\ntarget = [10.0, 10.0]\ncruise_alt_m = 10.0\n\
                [[vehicles]]\nsysid = 1\nendpoint = \"udpin:127.0.0.1:14601\"\n";
    for (safety, key, why) in [
        ("battery_low_pct = 120", "safety.battery_low_pct", "120 is outside 0-100 %"),
        ("battery_critical_pct = 30", "safety.battery_critical_pct", "30 % is above battery_low_pct 25 %"),
        ("min_battery_takeoff_pct = 20", "safety.min_battery_takeoff_pct", "not above battery_low_pct 25 %"),
        // Serde's own error for an enum: the file, line and column, and the choices.
        ("battery_low_action = \"hover\"", "b.toml:11:", "unknown variant `hover`, expected `rtl` or `land`"),
    ] {
        let t = format!("{base}[safety]\n{safety}\n");
        let e = MissionConfig::parse(&t, Path::new("b.toml")).expect_err(safety).to_string();
        assert!(e.contains(key) && e.contains(why), "{safety}: {e}");
    }
    let t = format!(
        "{base}[safety]\nmin_battery_takeoff_pct = 0\nbattery_low_pct = 0\nbattery_critical_pct = 0\n"
    );
    MissionConfig::parse(&t, Path::new("b.toml")).expect("every battery check off");
}

#[test]
fn a_mode_change_by_the_vehicles_own_battery_failsafe_is_named_so() {
    let (mut m, mut f, _) = fly_with_batteries(&[], 1.0);
    f.v.get_mut(&3).expect("3").statustext = Some("Battery 1 is critical 10.10V used 3100 mAh".into());
    // A fence breach of half a minute ago does not explain a mode change now.
    let v1 = f.v.get_mut(&1).expect("1");
    (v1.statustext, v1.statustext_age_s) = (Some("Polygon fence breached".into()), 30.0);
    // Mission time goes on from where the flight left it.
    let t0 = m.status().mission.t_s;
    let mut events = Vec::new();
    for k in 1..=6 {
        if k == 3 {
            f.events.push((3, SessionEvent::Preempted { mode: "LAND".into() }));
            f.events.push((2, SessionEvent::Preempted { mode: "LOITER".into() }));
            f.events.push((1, SessionEvent::Preempted { mode: "RTL".into() }));
        }
        events.extend(m.tick(&mut f, Vec::new(), t0 + f64::from(k) * 0.1).events);
    }
    let mut p: Vec<_> = events.iter().filter(|e| e.kind == MissionEventKind::Preempted).collect();
    p.sort_by_key(|e| e.uav);
    assert_eq!(p.len(), 3, "{p:?}");
    assert_eq!((p[0].uav, p[0].detail.as_str()), (Some(1), "mode changed to RTL by someone else"));
    assert_eq!(p[1].uav, Some(2));
    assert_eq!(p[1].detail, "mode changed to LOITER by someone else");
    assert_eq!(p[2].uav, Some(3));
    assert_eq!(
        p[2].detail,
        "mode changed to LAND by its own battery failsafe (\"Battery 1 is critical 10.10V used 3100 mAh\")"
    );
}

#[test]
fn a_vehicle_without_a_3d_fix_or_enough_satellites_is_not_armed_and_named() {
    use swarmcore::link::session::Gps;
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    f.add_at(2, 0.0, 6.0);
    f.add_at(3, 6.0, 0.0);
    f.add_at(4, 6.0, 6.0);
    f.v.get_mut(&2).expect("2").gps = Some(Gps { fix_type: 3, satellites: Some(4), at_s: 0.0 });
    f.v.get_mut(&3).expect("3").gps = Some(Gps { fix_type: 2, satellites: Some(9), at_s: 0.0 });
    // A GPS-less vehicle (flying on a configured origin) is not judged.
    f.v.get_mut(&4).expect("4").gps = None;
    let mut m = mission(config(4, Some(2), true));
    let events = run(&mut m, &mut f, 60.0, |m| m.phase() == Phase::Flying);
    assert_eq!(m.phase(), Phase::Flying);
    assert_eq!(f.launched, vec![1, 4]);
    let r = refused(&events);
    assert_eq!(
        r,
        vec![
            (2, "sysid 2: not armed: its GPS uses 4 satellites, fewer than [safety] min_satellites = 6".to_string()),
            (
                3,
                "sysid 3: not armed: its GPS reports 2-D fix (9 satellites), short of [safety] min_gps_fix_type = 3"
                    .to_string()
            ),
        ]
    );
    let st = m.status();
    let g = st.vehicles.iter().find(|v| v.sysid == 3).and_then(|v| v.gps.clone()).expect("vehicle 3's GPS");
    assert_eq!((g.fix_type, g.fix.as_str(), g.satellites), (2, "2-D fix", Some(9)));
}

#[test]
fn a_vehicle_without_a_gcs_failsafe_is_warned_of_by_default_and_refused_when_required() {
    let fleet = || {
        let mut f = Fleet::new(zurich());
        f.add_at(1, 0.0, 0.0);
        f.add_at(2, 0.0, 6.0);
        f.add_at(3, 6.0, 0.0);
        let o = f.mission.to_geodetic(Vec3::new(6.0, 6.0, 0.0));
        f.add(4, Autopilot::Px4, o);
        f.v.get_mut(&2).expect("2").gcs_failsafe = Some(0.0);
        f.v.get_mut(&3).expect("3").gcs_failsafe = None;
        f.v.get_mut(&4).expect("4").gcs_failsafe = Some(2.0); // NAV_DLL_ACT 2: Return
        f
    };
    let kinds = |events: &[MissionEvent], kind| -> Vec<(u32, String)> {
        events.iter().filter(|e| e.kind == kind).map(|e| (e.uav.unwrap_or(0), e.detail.clone())).collect()
    };
    // By default: all four armed, two warnings naming the parameter.
    let mut f = fleet();
    let mut m = mission(config(4, None, true));
    let events = run(&mut m, &mut f, 60.0, |m| m.phase() == Phase::Flying);
    assert_eq!(f.launched, vec![1, 2, 3, 4]);
    let w = kinds(&events, MissionEventKind::PreflightWarning);
    assert_eq!(w.len(), 2, "{w:#?}");
    assert_eq!(
        w[0],
        (
            2,
            "sysid 2: FS_GCS_ENABLE = 0: no failsafe of its own if the commander dies; armed anyway \
             ([safety] require_gcs_failsafe = true refuses it)"
                .to_string()
        )
    );
    assert!(w[1].1.starts_with("sysid 3: its FS_GCS_ENABLE could not be read"), "{}", w[1].1);
    // Required: those two are refused and never armed.
    let mut f = fleet();
    let mut cfg = config(4, Some(2), true);
    cfg.safety.require_gcs_failsafe = true;
    let mut m = mission(cfg);
    let events = run(&mut m, &mut f, 60.0, |m| m.phase() == Phase::Flying);
    assert_eq!(f.launched, vec![1, 4]);
    let r = refused(&events);
    assert_eq!(r.len(), 2, "{r:#?}");
    assert_eq!(
        r[0].1,
        "sysid 2: not armed: FS_GCS_ENABLE = 0: no failsafe of its own if the commander dies \
         ([safety] require_gcs_failsafe)"
    );
    assert_eq!(r[1].0, 3);
    assert!(kinds(&events, MissionEventKind::PreflightWarning).is_empty());
}

#[test]
fn a_kill_the_link_cannot_take_yet_is_retried_each_tick_and_said_once() {
    let (mut m, mut f, _) = fly_with_batteries(&[], 1.0);
    f.kill_refusals = 5;
    let t0 = m.status().mission.t_s;
    let (tx, mut rx) = tokio::sync::oneshot::channel();
    let kill = Command::Kill { uavs: vec![2], confirm: "2".into(), site: None };
    let mut events = m.tick(&mut f, vec![CommandRequest { command: kill, reply: tx }], t0 + 0.1).events;
    assert!(rx.try_recv().expect("a reply").is_ok());
    for k in 2..=10 {
        events.extend(m.tick(&mut f, Vec::new(), t0 + f64::from(k) * 0.1).events);
    }
    assert_eq!(f.killed, vec![2], "sent once the link took it");
    let said: Vec<&str> =
        events.iter().filter(|e| e.kind == MissionEventKind::Killed).map(|e| e.detail.as_str()).collect();
    assert_eq!(said.len(), 3, "{said:?}");
    assert_eq!(said[0], "kill: force-disarm requested by the operator");
    assert_eq!(said[1], "kill not sent: no heartbeat from the vehicle; retried each tick");
    assert_eq!(said[2], "force-disarm sent");
}

#[test]
fn every_vehicle_carries_the_geofence_before_arming_and_one_that_refuses_it_is_not_armed() {
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    f.add_at(2, 0.0, 6.0);
    f.add_at(3, 6.0, 0.0);
    f.v.get_mut(&2).expect("2").refuses_fence = Some("it refused the fence polygon (MAV_MISSION_ERROR)");
    let mut m = mission(config(3, Some(2), true));
    let events = run(&mut m, &mut f, 60.0, |m| m.phase() == Phase::Flying);
    assert_eq!(f.launched, vec![1, 3], "the one that refused the fence is never armed");
    let r = refused(&events);
    assert_eq!(
        r,
        vec![(
            2,
            "sysid 2: not armed: it did not take the mission's fence: it refused the fence polygon \
             (MAV_MISSION_ERROR) ([safety] vehicle_fence)"
                .to_string()
        )]
    );
    // The fence is the geofence itself, in lat/lon about the mission
    // origin, and the ceiling plus the margin.
    let spec = f.fence.expect("a fence was put on the vehicles");
    assert_eq!(spec.polygon.len(), 4);
    let ne = m.frame().expect("frame").to_ned(spec.polygon[2]);
    assert!((ne.x - 120.0).abs() < 1e-6 && (ne.y - 120.0).abs() < 1e-6, "{ne:?}");
    let s = &config(3, None, true).safety;
    assert_eq!(f64::from(spec.alt_max_m), s.alt_ceiling_m + s.geofence_margin_m);
    assert_eq!(spec.action, swarmcore::autopilot::FailsafeAction::Rtl);

    // Off: nothing is put on them, and all three fly.
    let mut f = Fleet::new(zurich());
    for (i, e) in [(1, 0.0), (2, 6.0), (3, 12.0)] {
        f.add_at(i, 0.0, e);
    }
    f.v.get_mut(&2).expect("2").refuses_fence = Some("no");
    let mut cfg = config(3, None, true);
    cfg.safety.vehicle_fence = false;
    let mut m = mission(cfg);
    run(&mut m, &mut f, 60.0, |m| m.phase() == Phase::Flying);
    assert_eq!((f.launched, f.fence), (vec![1, 2, 3], None));
}
