//! Another site's vehicles as this site plans them, sans-I/O (a
//! [`Mission`] over the fake `Vehicles`): each state message is run
//! forward from when it was sent, not from the tick that applies it.

use crate::common::fake_vehicles::*;
use std::path::Path;
use swarmcore::commander::cluster::{SiteMessage, SiteVehicle};
use swarmcore::commander::config::MissionConfig;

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
        }],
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
