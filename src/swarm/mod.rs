//! Groups, virtual cores, targets, reconfiguration and local-minimum
//! handling; [`Swarm::tick`] turns one snapshot of every UAV into setpoints.
//! The signatures here are the contract `sim`, `commander` and `api` build
//! against.
//!
//! One tick, for N UAVs in k groups, costs O(N) (a counting sort builds the
//! neighbour grid; only a swarm too spread out for a dense grid sorts, O(N
//! log N)): each group's virtual core is one centroid, every UAV looks only
//! at the UAVs of the grid cells around it (cell = the widest reach of the
//! repulsion and the pair brake, query clipped to the farthest neighbour
//! that can matter this tick; each pair evaluated once for both of its
//! UAVs) and at the obstacles the world's spatial index returns in range.
//! The paper's all-pairs form is kept behind [`TickMethod`] as the
//! reference.
//!
//! One concept a file, each a section of docs/MODEL.md: `types` (the
//! public data), `events` (what the swarm did, drained with
//! [`Swarm::poll_event`]), `tick` (one tick as named stages), `grid` (the neighbour
//! grid and the pair pass: repulsion between UAVs, eq. 17-20), `pairs` (the
//! pair terms' arithmetic, in batches), `threads` (when a tick splits over
//! two threads, to the same bits), `table`
//! (every known UAV), `group` (a group's stall, disturbance, fill and
//! backtrack logic: local minima, eq. 29 and Section III-E), `minimum` (the
//! local-minimum geometry), `motion` (the output law and the brake: step
//! constraints and output, eq. 30-36), `reconfigure` (groups formed, joined,
//! dispatched, released, re-clustered), [`kmeans`] (eq. 14-16), [`params`]
//! and [`wavefront`].

mod events;
mod grid;
mod group;
pub mod kmeans;
mod minimum;
mod motion;
mod pairs;
pub mod params;
mod reconfigure;
mod table;
mod threads;
mod tick;
mod types;
pub mod wavefront;

pub use events::{SwarmEvent, MAX_QUEUED_EVENTS};
pub use minimum::obstacle_coverage;
pub use motion::{brake, output_velocity, stopping_speed};
pub use params::{ControllerParams, PAPER_GROUP_MAX};
pub use types::{
    Fill, Forces, GroupId, GroupPhase, GroupSnapshot, GroupSpec, Setpoint, SwarmError, SwarmSnapshot,
    TickMethod, UavId, UavSnapshot, UavState, UavStatus,
};

use crate::world::World;
use events::EventQueue;
use grid::NeighbourGrid;
use group::Group;
use std::collections::BTreeMap;
use table::UavTable;
use tick::TickScratch;

/// The swarm: every group, its core and its target, and the world it flies in.
#[derive(Debug, Clone)]
pub struct Swarm {
    world: World,
    params: ControllerParams,
    groups: BTreeMap<GroupId, Group>,
    uavs: UavTable,
    next_group: GroupId,
    fills: Vec<Fill>,
    fills_refused: u32,
    last_t: Option<f64>,
    last_recluster_s: f64,
    method: TickMethod,
    grid: NeighbourGrid,
    scratch: TickScratch,
    /// What happened, not yet drained by the driver.
    events: EventQueue,
}

impl Swarm {
    /// A swarm with no groups flying in `world` (which it owns: fills are
    /// added to it).
    pub fn new(params: ControllerParams, world: World) -> Self {
        Self {
            world,
            params,
            groups: BTreeMap::new(),
            uavs: UavTable::default(),
            next_group: 1,
            fills: Vec::new(),
            fills_refused: 0,
            last_t: None,
            last_recluster_s: f64::NEG_INFINITY,
            method: TickMethod::default(),
            grid: NeighbourGrid::default(),
            scratch: TickScratch::default(),
            events: EventQueue::default(),
        }
    }

    /// The world (static and virtual obstacles) the swarm flies in.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The controller's parameters.
    pub fn params(&self) -> &ControllerParams {
        &self.params
    }

    /// Replaces the parameters (takes effect next tick).
    pub fn set_params(&mut self, params: ControllerParams) {
        self.params = params;
    }

    /// Chooses how inter-UAV terms are computed (tests and benchmarks).
    pub fn set_method(&mut self, method: TickMethod) {
        self.method = method;
    }

    /// Every group id, ascending.
    pub fn group_ids(&self) -> Vec<GroupId> {
        self.groups.keys().copied().collect()
    }

    /// Whether group `id` exists.
    pub fn has_group(&self, id: GroupId) -> bool {
        self.groups.contains_key(&id)
    }

    /// The group a UAV is in, if any.
    pub fn group_of(&self, uav: UavId) -> Option<GroupId> {
        self.uavs.get(&uav).and_then(|u| u.group)
    }

    /// Whether every live member of `group` was within `arrival_radius_m` of
    /// its target at the last tick.
    pub fn has_arrived(&self, group: GroupId) -> Result<bool, SwarmError> {
        self.groups.get(&group).map(|g| g.arrived).ok_or(SwarmError::UnknownGroup(group))
    }

    /// Whether every group has arrived (false with no groups).
    pub fn all_arrived(&self) -> bool {
        !self.groups.is_empty() && self.groups.values().all(|g| g.arrived)
    }

    /// The fills placed so far.
    pub fn fills(&self) -> &[Fill] {
        &self.fills
    }

    /// The swarm's state for logs and the HTTP status.
    pub fn snapshot(&self) -> SwarmSnapshot {
        let groups = self
            .groups
            .values()
            .map(|g| GroupSnapshot {
                id: g.id,
                members: g.members.clone(),
                joining: g
                    .members
                    .iter()
                    .copied()
                    .filter(|m| self.uavs.get(m).is_some_and(|u| !u.in_formation))
                    .collect(),
                core: g.core,
                target: g.target,
                cruise_alt_m: g.cruise_alt_m,
                mu_t: g.mu_t(),
                phase: g.phase,
                fills_placed: g.fills_placed(),
                arrival_spread_m: g.arrival_spread_m,
            })
            .collect();
        let mut ids: Vec<UavId> = self.uavs.keys().copied().collect();
        ids.sort_unstable();
        let uavs = ids
            .iter()
            .filter_map(|id| {
                self.uavs.get(id).map(|u| UavSnapshot {
                    id: *id,
                    group: u.group,
                    status: u.status,
                    in_formation: u.in_formation,
                })
            })
            .collect();
        SwarmSnapshot {
            t_s: self.last_t,
            groups,
            uavs,
            fills: self.fills.clone(),
            fills_refused: self.fills_refused,
        }
    }
}
