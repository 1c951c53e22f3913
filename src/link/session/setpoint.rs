//! Setpoints and our heartbeat as MAVLink messages: SET_POSITION_TARGET_LOCAL_NED, never a NaN sent.

use mavlink::dialects::ardupilotmega::{
    MavAutopilot, MavFrame, MavModeFlag, MavState, MavType, PositionTargetTypemask, HEARTBEAT_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};

use super::super::codec::MavMessage;
use crate::frame::Vec3;

/// type_mask for a position-only target (bits = ignore): 0x0DF8.
pub const TYPE_MASK_POSITION: u16 = 3576;
/// type_mask for a velocity-only target: 0x0DC7.
pub const TYPE_MASK_VELOCITY: u16 = 3527;
/// type_mask for position + velocity feed-forward: 0x0DC0.
pub const TYPE_MASK_POSITION_VELOCITY: u16 = 3520;

/// A setpoint in the mission frame (NED metres, m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// Go to and hold a position.
    Position(Vec3),
    /// Fly a velocity (ArduPilot stops after GUID_TIMEOUT without a new one).
    Velocity(Vec3),
    /// Position with a velocity feed-forward.
    PositionVelocity(Vec3, Vec3),
}

/// Why a setpoint was not sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SetpointError {
    /// A used field is NaN or infinite.
    #[error("setpoint has a non-finite value in a used field")]
    NonFinite,
    /// The vehicle's EKF origin is not known yet, so the mission frame cannot
    /// be mapped to its local frame.
    #[error("EKF origin not known yet")]
    NoOrigin,
    /// The vehicle left the swarm (someone else changed its mode).
    #[error("vehicle preempted: mode changed by someone else")]
    Preempted,
}

/// A target in the vehicle's own local NED frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LocalTarget {
    /// Position, metres.
    Position(Vec3),
    /// Velocity, m/s.
    Velocity(Vec3),
    /// Position with velocity feed-forward.
    PositionVelocity(Vec3, Vec3),
}

/// Builds SET_POSITION_TARGET_LOCAL_NED for (sysid, compid): MAV_FRAME_LOCAL_NED,
/// type_mask 3576 / 3527 / 3520, time_boot_ms = ms since swarmcore started,
/// and never a NaN or infinity in a used field (ignored fields are 0).
pub fn build_setpoint_local(
    sysid: u8,
    compid: u8,
    now_s: f64,
    target: LocalTarget,
) -> Result<MavMessage, SetpointError> {
    let (p, v, mask) = match target {
        LocalTarget::Position(p) => (p, Vec3::zeros(), TYPE_MASK_POSITION),
        LocalTarget::Velocity(v) => (Vec3::zeros(), v, TYPE_MASK_VELOCITY),
        LocalTarget::PositionVelocity(p, v) => (p, v, TYPE_MASK_POSITION_VELOCITY),
    };
    let f = |x: f64| x as f32;
    let all = [f(p.x), f(p.y), f(p.z), f(v.x), f(v.y), f(v.z)];
    if !all.iter().all(|x| x.is_finite()) {
        return Err(SetpointError::NonFinite);
    }
    Ok(MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: (now_s.max(0.0) * 1000.0) as u32,
        x: all[0],
        y: all[1],
        z: all[2],
        vx: all[3],
        vy: all[4],
        vz: all[5],
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_retain(mask),
        target_system: sysid,
        target_component: compid,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    }))
}

/// Our HEARTBEAT: MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, active.
pub fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_setpoint_carries_its_mask_and_boot_time_and_never_a_nan() {
        let p = Vec3::new(1.0, 2.0, -3.0);
        let Ok(MavMessage::SET_POSITION_TARGET_LOCAL_NED(m)) =
            build_setpoint_local(7, 1, 12.3456, LocalTarget::PositionVelocity(p, Vec3::new(0.5, 0.0, 0.0)))
        else {
            panic!("a finite target builds");
        };
        assert_eq!((m.target_system, m.target_component, m.time_boot_ms), (7, 1, 12_345));
        assert_eq!(m.type_mask.bits(), TYPE_MASK_POSITION_VELOCITY);
        assert_eq!((m.x, m.y, m.z, m.vx), (1.0, 2.0, -3.0, 0.5));
        let Ok(MavMessage::SET_POSITION_TARGET_LOCAL_NED(m)) =
            build_setpoint_local(7, 1, -1.0, LocalTarget::Velocity(Vec3::new(0.0, 1.0, 0.0)))
        else {
            panic!("a finite target builds");
        };
        assert_eq!((m.type_mask.bits(), m.time_boot_ms, m.x), (TYPE_MASK_VELOCITY, 0, 0.0));
        for bad in [f64::NAN, f64::INFINITY, 1e300] {
            let r = build_setpoint_local(7, 1, 0.0, LocalTarget::Position(Vec3::new(bad, 0.0, 0.0)));
            assert_eq!(r.err(), Some(SetpointError::NonFinite), "{bad}");
        }
    }
}
