//! Link throughput: parse + session update per telemetry frame, and
//! setpoint build + serialize per frame (targets: under 1 us each).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use mavlink::dialects::ardupilotmega::*;
use swarmcore::frame::{Geodetic, Vec3};
use swarmcore::link::session::Target;
use swarmcore::link::{
    build_setpoint_local, encode_v2, Decoder, Encoder, LocalTarget, MavMessage, Session, SessionConfig,
};

fn ready_session() -> Session {
    let mut s = Session::new(SessionConfig::new(1), 0.0);
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 4,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    });
    s.handle_datagram(0.0, &encode_v2(1, 1, 0, &hb));
    let (lat, lon, alt) = Geodetic::new(47.0, 8.0, 400.0).to_mavlink();
    let o = MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
        latitude: lat,
        longitude: lon,
        altitude: alt,
        time_usec: 0,
    });
    s.handle_datagram(0.0, &encode_v2(1, 1, 1, &o));
    s.drain_transmit();
    s.drain_events();
    s
}

fn bench(c: &mut Criterion) {
    let lpos = encode_v2(
        1,
        1,
        2,
        &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: 1000,
            x: 1.0,
            y: 2.0,
            z: -10.0,
            vx: 0.5,
            ..Default::default()
        }),
    );
    let mut dec = Decoder::new();
    c.bench_function("parse LOCAL_POSITION_NED", |b| b.iter(|| black_box(dec.decode(black_box(&lpos)))));

    let mut s = ready_session();
    let mut t = 1.0;
    c.bench_function("parse + session update (LOCAL_POSITION_NED)", |b| {
        b.iter(|| {
            t += 1e-4;
            s.handle_datagram(t, black_box(&lpos));
        })
    });

    let mut enc = Encoder::new(255, 190);
    c.bench_function("setpoint build + serialize", |b| {
        b.iter(|| {
            let m = build_setpoint_local(
                1,
                1,
                12.3,
                LocalTarget::PositionVelocity(Vec3::new(1.0, 2.0, -10.0), Vec3::new(0.5, 0.0, 0.0)),
            );
            if let Ok(m) = m {
                black_box(enc.encode(&m, 0));
            }
        })
    });

    let mut s = ready_session();
    let mut t = 1.0;
    c.bench_function("session send_setpoint (mission frame -> local, serialize)", |b| {
        b.iter(|| {
            t += 1e-4;
            let _ = s.send_setpoint(t, Target::Position(Vec3::new(5.0, 3.0, -10.0)));
            black_box(s.poll_transmit());
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().warm_up_time(std::time::Duration::from_millis(300)).measurement_time(std::time::Duration::from_secs(1));
    targets = bench
}
criterion_main!(benches);
