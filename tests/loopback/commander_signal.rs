//! SIGINT on the real binary: the first puts every vehicle in its hold mode
//! (confirmed) and flushes the logs before exiting; a second exits at once.

use crate::common;

use common::process::Line;
use std::io::Read;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

fn spawn_demo(out: &std::path::Path, speedup: &str) -> (std::process::Child, mpsc::Receiver<Line>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_swarmcore"))
        .args(["demo", "--speedup", speedup, "--no-fault", "--no-status", "--api", "127.0.0.1:0", "--out"])
        .arg(out)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("swarmcore binary");
    let rx = common::process::lines_of(child.stderr.take().expect("stderr"));
    (child, rx)
}

fn wait_line(rx: &mpsc::Receiver<Line>, needle: &str, limit: Duration) {
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        if let Ok(l) = rx.recv_timeout(Duration::from_millis(200)) {
            if l.text.contains(needle) {
                return;
            }
        }
    }
    panic!("no log line with {needle:?} within {limit:?}");
}

fn sigint(child: &std::process::Child) {
    let ok = Command::new("kill").args(["-INT", &child.id().to_string()]).status().expect("kill").success();
    assert!(ok, "kill -INT failed");
}

fn wait_exit(child: &mut std::process::Child, limit: Duration) -> std::process::ExitStatus {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(s) = child.try_wait().expect("wait") {
            return s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("swarmcore did not exit within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn sigint_mid_flight_holds_every_vehicle_then_exits() {
    let dir = tempfile::tempdir().unwrap();
    let (mut child, rx) = spawn_demo(dir.path(), "5");
    wait_line(&rx, "group 0 formed", Duration::from_secs(60));
    std::thread::sleep(Duration::from_secs(2));
    sigint(&child);
    wait_exit(&mut child, Duration::from_secs(60));
    let mut out = String::new();
    child.stdout.take().expect("stdout").read_to_string(&mut out).expect("read stdout");
    assert_eq!(out.matches("hold mode confirmed").count(), 3, "{out}");
    assert!(
        out.contains("final vehicle modes: #1 LOITER armed, #2 LOITER armed, #3 LOITER armed"),
        "every vehicle should hover in LOITER:\n{out}"
    );
    let tlog = std::fs::metadata(dir.path().join("mission.tlog")).expect("tlog").len();
    assert!(tlog > 1000, "tlog not flushed: {tlog} bytes");
    let events = std::fs::read_to_string(dir.path().join("events.jsonl")).expect("events.jsonl");
    assert_eq!(events.matches(r#""name":"hold_confirmed""#).count(), 3, "{events}");
}

#[test]
fn second_sigint_exits_at_once() {
    let dir = tempfile::tempdir().unwrap();
    // Real time, so the orderly shutdown (waiting for hold-mode
    // confirmations of vehicles taking off) is still running at the second.
    let (mut child, rx) = spawn_demo(dir.path(), "1");
    wait_line(&rx, "arming, takeoff", Duration::from_secs(30));
    sigint(&child);
    std::thread::sleep(Duration::from_millis(100));
    sigint(&child);
    let status = wait_exit(&mut child, Duration::from_secs(10));
    // 130 is only the immediate exit; the orderly path exits 0 or 1.
    assert_eq!(status.code(), Some(130), "second signal should exit at once with 130");
}
