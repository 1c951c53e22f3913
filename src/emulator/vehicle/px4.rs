//! The built-in PX4-like autopilot's rules: what PX4 1.15's commander does
//! where ArduCopter differs (modes it accepts, the OFFBOARD stream rule,
//! arming checks, AUTO.TAKEOFF, lifting off on a climbing setpoint,
//! COM_OF_LOSS_T).

use super::{ack, Ack, AutopilotParams, EmulatedVehicle, Firmware};
use crate::autopilot::px4;
use crate::quad::{QuadParams, QuadTarget};
use mavlink::dialects::ardupilotmega::*;
use mavlink::MessageData;

/// PX4 multicopter (the commander's rules, PX4 1.15 SIH's timings).
#[derive(Debug)]
pub(super) struct Px4;

impl Firmware for Px4 {
    fn default_params(&self) -> AutopilotParams {
        AutopilotParams {
            startup_s: 2.0,
            origin_set_s: 1.0,
            takeoff_spool_s: 0.5,
            land_speed_mps: 0.7,
            quad: QuadParams::PX4,
            prefusion_drift_mps2: Some(0.15),
            ..AutopilotParams::default()
        }
    }

    fn boot_mode(&self) -> u32 {
        px4::HOLD
    }

    /// PX4 streams a few Hz of position and status without being asked.
    fn default_interval_s(&self, id: u32) -> Option<f64> {
        match id {
            HEARTBEAT_DATA::ID => Some(1.0),
            SYS_STATUS_DATA::ID => Some(1.0),
            LOCAL_POSITION_NED_DATA::ID | GLOBAL_POSITION_INT_DATA::ID => Some(0.2),
            HOME_POSITION_DATA::ID => Some(2.0),
            ESTIMATOR_STATUS_DATA::ID => Some(1.0),
            _ => None,
        }
    }

    fn refusal(&self) -> MavResult {
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    }

    fn base_mode(&self, custom_mode: u32) -> MavModeFlag {
        let mut base =
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if custom_mode == px4::OFFBOARD || px4::main_mode(custom_mode) == px4::MAIN_AUTO {
            base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED | MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED;
        } else {
            base |= MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED;
        }
        base
    }

    /// DO_SET_MODE with param2 = main mode, param3 = sub mode. OFFBOARD
    /// needs a setpoint stream first; AUTO.TAKEOFF needs the motors armed.
    fn set_mode(&self, v: &mut EmulatedVehicle, now_s: f64, p: [f32; 7]) -> Ack {
        let main = p[1] as u32;
        let sub = if p[2].is_finite() { p[2] as u32 } else { 0 };
        let m = match (main, sub) {
            (px4::MAIN_MANUAL | px4::MAIN_ALTCTL | px4::MAIN_POSCTL | px4::MAIN_STABILIZED, _) => {
                px4::custom(main, 0)
            }
            (px4::MAIN_AUTO, px4::SUB_TAKEOFF | px4::SUB_LOITER | px4::SUB_RTL | px4::SUB_LAND) => {
                px4::custom(px4::MAIN_AUTO, sub)
            }
            (px4::MAIN_OFFBOARD, _) => px4::OFFBOARD,
            _ => return ack(MavResult::MAV_RESULT_TEMPORARILY_REJECTED),
        };
        if m == px4::OFFBOARD && !offboard_stream_ok(v, now_s) {
            return (
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                vec![(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Switching to Offboard is currently not available".into(),
                )],
            );
        }
        if m == px4::TAKEOFF && !v.armed {
            return ack(MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        }
        v.enter_mode(now_s, m);
        ack(MavResult::MAV_RESULT_ACCEPTED)
    }

    fn arming_refusal(&self, v: &EmulatedVehicle, now_s: f64) -> Option<Ack> {
        if !v.ekf_ready(now_s) {
            return Some((
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                vec![(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Arming denied: Preflight checks failed, position estimate".into(),
                )],
            ));
        }
        None
    }

    /// NAV_TAKEOFF param7 is an AMSL altitude; without one, MIS_TAKEOFF_ALT.
    /// Any mode: the takeoff switches to AUTO.TAKEOFF.
    fn takeoff_alt_m(&self, v: &EmulatedVehicle, param7: f32) -> Option<f64> {
        if param7.is_finite() {
            Some((param7 as f64 - v.home.alt_m).max(1.0))
        } else {
            Some(v.spec.params.px4_takeoff_alt_m)
        }
    }

    fn takeoff_mode(&self) -> Option<u32> {
        Some(px4::TAKEOFF)
    }

    /// On the ground in OFFBOARD, a setpoint that climbs lifts it off.
    fn setpoint_on_ground(&self, v: &mut EmulatedVehicle, target: &QuadTarget) -> bool {
        let climbs = match *target {
            QuadTarget::Position(t) | QuadTarget::PositionVelocity(t, _) => t.z < v.quad.pos.z - 0.3,
            QuadTarget::Velocity(vel) => vel.z < -0.1,
        };
        if climbs {
            v.landed = false;
            v.touchdown_s = None;
        }
        climbs
    }

    /// COM_OF_LOSS_T: OFFBOARD without a setpoint that long falls to Hold.
    fn guided_timers(&self, v: &mut EmulatedVehicle, now_s: f64) {
        if v.custom_mode == px4::OFFBOARD && now_s - v.sp_last_s > v.spec.params.offboard_loss_s {
            v.enter_mode(now_s, px4::HOLD);
            v.text(MavSeverity::MAV_SEVERITY_CRITICAL, "Failsafe activated: no offboard signal");
        }
    }
}

/// PX4 enters OFFBOARD only with a setpoint stream: one within the last
/// 0.5 s and the stream unbroken for at least 0.9 s.
fn offboard_stream_ok(v: &EmulatedVehicle, now_s: f64) -> bool {
    now_s - v.sp_last_s <= 0.5 && v.sp_last_s - v.sp_run_start_s >= 0.9
}
