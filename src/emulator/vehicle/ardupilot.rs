//! The built-in ArduPilot-like autopilot's rules: what ArduCopter 4.7 does
//! where PX4 differs (modes it accepts, arming checks, NAV_TAKEOFF only in
//! GUIDED on the ground, a setpoint on the ground cancelling the takeoff,
//! GUID_TIMEOUT and running a position + velocity target forward).

use super::{ack, Ack, AutopilotParams, EmulatedVehicle, Firmware, GuidedTarget};
use crate::autopilot::copter;
use crate::frame::Vec3;
use crate::quad::QuadTarget;
use mavlink::dialects::ardupilotmega::*;
use mavlink::MessageData;

/// ArduPilot Copter (what a real ArduCopter 4.7 SITL did on the wire).
#[derive(Debug)]
pub(super) struct ArduCopter;

/// The modes DO_SET_MODE may ask for (the rest are refused).
const SETTABLE: [u32; 8] = [
    copter::STABILIZE,
    copter::ALT_HOLD,
    copter::GUIDED,
    copter::LOITER,
    copter::RTL,
    copter::LAND,
    copter::POSHOLD,
    copter::BRAKE,
];

impl Firmware for ArduCopter {
    fn default_params(&self) -> AutopilotParams {
        AutopilotParams::default()
    }

    fn boot_mode(&self) -> u32 {
        copter::STABILIZE
    }

    /// ArduPilot streams only HEARTBEAT until asked (as the real SITL did).
    fn default_interval_s(&self, id: u32) -> Option<f64> {
        match id {
            HEARTBEAT_DATA::ID => Some(1.0),
            _ => None,
        }
    }

    fn refusal(&self) -> MavResult {
        MavResult::MAV_RESULT_FAILED
    }

    fn base_mode(&self, custom_mode: u32) -> MavModeFlag {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if custom_mode != copter::STABILIZE {
            base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        base
    }

    /// DO_SET_MODE with param2 = the mode number.
    fn set_mode(&self, v: &mut EmulatedVehicle, now_s: f64, p: [f32; 7]) -> Ack {
        let m = p[1] as u32;
        if !SETTABLE.contains(&m) {
            return ack(MavResult::MAV_RESULT_FAILED);
        }
        v.enter_mode(now_s, m);
        ack(MavResult::MAV_RESULT_ACCEPTED)
    }

    fn arming_refusal(&self, v: &EmulatedVehicle, now_s: f64) -> Option<Ack> {
        let text = if !v.ekf_ready(now_s) {
            "Arm: Need Position Estimate"
        } else if [copter::RTL, copter::LAND].contains(&v.custom_mode) {
            "Arm: Mode not armable"
        } else {
            return None;
        };
        Some((MavResult::MAV_RESULT_FAILED, vec![(MavSeverity::MAV_SEVERITY_CRITICAL, text.into())]))
    }

    /// NAV_TAKEOFF only in GUIDED, on the ground, with a positive altitude
    /// (param7, above home).
    fn takeoff_alt_m(&self, v: &EmulatedVehicle, param7: f32) -> Option<f64> {
        if v.custom_mode != copter::GUIDED || !v.landed || param7.is_nan() || param7 <= 0.0 {
            return None;
        }
        Some(param7 as f64)
    }

    /// ArduCopter takes off in GUIDED and stays in it.
    fn takeoff_mode(&self) -> Option<u32> {
        None
    }

    /// Still on the ground: a target cancels a pending takeoff and the
    /// copter stays landed (observed on real SITL).
    fn setpoint_on_ground(&self, v: &mut EmulatedVehicle, _target: &QuadTarget) -> bool {
        v.takeoff = None;
        false
    }

    /// GUID_TIMEOUT: a velocity target that old brakes to a stop (and holds
    /// there); a position + velocity target holds where its run forward got.
    fn guided_timers(&self, v: &mut EmulatedVehicle, now_s: f64) {
        if v.custom_mode != copter::GUIDED {
            return;
        }
        let timeout_s = v.spec.params.guid_timeout_s;
        let vel = v.quad.vel;
        let pos = v.quad.pos;
        if let Some(g) = &mut v.guided {
            if !g.braking && now_s - g.updated_s > timeout_s {
                match g.target {
                    QuadTarget::Velocity(_) => {
                        g.target = QuadTarget::Velocity(Vec3::zeros());
                        g.braking = true;
                    }
                    // Where the run-forward target had got to.
                    QuadTarget::PositionVelocity(t, v) => {
                        g.target = QuadTarget::Position(t + v * timeout_s.max(0.0))
                    }
                    QuadTarget::Position(_) => {}
                }
            }
            if g.braking && vel.norm() < 0.1 {
                g.target = QuadTarget::Position(pos);
                g.braking = false;
            }
        }
    }

    /// ArduCopter runs a position + velocity target forward by its velocity
    /// until the next one arrives (up to GUID_TIMEOUT): the recorded real
    /// SITL tracks a 2.5 m/s target with no lag, where holding the target
    /// until the next lagged 0.23 m, and a vehicle behind a cut link keeps
    /// flying as the commander's dead reckoning assumes instead of stopping
    /// short.
    fn guided_target(&self, g: &GuidedTarget, now_s: f64, p: &AutopilotParams) -> QuadTarget {
        match g.target {
            QuadTarget::PositionVelocity(t, v) => {
                let age = (now_s - g.updated_s).clamp(0.0, p.guid_timeout_s.max(0.0));
                QuadTarget::PositionVelocity(t + v * age, v)
            }
            target => target,
        }
    }
}
