//! One mission flown from two sites over Zenoh, on loopback: two `swarmcore
//! run` processes (site A, site B), each with a built-in fleet of its own
//! (`swarmcore sitl`, two ArduPilot-like vehicles each, sysids 1 and 2 on
//! both sites: a vehicle is named by (site, sysid)), groups whose paths
//! cross between the sites. The Zenoh sessions listen and connect only on
//! 127.0.0.1 (multicast scouting and gossip off).
//!
//! Truth: each site's own telemetry of its own vehicles (its `GET
//! /v1/status`, both sampled at the same instant); once site B's commander
//! is killed, its vehicles' own MAVLink position reports (the test binds
//! the ports they send to).

mod common;

use common::autopilots::{Fix, Truth};
use common::process::Line;
use std::net::{TcpListener, UdpSocket};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use swarmcore::api::cli::Client;
use swarmcore::api::status::Status;
use swarmcore::frame::{Geodetic, NedFrame};

const ORIGIN: [f64; 3] = [-35.363261, 149.165230, 584.0];
const MIN_SEPARATION_M: f64 = 3.0;
/// Site A flies from (0, 0) to (60, 60); site B from (0, 60) to (60, 0):
/// the paths cross at (30, 30), both groups at 10 m.
const TARGET_A: [f64; 2] = [60.0, 60.0];
const TARGET_B: [f64; 2] = [60.0, 0.0];
const HOME_B_EAST_M: f64 = 60.0;

fn free_tcp_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port()).unwrap_or(0)
}

fn free_udp_port() -> u16 {
    common::autopilots::free_udp_port()
}

/// A child process killed (by its pid) when dropped.
struct Proc {
    name: &'static str,
    child: Child,
    lines: mpsc::Receiver<Line>,
    log: Vec<String>,
}

impl Proc {
    fn spawn(name: &'static str, args: &[String]) -> Proc {
        let mut child = Command::new(env!("CARGO_BIN_EXE_swarmcore"))
            .args(args)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("swarmcore binary");
        let lines = common::process::lines_of(child.stderr.take().expect("stderr"));
        Proc { name, child, lines, log: Vec::new() }
    }

    fn pump(&mut self) {
        while let Ok(l) = self.lines.try_recv() {
            self.log.push(l.text);
        }
    }

    /// The API address the run prints (`live view: http://ADDR/`), bounded.
    fn api(&mut self, limit: Duration) -> String {
        let deadline = Instant::now() + limit;
        while Instant::now() < deadline {
            if let Ok(l) = self.lines.recv_timeout(Duration::from_millis(200)) {
                self.log.push(l.text.clone());
                if let Some(rest) = l.text.split("live view: http://").nth(1) {
                    return rest.split('/').next().unwrap_or_default().to_string();
                }
            }
        }
        let tail = self.tail();
        panic!("{}: no API address within {limit:?}:\n{tail}", self.name);
    }

    fn tail(&mut self) -> String {
        self.pump();
        let n = self.log.len();
        self.log[n.saturating_sub(30)..].join("\n")
    }

    fn alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A built-in fleet of two ArduPilot-like vehicles (sysids 1, 2) sending
/// to `gcs_port` (vehicle i to `gcs_port + i`), homes about `east_m` east
/// of the mission origin.
fn fleet(name: &'static str, gcs_port: u16, east_m: f64) -> Proc {
    let home = NedFrame::new(Geodetic::new(ORIGIN[0], ORIGIN[1], ORIGIN[2]))
        .to_geodetic(swarmcore::frame::Vec3::new(0.0, east_m, 0.0));
    let args: Vec<String> = [
        "sitl",
        "--vehicles",
        "2",
        "--autopilot",
        "ardupilot",
        "--mode",
        "client",
        "--gcs",
        &format!("127.0.0.1:{gcs_port}"),
        "--gcs-port-per-vehicle",
        "--base-port",
        "0",
        "--base-sysid",
        "1",
        "--spacing-m",
        "8",
        // One argument: a negative latitude would read as a flag.
        &format!("--origin={},{},{}", home.lat_deg, home.lon_deg, ORIGIN[2]),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    Proc::spawn(name, &args)
}

/// One site's mission file: the shared groups, world and safety, and only
/// its own two vehicles.
fn mission(site: &str, gcs_port: u16, group: u32, cluster: &str) -> String {
    format!(
        r#"
[mission]
name = "two sites"
rate_hz = 10.0
origin = [{}, {}, {}]
connect_timeout_s = 30.0
takeoff_timeout_s = 30.0
takeoff_stagger_s = 1.0
on_arrival = "hold"
exit_when_done = true
max_duration_s = 120.0

[api]
bind = "127.0.0.1:0"

[safety]
geofence = [[-30.0, -30.0], [-30.0, 100.0], [100.0, 100.0], [100.0, -30.0]]
geofence_margin_m = 3.0
alt_floor_m = 3.0
alt_ceiling_m = 40.0
speed_cap_mps = 5.0
min_separation_m = {MIN_SEPARATION_M}
link_timeout_s = 3.0
stale_telemetry_s = 1.5

[controller]
v_max_mps = 3.0
a_max_mps2 = 2.5
arrival_radius_m = 6.0

[[group]]
id = 0
target = [{}, {}]
cruise_alt_m = 10.0

[[group]]
id = 1
target = [{}, {}]
cruise_alt_m = 10.0

[[uav]]
sysid = 1
endpoint = "udpin:127.0.0.1:{gcs_port}"
autopilot = "ardupilot"
group = {group}

[[uav]]
sysid = 2
endpoint = "udpin:127.0.0.1:{}"
autopilot = "ardupilot"
group = {group}

[cluster]
site = "{site}"
{cluster}
"#,
        ORIGIN[0],
        ORIGIN[1],
        ORIGIN[2],
        TARGET_A[0],
        TARGET_A[1],
        TARGET_B[0],
        TARGET_B[1],
        gcs_port + 1,
    )
}

fn status(api: &str) -> Option<Status> {
    let c = Client::new(&format!("http://{api}"), None);
    let (code, v) = c.get("/v1/status").ok()?;
    (code == 200).then(|| serde_json::from_value(v).ok()).flatten()
}

/// Each site's own vehicles (site, sysid, position) from its status.
fn own(s: &Status) -> Vec<(String, u8, [f64; 3])> {
    s.vehicles
        .iter()
        .filter(|v| v.link.frames_in > 0)
        .filter_map(|v| Some((v.site.clone()?, v.sysid, v.pos?)))
        .collect()
}

/// `POST path body` on a site's API: (HTTP status, JSON body).
fn post(api: &str, path: &str, body: serde_json::Value) -> (u16, serde_json::Value) {
    Client::new(&format!("http://{api}"), None).post(path, &body).expect("http")
}

fn flying(s: &Status) -> bool {
    matches!(s.mission.phase.as_str(), "flying" | "ending" | "done")
}

fn dist2(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn to_target(p: [f64; 3], t: [f64; 2]) -> f64 {
    ((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2)).sqrt()
}

struct Sites {
    _dir: tempfile::TempDir,
    fleet_a: Proc,
    fleet_b: Proc,
    run_a: Proc,
    run_b: Proc,
    api_a: String,
    api_b: String,
    gcs_b: u16,
}

fn start_sites() -> Sites {
    let dir = tempfile::tempdir().expect("tmp");
    let (gcs_a, gcs_b) = loop {
        let (a, b) = (free_udp_port(), free_udp_port());
        let free = |p: u16| UdpSocket::bind(("127.0.0.1", p + 1)).is_ok();
        if a != b && a.abs_diff(b) > 1 && free(a) && free(b) {
            break (a, b);
        }
    };
    let zenoh_a = free_tcp_port();
    let zenoh_b = free_tcp_port();
    let fa = mission("A", gcs_a, 0, &format!("listen = [\"tcp/127.0.0.1:{zenoh_a}\"]"));
    let fb = mission(
        "B",
        gcs_b,
        1,
        &format!("listen = [\"tcp/127.0.0.1:{zenoh_b}\"]\nconnect = [\"tcp/127.0.0.1:{zenoh_a}\"]"),
    );
    let (pa, pb) = (dir.path().join("a.toml"), dir.path().join("b.toml"));
    std::fs::write(&pa, fa).expect("a.toml");
    std::fs::write(&pb, fb).expect("b.toml");
    let fleet_a = fleet("fleet A", gcs_a, 0.0);
    let fleet_b = fleet("fleet B", gcs_b, HOME_B_EAST_M);
    let run = |name: &'static str, cfg: &Path, out: &Path| {
        let args: Vec<String> = vec![
            "run".into(),
            "--no-status".into(),
            "--config".into(),
            cfg.display().to_string(),
            "--out".into(),
            out.display().to_string(),
        ];
        Proc::spawn(name, &args)
    };
    let mut run_a = run("site A", &pa, &dir.path().join("run-a"));
    let mut run_b = run("site B", &pb, &dir.path().join("run-b"));
    let api_a = run_a.api(Duration::from_secs(20));
    let api_b = run_b.api(Duration::from_secs(20));
    Sites { _dir: dir, fleet_a, fleet_b, run_a, run_b, api_a, api_b, gcs_b }
}

#[test]
fn two_sites_keep_their_separation_where_their_paths_cross_and_both_arrive() {
    let mut s = start_sites();
    let t0 = Instant::now();
    let mut closest = f64::INFINITY;
    let mut closest_at = String::new();
    let mut saw_remote = false;
    let mut arrived: [Option<f64>; 2] = [None, None];
    let mut last = (None, None);
    // Bounded: 100 s of wall time, sampled at about 10 Hz.
    while t0.elapsed() < Duration::from_secs(100) {
        let (a, b) = (status(&s.api_a), status(&s.api_b));
        if let (Some(a), Some(b)) = (&a, &b) {
            saw_remote |= a.vehicles.iter().any(|v| v.site.as_deref() == Some("B"));
            if flying(a) && flying(b) {
                for (_, ia, pa) in own(a).iter().filter(|v| v.0 == "A") {
                    for (_, ib, pb) in own(b).iter().filter(|v| v.0 == "B") {
                        let d = dist2(*pa, *pb);
                        if d < closest {
                            closest = d;
                            closest_at = format!("A/{ia} and B/{ib} at {:.1} s", t0.elapsed().as_secs_f64());
                        }
                    }
                }
            }
        }
        // Each site's arrival on its own (the first to arrive exits).
        for (k, (st, t)) in [(&a, TARGET_A), (&b, TARGET_B)].into_iter().enumerate() {
            let Some(st) = st else { continue };
            let mine: Vec<_> = own(st).into_iter().filter(|v| v.0 == ["A", "B"][k]).collect();
            if arrived[k].is_none() && mine.len() == 2 && mine.iter().all(|v| to_target(v.2, t) < 6.0) {
                arrived[k] = Some(t0.elapsed().as_secs_f64());
            }
        }
        if a.is_some() {
            last.0 = a;
        }
        if b.is_some() {
            last.1 = b;
        }
        if arrived.iter().all(Option::is_some) || !(s.run_a.alive() || s.run_b.alive()) {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let tails = format!("site A:\n{}\nsite B:\n{}", s.run_a.tail(), s.run_b.tail());
    eprintln!(
        "cross-site closest pair {closest:.2} m ({closest_at}); arrived A {:?} s, B {:?} s",
        arrived[0], arrived[1]
    );
    assert!(saw_remote, "site A never showed site B's vehicles\n{tails}");
    assert!(closest.is_finite(), "no cross-site pair was ever sampled\n{tails}");
    assert!(
        closest >= MIN_SEPARATION_M,
        "cross-site pair {closest:.2} m ({closest_at}) < {MIN_SEPARATION_M} m\n{tails}"
    );
    assert!(arrived[0].is_some(), "site A's group did not arrive: {:?}\n{tails}", last.0.map(|s| own(&s)));
    assert!(arrived[1].is_some(), "site B's group did not arrive: {:?}\n{tails}", last.1.map(|s| own(&s)));
    let _ = (&mut s.fleet_a, &mut s.fleet_b);
}

/// The mission-frame position of a truth fix.
fn ned(frame: &NedFrame, f: &Fix) -> [f64; 3] {
    let p = frame.to_ned(Geodetic::new(f.lat, f.lon, ORIGIN[2]));
    [p.x, p.y, p.z]
}

#[test]
fn site_b_killed_mid_flight_site_a_keeps_clear_of_its_vehicles_and_arrives() {
    let mut s = start_sites();
    let frame = NedFrame::new(Geodetic::new(ORIGIN[0], ORIGIN[1], ORIGIN[2]));
    let t0 = Instant::now();
    // Mid-flight: B's vehicles 30 m out from home, near the crossing,
    // where A's path goes next.
    let mut killed = false;
    while t0.elapsed() < Duration::from_secs(60) {
        if let Some(b) = status(&s.api_b) {
            let mine: Vec<_> = own(&b).into_iter().filter(|v| v.0 == "B").collect();
            if flying(&b)
                && mine.len() == 2
                && mine.iter().all(|v| to_target(v.2, [0.0, HOME_B_EAST_M]) > 30.0)
            {
                // Commands for B's vehicles given to A go to B (a Zenoh
                // query) and come back with B's answer (resume is harmless
                // to a vehicle flying in its group).
                let (code, body) =
                    post(&s.api_a, "/v1/resume", serde_json::json!({"uavs": [1], "site": "B"}));
                assert_eq!((code, body.clone()), (200, serde_json::json!({"resumed": [1]})), "{body}");
                let (code, body) =
                    post(&s.api_a, "/v1/resume", serde_json::json!({"uavs": [9], "site": "B"}));
                assert_eq!(code, 404, "{body}");
                assert!(
                    body["error"].as_str().is_some_and(|e| e.contains("site B: unknown UAV 9")),
                    "{body}"
                );
                let (code, body) =
                    post(&s.api_a, "/v1/resume", serde_json::json!({"uavs": [1], "site": "C"}));
                assert_eq!(code, 404, "{body}");
                assert!(body["error"].as_str().is_some_and(|e| e.contains("no site C")), "{body}");
                s.run_b.kill();
                killed = true;
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let tails = format!("site A:\n{}\nsite B:\n{}", s.run_a.tail(), s.run_b.tail());
    assert!(killed, "site B never got mid-flight\n{tails}");
    let killed_at = t0.elapsed().as_secs_f64();
    // B's vehicles now send to nobody: listen where they send.
    let truths: Vec<Truth> = (0..2u16)
        .map(|i| {
            let sock = UdpSocket::bind(("127.0.0.1", s.gcs_b + i)).expect("B's vehicle port");
            Truth::udp(sock, 1 + i as u8)
        })
        .collect();
    let mut closest = f64::INFINITY;
    let mut closest_at = String::new();
    let mut arrived = None;
    let mut silent_seen = false;
    while t0.elapsed() < Duration::from_secs(110) {
        if let Some(a) = status(&s.api_a) {
            silent_seen |= a.vehicles.iter().any(|v| v.site.as_deref() == Some("B") && v.state == "silent");
            let mine: Vec<_> = own(&a).into_iter().filter(|v| v.0 == "A").collect();
            for (i, t) in truths.iter().enumerate() {
                let Some(f) = t.seen().fix else { continue };
                if f.at.elapsed() > Duration::from_millis(500) {
                    continue;
                }
                let pb = ned(&frame, &f);
                for (_, ia, pa) in &mine {
                    let d = dist2(*pa, pb);
                    if d < closest {
                        closest = d;
                        closest_at = format!("A/{ia} and B/{} at {:.1} s", i + 1, t0.elapsed().as_secs_f64());
                    }
                }
            }
            if mine.len() == 2 && mine.iter().all(|v| to_target(v.2, TARGET_A) < 6.0) {
                arrived = Some(t0.elapsed().as_secs_f64());
                break;
            }
        }
        if !s.run_a.alive() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let tail_a = s.run_a.tail();
    eprintln!(
        "site B killed at {killed_at:.1} s; A to B's orphans closest {closest:.2} m ({closest_at}); A arrived at {arrived:?} s"
    );
    assert!(silent_seen, "site A never called site B silent\n{tail_a}");
    // B is gone: a command for its vehicles gets a clear error, not a hang.
    let (code, body) = post(&s.api_a, "/v1/resume", serde_json::json!({"uavs": [1], "site": "B"}));
    assert_eq!(code, 503, "{body}");
    assert!(body["error"].as_str().is_some_and(|e| e.contains("site B is silent")), "{body}");
    assert!(closest.is_finite(), "no truth of B's vehicles after the kill\n{tail_a}");
    assert!(closest >= MIN_SEPARATION_M, "A came {closest:.2} m ({closest_at}) from an orphan\n{tail_a}");
    assert!(arrived.is_some(), "site A did not arrive after B was killed\n{tail_a}");
    let _ = (&mut s.fleet_a, &mut s.fleet_b);
}

#[test]
fn the_two_site_example_files_fly_one_mission() {
    use swarmcore::commander::config::MissionConfig;
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/cluster");
    let a = MissionConfig::load(&dir.join("site-a.toml")).expect("site-a.toml");
    let b = MissionConfig::load(&dir.join("site-b.toml")).expect("site-b.toml");
    assert_eq!((a.site(), b.site()), (Some("A"), Some("B")));
    assert_eq!(a.mission_hash(), b.mission_hash(), "the sites must agree on every shared section");
}

/// Site B's file differs from A's in one safety limit; B is `strict` (the
/// default), A is not: before anything flies, B refuses A and aborts,
/// naming the section, and A refuses B (an alarm naming the section) and
/// carries on. No fleet is needed: the
/// hashes travel in every state message, vehicles or not.
#[test]
fn a_site_flying_another_mission_is_refused_by_section_and_a_strict_site_aborts() {
    let dir = tempfile::tempdir().expect("tmp");
    let (gcs_a, gcs_b) = (free_udp_port(), free_udp_port());
    let zenoh_a = free_tcp_port();
    let fa = mission("A", gcs_a, 0, &format!("listen = [\"tcp/127.0.0.1:{zenoh_a}\"]\nstrict = false"));
    let fb = mission("B", gcs_b, 1, &format!("connect = [\"tcp/127.0.0.1:{zenoh_a}\"]\nstrict = true"));
    let fb_changed = fb.replace("speed_cap_mps = 5.0", "speed_cap_mps = 4.0");
    assert_ne!(fb, fb_changed, "the test changes one safety limit");
    let (pa, pb) = (dir.path().join("a.toml"), dir.path().join("b.toml"));
    std::fs::write(&pa, fa).expect("a.toml");
    std::fs::write(&pb, fb_changed).expect("b.toml");
    let run = |name: &'static str, cfg: &Path, out: &Path| {
        let args: Vec<String> = vec![
            "run".into(),
            "--no-status".into(),
            "--config".into(),
            cfg.display().to_string(),
            "--out".into(),
            out.display().to_string(),
        ];
        Proc::spawn(name, &args)
    };
    let mut run_a = run("site A", &pa, &dir.path().join("run-a"));
    let _api_a = run_a.api(Duration::from_secs(20));
    let mut run_b = run("site B", &pb, &dir.path().join("run-b"));
    // B aborts once it hears A (well before its 30 s connect timeout).
    let deadline = Instant::now() + Duration::from_secs(25);
    let mut status_b = None;
    while Instant::now() < deadline {
        run_b.pump();
        if let Ok(Some(st)) = run_b.child.try_wait() {
            status_b = Some(st);
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let tail_b = run_b.tail();
    let st = status_b.unwrap_or_else(|| panic!("site B did not stop within 25 s:\n{tail_b}"));
    assert!(!st.success(), "a strict site refusing the mission exits with an error: {st:?}\n{tail_b}");
    assert!(
        tail_b.contains("strict") && tail_b.contains("safety") && !tail_b.contains("world"),
        "B's error names the section that differs (safety) and only it:\n{tail_b}"
    );
    // A (not strict) keeps waiting for its vehicles, and has refused B
    // (a `site_refused` alarm in its log).
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut refused = String::new();
    while Instant::now() < deadline && refused.is_empty() {
        run_a.pump();
        refused = run_a
            .log
            .iter()
            .find(|l| l.contains("site B flies a different mission"))
            .cloned()
            .unwrap_or_default();
        std::thread::sleep(Duration::from_millis(200));
    }
    let tail_a = run_a.tail();
    assert!(
        refused.contains("safety") && !refused.contains("world"),
        "A records B as refused, naming the section: {refused:?}\n{tail_a}"
    );
    assert!(run_a.alive(), "a site that is not strict does not abort:\n{tail_a}");
    run_a.kill();
}
