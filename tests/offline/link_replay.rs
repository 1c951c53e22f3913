//! Replays the two real ArduCopter SITL sessions of tests/data into the
//! link: every frame parses, the session follows the lifecycle the marks
//! file describes, and the two learned origins are 8 m apart east.

use std::path::PathBuf;

use swarmcore::frame::{NedFrame, Vec3};
use swarmcore::link::session::Target;
use swarmcore::link::{
    read_tlog, CommandOutcome, Decoder, Frame, Lifecycle, Operation, Session, SessionConfig, SessionEvent,
};

fn data(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/ardupilot-copter-sitl/")).join(name)
}

/// (seconds since the tlog's first record, frame) for every record.
fn frames(name: &str) -> Vec<(f64, Frame)> {
    let recs = read_tlog(&data(name)).expect("fixture tlog readable");
    let t0 = recs[0].unix_us;
    let mut dec = Decoder::new();
    let mut out = Vec::new();
    for r in &recs {
        let fs = dec.decode(&r.frame);
        assert_eq!(fs.len(), 1, "one frame per tlog record");
        for f in fs {
            out.push(((r.unix_us - t0) as f64 * 1e-6, f));
        }
    }
    let c = dec.counters;
    assert_eq!((c.bad_crc, c.unparseable, c.unknown_message), (0, 0, 0), "{name}: {c:?}");
    assert_eq!(c.frames as usize, recs.len());
    out
}

/// The times of the marks this test acts on, from copterN.marks.txt.
struct Marks {
    guided_s: f64,
    targets_s: f64,
    targets_end_s: f64,
}

fn marks(name: &str) -> Marks {
    let text = std::fs::read_to_string(data(name)).expect("marks file readable");
    let find = |key: &str| -> f64 {
        text.lines()
            .find(|l| l.contains(key))
            .and_then(|l| l.split_whitespace().next())
            .and_then(|t| t.parse().ok())
            .unwrap_or_else(|| panic!("mark {key:?} in {name}"))
    };
    Marks {
        guided_s: find("DO_SET_MODE GUIDED"),
        targets_s: find("position targets"),
        targets_end_s: find("velocity targets"),
    }
}

struct Run {
    session: Session,
    events: Vec<(f64, SessionEvent)>,
}

/// Feeds the vehicle's frames (sysid `sysid`) into a session, polling at
/// 100 Hz, calling launch at the GUIDED mark and streaming position targets
/// from the targets mark, as the recorded GCS did.
fn replay(tlog: &str, marks_file: &str, sysid: u8) -> Run {
    let fs = frames(tlog);
    let m = marks(marks_file);
    let first_hb = fs.iter().find(|(_, f)| f.sysid == sysid).map(|(t, _)| *t).unwrap_or(0.0);
    let mut s = Session::new(SessionConfig::new(sysid), first_hb);
    let mut events = Vec::new();
    let end_s = fs.last().map(|(t, _)| *t).unwrap_or(0.0) + 1.0;
    let mut launched = false;
    let mut next_target_s = m.targets_s;
    let mut idx = 0;
    let mut now = 0.0;
    while now < end_s {
        while idx < fs.len() && fs[idx].0 <= now {
            let (t, f) = &fs[idx];
            if f.sysid == sysid {
                s.handle_frame(*t, f);
            }
            idx += 1;
        }
        if !launched && now >= m.guided_s - 0.02 {
            s.launch(now, 10.0).expect("launch starts after discovery");
            launched = true;
        }
        if now >= next_target_s && now < m.targets_end_s {
            let _ = s.send_setpoint(now, Target::Position(Vec3::new(20.0, 10.0, -10.0)));
            next_target_s += 0.1;
        }
        s.poll(now);
        s.drain_transmit();
        events.extend(s.drain_events().into_iter().map(|e| (now, e)));
        now += 0.01;
    }
    Run { session: s, events }
}

fn lifecycle_path(run: &Run) -> Vec<Lifecycle> {
    run.events
        .iter()
        .filter_map(|(_, e)| match e {
            SessionEvent::Lifecycle { to, .. } => Some(*to),
            _ => None,
        })
        .collect()
}

fn check_lifecycle(run: &Run, name: &str) {
    let path = lifecycle_path(run);
    // In order: discovered, armed, airborne, in swarm, preempted (LOITER by
    // another GCS), landed.
    let want = [
        Lifecycle::Discovered,
        Lifecycle::Armed,
        Lifecycle::Airborne,
        Lifecycle::InSwarm,
        Lifecycle::Preempted,
        Lifecycle::Landed,
    ];
    let mut it = path.iter();
    for w in want {
        assert!(it.any(|p| *p == w), "{name}: {w:?} missing or out of order in {path:?}");
    }
    assert_eq!(run.session.lifecycle(), Lifecycle::Landed, "{name}");

    // Arm refusals, each with the vehicle's STATUSTEXT reason.
    let refusals: Vec<&Option<String>> = run
        .events
        .iter()
        .filter_map(|(_, e)| match e {
            SessionEvent::CommandFinished {
                command: 400,
                outcome: CommandOutcome::Refused(4),
                reason,
                ..
            } => Some(reason),
            _ => None,
        })
        .collect();
    assert!(refusals.len() >= 30, "{name}: {} arm refusals", refusals.len());
    assert!(
        refusals.iter().all(|r| r.as_deref().is_some_and(|r| r.contains("Arm: "))),
        "{name}: refusal without reason: {refusals:?}"
    );
    // GUIDED confirmed, launch succeeded, then preempted by the LOITER switch.
    assert!(run
        .events
        .iter()
        .any(|(_, e)| matches!(e, SessionEvent::ModeChanged { mode, .. } if mode == "GUIDED")));
    let launch_ok = run.events.iter().find_map(|(t, e)| match e {
        SessionEvent::OperationFinished { op: Operation::Launch, result } => Some((*t, result.clone())),
        _ => None,
    });
    let (t_air, res) = launch_ok.unwrap_or_else(|| panic!("{name}: launch never finished"));
    assert_eq!(res, Ok(()), "{name}");
    assert!((45.0..50.0).contains(&t_air), "{name}: airborne at {t_air} s (marks: ~49 s)");
    let pre = run.events.iter().find_map(|(t, e)| match e {
        SessionEvent::Preempted { mode } => Some((*t, mode.clone())),
        _ => None,
    });
    let (t_pre, mode) = pre.unwrap_or_else(|| panic!("{name}: no preemption"));
    assert_eq!(mode, "LOITER");
    assert!((77.0..80.0).contains(&t_pre), "{name}: preempted at {t_pre}");
}

#[test]
fn both_recorded_sessions_replay_through_the_lifecycle_and_align_8m_east() {
    let r1 = replay("copter1.tlog", "copter1.marks.txt", 1);
    check_lifecycle(&r1, "copter1");
    let mut r2 = replay("copter2.tlog", "copter2.marks.txt", 2);
    check_lifecycle(&r2, "copter2");

    let o1 = r1.session.origin().expect("copter1 origin learned");
    let o2 = r2.session.origin().expect("copter2 origin learned");
    // Mission frame at copter1's origin: copter2's EKF origin sits 8 m east.
    r2.session.set_mission_frame(NedFrame::new(o1));
    let off = r2.session.frame_map().expect("map").offset();
    assert!((off.y - 8.0).abs() < 0.1 && off.x.abs() < 0.1, "offset {off:?}");
    // And so do the two vehicles' positions on the ground before takeoff
    // (both read local (0, 0, 0)): compare through the mission frame.
    let p1 = r1.session.frame_map().expect("map").to_mission(Vec3::zeros());
    let p2 = r2.session.frame_map().expect("map").to_mission(Vec3::zeros());
    assert!(((p2 - p1).y - 8.0).abs() < 0.1, "{p1:?} {p2:?}");
    assert_ne!(o1, o2);
}
