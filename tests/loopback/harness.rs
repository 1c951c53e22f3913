//! The pymavlink harness (sitl/harness/), run from the Rust test suite.
//!
//! Why: swarmcore's own autopilots share its authors' assumptions; the
//! harness holds the release binary to MAVLink as pymavlink speaks it. This
//! test bootstraps a virtualenv under `target/harness-venv` with the pinned
//! requirements (once; reused while `sitl/harness/requirements.txt` keeps its
//! hash), then runs pytest on each file of `sitl/harness/tests` against the binary
//! cargo built for this test, one Rust test a file so the suite's two
//! threads share the files. If Python, the install or any pytest test fails, this
//! test fails and says why. `SWARMCORE_SKIP_HARNESS=1` skips it, and says so
//! on stderr (uncaptured, so it shows in a passing run too).

use crate::common;

use common::python::{bootstrap_venv, manifest_dir, run_bounded, say, tail, PYTEST_TIMEOUT};
use std::process::Command;

/// The pytest files of `sitl/harness/tests`, each run by the test of its name.
const FILES: [&str; 6] = [
    "test_fake_fleet.py",
    "test_faults.py",
    "test_field_script.py",
    "test_signing.py",
    "test_takeoff.py",
    "test_wire.py",
];

#[test]
fn every_pytest_file_of_the_harness_is_run_by_a_test_here() {
    let dir = manifest_dir().join("sitl/harness/tests");
    let mut found: Vec<String> = std::fs::read_dir(&dir)
        .expect("sitl/harness/tests")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("test_") && n.ends_with(".py"))
        .collect();
    found.sort();
    assert_eq!(
        found,
        FILES,
        "a pytest file of {} is not in FILES (or FILES names one that is gone)",
        dir.display()
    );
}

#[test]
fn fake_fleet() {
    pytest_file("test_fake_fleet.py");
}

#[test]
fn faults() {
    pytest_file("test_faults.py");
}

#[test]
fn field_script() {
    pytest_file("test_field_script.py");
}

#[test]
fn signing() {
    pytest_file("test_signing.py");
}

#[test]
fn takeoff() {
    pytest_file("test_takeoff.py");
}

#[test]
fn wire() {
    pytest_file("test_wire.py");
}

/// Runs pytest on `sitl/harness/tests/{file}` against the release binary;
/// fails with pytest's tail if Python, the install or a test fails.
fn pytest_file(file: &str) {
    if std::env::var("SWARMCORE_SKIP_HARNESS").ok().as_deref() == Some("1") {
        say(&format!("SKIPPED: pymavlink harness {file} skipped because SWARMCORE_SKIP_HARNESS=1"));
        return;
    }
    let harness = manifest_dir().join("sitl").join("harness");
    let python = match bootstrap_venv(&harness.join("requirements.txt")) {
        Ok(p) => p,
        Err(why) => panic!("pymavlink harness could not be set up: {why}"),
    };
    let bin = env!("CARGO_BIN_EXE_swarmcore");
    let mut cmd = Command::new(&python);
    cmd.current_dir(&harness)
        .args(["-m", "pytest", "-q", "-p", "no:cacheprovider", &format!("tests/{file}")])
        .env("SWARMCORE_BIN", bin)
        .env("PYTHONDONTWRITEBYTECODE", "1");
    if let Ok(k) = std::env::var("SWARMCORE_HARNESS_K") {
        cmd.args(["-k", &k]);
    }
    let r = match run_bounded(cmd, PYTEST_TIMEOUT) {
        Ok(r) => r,
        Err(why) => panic!("pytest could not be run: {why}"),
    };
    let summary = r
        .output
        .lines()
        .rev()
        .find(|l| {
            l.contains(" passed")
                || l.contains(" failed")
                || l.contains(" error")
                || l.contains(" deselected")
        })
        .unwrap_or("(no pytest summary line)")
        .to_string();
    say(&format!("harness: pytest on sitl/harness/tests/{file}: {summary}"));
    // Exit 5: -k (SWARMCORE_HARNESS_K) matched nothing in this file.
    let nothing_selected = r.code == Some(5) && std::env::var("SWARMCORE_HARNESS_K").is_ok();
    if !r.ok && !nothing_selected {
        panic!(
            "pymavlink harness {file} failed (pytest exit {:?}, timed out: {}) against {bin}:\n{}",
            r.code,
            r.timed_out,
            tail(&r.output, 200)
        );
    }
}
