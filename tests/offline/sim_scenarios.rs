//! The offline simulator as a user meets it: scenario files that are wrong
//! say where, runs repeat bit for bit, and a run folder holds what the
//! report promises.

use std::path::{Path, PathBuf};
use swarmcore::report::{render, EventRecord, TickRecord};
use swarmcore::sim::{run, Scenario, ScenarioError, SimRunOptions};

fn paper(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper")).join(format!("{name}.toml"))
}

fn quiet() -> SimRunOptions {
    SimRunOptions { write_state: false, plots: false, progress: false }
}

const GOOD: &str = r#"
name = "tiny"

[sim]
duration_s = 60.0

[[uav]]
id = 1
start = [0.0, 0.0]

[[uav]]
id = 2
start = [3.0, 0.0]

[[group]]
target = [30.0, 30.0]
alt_m = 10.0
uavs = [1, 2]
"#;

fn parse(text: &str) -> Result<Scenario, ScenarioError> {
    Scenario::from_str_at(Path::new("bad.toml"), text)
}

#[test]
fn a_good_scenario_parses_and_arrives() {
    let s = parse(GOOD).expect("parses");
    let dir = tempfile::tempdir().unwrap();
    let summary = run(&s, dir.path(), &quiet()).expect("runs");
    assert!(summary.success, "{summary:#?}");
}

#[test]
fn the_mission_files_spellings_are_aliases_and_errors_find_their_lines() {
    let chosen = parse(&GOOD.replace("alt_m", "cruise_alt_m")).expect("the chosen spelling");
    let alias = GOOD.replace("[[uav]]", "[[vehicles]]").replace("[[group]]", "[[groups]]");
    let alias = parse(&alias).expect("the aliases");
    assert_eq!((&chosen.uavs, &chosen.groups), (&alias.uavs, &alias.groups));
    assert_eq!(chosen.groups[0].alt_m, Some(10.0));
    let bad = GOOD.replace("[[group]]", "[[groups]]").replace("alt_m = 10.0", "alt_m = -1.0");
    let msg = parse(&bad).expect_err("negative altitude").to_string();
    assert!(msg.starts_with("bad.toml:17:") && msg.contains("group[0].cruise_alt_m"), "{msg}");
    let both = format!("{GOOD}\n[[vehicles]]\nid = 3\nstart = [6.0, 0.0]\n");
    assert!(parse(&both).is_err(), "[[uav]] and [[vehicles]] in one file");
}

#[test]
fn an_unknown_key_names_file_key_and_line() {
    let text = GOOD.replace("duration_s = 60.0", "duration_s = 60.0\nstep_size = 0.1");
    let e = parse(&text).expect_err("unknown key");
    let msg = e.to_string();
    assert!(matches!(e, ScenarioError::Toml { line: 6, .. }), "{e:?}");
    assert!(msg.starts_with("bad.toml:6:"), "{msg}");
    assert!(msg.contains("step_size"), "{msg}");
}

#[test]
fn a_wrong_type_names_the_line() {
    let text = GOOD.replace("start = [3.0, 0.0]", "start = \"north\"");
    let e = parse(&text).expect_err("wrong type");
    assert!(matches!(e, ScenarioError::Toml { line: 13, .. }), "{e:?}");
    assert!(e.to_string().contains("bad.toml:13:"), "{e}");
}

#[test]
fn an_unknown_uav_in_a_group_names_the_key_and_line() {
    let text = GOOD.replace("uavs = [1, 2]", "uavs = [1, 7]");
    let e = parse(&text).expect_err("unknown UAV");
    let msg = e.to_string();
    assert!(msg.contains("bad.toml:18: group[0].uavs: unknown UAV 7"), "{msg}");
}

#[test]
fn a_bad_event_names_its_key() {
    let text = format!("{GOOD}\n[[event]]\nt_s = 5.0\nkind = \"fail\"\nuav = 9\n");
    let e = parse(&text).expect_err("unknown UAV in event");
    let msg = e.to_string();
    assert!(msg.contains("event[0]") && msg.contains("unknown UAV 9"), "{msg}");
    let text = format!("{GOOD}\n[[event]]\nt_s = 5.0\nkind = \"explode\"\nuav = 1\n");
    let e = parse(&text).expect_err("unknown kind");
    assert!(e.to_string().contains("explode"), "{e}");
}

#[test]
fn a_bad_obstacle_in_the_world_table_is_reported_at_run_time_with_the_file() {
    let text =
        format!("{GOOD}\n[[world.obstacles]]\nkind = \"circle\"\ncenter = [10.0, 10.0]\nradius_m = -2.0\n");
    let s = parse(&text).expect("syntax is fine");
    let dir = tempfile::tempdir().unwrap();
    let e = run(&s, dir.path(), &quiet()).expect_err("negative radius");
    assert!(e.to_string().contains("bad.toml"), "{e}");
}

#[test]
fn every_paper_scenario_loads() {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper"));
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().is_some_and(|e| e == "toml") {
            Scenario::load(&p).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 14, "{n} scenarios");
}

#[test]
fn the_same_seed_gives_a_byte_identical_summary() {
    let mut s = Scenario::load(&paper("four-fail")).unwrap();
    s.sim.start_jitter_m = 1.0;
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let c = tempfile::tempdir().unwrap();
    run(&s, a.path(), &quiet()).unwrap();
    run(&s, b.path(), &quiet()).unwrap();
    let sa = std::fs::read(a.path().join("summary.json")).unwrap();
    let sb = std::fs::read(b.path().join("summary.json")).unwrap();
    assert!(sa == sb, "two runs with seed {} differ", s.sim.seed);
    s.sim.seed += 1;
    run(&s, c.path(), &quiet()).unwrap();
    let sc = std::fs::read(c.path().join("summary.json")).unwrap();
    assert!(sa != sc, "the seed moves the start jitter, so the run differs");
}

#[test]
fn a_run_folder_holds_state_events_summary_and_plots() {
    let s = Scenario::load(&paper("four-fail")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let opts = SimRunOptions { write_state: true, plots: true, progress: false };
    let summary = run(&s, dir.path(), &opts).unwrap();
    for f in [
        "meta.json",
        "state.jsonl",
        "events.jsonl",
        "summary.json",
        "trajectories.svg",
        "pairwise.svg",
        "core_distance.svg",
        "target_distance.svg",
    ] {
        assert!(dir.path().join(f).is_file(), "{f} missing");
    }
    // Every state line parses and carries four finite force terms per live UAV.
    let text = std::fs::read_to_string(dir.path().join("state.jsonl")).unwrap();
    let mut lines = 0;
    for l in text.lines() {
        let t: TickRecord = serde_json::from_str(l).unwrap();
        for u in t.uavs.iter().filter(|u| u.live) {
            let f = u.forces;
            for v in [f.attraction, f.obstacle, f.uav, f.core] {
                assert!(v.x.is_finite() && v.y.is_finite(), "t = {}: {f:?}", t.t_s);
            }
            assert!(u.group.is_some());
        }
        assert!(!t.groups.is_empty());
        lines += 1;
    }
    // state_every_s = 0.5 in the scenario: about two lines per second.
    assert!(lines as f64 > 1.5 * summary.duration_s, "{lines} lines for {} s", summary.duration_s);
    let events: Vec<EventRecord> = std::fs::read_to_string(dir.path().join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(events
        .iter()
        .any(|e| e.t_s == 200.0 && matches!(e.event, swarmcore::report::Event::Fail { uav: 2 })));
    assert!(events.iter().any(|e| matches!(e.event, swarmcore::report::Event::Arrival { .. })));
    // `swarmcore report DIR` re-renders the same verdict from the files.
    let again = render(dir.path()).unwrap();
    assert_eq!(again.success, summary.success);
    assert_eq!(again.reconfigurations, summary.reconfigurations);
    let svg = std::fs::read_to_string(dir.path().join("trajectories.svg")).unwrap();
    assert!(
        svg.contains("x (north), m") && svg.contains("UAV 4") && svg.contains("virtual core"),
        "labels and legend"
    );
}
