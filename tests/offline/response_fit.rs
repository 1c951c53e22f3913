//! The built-in autopilots' vehicle model against the real flight stacks:
//! the setpoints recorded in `tests/data/response/` (real ArduCopter 4.7
//! SITL and PX4 v1.15 SIH, driven by `sitl/harness/record_response.py` as
//! the commander drives a vehicle) are replayed into the built-in
//! autopilot's quadrotor (`AutopilotParams::for_autopilot(..).quad`, at its
//! physics step), and the response figures must match the recorded ones:
//! time to 90 % of the 20 m step and its overshoot within 10 %, the lag
//! behind a target moving at 2.5 m/s within 0.25 m, and the overshoot when
//! that target stops within 15 %.

use std::path::{Path, PathBuf};

use swarmcore::autopilot::Autopilot;
use swarmcore::commander::config::{live_response_lag_s, MissionConfig, SEPARATION_MARGIN_M};
use swarmcore::emulator::vehicle::AutopilotParams;
use swarmcore::frame::Vec3;
use swarmcore::quad::{Quad, QuadParams, QuadTarget};
use swarmcore::swarm::ControllerParams;

/// One LOCAL_POSITION_NED of a recording with the setpoint then in force,
/// relative to the hover point at the start of the phase.
#[derive(Debug, Clone, Copy)]
struct Row {
    t_s: f64,
    mask: u16,
    sp: Vec3,
    sp_v: Vec3,
    pos: Vec3,
}

fn load(name: &str) -> Vec<Row> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/response").join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    assert_eq!(header, "t_s,mask,sp_n,sp_e,sp_d,sp_vn,sp_ve,sp_vd,n,e,d,vn,ve,vd", "{name}: header");
    lines
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|x| x.parse().unwrap_or(f64::NAN)).collect();
            assert_eq!(f.len(), 14, "{name}: {l}");
            Row {
                t_s: f[0],
                mask: f[1] as u16,
                sp: Vec3::new(f[2], f[3], f[4]),
                sp_v: Vec3::new(f[5], f[6], f[7]),
                pos: Vec3::new(f[8], f[9], f[10]),
            }
        })
        .collect()
}

/// The model's trajectory (time, position) under the recorded setpoints,
/// each in force from the sample that first carries it, handled as the
/// built-in autopilot does: PX4 holds a setpoint until the next, ArduCopter
/// runs a position + velocity target forward by its velocity.
fn replay(rows: &[Row], autopilot: Autopilot) -> Vec<(f64, Vec3)> {
    let params = AutopilotParams::for_autopilot(autopilot);
    let dt = params.physics_dt_s;
    let mut q = Quad::new(params.quad, Vec3::zeros());
    let end = rows.last().map_or(0.0, |r| r.t_s);
    let mut out = Vec::new();
    let mut i = 0;
    let mut since = rows.first().map_or(0.0, |r| r.t_s);
    let steps = (end / dt).ceil() as usize;
    for k in 0..steps {
        let t = k as f64 * dt;
        while i + 1 < rows.len() && rows[i + 1].t_s <= t {
            i += 1;
            if rows[i].sp != rows[i - 1].sp || rows[i].sp_v != rows[i - 1].sp_v {
                since = rows[i].t_s;
            }
        }
        let r = rows[i];
        let target = match r.mask {
            3576 => QuadTarget::Position(r.sp),
            3520 if autopilot == Autopilot::ArduPilot => {
                let age = (t - since).clamp(0.0, params.guid_timeout_s);
                QuadTarget::PositionVelocity(r.sp + r.sp_v * age, r.sp_v)
            }
            3520 => QuadTarget::PositionVelocity(r.sp, r.sp_v),
            m => panic!("type_mask {m} is not one the commander sends"),
        };
        q.step(&target, dt);
        out.push((t + dt, q.pos));
    }
    out
}

/// Response figures of one autopilot (real or model).
#[derive(Debug, Clone, Copy)]
struct Figures {
    /// Time to 90 % of the 20 m step, s.
    t90_s: f64,
    /// Peak past the step's target, m.
    overshoot_m: f64,
    /// Mean lag behind the target moving at 2.5 m/s (2.5 t - north), 10-20 s, m.
    lag_m: f64,
    /// Peak past the moving target's final point after it stops at 20 s, m.
    stop_overshoot_m: f64,
}

fn figures(step: &[(f64, Vec3)], moving: &[(f64, Vec3)]) -> Figures {
    let t90_s = step.iter().find(|(_, p)| p.x >= 18.0).map_or(f64::INFINITY, |(t, _)| *t);
    let overshoot_m = step.iter().map(|(_, p)| p.x).fold(f64::NEG_INFINITY, f64::max) - 20.0;
    let lags: Vec<f64> =
        moving.iter().filter(|(t, _)| (10.0..20.0).contains(t)).map(|(t, p)| 2.5 * t - p.x).collect();
    assert!(lags.len() > 20, "too few samples between 10 and 20 s");
    let lag_m = lags.iter().sum::<f64>() / lags.len() as f64;
    let stop_overshoot_m =
        moving.iter().filter(|(t, _)| *t >= 20.0).map(|(_, p)| p.x).fold(f64::NEG_INFINITY, f64::max) - 50.0;
    Figures { t90_s, overshoot_m, lag_m, stop_overshoot_m }
}

fn compare(autopilot: Autopilot, name: &str) -> (Figures, Figures) {
    let step = load(&format!("{name}-step.csv"));
    let moving = load(&format!("{name}-moving.csv"));
    let real = figures(
        &step.iter().map(|r| (r.t_s, r.pos)).collect::<Vec<_>>(),
        &moving.iter().map(|r| (r.t_s, r.pos)).collect::<Vec<_>>(),
    );
    let model = figures(&replay(&step, autopilot), &replay(&moving, autopilot));
    eprintln!(
        "| {name} real | {:.2} | {:.2} ({:.1} %) | {:.2} | {:.2} |",
        real.t90_s,
        real.overshoot_m,
        real.overshoot_m / 0.2,
        real.lag_m,
        real.stop_overshoot_m
    );
    eprintln!(
        "| {name} built-in | {:.2} | {:.2} ({:.1} %) | {:.2} | {:.2} |",
        model.t90_s,
        model.overshoot_m,
        model.overshoot_m / 0.2,
        model.lag_m,
        model.stop_overshoot_m
    );
    (real, model)
}

fn check(autopilot: Autopilot, name: &str) {
    let (real, model) = compare(autopilot, name);
    let within = |a: f64, b: f64, rel: f64| (a - b).abs() <= rel * b.abs();
    assert!(within(model.t90_s, real.t90_s, 0.10), "{name}: t90 {model:?} vs real {real:?}");
    assert!(
        within(model.overshoot_m, real.overshoot_m, 0.10),
        "{name}: overshoot {model:?} vs real {real:?}"
    );
    assert!((model.lag_m - real.lag_m).abs() <= 0.25, "{name}: moving lag {model:?} vs real {real:?}");
    assert!(
        within(model.stop_overshoot_m, real.stop_overshoot_m, 0.15),
        "{name}: stop overshoot {model:?} vs real {real:?}"
    );
}

#[test]
fn ardupilot_like_vehicle_responds_as_real_arducopter() {
    check(Autopilot::ArduPilot, "ardupilot");
}

#[test]
fn px4_like_vehicle_responds_as_real_px4() {
    check(Autopilot::Px4, "px4");
}

#[test]
fn recordings_are_what_the_commander_sends() {
    // 10 Hz setpoints, the commander's two masks, the step 20 m north and the
    // moving target at 2.5 m/s: the figures above are about those.
    for name in ["ardupilot", "px4"] {
        let step = load(&format!("{name}-step.csv"));
        assert!(step.iter().all(|r| r.mask == 3576 && (r.sp.x - 20.0).abs() < 1e-3), "{name} step");
        let moving = load(&format!("{name}-moving.csv"));
        assert!(moving.iter().all(|r| r.mask == 3520), "{name} moving mask");
        assert!(
            moving.iter().filter(|r| r.t_s < 19.9).all(|r| (r.sp_v.x - 2.5).abs() < 1e-3),
            "{name} moving feed-forward"
        );
        assert!(step.len() > 200 && moving.len() > 300, "{name}: samples");
    }
}

#[test]
fn jerk_cap_ramps_the_acceleration() {
    let params = QuadParams { max_jerk_mps3: Some(2.0), ..QuadParams::default() };
    let mut q = Quad::new(params, Vec3::zeros());
    let t = QuadTarget::Velocity(Vec3::new(5.0, 0.0, 0.0));
    let mut last = Vec3::zeros();
    for _ in 0..100 {
        q.step(&t, 0.02);
        assert!((q.acc - last).norm() <= 2.0 * 0.02 + 1e-9, "{:?} -> {:?}", last, q.acc);
        assert!(q.acc.norm() <= params.max_accel_mps2 + 1e-9);
        last = q.acc;
    }
    // Without the cap the first step already accelerates at the limit.
    let mut free = Quad::new(QuadParams::default(), Vec3::zeros());
    free.step(&t, 0.02);
    assert!(free.acc.norm() > 1.0, "{:?}", free.acc);
}

#[test]
fn square_root_loop_asks_for_sqrt_2_a_d_far_from_the_target() {
    let params = QuadParams { sqrt_decel_mps2: Some(2.0), max_speed_mps: 50.0, ..QuadParams::default() };
    let q = Quad::new(params, Vec3::zeros());
    // linear up to a / k^2 = 2 m; beyond, sqrt(2 a (e - 1)).
    let v = q.commanded_velocity(&QuadTarget::Position(Vec3::new(9.0, 0.0, -1.0)));
    assert!((v.x - (2.0 * 2.0 * 8.0f64).sqrt()).abs() < 1e-12, "{v:?}");
    assert!((v.z + 1.0).abs() < 1e-12, "vertical stays linear: {v:?}");
    let near = q.commanded_velocity(&QuadTarget::Position(Vec3::new(1.5, 0.0, 0.0)));
    assert!((near.x - 1.5).abs() < 1e-12, "{near:?}");
}

#[test]
fn braking_lag_of_the_fitted_vehicles_exceeds_the_offline_quads() {
    let offline = QuadParams::default().braking_lag_s(3.0, 2.5);
    assert!(offline > 0.0 && offline < 0.4, "offline quad {offline}");
    for p in [QuadParams::ARDUCOPTER, QuadParams::PX4] {
        let lag = p.braking_lag_s(3.0, 2.5);
        assert!(lag > offline && lag < 3.0, "{p:?}: {lag}");
    }
}

#[test]
fn live_flight_brakes_for_the_fitted_vehicles_and_the_safety_distance() {
    let text = "[mission]\nname = \"cfg\"\n\n[safety]\nmin_separation_m = 3.0\n\n[[groups]]\nid = 0\n\
                target = [50.0, 50.0]\n\n[[vehicles]]\nsysid = 1\nendpoint = \"udpin:127.0.0.1:14550\"\n";
    let mut cfg = match MissionConfig::parse(text, Path::new("m.toml")) {
        Ok(c) => c,
        Err(e) => panic!("{e}"),
    };
    let offline = ControllerParams::default();
    let lag = live_response_lag_s(cfg.controller.a_max_mps2, cfg.controller.v_max_mps);
    assert!(lag > offline.response_lag_s, "live lag {lag} vs offline {}", offline.response_lag_s);
    assert_eq!(cfg.controller.response_lag_s, lag);
    assert_eq!(cfg.controller.min_separation_m, 3.0 + SEPARATION_MARGIN_M);
    // The demo swaps a paper scenario's controller (2 m, 0.3 s) in afterwards:
    // the floors must hold again, or it brakes for 2 m while breaches count under 3 m.
    cfg.controller = offline.clone();
    cfg.apply_safety_to_controller();
    assert_eq!(cfg.controller.min_separation_m, 3.0 + SEPARATION_MARGIN_M);
    assert_eq!(cfg.controller.response_lag_s, live_response_lag_s(offline.a_max_mps2, offline.v_max_mps));
    // A stop the brake plans for covers at least what either fitted vehicle
    // flies after the setpoint drops to zero.
    for p in [QuadParams::ARDUCOPTER, QuadParams::PX4] {
        for c in [1.0, 2.0, cfg.controller.v_max_mps] {
            let mut q = Quad::new(p, Vec3::zeros());
            q.vel = Vec3::new(c, 0.0, 0.0);
            for _ in 0..1000 {
                q.step(&QuadTarget::Velocity(Vec3::zeros()), 0.01);
                if q.vel.x <= 0.0 {
                    break;
                }
            }
            let a = cfg.controller.a_max_mps2;
            let budget = c * cfg.controller.response_lag_s + c * c / (2.0 * a);
            assert!(q.pos.x <= budget + 1e-9, "{p:?} from {c} m/s: {} m > {budget} m", q.pos.x);
        }
    }
}
