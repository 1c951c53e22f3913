//! One mission flown from two sites over Zenoh, on loopback: two `swarmcore
//! run` processes (site A, site B), each with a built-in fleet of its own
//! (`swarmcore emulator`, two ArduPilot-like vehicles each, sysids 1 and 2 on
//! both sites: a vehicle is named by (site, sysid)), groups whose paths
//! cross between the sites. The Zenoh sessions listen and connect only on
//! 127.0.0.1 (multicast scouting and gossip off).
//!
//! The crossing flight adds a group spanning the sites: each site flies a
//! third vehicle, and sysid 1 of each (A/1 and B/1, 60 m apart at the
//! start) is in group 2, whose core both sites compute from both.
//!
//! Truth: each site's own telemetry of its own vehicles (its `GET
//! /v1/status`, both sampled at the same instant); once site B's commander
//! is killed, its vehicles' own MAVLink position reports (the test binds
//! the ports they send to).

use crate::common;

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
/// The shared group's target (group 2, A/1 and B/1 in the crossing
/// flight): south of both homes, away from the crossing.
const TARGET_SHARED: [f64; 2] = [-20.0, 30.0];
/// `[controller] v_max_mps` and `[mission] rate_hz` of the mission below.
const V_MAX_MPS: f64 = 3.0;
const RATE_HZ: f64 = 10.0;
/// The swarm's default `formation_radius_m`: a member this close to the
/// core flies in its formation.
const FORMATION_RADIUS_M: f64 = 8.0;
/// Most time between the two sites' statuses of one sample: a slower pair
/// is not compared.
const MAX_SAMPLE_SKEW_S: f64 = 0.1;
/// How far the two sites' cores of the shared group may be apart. Both
/// average the same two members (each in formation as its owner says),
/// each site its own from its telemetry and the other's from its owner's
/// last message, run forward from its send time, so what is left is time:
/// each status shows the core of that site's last tick (up to one period
/// apart), and the two statuses are read up to MAX_SAMPLE_SKEW_S apart. A
/// member moves at most v_max, so the cores (the mean of two) differ by at
/// most v_max x (2 / rate + skew) = 3 x 0.3 = 0.9 m, one period kept
/// spare for the transit. (Measured: a median 0.005 m, 0.29 m at most;
/// a steady 0.15 m while a message was run forward only from the tick
/// that applied it, which CORE_MEDIAN_M now rules out.)
const CORE_AGREEMENT_M: f64 = V_MAX_MPS * (2.0 / RATE_HZ + MAX_SAMPLE_SKEW_S);
/// The median of the two cores' distance: ten times the 0.005 m measured,
/// a third of the 0.15 m the apply-tick delay gave.
const CORE_MEDIAN_M: f64 = 0.05;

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

    /// Whether a line containing `needle` comes within `limit`.
    fn wait_line(&mut self, needle: &str, limit: Duration) -> bool {
        let deadline = Instant::now() + limit;
        while Instant::now() < deadline {
            if let Ok(l) = self.lines.recv_timeout(Duration::from_millis(200)) {
                self.log.push(l.text.clone());
                if l.text.contains(needle) {
                    return true;
                }
            }
        }
        false
    }

    /// Whether a line so far contains `needle`.
    fn said(&mut self, needle: &str) -> bool {
        self.pump();
        self.log.iter().any(|l| l.contains(needle))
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

/// A built-in fleet of `n` ArduPilot-like vehicles (sysids 1..=n) sending
/// to `gcs_port` (vehicle i to `gcs_port + i`), homes about `east_m` east
/// of the mission origin (on an 8 m grid: with three, sysid 1 at the
/// home, 2 at 8 m east, 3 at 8 m north).
fn fleet(name: &'static str, gcs_port: u16, east_m: f64, n: usize) -> Proc {
    let home = NedFrame::new(Geodetic::new(ORIGIN[0], ORIGIN[1], ORIGIN[2]))
        .to_geodetic(swarmcore::frame::Vec3::new(0.0, east_m, 0.0));
    let args: Vec<String> = [
        "emulator",
        "--vehicles",
        &n.to_string(),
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
/// its own vehicles: two in `group`, or with `shared` three, sysid 1 in
/// the shared group 2 and 2, 3 in `group`.
fn mission(site: &str, gcs_port: u16, group: u32, shared: bool, cluster: &str) -> String {
    let uav = |sysid: u16, group: u32| {
        format!(
            "[[uav]]\nsysid = {sysid}\nendpoint = \"udpin:127.0.0.1:{}\"\nautopilot = \"ardupilot\"\ngroup = {group}\n",
            gcs_port + sysid - 1
        )
    };
    let (uavs, shared_group) = if shared {
        let g2 = format!(
            "[[group]]\nid = 2\ntarget = [{}, {}]\ncruise_alt_m = 10.0\n",
            TARGET_SHARED[0], TARGET_SHARED[1]
        );
        ([uav(1, 2), uav(2, group), uav(3, group)].join("\n"), g2)
    } else {
        ([uav(1, group), uav(2, group)].join("\n"), String::new())
    };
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

{shared_group}
{uavs}
[cluster]
site = "{site}"
{cluster}
"#,
        ORIGIN[0], ORIGIN[1], ORIGIN[2], TARGET_A[0], TARGET_A[1], TARGET_B[0], TARGET_B[1],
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

/// One site's `swarmcore run` with this mission file, its run folder at `out`.
fn run_site(name: &'static str, cfg: &Path, out: &Path) -> Proc {
    let args: Vec<String> = vec![
        "run".into(),
        "--no-status".into(),
        "--config".into(),
        cfg.display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ];
    Proc::spawn(name, &args)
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
    /// Site A's Zenoh listener, which site B connects to.
    zenoh_a: u16,
}

/// Two sites' first GCS ports (see [`gcs_port_runs`]).
fn gcs_ports(n: u16) -> (u16, u16) {
    let p = gcs_port_runs(n, 2);
    (p[0], p[1])
}

/// `k` sites' first GCS ports, each with the `n - 1` after it free too
/// (vehicle i on `gcs + i - 1`), so no other test's socket sits on one.
fn gcs_port_runs(n: u16, k: usize) -> Vec<u16> {
    let free = |p: u16| (1..n).all(|i| UdpSocket::bind(("127.0.0.1", p + i)).is_ok());
    for _ in 0..1000 {
        let ports: Vec<u16> = (0..k).map(|_| free_udp_port()).collect();
        let apart = ports.iter().enumerate().all(|(i, a)| ports[i + 1..].iter().all(|b| a.abs_diff(*b) >= n));
        if apart && ports.iter().all(|&p| free(p)) {
            return ports;
        }
    }
    panic!("no {k} runs of {n} free UDP ports on loopback in 1000 tries");
}

/// Two sites, each with its fleet: two vehicles each, or with `shared`
/// three each (sysid 1 of both in the shared group 2).
fn start_sites(shared: bool) -> Sites {
    start_sites_with(shared, |t| t)
}

/// [`start_sites`] with each site's mission file passed through `edit`.
fn start_sites_with(shared: bool, edit: fn(String) -> String) -> Sites {
    let dir = tempfile::tempdir().expect("tmp");
    let n: u16 = if shared { 3 } else { 2 };
    let (gcs_a, gcs_b) = gcs_ports(n);
    let zenoh_a = free_tcp_port();
    let zenoh_b = free_tcp_port();
    let fa = mission("A", gcs_a, 0, shared, &format!("listen = [\"tcp/127.0.0.1:{zenoh_a}\"]"));
    let fb = mission(
        "B",
        gcs_b,
        1,
        shared,
        &format!("listen = [\"tcp/127.0.0.1:{zenoh_b}\"]\nconnect = [\"tcp/127.0.0.1:{zenoh_a}\"]"),
    );
    let (pa, pb) = (dir.path().join("a.toml"), dir.path().join("b.toml"));
    std::fs::write(&pa, edit(fa)).expect("a.toml");
    std::fs::write(&pb, edit(fb)).expect("b.toml");
    let fleet_a = fleet("fleet A", gcs_a, 0.0, n as usize);
    let fleet_b = fleet("fleet B", gcs_b, HOME_B_EAST_M, n as usize);
    let mut run_a = run_site("site A", &pa, &dir.path().join("run-a"));
    let mut run_b = run_site("site B", &pb, &dir.path().join("run-b"));
    let api_a = run_a.api(Duration::from_secs(20));
    let api_b = run_b.api(Duration::from_secs(20));
    Sites { _dir: dir, fleet_a, fleet_b, run_a, run_b, api_a, api_b, gcs_b, zenoh_a }
}

/// The group flying to `target` in a site's status (group ids are each
/// site's own; the targets are the mission's).
fn group_to(s: &Status, target: [f64; 2]) -> Option<&swarmcore::api::status::GroupStatus> {
    s.groups.iter().find(|g| to_target([g.target[0], g.target[1], 0.0], target) < 1e-6)
}

/// Each site's own vehicle `sysid` (from its status).
fn own_pos(s: &Status, site: &str, sysid: u8) -> Option<[f64; 3]> {
    own(s).into_iter().find(|v| v.0 == site && v.1 == sysid).map(|v| v.2)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

#[test]
fn two_sites_keep_their_separation_where_their_paths_cross_and_both_arrive() {
    let mut s = start_sites(true);
    let t0 = Instant::now();
    let mut closest = f64::INFINITY;
    let mut closest_at = String::new();
    let mut saw_remote = false;
    // Groups 0 (A/2, A/3), 1 (B/2, B/3) and the shared 2 (A/1, B/1).
    type Expected<'a> = (&'a str, [(&'a str, u8); 2], [f64; 2]);
    let groups: [Expected; 3] = [
        ("A's group", [("A", 2), ("A", 3)], TARGET_A),
        ("B's group", [("B", 2), ("B", 3)], TARGET_B),
        ("the shared group", [("A", 1), ("B", 1)], TARGET_SHARED),
    ];
    let mut arrived: [Option<f64>; 3] = [None; 3];
    // The shared group: its core at A and at B in the samples where both
    // sites count both members in it, and how many samples it was flying.
    let mut apart: Vec<f64> = Vec::new();
    // The same over every such sample, counted or not (what a site that
    // left the other's member out of the core would show).
    let mut apart_any: Vec<f64> = Vec::new();
    let mut apart_at = String::new();
    let mut shared_flying = 0usize;
    let mut counted: Vec<String> = Vec::new();
    let mut shared_arrival: Option<String> = None;
    let mut last = (None, None);
    // Bounded: 100 s of wall time, sampled at about 10 Hz.
    while t0.elapsed() < Duration::from_secs(100) {
        let ta = Instant::now();
        let a = status(&s.api_a);
        let b = status(&s.api_b);
        let skew = ta.elapsed().as_secs_f64();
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
                let (ga, gb) = (group_to(a, TARGET_SHARED), group_to(b, TARGET_SHARED));
                if let (Some(ga), Some(gb)) = (ga, gb) {
                    if ga.phase != "arrived" && gb.phase != "arrived" && skew <= MAX_SAMPLE_SKEW_S {
                        shared_flying += 1;
                        let n = |g: &swarmcore::api::status::GroupStatus| {
                            (g.members.len() + g.remote_members.len(), g.in_core)
                        };
                        if counted.len() < 3 {
                            counted.push(format!(
                                "A {:?} {:?}, B {:?} {:?}",
                                ga.members, ga.remote_members, gb.members, gb.remote_members
                            ));
                        }
                        if let (Some(ca), Some(cb)) = (ga.core, gb.core) {
                            apart_any.push(((ca[0] - cb[0]).powi(2) + (ca[1] - cb[1]).powi(2)).sqrt());
                        }
                        if n(ga) == (2, Some(2)) && n(gb) == (2, Some(2)) {
                            if let (Some(ca), Some(cb)) = (ga.core, gb.core) {
                                let d = ((ca[0] - cb[0]).powi(2) + (ca[1] - cb[1]).powi(2)).sqrt();
                                if apart.iter().all(|x| d > *x) {
                                    apart_at = format!(
                                        "{:.1} s (A {ca:.1?}, B {cb:.1?})",
                                        t0.elapsed().as_secs_f64()
                                    );
                                }
                                apart.push(d);
                            }
                        }
                    }
                }
            }
        }
        // Each group's arrival, its members' positions from their owners.
        for (k, (_, members, t)) in groups.iter().enumerate() {
            if arrived[k].is_some() {
                continue;
            }
            let pos: Vec<[f64; 3]> = members
                .iter()
                .filter_map(|(site, id)| {
                    own_pos(if *site == "A" { a.as_ref()? } else { b.as_ref()? }, site, *id)
                })
                .collect();
            if pos.len() == 2 && pos.iter().all(|p| to_target(*p, *t) < 6.0) {
                arrived[k] = Some(t0.elapsed().as_secs_f64());
                if k == 2 {
                    // Arrived as one cluster: both near the core both
                    // sites compute (A's, which agrees with B's).
                    let core = a.as_ref().and_then(|a| group_to(a, TARGET_SHARED)).and_then(|g| g.core);
                    shared_arrival = Some(match core {
                        Some(c) => {
                            let d: Vec<f64> = pos.iter().map(|p| to_target(*p, c)).collect();
                            let spread = dist2(pos[0], pos[1]);
                            if d.iter().all(|d| *d <= FORMATION_RADIUS_M) {
                                format!(
                                    "ok: A/1, B/1 {:.1} m, {:.1} m from the core, {spread:.1} m apart",
                                    d[0], d[1]
                                )
                            } else {
                                format!(
                                    "A/1, B/1 {:.1} m, {:.1} m from the core (> {FORMATION_RADIUS_M} m)",
                                    d[0], d[1]
                                )
                            }
                        }
                        None => "no core at A on arrival".into(),
                    });
                }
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
    let (max_apart, med_apart) = (apart.iter().copied().fold(f64::NAN, f64::max), median(apart.clone()));
    eprintln!(
        "cross-site closest pair {closest:.2} m ({closest_at}); arrived A's group {:?} s, B's {:?} s, the shared {:?} s",
        arrived[0], arrived[1], arrived[2]
    );
    eprintln!(
        "shared group: cores at A and B apart max {max_apart:.3} m (at {apart_at}), median {med_apart:.3} m over {} of {shared_flying} samples with both members counted at both sites (bound {CORE_AGREEMENT_M:.2} m; over every sample max {:.2} m, median {:.2} m); on arrival {shared_arrival:?}",
        apart.len(),
        apart_any.iter().copied().fold(f64::NAN, f64::max),
        median(apart_any.clone())
    );
    assert!(saw_remote, "site A never showed site B's vehicles\n{tails}");
    assert!(closest.is_finite(), "no cross-site pair was ever sampled\n{tails}");
    assert!(
        closest >= MIN_SEPARATION_M,
        "cross-site pair {closest:.2} m ({closest_at}) < {MIN_SEPARATION_M} m\n{tails}"
    );
    for (k, (name, _, _)) in groups.iter().enumerate() {
        assert!(
            arrived[k].is_some(),
            "{name} did not arrive: A {:?}, B {:?}\n{tails}",
            last.0.as_ref().map(own),
            last.1.as_ref().map(own)
        );
    }
    // Each site counts the other's member in the shared group's core
    // (members: ours + theirs = 2, both in the core) on most samples (the
    // first ticks of the flight may come before the other's take-off).
    assert!(
        apart.len() >= 20 && apart.len() * 5 >= shared_flying * 4,
        "the sites counted both members of the shared group in {} of {shared_flying} samples: {counted:?}\n{tails}",
        apart.len()
    );
    assert!(
        max_apart <= CORE_AGREEMENT_M,
        "the shared group's core at A and at B {max_apart:.2} m apart (at {apart_at}) > {CORE_AGREEMENT_M:.2} m\n{tails}"
    );
    assert!(
        med_apart <= CORE_MEDIAN_M,
        "the shared group's cores at A and B a median {med_apart:.3} m apart > {CORE_MEDIAN_M} m: \
         is a remote member run forward from its message's send time?\n{tails}"
    );
    assert!(
        shared_arrival.as_deref().is_some_and(|r| r.starts_with("ok")),
        "the shared group did not arrive as one cluster: {shared_arrival:?}\n{tails}"
    );
    check_records(&mut s, closest);
    let _ = (&mut s.fleet_a, &mut s.fleet_b);
}

/// After the flight: each site's `state.jsonl` holds the other's vehicles
/// as it saw them (`site/sysid`) and the shared group's remote member, its
/// trajectory plot names them, and its `summary.json` names the closest
/// cross-site pair as it planned it, near the `closest` the test sampled
/// from the owners. Copies the run folders to
/// `$CLUSTER_SITES_KEEP` when set (to look at the plots).
fn check_records(s: &mut Sites, closest: f64) {
    // Each site ends on its own (exit_when_done): bounded wait.
    let t0 = Instant::now();
    while (s.run_a.alive() || s.run_b.alive()) && t0.elapsed() < Duration::from_secs(20) {
        s.run_a.pump();
        s.run_b.pump();
        std::thread::sleep(Duration::from_millis(200));
    }
    for (site, other, dir) in [("A", "B", "run-a"), ("B", "A", "run-b")] {
        let dir = s._dir.path().join(dir);
        if let Some(keep) = std::env::var_os("CLUSTER_SITES_KEEP") {
            let to = Path::new(&keep).join(dir.file_name().unwrap_or_default());
            let _ = std::fs::create_dir_all(&to);
            for f in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
                let _ = std::fs::copy(f.path(), to.join(f.file_name()));
            }
        }
        let text = std::fs::read_to_string(dir.join("state.jsonl")).unwrap_or_default();
        let ticks: Vec<serde_json::Value> =
            text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
        let with_remote: Vec<&serde_json::Value> =
            ticks.iter().filter(|t| t["remote"].as_array().is_some_and(|r| !r.is_empty())).collect();
        assert!(
            with_remote.len() * 2 >= ticks.len() && !ticks.is_empty(),
            "site {site}: {} of {} ticks record the other site's vehicles",
            with_remote.len(),
            ticks.len()
        );
        let names: std::collections::BTreeSet<String> = with_remote
            .iter()
            .flat_map(|t| t["remote"].as_array().into_iter().flatten())
            .map(|r| format!("{}/{}", r["site"].as_str().unwrap_or("?"), r["sysid"]))
            .collect();
        let want: std::collections::BTreeSet<String> = (1..=3).map(|i| format!("{other}/{i}")).collect();
        assert_eq!(names, want, "site {site}'s record of the other site's vehicles");
        let shared_remote = ticks.iter().any(|t| {
            t["groups"].as_array().into_iter().flatten().any(|g| {
                g["remote_members"].as_array().is_some_and(|m| m.iter().any(|n| n == &format!("{other}/1")))
            })
        });
        assert!(shared_remote, "site {site}'s record never has {other}/1 in a group");
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap_or_default())
                .unwrap_or_default();
        let cross = &summary["min_separation_cross_site"];
        let (d, remote) = (cross["distance_m"].as_f64(), cross["remote"].as_str().unwrap_or("?"));
        // As planned here (dead-reckoned, every tick) against sampled at
        // 10 Hz from the owners: within a tick's travel each way and more.
        assert!(
            remote.starts_with(&format!("{other}/"))
                && d.is_some_and(|d| d >= MIN_SEPARATION_M - 0.5 && d <= closest + 1.0),
            "site {site}'s summary: closest cross-site pair {cross}, the owners' {closest:.2} m"
        );
        for plot in ["core_distance.svg", "target_distance.svg"] {
            let svg = std::fs::read_to_string(dir.join(plot)).unwrap_or_default();
            assert!(
                svg.lines().any(|l| l.trim() == format!("{other}/1")),
                "site {site}'s {plot} does not name {other}/1"
            );
        }
        let svg = std::fs::read_to_string(dir.join("pairwise.svg")).unwrap_or_default();
        assert!(svg.contains("closest cross-site pair"), "site {site}'s pairwise.svg has no cross-site pair");
        let svg = std::fs::read_to_string(dir.join("trajectories.svg")).unwrap_or_default();
        assert!(
            // A legend entry is a text line of its own.
            svg.lines().any(|l| l.trim() == format!("{other}/1")),
            "site {site}'s trajectories.svg does not name {other}/1"
        );
    }
}

/// `swarmcore ctl --api http://API ARGS...`, its output (bounded by the
/// client's own timeouts and the API's forwarding timeout).
fn ctl(api: &str, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_swarmcore"))
        .args(["ctl", "--api", &format!("http://{api}")])
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("swarmcore ctl")
}

/// The mission-frame position of a truth fix.
fn ned(frame: &NedFrame, f: &Fix) -> [f64; 3] {
    let p = frame.to_ned(Geodetic::new(f.lat, f.lon, ORIGIN[2]));
    [p.x, p.y, p.z]
}

#[test]
fn site_b_killed_mid_flight_site_a_keeps_clear_of_its_vehicles_and_arrives() {
    let mut s = start_sites(false);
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
                assert_eq!(
                    (code, body.clone()),
                    (200, serde_json::json!({"resumed": [1], "site": "B"})),
                    "{body}"
                );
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
                // The same from the command line: `ctl --site B` forwards.
                let out = ctl(&s.api_a, &["--site", "B", "resume", "2"]);
                assert!(
                    out.status.success(),
                    "ctl --site B resume 2: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
                let body: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
                assert_eq!(body, serde_json::json!({"resumed": [2], "site": "B"}), "ctl --site B resume 2");
                let out = ctl(&s.api_a, &["--site", "C", "hold", "1"]);
                assert!(!out.status.success(), "ctl --site C hold 1 succeeded");
                assert!(String::from_utf8_lossy(&out.stderr).contains("no site C"), "ctl --site C hold 1");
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
    // How far A's plan of each orphan is from where it is (the berth A
    // keeps is from the plan), by the truth's fresh fixes only (it comes
    // at 2 Hz: half a second of flight would swamp the figure).
    let mut plan_off = 0.0f64;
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
                let planned =
                    a.vehicles.iter().find(|v| v.site.as_deref() == Some("B") && v.sysid == 1 + i as u8);
                if let Some(pp) =
                    planned.and_then(|v| v.pos).filter(|_| f.at.elapsed() < Duration::from_millis(100))
                {
                    plan_off = plan_off.max(dist2(pp, pb));
                }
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
        "site B killed at {killed_at:.1} s; A to B's orphans closest {closest:.2} m ({closest_at}); A's plan of them at most {plan_off:.2} m off; A arrived at {arrived:?} s"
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

/// A dispatch given to site A for a vehicle of site B is made by B: B's
/// reply (naming B and B's new group, an id of B's own block) comes back
/// through A, B's status shows the new group with B/2 in it, A's shows
/// B/2 in B's state, and B/2 flies toward the new target. `ctl --site B
/// dispatch` forwards too. The shared group 2 (A/1, B/1), given a new
/// target at site B, flies to it at both sites (A's status and A/1 show
/// it). A release and a join given to A send B/2 back into B's group 1,
/// as B's status shows; a kill given to A force-disarms B/3, at B.
#[test]
fn a_dispatch_given_to_site_a_for_a_vehicle_of_site_b_is_made_by_b() {
    const NEW_TARGET: [f64; 2] = [60.0, 30.0];
    const NEW_SHARED: [f64; 2] = [-20.0, 0.0];
    let mut s = start_sites(true);
    let t0 = Instant::now();
    let mut group = None;
    // Bounded: 60 s for B to fly, then 60 s for B/2 to arrive.
    while group.is_none() && t0.elapsed() < Duration::from_secs(60) {
        let b_flying = status(&s.api_b).is_some_and(|b| {
            flying(&b) && b.groups.iter().any(|g| g.members.contains(&2) && g.target == TARGET_B)
        });
        if b_flying {
            let body = serde_json::json!({"uavs": [2], "target": NEW_TARGET, "site": "B"});
            let (code, reply) = post(&s.api_a, "/v1/dispatch", body);
            assert_eq!(code, 200, "{reply}");
            assert_eq!(
                (&reply["site"], &reply["uavs"]),
                (&serde_json::json!("B"), &serde_json::json!([2])),
                "{reply}"
            );
            group = Some(reply["group"].as_u64().expect("B's new group id") as u32);
        } else {
            std::thread::sleep(Duration::from_millis(200));
        }
    }
    let tails = format!("site A:\n{}\nsite B:\n{}", s.run_a.tail(), s.run_b.tail());
    let group = group.unwrap_or_else(|| panic!("site B never flew its group\n{tails}"));
    assert!(
        group >= swarmcore::commander::config::MINTED_BASE,
        "B minted group {group} below the file's ids"
    );
    // The shared group's new target, given at B: every site flies it.
    let (code, reply) = post(&s.api_b, "/v1/groups/2/target", serde_json::json!({"target": NEW_SHARED}));
    assert_eq!(
        (code, reply.clone()),
        (200, serde_json::json!({"group": 2, "target": NEW_SHARED})),
        "{reply}"
    );
    let out = ctl(&s.api_a, &["--site", "B", "dispatch", "9", "--to", "0,0"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("site B: unknown UAV 9"), "ctl --site B dispatch 9: {err}");
    // B/2 heads for its new target: 5 m closer than when dispatched (before
    // its group arrives and the mission ends, so the join below has a
    // group to go back to).
    let mut start = None;
    let mut closer = None;
    let mut seen_at_a = false;
    // A/1 (the shared group's, at A) heading for the target given at B.
    let (mut shared_start, mut shared_closer) = (None, None);
    let t1 = Instant::now();
    while (closer.is_none() || shared_closer.is_none()) && t1.elapsed() < Duration::from_secs(30) {
        if let (Some(a), Some(b)) = (status(&s.api_a), status(&s.api_b)) {
            let shared_at = |s: &Status| s.groups.iter().find(|g| g.id == 2).map(|g| g.target);
            if shared_at(&a) == Some(NEW_SHARED) && shared_at(&b) == Some(NEW_SHARED) {
                if let Some(d) = own_pos(&a, "A", 1).map(|p| to_target(p, NEW_SHARED)) {
                    let d0 = *shared_start.get_or_insert(d);
                    if d < d0 - 5.0 {
                        shared_closer = Some((d0, d, t1.elapsed().as_secs_f64()));
                    }
                }
            }
            let g = b.groups.iter().find(|g| g.id == group);
            assert!(
                g.is_none_or(|g| g.members == vec![2] && g.target == NEW_TARGET),
                "B's group {group}: {g:?}"
            );
            seen_at_a |= a.vehicles.iter().any(|v| v.site.as_deref() == Some("B") && v.sysid == 2);
            if let Some(d) = own_pos(&b, "B", 2).map(|p| to_target(p, NEW_TARGET)) {
                let d0 = *start.get_or_insert(d);
                if g.is_some() && d < d0 - 5.0 {
                    closer = Some((d0, d, t1.elapsed().as_secs_f64()));
                }
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let tails = format!("site A:\n{}\nsite B:\n{}", s.run_a.tail(), s.run_b.tail());
    eprintln!("B/2 dispatched from site A into B's group {group}: (from m, to m, after s) {closer:?}");
    eprintln!("shared group 2 retargeted at site B: A/1 (from m, to m, after s) {shared_closer:?}");
    assert!(seen_at_a, "site A never listed B/2\n{tails}");
    assert!(closer.is_some(), "B/2 never flew toward the target it was dispatched to\n{tails}");
    assert!(s.run_b.said("Dispatch"), "site B's log does not say the dispatch\n{tails}");
    assert!(shared_closer.is_some(), "A/1 never flew toward its group's target given at B\n{tails}");
    assert!(s.run_a.said("set at site B (version 1)"), "site A's log does not say B's new target\n{tails}");
    // A vehicle flying in a group joins another only once out of it:
    // released (it holds), then joined, both given to A.
    let (code, reply) = post(&s.api_a, "/v1/release", serde_json::json!({"uavs": [2], "site": "B"}));
    assert_eq!((code, reply.clone()), (200, serde_json::json!({"released": [2], "site": "B"})), "{reply}");
    let (code, reply) = post(&s.api_a, "/v1/join", serde_json::json!({"uavs": [2], "group": 1, "site": "B"}));
    assert_eq!(
        (code, reply.clone()),
        (200, serde_json::json!({"uavs": [2], "group": 1, "site": "B"})),
        "{reply}"
    );
    let t1 = Instant::now();
    let mut back = false;
    // Bounded: 20 s.
    while !back && t1.elapsed() < Duration::from_secs(20) {
        back = status(&s.api_b).is_some_and(|b| b.groups.iter().any(|g| g.id == 1 && g.members.contains(&2)));
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(back, "B/2 not back in B's group 1 after the forwarded join\n{}", s.run_b.tail());
    // A kill given to A: confirmed there, made by B.
    let kill = serde_json::json!({"uavs": [3], "confirm": "3", "site": "B"});
    let (code, reply) = post(&s.api_a, "/v1/kill", kill);
    assert_eq!((code, reply.clone()), (200, serde_json::json!({"killed": [3], "site": "B"})), "{reply}");
    let b3 = |b: Status| {
        b.vehicles
            .into_iter()
            .find(|v| v.site.as_deref() == Some("B") && v.sysid == 3 && v.link.frames_in > 0)
    };
    let mut state = None;
    let t1 = Instant::now();
    // Bounded: 5 s (the status of the tick that applied it).
    while state.as_deref() != Some("killed") && t1.elapsed() < Duration::from_secs(5) {
        state = status(&s.api_b).and_then(b3).map(|v| v.state);
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(state.as_deref(), Some("killed"), "B/3 at B after the forwarded kill\n{}", s.run_b.tail());
}

#[test]
fn the_two_site_example_files_fly_one_mission() {
    use swarmcore::commander::config::MissionConfig;
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/cluster");
    let a = MissionConfig::load(&dir.join("site-a.toml")).expect("site-a.toml");
    let b = MissionConfig::load(&dir.join("site-b.toml")).expect("site-b.toml");
    assert_eq!((a.site(), b.site()), (Some("A"), Some("B")));
    assert_eq!(a.mission_hash(), b.mission_hash(), "the sites must agree on every shared section");
    // `ctl --site` is documented, and refused where a site does not forward.
    let help =
        Command::new(env!("CARGO_BIN_EXE_swarmcore")).args(["ctl", "--help"]).output().expect("ctl --help");
    assert!(String::from_utf8_lossy(&help.stdout).contains("--site <SITE>"), "ctl --help names --site");
    let out = ctl("127.0.0.1:9", &["--site", "B", "target", "0", "--to", "0,0"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("a group's new target given on any site reaches every site"),
        "{err}"
    );
}

/// Site B's file differs from A's in one safety limit; B is `strict` (the
/// default), A is not: before anything flies, B refuses A and aborts,
/// naming the section, and A refuses B (an alarm naming the section) and
/// carries on. No fleet is needed: the
/// hashes travel in every state message, vehicles or not.
#[test]
fn a_site_flying_another_mission_is_refused_by_section_and_a_strict_site_aborts() {
    let dir = tempfile::tempdir().expect("tmp");
    let (gcs_a, gcs_b) = gcs_ports(2);
    let zenoh_a = free_tcp_port();
    // A waits for its vehicles (none come) longer than the test's bounds,
    // so a slow machine cannot make it give up before it is checked.
    let fa =
        mission("A", gcs_a, 0, false, &format!("listen = [\"tcp/127.0.0.1:{zenoh_a}\"]\nstrict = false"))
            .replace("connect_timeout_s = 30.0", "connect_timeout_s = 300.0");
    assert!(fa.contains("connect_timeout_s = 300.0"), "the test lengthens A's wait");
    let fb =
        mission("B", gcs_b, 1, false, &format!("connect = [\"tcp/127.0.0.1:{zenoh_a}\"]\nstrict = true"));
    let fb_changed = fb.replace("speed_cap_mps = 5.0", "speed_cap_mps = 4.0");
    assert_ne!(fb, fb_changed, "the test changes one safety limit");
    let (pa, pb) = (dir.path().join("a.toml"), dir.path().join("b.toml"));
    std::fs::write(&pa, fa).expect("a.toml");
    std::fs::write(&pb, fb_changed).expect("b.toml");
    let mut run_a = run_site("site A", &pa, &dir.path().join("run-a"));
    let _api_a = run_a.api(Duration::from_secs(20));
    let mut run_b = run_site("site B", &pb, &dir.path().join("run-b"));
    // B aborts once it hears A (its 30 s connect timeout would end it
    // too, with another message: the assertions tell them apart).
    let deadline = Instant::now() + Duration::from_secs(60);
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
    let st = status_b.unwrap_or_else(|| panic!("site B did not stop within 60 s:\n{tail_b}"));
    assert!(!st.success(), "a strict site refusing the mission exits with an error: {st:?}\n{tail_b}");
    assert!(
        tail_b.contains("strict") && tail_b.contains("safety") && !tail_b.contains("world"),
        "B's error names the section that differs (safety) and only it:\n{tail_b}"
    );
    // A (not strict) keeps waiting for its vehicles, and has refused B
    // (a `site_refused` alarm in its log).
    let deadline = Instant::now() + Duration::from_secs(30);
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

/// The missions of the silent-site flight: both sites stay up after their
/// groups arrive (site B comes back after that) and fly up to 400 s.
fn stays_up(t: String) -> String {
    t.replace("exit_when_done = true", "exit_when_done = false")
        .replace("max_duration_s = 120.0", "max_duration_s = 400.0")
}

/// The other site's vehicles in the shared group's core on site A.
fn shared_remotes(a: &Status) -> Vec<String> {
    group_to(a, TARGET_SHARED).map(|g| g.remote_members.clone()).unwrap_or_default()
}

/// Site B's commander killed while the shared group (A/1 and B/1) flies:
/// site A takes B's vehicles out of every core once B is silent for
/// `stale_telemetry_s`, keeps clear of them where they hover (truth: their
/// own position reports) and the shared group arrives with A/1, the member
/// A still hears. B's restarted commander (a new run) finds its vehicles in
/// the air, not its own: site A keeps them out of the shared core until B's
/// operator takes B/1 (`join`), and then both sites count it in again.
#[test]
fn a_silent_site_leaves_the_shared_core_and_its_vehicles_rejoin_only_by_the_operator() {
    let mut s = start_sites_with(true, stays_up);
    let frame = NedFrame::new(Geodetic::new(ORIGIN[0], ORIGIN[1], ORIGIN[2]));
    let t0 = Instant::now();
    let mut killed = false;
    while t0.elapsed() < Duration::from_secs(90) && !killed {
        if let Some(a) = status(&s.api_a) {
            let mid_flight = own_pos(&a, "A", 1).is_some_and(|p| to_target(p, TARGET_SHARED) > 20.0);
            if flying(&a) && mid_flight && shared_remotes(&a).iter().any(|r| r == "B/1") {
                s.run_b.kill();
                killed = true;
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let tails = format!("site A:\n{}\nsite B:\n{}", s.run_a.tail(), s.run_b.tail());
    assert!(killed, "the shared group never flew with B/1 in A's core\n{tails}");
    let killed_at = Instant::now();
    let truths: Vec<Truth> = (0..3u16)
        .map(|i| {
            let sock = UdpSocket::bind(("127.0.0.1", s.gcs_b + i)).expect("B's vehicle port");
            // So the reader stops when dropped, whatever comes.
            sock.set_read_timeout(Some(Duration::from_millis(200))).expect("read timeout");
            Truth::udp(sock, 1 + i as u8)
        })
        .collect();
    // Until A/1 is at the shared target and A/2, A/3 at A's.
    let (mut out_of_core_s, mut in_core_while_silent) = (None, Vec::new());
    let (mut closest, mut closest_at) = (f64::INFINITY, String::new());
    let mut arrived = false;
    while killed_at.elapsed() < Duration::from_secs(120) && !arrived && s.run_a.alive() {
        if let Some(a) = status(&s.api_a) {
            let silent = a.vehicles.iter().any(|v| v.site.as_deref() == Some("B") && v.state == "silent");
            let remotes = shared_remotes(&a);
            if silent && out_of_core_s.is_none() && !remotes.iter().any(|r| r.starts_with("B/")) {
                out_of_core_s = Some(killed_at.elapsed().as_secs_f64());
            }
            if silent && !remotes.is_empty() {
                in_core_while_silent.push(format!("{:.1} s: {remotes:?}", killed_at.elapsed().as_secs_f64()));
            }
            let mine: Vec<_> = own(&a).into_iter().filter(|v| v.0 == "A").collect();
            for (i, t) in truths.iter().enumerate() {
                let Some(f) = t.seen().fix.filter(|f| f.at.elapsed() < Duration::from_millis(500)) else {
                    continue;
                };
                for (_, ia, pa) in &mine {
                    let d = dist2(*pa, ned(&frame, &f));
                    if d < closest {
                        closest = d;
                        closest_at = format!("A/{ia} and B/{} at {:.1} s", i + 1, t0.elapsed().as_secs_f64());
                    }
                }
            }
            let at = |id: u8, t: [f64; 2]| own_pos(&a, "A", id).is_some_and(|p| to_target(p, t) < 6.0);
            arrived = at(1, TARGET_SHARED) && at(2, TARGET_A) && at(3, TARGET_A);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let tail_a = s.run_a.tail();
    eprintln!(
        "silent site: B out of A's shared core {out_of_core_s:?} s after its commander was killed \
         (stale_telemetry_s 1.5); A to B's vehicles closest {closest:.2} m ({closest_at})"
    );
    assert!(out_of_core_s.is_some(), "A never took silent B's vehicles out of the shared core\n{tail_a}");
    assert!(
        in_core_while_silent.is_empty(),
        "B's vehicles in A's core while B was silent: {in_core_while_silent:?}"
    );
    assert!(closest.is_finite(), "no truth of B's vehicles after the kill\n{tail_a}");
    assert!(closest >= MIN_SEPARATION_M, "A came {closest:.2} m ({closest_at}) from B's vehicles\n{tail_a}");
    assert!(arrived, "site A's groups did not arrive with B silent\n{tail_a}");

    // B's commander again, a new run: its vehicles' ports are its own again.
    drop(truths);
    let zenoh_b = free_tcp_port();
    let cluster =
        format!("listen = [\"tcp/127.0.0.1:{zenoh_b}\"]\nconnect = [\"tcp/127.0.0.1:{}\"]", s.zenoh_a);
    let pb = s._dir.path().join("b-again.toml");
    std::fs::write(&pb, stays_up(mission("B", s.gcs_b, 1, true, &cluster))).expect("b-again.toml");
    let mut run_b = run_site("site B again", &pb, &s._dir.path().join("run-b-again"));
    let api_b = run_b.api(Duration::from_secs(20));
    let t1 = Instant::now();
    let (mut uncontrolled, mut heard) = (false, false);
    while t1.elapsed() < Duration::from_secs(30) && !(uncontrolled && heard) {
        let b = status(&api_b);
        uncontrolled = b.is_some_and(|b| {
            let mine: Vec<_> = b.vehicles.iter().filter(|v| v.site.as_deref() == Some("B")).collect();
            mine.len() == 3 && mine.iter().all(|v| v.state == "uncontrolled")
        });
        heard = status(&s.api_a).is_some_and(|a| {
            a.vehicles.iter().any(|v| v.site.as_deref() == Some("B") && v.state == "uncontrolled")
        });
        std::thread::sleep(Duration::from_millis(100));
    }
    let tails = format!("site A:\n{}\nsite B again:\n{}", s.run_a.tail(), run_b.tail());
    assert!(uncontrolled && heard, "B again: uncontrolled {uncontrolled}, heard by A {heard}\n{tails}");
    // Heard again, not joined: out of A's core while nobody takes them.
    for _ in 0..30 {
        let remotes = status(&s.api_a).map(|a| shared_remotes(&a)).unwrap_or_default();
        assert!(remotes.is_empty(), "B's vehicles back in A's core without B's operator: {remotes:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
    let (code, body) = post(&api_b, "/v1/join", serde_json::json!({"uavs": [1]}));
    assert_eq!(code, 200, "join B/1 on B: {body}");
    let t2 = Instant::now();
    let mut rejoined = None;
    while t2.elapsed() < Duration::from_secs(30) && rejoined.is_none() {
        if status(&s.api_a).is_some_and(|a| shared_remotes(&a) == ["B/1"]) {
            rejoined = Some(t2.elapsed().as_secs_f64());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let tails = format!("site A:\n{}\nsite B again:\n{}", s.run_a.tail(), run_b.tail());
    eprintln!("silent site: B/1 in A's shared core {rejoined:?} s after B's operator took it");
    assert!(rejoined.is_some(), "B/1 taken by B's operator never rejoined A's shared core\n{tails}");
    let _ = (&mut s.fleet_a, &mut s.fleet_b);
}

/// `swarmcore relay` on `port` (loopback), once it listens.
fn relay(port: u16) -> Proc {
    let mut r = Proc::spawn("relay", &["relay".into(), "--listen".into(), format!("tcp/127.0.0.1:{port}")]);
    assert!(r.wait_line("Zenoh router listening", Duration::from_secs(20)), "relay:\n{}", r.tail());
    r
}

/// Three sites, each a client of one relay: A and B as in the crossing
/// flight, C (30 m east of A) with C/1 in the shared group too and C/2,
/// C/3 in A's group 0. Paths: B's group crosses A's and C's on its way.
#[test]
fn three_sites_through_a_relay_fly_the_crossing_and_ride_out_a_relay_restart() {
    const HOME_C_EAST_M: f64 = 30.0;
    let dir = tempfile::tempdir().expect("tmp");
    let relay_port = free_tcp_port();
    let mut router = relay(relay_port);
    let ports = gcs_port_runs(3, 3);
    let client = format!("mode = \"client\"\nconnect = [\"tcp/127.0.0.1:{relay_port}\"]");
    let mut fleets = Vec::new();
    let mut runs = Vec::new();
    let mut apis = Vec::new();
    for (k, (site, east, group)) in
        [("A", 0.0, 0), ("B", HOME_B_EAST_M, 1), ("C", HOME_C_EAST_M, 0)].into_iter().enumerate()
    {
        let cfg = dir.path().join(format!("{site}.toml"));
        std::fs::write(&cfg, stays_up(mission(site, ports[k], group, true, &client))).expect("mission file");
        fleets.push(fleet(["fleet A", "fleet B", "fleet C"][k], ports[k], east, 3));
        let mut run =
            run_site(["site A", "site B", "site C"][k], &cfg, &dir.path().join(format!("run-{site}")));
        apis.push(run.api(Duration::from_secs(20)));
        runs.push(run);
    }
    let targets = |site: &str, sysid: u8| match (site, sysid) {
        (_, 1) => TARGET_SHARED,
        ("B", _) => TARGET_B,
        _ => TARGET_A,
    };
    let t0 = Instant::now();
    let (mut closest, mut closest_at) = (f64::INFINITY, String::new());
    let (mut flying_since, mut killed_at, mut restarted_at, mut reconnected) = (None, None, None, None);
    let mut arrived = false;
    let mut shared_again = false;
    while t0.elapsed() < Duration::from_secs(180) && !arrived {
        let st: Vec<Option<Status>> = apis.iter().map(|a| status(a)).collect();
        let all: Vec<(String, u8, [f64; 3])> = st.iter().flatten().flat_map(own).collect();
        // Each site's own vehicles; a pair of two sites is the pair that matters here.
        for (i, a) in all.iter().enumerate() {
            for b in &all[i + 1..] {
                let d = dist2(a.2, b.2);
                if a.0 != b.0 && d < closest {
                    closest = d;
                    closest_at =
                        format!("{}/{} and {}/{} at {:.1} s", a.0, a.1, b.0, b.1, t0.elapsed().as_secs_f64());
                }
            }
        }
        // The relay restarted 3 s into the flight, down 2.5 s: more than
        // stale_telemetry_s, so every site calls the others silent.
        if flying_since.is_none() && st.iter().all(|s| s.as_ref().is_some_and(flying)) {
            flying_since = Some(Instant::now());
        }
        match (flying_since, killed_at) {
            (Some(f), None) if f.elapsed() > Duration::from_secs(3) => {
                router.kill();
                killed_at = Some(Instant::now());
            }
            (_, Some(k)) if restarted_at.is_none() && k.elapsed() > Duration::from_millis(2500) => {
                router = relay(relay_port);
                restarted_at = Some(t0.elapsed().as_secs_f64());
            }
            _ => {}
        }
        let Some(a) = st[0].as_ref() else { continue };
        let remotes_heard = a
            .vehicles
            .iter()
            .filter(|v| v.site.as_deref().is_some_and(|s| s != "A"))
            .all(|v| v.state != "silent");
        if restarted_at.is_some() && reconnected.is_none() && remotes_heard {
            reconnected = Some(t0.elapsed().as_secs_f64());
        }
        let mut remotes = shared_remotes(a);
        remotes.sort();
        shared_again |= reconnected.is_some() && remotes == ["B/1", "C/1"];
        arrived = all.len() == 9 && all.iter().all(|(site, id, p)| to_target(*p, targets(site, *id)) < 6.0);
        std::thread::sleep(Duration::from_millis(100));
    }
    let tails: String = runs
        .iter_mut()
        .map(|r| {
            let tail = r.tail();
            format!("{}:\n{tail}\n", r.name)
        })
        .collect();
    eprintln!(
        "relay: restarted at {restarted_at:?} s (down 2.5 s), every site heard again on A at {reconnected:?} s; \
         closest cross-site pair {closest:.2} m ({closest_at}); arrived {arrived} at {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    let outage: Vec<String> =
        runs[0].log.iter().filter(|l| l.contains("heard again after")).cloned().collect();
    eprintln!("relay: site A reported {outage:?}");
    assert!(restarted_at.is_some(), "the three sites never all flew\n{tails}");
    assert!(reconnected.is_some(), "site A never heard B and C again after the relay restart\n{tails}");
    // The outage, as each site reported it.
    for (k, site) in ["A", "B", "C"].iter().enumerate() {
        for other in ["A", "B", "C"].iter().filter(|o| *o != site) {
            assert!(
                runs[k].said(&format!("site {other} silent")),
                "{site} never called {other} silent\n{tails}"
            );
            assert!(
                runs[k].said(&format!("site {other} heard again after")),
                "{site} never heard {other} again\n{tails}"
            );
        }
    }
    assert!(router.said("relay: site A heard"), "the restarted relay never heard site A:\n{}", router.tail());
    assert!(shared_again, "the shared core on A never counted B/1 and C/1 again\n{tails}");
    assert!(closest >= MIN_SEPARATION_M, "cross-site pair {closest:.2} m ({closest_at})\n{tails}");
    assert!(arrived, "not every vehicle of the three sites arrived\n{tails}");
    drop(fleets);
}
