//! The swarm's public data: UAV states and setpoints, the force terms,
//! groups to create, phases and standings, snapshots, and the errors of the
//! reconfiguration operations. Plain data with no behaviour, apart so that
//! every other file (and `sim`, `commander`, `api`) shares one vocabulary.

use crate::frame::{Vec2, Vec3};
use crate::world::ObstacleId;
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
    /// Goal attraction, (mu_p + mu_t) scaled (eq. 28), with the stall nudge.
    pub attraction: Vec2,
    /// Obstacle repulsion (eq. 23-26).
    pub obstacle: Vec2,
    /// Inter-UAV repulsion (eq. 17-20).
    pub uav: Vec2,
    /// Virtual-core attraction (eq. 12-13).
    pub core: Vec2,
}

impl Forces {
    /// The resultant of the four terms.
    pub fn total(&self) -> Vec2 {
        self.attraction + self.obstacle + self.uav + self.core
    }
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

/// A group to create: who is in it, where it goes and how high it flies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupSpec {
    /// Its UAVs (unknown ids are registered).
    pub members: Vec<UavId>,
    /// Target, mission frame `[north, east]` metres.
    pub target: Vec2,
    /// Cruise altitude, metres up.
    pub cruise_alt_m: f64,
}

/// What a group is doing, for logs, plots and the HTTP status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GroupPhase {
    /// Some member is still converging on the core (take-off, join).
    Forming,
    /// In formation, making progress.
    Cruising,
    /// Little net progress toward the target over the stall window (mu_t grows).
    Stalled,
    /// Backing off along the members' trails after placing a fill.
    Backtracking,
    /// Every live member is within the arrival radius of the target.
    Arrived,
}

/// A UAV's standing in the swarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UavStatus {
    /// Seen (or registered) but in no group: gets no setpoints.
    Idle,
    /// In a group, under control.
    Active,
    /// Failed (lost link, crash): never commanded again.
    Failed,
    /// Released by the operator or preempted: gets no setpoints until it joins.
    Released,
}

/// How [`Swarm::tick`] computes the inter-UAV terms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TickMethod {
    /// Neighbour grid for repulsion, virtual core for attraction: O(N).
    #[default]
    VirtualCore,
    /// Every pair for repulsion, virtual core for attraction: O(N^2), the
    /// reference the grid is tested against.
    AllPairs,
    /// The paper's way: every pair for repulsion and the pairwise springs of
    /// eq. 10-11 for attraction, O(N^2). For tests and the benchmark.
    Paper,
}

/// A backtracking fill placed by the swarm (a virtual obstacle).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Fill {
    /// Its obstacle in the world.
    pub obstacle: ObstacleId,
    /// Centre, mission frame.
    pub center: Vec2,
    /// Radius R1, metres.
    pub radius_m: f64,
    /// The group whose stall placed it.
    pub group: GroupId,
    /// When, seconds.
    pub t_s: f64,
}

/// One group as logs and the HTTP status show it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GroupSnapshot {
    /// Group id.
    pub id: GroupId,
    /// Live members, ascending.
    pub members: Vec<UavId>,
    /// Members not yet in formation (joining): pulled to the core, not pulling it.
    pub joining: Vec<UavId>,
    /// Virtual core (centroid of the members in formation), mission frame.
    pub core: Vec2,
    /// Target, mission frame.
    pub target: Vec2,
    /// Cruise altitude, metres up.
    pub cruise_alt_m: f64,
    /// Disturbance weight mu_t (eq. 28-29).
    pub mu_t: f64,
    /// What it is doing.
    pub phase: GroupPhase,
    /// Fills this group's stalls placed.
    pub fills_placed: u32,
    /// How far beyond its target its formation settles, metres (0 for the
    /// paper's group sizes; its spread, `ControllerParams::formation_spread_m`,
    /// grown where obstacles take part of that disc): its members have
    /// arrived within `arrival_radius_m` beyond it.
    pub arrival_spread_m: f64,
}

/// One UAV's membership.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct UavSnapshot {
    /// UAV id.
    pub id: UavId,
    /// Its group, if any.
    pub group: Option<GroupId>,
    /// Standing.
    pub status: UavStatus,
    /// Whether it counts toward its group's core.
    pub in_formation: bool,
}

/// The swarm's state for logs and the commander's HTTP status.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SwarmSnapshot {
    /// Time of the last tick, seconds (None before the first).
    pub t_s: Option<f64>,
    /// Every group, ascending id.
    pub groups: Vec<GroupSnapshot>,
    /// Every known UAV, ascending id.
    pub uavs: Vec<UavSnapshot>,
    /// Every fill placed, in order.
    pub fills: Vec<Fill>,
    /// Fills considered and refused (would cover the goal, seal the only
    /// corridor, or exceed the caps).
    pub fills_refused: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forces_total_is_the_sum_of_the_four_terms() {
        let f = Forces {
            attraction: Vec2::new(1.0, 0.0),
            obstacle: Vec2::new(0.0, 2.0),
            uav: Vec2::new(-4.0, 0.0),
            core: Vec2::new(0.0, -8.0),
        };
        assert_eq!(f.total(), Vec2::new(-3.0, -6.0));
    }

    #[test]
    fn group_spec_refuses_unknown_fields_and_phases_are_lowercase() {
        let ok = r#"{"members":[1,2],"target":[10.0,5.0],"cruise_alt_m":15.0}"#;
        let spec: GroupSpec = serde_json::from_str(ok).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(spec.members, vec![1, 2]);
        let typo = r#"{"members":[1],"target":[0.0,0.0],"cruise_alt":15.0,"cruise_alt_m":15.0}"#;
        assert!(serde_json::from_str::<GroupSpec>(typo).is_err());
        let phase = serde_json::to_string(&GroupPhase::Backtracking).unwrap_or_default();
        assert_eq!(phase, "\"backtracking\"");
        assert_eq!(SwarmError::UnknownUav(7).to_string(), "unknown UAV 7");
    }
}
