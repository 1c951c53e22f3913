//! `swarmcore sim`, `check` and `report` as a user runs them.

use std::path::PathBuf;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_swarmcore"))
}

fn paper(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper")).join(format!("{name}.toml"))
}

/// Runs `swarmcore sim` on a paper scenario with `flags`, writing to `run`;
/// asserts it succeeded and returns the summary it printed.
fn sim(flags: &[&str], scenario: &str, run: &std::path::Path) -> serde_json::Value {
    let out = bin()
        .arg("sim")
        .args(flags)
        .arg("--scenario")
        .arg(paper(scenario))
        .arg("--out")
        .arg(run)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn check_prints_resolved_parameters() {
    let out = bin().args(["check", "--scenario"]).arg(paper("three-join")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    // The scenario's own value and a default it did not write.
    assert!(text.contains("v_max_mps = 0.5"), "{text}");
    assert!(text.contains("eta_uav = 1518"), "{text}");
    assert!(text.contains("# obstacles: 5"), "{text}");
}

#[test]
fn check_warns_about_a_step_too_long_for_the_repulsion_range() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("fast.toml");
    std::fs::write(
        &p,
        "name = \"fast\"\n[sim]\ncontrol_hz = 1.0\nstep_s = 0.05\n[controller]\nv_max_mps = 12.0\n\
         [[uav]]\nid = 1\nstart = [0.0, 0.0]\n[[group]]\ntarget = [50.0, 0.0]\nuavs = [1]\n",
    )
    .unwrap();
    let out = bin().args(["check", "--scenario"]).arg(&p).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("warning:") && text.contains("eq. 3"), "{text}");
    assert!(text.contains("quad.max_speed_mps"), "{text}");
}

#[test]
fn a_bad_scenario_fails_with_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.toml");
    std::fs::write(&p, "name = \"bad\"\n[[uav]]\nid = 1\nstart = [0.0, 0.0]\nspeed = 3\n").unwrap();
    let out = bin().args(["check", "--scenario"]).arg(&p).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml:5:") && err.contains("speed"), "{err}");
}

#[test]
fn sim_writes_a_run_folder_and_report_re_renders_it() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let summary = sim(&[], "two-irregular", &run);
    assert_eq!(summary["success"], true);
    std::fs::remove_file(run.join("pairwise.svg")).unwrap();
    let out = bin().arg("report").arg(&run).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(run.join("pairwise.svg").is_file(), "report regenerates the plots");
}

#[test]
fn sim_switches_turn_force_terms_off() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let summary = sim(&["--no-uav-repulsion", "--no-state"], "three-same-start", &run);
    assert_eq!(summary["collision"], true, "without repulsion the UAVs collide");
    assert!(!run.join("state.jsonl").exists());
}
