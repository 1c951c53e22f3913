//! Groups, virtual cores, targets, reconfiguration and local-minimum
//! handling; [`Swarm::tick`] turns one snapshot of every UAV into setpoints.
//!
//! OWNER: controller helper. The signatures below are the contract `sim`,
//! `commander` and `api` build against; extend freely, change only with care.

use crate::frame::{Vec2, Vec3};
use crate::world::World;
use serde::{Deserialize, Serialize};

/// A UAV's identity in the swarm. In the commander it is the vehicle's
/// MAVLink sysid (one network) or a fleet-wide number (several networks).
pub type UavId = u32;
/// A group's identity; stable for the group's life, never reused.
pub type GroupId = u32;

/// One UAV as the controller sees it: mission frame, NED metres and m/s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UavState {
    /// Which UAV.
    pub id: UavId,
    /// Position, mission frame NED (z down: altitude is `-pos.z`).
    pub pos: Vec3,
    /// Velocity, mission frame NED.
    pub vel: Vec3,
}

/// The four force terms of the paper acting on one UAV this tick (horizontal).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Forces {
    /// Goal attraction, (mu_p + mu_t) scaled (eq. 28).
    pub attraction: Vec2,
    /// Obstacle repulsion (eq. 23-26).
    pub obstacle: Vec2,
    /// Inter-UAV repulsion (eq. 17-20).
    pub uav: Vec2,
    /// Virtual-core attraction (eq. 12-13).
    pub core: Vec2,
}

/// What the controller asks one UAV to do: a position a short lead ahead and
/// a velocity feed-forward, mission frame (type_mask position + velocity).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Setpoint {
    /// Which UAV.
    pub id: UavId,
    /// Target position, mission frame NED.
    pub pos: Vec3,
    /// Velocity feed-forward, mission frame NED.
    pub vel: Vec3,
    /// The force terms that produced it, for logs and plots.
    pub forces: Forces,
}

/// Errors of the reconfiguration operations, worded for an operator.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SwarmError {
    /// No UAV with that id is known to the swarm.
    #[error("unknown UAV {0}")]
    UnknownUav(UavId),
    /// The UAV has failed (lost link) and cannot be commanded.
    #[error("UAV {0} has failed")]
    UavFailed(UavId),
    /// No group with that id.
    #[error("unknown group {0}")]
    UnknownGroup(GroupId),
    /// A target or parameter is not usable.
    #[error("{0}")]
    Invalid(String),
}

/// The swarm: every group, its core and its target, and the world it flies in.
#[derive(Debug, Clone)]
pub struct Swarm {
    world: World,
}

impl Swarm {
    /// The world (static and virtual obstacles) the swarm flies in.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// One control tick: `states` is a snapshot of every live UAV at time
    /// `t_s` seconds; returns one setpoint per UAV under control.
    pub fn tick(&mut self, states: &[UavState], t_s: f64) -> Vec<Setpoint> {
        let _ = (states, t_s);
        Vec::new()
    }

    /// A UAV has failed (lost link, crash): it leaves its group, which
    /// regroups around the rest on the next tick.
    pub fn fail(&mut self, uav: UavId) -> Result<(), SwarmError> {
        Err(SwarmError::UnknownUav(uav))
    }

    /// A UAV joins `group` (or the nearest group when `None`).
    pub fn join(&mut self, uav: UavId, group: Option<GroupId>) -> Result<GroupId, SwarmError> {
        let _ = group;
        Err(SwarmError::UnknownUav(uav))
    }

    /// Sends `uavs` to `target`: they leave their groups and form a new group
    /// with its own core.
    pub fn dispatch(&mut self, uavs: &[UavId], target: Vec2) -> Result<GroupId, SwarmError> {
        let _ = (uavs, target);
        Err(SwarmError::Invalid("not implemented".into()))
    }

    /// A UAV leaves the swarm under control (operator release, preemption).
    pub fn release(&mut self, uav: UavId) -> Result<(), SwarmError> {
        Err(SwarmError::UnknownUav(uav))
    }

    /// Gives `group` a new target.
    pub fn set_target(&mut self, group: GroupId, target: Vec2) -> Result<(), SwarmError> {
        let _ = target;
        Err(SwarmError::UnknownGroup(group))
    }
}
