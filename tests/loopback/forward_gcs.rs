//! `[[forward]]`: a ground station beside swarmcore. A pymavlink script
//! (sitl/harness/forward_gcs.py, run with the harness's venv) stands in for
//! QGroundControl on a forward endpoint of a commander flying a built-in
//! fleet of 3: it must see every vehicle, and a mode change it sends must
//! preempt that vehicle only. A forward endpoint nobody listens on must not
//! slow the control loop.

use crate::common;

use common::python::{bootstrap_venv, manifest_dir, say};
use std::net::SocketAddr;
use std::process::Stdio;
use std::sync::atomic::{AtomicU16, Ordering};
use std::time::Duration;
use swarmcore::api::status::Status;
use swarmcore::commander::config::{Endpoint, MissionConfig};
use swarmcore::demo::{self, DemoFault, DemoOptions, Running};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader, Lines};
use tokio::process::{Child, ChildStdin, ChildStdout, Command};
use tokio_util::task::TaskTracker;

const SPEEDUP: f64 = 5.0;
const AP_GUIDED: u32 = 4;
const AP_LOITER: u32 = 5;

/// A loopback UDP port free a moment ago.
fn free_port() -> u16 {
    let s = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
    s.local_addr().expect("addr").port()
}

fn loopback(port: u16) -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], port))
}

// Each test's forward port, read by its `tweak` (a plain fn: it cannot capture).
static UDPOUT_PORT: AtomicU16 = AtomicU16::new(0);
static UDPIN_PORT: AtomicU16 = AtomicU16::new(0);
static DEAD_PORT: AtomicU16 = AtomicU16::new(0);

fn forward_udpout(cfg: &mut MissionConfig) {
    cfg.forwards = vec![Endpoint::UdpOut(loopback(UDPOUT_PORT.load(Ordering::SeqCst)))];
}

fn forward_udpin(cfg: &mut MissionConfig) {
    cfg.forwards = vec![Endpoint::UdpIn(loopback(UDPIN_PORT.load(Ordering::SeqCst)))];
}

fn forward_dead(cfg: &mut MissionConfig) {
    cfg.forwards = vec![Endpoint::UdpOut(loopback(DEAD_PORT.load(Ordering::SeqCst)))];
}

fn options(dir: &std::path::Path, tweak: fn(&mut MissionConfig)) -> DemoOptions {
    let mut o = DemoOptions::new(dir.to_path_buf());
    o.speedup = SPEEDUP;
    o.status_line = false;
    o.fault = DemoFault::None;
    o.plots = false;
    o.max_mission_s = 200.0;
    o.api = Some(([127, 0, 0, 1], 0).into());
    o.tweak = Some(tweak);
    o
}

/// Waits (bounded) until `pred` holds for the status; returns it.
async fn wait_status(r: &Running, wall_s: u64, what: &str, pred: impl Fn(&Status) -> bool) -> Status {
    let mut rx = r.commander.status.clone();
    let fut = async {
        loop {
            {
                let s = rx.borrow_and_update();
                if pred(&s) {
                    return s.clone();
                }
            }
            if rx.changed().await.is_err() {
                panic!("commander stopped while waiting for: {what}");
            }
        }
    };
    match tokio::time::timeout(Duration::from_secs(wall_s), fut).await {
        Ok(s) => s,
        Err(_) => panic!("not within {wall_s} s: {what}; last status: {:?}", *rx.borrow()),
    }
}

/// The pymavlink GCS, its stdin and its stdout lines.
struct Gcs {
    child: Child,
    stdin: ChildStdin,
    lines: Lines<BufReader<ChildStdout>>,
    said: Vec<String>,
}

impl Gcs {
    /// Starts the script (None, said why, when the harness is skipped).
    fn start(connect: &str) -> Option<Self> {
        if std::env::var("SWARMCORE_SKIP_HARNESS").ok().as_deref() == Some("1") {
            say("SKIPPED: forward_gcs needs the pymavlink venv; SWARMCORE_SKIP_HARNESS=1");
            return None;
        }
        let harness = manifest_dir().join("sitl").join("harness");
        let python = match bootstrap_venv(&harness.join("requirements.txt")) {
            Ok(p) => p,
            Err(why) => panic!("the pymavlink venv could not be set up: {why}"),
        };
        let mut child = Command::new(python)
            .arg(harness.join("forward_gcs.py"))
            .args(["--connect", connect, "--sysids", "1,2,3", "--seen-s", "60", "--max-s", "240"])
            .env("PYTHONDONTWRITEBYTECODE", "1")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .kill_on_drop(true)
            .spawn()
            .expect("start forward_gcs.py");
        let stdin = child.stdin.take().expect("stdin");
        let lines = BufReader::new(child.stdout.take().expect("stdout")).lines();
        Some(Self { child, stdin, lines, said: Vec::new() })
    }

    /// The next line starting with `prefix` (bounded); panics with all it
    /// said on a timeout, an exit or another verdict.
    async fn expect(&mut self, prefix: &str, wall_s: u64) -> String {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(wall_s);
        loop {
            match tokio::time::timeout_at(deadline, self.lines.next_line()).await {
                Ok(Ok(Some(l))) => {
                    self.said.push(l.clone());
                    if l.starts_with(prefix) {
                        return l;
                    }
                    if l.starts_with("timeout") || l.starts_with("mode_timeout") {
                        panic!("the GCS said `{l}` while waiting for `{prefix}`: {:?}", self.said);
                    }
                }
                Ok(_) => panic!("the GCS exited while waiting for `{prefix}`: {:?}", self.said),
                Err(_) => panic!("no `{prefix}` from the GCS within {wall_s} s: {:?}", self.said),
            }
        }
    }

    async fn send(&mut self, line: &str) {
        self.stdin.write_all(format!("{line}\n").as_bytes()).await.expect("write to the GCS");
        self.stdin.flush().await.expect("flush");
    }

    /// Asks it to stop; returns its JSON summary.
    async fn quit(mut self) -> serde_json::Value {
        self.send("quit").await;
        let line = self.expect("{", 20).await;
        let _ = tokio::time::timeout(Duration::from_secs(10), self.child.wait()).await;
        serde_json::from_str(&line).expect("the GCS's summary is JSON")
    }
}

fn state_of(s: &Status, sysid: u8) -> String {
    s.vehicles.iter().find(|v| v.sysid == sysid).map(|v| v.state.clone()).unwrap_or_default()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gcs_on_a_udpout_forward_sees_every_vehicle_and_its_mode_change_preempts_that_vehicle_only() {
    let port = free_port();
    UDPOUT_PORT.store(port, Ordering::SeqCst);
    let Some(mut gcs) = Gcs::start(&format!("udpin:127.0.0.1:{port}")) else { return };
    let dir = tempfile::tempdir().unwrap();
    let tracker = TaskTracker::new();
    let r = demo::launch(&options(dir.path(), forward_udpout), &tracker).await.expect("launch");
    gcs.expect("seen 1,2,3", 90).await;
    let st = wait_status(&r, 90, "all three flying in the swarm", |s| {
        s.mission.phase == "flying" && s.mission.t_s > 25.0 && (1..=3).all(|id| state_of(s, id) == "in_swarm")
    })
    .await;
    assert_eq!(st.vehicles.len(), 3, "the GCS's HEARTBEAT made a vehicle: {:?}", st.vehicles);
    let taken = 2u8;
    gcs.send(&format!("mode {taken} {AP_LOITER}")).await;
    let seen = gcs.expect(&format!("mode_seen {taken} {AP_LOITER}"), 40).await;
    // The vehicle's COMMAND_ACK came back through the forward: ACCEPTED (0).
    assert!(seen.ends_with(" 0"), "the GCS got no ACCEPTED ack: `{seen}`");
    let st = wait_status(&r, 30, "the taken vehicle preempted", |s| state_of(s, taken) == "preempted").await;
    for id in [1u8, 3] {
        assert_eq!(state_of(&st, id), "in_swarm", "UAV {id} left the swarm too: {:?}", st.vehicles);
    }
    let group = st.groups.iter().find(|g| g.members.contains(&1)).expect("the group");
    assert_eq!(group.members, vec![1, 3], "the taken vehicle is still in the group");
    // A few seconds later the others still fly for us and the taken one
    // was never switched back.
    let t = st.mission.t_s;
    let st = wait_status(&r, 30, "5 s of mission time on", |s| s.mission.t_s > t + 5.0).await;
    for id in [1u8, 3] {
        assert!(["in_swarm", "holding"].contains(&state_of(&st, id).as_str()), "UAV {id}: {:?}", st.vehicles);
    }
    for h in r.fleet.handles() {
        let want = if h.sysid == taken { AP_LOITER } else { AP_GUIDED };
        assert_eq!(h.state().custom_mode, want, "UAV {} flies in the wrong mode", h.sysid);
    }
    let fw = st.forwards.first().expect("the forward's counters in the status");
    assert_eq!(fw.endpoint, format!("udpout:127.0.0.1:{port}"));
    assert_eq!(fw.peer.as_deref(), Some(format!("127.0.0.1:{port}").as_str()));
    assert!(fw.frames_out > 100 && fw.frames_in > 5, "{fw:?}");
    assert!(fw.last_in_age_s.is_some_and(|a| a < 5.0), "{fw:?}");
    let summary = gcs.quit().await;
    say(&format!("forward_gcs: udpout {fw:?}"));
    for id in ["1", "2", "3"] {
        assert!(summary["heartbeats"][id].as_u64().unwrap_or(0) > 0, "no heartbeat of {id}: {summary}");
        assert!(summary["positions"][id].as_u64().unwrap_or(0) > 0, "no position of {id}: {summary}");
    }
    // Only the vehicles' frames are forwarded (not our own heartbeats).
    let senders: Vec<&String> = summary["frames"].as_object().expect("frames").keys().collect();
    assert_eq!(senders, ["1", "2", "3"], "{summary}");
    let rep = demo::finish(r, None, false, &tracker).await.expect("finish");
    assert!(rep.run.shutdown.iter().all(|(id, ..)| *id != taken), "shutdown commanded the GCS's vehicle");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gcs_on_a_udpin_forward_is_learned_from_its_first_datagram_and_sees_every_vehicle() {
    let port = free_port();
    UDPIN_PORT.store(port, Ordering::SeqCst);
    let dir = tempfile::tempdir().unwrap();
    let tracker = TaskTracker::new();
    let r = demo::launch(&options(dir.path(), forward_udpin), &tracker).await.expect("launch");
    // Vehicle frames before any GCS spoke have nowhere to go: counted.
    let st = wait_status(&r, 30, "frames dropped before a GCS", |s| {
        s.forwards.first().is_some_and(|f| f.dropped > 0 && f.peer.is_none())
    })
    .await;
    assert_eq!(st.forwards[0].frames_out, 0, "{:?}", st.forwards);
    let Some(mut gcs) = Gcs::start(&format!("udpout:127.0.0.1:{port}")) else {
        let _ = demo::finish(r, None, false, &tracker).await;
        return;
    };
    gcs.expect("seen 1,2,3", 90).await;
    let st = wait_status(&r, 10, "the GCS learned", |s| {
        s.forwards.first().is_some_and(|f| f.peer.is_some() && f.frames_in > 0 && f.frames_out > 0)
    })
    .await;
    assert_eq!(st.vehicles.len(), 3, "{:?}", st.vehicles);
    let summary = gcs.quit().await;
    for id in ["1", "2", "3"] {
        assert!(summary["heartbeats"][id].as_u64().unwrap_or(0) > 0, "no heartbeat of {id}: {summary}");
    }
    say(&format!("forward_gcs: udpin {:?}", st.forwards[0]));
    let _ = demo::finish(r, None, false, &tracker).await.expect("finish");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_forward_endpoint_nobody_listens_on_never_slows_the_control_loop() {
    // A closed port: every datagram there draws ICMP port unreachable.
    let port = free_port();
    DEAD_PORT.store(port, Ordering::SeqCst);
    let dir = tempfile::tempdir().unwrap();
    let tracker = TaskTracker::new();
    let r = demo::launch(&options(dir.path(), forward_dead), &tracker).await.expect("launch");
    let first = wait_status(&r, 60, "flying with errors counted", |s| {
        s.mission.phase == "flying" && s.forwards.first().is_some_and(|f| f.errors > 0)
    })
    .await;
    let t0 = first.mission.t_s;
    let st = wait_status(&r, 60, "20 s of mission time on", |s| s.mission.t_s > t0 + 20.0).await;
    let (a, b) = (&first.forwards[0], &st.forwards[0]);
    assert!(b.errors > a.errors, "errors stopped growing: {a:?} then {b:?}");
    assert!(b.peer.is_some() && b.frames_in == 0, "{b:?}");
    // The loop ran its ticks: at least 80 % of rate x mission time over the
    // 20 s (the skip policy drops only overrun ticks; every tick counts).
    let ticks = st.mission.ticks - first.mission.ticks;
    let want = 0.8 * st.mission.rate_hz * (st.mission.t_s - t0);
    say(&format!(
        "forward_gcs: dead forward: {ticks} ticks in {:.1} s of mission time (>= {want:.0} needed), overruns {}, {b:?}",
        st.mission.t_s - t0,
        st.mission.overruns
    ));
    assert!(ticks as f64 >= want, "{ticks} ticks, {want:.0} wanted");
    assert!((1..=3).all(|id| state_of(&st, id) == "in_swarm"), "{:?}", st.vehicles);
    let _ = demo::finish(r, None, false, &tracker).await.expect("finish");
}
