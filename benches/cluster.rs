//! Cross-site state over Zenoh on loopback (`cargo bench --bench cluster`):
//! a publisher site in a child process (this binary again) sends one
//! [`SiteMessage`] of N vehicles per 100 ms (10 Hz) through the
//! commander's own [`Cluster`]; this process is the receiving site. It
//! reports the state latency (publish to the receiver's callback, p50 and
//! p99, wall clock of one machine) and the receiving process's CPU (user +
//! system from /proc/self/stat, over a fixed wall time) per 1000 remote
//! vehicles at 10 Hz, less the same site receiving nothing.
//!
//! Then four sites of 50 vehicles each flying crossing groups
//! (`sites.rs`); `cargo bench --bench cluster -- messages` or `-- sites`
//! runs one part.
//!
//! A plain main, not criterion: it measures a steady rate over seconds,
//! not a function's time.

use std::time::{Duration, Instant};
use swarmcore::commander::cluster::{unix_us, Cluster, HoldPoint, SiteMessage, SiteVehicle};
use swarmcore::commander::config::{ClusterMode, ClusterSection};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

#[path = "cluster/sites.rs"]
mod sites;

const CHILD_ENV: &str = "SWARMCORE_BENCH_CLUSTER_PUBLISH";
const WINDOW_S: f64 = 10.0;

fn section(site: &str, listen: Vec<String>, connect: Vec<String>) -> ClusterSection {
    ClusterSection {
        site: site.into(),
        mode: ClusterMode::Peer,
        listen,
        connect,
        strict: true,
        command_timeout_s: 3.0,
        scouting: false,
    }
}

fn message(n: usize, seq: u64) -> SiteMessage {
    let vehicles = (0..n)
        .map(|i| SiteVehicle {
            sysid: (i % 250 + 1) as u8,
            group: Some((i / 50) as u32),
            state: "in_swarm".into(),
            in_core: true,
            in_formation: true,
            airborne: true,
            pos: [i as f64 * 1.37, (i as f64 * 0.71).sin() * 40.0, -10.0],
            vel: [2.5, -0.3, 0.0],
            telemetry_age_s: 0.08,
            dead_reckon_s: 3.0,
            hold: Some(HoldPoint {
                pos: [i as f64 * 1.37 + 7.5, 0.0, -10.0],
                vel: [2.5, -0.3, 0.0],
                in_s: 3.0,
            }),
        })
        .collect();
    SiteMessage {
        site: "tx".into(),
        boot_us: 1,
        seq,
        t_s: seq as f64 * 0.1,
        sent_unix_us: unix_us(),
        hash: vec![("groups".into(), "0123456789abcdef".into())],
        vehicles,
        groups: Vec::new(),
    }
}

/// Process CPU so far (user + system), seconds; Linux's /proc (clock ticks
/// of 1/100 s, the kernel's USER_HZ on every Linux this runs on).
fn cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or_default();
    let f: Vec<&str> = after.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    // Fields 14 and 15 of the line; after the name, 12 and 13 (0-based 11, 12).
    (tick(11) + tick(12)) / 100.0
}

fn publish_child(spec: &str) {
    let mut it = spec.split(',');
    let port: u16 = it.next().and_then(|p| p.parse().ok()).unwrap_or(0);
    let n: usize = it.next().and_then(|p| p.parse().ok()).unwrap_or(0);
    let secs: f64 = it.next().and_then(|p| p.parse().ok()).unwrap_or(WINDOW_S);
    let Ok(rt) = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build() else {
        return;
    };
    rt.block_on(async move {
        let (tx, _rx) = tokio::sync::mpsc::channel(4);
        let tracker = TaskTracker::new();
        let cancel = CancellationToken::new();
        let c = section("tx", vec![], vec![format!("tcp/127.0.0.1:{port}")]);
        let Ok(cluster) = Cluster::open(&c, tx, cancel.clone(), &tracker).await else { return };
        let mut every = tokio::time::interval(Duration::from_millis(100));
        let t0 = Instant::now();
        let mut seq = 0;
        while t0.elapsed().as_secs_f64() < secs {
            every.tick().await;
            seq += 1;
            cluster.publish(&message(n, seq));
        }
        cancel.cancel();
        cluster.close().await;
    });
}

struct Run {
    n: usize,
    received: usize,
    p50_ms: f64,
    p99_ms: f64,
    cpu_core: f64,
    bytes: usize,
}

fn run(n: usize) -> Option<Run> {
    let port = std::net::TcpListener::bind("127.0.0.1:0").ok()?.local_addr().ok()?.port();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().ok()?;
    rt.block_on(async move {
        let (tx, _rx) = tokio::sync::mpsc::channel(4);
        let tracker = TaskTracker::new();
        let cancel = CancellationToken::new();
        let c = section("rx", vec![format!("tcp/127.0.0.1:{port}")], vec![]);
        let mut cluster = Cluster::open(&c, tx, cancel.clone(), &tracker).await.ok()?;
        let exe = std::env::current_exe().ok()?;
        let warm_s = 3.0;
        let mut child = std::process::Command::new(exe)
            .env(CHILD_ENV, format!("{port},{n},{}", warm_s + WINDOW_S + 1.0))
            .stdout(std::process::Stdio::null())
            .spawn()
            .ok()?;
        // Warm up (connect, first messages), then measure a fixed window.
        let t_warm = Instant::now();
        while t_warm.elapsed().as_secs_f64() < warm_s {
            tokio::time::sleep(Duration::from_millis(100)).await;
            let _ = cluster.drain();
        }
        let (c0, t0) = (cpu_s(), Instant::now());
        let mut lat = Vec::new();
        while t0.elapsed().as_secs_f64() < WINDOW_S {
            tokio::time::sleep(Duration::from_millis(100)).await;
            for r in cluster.drain() {
                lat.push(r.received_unix_us.saturating_sub(r.message.sent_unix_us) as f64 / 1000.0);
            }
        }
        let cpu_core = (cpu_s() - c0) / t0.elapsed().as_secs_f64();
        let _ = child.wait();
        cancel.cancel();
        cluster.close().await;
        lat.sort_by(f64::total_cmp);
        let q =
            |f: f64| lat.get(((lat.len() as f64 - 1.0) * f).round() as usize).copied().unwrap_or(f64::NAN);
        let bytes = serde_json::to_vec(&message(n, 1)).map(|b| b.len()).unwrap_or(0);
        Some(Run { n, received: lat.len(), p50_ms: q(0.5), p99_ms: q(0.99), cpu_core, bytes })
    })
}

fn main() {
    if let Ok(spec) = std::env::var(CHILD_ENV) {
        publish_child(&spec);
        return;
    }
    // `cargo bench` passes `--bench`; `messages` or `sites` runs only that part.
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let wants = |part: &str| args.is_empty() || args.iter().any(|a| a == part);
    if wants("messages") {
        messages();
    }
    if wants("sites") {
        sites::run();
    }
}

/// One site receiving another's state, at 0, 10 and 1000 vehicles.
fn messages() {
    println!("cluster: one site receiving another's state at 10 Hz over loopback TCP ({WINDOW_S} s windows)");
    let mut idle = None;
    for n in [0usize, 10, 1000] {
        let Some(r) = run(n) else {
            println!("  {n} vehicles: could not run (no loopback TCP?)");
            continue;
        };
        if n == 0 {
            idle = Some(r.cpu_core);
        }
        println!(
            "  {:>5} vehicles: {:>4} messages, {:>7} bytes each, latency p50 {:.2} ms p99 {:.2} ms, receiver CPU {:.2} % of a core",
            r.n,
            r.received,
            r.bytes,
            r.p50_ms,
            r.p99_ms,
            r.cpu_core * 100.0
        );
        if n == 1000 {
            if let Some(i) = idle {
                println!(
                    "  CPU per 1000 remote vehicles at 10 Hz: {:.2} % of a core (less the idle session's {:.2} %)",
                    (r.cpu_core - i) * 100.0,
                    i * 100.0
                );
            }
        }
    }
}
