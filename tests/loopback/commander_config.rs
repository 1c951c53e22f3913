//! Mission files the commander must refuse, with a message naming the file,
//! the key, the line and the value at fault.

use std::path::Path;
use swarmcore::api::status::MissionEventKind;
use swarmcore::commander::config::MissionConfig;
use swarmcore::commander::service::{self, RunOptions};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

fn mission(vehicles: &str) -> String {
    format!("[mission]\nname = \"cfg\"\n\n[[groups]]\nid = 0\ntarget = [50.0, 50.0]\n\n{vehicles}")
}

#[test]
fn duplicate_sysid_is_refused_naming_file_key_line_and_sysid() {
    let text = mission(
        "[[vehicles]]\nsysid = 7\nendpoint = \"udpin:127.0.0.1:14550\"\n\n[[vehicles]]\nsysid = 7\nendpoint = \"udpin:127.0.0.1:14551\"\n",
    );
    let e = MissionConfig::parse(&text, Path::new("fleet.toml")).unwrap_err().to_string();
    assert!(e.starts_with("fleet.toml:13:"), "{e}");
    assert!(e.contains("uav[1].sysid") && e.contains("duplicate sysid 7"), "{e}");
}

#[test]
fn bad_keys_and_values_are_refused_with_their_line() {
    let cases = [
        ("[[vehicles]]\nsysid = 1\nendpoint = \"tcp:127.0.0.1:5760\"\n", "uav[0].endpoint", 10),
        ("[[vehicles]]\nsysid = 1\nendpoint = \"udpin:127.0.0.1:14550\"\nspeed = 3\n", "speed", 11),
        ("[[vehicles]]\nsysid = 1\nendpoint = \"udpout:127.0.0.1:0\"\n", "cannot send", 10),
    ];
    for (v, what, line) in cases {
        let e = MissionConfig::parse(&mission(v), Path::new("m.toml")).unwrap_err().to_string();
        assert!(e.contains(what) && e.starts_with(&format!("m.toml:{line}")), "{what}: {e}");
    }
    let far = mission("[[vehicles]]\nsysid = 1\nendpoint = \"udpin:127.0.0.1:14550\"\n")
        + "\n[safety]\ngeofence = [[0.0, 0.0], [0.0, 20.0], [20.0, 20.0], [20.0, 0.0]]\n";
    let e = MissionConfig::parse(&far, Path::new("m.toml")).unwrap_err().to_string();
    assert!(e.contains("group[0].target") && e.contains("outside the geofence"), "{e}");
    let rate = mission("[[vehicles]]\nsysid = 1\nendpoint = \"udpin:127.0.0.1:14550\"\n")
        .replace("name = \"cfg\"", "rate_hz = 80.0");
    let e = MissionConfig::parse(&rate, Path::new("m.toml")).unwrap_err().to_string();
    assert!(e.contains("mission.rate_hz") && e.contains("1-50 Hz"), "{e}");
}

async fn start_error(text: &str) -> String {
    let cfg = MissionConfig::parse(text, Path::new("m.toml")).expect("parses");
    let dir = tempfile::tempdir().unwrap();
    let mut ro = RunOptions::new(dir.path().to_path_buf());
    ro.status_line = false;
    ro.api_bind = Some(([127, 0, 0, 1], 0).into());
    let tracker = TaskTracker::new();
    match service::start(cfg, ro, CancellationToken::new(), &tracker).await {
        Ok(_) => panic!("started with a bad endpoint"),
        Err(e) => e.to_string(),
    }
}

#[tokio::test]
async fn unbindable_udpin_port_is_refused_naming_vehicle_and_port() {
    let taken = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let text = mission(&format!(
        "[[vehicles]]\nsysid = 1\nendpoint = \"udpin:127.0.0.1:14999\"\n\n[[vehicles]]\nsysid = 2\nendpoint = \"udpin:127.0.0.1:{port}\"\n"
    ))
    .replace("14999", &std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port().to_string());
    let e = start_error(&text).await;
    // The endpoint-opening error names the table as the file checks do.
    assert!(e.contains("uav[1].endpoint") && e.contains(&format!("udpin:127.0.0.1:{port}")), "{e}");
    assert!(e.contains("cannot bind"), "{e}");
}

#[tokio::test]
async fn unreachable_udpout_port_is_refused_naming_vehicle_and_port() {
    // A port nothing listens on: bind one, note it, close it.
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let text = mission(&format!("[[vehicles]]\nsysid = 3\nendpoint = \"udpout:127.0.0.1:{port}\"\n"));
    let e = start_error(&text).await;
    assert!(e.contains("uav[0].endpoint") && e.contains(&format!("127.0.0.1:{port}")), "{e}");
    assert!(e.contains("unreachable"), "{e}");
}

#[tokio::test]
async fn vehicles_that_never_connect_abort_the_mission_naming_who_is_missing() {
    let text = "[mission]\nconnect_timeout_s = 2.0\n[api]\nenabled = false\n[[groups]]\nid = 0\ntarget = [50.0, 50.0]\n\
        [[vehicles]]\nsysid = 1\nendpoint = \"udpin:127.0.0.1:0\"\n[[vehicles]]\nsysid = 2\nendpoint = \"udpin:127.0.0.1:0\"\n";
    let cfg = MissionConfig::parse(text, Path::new("m.toml")).expect("parses");
    let dir = tempfile::tempdir().unwrap();
    let mut ro = RunOptions::new(dir.path().to_path_buf());
    ro.status_line = false;
    ro.plots = false;
    ro.clock = swarmcore::clock::ScaledClock::with_speedup(4.0);
    let tracker = TaskTracker::new();
    let h = service::start(cfg, ro, CancellationToken::new(), &tracker).await.expect("start");
    let rep =
        tokio::time::timeout(std::time::Duration::from_secs(20), h.task).await.expect("ends").expect("task");
    let e = rep.events.iter().find(|e| e.kind == MissionEventKind::Aborted).expect("an abort");
    assert!(e.detail.contains("0 of 2"), "{}", e.detail);
    assert!(
        e.detail.contains("sysid 1 (no heartbeat)") && e.detail.contains("sysid 2 (no heartbeat)"),
        "{}",
        e.detail
    );
}
