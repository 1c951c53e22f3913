//! Obstacles and maps in the mission frame's horizontal plane.
//!
//! OWNER: world helper. The signatures below are the contract the controller
//! (`apf`, `swarm`), `sim` and `commander` build against; extend freely, change
//! only with care.

use crate::frame::Vec2;

/// Index of an obstacle in a [`World`] (static or virtual).
pub type ObstacleId = usize;

/// What one obstacle looks like from a query point: the exact closest point
/// of its boundary, the distance to it (0 inside), and the unit direction
/// from the obstacle to the point (well defined inside too: toward the
/// nearest way out).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstacleHit {
    /// Which obstacle.
    pub id: ObstacleId,
    /// Distance from the query point to the obstacle, metres; 0 when inside.
    pub distance_m: f64,
    /// The closest boundary point, mission frame.
    pub closest: Vec2,
    /// Unit vector from the obstacle toward the query point (out of it).
    pub away: Vec2,
    /// True for virtual obstacles (backtracking fills, operator no-fly zones).
    pub is_virtual: bool,
}

/// The obstacles of a mission.
#[derive(Debug, Clone, Default)]
pub struct World {}

impl World {
    /// Every obstacle that blocks flight at `alt_m` metres up (its height is
    /// above `alt_m - clearance`) and lies within `range_m` of `p`, appended
    /// to `out`. Uses the spatial index: cost depends on the obstacles in
    /// range, not on the map's size.
    pub fn obstacles_near(&self, p: Vec2, alt_m: f64, range_m: f64, out: &mut Vec<ObstacleHit>) {
        let _ = (p, alt_m, range_m, out);
    }

    /// Distance from `p` to the nearest blocking obstacle at `alt_m`,
    /// negative inside one, `f64::INFINITY` when there is none.
    pub fn clearance(&self, p: Vec2, alt_m: f64) -> f64 {
        let _ = (p, alt_m);
        f64::INFINITY
    }

    /// Adds a virtual circular obstacle (a backtracking fill, a no-fly zone)
    /// at run time.
    pub fn add_virtual_circle(&mut self, center: Vec2, radius_m: f64) -> ObstacleId {
        let _ = (center, radius_m);
        0
    }
}
