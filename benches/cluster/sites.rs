//! Four sites over Zenoh on loopback, 50 built-in vehicles each
//! (`cargo bench --bench cluster -- sites`): four `swarmcore run`
//! processes, each with its own `swarmcore emulator` fleet of 50
//! ArduPilot-like vehicles in one group, from the four corners of a 200 m
//! square to the opposite corner, so all four groups cross in the middle.
//! Peers in a full mesh (each site connects to every site before it).
//!
//! Reports per site: its commander's CPU over the flight, the wire latency
//! of the other sites' state messages as it logged them (p50 / p99, the
//! worst of the three other sites), its
//! closest pair, its closest cross-site pair by its plan (`summary.json`)
//! and whether every group arrived; and the closest cross-site pair by
//! the owners' own positions (every site's `GET /v1/status`, sampled at
//! about 2 Hz).

use std::net::{TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use swarmcore::api::cli::Client;
use swarmcore::api::status::Status;
use swarmcore::frame::{Geodetic, NedFrame, Vec3};

const ORIGIN: [f64; 3] = [-35.363261, 149.165230, 584.0];
const SITES: [&str; 4] = ["A", "B", "C", "D"];
const PER_SITE: usize = 50;
const SIDE_M: f64 = 200.0;
/// A fleet's block of homes: 8 columns east, 7 rows north, 8 m apart.
const BLOCK_M: [f64; 2] = [48.0, 56.0];
/// The whole flight, bounded.
const LIMIT_S: f64 = 780.0;

/// Each site's home corner (the block's south-west vehicle, north/east).
fn home(k: usize) -> [f64; 2] {
    let far = [SIDE_M - BLOCK_M[0], SIDE_M - BLOCK_M[1]];
    [[0.0, 0.0], [0.0, far[1]], far, [far[0], 0.0]][k]
}

/// Each site's target: the middle of the opposite corner's block.
fn target(k: usize) -> [f64; 2] {
    let h = home((k + 2) % 4);
    [h[0] + BLOCK_M[0] / 2.0, h[1] + BLOCK_M[1] / 2.0]
}

fn mission(k: usize, gcs: u16, zenoh: &[u16]) -> String {
    let groups: String = (0..4)
        .map(|g| {
            format!(
                "[[group]]\nid = {g}\ntarget = [{}, {}]\ncruise_alt_m = 10.0\n\n",
                target(g)[0],
                target(g)[1]
            )
        })
        .collect();
    let uavs: String = (1..=PER_SITE)
        .map(|i| {
            format!(
                "[[uav]]\nsysid = {i}\nendpoint = \"udpin:127.0.0.1:{}\"\ngroup = {k}\n\n",
                gcs as usize + i - 1
            )
        })
        .collect();
    let connect: Vec<String> = zenoh[..k].iter().map(|p| format!("\"tcp/127.0.0.1:{p}\"")).collect();
    let (lo, hi) = (-30.0, SIDE_M + 30.0);
    format!(
        r#"[mission]
name = "four sites of {PER_SITE}"
rate_hz = 10.0
origin = [{}, {}, {}]
connect_timeout_s = 60.0
takeoff_timeout_s = 60.0
on_arrival = "hold"
exit_when_done = true
max_duration_s = {}

[api]
bind = "127.0.0.1:0"

[safety]
geofence = [[{lo}, {lo}], [{lo}, {hi}], [{hi}, {hi}], [{hi}, {lo}]]
geofence_margin_m = 3.0
alt_floor_m = 3.0
alt_ceiling_m = 40.0
speed_cap_mps = 6.0
min_separation_m = 3.0
link_timeout_s = 3.0
stale_telemetry_s = 1.5

[controller]
v_max_mps = 2.5
a_max_mps2 = 3.0
arrival_radius_m = 6.0

{groups}{uavs}[cluster]
site = "{}"
listen = ["tcp/127.0.0.1:{}"]
connect = [{}]
"#,
        ORIGIN[0],
        ORIGIN[1],
        ORIGIN[2],
        LIMIT_S - 60.0,
        SITES[k],
        zenoh[k],
        connect.join(", ")
    )
}

/// A child process, its stderr in a file, killed when dropped.
struct Proc {
    child: Child,
    log: PathBuf,
}

impl Proc {
    fn spawn(args: &[String], log: PathBuf) -> Option<Proc> {
        let err = std::fs::File::create(&log).ok()?;
        let child = Command::new(env!("CARGO_BIN_EXE_swarmcore"))
            .args(args)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(err)
            .spawn()
            .ok()?;
        Some(Proc { child, log })
    }

    fn alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// CPU so far (user + system), seconds, from /proc (USER_HZ 100).
    fn cpu_s(&self) -> Option<f64> {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.child.id())).ok()?;
        let f: Vec<&str> = stat.rsplit(')').next()?.split_whitespace().collect();
        Some((f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?) / 100.0)
    }

    /// The API address the run prints (`live view: http://ADDR/`), bounded.
    fn api(&self, limit: Duration) -> Option<String> {
        let t0 = Instant::now();
        while t0.elapsed() < limit {
            let text = std::fs::read_to_string(&self.log).unwrap_or_default();
            if let Some(rest) = text.split("live view: http://").nth(1) {
                return rest.split('/').next().map(str::to_string);
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        None
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Four first ports, each with the 49 after it free.
fn gcs_ports() -> Option<Vec<u16>> {
    let free = |p: u16| (0..PER_SITE as u16).all(|i| UdpSocket::bind(("127.0.0.1", p + i)).is_ok());
    let ports: Vec<u16> = (0..200u16).map(|k| 20_000 + k * 211).filter(|&p| free(p)).take(4).collect();
    (ports.len() == 4).then_some(ports)
}

fn tcp_port() -> Option<u16> {
    Some(TcpListener::bind("127.0.0.1:0").ok()?.local_addr().ok()?.port())
}

fn fleet(k: usize, gcs: u16, dir: &Path) -> Option<Proc> {
    let frame = NedFrame::new(Geodetic::new(ORIGIN[0], ORIGIN[1], ORIGIN[2]));
    let h = frame.to_geodetic(Vec3::new(home(k)[0], home(k)[1], 0.0));
    let args: Vec<String> = [
        "emulator",
        "--vehicles",
        &PER_SITE.to_string(),
        "--autopilot",
        "ardupilot",
        "--mode",
        "client",
        "--gcs",
        &format!("127.0.0.1:{gcs}"),
        "--gcs-port-per-vehicle",
        "--base-port",
        "0",
        "--spacing-m",
        "8",
        &format!("--origin={},{},{}", h.lat_deg, h.lon_deg, ORIGIN[2]),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    Proc::spawn(&args, dir.join(format!("fleet-{}.log", SITES[k])))
}

fn status(api: &str) -> Option<Status> {
    let (code, v) = Client::new(&format!("http://{api}"), None).get("/v1/status").ok()?;
    (code == 200).then(|| serde_json::from_value(v).ok()).flatten()
}

/// The closest pair of vehicles of two different sites, each by its own
/// site's telemetry, at one sample.
fn cross_site_min(statuses: &[Status]) -> Option<f64> {
    let own: Vec<(String, [f64; 3])> = statuses
        .iter()
        .flat_map(|s| {
            s.vehicles.iter().filter(|v| v.link.frames_in > 0).filter_map(|v| Some((v.site.clone()?, v.pos?)))
        })
        .collect();
    let mut best: Option<f64> = None;
    for (i, (sa, a)) in own.iter().enumerate() {
        for (sb, b) in &own[i + 1..] {
            if sa != sb && a[2] < -2.0 && b[2] < -2.0 {
                let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
                best = Some(best.map_or(d, |x: f64| x.min(d)));
            }
        }
    }
    best
}

/// Runs the four sites and prints the table.
pub fn run() {
    println!("cluster sites: 4 sites x {PER_SITE} built-in vehicles over loopback, crossing groups");
    let Some(dir) = tempfile::tempdir().ok() else { return };
    let (Some(gcs), Some(zenoh)) = (gcs_ports(), (0..4).map(|_| tcp_port()).collect::<Option<Vec<u16>>>())
    else {
        println!("  could not run: no free loopback ports");
        return;
    };
    let t0 = Instant::now();
    let mut procs = Vec::new();
    for k in 0..4 {
        let cfg = dir.path().join(format!("site-{}.toml", SITES[k]));
        let _ = std::fs::write(&cfg, mission(k, gcs[k], &zenoh));
        let Some(f) = fleet(k, gcs[k], dir.path()) else { return };
        let args: Vec<String> = ["run", "--no-status", "--config"]
            .iter()
            .map(|s| s.to_string())
            .chain([cfg.display().to_string(), "--out".into(), out_dir(dir.path(), k).display().to_string()])
            .collect();
        let Some(r) = Proc::spawn(&args, dir.path().join(format!("site-{}.log", SITES[k]))) else { return };
        procs.push((f, r));
    }
    let apis: Vec<Option<String>> = procs.iter().map(|(_, r)| r.api(Duration::from_secs(30))).collect();
    let mut cpu = [0.0f64; 4];
    let mut closest: Option<(f64, f64)> = None;
    let mut samples = 0usize;
    while t0.elapsed().as_secs_f64() < LIMIT_S && procs.iter_mut().any(|(_, r)| r.alive()) {
        for (k, (_, r)) in procs.iter().enumerate() {
            cpu[k] = r.cpu_s().unwrap_or(cpu[k]);
        }
        let st: Vec<Status> = apis.iter().flatten().filter_map(|a| status(a)).collect();
        if st.len() == 4 {
            samples += 1;
            if let Some(d) = cross_site_min(&st) {
                let t = t0.elapsed().as_secs_f64();
                if closest.is_none_or(|(c, _)| d < c) {
                    closest = Some((d, t));
                }
            }
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    let wall = t0.elapsed().as_secs_f64();
    println!(
        "  {:>4} {:>10} {:>14} {:>14} {:>14} {:>22} {:>9}",
        "site", "CPU", "latency p50", "latency p99", "closest pair", "closest cross-site", "arrived"
    );
    for k in 0..4 {
        let summary: serde_json::Value = std::fs::read_to_string(out_dir(dir.path(), k).join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default();
        let log =
            std::fs::read_to_string(dir.path().join(format!("site-{}.log", SITES[k]))).unwrap_or_default();
        let (p50, p99) = latencies(&log);
        let m = |key: &str| summary[key]["distance_m"].as_f64().map_or("-".into(), |d| format!("{d:.2} m"));
        let cross = &summary["min_separation_cross_site"];
        println!(
            "  {:>4} {:>8.1} % {:>14} {:>14} {:>14} {:>22} {:>9}",
            SITES[k],
            100.0 * cpu[k] / wall,
            p50,
            p99,
            m("min_separation"),
            format!("{} ({})", m("min_separation_cross_site"), cross["remote"].as_str().unwrap_or("-")),
            summary["time_to_arrive_s"].as_f64().map_or("no".into(), |t| format!("{t:.0} s")),
        );
    }
    match closest {
        Some((d, t)) => println!(
            "  closest cross-site pair by the owners' telemetry: {d:.2} m at {t:.0} s ({samples} samples of all four, about 2 Hz); wall {wall:.0} s"
        ),
        None => println!("  no cross-site pair sampled ({samples} samples); wall {wall:.0} s"),
    }
    if std::env::var_os("CLUSTER_SITES_KEEP").is_some() {
        println!("  run folders kept in {}", dir.keep().display());
    }
}

fn out_dir(dir: &Path, k: usize) -> PathBuf {
    dir.join(format!("run-{}", SITES[k]))
}

/// The worst of the other sites' latency p50 and p99 in a site's log (its
/// `site X's state: N messages, latency p50 P ms, p99 Q ms` lines), as text.
fn latencies(log: &str) -> (String, String) {
    let (mut p50, mut p99) = (None::<f64>, None::<f64>);
    for l in log.lines().filter(|l| l.contains("'s state: ") && l.contains("latency p50")) {
        let after = |key: &str| l.split(key).nth(1)?.split(" ms").next()?.parse::<f64>().ok();
        let worst = |m: Option<f64>, v: Option<f64>| match (m, v) {
            (Some(m), Some(v)) => Some(m.max(v)),
            (m, v) => m.or(v),
        };
        p50 = worst(p50, after("p50 "));
        p99 = worst(p99, after("p99 "));
    }
    let text = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1} ms"));
    (text(p50), text(p99))
}
