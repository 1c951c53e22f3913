//! Operator actions mid-flight over the HTTP API, against the built-in
//! autopilots on a sped-up clock: dispatch, a late vehicle joining, and the
//! cancel (SIGINT) path mid-flight.

use serde_json::json;
use std::time::Duration;
use swarmcore::api::cli::Client;
use swarmcore::api::status::{MissionEventKind, Status};
use swarmcore::demo::{self, DemoFault, DemoOptions, Running};
use swarmcore::frame::NedFrame;
use tokio_util::task::TaskTracker;

const SPEEDUP: f64 = 5.0;
const AP_LOITER: u32 = 5;

fn options(dir: &std::path::Path) -> DemoOptions {
    let mut o = DemoOptions::new(dir.to_path_buf());
    o.speedup = SPEEDUP;
    o.status_line = false;
    o.fault = DemoFault::None;
    o.plots = false;
    o.max_mission_s = 200.0;
    o.api = Some(([127, 0, 0, 1], 0).into());
    o
}

/// Waits (bounded) until `pred` holds for the status; returns it.
async fn wait_status(r: &Running, wall_s: u64, pred: impl Fn(&Status) -> bool) -> Status {
    let mut rx = r.commander.status.clone();
    let fut = async {
        loop {
            {
                let s = rx.borrow_and_update();
                if pred(&s) {
                    return s.clone();
                }
            }
            if rx.changed().await.is_err() {
                panic!("commander stopped");
            }
        }
    };
    tokio::time::timeout(Duration::from_secs(wall_s), fut).await.expect("status condition in time")
}

async fn post(r: &Running, path: &str, body: serde_json::Value) -> (u16, serde_json::Value) {
    let base = format!("http://{}", r.commander.api_addr.expect("api"));
    let path = path.to_string();
    tokio::task::spawn_blocking(move || Client::new(&base, None).post(&path, &body).expect("http"))
        .await
        .expect("join")
}

fn dist(s: &Status, id: u8, to: [f64; 2]) -> f64 {
    let v = s.vehicles.iter().find(|v| v.sysid == id).expect("vehicle");
    let p = v.pos.expect("position");
    ((p[0] - to[0]).powi(2) + (p[1] - to[1]).powi(2)).sqrt()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dispatch_mid_flight_sends_the_named_uav_away_while_the_others_carry_on() {
    let dir = tempfile::tempdir().unwrap();
    let tracker = TaskTracker::new();
    let r = demo::launch(&options(dir.path()), &tracker).await.expect("launch");
    // Mid-flight: the group is a third of the way.
    wait_status(&r, 60, |s| {
        s.mission.phase == "flying"
            && s.vehicles.iter().all(|v| v.distance_to_target_m.is_some_and(|d| d < 100.0))
    })
    .await;
    let away = [90.0, 10.0];
    let (code, body) = post(&r, "/v1/dispatch", json!({"uavs": [3], "target": away})).await;
    assert_eq!(code, 200, "{body}");
    let new_group = body["group"].as_u64().expect("group id") as u32;
    let st = wait_status(&r, 60, |s| s.mission.phase == "done").await;
    let g = st.groups.iter().find(|g| g.id == new_group).expect("dispatched group");
    assert_eq!(g.members, vec![3]);
    assert!(dist(&st, 3, away) < 6.0, "UAV 3 is {:.1} m from its new target", dist(&st, 3, away));
    for id in [1, 2] {
        assert!(dist(&st, id, [95.0, 97.0]) < 6.0, "UAV {id} did not carry on to (95, 97)");
    }
    assert_eq!(st.mission.separation_breaches, 0);
    let rep = demo::finish(r, None, true, &tracker).await.expect("finish");
    assert!(rep.run.shutdown.iter().all(|(_, ok, _)| *ok), "{:?}", rep.run.shutdown);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn late_vehicle_takes_off_and_joins_the_group_in_flight() {
    let dir = tempfile::tempdir().unwrap();
    let tracker = TaskTracker::new();
    let mut o = options(dir.path());
    o.late = vec![4];
    let r = demo::launch(&o, &tracker).await.expect("launch");
    // The three on time fly without waiting for the late one.
    wait_status(&r, 60, |s| s.mission.phase == "flying").await;
    let late = r.fleet.handles().iter().find(|h| h.sysid == 4).expect("late vehicle").clone();
    late.set_link_cut(false);
    let st =
        wait_status(&r, 60, |s| s.groups.iter().any(|g| g.members.contains(&4) && g.members.contains(&1)))
            .await;
    assert!(st.vehicles.iter().any(|v| v.sysid == 4 && v.group.is_some()));
    let st = wait_status(&r, 90, |s| s.mission.phase == "done").await;
    for id in [1, 2, 3, 4] {
        assert!(
            dist(&st, id, [95.0, 97.0]) < 8.0,
            "UAV {id} did not arrive: {:.1} m",
            dist(&st, id, [95.0, 97.0])
        );
    }
    let rep = demo::finish(r, None, true, &tracker).await.expect("finish");
    assert!(rep.final_modes.iter().all(|(_, m, armed)| *m == AP_LOITER && *armed), "{:?}", rep.final_modes);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancel_mid_flight_puts_every_vehicle_in_loiter_and_flushes_the_logs() {
    let dir = tempfile::tempdir().unwrap();
    let tracker = TaskTracker::new();
    let r = demo::launch(&options(dir.path()), &tracker).await.expect("launch");
    wait_status(&r, 60, |s| s.mission.phase == "flying" && s.mission.t_s > 25.0).await;
    // What SIGINT does: cancel the commander's token.
    let rep = demo::finish(r, None, false, &tracker).await.expect("finish");
    assert_eq!(rep.run.shutdown.len(), 3, "{:?}", rep.run.shutdown);
    for (id, ok, detail) in &rep.run.shutdown {
        assert!(*ok, "UAV {id}: {detail}");
    }
    for (id, mode, armed) in &rep.final_modes {
        assert_eq!(*mode, AP_LOITER, "UAV {id} not in LOITER");
        assert!(*armed, "UAV {id} should hover in LOITER, not be disarmed");
    }
    let tlog = std::fs::metadata(dir.path().join("mission.tlog")).expect("tlog").len();
    assert!(tlog > 10_000, "tlog only {tlog} bytes");
    let events = std::fs::read_to_string(dir.path().join("events.jsonl")).expect("events");
    let _ = events;
    assert!(dir.path().join("summary.json").exists());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn quorum_starts_without_a_missing_vehicle_and_names_it() {
    let dir = tempfile::tempdir().unwrap();
    let tracker = TaskTracker::new();
    let mut o = options(dir.path());
    // Vehicle 4 is expected but never heard (its link stays cut).
    o.late = vec![4];
    o.tweak = Some(|c| {
        for v in c.vehicles.iter_mut() {
            v.late = false;
        }
        c.mission.quorum = Some(3);
        c.mission.connect_timeout_s = 12.0;
    });
    let r = demo::launch(&o, &tracker).await.expect("launch");
    let mut events = r.commander.events.subscribe();
    let st = wait_status(&r, 60, |s| s.mission.phase == "flying").await;
    assert!(st.mission.t_s >= 12.0, "started before the connect timeout");
    let g = st.groups.first().expect("group");
    assert_eq!(g.members, vec![1, 2, 3]);
    let mut named = None;
    while let Ok(e) = events.try_recv() {
        if e.kind == MissionEventKind::Quorum {
            named = Some(e.detail);
        }
    }
    let rep = demo::finish(r, None, false, &tracker).await.expect("finish");
    let detail = named
        .or_else(|| {
            rep.run.events.iter().find(|e| e.kind == MissionEventKind::Quorum).map(|e| e.detail.clone())
        })
        .expect("a quorum event");
    assert!(detail.contains("3 of 4") && detail.contains("sysid 4"), "{detail}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn land_and_rtl_some_vehicles_mid_flight() {
    let dir = tempfile::tempdir().unwrap();
    let tracker = TaskTracker::new();
    let r = demo::launch(&options(dir.path()), &tracker).await.expect("launch");
    wait_status(&r, 60, |s| s.mission.phase == "flying" && s.mission.t_s > 25.0).await;
    let (code, body) = post(&r, "/v1/land", json!({"uavs": [1]})).await;
    assert_eq!(code, 200, "{body}");
    let (code, body) = post(&r, "/v1/rtl", json!({"uavs": [2, 3]})).await;
    assert_eq!(code, 200, "{body}");
    let fleet: Vec<_> = r.fleet.handles().to_vec();
    for h in &fleet {
        let s = h.wait_for(Duration::from_secs(40), |s| s.landed && !s.armed).await;
        assert!(s.is_some(), "UAV {} did not land and disarm", h.sysid);
    }
    // RTL comes home: its own launch point (each home differs).
    for h in fleet.iter().filter(|h| h.sysid != 1) {
        let p = h.state().local_position;
        assert!(p.xy().norm() < 2.0, "UAV {} landed {:.1} m from home", h.sysid, p.xy().norm());
    }
    let p1 = fleet[0].state().local_position;
    // Where it was is well away from home (18 m at 25 s of mission time);
    // the RTL ones above came within 2 m of theirs.
    assert!(p1.xy().norm() > 10.0, "UAV 1 should land where it was, not at home: {p1:?}");
    let rep = demo::finish(r, None, false, &tracker).await.expect("finish");
    assert!(rep.run.shutdown.is_empty(), "landed vehicles are not switched to hold: {:?}", rep.run.shutdown);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recovered_vehicle_rejoins_only_when_the_operator_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let tracker = TaskTracker::new();
    let r = demo::launch(&options(dir.path()), &tracker).await.expect("launch");
    wait_status(&r, 60, |s| s.mission.phase == "flying" && s.mission.t_s > 22.0).await;
    let h3 = r.fleet.handles().iter().find(|h| h.sysid == 3).expect("UAV 3").clone();
    h3.set_link_cut(true);
    wait_status(&r, 30, |s| s.vehicles.iter().any(|v| v.sysid == 3 && v.link.lost)).await;
    let (code, body) = post(&r, "/v1/dispatch", json!({"uavs": [3], "target": [50.0, 20.0]})).await;
    assert_eq!(code, 409, "{body}");
    assert!(body["error"].as_str().unwrap_or_default().contains("UAV 3 is lost"), "{body}");
    h3.set_link_cut(false);
    let st = wait_status(&r, 30, |s| s.vehicles.iter().any(|v| v.sysid == 3 && v.state == "recovered")).await;
    // The config says `rejoin = "operator"`: it stays out until told.
    assert!(st.groups.iter().all(|g| !g.members.contains(&3)));
    tokio::time::sleep(Duration::from_secs(1)).await;
    let st = r.commander.status.borrow().clone();
    assert!(st.groups.iter().all(|g| !g.members.contains(&3)), "rejoined without being told");
    let (code, body) = post(&r, "/v1/join", json!({"uavs": [3]})).await;
    assert_eq!(code, 200, "{body}");
    wait_status(&r, 30, |s| s.groups.iter().any(|g| g.members.contains(&3) && g.members.contains(&1))).await;
    let st = wait_status(&r, 90, |s| s.mission.phase == "done").await;
    for id in [1, 2, 3] {
        assert!(
            dist(&st, id, [95.0, 97.0]) < 8.0,
            "UAV {id} did not arrive: {:.1} m",
            dist(&st, id, [95.0, 97.0])
        );
    }
    let v3 = st.vehicles.iter().find(|v| v.sysid == 3).expect("UAV 3");
    assert_eq!(v3.generation, 1, "rejoined once: its second controller generation");
    let rep = demo::finish(r, None, true, &tracker).await.expect("finish");
    assert!(rep.final_modes.iter().all(|(_, m, _)| *m == AP_LOITER), "{:?}", rep.final_modes);
    // events.jsonl names the sysid before and after the rejoin (as
    // state.jsonl does), and the rejoin carries its generation.
    let text = std::fs::read_to_string(rep.run.out_dir.join("events.jsonl")).expect("events.jsonl");
    let lines: Vec<serde_json::Value> =
        text.lines().map(|l| serde_json::from_str(l).expect("an events.jsonl line")).collect();
    let of = |kind: &str| -> Vec<&serde_json::Value> {
        lines.iter().filter(|e| e["kind"] == kind || e["name"] == kind).collect()
    };
    for kind in ["link_lost", "fail", "link_recovered"] {
        let uavs: Vec<_> = of(kind).iter().map(|e| e["uav"].clone()).collect();
        assert_eq!(uavs, [json!(3)], "{kind}: {text}");
    }
    assert!(of("join").iter().any(|e| e["uav"] == 3), "no join of sysid 3: {text}");
    let rejoin = of("rejoin");
    assert_eq!(rejoin.len(), 1, "{text}");
    assert_eq!(
        (&rejoin[0]["data"]["uav"], &rejoin[0]["data"]["generation"]),
        (&json!(3), &json!(1)),
        "{text}"
    );
    assert!(lines.iter().all(|e| e["uav"].as_u64().is_none_or(|u| u <= 255)), "a controller id: {text}");
    let ev =
        rep.run.events.iter().find(|e| e.kind == MissionEventKind::Rejoin).expect("a rejoin mission event");
    assert_eq!(ev.uav, Some(3));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn manual_start_waits_for_the_start_command() {
    let dir = tempfile::tempdir().unwrap();
    let tracker = TaskTracker::new();
    let mut o = options(dir.path());
    o.tweak = Some(|c| c.mission.start = swarmcore::commander::config::StartMode::Manual);
    let r = demo::launch(&o, &tracker).await.expect("launch");
    let st = wait_status(&r, 30, |s| s.mission.phase == "waiting_start").await;
    let t0 = st.mission.t_s;
    let st = wait_status(&r, 30, |s| s.mission.t_s > t0 + 5.0).await;
    assert_eq!(st.mission.phase, "waiting_start", "took off without `start`");
    assert!(r.fleet.handles().iter().all(|h| !h.state().armed), "armed without `start`");
    let (code, body) = post(&r, "/v1/start", json!({})).await;
    assert_eq!(code, 200, "{body}");
    wait_status(&r, 60, |s| s.mission.phase == "flying").await;
    let (code, body) = post(&r, "/v1/start", json!({})).await;
    assert_eq!(code, 409, "a second start: {body}");
    let rep = demo::finish(r, None, false, &tracker).await.expect("finish");
    assert!(rep.run.shutdown.iter().all(|(_, ok, _)| *ok));
}

/// The group's leader (the vehicle nearest the demo's target) and the
/// other two.
fn leader(st: &Status) -> (u8, Vec<u8>) {
    let lead = st
        .vehicles
        .iter()
        .min_by(|a, b| dist(st, a.sysid, [95.0, 97.0]).total_cmp(&dist(st, b.sysid, [95.0, 97.0])))
        .map(|v| v.sysid)
        .expect("vehicles");
    (lead, [1, 2, 3].into_iter().filter(|id| *id != lead).collect())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn preempted_vehicle_leaves_the_swarm_is_never_switched_back_and_stays_an_obstacle() {
    let dir = tempfile::tempdir().unwrap();
    let tracker = TaskTracker::new();
    let r = demo::launch(&options(dir.path()), &tracker).await.expect("launch");
    let st = wait_status(&r, 60, |s| s.mission.phase == "flying" && s.mission.t_s > 25.0).await;
    // The group's leader (nearest the target) is taken: it stops in LOITER
    // right in the way of the two behind it, which must go round it.
    let (lead, others) = leader(&st);
    let handles = r.fleet.handles().to_vec();
    let h = handles.iter().find(|h| h.sysid == lead).expect("the leader").clone();
    // The fleet's own positions (not the commander's), sampled every 50 ms
    // until the mission is done (bounded: 4000 samples, 200 s of wall time).
    let frame = NedFrame::new(h.state().geodetic);
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sampler = {
        let (handles, done) = (handles.clone(), done.clone());
        tokio::spawn(async move {
            let mut closest = f64::INFINITY;
            for _ in 0..4000 {
                if done.load(std::sync::atomic::Ordering::Relaxed) {
                    break;
                }
                let pos =
                    |id: u8| handles.iter().find(|h| h.sysid == id).map(|h| frame.to_ned(h.state().geodetic));
                if let Some(p) = pos(lead) {
                    for id in [1u8, 2, 3].into_iter().filter(|id| *id != lead) {
                        if let Some(q) = pos(id) {
                            closest = closest.min((p - q).norm());
                        }
                    }
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            closest
        })
    };
    // A pilot on RC switches the leader to LOITER.
    h.pilot_takeover();
    let st =
        wait_status(&r, 30, |s| s.vehicles.iter().any(|v| v.sysid == lead && v.state == "preempted")).await;
    let g = st.groups.iter().find(|g| g.members.iter().any(|m| u32::from(others[0]) == *m)).expect("group");
    let want: Vec<u32> = others.iter().map(|id| u32::from(*id)).collect();
    assert_eq!(g.members, want, "the preempted vehicle is still in the group");
    let (code, body) = post(&r, "/v1/join", json!({"uavs": [lead]})).await;
    assert_eq!(code, 409, "{body}");
    assert!(body["error"].as_str().unwrap_or_default().contains("preempted"), "{body}");
    let st = wait_status(&r, 90, |s| s.mission.phase == "done").await;
    done.store(true, std::sync::atomic::Ordering::Relaxed);
    let closest = sampler.await.expect("sampler");
    for id in &others {
        assert!(dist(&st, *id, [95.0, 97.0]) < 8.0, "UAV {id} did not arrive");
    }
    // The demo's minimum separation is 3 m.
    assert!(closest >= 3.0, "a neighbour came {closest:.2} m from the preempted UAV {lead}");
    eprintln!("preempted UAV {lead}: its neighbours' closest approach {closest:.2} m (fleet truth)");
    assert_eq!(h.state().custom_mode, AP_LOITER, "the commander switched the pilot's vehicle back");
    let rep = demo::finish(r, None, true, &tracker).await.expect("finish");
    assert!(rep.run.shutdown.iter().all(|(id, ..)| *id != lead), "shutdown commanded the preempted vehicle");
    let (_, mode, _) = rep.final_modes.iter().find(|(id, ..)| *id == lead).copied().expect("the leader");
    assert_eq!(mode, AP_LOITER);
}

/// A GPS loss on one vehicle (the built-in fault, timed as a real ArduCopter
/// 4.7's: its EKF drifts, reports its horizontal position bad after 7 s, its
/// failsafe lands it after 8 s):
/// the commander takes it out from its EKF_STATUS_REPORT (`estimate_lost`,
/// naming it), never steers it again (it stays in LAND, not back in
/// GUIDED), keeps the others clear of where it really is (fleet truth) and
/// the others arrive.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gps_loss_takes_the_vehicle_out_and_the_others_keep_clear_and_arrive() {
    const AP_GUIDED: u32 = 4;
    const AP_LAND: u32 = 9;
    let dir = tempfile::tempdir().unwrap();
    let tracker = TaskTracker::new();
    let r = demo::launch(&options(dir.path()), &tracker).await.expect("launch");
    let st = wait_status(&r, 60, |s| s.mission.phase == "flying" && s.mission.t_s > 25.0).await;
    // The leader (nearest the target) loses its GPS, in the others' way.
    let (lead, others) = leader(&st);
    let handles = r.fleet.handles().to_vec();
    let h = handles.iter().find(|h| h.sysid == lead).expect("the leader").clone();
    let frame = NedFrame::new(h.state().geodetic);
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    // The fleet's own positions and the lead's modes, every 50 ms
    // (bounded: 4000 samples, 200 s of wall time).
    let sampler = {
        let (handles, done) = (handles.clone(), done.clone());
        tokio::spawn(async move {
            let mut closest = f64::INFINITY;
            let mut modes: Vec<u32> = Vec::new();
            for _ in 0..4000 {
                if done.load(std::sync::atomic::Ordering::Relaxed) {
                    break;
                }
                let pos =
                    |id: u8| handles.iter().find(|h| h.sysid == id).map(|h| frame.to_ned(h.state().geodetic));
                if let Some(p) = pos(lead) {
                    for id in [1u8, 2, 3].into_iter().filter(|id| *id != lead) {
                        if let Some(q) = pos(id) {
                            closest = closest.min((p - q).norm());
                        }
                    }
                }
                let m = handles.iter().find(|h| h.sysid == lead).map(|h| h.state().custom_mode);
                if let Some(m) = m.filter(|m| modes.last() != Some(m)) {
                    modes.push(m);
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            (closest, modes)
        })
    };
    let t_loss = r.commander.status.borrow().mission.t_s;
    h.gps_loss();
    let st =
        wait_status(&r, 30, |s| s.vehicles.iter().any(|v| v.sysid == lead && v.state == "estimate_lost"))
            .await;
    let g = st.groups.iter().find(|g| g.members.iter().any(|m| u32::from(others[0]) == *m)).expect("group");
    let want: Vec<u32> = others.iter().map(|id| u32::from(*id)).collect();
    assert_eq!(g.members, want, "the vehicle without GPS is still in the group");
    let st = wait_status(&r, 90, |s| s.mission.phase == "done").await;
    done.store(true, std::sync::atomic::Ordering::Relaxed);
    let (closest, modes) = sampler.await.expect("sampler");
    for id in &others {
        assert!(dist(&st, *id, [95.0, 97.0]) < 8.0, "UAV {id} did not arrive");
    }
    // The event names it, from its EKF report, not before the EKF's 7 s of
    // dead reckoning (mission time; the order of things, not a timing).
    let rep = demo::finish(r, None, true, &tracker).await.expect("finish");
    assert!(rep.run.shutdown.iter().all(|(id, ..)| *id != lead), "shutdown commanded the GPS-less vehicle");
    let lost: Vec<_> = rep.run.events.iter().filter(|e| e.kind == MissionEventKind::EstimateLost).collect();
    assert_eq!(lost.len(), 1, "{lost:?}");
    assert_eq!(lost[0].uav, Some(u32::from(lead)), "{lost:?}");
    assert!(lost[0].detail.contains("no absolute horizontal position"), "{:?}", lost[0].detail);
    let detect_s = lost[0].t_s - t_loss;
    assert!(detect_s >= 7.0, "taken out {detect_s:.1} s after the loss, before its EKF said so");
    // Its modes after the loss: GUIDED, then its own LAND, never GUIDED again.
    let after_land: Vec<u32> = modes.iter().skip_while(|m| **m != AP_LAND).copied().collect();
    assert!(!after_land.is_empty(), "it never landed: modes {modes:?}");
    assert!(!after_land.contains(&AP_GUIDED), "the commander switched it back: modes {modes:?}");
    assert!(closest >= 3.0, "a neighbour came {closest:.2} m from the GPS-less UAV {lead}");
    eprintln!(
        "GPS-less UAV {lead}: estimate_lost {detect_s:.1} s after the loss (mission time), modes {modes:?}, \
         its neighbours' closest approach {closest:.2} m (fleet truth)"
    );
}

/// The guarded kill: without the sysids repeated in `confirm` it is refused
/// (400) and nothing reaches the vehicle (still armed, still in the group);
/// confirmed, the vehicle is force-disarmed in the air, named `killed`, out
/// of its group (which reconfigures and arrives), and a second kill of it is
/// a conflict.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_needs_the_sysids_confirmed_then_force_disarms_and_the_group_flies_on() {
    let dir = tempfile::tempdir().unwrap();
    let tracker = TaskTracker::new();
    let r = demo::launch(&options(dir.path()), &tracker).await.expect("launch");
    let st = wait_status(&r, 60, |s| s.mission.phase == "flying" && s.mission.t_s > 25.0).await;
    let (lead, others) = leader(&st);
    // Every vehicle's battery is in the status (the built-in ones: a 3S
    // pack, 12.6 V full, draining 4 % a minute while armed).
    for v in &st.vehicles {
        assert!(
            v.battery.is_some_and(|b| (12.0..=12.6).contains(&b.voltage_v)
                && b.remaining_pct.is_some_and(|p| (80..=100).contains(&p))),
            "UAV {}: {:?}",
            v.sysid,
            v.battery
        );
    }
    // And its GPS: the built-in receivers have a 3-D fix with 10 satellites.
    for v in &st.vehicles {
        let g = v.gps.as_ref().unwrap_or_else(|| panic!("UAV {}: no GPS in the status", v.sysid));
        assert_eq!((g.fix_type, g.satellites), (3, Some(10)), "UAV {}: {g:?}", v.sysid);
    }
    let h = r.fleet.handles().iter().find(|h| h.sysid == lead).expect("the leader").clone();
    for bad in [
        json!({"uavs": [lead]}),
        json!({"uavs": [lead], "confirm": others[0].to_string()}),
        json!({"uavs": [], "confirm": ""}),
    ] {
        let (code, body) = post(&r, "/v1/kill", bad.clone()).await;
        assert_eq!(code, 400, "{bad} -> {body}");
    }
    // Nothing was sent: a second later it is armed, flying, in its group.
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert!(h.state().armed, "an unconfirmed kill reached the vehicle");
    let st = wait_status(&r, 5, |_| true).await;
    assert!(
        st.groups.iter().any(|g| g.members.contains(&u32::from(lead))),
        "an unconfirmed kill took it out"
    );
    let (code, body) = post(&r, "/v1/kill", json!({"uavs": [lead], "confirm": lead.to_string()})).await;
    assert_eq!(code, 200, "{body}");
    assert_eq!(body["killed"], json!([lead]), "{body}");
    let s = h.wait_for(Duration::from_secs(10), |s| !s.armed).await;
    assert!(s.is_some(), "UAV {lead} was not disarmed by the kill");
    let st = wait_status(&r, 10, |s| s.vehicles.iter().any(|v| v.sysid == lead && v.state == "killed")).await;
    assert!(
        st.groups.iter().all(|g| !g.members.contains(&u32::from(lead))),
        "the killed UAV is still in a group"
    );
    let (code, body) = post(&r, "/v1/kill", json!({"uavs": [lead], "confirm": lead.to_string()})).await;
    assert_eq!(code, 409, "{body}");
    // It falls, and lies on the ground.
    let s = h.wait_for(Duration::from_secs(15), |s| s.landed).await;
    assert!(s.is_some(), "the killed UAV {lead} never reached the ground: {:?}", h.state().local_position);
    let st = wait_status(&r, 90, |s| s.mission.phase == "done").await;
    for id in &others {
        assert!(dist(&st, *id, [95.0, 97.0]) < 8.0, "UAV {id} did not arrive");
    }
    let rep = demo::finish(r, None, true, &tracker).await.expect("finish");
    assert!(rep.run.shutdown.iter().all(|(id, ..)| *id != lead), "shutdown commanded the killed vehicle");
}

/// A vehicle whose battery runs low mid-flight (its built-in autopilot's
/// SYS_STATUS says 22 %) leaves the swarm and returns to launch on the
/// commander's word, before any failsafe of its own; the group reconfigures
/// around it and arrives.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_vehicle_low_on_battery_is_sent_home_and_the_others_arrive() {
    const AP_RTL: u32 = 6;
    let dir = tempfile::tempdir().unwrap();
    let tracker = TaskTracker::new();
    let r = demo::launch(&options(dir.path()), &tracker).await.expect("launch");
    let st = wait_status(&r, 60, |s| s.mission.phase == "flying" && s.mission.t_s > 20.0).await;
    let (lead, others) = leader(&st);
    let h = r.fleet.handles().iter().find(|h| h.sysid == lead).expect("the leader").clone();
    h.set_battery(22.0);
    let s = h.wait_for(Duration::from_secs(20), |s| s.custom_mode == AP_RTL).await;
    assert!(s.is_some(), "UAV {lead} was not sent home: mode {}", h.state().custom_mode);
    let st = wait_status(&r, 10, |s| s.groups.iter().all(|g| !g.members.contains(&u32::from(lead)))).await;
    let v = st.vehicles.iter().find(|v| v.sysid == lead).expect("the low one");
    assert_eq!(v.battery.and_then(|b| b.remaining_pct), Some(22), "{:?}", v.battery);
    let st = wait_status(&r, 90, |s| s.mission.phase == "done").await;
    for id in &others {
        assert!(dist(&st, *id, [95.0, 97.0]) < 8.0, "UAV {id} did not arrive");
    }
    let rep = demo::finish(r, None, true, &tracker).await.expect("finish");
    let low: Vec<_> = rep.run.events.iter().filter(|e| e.kind == MissionEventKind::BatteryLow).collect();
    assert_eq!(low.len(), 1, "{low:?}");
    assert_eq!(low[0].uav, Some(u32::from(lead)));
    assert!(low[0].detail.starts_with("battery 22 %"), "{}", low[0].detail);
    // The run's summary keeps each vehicle's battery: the low one's lowest
    // is what its autopilot said, the others' stayed high.
    let s = rep.run.summary.as_ref().expect("summary");
    assert!(s.success, "the one sent home is out of the verdict: {s:?}");
    for u in &s.uavs {
        let b = u.battery_pct.unwrap_or_else(|| panic!("UAV {}: no battery in the summary", u.id));
        if u.id == swarmcore::swarm::UavId::from(lead) {
            assert!(b.min <= 22, "UAV {}: {b:?}", u.id);
        } else {
            assert!(b.min >= 80, "UAV {}: {b:?}", u.id);
        }
    }
    assert_eq!(rep.run.status.mission.separation_breaches, 0, "breaches: {:?}", rep.run.events);
}
