//! One process holding 1000 built-in vehicles: the link's CPU time per second
//! of flight at 10 Hz telemetry and 10 Hz setpoints per vehicle.
//!
//! The 1000 ArduPilot-like autopilots run as four `swarmcore sitl` child
//! processes of 250 vehicles each (MAVLink addresses 255 systems a network,
//! so the fleet is four networks: four udpin endpoints, four link `Fleet`s in
//! this process). Only this process's CPU time is reported (from
//! /proc/self/stat), so the built-in autopilots' own cost is not counted.
//! Target: under 0.25 core. `cargo bench --bench fleet`.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use swarmcore::frame::Vec3;
use swarmcore::link::session::Target;
use swarmcore::link::{EndpointConfig, Fleet, FleetConfig, Lifecycle};
use tokio_util::sync::CancellationToken;

const NETWORKS: usize = 4;
const PER_NETWORK: u8 = 250;
const RATE_HZ: f64 = 10.0;
const MEASURE_S: f64 = 10.0;

/// User + system CPU seconds of this process so far, every thread, never
/// its children (Linux).
fn cpu_s() -> f64 {
    proc_cpu_s("self")
}

/// User + system CPU seconds of process `pid` ("self" or a number) so far,
/// from /proc/PID/stat (utime and stime; cutime and cstime are not added).
fn proc_cpu_s(pid: &str) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the parenthesised command name: utime is the 14th field, stime the 15th.
    let rest = stat.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

struct Children(Vec<Child>);
impl Drop for Children {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let token = CancellationToken::new();
    let expected: Vec<u8> = (1..=PER_NETWORK).collect();
    let mut fleets = Vec::new();
    for _ in 0..NETWORKS {
        let mut cfg = FleetConfig::new(vec![
            EndpointConfig::parse("udpin:127.0.0.1:0", &expected).expect("endpoint spec")
        ]);
        cfg.session.telemetry_rate_hz = RATE_HZ;
        fleets.push(Fleet::spawn(cfg, token.clone()).await.expect("link binds a loopback port"));
    }
    let mut children = Children(Vec::new());
    for f in &fleets {
        let gcs = f.local_addrs()[0];
        let child = Command::new(env!("CARGO_BIN_EXE_swarmcore"))
            .args(["sitl", "--vehicles", &PER_NETWORK.to_string(), "--autopilot", "ardupilot"])
            .args(["--base-port", "0", "--mode", "client", "--gcs", &gcs.to_string(), "--startup-s", "1"])
            .args(["--duration-s", "120"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start swarmcore sitl");
        children.0.push(child);
    }
    let total = NETWORKS * PER_NETWORK as usize;
    let ready = |fleets: &[Fleet]| {
        fleets
            .iter()
            .flat_map(|f| f.vehicles())
            .filter(|v| v.lifecycle == Lifecycle::Ready && v.position_m.is_some())
            .count()
    };
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut heartbeat = Instant::now();
    while ready(&fleets) < total && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(200)).await;
        if heartbeat.elapsed() >= Duration::from_secs(1) {
            heartbeat = Instant::now();
            fleets.iter().for_each(Fleet::send_gcs_heartbeat);
        }
    }
    let n_ready = ready(&fleets);
    println!("fleet: {n_ready} of {total} vehicles ready (telemetry at {RATE_HZ} Hz)");
    // 10 Hz setpoints to every vehicle: hold where it is, in the mission frame.
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / RATE_HZ));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let totals = |fleets: &[Fleet]| {
        fleets.iter().map(Fleet::counters).fold((0u64, 0u64, 0u64, 0u64), |a, c| {
            (a.0 + c.datagrams_in, a.1 + c.frames_in, a.2 + c.frames_out, a.3 + c.dropped)
        })
    };
    let before = totals(&fleets);
    let children_cpu_s = |c: &Children| c.0.iter().map(|ch| proc_cpu_s(&ch.id().to_string())).sum::<f64>();
    let (t0, c0, k0) = (Instant::now(), cpu_s(), children_cpu_s(&children));
    let mut sent = 0u64;
    let mut refused = 0u64;
    while t0.elapsed().as_secs_f64() < MEASURE_S {
        tick.tick().await;
        if heartbeat.elapsed() >= Duration::from_secs(1) {
            heartbeat = Instant::now();
            fleets.iter().for_each(Fleet::send_gcs_heartbeat);
        }
        for f in &fleets {
            for v in f.vehicles() {
                let Some(p) = v.position_m else { continue };
                match f.send_setpoint(v.sysid, Target::Position(Vec3::new(p[0], p[1], p[2]))) {
                    Ok(()) => sent += 1,
                    Err(_) => refused += 1,
                }
            }
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    let cpu = cpu_s() - c0;
    let autopilots_cpu = children_cpu_s(&children) - k0;
    let after = totals(&fleets);
    // What the link really did in the measured window: every frame in was
    // parsed and handed to its session, every frame out built and sent.
    let rate = |a: u64, b: u64| (a - b) as f64 / wall;
    println!(
        "fleet: {n_ready} vehicles, {wall:.1} s: {:.0} setpoints/s ({refused} refused); \
         {:.0} datagrams/s and {:.0} frames/s in, {:.0} frames/s out, {} not sent",
        sent as f64 / wall,
        rate(after.0, before.0),
        rate(after.1, before.1),
        rate(after.2, before.2),
        after.3 - before.3,
    );
    println!("fleet: link CPU {:.3} core-seconds per second of flight (target < 0.25)", cpu / wall);
    println!(
        "fleet: (not counted: the {} autopilot processes used {:.3} core)",
        children.0.len(),
        autopilots_cpu / wall
    );
    token.cancel();
    for f in &fleets {
        f.wait().await;
    }
}
