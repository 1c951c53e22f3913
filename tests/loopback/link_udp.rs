//! The link over loopback UDP against the built-in autopilots (src/sitl):
//! one udpin socket carrying several vehicles, origins learned, take off,
//! a square flown in the mission frame, PX4 OFFBOARD, link loss, preemption,
//! and frames from unknown senders.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::*;
use swarmcore::autopilot::{copter as ardupilot_mode, px4 as px4_mode, Autopilot};
use swarmcore::clock::ScaledClock;
use swarmcore::emulator::fleet::{
    EmulatedFleet, EmulatedFleetConfig, EmulatedTransport, EmulatedVehicleConfig,
};
use swarmcore::emulator::vehicle::VehicleSpec;
use swarmcore::frame::{Geodetic, NedFrame, Vec3};
use swarmcore::link::session::{OperationError, Target};
use swarmcore::link::{
    encode_v2, CommandOutcome, EndpointConfig, Fleet, FleetConfig, FleetEvent, Lifecycle, MavMessage,
    Operation, SessionEvent, TransportEvent,
};
use tokio::sync::broadcast::error::TryRecvError;
use tokio_util::sync::CancellationToken;

const LOOP_HZ: f64 = 10.0;

struct Rig {
    link: Fleet,
    sitl: EmulatedFleet,
    token: CancellationToken,
    events: tokio::sync::broadcast::Receiver<FleetEvent>,
    log: Vec<(Instant, FleetEvent)>,
    last_hb: Instant,
}

/// Starts the link on one udpin socket, then `n` built-in vehicles sending
/// to it, homes spread a few to tens of metres apart.
async fn rig(autopilot: Autopilot, n: u8, speedup: f64) -> Rig {
    rig_with_tlog(autopilot, n, speedup, None).await
}

async fn rig_with_tlog(autopilot: Autopilot, n: u8, speedup: f64, tlog: Option<std::path::PathBuf>) -> Rig {
    let token = CancellationToken::new();
    let expected: Vec<u8> = (1..=n).collect();
    let mut cfg =
        FleetConfig::new(vec![EndpointConfig::parse("udpin:127.0.0.1:0", &expected).expect("endpoint")]);
    cfg.session.telemetry_rate_hz = 10.0;
    cfg.tlog_path = tlog;
    let link = Fleet::spawn(cfg, token.clone()).await.expect("link binds");
    let gcs: SocketAddr = link.local_addrs()[0];
    let field = NedFrame::new(Geodetic::new(47.397742, 8.545594, 488.0));
    let homes = [Vec3::new(0.0, 0.0, 0.0), Vec3::new(6.0, 23.0, 0.0), Vec3::new(-17.0, 9.0, 0.0)];
    let vehicles = (1..=n)
        .map(|s| {
            let home = field.to_geodetic(homes[(s as usize - 1) % 3]);
            EmulatedVehicleConfig {
                spec: VehicleSpec::new(s, autopilot, home),
                transport: EmulatedTransport::Client { bind: "127.0.0.1:0".parse().expect("addr"), gcs },
                faults: Default::default(),
                seed: s as u64,
            }
        })
        .collect();
    let sitl = EmulatedFleet::spawn(
        EmulatedFleetConfig { vehicles, clock: ScaledClock::with_speedup(speedup) },
        token.clone(),
    )
    .await
    .expect("sitl binds");
    let events = link.subscribe();
    Rig { link, sitl, token, events, log: Vec::new(), last_hb: Instant::now() - Duration::from_secs(2) }
}

impl Rig {
    /// One control-loop tick: GCS heartbeat at 1 Hz, collect events.
    async fn tick(&mut self) {
        tokio::time::sleep(Duration::from_secs_f64(1.0 / LOOP_HZ)).await;
        if self.last_hb.elapsed() >= Duration::from_secs(1) {
            self.last_hb = Instant::now();
            self.link.send_gcs_heartbeat();
        }
        loop {
            match self.events.try_recv() {
                Ok(e) => self.log.push((Instant::now(), e)),
                Err(TryRecvError::Lagged(_)) => continue,
                Err(_) => break,
            }
        }
    }

    /// Ticks until `cond`, at most `max_s` of wall time.
    async fn until(&mut self, max_s: f64, what: &str, mut cond: impl FnMut(&mut Self) -> bool) {
        let end = Instant::now() + Duration::from_secs_f64(max_s);
        while Instant::now() < end {
            self.tick().await;
            if cond(self) {
                return;
            }
        }
        panic!("{what} not reached in {max_s} s: {:#?}", self.link.vehicles());
    }

    fn lifecycle(&self, sysid: u8) -> Option<Lifecycle> {
        self.link.vehicle(sysid).map(|v| v.lifecycle)
    }

    fn launch_result(&self, sysid: u8) -> Option<Result<(), OperationError>> {
        self.log.iter().find_map(|(_, e)| match e {
            FleetEvent::Vehicle {
                sysid: s,
                event: SessionEvent::OperationFinished { op: Operation::Launch, result },
            } if *s == sysid => Some(result.clone()),
            _ => None,
        })
    }

    fn position(&self, sysid: u8) -> Option<Vec3> {
        self.link.vehicle(sysid).and_then(|v| v.position_m).map(|p| Vec3::new(p[0], p[1], p[2]))
    }

    async fn launch_all(&mut self, sysids: &[u8], alt_m: f64) {
        // All ready first: a launched one is armed (and no longer ready)
        // as soon as its arm is acked.
        let all = sysids.to_vec();
        self.until(20.0, "ready", |r| all.iter().all(|&s| r.lifecycle(s) == Some(Lifecycle::Ready))).await;
        for &s in sysids {
            self.link.launch(s, alt_m).expect("launch starts");
        }
        let sysids = sysids.to_vec();
        self.until(40.0, "airborne", |r| sysids.iter().all(|&s| r.launch_result(s).is_some())).await;
        for s in sysids {
            assert_eq!(self.launch_result(s), Some(Ok(())), "vehicle {s}");
        }
    }

    /// Streams position targets at the loop rate until every vehicle is within
    /// 0.5 m of its target (mission frame).
    async fn fly_to(&mut self, targets: &[(u8, Vec3)], max_s: f64) {
        let end = Instant::now() + Duration::from_secs_f64(max_s);
        while Instant::now() < end {
            for &(s, p) in targets {
                self.link.send_setpoint(s, Target::Position(p)).expect("setpoint");
            }
            self.tick().await;
            if targets.iter().all(|&(s, p)| self.position(s).is_some_and(|q| (q - p).norm() < 0.5)) {
                return;
            }
        }
        panic!(
            "targets {targets:?} not reached: {:?}",
            targets.iter().map(|t| self.position(t.0)).collect::<Vec<_>>()
        );
    }

    async fn stop(self) {
        self.token.cancel();
        self.link.wait().await;
        self.sitl.join().await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_ardupilot_vehicles_align_take_off_and_fly_a_square_in_the_mission_frame() {
    let mut r = rig(Autopilot::ArduPilot, 3, 2.0).await;
    r.until(20.0, "3 origins", |r| r.link.vehicles().iter().filter(|v| v.origin.is_some()).count() == 3)
        .await;
    let vs = r.link.vehicles();
    let origins: Vec<Geodetic> = vs.iter().filter_map(|v| v.origin).collect();
    assert!(origins[0] != origins[1] && origins[1] != origins[2] && origins[0] != origins[2]);
    // The mission frame is the first vehicle's origin; on the ground each
    // vehicle reads its true home, 23 m / 9 m east apart.
    r.until(5.0, "positions", |r| (1..=3).all(|s| r.position(s).is_some())).await;
    let truth = NedFrame::new(r.link.mission_frame().expect("mission origin").origin());
    for h in r.sitl.handles() {
        let want = truth.to_ned(h.home);
        let got = r.position(h.sysid).expect("position");
        assert!((got.xy() - want.xy()).norm() < 0.2, "vehicle {}: {got:?} vs home {want:?}", h.sysid);
    }
    let starts: Vec<(u8, Vec3)> = (1..=3).map(|s| (s, r.position(s).expect("position"))).collect();

    r.launch_all(&[1, 2, 3], 5.0).await;
    // A 6 m square at 6 m up, each vehicle around its start point.
    for corner in [(0.0, 0.0), (6.0, 0.0), (6.0, 6.0), (0.0, 6.0), (0.0, 0.0)] {
        let targets: Vec<(u8, Vec3)> =
            starts.iter().map(|&(s, p)| (s, Vec3::new(p.x + corner.0, p.y + corner.1, -6.0))).collect();
        r.fly_to(&targets, 20.0).await;
        // Ground truth agrees with what the link reports, in the mission frame.
        for (h, (_, t)) in r.sitl.handles().iter().zip(&targets) {
            let real = truth.to_ned(h.state().geodetic);
            assert!((real - t).norm() < 0.6, "vehicle {} really at {real:?}, target {t:?}", h.sysid);
        }
    }
    for s in 1..=3 {
        assert_eq!(r.lifecycle(s), Some(Lifecycle::InSwarm));
    }
    let c = r.link.counters();
    assert_eq!((c.bad_crc, c.unparseable, c.unknown_sender), (0, 0, 0), "{c:?}");
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_refuses_offboard_without_a_stream_and_accepts_it_after() {
    let mut r = rig(Autopilot::Px4, 1, 1.0).await;
    r.until(20.0, "ready", |r| r.lifecycle(1) == Some(Lifecycle::Ready)).await;
    let id = r
        .link
        .command_long(1, MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        .expect("sent");
    r.until(5.0, "refusal", |r| {
        r.log.iter().any(|(_, e)| matches!(e, FleetEvent::Vehicle { event: SessionEvent::CommandFinished { id: i, outcome, .. }, .. } if *i == id && *outcome != CommandOutcome::Accepted))
    })
    .await;
    assert_ne!(r.sitl.handles()[0].state().custom_mode, px4_mode::OFFBOARD);
    r.launch_all(&[1], 4.0).await;
    assert_eq!(r.sitl.handles()[0].state().custom_mode, px4_mode::OFFBOARD);
    let p = r.position(1).expect("position");
    r.fly_to(&[(1, Vec3::new(p.x + 3.0, p.y, -4.0))], 20.0).await;
    assert_eq!(r.lifecycle(1), Some(Lifecycle::InSwarm));
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cut_link_is_lost_within_the_timeout_and_recovered_when_it_returns() {
    let mut r = rig(Autopilot::ArduPilot, 1, 1.0).await;
    r.until(20.0, "discovered", |r| r.lifecycle(1).is_some_and(|l| l != Lifecycle::Waiting)).await;
    let h = r.sitl.handles()[0].clone();
    h.set_link_cut(true);
    let cut = Instant::now();
    r.until(6.0, "lost", |r| r.lifecycle(1) == Some(Lifecycle::Lost)).await;
    let lost_at = r
        .log
        .iter()
        .find(|(_, e)| matches!(e, FleetEvent::Vehicle { event: SessionEvent::Lost, .. }))
        .map(|(t, _)| *t)
        .expect("lost event");
    let after = lost_at.duration_since(cut).as_secs_f64();
    assert!(after <= 3.0 + 0.5, "lost reported {after:.2} s after the cut (timeout 3 s)");
    h.set_link_cut(false);
    r.until(5.0, "recovered", |r| r.lifecycle(1) == Some(Lifecycle::Recovered)).await;
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_preempted_vehicle_is_reported_and_never_switched_back() {
    let mut r = rig(Autopilot::ArduPilot, 1, 2.0).await;
    r.launch_all(&[1], 4.0).await;
    let p = r.position(1).expect("position");
    r.fly_to(&[(1, Vec3::new(p.x + 2.0, p.y, -4.0))], 20.0).await;
    r.sitl.handles()[0].pilot_takeover();
    r.until(5.0, "preempted", |r| r.lifecycle(1) == Some(Lifecycle::Preempted)).await;
    // The control loop keeps streaming for 2 s: refused; the mode stays the pilot's.
    for _ in 0..20 {
        assert!(r.link.send_setpoint(1, Target::Position(Vec3::new(p.x, p.y, -4.0))).is_err());
        r.tick().await;
    }
    let mode = r.sitl.handles()[0].state().custom_mode;
    assert!(mode != ardupilot_mode::GUIDED, "switched back to GUIDED");
    assert_eq!(r.lifecycle(1), Some(Lifecycle::Preempted));
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn valid_frames_from_unexpected_sysids_are_counted_and_ignored() {
    let mut r = rig(Autopilot::ArduPilot, 1, 1.0).await;
    r.until(20.0, "discovered", |r| r.lifecycle(1).is_some_and(|l| l != Lifecycle::Waiting)).await;
    let intruder = tokio::net::UdpSocket::bind("127.0.0.1:0").await.expect("bind");
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    });
    let gcs = r.link.local_addrs()[0];
    for seq in 0..5u8 {
        // An unexpected sysid, and the expected sysid 1 from a second address.
        intruder.send_to(&encode_v2(99, 1, seq, &hb), gcs).await.expect("send");
        intruder.send_to(&encode_v2(1, 1, seq, &hb), gcs).await.expect("send");
        r.tick().await;
    }
    assert!(r.link.vehicle(99).is_none());
    assert!(r.link.counters().unknown_sender >= 5);
    assert!(r
        .log
        .iter()
        .any(|(_, e)| matches!(e, FleetEvent::Transport(TransportEvent::UnexpectedSysid { sysid: 99, .. }))));
    assert!(r
        .log
        .iter()
        .any(|(_, e)| matches!(e, FleetEvent::Transport(TransportEvent::DuplicateSysid { sysid: 1, .. }))));
    // The real vehicle 1 is unaffected.
    assert!(r.link.vehicle(1).is_some_and(|v| v.heartbeat_age_s.is_some_and(|a| a < 2.0)));
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_tlog_records_every_frame_in_and_out() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("run.tlog");
    let mut r = rig_with_tlog(Autopilot::ArduPilot, 1, 1.0, Some(path.clone())).await;
    r.until(20.0, "ready", |r| r.lifecycle(1) == Some(Lifecycle::Ready)).await;
    let c = r.link.counters();
    r.stop().await;
    let recs = swarmcore::link::read_tlog(&path).expect("tlog readable");
    let mut dec = swarmcore::link::Decoder::new();
    let (mut ours, mut theirs) = (0u64, 0u64);
    for rec in &recs {
        for f in dec.decode(&rec.frame) {
            if f.sysid == 255 {
                ours += 1
            } else {
                theirs += 1
            }
        }
    }
    assert_eq!(dec.counters.frames as usize, recs.len(), "{:?}", dec.counters);
    assert!(ours >= c.frames_out && ours > 0, "ours {ours}, sent {}", c.frames_out);
    assert!(theirs >= c.frames_in && theirs > 0, "theirs {theirs}, received {}", c.frames_in);
    let now_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0);
    assert!(recs.iter().all(|r| r.unix_us <= now_us && now_us - r.unix_us < 120_000_000));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_garbage_flood_into_the_live_port_leaves_the_flight_unaffected() {
    let mut r = rig(Autopilot::ArduPilot, 1, 2.0).await;
    r.launch_all(&[1], 4.0).await;
    let p = r.position(1).expect("position");
    let hover = Vec3::new(p.x + 2.0, p.y, -4.0);
    r.fly_to(&[(1, hover)], 20.0).await;
    let gcs = r.link.local_addrs()[0];
    let stop = CancellationToken::new();
    let flood = {
        let stop = stop.clone();
        tokio::spawn(async move {
            let sock = tokio::net::UdpSocket::bind("127.0.0.1:0").await.expect("bind");
            let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
            let mut sent = 0u64;
            // About 5000 datagrams per second, random bytes with MAVLink start markers.
            while !stop.is_cancelled() && sent < 50_000 {
                for _ in 0..50 {
                    let len = 8 + (x % 200) as usize;
                    let mut d = Vec::with_capacity(len);
                    for i in 0..len {
                        x ^= x << 13;
                        x ^= x >> 7;
                        x ^= x << 17;
                        d.push(if i % 37 == 0 { 0xFD } else { x as u8 });
                    }
                    let _ = sock.send_to(&d, gcs).await;
                    sent += 1;
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            sent
        })
    };
    // Three seconds of flight under the flood: still tracking the target.
    for _ in 0..30 {
        r.link.send_setpoint(1, Target::Position(hover)).expect("setpoint");
        r.tick().await;
        let q = r.position(1).expect("position");
        assert!((q - hover).norm() < 0.5, "drifted to {q:?}");
        assert_eq!(r.lifecycle(1), Some(Lifecycle::InSwarm));
    }
    stop.cancel();
    let sent = flood.await.expect("flood task");
    let c = r.link.counters();
    assert!(sent > 1000 && c.unparseable + c.bad_crc > 1000, "sent {sent}, counters {c:?}");
    assert!(r.link.vehicle(1).is_some_and(|v| v.heartbeat_age_s.is_some_and(|a| a < 1.5)));
    r.stop().await;
}
