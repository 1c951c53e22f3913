//! The boundary between the mission logic and the link: what the mission
//! needs from the vehicles, as a trait, implemented for the link's sans-I/O
//! [`Session`]s. Whatever carries the bytes (the link's socket tasks, a test
//! pipe), the mission drives the same sessions, so its logic is testable
//! with no socket.

use crate::frame::NedFrame;
use crate::link::session::{
    FenceSpec, OperationError, Session, SessionEvent, SetpointError, Target, VehicleState,
};
use std::collections::BTreeMap;

/// Why the vehicles could not do what the mission asked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VehicleError {
    /// No vehicle with that sysid is configured.
    #[error("no vehicle {0}")]
    Unknown(u8),
    /// The operation could not start (its later failure comes as
    /// [`SessionEvent::OperationFinished`]).
    #[error(transparent)]
    Operation(#[from] OperationError),
    /// The setpoint was not sent.
    #[error(transparent)]
    Setpoint(#[from] SetpointError),
}

/// What the mission asks of the vehicles. Every call takes the mission
/// time `now_s` (the sessions' clock).
pub trait Vehicles {
    /// The sysids known (configured).
    fn sysids(&self) -> Vec<u8>;
    /// Runs the link timers (link monitor, command retries, operations).
    fn poll(&mut self, now_s: f64);
    /// A snapshot of one vehicle.
    fn state(&self, sysid: u8, now_s: f64) -> Option<VehicleState>;
    /// The events since the last call, per vehicle.
    fn drain_events(&mut self) -> Vec<(u8, SessionEvent)>;
    /// Sets the common mission frame on every vehicle.
    fn set_mission_frame(&mut self, frame: NedFrame);
    /// Puts `fence` on every vehicle itself (each while on the ground);
    /// where that stands is in its state.
    fn carry_fence(&mut self, now_s: f64, fence: &FenceSpec);
    /// Arms and takes off to `alt_m` above home.
    fn launch(&mut self, sysid: u8, now_s: f64, alt_m: f64) -> Result<(), VehicleError>;
    /// Takes a vehicle already flying under control where it is (GUIDED /
    /// OFFBOARD), never arming or taking off; refused when it is not flying.
    fn take_control(&mut self, sysid: u8, now_s: f64) -> Result<(), VehicleError>;
    /// Hold mode (ArduPilot LOITER, PX4 AUTO.LOITER).
    fn hold_mode(&mut self, sysid: u8, now_s: f64) -> Result<(), VehicleError>;
    /// Land here.
    fn land(&mut self, sysid: u8, now_s: f64) -> Result<(), VehicleError>;
    /// Return to launch.
    fn rtl(&mut self, sysid: u8, now_s: f64) -> Result<(), VehicleError>;
    /// Force-disarms, in the air too (the operator's kill: it falls).
    fn kill(&mut self, sysid: u8, now_s: f64) -> Result<(), VehicleError>;
    /// Lets a recovered vehicle be commanded again (operator's or config's call).
    fn rejoin(&mut self, sysid: u8);
    /// Streams one mission-frame setpoint.
    fn setpoint(&mut self, sysid: u8, now_s: f64, target: Target) -> Result<(), VehicleError>;
    /// One GCS heartbeat to every vehicle (the loop calls it at 1 Hz).
    fn gcs_heartbeat(&mut self, now_s: f64);
}

impl Vehicles for BTreeMap<u8, Session> {
    fn sysids(&self) -> Vec<u8> {
        self.keys().copied().collect()
    }
    fn poll(&mut self, now_s: f64) {
        for s in self.values_mut() {
            s.poll(now_s);
        }
    }
    fn state(&self, sysid: u8, now_s: f64) -> Option<VehicleState> {
        self.get(&sysid).map(|s| s.state(now_s))
    }
    fn drain_events(&mut self) -> Vec<(u8, SessionEvent)> {
        let mut out = Vec::new();
        for (id, s) in self.iter_mut() {
            out.extend(s.drain_events().into_iter().map(|e| (*id, e)));
        }
        out
    }
    fn set_mission_frame(&mut self, frame: NedFrame) {
        for s in self.values_mut() {
            s.set_mission_frame(frame);
        }
    }
    fn carry_fence(&mut self, now_s: f64, fence: &FenceSpec) {
        for s in self.values_mut() {
            s.set_fence(now_s, fence.clone());
        }
    }
    fn launch(&mut self, sysid: u8, now_s: f64, alt_m: f64) -> Result<(), VehicleError> {
        self.get_mut(&sysid).ok_or(VehicleError::Unknown(sysid))?.launch(now_s, alt_m).map_err(Into::into)
    }
    fn take_control(&mut self, sysid: u8, now_s: f64) -> Result<(), VehicleError> {
        self.get_mut(&sysid).ok_or(VehicleError::Unknown(sysid))?.take_control(now_s).map_err(Into::into)
    }
    fn hold_mode(&mut self, sysid: u8, now_s: f64) -> Result<(), VehicleError> {
        self.get_mut(&sysid).ok_or(VehicleError::Unknown(sysid))?.hold(now_s).map_err(Into::into)
    }
    fn land(&mut self, sysid: u8, now_s: f64) -> Result<(), VehicleError> {
        self.get_mut(&sysid).ok_or(VehicleError::Unknown(sysid))?.land(now_s).map_err(Into::into)
    }
    fn rtl(&mut self, sysid: u8, now_s: f64) -> Result<(), VehicleError> {
        self.get_mut(&sysid).ok_or(VehicleError::Unknown(sysid))?.rtl(now_s).map_err(Into::into)
    }
    fn kill(&mut self, sysid: u8, now_s: f64) -> Result<(), VehicleError> {
        self.get_mut(&sysid).ok_or(VehicleError::Unknown(sysid))?.disarm(now_s, true).map_err(Into::into)
    }
    fn rejoin(&mut self, sysid: u8) {
        if let Some(s) = self.get_mut(&sysid) {
            s.rejoin();
        }
    }
    fn setpoint(&mut self, sysid: u8, now_s: f64, target: Target) -> Result<(), VehicleError> {
        self.get_mut(&sysid)
            .ok_or(VehicleError::Unknown(sysid))?
            .send_setpoint(now_s, target)
            .map_err(Into::into)
    }
    fn gcs_heartbeat(&mut self, now_s: f64) {
        for s in self.values_mut() {
            s.send_gcs_heartbeat(now_s);
        }
    }
}
