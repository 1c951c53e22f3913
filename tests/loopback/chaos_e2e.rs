//! Chaos, end to end: the demo mission flown by the commander against the
//! built-in autopilots over loopback UDP, with every link hurt on purpose.
//!
//! Why: a swarm commander meets lossy radios, late and doubled packets, link
//! cuts, crashed vehicles and hostile traffic in the field; the mission must
//! still complete, nothing may be declared lost that is not, and the
//! vehicles must never come closer than the minimum separation.
//!
//! Every run is time-scaled: the commander and the built-in autopilots run in
//! this process on one `ScaledClock` with a speed-up, so every timeout, rate and
//! delay scales together (ArduPilot SITL's `--speedup`). Seeds are fixed;
//! each run prints one result line on stderr (uncaptured) that
//! sitl/harness/RELIABILITY.md tabulates.

use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;
use swarmcore::api::status::{MissionEventKind, Status};
use swarmcore::autopilot::Autopilot;
use swarmcore::clock::ScaledClock;
use swarmcore::commander::config::{Endpoint, MissionConfig, VehicleConfig};
use swarmcore::commander::service::{self, RunOptions};
use swarmcore::demo::{self, DemoReport, Running};
use swarmcore::emulator::fault::{FaultConfig, FaultEvent};
use swarmcore::emulator::fleet::{
    EmulatedFleet, EmulatedFleetConfig, EmulatedTransport, EmulatedVehicleConfig,
};
use swarmcore::emulator::vehicle::VehicleSpec;
use swarmcore::frame::{NedFrame, Vec2, Vec3};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// The chaos runs share the wall clock and two cores: one at a time, so a
/// real-time garbage flood does not starve a sped-up radio run's scheduler
/// (which measures the machine, not the commander).
static ONE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// Speed-up of the shared clock. Link timeout 3 s of mission time is 0.6 s
/// of wall time at 5x: enough margin for a loaded 2-core CI machine.
const SPEEDUP: f64 = 5.0;
/// Mission-time limit of one run (the clean demo takes about 80 s).
const MAX_MISSION_S: f64 = 240.0;

fn say(line: &str) {
    let _ = writeln!(std::io::stderr(), "{line}");
}

/// Where the runs write their folders: a temporary one, removed after the
/// test, or a new folder under `CHAOS_KEEP` (to read the tlogs and state
/// files afterwards).
struct RunDir {
    _tmp: Option<tempfile::TempDir>,
    path: PathBuf,
}

impl RunDir {
    fn path(&self) -> &Path {
        &self.path
    }
}

fn run_dir() -> RunDir {
    let tmp = match std::env::var_os("CHAOS_KEEP") {
        Some(p) => {
            let _ = std::fs::create_dir_all(&p);
            let path = tempfile::Builder::new()
                .prefix("chaos")
                .tempdir_in(p)
                .expect("CHAOS_KEEP is writable")
                .keep();
            return RunDir { _tmp: None, path };
        }
        None => tempfile::tempdir().expect("tempdir"),
    };
    RunDir { path: tmp.path().to_path_buf(), _tmp: Some(tmp) }
}

fn demo_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/demo.toml")
}

/// How one chaos run is set up.
#[derive(Clone)]
struct Chaos {
    /// Seed of every vehicle's fault randomness (vehicle i gets seed*100+i).
    seed: u64,
    /// Steady faults on every link.
    faults: FaultConfig,
    /// Number of built-in vehicles.
    vehicles: usize,
    /// Override of the mission's group target (mission frame).
    target: Option<[f64; 2]>,
    /// Fly an empty world (no obstacles).
    empty_world: bool,
    /// Clock speed-up of this run.
    speedup: f64,
    /// Mission-time limit of this run, s.
    max_mission_s: f64,
}

impl Chaos {
    fn new(seed: u64) -> Self {
        Self {
            seed,
            faults: FaultConfig::default(),
            vehicles: 3,
            target: None,
            empty_world: false,
            speedup: SPEEDUP,
            max_mission_s: MAX_MISSION_S,
        }
    }
}

/// Starts the built-in fleet (with faults) and the commander against it,
/// on one sped-up clock. Same shape as `demo::launch`, which has no
/// per-link faults: a local adapter, as the coordination rules ask.
async fn launch(c: &Chaos, out: &Path, tracker: &TaskTracker) -> Running {
    let mut cfg = MissionConfig::load(&demo_config()).expect("configs/demo.toml loads");
    if let Some(t) = c.target {
        for g in &mut cfg.groups {
            g.target = Vec2::new(t[0], t[1]);
        }
    }
    if c.empty_world {
        cfg.world = Default::default();
    }
    let group = cfg.groups.first().map(|g| g.id).unwrap_or(0);
    let n = c.vehicles;
    cfg.vehicles = (0..n)
        .map(|i| VehicleConfig {
            sysid: (i + 1) as u8,
            endpoint: Endpoint::UdpOut(SocketAddr::from(([127, 0, 0, 1], 1))),
            group,
            late: false,
            autopilot: None,
        })
        .collect();
    cfg.mission.exit_when_done = false;
    let origin = cfg.mission.origin.map(|o| o.geodetic()).expect("demo.toml has [mission] origin");
    let frame = NedFrame::new(origin);
    let clock = ScaledClock::with_speedup(c.speedup);
    let fleet_cancel = CancellationToken::new();
    let fleet_cfg = EmulatedFleetConfig {
        vehicles: (0..n)
            .map(|i| {
                // A row of bases 5 m apart (as the demo), so each has its own EKF origin.
                let p = Vec2::new((i / 3) as f64 * -5.0, (i % 3) as f64 * 5.0);
                EmulatedVehicleConfig {
                    spec: VehicleSpec::new(
                        (i + 1) as u8,
                        Autopilot::ArduPilot,
                        frame.to_geodetic(Vec3::new(p.x, p.y, 0.0)),
                    ),
                    transport: EmulatedTransport::Listen { bind: SocketAddr::from(([127, 0, 0, 1], 0)) },
                    faults: c.faults.clone(),
                    seed: c.seed * 100 + i as u64,
                }
            })
            .collect(),
        clock,
    };
    let fleet = EmulatedFleet::spawn(fleet_cfg, fleet_cancel.clone()).await.expect("built-in fleet starts");
    for h in fleet.handles() {
        if let Some(v) = cfg.vehicles.iter_mut().find(|v| v.sysid == h.sysid) {
            v.endpoint = Endpoint::UdpOut(h.local_addr);
        }
    }
    let cancel = CancellationToken::new();
    let mut ro = RunOptions::new(out.to_path_buf());
    ro.clock = clock;
    ro.status_line = false;
    ro.plots = false;
    cfg.api.enabled = false;
    ro.api_bind = None;
    let commander = service::start(cfg.clone(), ro, cancel.clone(), tracker).await.expect("commander starts");
    Running { fleet, commander, cancel, fleet_cancel, config: cfg, clock }
}

/// What a run's watcher may do at each status update (inject a cut, crash
/// a vehicle, ...). Returns nothing; it keeps its own state.
type Hook<'a> = Box<dyn FnMut(&Status, &Running) + Send + 'a>;

/// Flies until the mission is done (plus a second), aborted, or out of
/// time; then shuts down the way SIGINT does and returns the report.
async fn fly(r: Running, tracker: TaskTracker, mut hook: Hook<'_>) -> DemoReport {
    fly_for(r, tracker, MAX_MISSION_S, hook.as_mut()).await
}

async fn fly_for(
    r: Running,
    tracker: TaskTracker,
    max_mission_s: f64,
    hook: &mut (dyn FnMut(&Status, &Running) + Send + '_),
) -> DemoReport {
    let mut status = r.commander.status.clone();
    let wall_limit = r.clock.to_wall(Duration::from_secs_f64(max_mission_s)) + Duration::from_secs(10);
    let deadline = tokio::time::Instant::now() + wall_limit;
    let mut done_at: Option<f64> = None;
    loop {
        let changed = tokio::time::timeout_at(deadline, status.changed()).await;
        if !matches!(changed, Ok(Ok(()))) {
            break;
        }
        let st = status.borrow_and_update().clone();
        hook(&st, &r);
        let t = st.mission.t_s;
        if st.mission.phase == "done" && done_at.is_none() {
            done_at = Some(t);
        }
        if st.mission.phase == "aborted" || t > max_mission_s || done_at.is_some_and(|d| t - d >= 1.0) {
            break;
        }
    }
    let completed = done_at.is_some();
    match demo::finish(r, None, completed, &tracker).await {
        Ok(rep) => rep,
        Err(e) => panic!("shutting the run down failed: {e}"),
    }
}

fn lost_events(rep: &DemoReport) -> Vec<(f64, Option<u32>)> {
    rep.run.events.iter().filter(|e| e.kind == MissionEventKind::Lost).map(|e| (e.t_s, e.uav)).collect()
}

/// The events that explain a failed run (not the routine ones).
fn notable(rep: &DemoReport) -> String {
    rep.run
        .events
        .iter()
        .filter(|e| {
            use MissionEventKind as K;
            !matches!(e.kind, K::Discovered | K::Command | K::Statustext | K::Fresh | K::Airborne)
        })
        .take(40)
        .map(|e| format!("[{:.1} {} {:?} {}]", e.t_s, e.kind, e.uav, e.detail))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Each separation breach: when, which pair, how close.
fn breach_notes(rep: &DemoReport) -> String {
    rep.run
        .events
        .iter()
        .filter(|e| e.kind == MissionEventKind::Breach)
        .map(|e| format!("[{:.1} s {}]", e.t_s, e.detail))
        .collect::<Vec<_>>()
        .join(" ")
}

fn arrived(rep: &DemoReport) -> Vec<(u32, bool)> {
    rep.run.summary.as_ref().map(|s| s.uavs.iter().map(|u| (u.id, u.arrived)).collect()).unwrap_or_default()
}

/// Each live UAV: (id, within the arrival radius + 1 m of its target at the
/// end, that final distance in metres).
fn within_hold_slack(rep: &DemoReport) -> Vec<(u32, bool, f64)> {
    const ARRIVAL_RADIUS_M: f64 = 6.0; // configs/demo.toml
    rep.run
        .summary
        .as_ref()
        .map(|s| {
            s.uavs
                .iter()
                .filter(|u| u.live)
                .map(|u| {
                    let d = u.final_distance_to_target_m.unwrap_or(f64::INFINITY);
                    (u.id, d <= ARRIVAL_RADIUS_M + 1.0, d)
                })
                .collect()
        })
        .unwrap_or_default()
}

fn min_sep(rep: &DemoReport) -> f64 {
    rep.run.summary.as_ref().and_then(|s| s.min_separation.as_ref()).map(|m| m.distance_m).unwrap_or(f64::NAN)
}

/// Under the lossy radio, no pair may come closer than this: the 3 m
/// minimum separation.
const LOSSY_FLOOR_M: f64 = 3.0;

/// 20% loss, 50 +- 30 ms delay, 5% duplicates, 5% reordered, on every link.
fn bad_radio() -> FaultConfig {
    // CHAOS_LOSS overrides the loss for exploring (the test asserts on 0.20).
    let loss = std::env::var("CHAOS_LOSS").ok().and_then(|s| s.parse().ok()).unwrap_or(0.20);
    FaultConfig {
        loss,
        delay_ms: 20.0,
        jitter_ms: 60.0,
        duplicate: 0.05,
        reorder: 0.05,
        reorder_ms: 80.0,
        ..FaultConfig::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lossy_delayed_duplicated_reordered_links_twenty_seeded_runs_all_complete() {
    let _one = ONE_AT_A_TIME.lock().await;
    const SEEDS: [u64; 20] = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20];
    let dir = run_dir();
    // Five runs at a time: each is light (3 vehicles), and waves keep the
    // whole test to about a minute and a half of wall time.
    let mut results = Vec::new();
    let width = std::env::var("CHAOS_PARALLEL").ok().and_then(|s| s.parse().ok()).unwrap_or(5usize).max(1);
    for wave in SEEDS.chunks(width) {
        let mut tasks = Vec::new();
        for &seed in wave {
            let out = dir.path().join(format!("seed{seed}"));
            tasks.push(tokio::spawn(async move {
                let tracker = TaskTracker::new();
                let mut c = Chaos::new(seed);
                c.faults = bad_radio();
                let r = launch(&c, &out, &tracker).await;
                let rep = fly(r, tracker, Box::new(|_, _| {})).await;
                (seed, rep)
            }));
        }
        for t in tasks {
            results.push(t.await.expect("run task"));
        }
    }
    let mut failures = Vec::new();
    for (seed, rep) in &results {
        let lost = lost_events(rep);
        let arr = arrived(rep);
        // Judged as the real-SITL tests judge: a vehicle told to hold as its
        // group arrives stops within its braking distance, so within the
        // arrival radius + 1 m of the target at the end (the fitted ArduCopter
        // overshoots a stopped target by about 2 m at 2.5 m/s).
        let near = within_hold_slack(rep);
        let all_arrived = !near.is_empty() && near.iter().all(|(_, ok, _)| *ok);
        let breaches = rep.run.status.mission.separation_breaches;
        let t = rep.run.summary.as_ref().and_then(|s| s.time_to_arrive_s);
        say(&format!(
            "chaos radio seed {seed}: completed {} arrived {all_arrived} time_to_arrive_s {} false_losses {} breaches {breaches} min_sep_m {:.2}",
            rep.completed,
            t.map(|t| format!("{t:.1}")).unwrap_or("-".into()),
            lost.len(),
            min_sep(rep)
        ));
        // Until the pair brake allowed for a neighbour's last command, this
        // link let a pair dip under 3 m in about one run of twenty (2.83 m).
        let sep_ok = min_sep(rep) >= LOSSY_FLOOR_M;
        if !(rep.completed && all_arrived && lost.is_empty() && sep_ok) {
            failures.push(format!(
                "seed {seed}: completed {} arrived {arr:?} final distance to target {near:?} lost {lost:?} breaches {breaches}; phase {} at {:.1} s; events: {}",
                rep.completed,
                rep.run.status.mission.phase,
                rep.run.status.mission.t_s,
                notable(rep)
            ));
        }
    }
    assert!(failures.is_empty(), "chaos runs failed:\n{}", failures.join("\n"));
}

/// Cuts sysid 3's link for `cut_s` once the swarm is a third of the way.
fn cut_hook<'a>(cut_s: f64, at: &'a std::sync::Mutex<Option<(f64, f64)>>) -> Hook<'a> {
    let mut d0: Option<f64> = None;
    Box::new(move |st: &Status, r: &Running| {
        let Some(h) = r.fleet.handles().iter().find(|h| h.sysid == 3) else { return };
        let t = st.mission.t_s;
        let mut g = at.lock().unwrap_or_else(|e| e.into_inner());
        match *g {
            None if st.mission.phase == "flying" => {
                if let Some(d) = demo::mean_distance(st) {
                    let d0 = *d0.get_or_insert(d);
                    if d < d0 * 2.0 / 3.0 {
                        h.set_link_cut(true);
                        *g = Some((t, t + cut_s));
                    }
                }
            }
            Some((_, until)) if t >= until => {
                h.set_link_cut(false);
                *g = Some((f64::NAN, f64::INFINITY)); // restored
            }
            _ => {}
        }
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_two_second_cut_is_no_failure_a_ten_second_cut_is_and_the_return_is_handled_as_configured() {
    let _one = ONE_AT_A_TIME.lock().await;
    let dir = run_dir();
    let short = std::sync::Mutex::new(None);
    let long = std::sync::Mutex::new(None);
    let (rep_short, rep_long) = {
        let t1 = TaskTracker::new();
        let t2 = TaskTracker::new();
        let r1 = launch(&Chaos::new(21), &dir.path().join("cut2"), &t1).await;
        let r2 = launch(&Chaos::new(22), &dir.path().join("cut10"), &t2).await;
        tokio::join!(fly(r1, t1, cut_hook(2.0, &short)), fly(r2, t2, cut_hook(10.0, &long)))
    };
    let cut_short = short.lock().map(|g| *g).unwrap_or(None);
    assert!(cut_short.is_some(), "the 2 s cut never happened");
    let lost = lost_events(&rep_short);
    say(&format!(
        "chaos cut 2 s seed 21: completed {} false_losses {} arrived {:?} breaches {} {}",
        rep_short.completed,
        lost.len(),
        arrived(&rep_short),
        rep_short.run.status.mission.separation_breaches,
        breach_notes(&rep_short)
    ));
    assert!(lost.is_empty(), "a 2 s cut (timeout 3 s) was declared a failure: {lost:?}");
    assert!(
        rep_short.completed,
        "mission with a 2 s cut did not complete: {:?}",
        rep_short.run.status.mission
    );
    assert!(arrived(&rep_short).iter().all(|(_, a)| *a), "not all arrived: {:?}", arrived(&rep_short));

    // The 10 s cut: declared lost within the timeout (+ one check), the two
    // others regroup and arrive; on its return the vehicle is "recovered" and,
    // as configs/demo.toml says (rejoin = "operator"), does not rejoin on its own.
    let lost = lost_events(&rep_long);
    let recovered: Vec<_> =
        rep_long.run.events.iter().filter(|e| e.kind == MissionEventKind::Recovered).collect();
    let final3 = rep_long.run.status.vehicles.iter().find(|v| v.sysid == 3).cloned();
    say(&format!(
        "chaos cut 10 s seed 22: completed {} lost {:?} recovered {} arrived {:?} breaches {} uav3 {:?} {}",
        rep_long.completed,
        lost,
        recovered.len(),
        arrived(&rep_long),
        rep_long.run.status.mission.separation_breaches,
        final3.as_ref().map(|v| (&v.state, v.group)),
        breach_notes(&rep_long)
    ));
    assert_eq!(
        lost.iter().filter(|(_, u)| *u == Some(3)).count(),
        1,
        "UAV 3 must be declared lost once: {lost:?}"
    );
    assert!(lost.iter().all(|(_, u)| *u == Some(3)), "another vehicle was declared lost: {lost:?}");
    assert!(!recovered.is_empty(), "UAV 3's return was not reported");
    assert!(
        rep_long.completed,
        "mission with a 10 s cut did not complete: {:?}",
        rep_long.run.status.mission
    );
    for (id, a) in arrived(&rep_long) {
        if id != 3 {
            assert!(a, "UAV {id} did not arrive after the regroup");
        }
    }
    let v3 = final3.expect("UAV 3 in the status");
    assert!(v3.group.is_none(), "UAV 3 rejoined a group on its own although rejoin = \"operator\"");
    // Separation breaches are printed above and tabulated in RELIABILITY.md;
    // the separation requirement is the radio test's.
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_flood_into_every_port_mission_completes_and_counters_show_drops() {
    let _one = ONE_AT_A_TIME.lock().await;
    // 10 000 garbage datagrams per second from every vehicle's side to the
    // commander (the sitl fault), and the same rate into every vehicle's
    // port from outside, once the swarm is flying. This one runs in real
    // time (speed-up 1): sped up, the wall rate would be N times the field's,
    // which measures the machine, not the commander. A short, obstacle-free
    // mission keeps it to about half a minute.
    const RATE_HZ: f64 = 10_000.0;
    const FLOOD_FROM_S: f64 = 18.0;
    /// Ten seconds of flood, as the link issue's own test (10 s at 10 000/s).
    const FLOOD_S: f64 = 10.0;
    let dir = run_dir();
    let tracker = TaskTracker::new();
    let mut c = Chaos::new(31);
    c.target = Some([30.0, 30.0]);
    c.empty_world = true;
    c.speedup = 1.0;
    c.max_mission_s = 90.0;
    c.faults.events.push(FaultEvent::Garbage {
        at_s: FLOOD_FROM_S,
        until_s: Some(FLOOD_FROM_S + FLOOD_S),
        rate_hz: RATE_HZ,
    });
    let r = launch(&c, &dir.path().join("garbage"), &tracker).await;
    let clock = r.clock;
    // CHAOS_FLOOD_VEHICLES=0 floods only the commander's side (for isolating a failure).
    let flood_vehicles = std::env::var("CHAOS_FLOOD_VEHICLES").map(|v| v != "0").unwrap_or(true);
    let targets: Vec<SocketAddr> =
        if flood_vehicles { r.fleet.handles().iter().map(|h| h.local_addr).collect() } else { Vec::new() };
    // The outside flooder: its own socket, loopback only, bounded by a stop flag and a time limit.
    let stop = CancellationToken::new();
    let flood = {
        let stop = stop.clone();
        tokio::spawn(async move {
            let sock = tokio::net::UdpSocket::bind("127.0.0.1:0").await.expect("bind flooder");
            let mut sent: u64 = 0;
            let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
            let period = clock.to_wall(Duration::from_millis(10));
            let per_tick = (RATE_HZ / 100.0) as usize;
            clock.sleep(Duration::from_secs_f64(FLOOD_FROM_S)).await;
            let limit = tokio::time::Instant::now() + clock.to_wall(Duration::from_secs_f64(FLOOD_S));
            let mut buf = [0u8; 64];
            while !stop.is_cancelled() && tokio::time::Instant::now() < limit {
                for _ in 0..per_tick {
                    for t in &targets {
                        x ^= x << 13;
                        x ^= x >> 7;
                        x ^= x << 17;
                        let len = 8 + (x % 56) as usize;
                        for (i, b) in buf.iter_mut().enumerate().take(len) {
                            *b = (x >> ((i % 8) * 8)) as u8;
                        }
                        if x % 3 == 0 {
                            buf[0] = 0xFD; // looks like MAVLink 2: the parser must look further
                        }
                        if sock.send_to(&buf[..len], t).await.is_ok() {
                            sent += 1;
                        }
                    }
                }
                tokio::time::sleep(period).await;
            }
            sent
        })
    };
    // The vehicles' own counters, read while they fly: garbage they sent the
    // commander (sitl fault) and garbage they dropped from the flooder.
    let counters = std::sync::Mutex::new(Vec::<(u8, u64, u64)>::new());
    let hook: Hook<'_> = Box::new(|_st: &Status, r: &Running| {
        let snap: Vec<(u8, u64, u64)> = r
            .fleet
            .handles()
            .iter()
            .map(|h| {
                let s = h.state();
                (h.sysid, s.faults_out.garbage, s.counters.bad_in)
            })
            .collect();
        if let Ok(mut g) = counters.lock() {
            *g = snap;
        }
    });
    let max_s = c.max_mission_s;
    let mut hook = hook;
    let rep = fly_for(r, tracker.clone(), max_s, hook.as_mut()).await;
    stop.cancel();
    let sent_in = flood.await.unwrap_or(0);
    let counters = counters.lock().map(|g| g.clone()).unwrap_or_default();
    let garbage_out: u64 = counters.iter().map(|c| c.1).sum();
    let dropped_in: u64 = counters.iter().map(|c| c.2).sum();
    say(&format!(
        "chaos garbage counters (sysid, garbage sent to commander, junk dropped by vehicle): {counters:?}"
    ));
    assert!(garbage_out > 10_000, "the vehicles sent the commander only {garbage_out} garbage datagrams");
    // The commander's own counters (GET /v1/status `link`) show what it dropped.
    let link = rep.run.status.link;
    say(&format!("chaos garbage commander link counters: {link:?}"));
    assert!(
        link.unparseable + link.bad_crc > 10_000,
        "the commander counted only {} unparseable + {} bad CRC of {garbage_out} garbage datagrams",
        link.unparseable,
        link.bad_crc
    );
    assert!(
        !flood_vehicles || dropped_in > 10_000,
        "the vehicles counted only {dropped_in} dropped junk datagrams of {sent_in} sent"
    );
    let lost = lost_events(&rep);
    say(&format!(
        "chaos garbage seed 31: completed {} arrived {:?} false_losses {} garbage_into_vehicles {} breaches {} {}",
        rep.completed,
        arrived(&rep),
        lost.len(),
        sent_in,
        rep.run.status.mission.separation_breaches,
        breach_notes(&rep)
    ));
    assert!(!flood_vehicles || sent_in > 10_000, "the flood did not run ({sent_in} datagrams)");
    assert!(rep.completed, "mission under a garbage flood did not complete: {:?}", rep.run.status.mission);
    assert!(arrived(&rep).iter().all(|(_, a)| *a), "not all arrived: {:?}", arrived(&rep));
    assert!(lost.is_empty(), "a vehicle was declared lost under the flood: {lost:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_vehicle_crashing_in_a_concave_trap_during_a_fill_the_rest_escape_and_arrive() {
    let _one = ONE_AT_A_TIME.lock().await;
    let dir = run_dir();
    let tracker = TaskTracker::new();
    let mut o = demo::DemoOptions::new(dir.path().to_path_buf());
    o.scenario = Some(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper/concave-group.toml"));
    o.fault = demo::DemoFault::None;
    o.speedup = 10.0;
    o.status_line = false;
    o.api = None;
    let r = demo::launch(&o, &tracker).await.expect("concave demo starts");
    let crashed = std::sync::Mutex::new(None::<f64>);
    let mut hook = |st: &Status, r: &Running| {
        let mut g = crashed.lock().unwrap_or_else(|e| e.into_inner());
        // A fill is in progress: a virtual obstacle is placed and the group
        // backtracks. Crash one member (its process gone: it stops answering).
        if g.is_none() && !st.virtual_obstacles.is_empty() {
            if let Some(h) = r.fleet.handles().iter().find(|h| h.sysid == 3) {
                h.crash();
                *g = Some(st.mission.t_s);
            }
        }
    };
    let rep = fly_for(r, tracker, 600.0, &mut hook).await;
    let crashed_at = crashed.lock().map(|g| *g).unwrap_or(None);
    say(&format!(
        "chaos crash in concave trap: crashed_at {crashed_at:?} completed {} arrived {:?} breaches {} {}",
        rep.completed,
        arrived(&rep),
        rep.run.status.mission.separation_breaches,
        breach_notes(&rep)
    ));
    assert!(crashed_at.is_some(), "no fill was ever in progress, so nothing crashed: {}", notable(&rep));
    for (id, a) in arrived(&rep) {
        if id != 3 {
            assert!(a, "UAV {id} did not escape the trap and arrive after UAV 3 crashed: {}", notable(&rep));
        }
    }
    assert_run_folder_shows_the_fills(dir.path(), &rep);
}

/// A live run's folder records what the swarm did, as an offline run's
/// does: `summary.json` counts every fill the controller placed (the
/// status's virtual obstacles) and the stalls that led to them,
/// `events.jsonl` lists them, and `trajectories.svg` draws them.
fn assert_run_folder_shows_the_fills(dir: &Path, rep: &DemoReport) {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    let s: swarmcore::report::Summary = serde_json::from_str(&text).expect("summary.json parses");
    let placed = rep.run.status.virtual_obstacles.len();
    assert!(placed > 0, "the controller placed no fill");
    assert_eq!(s.fills_placed as usize, placed, "summary.json fills vs the controller's");
    assert!(s.stalls > 0, "summary.json counts no stall before {placed} fills");
    let events = std::fs::read_to_string(dir.join("events.jsonl")).expect("events.jsonl");
    let fill_lines = events.lines().filter(|l| l.contains(r#""kind":"fill_placed""#)).count();
    assert_eq!(fill_lines, placed, "fill_placed lines in events.jsonl");
    let svg = std::fs::read_to_string(dir.join("trajectories.svg")).expect("trajectories.svg");
    assert!(svg.contains(swarmcore::report::FILL_LABEL), "trajectories.svg does not draw the fills");
    say(&format!(
        "chaos crash in concave trap: summary fills {} stalls {}, {placed} placed by the controller",
        s.fills_placed, s.stalls
    ));
}
