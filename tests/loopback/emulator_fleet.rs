//! Loopback UDP: the built-in fleet as a plain GCS socket sees it.

use mavlink::dialects::ardupilotmega::*;
use std::collections::BTreeMap;
use std::time::Duration;
use swarmcore::autopilot::{copter as copter_mode, Autopilot};
use swarmcore::emulator::config::{FleetFile, TransportMode};
use swarmcore::emulator::fleet::EmulatedFleet;
use swarmcore::emulator::vehicle::AutopilotParams;
use swarmcore::frame::{Geodetic, NedFrame};
use swarmcore::link::codec::{encode_v2, Decoder};
use tokio::net::UdpSocket;
use tokio_util::sync::CancellationToken;

fn command(target: u8, command: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: target,
        target_component: 1,
        confirmation: 0,
    })
}

fn fast_params() -> AutopilotParams {
    let mut p = AutopilotParams::for_autopilot(Autopilot::ArduPilot);
    p.startup_s = 0.5;
    p.origin_set_s = 0.2;
    p
}

#[tokio::test]
async fn three_vehicles_three_sysids_three_origins_over_loopback() {
    let gcs = UdpSocket::bind("127.0.0.1:0").await.expect("bind gcs");
    let file = FleetFile {
        vehicles: 3,
        gcs: gcs.local_addr().expect("addr"),
        base_port: 0,
        params: Some(fast_params()),
        ..FleetFile::default()
    };
    let cancel = CancellationToken::new();
    let fleet = EmulatedFleet::spawn(file.build().expect("config"), cancel.clone()).await.expect("spawn");

    let mut heartbeats: BTreeMap<u8, u32> = BTreeMap::new();
    let mut origins: BTreeMap<u8, Geodetic> = BTreeMap::new();
    let mut asked: BTreeMap<u8, u32> = BTreeMap::new();
    let mut seq = 0u8;
    let mut buf = vec![0u8; 2048];
    // Bounded: at most 10 s of wall time.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    while (heartbeats.len() < 3 || origins.len() < 3) && tokio::time::Instant::now() < deadline {
        let Ok(Ok((n, from))) =
            tokio::time::timeout(Duration::from_millis(500), gcs.recv_from(&mut buf)).await
        else {
            continue;
        };
        let frames = Decoder::new().decode(&buf[..n]);
        assert!(!frames.is_empty(), "every datagram is a valid frame");
        for f in frames {
            match f.message {
                MavMessage::HEARTBEAT(h) => {
                    assert_eq!(h.mavtype, MavType::MAV_TYPE_QUADROTOR);
                    assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
                    *heartbeats.entry(f.sysid).or_default() += 1;
                    // Ask each vehicle for its origin, replying to where it came from.
                    let a = asked.entry(f.sysid).or_default();
                    if *a < 5 && !origins.contains_key(&f.sysid) {
                        *a += 1;
                        let m =
                            command(f.sysid, MavCmd::MAV_CMD_REQUEST_MESSAGE, [49.0, 0., 0., 0., 0., 0., 0.]);
                        seq = seq.wrapping_add(1);
                        gcs.send_to(&encode_v2(255, 190, seq, &m), from).await.expect("send");
                    }
                }
                MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                    origins.insert(f.sysid, Geodetic::from_mavlink(o.latitude, o.longitude, o.altitude));
                }
                _ => {}
            }
        }
    }
    assert_eq!(heartbeats.keys().copied().collect::<Vec<_>>(), vec![1, 2, 3], "{heartbeats:?}");
    assert_eq!(origins.len(), 3, "{origins:?}");
    let o: Vec<Geodetic> = origins.values().copied().collect();
    let frame = NedFrame::new(o[0]);
    for i in 0..3 {
        for j in 0..i {
            let d = (frame.to_ned(o[i]) - frame.to_ned(o[j])).norm();
            assert!(d > 1.0 && d < 50.0, "origins {i} and {j} are {d} m apart");
        }
        // The origin each vehicle reports is the home it was given.
        let h = fleet.handles()[i].home;
        assert!(frame.to_ned(h).metric_distance(&frame.to_ned(o[i])) < 0.05);
    }
    cancel.cancel();
    fleet.join().await;
}

#[tokio::test]
async fn listen_mode_answers_the_gcs_that_spoke_first_and_pilot_takeover_shows() {
    let file = FleetFile {
        vehicles: 1,
        mode: TransportMode::Listen,
        base_port: 0,
        params: Some(fast_params()),
        ..FleetFile::default()
    };
    let cancel = CancellationToken::new();
    let fleet = EmulatedFleet::spawn(file.build().expect("config"), cancel.clone()).await.expect("spawn");
    let h = fleet.handles()[0].clone();
    let gcs = UdpSocket::bind("127.0.0.1:0").await.expect("bind gcs");
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        ..Default::default()
    });
    gcs.send_to(&encode_v2(255, 190, 0, &hb), h.local_addr).await.expect("send");
    let guided =
        command(1, MavCmd::MAV_CMD_DO_SET_MODE, [1.0, copter_mode::GUIDED as f32, 0., 0., 0., 0., 0.]);
    gcs.send_to(&encode_v2(255, 190, 1, &guided), h.local_addr).await.expect("send");
    let mut buf = vec![0u8; 2048];
    let mut acked = false;
    let mut loiter_seen = false;
    let mut took_over = false;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    while !(acked && loiter_seen) && tokio::time::Instant::now() < deadline {
        let Ok(Ok((n, _))) = tokio::time::timeout(Duration::from_millis(500), gcs.recv_from(&mut buf)).await
        else {
            continue;
        };
        for f in Decoder::new().decode(&buf[..n]) {
            match f.message {
                MavMessage::COMMAND_ACK(a) => {
                    assert_eq!(a.result, MavResult::MAV_RESULT_ACCEPTED);
                    acked = true;
                }
                MavMessage::HEARTBEAT(hb) if hb.custom_mode == copter_mode::GUIDED && !took_over => {
                    took_over = true;
                    h.pilot_takeover();
                }
                MavMessage::HEARTBEAT(hb) if took_over && hb.custom_mode == copter_mode::LOITER => {
                    loiter_seen = true
                }
                _ => {}
            }
        }
    }
    assert!(acked && loiter_seen, "acked {acked}, loiter after takeover {loiter_seen}");
    cancel.cancel();
    fleet.join().await;
}

/// Receives for `wall` and returns (fleet time, sysid, message) of every
/// decodable frame, plus the count of datagrams that held none.
async fn listen(
    gcs: &UdpSocket,
    fleet: &EmulatedFleet,
    wall: Duration,
) -> (Vec<(f64, u8, MavMessage)>, usize) {
    let mut out = Vec::new();
    let mut junk = 0;
    let mut buf = vec![0u8; 65_536];
    let end = tokio::time::Instant::now() + wall;
    while tokio::time::Instant::now() < end {
        let Ok(Ok((n, _))) = tokio::time::timeout(Duration::from_millis(200), gcs.recv_from(&mut buf)).await
        else {
            continue;
        };
        let t = fleet.clock().now_s();
        let frames = Decoder::new().decode(&buf[..n]);
        if frames.is_empty() {
            junk += 1;
        }
        for f in frames {
            out.push((t, f.sysid, f.message));
        }
    }
    (out, junk)
}

#[tokio::test]
async fn scheduled_cut_garbage_and_a_crash_with_reboot_show_on_the_wire() {
    use swarmcore::emulator::config::VehicleOverride;
    use swarmcore::emulator::fault::{FaultConfig, FaultEvent};
    let gcs = UdpSocket::bind("127.0.0.1:0").await.expect("bind gcs");
    let file = FleetFile {
        vehicles: 2,
        gcs: gcs.local_addr().expect("addr"),
        base_port: 0,
        // 4x: 12 s of fleet time in 3 s of wall time.
        speedup: 4.0,
        params: Some(fast_params()),
        vehicle: vec![
            VehicleOverride {
                index: 0,
                faults: Some(FaultConfig {
                    garbage_hz: 20.0,
                    events: vec![FaultEvent::Cut { at_s: 3.0, until_s: Some(7.0) }],
                    ..Default::default()
                }),
                ..Default::default()
            },
            VehicleOverride {
                index: 1,
                faults: Some(FaultConfig {
                    events: vec![FaultEvent::Crash { at_s: 3.0, restart_s: Some(7.0) }],
                    ..Default::default()
                }),
                ..Default::default()
            },
        ],
        ..FleetFile::default()
    };
    let cancel = CancellationToken::new();
    let fleet = EmulatedFleet::spawn(file.build().expect("config"), cancel.clone()).await.expect("spawn");
    let (rx, junk) = listen(&gcs, &fleet, Duration::from_millis(3000)).await;
    let beats = |sysid: u8| -> Vec<f64> {
        rx.iter()
            .filter(|(_, s, m)| *s == sysid && matches!(m, MavMessage::HEARTBEAT(_)))
            .map(|x| x.0)
            .collect()
    };
    for sysid in [1u8, 2] {
        let b = beats(sysid);
        assert!(b.iter().any(|t| *t < 3.0), "sysid {sysid} heard before: {b:?}");
        assert!(!b.iter().any(|t| (3.3..6.8).contains(t)), "sysid {sysid} silent in the window: {b:?}");
        assert!(b.iter().any(|t| *t > 7.2), "sysid {sysid} heard again: {b:?}");
    }
    // Garbage only from vehicle 1, about 20 per fleet second outside the cut.
    assert!(junk > 50, "garbage datagrams: {junk}");
    // The rebooted vehicle announces a fresh boot: origin set again, and the
    // state shows it running.
    let texts_after: usize =
        rx.iter().filter(|(t, s, m)| *s == 2 && *t > 7.0 && matches!(m, MavMessage::STATUSTEXT(_))).count();
    assert!(texts_after >= 1, "boot messages after the reboot");
    assert!(fleet.handles()[1].state().running);
    cancel.cancel();
    fleet.join().await;
}
