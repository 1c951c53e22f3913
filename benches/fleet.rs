//! The commander's link holding a fleet of built-in vehicles: its CPU time
//! per second of flight at 10 Hz telemetry and 10 Hz setpoints per vehicle.
//!
//! The ArduPilot-like autopilots run as `swarmcore sitl` child processes of
//! 250 vehicles each (MAVLink addresses 255 systems a network, so the fleet
//! is one network per child: one udpin endpoint and one link `Fleet` each,
//! all in this process). What is counted is this process's CPU time, every
//! thread (from /proc/self/stat): the link's receive and poll tasks plus this
//! loop that builds one tick's setpoints; the children's CPU is printed
//! beside it, not counted. Each run is one measuring window of the same
//! flight (after a warm-up); the summary gives min / median / max over the
//! runs, and /proc/loadavg before and after. Each run also says where its
//! CPU went, from the kernel's own per-thread counts: the receive threads,
//! the setpoint loop, the runtime's workers, each in our code and in the
//! kernel (system calls, and the loopback delivery they do).
//!
//! `cargo bench --bench fleet` (1000 vehicles, 4 networks, 5 runs of 6 s);
//! `cargo bench --bench fleet -- --vehicles 5000 --networks 20 --runs 5`;
//! `-- --load 3` runs three busy-looping processes beside (the stated load;
//! their CPU is not counted). On the virtual machine we measure on, the
//! same work costs less CPU time under load than on an idle machine: see
//! the README's Speed section.
//! Targets: 1000 vehicles < 0.10 core on a quiet machine, < 0.15 at load 3.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use swarmcore::frame::Vec3;
use swarmcore::link::session::Target;
use swarmcore::link::{EndpointConfig, Fleet, FleetConfig, Lifecycle};
use tokio_util::sync::CancellationToken;

const PER_NETWORK: usize = 250;
const RATE_HZ: f64 = 10.0;

/// The bench's settings, from its command line.
struct Args {
    vehicles: usize,
    networks: usize,
    runs: usize,
    window_s: f64,
    warmup_s: f64,
    /// Busy-looping processes to run beside (the stated load).
    load: usize,
}

fn args() -> Args {
    let mut a = Args { vehicles: 1000, networks: 0, runs: 5, window_s: 6.0, warmup_s: 3.0, load: 0 };
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < argv.len() {
        let val = argv.get(i + 1).and_then(|v| v.parse::<f64>().ok());
        match (argv[i].as_str(), val) {
            ("--vehicles", Some(v)) => a.vehicles = v as usize,
            ("--networks", Some(v)) => a.networks = v as usize,
            ("--runs", Some(v)) => a.runs = (v as usize).max(1),
            ("--window-s", Some(v)) => a.window_s = v.max(1.0),
            ("--warmup-s", Some(v)) => a.warmup_s = v.max(0.0),
            ("--load", Some(v)) => a.load = v.max(0.0) as usize,
            _ => {
                i += 1; // `--bench` from cargo, or anything else: ignored
                continue;
            }
        }
        i += 2;
    }
    if a.networks == 0 {
        a.networks = a.vehicles.div_ceil(PER_NETWORK);
    }
    a.networks = a.networks.max(1);
    a
}

/// CPU seconds so far, split as the kernel counts them.
#[derive(Clone, Copy, Default)]
struct Cpu {
    /// In our own code (utime).
    user: f64,
    /// In system calls and the interrupts they raise (stime).
    kernel: f64,
}

impl Cpu {
    fn total(self) -> f64 {
        self.user + self.kernel
    }
    fn minus(self, o: Cpu) -> Cpu {
        Cpu { user: self.user - o.user, kernel: self.kernel - o.kernel }
    }
    fn plus(self, o: Cpu) -> Cpu {
        Cpu { user: self.user + o.user, kernel: self.kernel + o.kernel }
    }
}

/// CPU time of a process ("/proc/PID") or one of its threads
/// ("/proc/self/task/TID"), from its stat file (never its children's).
fn stat_cpu(dir: &str) -> Cpu {
    let stat = std::fs::read_to_string(format!("{dir}/stat")).unwrap_or_default();
    // Fields after the parenthesised command name: utime is the 14th field, stime the 15th.
    let rest = stat.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0) / 100.0;
    Cpu { user: ticks(11), kernel: ticks(12) }
}

/// User + system CPU seconds of process `pid` ("self" or a number) so far,
/// every thread.
fn proc_cpu_s(pid: &str) -> f64 {
    stat_cpu(&format!("/proc/{pid}")).total()
}

/// This process's CPU so far by what its threads do: the link's receive
/// threads (`swarmcore-udp-rx`: receive calls, decode, sessions), the
/// bench's own loop on the main thread (the setpoints: build, encode, the
/// send calls), and every other thread (the runtime's workers: the link's
/// poll task, timers).
fn roles_cpu() -> [Cpu; 3] {
    let me = std::process::id().to_string();
    let (mut receive, mut tick, mut rest) = (Cpu::default(), Cpu::default(), Cpu::default());
    for entry in std::fs::read_dir("/proc/self/task").into_iter().flatten().flatten() {
        let tid = entry.file_name().to_string_lossy().into_owned();
        let dir = format!("/proc/self/task/{tid}");
        let name = std::fs::read_to_string(format!("{dir}/comm")).unwrap_or_default();
        if tid == me {
            tick = stat_cpu(&dir);
        } else if name.starts_with("swarmcore-udp") {
            receive = receive.plus(stat_cpu(&dir));
        } else {
            rest = rest.plus(stat_cpu(&dir));
        }
    }
    [receive, tick, rest]
}

/// The 1-minute load average.
fn load1() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "?".into())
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

/// Sends one tick's setpoints to one network: (sent, refused).
fn send_tick(f: &Fleet, targets: &[(u8, Target)]) -> (u64, u64) {
    let ok = f.send_setpoints(targets).iter().filter(|r| r.is_ok()).count() as u64;
    (ok, targets.len() as u64 - ok)
}

/// One measuring window's figures.
struct Window {
    core: f64,
    /// Share of `core` spent in the kernel.
    kernel_share: f64,
    /// Cores of the receive threads, and of the setpoint loop (each all in).
    receive_core: f64,
    tick_core: f64,
    in_per_s: f64,
    out_per_s: f64,
    us_per_frame: f64,
    autopilots_core: f64,
}

fn min_med_max(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let med = if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 };
    (v[0], med, v[n - 1])
}

/// Longest a `--spin` load process runs, should the bench die without killing it.
const SPIN_LIMIT: Duration = Duration::from_secs(1800);

/// A load process (`--spin`): one busy loop, bounded in time.
fn spin() {
    let t0 = Instant::now();
    let mut x = 0u64;
    while t0.elapsed() < SPIN_LIMIT {
        for i in 0..1_000_000u64 {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(i));
        }
    }
}

fn main() {
    if std::env::args().any(|a| a == "--spin") {
        return spin();
    }
    run();
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn run() {
    let a = args();
    let token = CancellationToken::new();
    // The stated load: busy processes beside, started first so the load
    // average has risen by the first measuring window.
    let mut load = Children(Vec::new());
    for _ in 0..a.load {
        let exe = std::env::current_exe().expect("the bench's own path");
        let child = Command::new(exe).arg("--spin").stdout(Stdio::null()).stderr(Stdio::null()).spawn();
        load.0.push(child.expect("start a load process"));
    }
    if a.load > 0 {
        println!("fleet: {} busy-looping processes beside (not counted)", a.load);
    }
    let per = a.vehicles.div_ceil(a.networks).clamp(1, PER_NETWORK);
    let load_before = load1();
    let mut fleets = Vec::new();
    let mut children = Children(Vec::new());
    let mut left = a.vehicles;
    for _ in 0..a.networks {
        let n = left.min(per);
        left -= n;
        if n == 0 {
            break;
        }
        let expected: Vec<u8> = (1..=n as u8).collect();
        let mut cfg = FleetConfig::new(vec![
            EndpointConfig::parse("udpin:127.0.0.1:0", &expected).expect("endpoint spec")
        ]);
        cfg.session.telemetry_rate_hz = RATE_HZ;
        let f = Fleet::spawn(cfg, token.clone()).await.expect("link binds a loopback port");
        let gcs = f.local_addrs()[0];
        let child = Command::new(env!("CARGO_BIN_EXE_swarmcore"))
            .args(["sitl", "--vehicles", &n.to_string(), "--autopilot", "ardupilot"])
            .args(["--base-port", "0", "--mode", "client", "--gcs", &gcs.to_string(), "--startup-s", "1"])
            .args(["--duration-s", "900"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start swarmcore sitl");
        children.0.push(child);
        fleets.push(f);
    }
    let total = a.vehicles;
    let ready = |fleets: &[Fleet]| {
        fleets
            .iter()
            .flat_map(|f| f.vehicles())
            .filter(|v| v.lifecycle == Lifecycle::Ready && v.position_m.is_some())
            .count()
    };
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut heartbeat = Instant::now();
    while ready(&fleets) < total && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(200)).await;
        if heartbeat.elapsed() >= Duration::from_secs(1) {
            heartbeat = Instant::now();
            fleets.iter().for_each(Fleet::send_gcs_heartbeat);
        }
    }
    let n_ready = ready(&fleets);
    println!(
        "fleet: {n_ready} of {total} vehicles ready in {} networks (telemetry at {RATE_HZ} Hz); load {load_before}",
        fleets.len()
    );
    // 10 Hz setpoints to every vehicle: hold where it is, in the mission frame.
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / RATE_HZ));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let totals = |fleets: &[Fleet]| {
        fleets
            .iter()
            .map(Fleet::counters)
            .fold((0u64, 0u64, 0u64), |a, c| (a.0 + c.frames_in, a.1 + c.frames_out, a.2 + c.dropped))
    };
    let children_cpu_s = |c: &Children| c.0.iter().map(|ch| proc_cpu_s(&ch.id().to_string())).sum::<f64>();
    let mut targets: Vec<(u8, Target)> = Vec::with_capacity(PER_NETWORK);
    let mut windows = Vec::new();
    let (mut sent, mut refused) = (0u64, 0u64);
    // Window 0 is the warm-up (not counted).
    for w in 0..=a.runs {
        let len_s = if w == 0 { a.warmup_s } else { a.window_s };
        let before = totals(&fleets);
        let (t0, c0, k0) = (Instant::now(), stat_cpu("/proc/self"), children_cpu_s(&children));
        let roles0 = roles_cpu();
        while t0.elapsed().as_secs_f64() < len_s {
            tick.tick().await;
            if heartbeat.elapsed() >= Duration::from_secs(1) {
                heartbeat = Instant::now();
                fleets.iter().for_each(Fleet::send_gcs_heartbeat);
            }
            for f in &fleets {
                targets.clear();
                for v in f.vehicles() {
                    let Some(p) = v.position_m else { continue };
                    targets.push((v.sysid, Target::Position(Vec3::new(p[0], p[1], p[2]))));
                }
                let (ok, no) = send_tick(f, &targets);
                sent += ok;
                refused += no;
            }
        }
        let wall = t0.elapsed().as_secs_f64();
        let used = stat_cpu("/proc/self").minus(c0);
        let cpu = used.total();
        let roles = roles_cpu();
        let [receive, tick_loop, rest] = [0, 1, 2].map(|i| roles[i].minus(roles0[i]));
        let autopilots = children_cpu_s(&children) - k0;
        let after = totals(&fleets);
        let (fin, fout) = ((after.0 - before.0) as f64, (after.1 - before.1) as f64);
        if w == 0 {
            continue;
        }
        let win = Window {
            core: cpu / wall,
            kernel_share: used.kernel / cpu.max(1e-9),
            receive_core: receive.total() / wall,
            tick_core: tick_loop.total() / wall,
            in_per_s: fin / wall,
            out_per_s: fout / wall,
            us_per_frame: cpu * 1e6 / (fin + fout).max(1.0),
            autopilots_core: autopilots / wall,
        };
        println!(
            "fleet: run {w}: {wall:.1} s, link CPU {:.3} core; {:.0} frames/s in, {:.0} frames/s out, \
             {} not sent; {:.2} us CPU per frame (in + out); autopilots {:.3} core (not counted)",
            win.core,
            win.in_per_s,
            win.out_per_s,
            after.2 - before.2,
            win.us_per_frame,
            win.autopilots_core
        );
        let part = |c: Cpu| format!("{:.3} ({:.3} in the kernel)", c.total() / wall, c.kernel / wall);
        println!(
            "fleet: run {w}: of it: receive threads {}, setpoint loop {}, runtime workers {}; \
             kernel {:.0} %",
            part(receive),
            part(tick_loop),
            part(rest),
            100.0 * win.kernel_share
        );
        windows.push(win);
    }
    let load_after = load1();
    let stat = |f: fn(&Window) -> f64| min_med_max(windows.iter().map(f).collect());
    let show = |name: &str, (lo, med, hi): (f64, f64, f64), prec: usize| {
        println!("fleet: {name}: min {lo:.prec$} / median {med:.prec$} / max {hi:.prec$}");
    };
    println!(
        "fleet: {n_ready} vehicles, {} networks, {} runs of {:.0} s; load {load_before} before, \
         {load_after} after; {sent} setpoints sent, {refused} refused",
        fleets.len(),
        windows.len(),
        a.window_s
    );
    show("link CPU, core-seconds per second of flight", stat(|w| w.core), 3);
    show("frames in per second", stat(|w| w.in_per_s), 0);
    show("frames out per second", stat(|w| w.out_per_s), 0);
    show("CPU per frame (in + out), us", stat(|w| w.us_per_frame), 2);
    show("share of the link's CPU in the kernel", stat(|w| w.kernel_share), 2);
    show("receive threads, core (receive calls, decode, sessions)", stat(|w| w.receive_core), 3);
    show("setpoint loop, core (build, encode, send calls)", stat(|w| w.tick_core), 3);
    show("autopilot processes, core (not counted)", stat(|w| w.autopilots_core), 3);
    token.cancel();
    for f in &fleets {
        f.wait().await;
    }
}
