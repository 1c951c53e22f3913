//! The pymavlink harness (sitl/harness/), run from the Rust test suite.
//!
//! Why: swarmcore's own autopilots share its authors' assumptions; the
//! harness holds the release binary to MAVLink as pymavlink speaks it. This
//! test bootstraps a virtualenv under `target/harness-venv` with the pinned
//! requirements (once; reused while `sitl/harness/requirements.txt` keeps its
//! hash), then runs pytest on `sitl/harness/tests` against the binary cargo
//! built for this test. If Python, the install or any pytest test fails, this
//! test fails and says why. `SWARMCORE_SKIP_HARNESS=1` skips it, and says so
//! on stderr (uncaptured, so it shows in a passing run too).

mod common;

use common::python::{bootstrap_venv, manifest_dir, run_bounded, say, tail, PYTEST_TIMEOUT};
use std::process::Command;

#[test]
fn pymavlink_harness_passes_against_the_release_binary() {
    if std::env::var("SWARMCORE_SKIP_HARNESS").ok().as_deref() == Some("1") {
        say("SKIPPED: pymavlink harness (sitl/harness) skipped because SWARMCORE_SKIP_HARNESS=1");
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
        .args(["-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"])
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
        .find(|l| l.contains(" passed") || l.contains(" failed") || l.contains(" error"))
        .unwrap_or("(no pytest summary line)")
        .to_string();
    say(&format!("harness: pytest on sitl/harness/tests: {summary}"));
    if !r.ok {
        panic!(
            "pymavlink harness failed (pytest exit {:?}, timed out: {}) against {bin}:\n{}",
            r.code,
            r.timed_out,
            tail(&r.output, 200)
        );
    }
}
