//! The sim's one contact surface with the controller (`swarm`): set-up from
//! a scenario, scheduled operations, and what each tick is recorded as.

use super::scenario::{EventConfig, Scenario};
use crate::frame::Vec2;
use crate::report::Event;
use crate::swarm::{GroupSpec, Swarm, SwarmError, UavId, UavState};
use crate::world::World;

/// A group the scenario asks for at the start.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedGroup {
    /// Members (empty for k-means: decided at set-up).
    pub uavs: Vec<UavId>,
    /// Target.
    pub target: Vec2,
    /// Cruise altitude, metres up.
    pub alt_m: f64,
}

/// The scenario's groups (`[[group]]`), or one placeholder per k-means
/// target holding every clustered UAV (for start altitudes).
pub fn initial_groups(s: &Scenario) -> Vec<PlannedGroup> {
    let default_alt = s.controller.default_cruise_alt_m;
    if let Some(k) = &s.kmeans {
        let uavs: Vec<UavId> = k.uavs.clone().unwrap_or_else(|| s.uavs.iter().map(|u| u.id).collect());
        return k
            .targets
            .iter()
            .map(|t| PlannedGroup {
                uavs: uavs.clone(),
                target: Vec2::new(t[0], t[1]),
                alt_m: k.alt_m.unwrap_or(default_alt),
            })
            .collect();
    }
    s.groups
        .iter()
        .map(|g| PlannedGroup {
            uavs: g.uavs.clone(),
            target: Vec2::new(g.target[0], g.target[1]),
            alt_m: g.alt_m.unwrap_or(default_alt),
        })
        .collect()
}

/// The controller for a scenario: its parameters (k-means seeded by
/// `sim.seed`), every UAV registered, the start groups formed.
pub fn build(
    s: &Scenario,
    world: World,
    plan: &[PlannedGroup],
    states: &[UavState],
) -> Result<Swarm, SwarmError> {
    let mut params = s.controller.clone();
    params.kmeans_seed = s.sim.seed;
    let mut swarm = Swarm::new(params, world);
    for u in states {
        swarm.register(u.id);
    }
    if let Some(k) = &s.kmeans {
        let pick: Vec<UavState> = match &k.uavs {
            Some(ids) => states.iter().filter(|u| ids.contains(&u.id)).copied().collect(),
            None => states.to_vec(),
        };
        let specs: Vec<(Vec2, f64)> = plan.iter().map(|g| (g.target, g.alt_m)).collect();
        swarm.add_groups_kmeans(&pick, &specs)?;
    } else {
        for g in plan {
            swarm.add_group(GroupSpec {
                members: g.uavs.clone(),
                target: g.target,
                cruise_alt_m: g.alt_m,
            })?;
        }
    }
    Ok(swarm)
}

/// Short name of an event kind, for error messages.
pub fn kind(e: &EventConfig) -> &'static str {
    match e {
        EventConfig::Fail { .. } => "fail",
        EventConfig::Join { .. } => "join",
        EventConfig::Dispatch { .. } => "dispatch",
        EventConfig::Release { .. } => "release",
        EventConfig::SetTarget { .. } => "set_target",
    }
}

/// Applies one scheduled operation; returns what to record.
pub fn apply(swarm: &mut Swarm, e: &EventConfig) -> Result<Vec<Event>, SwarmError> {
    Ok(match e {
        EventConfig::Fail { uav, .. } => {
            swarm.fail(*uav)?;
            vec![Event::Fail { uav: *uav }]
        }
        EventConfig::Join { uav, group, .. } => {
            let g = swarm.join(*uav, *group)?;
            vec![Event::Join { uav: *uav, group: g }]
        }
        EventConfig::Dispatch { uavs, target, .. } => {
            let t = Vec2::new(target[0], target[1]);
            let g = swarm.dispatch(uavs, t)?;
            vec![Event::Dispatch { uavs: uavs.clone(), group: g, target: t }]
        }
        EventConfig::Release { uav, .. } => {
            swarm.release(*uav)?;
            vec![Event::Release { uav: *uav }]
        }
        EventConfig::SetTarget { group, target, .. } => {
            let t = Vec2::new(target[0], target[1]);
            swarm.set_target(*group, t)?;
            vec![Event::SetTarget { group: *group, target: t }]
        }
    })
}
