//! The operator's commands refuse the vehicles they do not apply to, sans-I/O
//! (a [`Mission`] over the fake `Vehicles`): `release`, `hold`, `resume`,
//! `dispatch` and `join` of a vehicle lost, preempted, killed, not ours,
//! refused at pre-flight or landing are a conflict (HTTP 409) that names the
//! vehicle and its state, and nothing is sent to it; `resume` also refuses
//! a released one (it rejoins with `join`).

use crate::common::fake_vehicles::*;
use swarmcore::api::status::{Command, CommandError, CommandRequest, Selection};
use swarmcore::commander::mission::{Mission, Phase};
use swarmcore::link::session::{Lifecycle, SessionEvent};

/// What the fake was asked to do to `id` so far, as counts (launch, take,
/// hold mode, setpoints, land, RTL, kill).
fn asked_of(f: &Fleet, id: u8) -> [usize; 7] {
    let n = |v: &Vec<u8>| v.iter().filter(|&&x| x == id).count();
    [n(&f.launched), n(&f.taken), n(&f.held), n(&f.setpoints), n(&f.landed), n(&f.rtl), n(&f.killed)]
}

fn state(m: &Mission, id: u8) -> String {
    m.status().vehicles.iter().find(|v| v.sysid == id).map(|v| v.state.clone()).unwrap_or_default()
}

/// The command of a case, for the vehicle named.
type MakeCommand = fn(u8) -> Command;

fn sel(id: u8) -> Selection {
    Selection { uavs: vec![u32::from(id)], site: None }
}

#[test]
fn commands_refuse_every_role_they_do_not_apply_to_and_send_it_nothing() {
    // 1-7 on the ground at 6 m spacing, 7 found armed 12 m up (not ours),
    // 8 outside the fence (refused at pre-flight), 9 on the ground.
    let mut f = Fleet::new(zurich());
    for id in 1..=7u8 {
        f.add_at(id, 0.0, 6.0 * f64::from(id - 1));
    }
    f.add_at(8, 300.0, 0.0);
    f.add_at(9, 0.0, 48.0);
    f.already_flying(7, 12.0);
    let mut m = mission(config(9, Some(7), true));
    run(&mut m, &mut f, 200.0, |m| m.phase() == Phase::Flying);
    assert_eq!(m.phase(), Phase::Flying);
    let mut t = m.status().mission.t_s;
    let mut next = || {
        t += 0.1;
        t
    };
    // Each vehicle into the role it is to be refused in.
    command(&mut m, &mut f, Command::Hold(sel(2)), next()).expect("hold 2");
    command(&mut m, &mut f, Command::Release(sel(3)), next()).expect("release 3");
    f.v.get_mut(&4).expect("4").lifecycle = Lifecycle::Lost;
    f.events.push((4, SessionEvent::Lost));
    f.events.push((5, SessionEvent::Preempted { mode: "LOITER".into() }));
    command(&mut m, &mut f, Command::Kill { uavs: vec![6], confirm: "6".into(), site: None }, next())
        .expect("kill 6");
    command(&mut m, &mut f, Command::Land(sel(9)), next()).expect("land 9");
    for _ in 0..10 {
        m.tick(&mut f, Vec::new(), next());
    }
    // The link's side of each, as a real session would say it.
    for (id, l) in
        [(1, Lifecycle::InSwarm), (2, Lifecycle::InSwarm), (5, Lifecycle::Preempted), (9, Lifecycle::Landing)]
    {
        f.v.get_mut(&id).expect("vehicle").lifecycle = l;
    }
    m.tick(&mut f, Vec::new(), next());
    let states: Vec<(u8, String)> = (1..=9).map(|id| (id, state(&m, id))).collect();
    let want = [
        "in_swarm",
        "holding",
        "released",
        "lost",
        "preempted",
        "killed",
        "uncontrolled",
        "refused",
        "landing",
    ];
    let want: Vec<(u8, String)> = (1..=9).zip(want.iter().map(|s| s.to_string())).collect();
    assert_eq!(states, want, "the roles to refuse in");

    let before: Vec<[usize; 7]> = (0..=9).map(|id| asked_of(&f, id)).collect();
    let not_ours = [4u8, 5, 6, 7, 8, 9];
    let cases: Vec<(&str, Vec<u8>, MakeCommand)> = vec![
        ("release", not_ours.to_vec(), |id| Command::Release(sel(id))),
        ("hold", not_ours.to_vec(), |id| Command::Hold(sel(id))),
        ("resume", [3].iter().chain(&not_ours).copied().collect(), |id| Command::Resume(sel(id))),
        ("dispatch", not_ours.to_vec(), |id| Command::Dispatch {
            uavs: vec![u32::from(id)],
            target: [60.0, 0.0],
            site: None,
        }),
        // 7, armed in the air and not ours, is one `join` takes.
        ("join", vec![4, 5, 6, 8, 9], |id| Command::Join {
            uavs: vec![u32::from(id)],
            group: None,
            site: None,
        }),
    ];
    let mut refusals = 0;
    for (verb, ids, make) in &cases {
        for &id in ids {
            let was = state(&m, id);
            let r = command(&mut m, &mut f, make(id), next());
            let e = r.expect_err(&format!("{verb} of UAV {id} ({was}) was accepted"));
            assert!(matches!(e, CommandError::Conflict(_)), "{verb} {id} ({was}): {e:?}");
            assert!(e.message().contains(&format!("UAV {id}")), "{verb} {id} ({was}): {e}");
            assert_eq!(state(&m, id), was, "{verb} of UAV {id} changed its state");
            refusals += 1;
        }
    }
    assert_eq!(refusals, 6 + 6 + 7 + 6 + 5, "every case was tried");
    for _ in 0..30 {
        m.tick(&mut f, Vec::new(), next());
    }
    for id in 3..=9u8 {
        let now = asked_of(&f, id);
        let mut then = before[usize::from(id)];
        // The released one is held under our setpoints all along.
        if id == 3 {
            then[3] = now[3];
        }
        assert_eq!(now, then, "UAV {id} ({}) was sent something after its refusals", state(&m, id));
    }
    // The commands themselves work where they apply.
    command(&mut m, &mut f, Command::Resume(sel(2)), next()).expect("resume of the held one");
    command(&mut m, &mut f, Command::Hold(sel(1)), next()).expect("hold of one in the swarm");
    command(&mut m, &mut f, Command::Release(sel(1)), next()).expect("release of a held one");
    assert_eq!(state(&m, 1), "released");
}

/// Three vehicles 4 m apart flying as one group (the link says so too):
/// the mission, the fleet, the group and the mission time.
fn three_flying() -> (Mission, Fleet, u32, f64) {
    let mut f = Fleet::new(zurich());
    for id in 1..=3u8 {
        f.add_at(id, 0.0, 4.0 * f64::from(id - 1));
    }
    let mut m = mission(config(3, None, true));
    run(&mut m, &mut f, 200.0, |m| m.phase() == Phase::Flying);
    assert_eq!(m.phase(), Phase::Flying);
    for id in 1..=3u8 {
        f.v.get_mut(&id).expect("vehicle").lifecycle = Lifecycle::InSwarm;
    }
    let group = m.status().groups.first().map(|g| g.id).expect("the group flies");
    let t = m.status().mission.t_s;
    (m, f, group, t)
}

/// `join` of a vehicle flying in a group: into its own group (or none
/// named) it is already in; into another, refused (409) with nothing
/// changed, and released first it goes.
#[test]
fn a_vehicle_in_a_group_joins_another_only_once_released() {
    let (mut m, mut f, group, mut t) = three_flying();
    let mut next = || {
        t += 0.1;
        t
    };
    let to = [40.0, 0.0];
    let reply = command(&mut m, &mut f, Command::Dispatch { uavs: vec![3], target: to, site: None }, next());
    let other =
        reply.as_ref().ok().and_then(|r| r["group"].as_u64()).expect("dispatch 3: its new group") as u32;
    let join = |g| Command::Join { uavs: vec![3], group: g, site: None };
    command(&mut m, &mut f, join(Some(other)), next()).expect("join of its own group");
    command(&mut m, &mut f, join(None), next()).expect("join of no group named");
    let e = command(&mut m, &mut f, join(Some(group)), next()).expect_err("join of another group");
    assert_eq!(swarmcore::api::http_status(&e), 409, "{e}");
    assert!(e.to_string().contains(&format!("UAV 3 flies in group {other}")), "{e}");
    let group_of_3 =
        |m: &Mission| m.status().vehicles.into_iter().find(|v| v.sysid == 3).and_then(|v| v.group);
    assert_eq!(group_of_3(&m), Some(other), "a refused join changes nothing");
    command(&mut m, &mut f, Command::Release(sel(3)), next()).expect("release 3");
    command(&mut m, &mut f, join(Some(group)), next()).expect("join once released");
    for _ in 0..10 {
        m.tick(&mut f, Vec::new(), next());
    }
    assert_eq!(group_of_3(&m), Some(group), "released, then joined: back in group {group}");
}

#[test]
fn a_new_target_or_fresh_telemetry_flies_on_what_the_mission_held_never_what_the_operator_held() {
    let (mut m, mut f, group, mut t) = three_flying();
    let mut next = || {
        t += 0.1;
        t
    };
    let states = |m: &Mission| (1..=3u8).map(|id| state(m, id)).collect::<Vec<_>>();
    command(&mut m, &mut f, Command::Hold(sel(2)), next()).expect("hold 2");
    // The group's target where it stands: it arrives, and the mission holds 1 and 3.
    let here = Command::SetTarget { group, target: [0.0, 4.0] };
    command(&mut m, &mut f, here, next()).expect("target here");
    for _ in 0..20 {
        m.tick(&mut f, Vec::new(), next());
    }
    assert_eq!(states(&m), ["holding"; 3], "arrived: the mission holds 1 and 3, the operator 2");
    // A new target flies on the mission's holds only.
    let away = Command::SetTarget { group, target: [40.0, 40.0] };
    command(&mut m, &mut f, away, next()).expect("target away");
    m.tick(&mut f, Vec::new(), next());
    assert_eq!(states(&m), ["in_swarm", "holding", "in_swarm"], "a new target");
    // Stale telemetry holds 3 out of the core; fresh again it flies on; 2 stays held.
    f.v.get_mut(&3).expect("3").telemetry_age_s = 5.0;
    m.tick(&mut f, Vec::new(), next());
    let stale = m.status().vehicles.iter().find(|v| v.sysid == 3).is_some_and(|v| v.link.stale);
    assert!(stale, "3's telemetry is stale");
    assert_eq!(states(&m), ["in_swarm", "holding", "holding"], "3 stale");
    f.v.get_mut(&3).expect("3").telemetry_age_s = 0.0;
    for _ in 0..3 {
        m.tick(&mut f, Vec::new(), next());
    }
    assert_eq!(states(&m), ["in_swarm", "holding", "in_swarm"], "3 fresh again");
    command(&mut m, &mut f, Command::Resume(sel(2)), next()).expect("resume 2");
    m.tick(&mut f, Vec::new(), next());
    assert_eq!(states(&m), ["in_swarm"; 3], "the operator's resume");
    assert_eq!(m.phase(), Phase::Flying);
}

#[test]
fn a_pending_join_waits_out_a_stale_hold_and_a_failure_ends_it_until_the_operator_joins() {
    let (mut m, mut f, group, mut t) = three_flying();
    let mut next = || {
        t += 0.1;
        t
    };
    let states = |m: &Mission| (1..=3u8).map(|id| state(m, id)).collect::<Vec<_>>();
    let joins = |events: &[swarmcore::api::status::MissionEvent]| -> Vec<(u32, Option<u32>)> {
        events
            .iter()
            .filter(|e| e.kind == swarmcore::api::status::MissionEventKind::Join)
            .filter_map(|e| Some((e.uav?, e.facts.group)))
            .collect()
    };
    // Stale, 3 holds out of the core with its join pending; fresh, it
    // makes it, into the group it left.
    f.v.get_mut(&3).expect("3").telemetry_age_s = 5.0;
    m.tick(&mut f, Vec::new(), next());
    assert_eq!(states(&m), ["in_swarm", "in_swarm", "holding"], "3 stale");
    f.v.get_mut(&3).expect("3").telemetry_age_s = 0.0;
    let mut events = Vec::new();
    for _ in 0..3 {
        events.extend(m.tick(&mut f, Vec::new(), next()).events);
    }
    assert_eq!(states(&m), ["in_swarm"; 3], "3 fresh again");
    assert_eq!(joins(&events), [(3, Some(group))], "{events:?}");
    // Stale again, then its link lost: the failure ends the pending join.
    // Its heartbeat back and its telemetry fresh, it waits for the operator
    // (rejoin = "operator", the default).
    f.v.get_mut(&3).expect("3").telemetry_age_s = 5.0;
    m.tick(&mut f, Vec::new(), next());
    f.v.get_mut(&3).expect("3").lifecycle = Lifecycle::Lost;
    f.events.push((3, SessionEvent::Lost));
    m.tick(&mut f, Vec::new(), next());
    assert_eq!(state(&m, 3), "lost");
    f.v.get_mut(&3).expect("3").telemetry_age_s = 0.0;
    f.v.get_mut(&3).expect("3").lifecycle = Lifecycle::Recovered;
    f.events.push((3, SessionEvent::Recovered));
    let mut events = Vec::new();
    for _ in 0..5 {
        events.extend(m.tick(&mut f, Vec::new(), next()).events);
    }
    assert_eq!(joins(&events), [], "no join without the operator: {events:?}");
    assert_ne!(state(&m, 3), "in_swarm");
    // The operator's join names the group: 3 rejoins it, under its next generation.
    let (reply, mut rx) = tokio::sync::oneshot::channel();
    let join =
        CommandRequest { command: Command::Join { uavs: vec![3], group: Some(group), site: None }, reply };
    let events = m.tick(&mut f, vec![join], next()).events;
    assert!(rx.try_recv().is_ok_and(|r| r.is_ok()), "join 3");
    assert_eq!(joins(&events), [(3, Some(group))], "{events:?}");
    let v3 = m.status().vehicles.into_iter().find(|v| v.sysid == 3).expect("3");
    assert_eq!(v3.generation, 1, "a rejoin after a failure is under the next generation");
}
