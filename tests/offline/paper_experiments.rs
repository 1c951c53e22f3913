//! The paper's claims (section IV), one test per row of issue 2's table,
//! run from `configs/paper/` exactly as `swarmcore experiments paper` runs
//! them. Tolerances are the paper's figures read generously: it reports
//! curves, not numbers.

use std::path::PathBuf;
use swarmcore::report::Summary;
use swarmcore::sim::experiments::{paper_matrix, run_row, Row, Variant};
use swarmcore::sim::SimRunOptions;

fn configs() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper"))
}

/// Runs the matrix row for `scenario` with `variant` (no state.jsonl, no plots).
fn run(scenario: &str, variant: Variant) -> Summary {
    let row: Row = paper_matrix()
        .into_iter()
        .find(|r| r.scenario == scenario && r.variant == variant)
        .unwrap_or_else(|| panic!("{scenario} / {} is not in the paper matrix", variant.label()));
    let dir = tempfile::tempdir().expect("temp dir");
    let opts = SimRunOptions { write_state: false, plots: false, progress: false };
    run_row(&configs(), dir.path(), &row, &opts).unwrap_or_else(|e| panic!("{scenario}: {e}"))
}

fn spacing(s: &Summary) -> f64 {
    s.spacing.as_ref().map(|x| x.mean_m).unwrap_or_else(|| panic!("{}: no spacing", s.name))
}

fn min_sep(s: &Summary) -> f64 {
    s.min_separation.as_ref().map(|x| x.distance_m).unwrap_or_else(|| panic!("{}: no separation", s.name))
}

fn live_arrived(s: &Summary) -> (usize, usize) {
    (s.uavs.iter().filter(|u| u.arrived).count(), s.uavs.iter().filter(|u| u.live).count())
}

fn no_core() -> Variant {
    Variant::forces(true, false)
}

#[test]
fn two_uavs_arrive_about_five_metres_apart() {
    let s = run("two-irregular", Variant::FULL);
    assert!(s.success, "{s:#?}");
    let sp = spacing(&s);
    assert!((4.0..=6.5).contains(&sp), "spacing {sp} m, paper about 5 m");
}

#[test]
fn three_same_start_without_repulsion_collide() {
    for v in [Variant::forces(false, false), Variant::forces(false, true)] {
        let s = run("three-same-start", v);
        assert!(min_sep(&s) < 1.0, "{}: min separation {} m, paper 0-0.3 m", v.label(), min_sep(&s));
        assert!(!s.success, "a collision is not a success");
    }
}

#[test]
fn three_same_start_without_core_spread_out() {
    let full = run("three-same-start", Variant::FULL);
    let s = run("three-same-start", no_core());
    assert!(min_sep(&s) >= 1.0, "repulsion keeps them apart: {}", min_sep(&s));
    assert!(
        spacing(&s) > 10.0 && spacing(&s) > 2.0 * spacing(&full),
        "no core {} m vs full {} m",
        spacing(&s),
        spacing(&full)
    );
}

#[test]
fn three_same_start_with_both_arrive_about_six_metres_apart() {
    let s = run("three-same-start", Variant::FULL);
    assert!(s.success, "{s:#?}");
    assert!(min_sep(&s) >= 1.0);
    let sp = spacing(&s);
    assert!((4.5..=7.0).contains(&sp), "spacing {sp} m, paper about 6 m");
    assert!(s.spacing.as_ref().is_some_and(|x| x.std_m < 2.0), "a steady formation: {:?}", s.spacing);
}

#[test]
fn three_different_starts_follow_the_same_pattern() {
    for v in [Variant::forces(false, false), Variant::forces(false, true)] {
        let s = run("three-different-starts", v);
        assert!(min_sep(&s) < 1.0, "{}: paths coincide, min separation {} m", v.label(), min_sep(&s));
    }
    let full = run("three-different-starts", Variant::FULL);
    let nc = run("three-different-starts", no_core());
    assert!(full.success, "{full:#?}");
    let sp = spacing(&full);
    assert!((4.5..=7.5).contains(&sp), "spacing {sp} m, paper about 6 m");
    assert!(spacing(&nc) > 10.0 && spacing(&nc) > 2.0 * sp, "no core {} m vs full {sp} m", spacing(&nc));
}

#[test]
fn three_uavs_stay_about_three_metres_from_the_core() {
    let s = run("three-core-distance", Variant::FULL);
    assert!(s.success);
    let c = s.core_distance.clone().expect("core distance");
    assert!((2.5..=3.5).contains(&c.mean_m), "mean distance to core {} m, paper about 3 m", c.mean_m);
    assert!(c.max_m < 6.0, "max distance to core {} m", c.max_m);
}

#[test]
fn a_failed_uav_leaves_three_that_regroup_and_arrive() {
    let s = run("four-fail", Variant::FULL);
    assert!(s.success, "{s:#?}");
    assert_eq!(live_arrived(&s), (3, 3));
    assert!(s.uavs.iter().any(|u| u.id == 2 && !u.live), "UAV 2 failed");
    assert_eq!(s.groups.len(), 1);
    assert_eq!(s.groups[0].members, vec![1, 3, 4]);
}

#[test]
fn a_joining_uav_does_not_turn_the_group_back_and_four_arrive() {
    let s = run("three-join", Variant::FULL);
    assert!(s.success, "{s:#?}");
    assert_eq!(live_arrived(&s), (4, 4));
    let g = &s.groups[0];
    assert_eq!(g.members, vec![1, 2, 3, 4]);
    // The core's distance to the target never grows by more than a few
    // metres (the step when the newcomer enters the centroid).
    assert!(g.core_max_backtrack_m < 3.0, "core backtracked {} m", g.core_max_backtrack_m);
}

#[test]
fn dispatched_groups_each_reach_their_own_target() {
    for scenario in ["four-dispatch-one", "four-dispatch-two"] {
        let s = run(scenario, Variant::FULL);
        assert!(s.success, "{scenario}: {s:#?}");
        assert_eq!(s.groups.len(), 2, "{scenario}");
        for g in &s.groups {
            assert!(g.arrival_time_s.is_some(), "{scenario}: group {} did not arrive", g.id);
        }
        assert_eq!(live_arrived(&s), (4, 4), "{scenario}");
    }
}

#[test]
fn a_single_uav_is_stuck_in_the_concave_trap_without_filling_and_escapes_with_it() {
    let stuck = run("concave-single", Variant::no_fill());
    assert!(!stuck.success && stuck.time_to_arrive_s.is_none(), "stuck without filling: {stuck:#?}");
    assert_eq!(stuck.fills_placed, 0);
    let free = run("concave-single", Variant::FULL);
    assert!(free.success, "escapes with filling: {free:#?}");
    assert!(free.fills_placed >= 1);
}

#[test]
fn a_group_is_stuck_without_filling_and_escapes_with_it() {
    let stuck = run("concave-group", Variant::no_fill());
    assert!(!stuck.success && stuck.time_to_arrive_s.is_none(), "stuck without filling: {stuck:#?}");
    assert_eq!(stuck.fills_placed, 0);
    let group = run("concave-group", Variant::FULL);
    assert!(group.success, "group escapes with filling: {group:#?}");
    assert!(group.fills_placed >= 1);
}

/// The paper (fig. 17b vs 17d): the group escapes faster than the single
/// UAV, because its members fill at their own minima in one episode and a
/// fill placed for one serves all. Head-on symmetric trap of
/// `configs/maps/concave.toml`: 596 s against 676 s (it was a tie, 641 s
/// against 636 s, before a stall in a trap held until a fill or real
/// progress and before fills stopped chaining in front of the filled trap).
#[test]
fn a_group_escapes_the_trap_faster_than_a_single_uav() {
    let group = run("concave-group", Variant::FULL);
    let single = run("concave-single", Variant::FULL);
    let (tg, ts) =
        (group.time_to_arrive_s.unwrap_or(f64::INFINITY), single.time_to_arrive_s.unwrap_or(f64::INFINITY));
    assert!(tg < ts, "group {tg} s, single {ts} s: the paper's group is faster");
}

/// Runs `configs/paper/concave-{who}.toml` with the trap of
/// `configs/maps/concave.toml` turned `deg` degrees about (50, 50).
fn run_turned_trap(who: &str, deg: f64) -> Summary {
    const TRAP: [[f64; 2]; 8] = [
        [50.2, 28.8],
        [71.2, 50.2],
        [49.8, 71.2],
        [28.8, 49.8],
        [31.6, 47.0],
        [50.5, 66.3],
        [66.3, 50.9],
        [47.4, 31.6],
    ];
    let (s, c) = deg.to_radians().sin_cos();
    let pts: Vec<String> = TRAP
        .iter()
        .map(|[x, y]| {
            format!(
                "[{}, {}]",
                50.0 + (x - 50.0) * c - (y - 50.0) * s,
                50.0 + (x - 50.0) * s + (y - 50.0) * c
            )
        })
        .collect();
    let dir = tempfile::tempdir().expect("temp dir");
    let map =
        format!("[[obstacles]]\nkind = \"polygon\"\nname = \"U trap\"\npoints = [{}]\n", pts.join(", "));
    std::fs::write(dir.path().join("trap.toml"), map).expect("write map");
    let text = std::fs::read_to_string(configs().join(format!("concave-{who}.toml"))).expect("scenario");
    let text = text.replace("include = \"../maps/concave.toml\"", "include = \"trap.toml\"");
    assert!(text.contains("trap.toml"), "the scenario includes the concave map");
    let path = dir.path().join(format!("concave-{who}.toml"));
    std::fs::write(&path, &text).expect("write scenario");
    let scenario = swarmcore::sim::Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let opts = SimRunOptions { write_state: false, plots: false, progress: false };
    swarmcore::sim::run(&scenario, &dir.path().join("out"), &opts).unwrap_or_else(|e| panic!("{e}"))
}

/// The paper's fig. 17 claim over the trap's orientation (turned -20 to
/// +20 degrees, the head-on case included): the group escapes and arrives
/// at every orientation without a collision, it is faster than the single
/// UAV at most of them (6 of 7 as measured: 596-728 s against 650-762 s;
/// at +20 degrees the single wins, 655 s against 728 s), and its worst case
/// is better than the single's (a single that does not arrive is worse
/// than any arrival). Each escape round the filled trap is still a close
/// call of the nudge, so one orientation may go either way.
#[test]
fn a_group_always_escapes_the_turned_trap_and_is_mostly_faster_than_a_single_uav() {
    let mut seen = Vec::new();
    let (mut worst_group, mut worst_single) = (0.0f64, 0.0f64);
    let mut group_faster = 0;
    let orientations = [-20.0, -10.0, -5.0, 0.0, 5.0, 10.0, 20.0];
    for deg in orientations {
        let group = run_turned_trap("group", deg);
        let single = run_turned_trap("single", deg);
        assert!(group.success && !group.collision, "turned {deg}: the group escapes and arrives: {group:#?}");
        let tg = group.time_to_arrive_s.unwrap_or(f64::INFINITY);
        let ts =
            if single.success { single.time_to_arrive_s.unwrap_or(f64::INFINITY) } else { f64::INFINITY };
        worst_group = worst_group.max(tg);
        worst_single = worst_single.max(ts);
        group_faster += usize::from(tg < ts);
        seen.push((deg, tg, ts));
    }
    eprintln!("turned trap (deg, group s, single s): {seen:?}");
    assert!(
        worst_group < worst_single,
        "group worst {worst_group} s, single worst {worst_single} s: {seen:?}"
    );
    assert!(
        group_faster >= 5,
        "the group is faster at {group_faster} of {} orientations: {seen:?}",
        orientations.len()
    );
}

#[test]
fn urban_all_arrive_from_one_base() {
    for scenario in ["urban-same-base-900", "urban-same-base-400"] {
        let s = run(scenario, Variant::FULL);
        assert!(s.success, "{scenario}: {s:#?}");
    }
}

#[test]
fn urban_all_arrive_from_three_bases() {
    for scenario in ["urban-three-bases-900", "urban-three-bases-400"] {
        let s = run(scenario, Variant::FULL);
        assert!(s.success, "{scenario}: {s:#?}");
    }
}

#[test]
fn every_row_of_the_matrix_has_a_scenario_file() {
    for r in paper_matrix() {
        let p = configs().join(format!("{}.toml", r.scenario));
        assert!(p.is_file(), "{}", p.display());
    }
    assert_eq!(paper_matrix().len(), 22);
}
