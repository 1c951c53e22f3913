//! Another site's vehicles as this site plans them, sans-I/O (a
//! [`Mission`] over the fake `Vehicles`): each state message is run
//! forward from when it was sent, not from the tick that applies it.

use crate::common::fake_vehicles::*;
use std::path::Path;
use swarmcore::api::status::{Command, CommandError, MissionEventKind};
use swarmcore::commander::cluster::{HoldPoint, SiteGroup, SiteMessage, SiteVehicle};
use swarmcore::commander::config::MissionConfig;
use swarmcore::commander::mission::Mission;

/// One vehicle of site A (this one), and its `[cluster]`.
fn site_a() -> MissionConfig {
    let t = format!(
        "[mission]\nname = \"two sites\"\norigin = [{}, {}, {}]\n\
         [safety]\ngeofence = [[-20.0, -20.0], [-20.0, 120.0], [120.0, 120.0], [120.0, -20.0]]\n\
         [[groups]]\nid = 0\ntarget = [60.0, 60.0]\ncruise_alt_m = 10.0\n\
         [[vehicles]]\nsysid = 1\nendpoint = \"udpin:127.0.0.1:14601\"\n\
         [cluster]\nsite = \"A\"\n",
        ZURICH[0], ZURICH[1], ZURICH[2]
    );
    MissionConfig::parse(&t, Path::new("a.toml")).expect("mission parses")
}

/// Site B's state: its vehicle 1 in the air at (10, 40) flying north at 2 m/s.
fn from_b(cfg: &MissionConfig) -> SiteMessage {
    SiteMessage {
        site: "B".into(),
        boot_us: 1,
        seq: 1,
        t_s: 0.0,
        sent_unix_us: 0,
        hash: cfg.mission_hash(),
        vehicles: vec![SiteVehicle {
            sysid: 1,
            group: None,
            state: "released".into(),
            in_core: false,
            in_formation: false,
            airborne: true,
            pos: [10.0, 40.0, -10.0],
            vel: [2.0, 0.0, 0.0],
            telemetry_age_s: 0.0,
            dead_reckon_s: 3.0,
            hold: None,
        }],
        groups: Vec::new(),
    }
}

/// Where site A plans B/1 on the tick that applies a message `age_s` old.
fn planned_north(age_s: f64) -> f64 {
    let cfg = site_a();
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    let mut m = mission(cfg.clone());
    m.tick(&mut f, Vec::new(), 0.0);
    m.receive_sites([(from_b(&cfg), age_s)]);
    m.tick(&mut f, Vec::new(), 0.1);
    let b1 = m.status().vehicles.into_iter().find(|v| v.site.as_deref() == Some("B") && v.sysid == 1);
    b1.and_then(|v| v.pos).map(|p| p[0]).expect("B/1 planned")
}

#[test]
fn a_remote_vehicle_is_run_forward_from_its_messages_send_time_and_a_skew_is_bounded() {
    // Sent just now: where its owner put it.
    assert!((planned_north(0.0) - 10.0).abs() < 1e-9, "{}", planned_north(0.0));
    // Sent 0.3 s ago (a late tick, a slow link): 0.6 m on, at 2 m/s.
    assert!((planned_north(0.3) - 10.6).abs() < 1e-9, "{}", planned_north(0.3));
    // Sent 5 s ago by the clocks: more likely a skew between the two sites'
    // clocks; counted as 1 s at most (MAX_MESSAGE_AGE_S).
    assert!((planned_north(5.0) - 12.0).abs() < 1e-9, "{}", planned_north(5.0));
    // A clock behind ours (a negative age) counts as none.
    assert!((planned_north(-2.0) - 10.0).abs() < 1e-9, "{}", planned_north(-2.0));
}

/// Where site A plans B/1 at each of `at_s`, after one message of B (B/1
/// at (10, 40) flying north at 2 m/s, its hold point `hold`) and silence.
fn planned_after_silence(hold: Option<HoldPoint>, at_s: &[f64]) -> Vec<[f64; 3]> {
    let cfg = site_a();
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    let mut m = mission(cfg.clone());
    m.tick(&mut f, Vec::new(), 0.0);
    let mut msg = from_b(&cfg);
    msg.vehicles[0].hold = hold;
    m.receive_sites([(msg, 0.0)]);
    let mut out = Vec::new();
    for &t in at_s {
        m.tick(&mut f, Vec::new(), t);
        let b1 = m.status().vehicles.into_iter().find(|v| v.site.as_deref() == Some("B") && v.sysid == 1);
        out.push(b1.and_then(|v| v.pos).expect("B/1 planned"));
    }
    out
}

#[test]
fn a_silent_sites_arducopter_is_planned_onto_its_hold_point_past_it_and_back() {
    // B's last setpoint ran on would hold it at (16, 41) (its target a
    // metre east of its position), reached 3 s after the message (applied
    // on the 0.1 s tick, so at 3.1 s), 2 m/s north.
    let hold = HoldPoint { pos: [16.0, 41.0, -10.0], vel: [2.0, 0.0, 0.0], in_s: 3.0 };
    let times: Vec<f64> = (1..=300).map(|i| i as f64 * 0.1).collect();
    let plan = planned_after_silence(Some(hold), &times);
    let near = |p: [f64; 3], q: [f64; 3]| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
    assert!(near(plan[30], hold.pos) < 1e-6, "at 3.1 s: the hold point, not {:?}", plan[30]);
    let past = plan.iter().map(|p| p[0] - 16.0).fold(f64::MIN, f64::max);
    assert!(past > 0.8 && past < 3.0, "overshoots it by {past:.2} m");
    assert!(near(plan[299], hold.pos) < 1e-9, "stands at it at 30 s: {:?}", plan[299]);
    // Without a hold point (a PX4, an older site): braked to a stand where
    // its measured velocity ran out, 6 m on plus the brake.
    let plan = planned_after_silence(None, &[0.1, 30.0]);
    assert!(plan[1][0] > 16.0 && (plan[1][1] - 40.0).abs() < 1e-9, "{:?}", plan[1]);
}

/// Site B's word on group 0: its target `[n, e]` at `version`, given at site `by`.
fn b_says_group_0(cfg: &MissionConfig, seq: u64, target: [f64; 2], version: u64, by: &str) -> SiteMessage {
    SiteMessage {
        seq,
        groups: vec![SiteGroup { id: 0, target, version, by: by.into(), cruise_alt_m: 10.0 }],
        ..from_b(cfg)
    }
}

#[test]
fn a_groups_new_target_given_at_any_site_reaches_every_site_and_the_newest_wins() {
    let cfg = site_a();
    let mut f = Fleet::new(zurich());
    f.add_at(1, 0.0, 0.0);
    let mut m = mission(cfg.clone());
    m.tick(&mut f, Vec::new(), 0.0);
    let group_0 = |m: &Mission| {
        let g = m.site_groups().into_iter().find(|g| g.id == 0).expect("group 0 known");
        (g.target, g.version, g.by)
    };
    assert_eq!(group_0(&m), ([60.0, 60.0], 0, String::new()), "the mission file's");
    // B gives it a new target: taken here, said once.
    m.receive_sites([(b_says_group_0(&cfg, 1, [30.0, 40.0], 1, "B"), 0.0)]);
    let out = m.tick(&mut f, Vec::new(), 0.1);
    assert_eq!(group_0(&m), ([30.0, 40.0], 1, "B".to_string()));
    let said: Vec<_> = out.events.iter().filter(|e| e.kind == MissionEventKind::GroupTarget).collect();
    assert_eq!(said.len(), 1, "{:?}", out.events);
    assert_eq!(said[0].facts.group, Some(0));
    assert!(said[0].detail.contains("set at site B (version 1)"), "{}", said[0].detail);
    // Given here: the next version, ours.
    let t = Command::SetTarget { group: 0, target: [50.0, 20.0] };
    let reply = command(&mut m, &mut f, t, 0.2).expect("retarget");
    assert_eq!(reply, serde_json::json!({"group": 0, "target": [50.0, 20.0]}));
    assert_eq!(group_0(&m), ([50.0, 20.0], 2, "A".to_string()));
    // B's older word changes nothing (and is not said again).
    m.receive_sites([(b_says_group_0(&cfg, 2, [30.0, 40.0], 1, "B"), 0.0)]);
    let out = m.tick(&mut f, Vec::new(), 0.3);
    assert_eq!(group_0(&m).0, [50.0, 20.0]);
    assert!(out.events.iter().all(|e| e.kind != MissionEventKind::GroupTarget));
    // Given at both sites at once (the same version): the greater site name wins, on both.
    m.receive_sites([(b_says_group_0(&cfg, 3, [10.0, 90.0], 2, "B"), 0.0)]);
    m.tick(&mut f, Vec::new(), 0.4);
    assert_eq!(group_0(&m), ([10.0, 90.0], 2, "B".to_string()));
    // A group no site has is refused, named.
    let unknown = command(&mut m, &mut f, Command::SetTarget { group: 7, target: [1.0, 1.0] }, 0.5);
    assert!(matches!(unknown, Err(CommandError::Unknown(ref s)) if s.contains("group 7")), "{unknown:?}");
}
