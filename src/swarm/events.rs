//! What the swarm did on its own during a tick, queued as it happens and
//! drained by the driver with [`Swarm::poll_event`] (`while let Some(ev) =
//! swarm.poll_event() { ... }`): stalls begun, fills placed or refused,
//! backtracks started and ended, groups arrived, UAVs moved by the periodic
//! re-clustering. Apart so that both drivers (`sim`, `commander`) learn
//! what happened from the controller itself instead of each diffing
//! snapshots its own way. The operations a driver calls (fail, join,
//! dispatch, release, set-target) are not queued: the driver made them and
//! records them with what only it knows (a dispatch's reason, a link loss).
//!
//! Pure and deterministic like the rest of the controller: events carry no
//! clock (the driver stamps them with the tick's time) and are queued in the
//! tick's fixed order (groups ascending). Queuing never touches the
//! controller's arithmetic.

use super::{Fill, GroupId, Swarm, UavId};
use crate::frame::Vec2;
use serde::Serialize;
use std::collections::VecDeque;

/// Most events kept undrained; beyond it the oldest are dropped (and
/// counted), so a driver that never polls cannot grow the swarm without
/// bound.
pub const MAX_QUEUED_EVENTS: usize = 4096;

/// Something the swarm did on its own, in the order it happened.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SwarmEvent {
    /// A group's stall began: little net progress toward its target over the
    /// stall window (mu_t starts to grow, the nudge to push).
    Stalled {
        /// The group.
        group: GroupId,
        /// Its virtual core when the stall began, mission frame.
        core: Vec2,
    },
    /// Backtracking-filling placed a virtual obstacle (also in
    /// [`Swarm::fills`]).
    FillPlaced {
        /// The group whose stall placed it.
        group: GroupId,
        /// The fill.
        fill: Fill,
    },
    /// A fill was considered and refused (see `SwarmSnapshot::fills_refused`).
    FillRefused {
        /// The stalled group.
        group: GroupId,
        /// Where it would have gone, mission frame.
        center: Vec2,
        /// Why, in words (the caps, the goal covered, no trail, the only
        /// corridor sealed).
        reason: &'static str,
    },
    /// A group began backing off along its members' trails after placing
    /// fills.
    BacktrackStarted {
        /// The group.
        group: GroupId,
        /// How many fills this episode placed.
        fills: usize,
    },
    /// A group's backtrack ended and it resumes toward its target.
    BacktrackEnded {
        /// The group.
        group: GroupId,
        /// It ended on `backtrack_timeout_s`, not with every member at its
        /// backtrack point.
        timed_out: bool,
    },
    /// Every live member of a group came within the controller's
    /// `arrival_radius_m` of its target (again after a new target).
    Arrived {
        /// The group.
        group: GroupId,
    },
    /// The periodic re-clustering moved a UAV to another group.
    Reclustered {
        /// The UAV.
        uav: UavId,
        /// The group it left (none if it was in none).
        from: Option<GroupId>,
        /// The group it is in now.
        to: GroupId,
    },
}

/// The swarm's undrained events, oldest first, bounded.
#[derive(Debug, Clone, Default)]
pub(super) struct EventQueue {
    queue: VecDeque<SwarmEvent>,
    dropped: u64,
}

impl EventQueue {
    /// Queues `e`, dropping the oldest event when full.
    pub(super) fn push(&mut self, e: SwarmEvent) {
        if self.queue.len() >= MAX_QUEUED_EVENTS {
            self.queue.pop_front();
            self.dropped += 1;
            if self.dropped.is_power_of_two() {
                tracing::warn!(dropped = self.dropped, "swarm events not drained: oldest dropped");
            }
        }
        self.queue.push_back(e);
    }

    fn pop(&mut self) -> Option<SwarmEvent> {
        self.queue.pop_front()
    }
}

impl Swarm {
    /// The oldest event not yet drained, if any. Call after each
    /// [`Swarm::tick`] until it returns `None`.
    pub fn poll_event(&mut self) -> Option<SwarmEvent> {
        self.events.pop()
    }

    /// Events dropped because the queue was full (never drained).
    pub fn events_dropped(&self) -> u64 {
        self.events.dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Vec3;
    use crate::swarm::{ControllerParams, GroupPhase, GroupSpec, UavState};
    use crate::world::{Obstacle, Polygon, World};

    fn st(id: UavId, p: Vec2) -> UavState {
        UavState { id, pos: Vec3::new(p.x, p.y, -10.0), vel: Vec3::zeros() }
    }

    fn drain(s: &mut Swarm) -> Vec<SwarmEvent> {
        std::iter::from_fn(|| s.poll_event()).collect()
    }

    #[test]
    fn the_queue_is_bounded_and_drops_the_oldest() {
        let mut q = EventQueue::default();
        for g in 0..(MAX_QUEUED_EVENTS as u32 + 3) {
            q.push(SwarmEvent::Arrived { group: g });
        }
        assert_eq!(q.dropped, 3);
        assert_eq!(q.pop(), Some(SwarmEvent::Arrived { group: 3 }));
        assert_eq!(q.queue.len(), MAX_QUEUED_EVENTS - 1);
    }

    #[test]
    fn a_group_at_its_target_arrives_once_and_again_after_a_new_target() {
        let mut s = Swarm::new(ControllerParams::default(), World::new(vec![]));
        let g = s
            .add_group(GroupSpec { members: vec![1], target: Vec2::new(1.0, 0.0), cruise_alt_m: 10.0 })
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.poll_event(), None, "no event before a tick");
        for k in 0..3 {
            s.tick(&[st(1, Vec2::zeros())], k as f64 * 0.1);
        }
        assert_eq!(drain(&mut s), vec![SwarmEvent::Arrived { group: g }]);
        s.set_target(g, Vec2::new(0.0, 2.0)).unwrap_or_else(|e| panic!("{e}"));
        s.tick(&[st(1, Vec2::zeros())], 0.3);
        assert_eq!(drain(&mut s), vec![SwarmEvent::Arrived { group: g }]);
        assert_eq!(s.events_dropped(), 0);
    }

    /// A single UAV flown (kinematically, at its commanded velocity) into a
    /// U-shaped trap open toward it stalls, places a fill inside the trap and
    /// backtracks: the events say so, in that order, and agree with the
    /// snapshot.
    #[test]
    fn a_uav_in_a_concave_trap_stalls_places_a_fill_and_backtracks() {
        // The U of tests/offline/controller_swarm.rs: open toward the start (west),
        // the target beyond its closed end.
        let u = [
            [40.0, 35.0],
            [65.0, 35.0],
            [65.0, 65.0],
            [40.0, 65.0],
            [40.0, 60.0],
            [60.0, 60.0],
            [60.0, 40.0],
            [40.0, 40.0],
        ];
        let u =
            Polygon::new(u.iter().map(|p| Vec2::new(p[0], p[1])).collect()).unwrap_or_else(|e| panic!("{e}"));
        let world = World::new(vec![Obstacle::polygon(u, None)]);
        let mut s = Swarm::new(ControllerParams::default(), world);
        let g = s
            .add_group(GroupSpec { members: vec![1], target: Vec2::new(90.0, 50.0), cruise_alt_m: 10.0 })
            .unwrap_or_else(|e| panic!("{e}"));
        let mut q = Vec2::new(10.0, 50.0);
        let dt = 0.1;
        let mut events = Vec::new();
        // Bounded: 400 s of simulated flight.
        for k in 0..4000 {
            let sp = s.tick(&[st(1, q)], k as f64 * dt);
            let v = sp.first().map(|p| p.vel.xy()).unwrap_or_else(Vec2::zeros);
            q += v * dt;
            events.extend(drain(&mut s));
            if events.iter().any(|e| matches!(e, SwarmEvent::BacktrackStarted { .. })) {
                break;
            }
        }
        let pos = |f: fn(&SwarmEvent) -> bool| events.iter().position(f);
        let stalled = pos(|e| matches!(e, SwarmEvent::Stalled { .. }));
        let filled = pos(|e| matches!(e, SwarmEvent::FillPlaced { .. }));
        let backed = pos(|e| matches!(e, SwarmEvent::BacktrackStarted { .. }));
        assert!(stalled.is_some() && filled.is_some() && backed.is_some(), "events: {events:?}");
        assert!(stalled < filled && filled < backed, "out of order: {events:?}");
        let Some(SwarmEvent::FillPlaced { group, fill }) = filled.map(|i| events[i].clone()) else {
            panic!("no fill: {events:?}")
        };
        assert_eq!(group, g);
        // Inside the trap's mouth, and the one the swarm lists.
        assert!(fill.center.x > 40.0 && fill.center.x <= 60.0, "fill at {:?}", fill.center);
        assert!(fill.center.y >= 40.0 && fill.center.y <= 60.0, "fill at {:?}", fill.center);
        assert_eq!(s.fills().last(), Some(&fill));
        let fills = events.iter().filter(|e| matches!(e, SwarmEvent::FillPlaced { .. })).count();
        assert_eq!(fills, s.fills().len());
        assert_eq!(events[backed.unwrap_or(0)], SwarmEvent::BacktrackStarted { group: g, fills });
        let snap = s.snapshot();
        assert_eq!(snap.groups[0].phase, GroupPhase::Backtracking);
    }
}
